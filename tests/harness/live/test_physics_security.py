"""Hostile senders against ``flypend physics``: the attacks found against it, on real sockets
on 127.0.0.1, against a scripted ArduPilot (servo packets, one reply awaited per frame,
as ``SIM_JSON`` does) and a scripted PX4 (the simulator link over TCP).

- JSON port: a stranger's servo packet (a lower ``frame_count``, ``frame_rate`` 1, the
  next count) is refused and never answered, and the flight goes on; an implausible
  frame rate from the autopilot itself is refused; a restarted autopilot on a new port
  is a new flight only after the first fell silent, and the first flight is kept.
- Mocap port: a sender copying system 255 does not take the stream; COMMAND_LONG 31010
  from anyone but the ground places nothing; with a key, unsigned and wrongly signed
  frames are refused, the capture is signed.
- PX4 port: an idle client that connects first does not block PX4 and is never
  announced; idle clients are closed, later ones refused; SET_MESSAGE_INTERVAL with
  ``inf`` does not kill the physics.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import test_physics_ardupilot
from autopilots import arducopter_on_fmu, flight_script, flypend_argv, run_in_netns
from flood import Autopilot
from locations import SUPPORT
from processes import start_flypend, stats_of
from test_physics_px4 import px4_hello

from flypend.fmu import spec
from flypend.harness.core.vehicle_side import HandState
from flypend.harness.core.wiring import GROUND_COMPONENT, GROUND_SYSTEM, MOCAP_SYSTEM
from flypend.harness.live.physics import (
    PhysicsOptions,
    PhysicsVehicle,
    Px4Server,
)
from flypend.harness.scenario import load_scenario
from flypend.link import ardupilot_json as aj
from flypend.link import dialect
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import MAV_CMD_PLACE_PENDULUM, MocapPose
from flypend.link.px4_sim import Px4SimEnd
from flypend.link.signing import SigningConfig, timestamp_from_unix

SCALE = ThrustScale(20.0)
KEY = bytes(range(32))
IDLE, Served = test_physics_ardupilot.IDLE, test_physics_ardupilot.Served
plant, served = test_physics_ardupilot.plant, test_physics_ardupilot.served  # fixtures


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _silent(sock: socket.socket, wait_s: float = 0.3) -> bool:
    """Nothing arrives on ``sock`` within ``wait_s`` (what a refused sender sees)."""
    sock.settimeout(wait_s)
    try:
        sock.recvfrom(65535)
    except TimeoutError:
        return True
    return False


# --- the JSON port ----------------------------------------------------------------------


def test_a_strangers_servo_packets_change_nothing_in_the_flight(served):
    """Found: one packet with a lower frame_count reset the flight (ArduPilot's
    time went from 1.0 s to 0.0017 s, the first time series was lost); one with
    frame_rate 1 made a one-second motors-off step."""
    s = served()
    for k in range(1200):  # 1 s of flight
        d = json.loads(s.frame(k))
    assert d["timestamp"] == pytest.approx(1.0)
    stranger = _udp()
    try:
        attacks = [
            aj.pack_servo(1200, 5, IDLE),  # frame_count back: "the autopilot restarted"
            aj.pack_servo(1200, 0, IDLE),
            aj.pack_servo(1, 1200, IDLE),  # a one-second step
            aj.pack_servo(1200, 1200, [2000] * 16),  # the next frame, full throttle
        ]
        for a in attacks:
            stranger.sendto(a, s.server.address)
        assert _silent(stranger)  # never answered
        for k in range(1200, 1800):
            d = json.loads(s.frame(k))
    finally:
        stranger.close()
    assert d["timestamp"] == pytest.approx(1.5)  # the flight went on, step by step
    assert s.vehicle.restarts == 0 and not s.vehicle.earlier
    assert s.server.json.gate.refused == {"other_address": 3, "frame_rate": 1}
    assert s.server.rx.counts["new"] == 1799 and s.server.rx.counts["reset"] == 0
    t = s.vehicle.ts["t"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.5) and len(t) == 76  # one series, 50 Hz
    assert "restarted" not in s.log.getvalue()


def test_an_implausible_frame_rate_is_refused_even_from_the_autopilot(served):
    s = served()
    json.loads(s.frame(0))
    for rate in (1, 49, 10_001, 65535):
        s.ap.sendto(aj.pack_servo(rate, 1, IDLE), s.server.address)
    assert _silent(s.ap)  # refused: no step, no reply (ArduPilot would resend)
    assert json.loads(s.frame(1))["timestamp"] == pytest.approx(2 / 1200)
    assert s.server.json.gate.refused == {"frame_rate": 4}
    # the documented range's ends are ArduPilot's: 50 Hz (its slowest loop), 10 kHz
    assert json.loads(s.frame(2, rate=50))["timestamp"] == pytest.approx(2 / 1200 + 1 / 50)
    assert json.loads(s.frame(3, rate=10_000))["timestamp"] == pytest.approx(
        2 / 1200 + 1 / 50 + 1 / 10_000
    )


def test_a_restarted_autopilot_is_a_new_flight_only_after_the_first_fell_silent(served, tmp_path):
    s = served(peer_timeout_s=0.5)
    for k in range(600):
        s.frame(k)
    second = _udp()
    second.settimeout(5.0)
    try:
        second.sendto(aj.pack_servo(1200, 0, IDLE), s.server.address)
        assert _silent(second, 0.2)  # the first autopilot is alive: refused
        assert s.vehicle.restarts == 0
        time.sleep(1.0)  # the first falls silent for twice the timeout
        second.sendto(aj.pack_servo(1200, 0, IDLE), s.server.address)
        d = json.loads(second.recv(4096))  # a restarted ArduPilot sends from a new port
        assert d["timestamp"] == pytest.approx(1 / 1200)  # a new flight from the ground
        s.ap.sendto(aj.pack_servo(1200, 600, IDLE), s.server.address)
        assert _silent(s.ap, 0.2)  # now the old one is the stranger
    finally:
        second.close()
    v = s.vehicle
    assert v.restarts == 1 and len(v.earlier) == 1
    first = v.earlier[0]
    assert first.steps == 600 and first.ts["t"][-1] == pytest.approx(0.5)
    assert "a new flight (flight 1 kept)" in s.log.getvalue()
    v.write_results(tmp_path, v.summary(1.0, {}))
    kept = json.loads((tmp_path / "flight-1" / "summary.json").read_text())
    last = json.loads((tmp_path / "summary.json").read_text())
    assert kept["plant_steps"] == 600 and kept["sim_time_s"] == pytest.approx(0.5)
    assert last["earlier_flights"] == ["flight-1"] and last["restarts"] == 1
    assert (tmp_path / "flight-1" / "timeseries.csv").read_text().startswith("t,")


def test_frame_count_going_back_restarts_only_from_the_autopilot_and_keeps_the_flight(served):
    s = served()
    for k in range(1200):
        s.frame(k)
    assert json.loads(s.frame(3))["timestamp"] == pytest.approx(1 / 1200)  # its own restart
    assert s.vehicle.restarts == 1 and s.vehicle.earlier[0].ts["t"][-1] == pytest.approx(1.0)


# --- the mocap port ---------------------------------------------------------------------


class Ground:
    """The ground's mocap connection: a socket, its link ends (signed with ``key``)."""

    def __init__(self, port_addr, key=None, system_id=GROUND_SYSTEM, link_id=2) -> None:
        wall = time.time
        cfg = (
            None
            if key is None
            else SigningConfig(key, link_id, timestamp_from_unix(wall()), clock=wall)
        )
        rx_cfg = (
            None if key is None else SigningConfig(key, 3, timestamp_from_unix(wall()), clock=wall)
        )
        self.tx = LinkEnd.ground(thrust_scale=SCALE, system_id=system_id, signing=cfg)
        self.rx = LinkEnd.mocap(
            system_id=GROUND_SYSTEM,
            component_id=GROUND_COMPONENT,
            peer_system=MOCAP_SYSTEM,
            signing=rx_cfg,
        )
        self.sock = _udp()
        self.to = port_addr

    def hello(self) -> None:
        self.sock.sendto(self.tx.pack_heartbeat(6, 8, 0, 0, 4), self.to)

    def place(self) -> None:
        self.sock.sendto(self.tx.pack_command_long(MAV_CMD_PLACE_PENDULUM, ()), self.to)

    def received(self) -> list[bytes]:
        self.sock.setblocking(False)
        out = []
        while True:
            try:
                out.append(self.sock.recv(65535))
            except (BlockingIOError, ConnectionRefusedError):
                return out

    def close(self) -> None:
        self.sock.close()


