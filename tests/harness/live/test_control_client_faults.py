"""flypend control against a misbehaving vehicle: refusals, stamps, barriers, silence, signals.

The vehicle here is a thread (or a process) on a loopback UDP socket that packs real
frames with pymavlink's ardupilotmega dialect, with the values ArduCopter and PX4 send.
"""

from __future__ import annotations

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
from fakes import NullTransport
from pymavlink.dialects.v20 import ardupilotmega as apm

from flypend.harness.live.control_client import (
    EXIT_CODES,
    ClientError,
    ClientOptions,
    ControlClient,
    GroundClock,
)
from flypend.harness.scenario import load_scenario
from flypend.link.codec import LinkEnd
from flypend.link.transport import UdpTransport


class FakeVehicle(threading.Thread):
    """A PX4-like vehicle: heartbeats, 100 Hz mocap, scripted answers to commands.

    Parameters
    ----------
    answers : dict
        MAV_CMD -> (MAV_RESULT, STATUSTEXT or None) sent before the ACK, or a
        function of the COMMAND_LONG that returns that pair.
    heartbeat_for_s : float
        Stop sending heartbeats (but not mocap) after this long.
    send_to : (str, int) or None
        Send there from the start, as PX4 does to its offboard port (a client on
        ``udpin:``); None: answer whoever sent last (a client on ``udpout:``).
    script : callable or None
        ``script(vehicle, t)`` once per loop, ``t`` [s] since the start: more frames
        or state changes (``vehicle.send``, ``vehicle.base_mode``, ...).
    after_mocap : callable or None
        ``after_mocap(vehicle, time_usec)`` right after each pose is sent.
    mocap_position : callable or None
        ``mocap_position(vehicle)``: the pose's position in O [m]; None: (0, 0, 1).
    on_message : callable or None
        ``on_message(vehicle, m)`` for every message received (pymavlink's).
    """

    def __init__(
        self,
        answers=None,
        heartbeat_for_s=1e9,
        base_mode=0,
        mocap_stamps=None,
        mocap_for_s=1e9,
        offboard_for_s=1e9,
        with_marker=False,
        send_to=None,
        script=None,
        after_mocap=None,
        mocap_position=None,
        on_message=None,
    ):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.port = self.sock.getsockname()[1]
        self.mav = apm.MAVLink(None, 1, 1)
        self.mav.robust_parsing = True
        self.mocap = LinkEnd.mocap(system_id=1, component_id=1, peer_system=255)
        self.answers = answers or {}
        self.heartbeat_for_s = heartbeat_for_s
        self.base_mode = base_mode
        self.mocap_stamps = mocap_stamps or (lambda t: t)
        self.mocap_for_s = mocap_for_s
        self.offboard_for_s = offboard_for_s
        self.with_marker = with_marker
        self.custom_mode = 0x03040000  # AUTO.LOITER
        self.offboard_at = None
        self.peer = send_to
        self.script = script
        self.after_mocap = after_mocap
        self.mocap_position = mocap_position or (lambda v: (0.0, 0.0, 1.0))
        self.on_message = on_message
        self.heartbeats: list[float] = []  # arrival times of the ground's [s, monotonic]
        self.stop = threading.Event()
        self.commands: list[int] = []

    def _send(self, frame: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(frame, self.peer)

    send = _send

    def run(self) -> None:
        t0 = time.monotonic()
        next_hb = next_mocap = 0.0
        while not self.stop.is_set():
            try:
                data, self.peer = self.sock.recvfrom(65535)
                for m in self.mav.parse_buffer(data) or []:
                    if self.on_message is not None:
                        self.on_message(self, m)
                    if m.get_type() == "HEARTBEAT":
                        self.heartbeats.append(time.monotonic())
                    if m.get_type() == "COMMAND_LONG":
                        self.commands.append(m.command)
                        answer = self.answers.get(m.command, (0, None))
                        result, text = answer(m) if callable(answer) else answer
                        if text:
                            self._send(bytes(self.mav.statustext_encode(2, text).pack(self.mav)))
                        if result == 0 and m.command == 400:
                            self.base_mode = 128 if m.param1 == 1 else 0
                        if result == 0 and m.command == 176 and m.param2 == 6:
                            self.custom_mode = 6 << 16  # PX4 OFFBOARD
                            self.offboard_at = time.monotonic()
                        ack = self.mav.command_ack_encode(m.command, result, 0, 0, 255, 190)
                        self._send(bytes(ack.pack(self.mav)))
            except (TimeoutError, BlockingIOError):
                pass
            t = time.monotonic() - t0
            if self.script is not None:
                self.script(self, t)
            if self.offboard_at and time.monotonic() - self.offboard_at > self.offboard_for_s:
                self.custom_mode = 0x03040000  # the pilot took over: AUTO.LOITER
            if t >= next_hb and t < self.heartbeat_for_s:
                hb = self.mav.heartbeat_encode(2, 12, self.base_mode, self.custom_mode, 3, 3)
                self._send(bytes(hb.pack(self.mav)))
                next_hb = t + 0.1
            since = time.monotonic() - self.offboard_at if self.offboard_at else 0.0
            if t >= next_mocap and since < self.mocap_for_s:
                stamp = self.mocap_stamps(t)
                us = int(stamp * 1e6)
                frame = self.mocap.pack_mocap(us, self.mocap_position(self), (1, 0, 0, 0))
                if self.with_marker:  # one capture, one datagram (as flypend's mocap sends)
                    frame += self.mocap.pack_marker(us, (0.0, 0.0, 0.0), 0)
                self._send(frame)
                if self.after_mocap is not None:
                    self.after_mocap(self, us)
                next_mocap = t + 0.01

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5)
        self.sock.close()


