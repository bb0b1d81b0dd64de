"""flypend control against strangers on the vehicle's links.

Each attack that once ended a flight, or ended it as "complete" when it was not, is
reproduced with real frames on real loopback sockets: the vehicle is a thread that
packs pymavlink frames as PX4 or ArduCopter do
(``test_control_client_faults.FakeVehicle``), the stranger another socket of this
process. What the client must do: take the vehicle's state only from the vehicle
(its address on ``udpin:``, its autopilot component), keep its reply address, and
end a flight that went wrong with a result that says so.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from test_control_client_faults import (  # noqa: F401
    FakeVehicle,
    vehicle_factory,
)

from flypend.harness.live.control_client import (
    EXIT_CODES,
    ClientError,
    ClientOptions,
    ControlClient,
)
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.scenario import load_scenario
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import MAV_MODE_FLAG_HIL_ENABLED
from flypend.link.peer import FrameCheck, PeerGate
from flypend.link.signing import SigningConfig
from flypend.link.transport import MavutilTransport, UdpTransport
from flypend.link.vehicle_status import ARDUPILOT_GUIDED_NOGPS

LOITER = 0x03040000  # PX4 AUTO.LOITER
OFFBOARD = 6 << 16


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udpin_client(**opt) -> tuple[ControlClient, UdpTransport, int]:
    """A client listening on udpin:127.0.0.1:PORT, as against PX4's offboard port."""
    port = _free_port()
    tx = MavutilTransport.open(f"udpin:127.0.0.1:{port}", peer_system=1)
    sc = load_scenario("hover", {})
    opts = ClientOptions(lockstep="off", autopilot="px4", **opt)
    return ControlClient(sc, tx, options=opts, out=io.StringIO()), tx, port


def _stranger(system: int = 1, component: int = 1) -> tuple[socket.socket, apm.MAVLink]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock, apm.MAVLink(None, system, component)


def _frame(mav: apm.MAVLink, msg) -> bytes:
    return bytes(msg.pack(mav))


def _lines(c: ControlClient) -> str:
    return c.out.getvalue()


# --- PX4 over udpin without a key ----------------------------------------------------


def _px4_attack_flight(vehicle_factory, attack, **opt):  # noqa: F811
    """Fly 1.5 s against a PX4-like vehicle that sends to the client's udpin port,
    while ``attack(sock, mav, port, client)`` runs once per loop of the vehicle thread
    from another socket with the vehicle's ids."""
    c, tx, port = _udpin_client(duration_s=1.5, **opt)
    sock, mav = _stranger()

    def script(v, t):
        attack(sock, mav, port, c, t)

    v = vehicle_factory(send_to=("127.0.0.1", port), script=script)
    try:
        summary = c.run(lambda: False)
    finally:
        v.stop.set()
        v.join(timeout=5)
        tx.close()
        sock.close()
    return c, tx, summary


def test_one_spoofed_heartbeat_does_not_end_a_px4_flight(vehicle_factory):  # noqa: F811
    sent = []

    def attack(sock, mav, port, c, t):
        if c.offboard_at is not None and not sent:  # in flight: "AUTO.LOITER, disarmed"
            sock.sendto(
                _frame(mav, mav.heartbeat_encode(2, 12, 0, LOITER, 3, 3)), ("127.0.0.1", port)
            )
            sent.append(t)

    c, tx, summary = _px4_attack_flight(vehicle_factory, attack)
    assert sent and summary["result"] == "flight complete", _lines(c)
    assert tx.not_from_peer >= 1
    assert summary["transports"][0]["not_from_peer"] >= 1


def test_a_spoofed_command_ack_does_not_refuse_the_flight(vehicle_factory):  # noqa: F811
    def attack(sock, mav, port, c, t):
        # during the handshake, the vehicle heard: "set mode DENIED", "arm DENIED"
        if c.offboard_at is None and c.transports[0].remote is not None:
            for cmd in (176, 400):
                ack = mav.command_ack_encode(cmd, 2, 0, 0, 255, 190)
                sock.sendto(_frame(mav, ack), ("127.0.0.1", port))

    c, tx, summary = _px4_attack_flight(vehicle_factory, attack)
    assert summary["result"] == "flight complete", _lines(c)
    assert "DENIED" not in _lines(c)
    assert tx.not_from_peer > 0