def _fly(s: Served, k0: int, n: int) -> int:
    for k in range(k0, k0 + n):
        s.frame(k)
    return k0 + n


def test_a_sender_copying_system_255_does_not_take_the_mocap_stream(served):
    """Found: a sender that copied system 255 took the stream; the real ground
    fell from 201 to 1 datagram/s and went no_mocap."""
    s = served()
    ground = Ground(s.server.mocap.address)
    spoof = Ground(s.server.mocap.address)  # system 255 too, another port
    try:
        ground.hello()
        k = 0
        while s.server.mocap.peer is None:
            k = _fly(s, k, 12)
        before = len(ground.received())
        for _ in range(10):  # 1 s of simulated flight, a spoofed heartbeat every 0.1 s
            spoof.hello()
            k = _fly(s, k, 120)
        got = ground.received()
        assert s.server.mocap.peer == ground.sock.getsockname()
        # 200 Hz of simulated time all went to the ground, none to the spoofer
        assert len(got) >= 195 and spoof.received() == []
        poses = [m for d in got for m in ground.rx.feed(d, 0.0) if type(m) is MocapPose]
        assert len(poses) == len(got) and before >= 0
        assert s.server.mocap.gate.refused == {"other_address": 10}
    finally:
        ground.close()
        spoof.close()