@pytest.fixture
def vehicle_factory():
    made = []

    def make(**kw):
        v = FakeVehicle(**kw)
        v.start()
        made.append(v)
        return v

    yield make
    for v in made:
        v.close()


def _client(vehicle: FakeVehicle, **opt) -> tuple[ControlClient, UdpTransport]:
    import io

    tx = UdpTransport.open(remote=("127.0.0.1", vehicle.port))
    sc = load_scenario("hover", {})
    opts = ClientOptions(lockstep="off", autopilot="px4", **opt)
    return ControlClient(sc, tx, options=opts, out=io.StringIO()), tx


def test_a_temporarily_rejected_arm_is_retried_then_fails_with_the_reason(vehicle_factory):
    v = vehicle_factory(answers={400: (1, b"Arming denied: throttle too high")})
    c, tx = _client(v, wait_s=1.5)
    try:
        with pytest.raises(ClientError, match="TEMPORARILY_REJECTED: Arming denied") as e:
            c.run(lambda: False)
    finally:
        tx.close()
    assert e.value.result == "refused" and EXIT_CODES["refused"] == 4
    assert "\n" not in str(e.value)
    assert v.commands.count(400) >= 2  # retried while temporarily rejected


def test_a_denied_mode_change_fails_at_once(vehicle_factory):
    v = vehicle_factory(answers={176: (2, b"Mode not available")})
    c, tx = _client(v, wait_s=20.0)
    try:
        with pytest.raises(ClientError, match="set mode DENIED: Mode not available"):
            c.run(lambda: False)
    finally:
        tx.close()


def test_a_mode_change_denied_by_a_vehicle_that_just_disarmed_arms_it_again(vehicle_factory):
    # armed in the air (landing after an earlier flight), it touches down and disarms
    # between its last armed HEARTBEAT and the OFFBOARD request, which it DENIES as
    # disarmed (the flypend SITL does, as PX4 wants an armed vehicle for OFFBOARD)
    v = vehicle_factory(base_mode=128)

    def set_mode(m):
        if v.commands.count(176) == 1:
            v.base_mode = 0
            return (2, None)  # MAV_RESULT_DENIED
        return (0, None) if v.base_mode & 128 else (2, None)

    v.answers = {176: set_mode}
    c, tx = _client(v, duration_s=1.0, wait_s=20.0)
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert summary["result"] == "flight complete"
    assert v.commands.index(400) > v.commands.index(176)  # armed again after the denial
    texts = [text for _t, text in c.ground.events]
    assert "set mode DENIED while disarmed; arming again" in texts


def test_a_mode_change_denied_while_armed_fails_within_a_heartbeat(vehicle_factory):
    v = vehicle_factory(base_mode=128, answers={176: (2, b"Mode not available")})
    c, tx = _client(v, wait_s=20.0)
    try:
        with pytest.raises(ClientError, match="set mode DENIED: Mode not available") as e:
            c.run(lambda: False)
    finally:
        tx.close()
    assert e.value.result == "refused" and v.commands.count(400) == 0


def test_a_silent_vehicle_ends_the_flight_as_vehicle_lost(vehicle_factory):
    v = vehicle_factory(heartbeat_for_s=1.0, answers={400: (1, b"not yet")})
    c, tx = _client(v, wait_s=60.0, heartbeat_timeout_s=0.5)
    try:
        with pytest.raises(ClientError, match="no HEARTBEAT") as e:
            c.run(lambda: False)
    finally:
        tx.close()
    assert e.value.result == "vehicle_lost" and EXIT_CODES["vehicle_lost"] != 0