def test_a_flood_with_the_vehicles_id_keeps_the_reply_address(vehicle_factory):  # noqa: F811
    flood = []

    def attack(sock, mav, port, c, t):  # 2000 heartbeats of the vehicle, 50 a loop
        if c.offboard_at is not None and len(flood) < 2000:
            hb = _frame(mav, mav.heartbeat_encode(2, 12, 128, OFFBOARD, 3, 3))
            for _ in range(50):
                sock.sendto(hb, ("127.0.0.1", port))
                flood.append(sock.getsockname())

    c, tx, summary = _px4_attack_flight(vehicle_factory, attack)
    assert len(flood) == 2000 and summary["result"] == "flight complete", _lines(c)
    assert tx.remote != flood[0] and tx.gate.changes == 1  # the vehicle's, all along
    # every flood datagram that the kernel delivered was refused and dropped
    assert tx.not_from_peer == tx.gate.refused["other_address"] > 0


def test_poses_from_a_stranger_do_not_reach_the_estimate(vehicle_factory):  # noqa: F811
    mocap = LinkEnd.mocap(system_id=1, component_id=1, peer_system=255)

    def attack(sock, mav, port, c, t):  # 2 m higher, stamped 60 ms ahead, at 100 Hz
        if c.offboard_at is not None:
            f = mocap.pack_mocap(int((t + 0.06) * 1e6), (0.0, 0.0, 3.0), (1, 0, 0, 0))
            sock.sendto(f, ("127.0.0.1", port))

    c, tx, summary = _px4_attack_flight(vehicle_factory, attack)
    assert summary["result"] == "flight complete", _lines(c)
    assert summary["pose_reinits"] == 0 and tx.not_from_peer > 20


def test_the_udpin_server_takes_only_the_vehicles_system_as_its_peer():
    port = _free_port()
    tx = MavutilTransport.open(f"udpin:127.0.0.1:{port}", peer_system=1)
    other, mav42 = _stranger(system=42)
    vehicle, mav1 = _stranger(system=1)
    try:
        other.sendto(_frame(mav42, mav42.heartbeat_encode(2, 12, 0, 0, 3, 3)), ("127.0.0.1", port))
        assert tx.recv(2.0)  # handed on (the link end refuses it: foreign_system)...
        assert tx.remote is None  # ...but system 42 is no peer of a client of system 1
        vehicle.sendto(_frame(mav1, mav1.heartbeat_encode(2, 12, 0, 0, 3, 3)), ("127.0.0.1", port))
        assert tx.recv(2.0) and tx.remote == vehicle.getsockname()
        other.sendto(_frame(mav42, mav42.heartbeat_encode(2, 12, 0, 0, 3, 3)), ("127.0.0.1", port))
        assert tx.recv(1.0) == b"" and tx.not_from_peer == 1
        assert tx.gate.refused == {"other_system": 2}
    finally:
        for s in (tx, other, vehicle):
            s.close()


def test_udpout_receives_only_from_its_remote():
    server = UdpTransport.open()
    client = MavutilTransport.open(f"udpout:127.0.0.1:{server.local_address[1]}")
    stranger, mav = _stranger()
    ground = LinkEnd.ground(thrust_scale=None)
    try:
        client.send(ground.pack_heartbeat(6, 8, 0, 0, 4))
        assert server.recv(2.0)  # the server's peer is the client
        port = client.local_address[1]
        stranger.sendto(_frame(mav, mav.heartbeat_encode(2, 12, 0, 0, 3, 3)), ("127.0.0.1", port))
        server.send(b"reply")
        assert client.recv(2.0) == b"reply"
        assert client.recv(0.3) == b""  # the stranger's datagram never arrives
    finally:
        for s in (server, client, stranger):
            s.close()


# --- the flight's result tells the truth ---------------------------------------------


