"""``flypend forward-pose``: the pose into the autopilot's estimator as its own process.

The forwarder on a scripted clock (what it sends, when, and what it holds back), then
the command on loopback UDP against a stand-in motion capture and autopilot."""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from flypend.harness.live.forward_pose import (  # noqa: E402
    ForwardError,
    ForwardOptions,
    Pose,
    PoseForwarder,
)
from flypend.link import dialect  # noqa: E402
from flypend.link import frames as f  # noqa: E402
from flypend.link.codec import LinkEnd  # noqa: E402
from flypend.link.transport import UdpTransport  # noqa: E402

mav_mod = dialect.mavlink()
Q_NORTH = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class ScriptedPoses:
    """Poses arriving at given local times (the forwarder's wait advances the clock)."""

    name = "script"

    def __init__(self, clock: Clock, poses: list[Pose]) -> None:
        self.clock, self.poses, self.hellos = clock, list(poses), 0

    def next_pose(self, timeout_s: float) -> Pose | None:
        c = self.clock
        if self.poses and self.poses[0].arrival_s <= c.t + timeout_s:
            p = self.poses.pop(0)
            c.t = max(c.t, p.arrival_s)
            return p
        c.t += max(timeout_s, 1e-4)
        return None

    def hello(self) -> None:
        self.hellos += 1

    def close(self) -> None:
        pass


class Recorder:
    framing = "datagram"

    def __init__(self, clock: Clock) -> None:
        self.clock, self.sent, self.inbox = clock, [], []

    def send(self, data: bytes) -> None:
        self.sent.append((self.clock.t, data))

    def recv(self, timeout_s: float) -> bytes:
        return self.inbox.pop(0) if self.inbox else b""

    def messages(self, name: str | None = None):
        m = mav_mod.MAVLink(None)
        out = []
        for t, data in self.sent:
            for msg in m.parse_buffer(data) or ():
                if name is None or msg.get_type() == name:
                    out.append((t, msg))
        return out


def _walk(clock: Clock, t0: float, t1: float, rate: float = 200.0, lag: float = 0.005):
    """A vehicle moving east at 0.5 m/s, nose north, 1 m up; stamps on the sender's own
    clock (offset 1000 s), arriving ``lag`` after capture."""
    n = int((t1 - t0) * rate)
    return [
        Pose(1000.0 + t0 + k / rate, (0.5 * (t0 + k / rate), 2.0, 1.0), Q_NORTH,
             clock.t + t0 + k / rate + lag)
        for k in range(n)
    ]  # fmt: skip


def _forwarder(clock, poses, **kw):
    tx = Recorder(clock)
    end = LinkEnd.mocap(system_id=1, component_id=197, peer_system=1)
    out = io.StringIO()
    fwd = PoseForwarder(ScriptedPoses(clock, poses), tx, end, ForwardOptions(**kw), out, clock)
    return fwd, tx, out


def test_forwards_new_poses_at_the_rate_in_ned_with_body_velocity():
    clock = Clock()
    start = clock.t
    fwd, tx, out = _forwarder(clock, _walk(clock, 0.0, 3.0), autopilot="px4", rate_hz=50.0)
    summary = fwd.run(lambda: clock.t > start + 3.0, wait_s=1.0)
    odo = tx.messages("ODOMETRY")
    # 50 Hz of 200 Hz poses for 3 s, less the 20 ms before the velocity is known
    assert 140 <= len(odo) <= 151
    stamps = [m.time_usec for _, m in odo]
    assert stamps == sorted(set(stamps))  # each pose once, in order
    gaps = [b - a for (a, _), (b, _) in zip(odo, odo[1:], strict=False)]
    assert min(gaps) >= 0.02 - 1e-9  # never above the rate
    for _, m in odo:
        t = m.time_usec * 1e-6 - 1000.0
        assert (m.x, m.y, m.z) == pytest.approx((2.0, 0.5 * t, -1.0), abs=1e-5)  # NED
        assert list(m.q) == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)  # nose north
        # 0.5 m/s east = to the right of a north-facing body (FRD +y)
        assert (m.vx, m.vy, m.vz) == pytest.approx((0.0, 0.5, 0.0), abs=1e-4)
        assert (m.frame_id, m.child_frame_id, m.quality) == (20, 12, 100)
    assert summary["poses_sent"] == len(odo) and summary["result"] == "stopped"
    assert summary["skipped_no_velocity"] >= 1
    assert not tx.messages("SET_GPS_GLOBAL_ORIGIN")  # PX4: no origin
    hbs = tx.messages("HEARTBEAT")
    assert 3 <= len(hbs) <= 4
    assert all((m.type, m.get_srcComponent()) == (18, 197) for _, m in hbs)  # not a GCS
    assert "forward-pose stats" in out.getvalue()