def test_mocap_lost_to_the_end_is_no_mocap(vehicle_factory):
    v = vehicle_factory(mocap_for_s=0.5)  # after OFFBOARD
    c, tx = _client(v, duration_s=2.0)
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert summary["result"] == "no_mocap" and summary["exit_code"] == EXIT_CODES["no_mocap"]
    assert summary["final_mode"] == "NO_MOCAP"


def test_leaving_offboard_is_left_offboard(vehicle_factory):
    v = vehicle_factory(offboard_for_s=0.5)
    c, tx = _client(v, duration_s=5.0)
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert summary["result"] == "left_offboard" and summary["exit_code"] == 7


def test_a_flight_against_a_well_behaved_vehicle_is_complete(vehicle_factory):
    v = vehicle_factory()
    c, tx = _client(v, duration_s=1.0)
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert summary["result"] == "flight complete" and summary["exit_code"] == 0
    assert summary["mocap_rx"]["mean_stamp_age_s"] == pytest.approx(0.010, abs=0.01)


@pytest.mark.parametrize("lost", [False, True])
def test_the_tick_log_appears_whole_when_the_client_ends(vehicle_factory, tmp_path, lost):
    """During the flight only a hidden temporary file exists beside ``--log``; at the
    end, a normal one or vehicle_lost, the log holds the header and a row per tick."""
    from flypend.harness.core.flight_log import CONTROL_LOG_COLUMNS

    log = tmp_path / "control.csv"
    kw = {"heartbeat_for_s": 1.5} if lost else {}
    v = vehicle_factory(**kw)
    c, tx = _client(
        v, duration_s=1.0 if not lost else 30.0, log_path=str(log), heartbeat_timeout_s=0.5
    )
    seen = []

    def should_stop() -> bool:
        if c.ticks:
            seen.append((log.exists(), [p.name for p in tmp_path.iterdir()]))
        return False

    try:
        if lost:
            with pytest.raises(ClientError, match="no HEARTBEAT"):
                c.run(should_stop)
        else:
            assert c.run(should_stop)["result"] == "flight complete"
    finally:
        tx.close()
    assert seen and all(not exists for exists, _ in seen)
    assert all(
        len(names) == 1 and names[0].startswith(".control.csv.") and names[0].endswith(".tmp")
        for _, names in seen
    )
    assert [p.name for p in tmp_path.iterdir()] == ["control.csv"]
    rows = log.read_text().splitlines()
    assert rows[0].split(",") == list(CONTROL_LOG_COLUMNS)
    assert len(rows) == 1 + c.ticks and c.ticks > 0


def test_a_pending_file_never_leaves_a_partial_file_at_its_name(tmp_path):
    from flypend.harness.results import PendingFile

    out = tmp_path / "sub" / "a.csv"
    out.parent.mkdir()
    out.write_text("old")
    with pytest.raises(RuntimeError), PendingFile(out) as f:
        f.file.write("new, half")
        raise RuntimeError("crash")
    assert out.read_text() == "old" and os.listdir(out.parent) == ["a.csv"]
    f = PendingFile(out, binary=True)
    f.file.write(b"x" * 10)
    assert out.read_text() == "old"
    f.commit()
    assert out.read_bytes() == b"x" * 10 and os.listdir(out.parent) == ["a.csv"]
    assert (out.stat().st_mode & 0o777) == (0o666 & ~_umask())


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_ground_clock_refuses_a_jump_ahead_and_resyncs_after_a_jump_back():
    c = GroundClock(0.0)
    for k in range(100):  # 100 Hz, stamps = arrival + 50 s
        assert c.observe(50.0 + 0.01 * k, 0.01 * k)
    g = c.ground(1.0)
    assert not c.observe(60.0 + 1.0, 1.0)  # one sample stamped +10 s
    assert c.refused == {"ahead": 1} and c.ground(1.0) == pytest.approx(g)
    # the sender's clock jumps 5 s back and stays there
    grounds = []
    for k in range(100, 300):
        c.observe(45.0 + 0.01 * k, 0.01 * k)
        grounds.append(c.ground(0.01 * k))
    assert c.refused["back"] >= 90 and c.resyncs == 1
    assert all(b >= a for a, b in zip(grounds, grounds[1:], strict=False))  # never back
    assert c.observe(45.0 + 3.0, 3.0)  # accepted again: not latched
    assert c.ground(3.0) == pytest.approx(3.0 - 0.01, abs=0.02)