def _ess(v, state):
    v.send(bytes(v.mav.extended_sys_state_encode(0, state).pack(v.mav)))


def test_a_vehicle_that_lands_unasked_ends_the_flight_as_grounded(vehicle_factory):  # noqa: F811
    def script(v, t):
        if v.offboard_at:
            since = time.monotonic() - v.offboard_at
            _ess(v, 2 if since < 0.8 else 1)  # IN_AIR, then ON_GROUND ("Landing detected")

    v = vehicle_factory(script=script)
    c, summary = _flight(v, duration_s=5.0)
    assert summary["result"] == "grounded" and summary["exit_code"] == EXIT_CODES["grounded"] == 9
    assert summary["flight_s"] < 4.0
    assert "reports on the ground after lift-off" in _lines(c)


def test_a_vehicle_that_disarms_in_flight_ends_it_as_grounded(vehicle_factory):  # noqa: F811
    def script(v, t):
        if v.offboard_at and time.monotonic() - v.offboard_at > 0.5:
            v.base_mode = 0  # disarmed (PX4 disarms after landing)

    v = vehicle_factory(script=script)
    c, summary = _flight(v, duration_s=5.0)
    assert summary["result"] == "grounded", _lines(c)
    assert "disarmed during the flight" in _lines(c)


def test_a_vehicle_still_on_the_ground_at_the_end_is_grounded(vehicle_factory):  # noqa: F811
    v = vehicle_factory(script=lambda v, t: _ess(v, 1))
    c, summary = _flight(v, duration_s=1.0)
    assert summary["result"] == "grounded" and "never took off" in _lines(c)


def test_a_second_pose_feed_ends_the_flight_as_pose_jumps(vehicle_factory):  # noqa: F811
    """Poses 2 m high, stamped 60 ms ahead, got through (from the vehicle's
    own address): the estimate followed them (one re-initialisation) while the
    vehicle's own poses were refused as older, and the flight ended "complete"."""
    mocap = LinkEnd.mocap(system_id=1, component_id=1, peer_system=255)

    def second_feed(v, us):  # right after each of the vehicle's own poses (100 Hz)
        if v.offboard_at and time.monotonic() - v.offboard_at > 0.3:
            v.send(mocap.pack_mocap(us + 60_000, (0.0, 0.0, 3.0), (1, 0, 0, 0)))

    v = vehicle_factory(after_mocap=second_feed)
    c, summary = _flight(v, duration_s=5.0)
    assert summary["result"] == "pose_jumps", _lines(c)
    assert summary["exit_code"] == EXIT_CODES["pose_jumps"] == 10
    assert "two pose feeds interleave" in _lines(c) and summary["flight_s"] < 4.0


@pytest.mark.parametrize("back", [True, False])
def test_a_pose_feed_that_jumps_twice_ends_the_flight_as_pose_jumps(vehicle_factory, back):  # noqa: F811
    """The feed jumps 10 m up and, with ``back``, down again: the estimate is
    re-initialised each time; once may be a real jump, twice is not a flight. (10 m:
    no motion at the gate's 10 m/s explains it, even after a stall of the sender.)"""

    def position(v):
        since = time.monotonic() - v.offboard_at if v.offboard_at else 0.0
        up = 0.5 < since and (not back or since < 1.5)
        return (0.0, 0.0, 11.0 if up else 1.0)

    v = vehicle_factory(mocap_position=position)
    c, summary = _flight(v, duration_s=3.0)
    if back:
        assert summary["result"] == "pose_jumps", _lines(c)
        assert summary["pose_reinits"] == 2 and "re-initialised 2 times" in _lines(c)
    else:
        assert summary["result"] == "flight complete", _lines(c)
        assert summary["pose_reinits"] == 1


def _flight(vehicle: FakeVehicle, **opt) -> tuple[ControlClient, dict]:
    """Fly against ``vehicle`` until the flight ends; the client and its summary."""
    c, tx = _client(vehicle, **opt)
    try:
        return c, c.run(lambda: False)
    finally:
        tx.close()