def test_only_the_ground_may_ask_for_the_pendulum(served):
    """Found: one COMMAND_LONG 31010 as system 255 from a stranger placed it."""
    s = served()
    ground = Ground(s.server.mocap.address)
    stranger = Ground(s.server.mocap.address)
    try:
        ground.hello()
        k = 0
        while s.server.mocap.peer is None:
            k = _fly(s, k, 12)
        stranger.place()
        k = _fly(s, k, 600)
        assert s.vehicle.side.hand.state is HandState.OFF  # nothing placed
        assert s.server.place_requests == {"accepted": 0, "refused": 1}
        ground.place()
        while s.vehicle.side.hand.state is HandState.OFF and k < 6000:
            k = _fly(s, k, 12)
        assert s.vehicle.side.hand.state is not HandState.OFF
        assert s.server.place_requests == {"accepted": 1, "refused": 1}
    finally:
        ground.close()
        stranger.close()


def test_a_signed_mocap_port_takes_only_signed_frames_and_signs_the_capture(served):
    s = served(signing_key=KEY)
    unsigned = Ground(s.server.mocap.address)
    forger = Ground(s.server.mocap.address, key=bytes(32))
    ground = Ground(s.server.mocap.address, key=KEY)
    try:
        unsigned.hello()
        unsigned.place()
        forger.hello()
        forger.place()
        k = _fly(s, 0, 120)
        assert s.server.mocap.peer is None  # nobody verified yet
        ground.hello()
        while s.server.mocap.peer is None:
            k = _fly(s, k, 12)
        unsigned.place()  # the unsigned and forged requests place nothing
        forger.place()
        k = _fly(s, k, 240)
        assert s.vehicle.side.hand.state is HandState.OFF
        refused = s.server.mocap.gate.refused
        assert refused == {"unsigned": 3, "bad_signature": 3}
        got = ground.received()
        assert got and all(d[2] & 1 for d in got)  # every capture signed (MAVLink 2 flag)
        poses = [m for d in got for m in ground.rx.feed(d, 0.0) if type(m) is MocapPose]
        assert len(poses) == len(got) and ground.rx.stats.rejected == 0
        assert unsigned.received() == [] and forger.received() == []
        ground.place()
        while s.vehicle.side.hand.state is HandState.OFF and k < 6000:
            k = _fly(s, k, 12)
        assert s.server.place_requests["accepted"] == 1
    finally:
        for g in (unsigned, forger, ground):
            g.close()