def test_ground_clock_follows_a_slow_sender_clock():
    c = GroundClock(0.0)
    for k in range(1000):  # the sender's clock runs 2 % slow
        assert c.observe(0.98 * 0.01 * k, 0.01 * k)
    # ground time stays within the slew of the newest stamps, not 0.2 s ahead of them
    assert c.ground(10.0) - 0.98 * 10.0 < 0.06


def test_an_implausible_barrier_is_refused_and_counted():
    import io

    c = ControlClient(
        load_scenario("hover", {}), NullTransport(), options=ClientOptions(), out=io.StringIO()
    )
    mav = apm.MAVLink(None, 1, 1)
    c._on_timesync(0, bytes(mav.timesync_encode(0, 2_000_000_000).pack(mav)))
    c._on_timesync(0, bytes(mav.timesync_encode(0, 2**63 - 1).pack(mav)))
    c._on_timesync(0, bytes(mav.timesync_encode(0, 2_020_000_000).pack(mav)))
    assert c.barriers_refused == 1 and c._barriers[0] == pytest.approx(2.02)


def test_a_barrier_may_step_on_by_the_wall_time_since_the_last(monkeypatch):
    """A SITL without commands runs its clock free at the wall clock's pace: its next
    barrier steps by the wall time since the last one, which is plausible; the same step
    at once is not."""
    import io

    from flypend.harness.live import control_client as cc

    wall = [100.0]
    monkeypatch.setattr(cc.time, "monotonic", lambda: wall[0])
    c = ControlClient(
        load_scenario("hover", {}), NullTransport(), options=ClientOptions(), out=io.StringIO()
    )
    mav = apm.MAVLink(None, 1, 1)
    c._on_timesync(0, bytes(mav.timesync_encode(0, 2_000_000_000).pack(mav)))
    c._on_timesync(0, bytes(mav.timesync_encode(0, 4_500_000_000).pack(mav)))
    assert c.barriers_refused == 1 and c._barriers[0] == pytest.approx(2.0)
    wall[0] += 1.6  # 1.6 s of wall time later, 2.5 s of vehicle time on: within 1 + 1.6 s
    c._on_timesync(0, bytes(mav.timesync_encode(0, 4_500_000_000).pack(mav)))
    assert c.barriers_refused == 1 and c._barriers[0] == pytest.approx(4.5)


def test_a_paused_reader_parks_after_queueing_what_it_read_and_leaves_the_socket():
    """The lockstep loop reads the socket itself once the reader parks: by then all the
    reader took is in the queue, and it takes nothing more until resumed."""
    import queue

    from flypend.harness.live.control_client import _Reader

    with UdpTransport.open() as rx, UdpTransport.open() as tx:
        tx.remote = rx.local_address
        q: queue.Queue = queue.Queue()
        r = _Reader(rx, 0, q)
        r.start()
        try:
            tx.send(b"one")
            assert q.get(timeout=60)[2] == b"one"
            r.pause()
            assert r.parked.wait(60)
            tx.send(b"two")
            assert rx.recv(60) == b"two" and q.empty()  # the socket's, not the reader's
            r.resume()
            assert not r.parked.is_set()
            tx.send(b"three")
            assert q.get(timeout=60)[2] == b"three"
        finally:
            r.stopped.set()
            r.join(timeout=60)


class _Hb:
    def __init__(self, base_mode: int) -> None:
        self.base_mode = base_mode


@pytest.mark.parametrize(
    ("base_mode", "taken"), [(apm.MAV_MODE_FLAG_HIL_ENABLED, True), (0, False)]
)
def test_a_barrier_read_with_the_first_heartbeat_is_taken_only_from_a_lockstep_vehicle(
    base_mode, taken
):
    """The heartbeat is in, the handshake has not yet decided lockstep (same batch): a
    lockstep SITL's barrier (HIL announced) counts; an autopilot's time-sync request does
    not."""
    import io

    c = ControlClient(
        load_scenario("hover", {}), NullTransport(), options=ClientOptions(), out=io.StringIO()
    )
    c.ground.vehicle_heartbeat = _Hb(base_mode)
    assert not c.lockstep
    mav = apm.MAVLink(None, 1, 1)
    c._on_timesync(0, bytes(mav.timesync_encode(0, 3_000_000_000).pack(mav)))
    assert (c._barriers[0] == pytest.approx(3.0)) is taken
    assert c.barriers_refused == 0