def _refused(vehicle: FakeVehicle, match: str, **opt) -> pytest.ExceptionInfo:
    """Fly against ``vehicle``: the flight must end with a ClientError matching ``match``."""
    c, tx = _client(vehicle, **opt)
    try:
        with pytest.raises(ClientError, match=match) as e:
            c.run(lambda: False)
    finally:
        tx.close()
    return e


def _client(vehicle: FakeVehicle, **opt) -> tuple[ControlClient, UdpTransport]:
    tx = UdpTransport.open(remote=("127.0.0.1", vehicle.port))
    sc = load_scenario("hover", {})
    opts = ClientOptions(**{"lockstep": "off", "autopilot": "px4", **opt})
    return ControlClient(sc, tx, options=opts, out=io.StringIO()), tx


# --- the ground keeps its ports without motion capture ------------------------------


class _MocapPort(threading.Thread):
    """A physics back-end's motion-capture port: a server that answers one peer
    (:class:`PeerGate`, unsigned, as ``flypend physics`` has it) and sends it 100 Hz
    poses stamped with its own clock until ``quiet`` is set (a motion-capture outage)."""

    def __init__(self, peer_timeout_s: float) -> None:
        super().__init__(daemon=True)
        self.udp = UdpTransport.open(gate=PeerGate(FrameCheck(None), peer_timeout_s))
        self.quiet = threading.Event()
        self.end = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
        self.stop = threading.Event()
        self.heartbeats: list[tuple[float, tuple[str, int]]] = []  # (time, sender)
        self.peers: list[tuple[str, int]] = []

    def run(self) -> None:
        t0 = time.monotonic()
        next_pose = 0.0
        while not self.stop.is_set():
            got = self.udp.recv_datagram(0.002)
            if got is not None and got[1].from_peer:
                self.heartbeats.append((time.monotonic(), self.udp.remote))
            if self.udp.remote is not None and (
                not self.peers or self.peers[-1] != self.udp.remote
            ):
                self.peers.append(self.udp.remote)
            t = time.monotonic() - t0
            if t >= next_pose and not self.quiet.is_set():
                self.udp.send(self.end.pack_mocap(int(t * 1e6), (0.0, 0.0, 1.0), (1, 0, 0, 0)))
                next_pose = t + 0.01

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5)
        self.udp.close()


def test_a_stranger_on_the_mocap_port_cannot_keep_it_from_the_ground(vehicle_factory):  # noqa: F811
    """--tick-clock stamps: the ground ticks only on pose stamps. The poses stop (an
    outage) and a stranger copying system 255 keeps sending to the mocap port: while the
    ground is heard the port refuses it, and the ground's heartbeat, on its own clock (it
    used to go out only from a tick: no poses, no tick, no heartbeat), keeps it heard past
    the port's peer timeout (1.5 s here; a heartbeat a second)."""
    port = _MocapPort(peer_timeout_s=1.5)
    port.start()
    stranger, mav = _stranger(system=255, component=190)
    taken = []
    hb = _frame(mav, mav.heartbeat_encode(6, 8, 0, 0, 4))

    def script(v, t):
        if v.offboard_at and time.monotonic() - v.offboard_at > 0.5:
            if not taken:
                port.quiet.set()
                taken.append(time.monotonic())
            stranger.sendto(hb, ("127.0.0.1", port.udp.local_address[1]))

    v = vehicle_factory(script=script, mocap_for_s=-1.0)  # no poses on the radio
    radio = UdpTransport.open(remote=("127.0.0.1", v.port))
    mocap = MavutilTransport.open(f"udpout:127.0.0.1:{port.udp.local_address[1]}")
    opts = ClientOptions(lockstep="off", autopilot="px4", duration_s=6.0, tick_clock="stamps")
    c = ControlClient(load_scenario("hover", {}), radio, mocap, options=opts, out=io.StringIO())
    ground = mocap.local_address[1]
    try:
        with pytest.raises(ClientError, match="no motion-capture stamp"):
            c.run(lambda: False)
        quiet_for = time.monotonic() - taken[0]
    finally:
        v.stop.set()
        v.join(timeout=5)
        for s in (radio, mocap, stranger):
            s.close()
        port.close()
    assert taken and quiet_for > 2.0  # longer than the port's peer timeout
    assert [p[1] for p in port.peers] == [ground], port.peers
    assert port.udp.gate.refused.get("other_address", 0) > 0
    back = [t for t, peer in port.heartbeats if t > taken[0] and peer[1] == ground]
    assert len(back) >= 2, _lines(c)  # the ground's heartbeats, with no pose