# --- the PX4 port -----------------------------------------------------------------------


@pytest.fixture
def px4_server(plant):
    made = []

    def make(**kw):
        v = PhysicsVehicle(
            plant, load_scenario("hover", []), PhysicsOptions(), spec.AIRFRAMES["px4_iris"]
        )
        log = io.StringIO()
        server = Px4Server(
            v, "127.0.0.1", 0, 0, answer_timeout_s=30.0, boot_wait_s=30.0, out=log, **kw
        )
        stop = threading.Event()
        result = {}
        th = threading.Thread(target=lambda: result.update(end=server.serve(stop.is_set)))
        th.start()
        made.append((server, stop, th))
        return server, v, log, result

    yield make
    for server, stop, th in made:
        stop.set()
        th.join(timeout=10)
        server.close()


def _reader(sock: socket.socket):
    mav = dialect.mavlink().MAVLink(None)
    mav.robust_parsing = True

    def read_step():
        got = []
        while not any(m.get_type() == "HIL_SENSOR" for m in got):
            data = sock.recv(65536)
            assert data, "the physics closed the connection"
            got += mav.parse_buffer(data) or []
        return got

    return read_step


def _closed(sock: socket.socket, wait_s: float = 5.0) -> bool:
    """The server closed ``sock`` (recv gives b"" or a reset) within ``wait_s``."""
    sock.settimeout(wait_s)
    try:
        return sock.recv(65536) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_an_idle_client_that_connects_first_does_not_block_px4(px4_server):
    """Found: an idle client connected first and was announced as PX4; the real
    PX4 never got a HIL_SENSOR."""
    server, v, log, _ = px4_server(idle_timeout_s=1.0)
    idle = socket.create_connection(server.address, timeout=10)
    late_idle = None
    px4 = socket.create_connection(server.address, timeout=10)
    try:
        me = Px4SimEnd(1, 1)
        px4.sendall(px4_hello(me))
        read_step = _reader(px4)
        sensor = [m for m in read_step() if m.get_type() == "HIL_SENSOR"]
        assert sensor and sensor[0].time_usec == 4000
        for k in range(1, 11):
            px4.sendall(me.pack_actuator_controls(k * 4000, [0.0] * 4))
            read_step()
        assert v.t == pytest.approx(10 * 0.004)
        px4_port = px4.getsockname()[1]
        text = log.getvalue()
        assert text.count("PX4 connected") == 1 and f":{px4_port} (it speaks HIL)" in text
        assert _closed(idle)  # closed when PX4 was chosen, never served
        late_idle = socket.create_connection(server.address, timeout=10)
        px4.sendall(me.pack_actuator_controls(11 * 4000, [0.0] * 4))
        read_step()
        assert _closed(late_idle)  # a second client once PX4 is served
        assert server.tcp.refused == {"not_chosen": 1, "second_client": 1}
    finally:
        for c in (idle, px4, late_idle):
            if c is not None:
                c.close()


def test_idle_clients_are_closed_and_px4_still_gets_served(px4_server):
    server, v, log, _ = px4_server(idle_timeout_s=0.3)
    idle = [socket.create_connection(server.address, timeout=10) for _ in range(3)]
    try:
        assert all(_closed(c) for c in idle)
        assert server.tcp.refused == {"idle": 3} and "PX4 connected" not in log.getvalue()
        px4 = socket.create_connection(server.address, timeout=10)
        px4.sendall(b"GET / HTTP/1.0\r\n")  # garbage first: not PX4 yet
        px4.sendall(px4_hello(Px4SimEnd(1, 1)))
        assert any(m.get_type() == "HIL_SENSOR" for m in _reader(px4)())
        px4.close()
    finally:
        for c in idle:
            c.close()