HOSTILE = r"""
import socket, sys, time
from pymavlink.dialects.v20 import ardupilotmega as apm
from flypend.link.codec import LinkEnd
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
print(sock.getsockname()[1], flush=True)
mav = apm.MAVLink(None, 1, 1)
mocap = LinkEnd.mocap(system_id=1, component_id=1, peer_system=255)
sock.settimeout(0.005)
peer = None
t0 = time.monotonic()
k = 0
while time.monotonic() - t0 < 60:
    try:
        _, peer = sock.recvfrom(65535)
    except (TimeoutError, BlockingIOError):
        pass
    if peer is None:
        continue
    k += 1
    mode = sys.argv[1]
    if mode == "lockstep":
        sock.sendto(bytes(mav.heartbeat_encode(2, 12, 32, 0, 3, 3).pack(mav)), peer)
        ts = 2**63 - 1 if k > 20 else k * 20_000_000
        sock.sendto(bytes(mav.timesync_encode(0, ts).pack(mav)), peer)
    else:
        sock.sendto(bytes(mav.heartbeat_encode(2, 12, 0, 0, 3, 3).pack(mav)), peer)
        stamp = time.monotonic() - t0 + (1e9 if k > 20 else 0.0)
        sock.sendto(mocap.pack_mocap(int(stamp * 1e6), (0, 0, 1), (1, 0, 0, 0)), peer)
    time.sleep(0.005)
"""


@pytest.mark.parametrize(
    ("mode", "sig"), [("lockstep", signal.SIGTERM), ("wallclock", signal.SIGINT)]
)
def test_control_stops_on_a_signal_whatever_the_vehicle_sends(mode, sig):
    env = {**os.environ, "MAVLINK20": "1"}
    veh = subprocess.Popen(
        [sys.executable, "-c", HOSTILE, mode], stdout=subprocess.PIPE, text=True, env=env
    )
    ctl = None
    try:
        port = int(veh.stdout.readline())
        ctl = subprocess.Popen(
            [sys.executable, "-m", "flypend.harness", "control", "--connect",
             f"udpout:127.0.0.1:{port}", "--duration", "60", "--wait", "60"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        seen = []
        for line in ctl.stdout:  # until the hostile stamps or barriers flow
            seen.append(line)
            if "will request" in line:
                break
        time.sleep(1.0)
        assert ctl.poll() is None, "".join(seen)
        ctl.send_signal(sig)
        out, _ = ctl.communicate(timeout=30)  # generous: not a timing assert
        assert ctl.returncode == EXIT_CODES["interrupted"], out[-2000:]
        stats = json.loads(
            next(ln for ln in out.splitlines() if ln.startswith("control stats"))[14:]
        )
        assert stats["result"] == "interrupted"
        if mode == "lockstep":
            assert stats["barriers_refused"] > 0
        else:
            assert stats["clock_refused"].get("ahead", 0) > 0
    finally:
        for p in (ctl, veh):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        veh.stdout.close()


def test_help_lists_every_exit_code():
    out = subprocess.run(
        [sys.executable, "-m", "flypend.harness", "control", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    for result, code in EXIT_CODES.items():
        assert f"{code:3d}  {result}:" in out, result


@pytest.mark.parametrize("speed", [0.5, 4.0])
def test_stamp_ticks_follow_simulated_time_at_any_speed(vehicle_factory, speed):
    """--tick-clock stamps: the tick at k P runs after the first pose stamped at or past
    k P and before the next one, every period once, whether the sender's time runs
    slower or faster than the wall."""
    v = vehicle_factory(mocap_stamps=lambda t: speed * t, with_marker=True)
    c, tx = _client(v, duration_s=1.0, tick_clock="stamps")
    seen: list[float] = []  # accepted pose stamps, ground time, in order of routing
    ticks: list[tuple[float, int]] = []  # (tick time, stamps seen before it)
    route, tick = c._route, c._tick

    def spy_route(arrival, idx, data):
        route(arrival, idx, data)
        g = c._stamp_ground()
        if g > -math.inf and (not seen or g != seen[-1]):
            seen.append(g)

    def spy_tick(g, hb):
        ticks.append((g, len(seen)))
        tick(g, hb)

    c._route, c._tick = spy_route, spy_tick
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert summary["result"] == "flight complete"
    k0 = round(ticks[0][0] / 0.02)
    assert [round(g / 0.02) for g, _ in ticks] == list(range(k0, k0 + len(ticks)))
    for g, n in ticks[1:]:  # the first tick follows the handshake's samples
        first_past = next(i for i, s in enumerate(seen) if s >= g - 1e-9)
        assert n == first_past + 1, (g, seen[max(0, n - 3) : n + 1])
    assert ticks[-1][0] - summary["offboard_at_s"] >= 1.0


def test_stamp_ticks_need_mocap_poses():
    with pytest.raises(ValueError, match="tick_clock stamps"):
        ClientOptions(tick_clock="stamps", pose_source="vehicle")