def test_lockstep_heartbeats_go_on_without_barriers(vehicle_factory):  # noqa: F811
    stopped = []

    def barriers(v, t):  # 50 barriers a second for 1.5 s, then none
        if t < 1.5:
            k = int(t / 0.02)
            if k != getattr(v, "k", -1):
                v.k = k
                v.send(bytes(v.mav.timesync_encode(0, k * 20_000_000).pack(v.mav)))
        elif not stopped:
            stopped.append(time.monotonic())

    v = vehicle_factory(base_mode=MAV_MODE_FLAG_HIL_ENABLED, script=barriers)
    c, tx = _client(v, duration_s=60.0, lockstep="on")
    try:
        summary = c.run(lambda: bool(stopped) and time.monotonic() - stopped[0] > 3.5)
    finally:
        tx.close()
    assert summary["lockstep"] and summary["result"] == "interrupted", _lines(c)
    after = [t for t in v.heartbeats if t > stopped[0] + 0.5]
    assert len(after) >= 2  # 1 Hz of wall time, no tick needed


# --- Ctrl-C or SIGTERM before the first pose -----------------------------------------


@pytest.mark.parametrize(
    ("there", "sig"),
    [("nobody", signal.SIGINT), ("nobody", signal.SIGTERM), ("heartbeat", signal.SIGTERM)],
)
def test_a_signal_before_the_first_pose_is_interrupted_exit_0(vehicle_factory, there, sig):  # noqa: F811
    env = {**os.environ, "MAVLINK20": "1"}
    if there == "heartbeat":  # heartbeats, never a pose
        port, wait_for = vehicle_factory(mocap_for_s=-1.0).port, "autopilot: component 1/1"
    else:
        port, wait_for = _free_port(), "waiting for the vehicle"
    ctl = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "control", "--connect",
         f"udpout:127.0.0.1:{port}", "--wait", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    try:
        seen = []
        for line in ctl.stdout:
            seen.append(line)
            if wait_for in line:
                break
        assert ctl.poll() is None, "".join(seen)
        ctl.send_signal(sig)
        out, _ = ctl.communicate(timeout=30)  # generous: not a timing assert
    finally:
        if ctl.poll() is None:
            ctl.kill()
            ctl.wait()
    out = "".join(seen) + out
    assert ctl.returncode == EXIT_CODES["interrupted"] == 0, out[-3000:]
    assert "Traceback" not in out and "stopping before the setpoint stream started" in out
    line = next(ln for ln in out.splitlines() if ln.startswith("control stats "))
    stats = json.loads(line[len("control stats ") :])
    assert stats["result"] == "interrupted" and stats["ticks"] == 0


# --- signing against real autopilot links ---------------------------------------------

KEY = bytes(range(1, 33))


def _ardupilot_signing(v, m):
    """What ArduPilot does with SETUP_SIGNING (libraries/GCS_MAVLink/GCS_Signing.cpp):
    store the key, sign from 60 s past its initial time stamp, refuse it when armed."""
    if m.get_type() != "SETUP_SIGNING" or v.base_mode & 128:
        return
    key = bytes(m.secret_key)
    v.mav.signing.secret_key = key
    v.mav.signing.link_id = 0
    v.mav.signing.timestamp = m.initial_timestamp + 60 * 100_000
    v.mav.signing.sign_outgoing = True
    v.mocap = LinkEnd.mocap(
        system_id=1,
        component_id=1,
        peer_system=255,
        signing=SigningConfig(key, 0, m.initial_timestamp, clock=time.time),
    )