def test_a_dropout_stops_the_stream_and_it_resumes():
    clock = Clock()
    start = clock.t
    poses = _walk(clock, 0.0, 1.0) + _walk(clock, 2.0, 3.0)
    fwd, tx, out = _forwarder(clock, poses, autopilot="px4", max_age_s=0.1)
    fwd.run(lambda: clock.t > start + 3.0, wait_s=1.0)
    times = [t - start for t, _ in tx.messages("ODOMETRY")]
    assert max(times[i + 1] - times[i] for i in range(len(times) - 1)) > 0.9  # the gap
    assert not [t for t in times if 1.1 < t < 2.0]  # nothing stale in the gap
    text = out.getvalue()
    assert "not forwarding" in text and "poses are back" in text


def test_a_backlog_after_a_stall_is_not_sent():
    """Poses captured at 0.5-0.58 s that arrive together at 0.7 s (a link stalled for
    0.2 s, within the 0.25 s offset window) are 0.12-0.2 s late against the poses
    before: none is sent; the fresh ones after are."""
    clock = Clock()
    start = clock.t
    on_time = _walk(clock, 0.0, 0.5, lag=0.001)
    backlog = [
        Pose(p.stamp_s, p.position_o, p.quat_o_flu, start + 0.7)
        for p in _walk(clock, 0.5, 0.58, lag=0.0)
    ]
    after = _walk(clock, 0.7, 1.5, lag=0.001)
    fwd, tx, _ = _forwarder(clock, on_time + backlog + after, autopilot="px4", max_age_s=0.1)
    fwd.run(lambda: clock.t > start + 1.5, wait_s=1.0)
    sent = [m.time_usec * 1e-6 - 1000.0 for _, m in tx.messages("ODOMETRY")]
    assert not [t for t in sent if 0.5 <= t < 0.6]
    assert [t for t in sent if t < 0.5] and [t for t in sent if t > 0.7]


def test_ardupilot_gets_its_origin_until_it_reports_one():
    clock = Clock()
    start = clock.t
    fwd, tx, out = _forwarder(clock, _walk(clock, 0.0, 4.0), autopilot="ardupilot")
    origin_reply = mav_mod.MAVLink(None, srcSystem=1, srcComponent=1)
    reply = origin_reply.gps_global_origin_encode(473977420, 85455940, 488000).pack(origin_reply)

    def stop() -> bool:
        if clock.t > start + 2.5 and not tx.inbox and not fwd.origin_confirmed:
            tx.inbox.append(bytes(reply))
        return clock.t > start + 4.0

    summary = fwd.run(stop, wait_s=1.0)
    origins = tx.messages("SET_GPS_GLOBAL_ORIGIN")
    assert 3 <= len(origins) <= 4  # once a second until confirmed
    _, m = origins[0]
    assert (m.latitude, m.longitude, m.altitude, m.target_system) == (
        473977420,
        85455940,
        488000,
        1,
    )
    assert summary["origin_confirmed"] and "EKF origin" in out.getvalue()