def test_a_message_interval_of_inf_does_not_kill_the_physics(px4_server):
    """Found: COMMAND_LONG 511 with interval inf raised OverflowError."""
    server, v, log, result = px4_server()
    px4 = socket.create_connection(server.address, timeout=10)
    try:
        me = Px4SimEnd(1, 1)
        px4.sendall(px4_hello(me) + me.pack_command_long(511, [115, 5000]))
        read_step = _reader(px4)
        read_step()
        bad = [(115, math.inf), (115, math.nan), (115, 1e30), (115, -5), (math.nan, 5000)]
        for k, (msgid, interval) in enumerate(bad, 1):
            px4.sendall(me.pack_command_long(511, [msgid, interval]))
            px4.sendall(me.pack_actuator_controls(k * 4000, [0.0] * 4))
            msgs = read_step()
        assert any(m.get_type() == "HIL_STATE_QUATERNION" for m in msgs)  # still 200 Hz
        assert server.state_every == 1 and v.t == pytest.approx(5 * 0.004)
        assert server.end.refused == {"bad_interval": 5} and "end" not in result
    finally:
        px4.close()


# --- a junk flood on the JSON port ---------------------------------------------------


def test_a_junk_flood_neither_drops_nor_stalls_the_autopilots_frames(tmp_path):
    """Found: about 100k junk datagrams in 3 s on UDP 9002 made the kernel drop
    ArduPilot's frames, and lockstep stalled for 1 s (ArduPilot's resend) in 2 of 3
    runs. The physics runs as ``flypend physics``, the flood from another process, the
    scripted ArduPilot here; the junk includes valid servo packets from the stranger."""
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "physics", "ardupilot", "--port", "0",
         "--mocap-port", "0", "--out", str(out), "--no-figures", "--autopilot-port", "none"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    flooder = ap = None
    try:
        port = int(p.stdout.readline().split("udp 127.0.0.1:")[1].split(";")[0])
        ap = Autopilot(port)
        for _ in range(600):
            ap.step()
        flood_py = SUPPORT / "flood.py"
        flooder = subprocess.Popen(
            [sys.executable, str(flood_py), str(port), "100000", "3"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        n0 = ap.k
        while flooder.poll() is None:
            ap.step()
        for _ in range(600):
            ap.step()
        sent = int(flooder.stdout.read().split()[1])
        p.send_signal(signal.SIGTERM)
        rest, _ = p.communicate(timeout=60)
    finally:
        for proc in (flooder, p):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
        if ap is not None:
            ap.close()
    assert p.returncode == 0, rest
    waits = sorted(ap.waits[n0:])
    print(
        f"{sent} junk datagrams; {len(waits)} frames during the flood; reply wait median "
        f"{waits[len(waits) // 2] * 1e3:.2f} ms, max {waits[-1] * 1e3:.1f} ms"
    )
    assert ap.resends == 0  # no frame waited ArduPilot's 1 s for its reply
    assert ap.timestamps == pytest.approx([(k + 1) / 1200 for k in range(ap.k)])  # none lost
    s = json.loads((out / "summary.json").read_text())
    port_stats = s["udp"]["json"]
    assert port_stats["lanes"] == {"opened": 1, "failed": 0}
    assert port_stats["kernel_drops"]["peer"] == 0
    assert s["restarts"] == 0 and s["json"]["new"] == ap.k - 1
    # the flood arrived: refused by reason in batches, the rest dropped by the kernel
    seen = sum(s["json"]["refused_by"].values()) + port_stats["kernel_drops"]["server"]
    assert sent > 50_000 and seen > sent // 2


# --- flypend control --signing-key against flypend physics --signing-key ---------------


def test_flypend_control_with_a_key_flies_against_flypend_physics_with_the_key(tmp_path):
    """Found: ``flypend physics`` had no signing option, so ``flypend control
    --signing-key`` could not be used against it. Here the three processes share one
    key: ``flypend physics ardupilot --signing-key`` (stepped by a scripted ArduPilot at
    real time), ``flypend sitl --signing-key`` standing in for the autopilot's MAVLink
    side, and ``flypend control --signing-key --mocap udpout:...`` taking its poses from
    the physics. An unsigned stranger copying system 255 and one signing with a wrong key
    send heartbeats and COMMAND_LONG 31010 to the mocap port all along."""
    keyfile = tmp_path / "key"
    keyfile.write_text(os.urandom(32).hex())
    key = ["--signing-key", str(keyfile)]
    out = tmp_path / "run"
    physics = start_flypend(
        "physics", "ardupilot", "--port", "0", "--mocap-port", "0", "--out", str(out),
        "--no-figures", "--autopilot-port", "none", *key,
    )  # fmt: skip
    children = [physics]
    ap, stop = None, threading.Event()
    strangers = [Ground(("127.0.0.1", 0)), Ground(("127.0.0.1", 0), key=bytes(32))]
    try:
        m = physics.wait_for(r"ardupilot json on udp 127\.0\.0\.1:(\d+); mocap: udp (\d+)", 60)
        json_port, mocap_port = int(m.group(1)), int(m.group(2))
        assert "signing on" in physics.lines[-1]
        ap = Autopilot(json_port)

        def fly():  # at real time, so the wall-clock SITL and the physics agree
            t0 = time.monotonic()
            while not stop.is_set():
                ap.step()
                ahead = t0 + ap.k / 1200 - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)

        def attack():
            for g in strangers:
                g.to = ("127.0.0.1", mocap_port)
            while not stop.wait(0.1):
                for g in strangers:
                    g.hello()
                    g.place()

        threads = [threading.Thread(target=fly), threading.Thread(target=attack)]
        for th in threads:
            th.start()
        sitl = start_flypend("sitl", "--port", "0", "--mocap-port", "0", *key)
        children.append(sitl)
        port = int(sitl.wait_for(r"listening on udp 127\.0\.0\.1:(\d+)", 60).group(1))
        control = start_flypend(
            "control", "--connect", f"udpout:127.0.0.1:{port}",
            "--mocap", f"udpout:127.0.0.1:{mocap_port}", "--tick-clock", "stamps",
            "--duration", "3", "--wait", "60", *key,
        )  # fmt: skip
        children.append(control)
        rc = control.finish(timeout=120, sig=None)
        cstats = stats_of(control, "control stats ")
        stop.set()
        for th in threads:
            th.join(timeout=10)
        assert physics.finish(timeout=60, sig=signal.SIGTERM) == 0
    finally:
        stop.set()
        for child in children:
            child.kill()
            print(f"--- output of {child.argv[3:]}:", *child.lines[-40:], sep="\n")
        for g in strangers:
            g.close()
        if ap is not None:
            ap.close()
    assert rc == 0 and cstats["result"] == "flight complete", cstats
    mocap_rx = cstats["mocap_rx"]
    assert mocap_rx["delivered"] > 500 and mocap_rx["corrupted"] == 0  # signed, verified
    # only captures signed before the client's link started (README: signing): 10 ms
    # of the channel, a few more when a loaded machine delays the client's first read
    assert mocap_rx["rejected"] <= 10 and set(mocap_rx["rejected_reasons"]) <= {"replay"}
    assert cstats["ticks"] >= 100  # 3 s of 50 Hz ticks on the capture's stamps
    s = json.loads((out / "summary.json").read_text())
    mocap = s["udp"]["mocap"]
    assert mocap["peer_changes"] == 1  # the client, and no one else
    assert mocap["refused"]["unsigned"] > 10 and mocap["refused"]["bad_signature"] > 10
    assert mocap["place_requests"] == {"accepted": 0, "refused": 0}
    assert s["released_at_s"] is None and not any(
        "pendulum" in e["event"] for e in s["events"]
    )  # the strangers' 31010s placed nothing


# --- the same attacks during a real ArduCopter flight ----------------------------------

_ATTACKER = """
import socket, sys, time
from pathlib import Path
sys.path.insert(0, {tests!r})
from flood import IDLE, flood
from flypend.link import ardupilot_json as aj
from flypend.link.codec import LinkEnd, ThrustScale

while "mocap peer" not in Path("physics.out").read_text():  # the ground has the port
    time.sleep(0.2)
spoof = LinkEnd.ground(thrust_scale=ThrustScale(20.0))  # system 255, like the ground
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
json_to, mocap_to = ("127.0.0.1", 9002), ("127.0.0.1", 14660)
t0, flooded = time.monotonic(), False
while time.monotonic() - t0 < {seconds}:
    s.sendto(spoof.pack_heartbeat(6, 8, 0, 0, 4), mocap_to)
    s.sendto(spoof.pack_command_long(31010, ()), mocap_to)  # "place the pendulum"
    s.sendto(aj.pack_servo(1200, 5, IDLE), json_to)  # frame_count back: "a restart"
    s.sendto(aj.pack_servo(1, 10**6, IDLE), json_to)  # a one-second step
    if not flooded and "released the pendulum" in Path("physics.out").read_text():
        flood(9002, 100_000, 3.0)
        flooded = True
    time.sleep(0.01)
"""


def test_a_real_arducopter_flight_survives_the_attacks(tmp_path):
    """The attacks on the JSON and mocap ports as they were found, in one real flight:
    ArduCopter (``--speedup 4``) flies the FMU for ``flypend control`` in a private
    network namespace while a stranger there sends servo packets with a lower ``frame_count``
    and ``frame_rate`` 1 to UDP 9002, heartbeats and COMMAND_LONG 31010 as system 255
    to the mocap port, a hundred times a second (the flight takes a few seconds of wall
    time at ``--speedup 4``), and, once the pendulum is released, floods 9002 with 100k
    junk datagrams in 3 s. The hover balances as without it; the physics refused and
    counted it all."""
    autopilot = arducopter_on_fmu(4)
    attacker = tmp_path / "attacker.py"
    attacker.write_text(_ATTACKER.format(tests=str(SUPPORT), seconds=40))
    physics = flypend_argv(
        "physics", "ardupilot", "--mocap-port", "14660", "--out", "run", "--no-figures",
    )  # fmt: skip
    control = flypend_argv(
        "control", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:14550",
        "--mocap", "udpout:127.0.0.1:14660", "--tick-clock", "stamps",
        "--duration", "24", "--wait", "90",
    )  # fmt: skip
    setup = f"{sys.executable} {attacker} > attacker.out 2>&1 &\nATT=$!\n"
    script = flight_script(physics, autopilot, control, setup).replace(
        "exit 0\n", "kill -KILL $ATT 2>/dev/null; wait $ATT 2>/dev/null\nexit 0\n"
    )
    r = run_in_netns(script, tmp_path, timeout=240)
    out = (tmp_path / "control.out").read_text() if (tmp_path / "control.out").exists() else ""
    phys_out = (tmp_path / "physics.out").read_text()
    assert (tmp_path / "control.rc").exists(), r.stdout[-3000:] + out[-3000:]
    rc = int((tmp_path / "control.rc").read_text())
    stats = json.loads([ln for ln in out.splitlines() if ln.startswith("control stats ")][-1][14:])
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    print(phys_out[-2000:], (tmp_path / "attacker.out").read_text()[-1000:])
    assert rc == 0 and stats["result"] == "flight complete", (stats, phys_out[-3000:])
    assert stats["balanced"] and "DROPPED" not in stats["modes"]
    assert "NO_MOCAP" not in stats["modes"]  # the stream stayed with the ground
    assert s["restarts"] == 0 and s["earlier_flights"] == []
    assert s["released_at_s"] is not None and s["dropped_at_s"] is None
    assert any("steady hover" in e["event"] for e in s["events"])  # not the stranger's 31010
    refused = s["json"]["refused_by"]
    assert refused["other_address"] > 100 and refused["frame_rate"] > 100
    drops = s["udp"]["json"]["kernel_drops"]["server"]
    assert sum(refused.values()) + drops > 50_000  # the flood arrived
    assert s["json"]["lost"] == 0 and s["udp"]["json"]["kernel_drops"]["peer"] == 0
    mocap = s["udp"]["mocap"]
    assert mocap["peer_changes"] == 1 and mocap["refused"]["other_address"] > 100
    assert mocap["place_requests"]["accepted"] == 0 and mocap["place_requests"]["refused"] > 100