def test_setup_signing_installs_the_key_then_flies_signed(vehicle_factory):  # noqa: F811
    v = vehicle_factory(on_message=_ardupilot_signing)
    c, summary = _flight(v, duration_s=1.0, signing_key=KEY, setup_signing=True)
    assert summary["result"] == "flight complete", _lines(c)
    assert "the vehicle signs with the key: installed" in _lines(c)
    assert v.mav.signing.secret_key == KEY
    # everything the flight took was signed and verified (the unsigned frames of the
    # vehicle before it had the key were the set-up's)
    assert summary["mocap_rx"]["delivered"] > 50 and summary["mocap_rx"]["rejected"] == 0
    assert summary["radio_rx"]["delivered"] > 20 and summary["radio_rx"]["rejected"] == 0


def test_a_key_against_an_unsigned_px4_is_a_one_line_error(vehicle_factory):  # noqa: F811
    v = vehicle_factory()  # PX4 1.17: no signing at all
    e = _refused(v, "unsigned frames only.*PX4 1.17 has no", signing_key=KEY, wait_s=60.0)
    assert "\n" not in str(e.value) and e.value.result == "error"
    assert "no HEARTBEAT" not in str(e.value)  # said at once, not after --wait


def test_setup_signing_against_px4_says_it_has_no_signing(vehicle_factory):  # noqa: F811
    v = vehicle_factory()
    why = "PX4 1.17 has no MAVLink 2 signing"
    _refused(v, why, signing_key=KEY, setup_signing=True, wait_s=2.0)


def test_setup_signing_refuses_an_armed_vehicle(vehicle_factory):  # noqa: F811
    v = vehicle_factory(base_mode=128, on_message=_ardupilot_signing)
    why = "armed; it takes a key only disarmed"
    _refused(v, why, signing_key=KEY, setup_signing=True, wait_s=5.0)
    assert not v.mav.signing.sign_outgoing


# --- the vehicle's state only from its autopilot component ----------------------------

SCALE = ThrustScale(20.0)


class _Ctl:
    """A controller that records the samples it is given."""

    def __init__(self) -> None:
        self.samples = []

    def reset(self) -> None:
        self.samples.clear()

    def observe(self, sample) -> None:
        self.samples.append(sample)

    def step(self, t):
        raise AssertionError("not ticked here")

    def diagnostics(self):
        return {}


def _feed(node: GroundNode, frames: list[bytes], framing: str, t: float) -> None:
    if framing == "datagram":
        for f in frames:
            node.receive_radio(t, f)
    else:  # a TCP stream (ArduCopter's serial 0) cuts frames anywhere
        data = b"".join(frames)
        for i in range(0, len(data), 7):
            node.receive_radio(t, data[i : i + 7])