def test_messages_vision_and_mocap():
    clock = Clock()
    start = clock.t
    fwd, tx, _ = _forwarder(clock, _walk(clock, 0.0, 1.0), autopilot="ardupilot", message="vision")
    fwd.run(lambda: clock.t > start + 1.0, wait_s=1.0)
    vpe, vse = tx.messages("VISION_POSITION_ESTIMATE"), tx.messages("VISION_SPEED_ESTIMATE")
    assert vpe and vse and len(vpe) >= len(vse)
    _, m = vse[-1]
    assert (m.x, m.y, m.z) == pytest.approx((0.0, 0.5, 0.0), abs=1e-4)  # NED: east
    assert vpe[-1][1].yaw == pytest.approx(0.0, abs=1e-6)  # nose north
    clock = Clock()
    start = clock.t
    fwd, tx, _ = _forwarder(clock, _walk(clock, 0.0, 1.0), autopilot="ardupilot", message="mocap")
    fwd.run(lambda: clock.t > start + 1.0, wait_s=1.0)
    (_, m), *_ = tx.messages("ATT_POS_MOCAP")
    assert (m.x, m.z) == pytest.approx((2.0, -1.0), abs=1e-6)


def test_no_pose_within_wait_is_an_error():
    clock = Clock()
    fwd, _, out = _forwarder(clock, [], autopilot="px4")
    with pytest.raises(ForwardError, match="no pose from script within 0.5 s") as e:
        fwd.run(lambda: False, wait_s=0.5)
    assert e.value.result == "no_pose"
    assert '"result": "no_pose"' in out.getvalue()


def test_options_refuse_what_an_autopilot_does_not_take():
    with pytest.raises(ValueError, match="EKF2 does not fuse ATT_POS_MOCAP"):
        ForwardOptions(autopilot="px4", message="mocap")
    with pytest.raises(ValueError, match="LOCAL_FRD"):
        ForwardOptions(autopilot="ardupilot", frame="ned")
    with pytest.raises(ValueError, match="rate_hz"):
        ForwardOptions(rate_hz=0.0)
    with pytest.raises(ValueError, match="system_id"):
        ForwardOptions(system_id=0)


# --- the command on loopback ---------------------------------------------------------


class MocapServer(threading.Thread):
    """A stand-in for ``flypend physics``' mocap port: ATT_POS_MOCAP at 100 Hz to whoever
    sends it a valid frame, the truth fixed at ``position``."""

    def __init__(self, position) -> None:
        super().__init__(daemon=True)
        self.udp = UdpTransport.open()
        self.end = LinkEnd.mocap(system_id=1, component_id=197, peer_system=0)
        self.position, self.halt = position, threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.halt.is_set():
            self.udp.recv(0.01)
            t = time.monotonic() - t0
            self.udp.send(self.end.pack_mocap(int(t * 1e6), self.position, Q_NORTH))


def _cli(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flypend.harness.cli.main", "forward-pose", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_command_forwards_the_stream_to_the_autopilot():
    mocap = MocapServer((0.25, -0.5, 1.5))
    mocap.start()
    autopilot = UdpTransport.open()
    got = []
    halt = threading.Event()

    def listen() -> None:
        m = mav_mod.MAVLink(None)
        while not halt.is_set():
            data = autopilot.recv(0.05)
            got.extend(m.parse_buffer(data) or () if data else ())

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        r = _cli(
            "--connect", f"udpout:127.0.0.1:{autopilot.local_address[1]}",
            "--autopilot", "px4",
            "--mocap", f"udpout:127.0.0.1:{mocap.udp.local_address[1]}",
            "--duration", "2",
        )  # fmt: skip
    finally:
        halt.set()
        mocap.halt.set()
        th.join(2)
        mocap.join(2)
        autopilot.close()
        mocap.udp.close()
    assert r.returncode == 0, r.stderr
    assert "forward-pose stats" in r.stdout
    odo = [m for m in got if m.get_type() == "ODOMETRY"]
    assert len(odo) >= 10
    m = odo[-1]
    assert (m.x, m.y, m.z) == pytest.approx(f.enu_to_ned((0.25, -0.5, 1.5)), abs=1e-6)
    assert (m.vx, m.vy, m.vz) == pytest.approx((0, 0, 0), abs=1e-6)


def test_the_command_without_poses_exits_5_with_one_line():
    silent = UdpTransport.open()  # a mocap port that never answers
    try:
        r = _cli(
            "--connect", "udpout:127.0.0.1:9", "--autopilot", "px4",
            "--mocap", f"udpout:127.0.0.1:{silent.local_address[1]}", "--wait", "0.5",
        )  # fmt: skip
    finally:
        silent.close()
    assert r.returncode == 5
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no pose from" in lines[0]


def test_the_command_with_an_unreachable_system_exits_1_with_one_line():
    pytest.importorskip("motioncapture", reason="needs the [mocap] extra")
    silent = UdpTransport.open()
    try:
        r = _cli(
            "--connect", "udpout:127.0.0.1:9", "--autopilot", "ardupilot",
            "--mocap-source", f"optitrack:127.0.0.1:{silent.local_address[1]}",
            "--body", "quad", "--wait", "0.5",
        )  # fmt: skip
    finally:
        silent.close()
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "NatNet's command port" in lines[0]


@pytest.mark.parametrize(
    "args,why",
    [
        (["--autopilot", "px4"], "give one pose input"),
        (["--autopilot", "px4", "--mocap-source", "mock"], "--body"),
        (["--autopilot", "px4", "--mocap", "udpout:127.0.0.1:9", "--body", "x"], "apply to"),
        (["--autopilot", "px4", "--mocap", "udpout:127.0.0.1:9", "--message", "mocap"], "EKF2"),
    ],
)
def test_the_command_refuses_options_that_do_not_apply(args, why):
    r = _cli("--connect", "udpout:127.0.0.1:9", *args)
    assert r.returncode == 2
    assert why in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("rate", [0.7, 0.4])
def test_a_sender_clock_running_slow_does_not_make_poses_stale(rate):
    """A simulator at 0.7x or 0.4x real time (PX4 SIH in spells, PX4 with the FMU in
    lockstep on a loaded machine): its stamps fall behind our clock steadily, and the
    poses are still forwarded once the rate is measured (half a second); a stall of the
    same sender is still a stall (nothing old is sent after it)."""
    clock = Clock()
    start = clock.t
    poses = [
        Pose(1000.0 + rate * k / 200.0, (0.0, 0.0, 1.0), Q_NORTH, start + k / 200.0 + 0.005)
        for k in range(1000)
    ]
    stall = [  # 0.3 s without poses, then the backlog of that time arrives at once
        Pose(p.stamp_s, p.position_o, p.quat_o_flu, start + 5.3 + 0.005) for p in poses[-60:]
    ]
    later = [
        Pose(1000.0 + rate * (k / 200.0), (0.0, 0.0, 1.0), Q_NORTH, start + k / 200.0 + 0.305)
        for k in range(1000, 1200)
    ]
    poses = poses[:-60]
    fwd, tx, _ = _forwarder(clock, poses + stall + later, autopilot="px4", max_age_s=0.1)
    fwd.run(lambda: clock.t > start + 6.2, wait_s=1.0)
    sent = [(t - start, m.time_usec * 1e-6 - 1000.0) for t, m in tx.messages("ODOMETRY")]
    assert len([1 for t, _ in sent if 1.0 < t < 4.7]) >= 0.9 * 3.7 * 50  # all but the rate
    backlog = [st for _t, st in sent if rate * 940 / 200 <= st < rate * 1000 / 200 - 1e-9]
    assert not backlog  # a stall is a stall, whatever the rate
    assert [st for _t, st in sent if st >= rate * 1000 / 200 - 1e-9]  # and it goes on after