@pytest.mark.parametrize("framing", ["datagram", "stream"])
def test_the_vehicle_state_comes_only_from_its_autopilot_component(framing):
    """ArduCopter 1/1 in GUIDED_NOGPS, armed, in the air; system 1 component 2 (what a
    stranger on ArduCopter's TCP 5762 sends, routed to the ground's link) says it
    landed, disarmed, left the mode and refused it, in real frames."""
    ap, other = apm.MAVLink(None, 1, 1), apm.MAVLink(None, 1, 2)
    ctl = _Ctl()
    node = GroundNode(
        ctl,
        LinkEnd.ground(thrust_scale=SCALE, framing=framing),
        LinkEnd.mocap(system_id=255, component_id=190, peer_system=1),
        request_arm=True,
        offboard_mode=ARDUPILOT_GUIDED_NOGPS,
        pose_source="vehicle",
    )
    own = [
        _frame(ap, ap.heartbeat_encode(2, 3, 129, 20, 4, 3)),  # armed, GUIDED_NOGPS
        _frame(ap, ap.extended_sys_state_encode(0, 2)),  # IN_AIR
        _frame(ap, ap.statustext_encode(4, b"EKF3 IMU0 is using GPS")),
    ]
    _feed(node, own, framing, 1.0)
    assert node.vehicle_offboard and node.vehicle_armed and node.landed_state == 2
    assert node.last_reason == "EKF3 IMU0 is using GPS"
    strange = [
        _frame(other, other.heartbeat_encode(2, 3, 1, 5, 3, 3)),  # LOITER, disarmed
        _frame(other, other.command_ack_encode(176, 2, 0, 0, 255, 190)),  # set mode DENIED
        _frame(other, other.extended_sys_state_encode(0, 1)),  # ON_GROUND
        _frame(other, other.param_value_encode(b"MOT_THST_HOVER", 0.9, 9, 1, 0)),
        _frame(other, other.local_position_ned_encode(1000, 0, 0, -3.0, 0, 0, 0)),
        _frame(other, other.attitude_quaternion_encode(1000, 1, 0, 0, 0, 0, 0, 0)),
        _frame(other, other.statustext_encode(2, b"PreArm: Motors Emergency Stopped")),
    ]
    _feed(node, strange, framing, 2.0)
    assert node.vehicle_offboard and node.vehicle_armed and node.landed_state == 2
    assert node.refusal is None and node.params == {} and ctl.samples == []
    assert node.last_reason == "EKF3 IMU0 is using GPS"  # no stranger's text as a reason
    assert node.vehicle_heartbeat.component_id == 1
    assert node.ignored == {
        "1/2 HEARTBEAT": 1, "1/2 COMMAND_ACK": 1, "1/2 STATUSTEXT": 1,
    }  # fmt: skip
    assert node.radio.stats.rejected_reasons == {"foreign_component": 4}
    texts = [text for _t, text in node.events]
    assert any(t.startswith("HEARTBEAT from 1/2, not the autopilot") for t in texts)
    assert (
        "STATUSTEXT from 1/2, not the autopilot: CRITICAL: PreArm: Motors Emergency Stopped "
        "(ignored)" in texts
    )
    assert not any(t.startswith("STATUSTEXT CRITICAL") for t in texts)
    # the autopilot's own pose is taken
    pose = [
        _frame(ap, ap.local_position_ned_encode(2000, 0, 0, -1.0, 0, 0, 0)),
        _frame(ap, ap.attitude_quaternion_encode(2000, 1, 0, 0, 0, 0, 0, 0)),
    ]
    _feed(node, pose, framing, 3.0)
    assert len(ctl.samples) == 1 and ctl.samples[0].position[2] == pytest.approx(1.0)


def test_a_named_vehicle_component_is_the_only_autopilot():
    ap, comp1 = apm.MAVLink(None, 1, 2), apm.MAVLink(None, 1, 1)
    node = GroundNode(
        _Ctl(),
        LinkEnd.ground(thrust_scale=SCALE, vehicle_component=2),
        LinkEnd.mocap(system_id=255, component_id=190, peer_system=1),
        request_arm=True,
        vehicle_component=2,
    )
    node.receive_radio(0.0, _frame(comp1, comp1.heartbeat_encode(2, 12, 128, OFFBOARD, 4, 3)))
    assert node.vehicle_heartbeat is None and not node.vehicle_armed
    node.receive_radio(0.1, _frame(ap, ap.heartbeat_encode(2, 12, 128, OFFBOARD, 4, 3)))
    assert node.vehicle_heartbeat.component_id == 2 and node.vehicle_armed
    assert node.radio.peer_component == 2  # commands go to it


def test_a_heartbeat_of_another_component_does_not_end_the_flight(vehicle_factory):  # noqa: F811
    """On loopback: one HEARTBEAT of 1/2 (ArduCopter routes what
    arrives on its TCP 5762 to the ground's link) used to give "left offboard", exit 7."""
    other = apm.MAVLink(None, 1, 2)
    sent = []

    def script(v, t):
        if v.offboard_at and not sent and time.monotonic() - v.offboard_at > 0.3:
            v.send(_frame(other, other.heartbeat_encode(2, 12, 0, LOITER, 3, 3)))
            sent.append(t)

    v = vehicle_factory(script=script)
    c, summary = _flight(v, duration_s=1.5)
    assert sent and summary["result"] == "flight complete", _lines(c)
    assert summary["other_components"] == {"1/2 HEARTBEAT": 1}
    assert summary["autopilot_component"] == 1
