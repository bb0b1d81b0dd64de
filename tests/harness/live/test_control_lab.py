"""``flypend control`` in the lab, against flypend's SITL (lockstep: deterministic and
fast) and stand-in vehicles: the fence, the tilt guard, a pendulum drop, the kill key
and SIGUSR1, the pre-flight summary and its confirmation, the pose forwarded to the
autopilot's estimator, and motion-capture systems through libmotioncapture's own
parsers (its mock backend; its OptiTrack backend reading a NatNet stream of the FMU's
truth in Motive's Y-up frame, flown to a balance)."""

from __future__ import annotations

import io
import math
import os
import pty
import signal
import subprocess
import sys
import time

import pytest
from locations import SUPPORT
from processes import Child, procs, stats_of  # noqa: F401
from test_control_client_faults import FakeVehicle, vehicle_factory  # noqa: F401

os.environ.setdefault("MAVLINK20", "1")

from flypend.harness.live.control_client import (  # noqa: E402
    EXIT_CODES,
    ClientError,
    ClientOptions,
    ControlClient,
)
from flypend.harness.scenario import load_scenario  # noqa: E402
from flypend.link.transport import UdpTransport  # noqa: E402

HAND = ("--set", "hand.place_at_s=1.0")
BRIDGE = SUPPORT / "natnet_bridge.py"


def _control_stats(child: Child) -> dict:
    return stats_of(child, "control stats ")


# --- safety against flypend's SITL ----------------------------------------------------


def test_a_set_point_outside_the_fence_lands_and_says_why(procs):  # noqa: F811
    sitl, port = procs.sitl("--lockstep")
    ctl = procs.control(
        port, "--fence=-1,0.3,-1,1,-0.5,2", "--set", "controller.setpoint=[0.5,0,1]",
        "--duration", "10",
    )  # fmt: skip
    assert ctl.finish(60, sig=None) == EXIT_CODES["fence"] == 11
    st = _control_stats(ctl)
    assert st["result"] == "fence" and st["exit_code"] == 11
    assert st["breach"]["reason"] == "fence" and "x 0.3" in st["breach"]["text"]
    assert st["exit_steps"] == ["land", "landed", "disarmed"]
    text = "\n".join(ctl.lines)
    assert "pre-flight: WARNING: the scenario's path leaves the fence" in text
    assert "flypend control: the vehicle left the fence (x 0.30" in ctl.lines[-1]
    sitl.finish(10)
    assert "OFFBOARD -> LAND: land requested by the ground" in "\n".join(sitl.lines)


def test_the_tilt_guard_terminates_the_flight(procs):  # noqa: F811
    sitl, port = procs.sitl("--lockstep")
    ctl = procs.control(
        port, "--max-tilt", "2", "--fence-action", "terminate",
        "--set", "controller.setpoint=[0.5,0,1]", "--duration", "10",
    )  # fmt: skip
    assert ctl.finish(60, sig=None) == EXIT_CODES["tilt"] == 12
    st = _control_stats(ctl)
    assert st["breach"]["reason"] == "tilt" and st["terminated"] == "accepted"
    assert st["exit_steps"] == ["terminate"]
    sitl.wait_for(r"-> DISARMED: flight termination", timeout=10)  # once its clock runs free


def test_a_pendulum_drop_holds_the_position_then_lands(procs):  # noqa: F811
    """A drop angle below the hand's placement makes the controller declare the pendulum
    dropped as soon as it balances; the vehicle holds its position for drop_hold_s
    (2 s), then lands."""
    sitl, port = procs.sitl("--lockstep", *HAND)
    ctl = procs.control(port, "--duration", "15", "--set", "controller.modes.drop_angle=0.02")
    assert ctl.finish(60, sig=None) == EXIT_CODES["dropped"] == 6
    st = _control_stats(ctl)
    assert "DROPPED" in st["modes"] and st["breach"]["reason"] == "dropped"
    assert st["exit_steps"] == ["land", "landed", "disarmed"]
    dropped = next(float(ln.split("]")[0].split()[-1]) for ln in ctl.lines
                   if ln.endswith("controller: DROPPED"))  # fmt: skip
    landing = next(float(ln.split("]")[0].split()[-1]) for ln in ctl.lines
                   if "commanding LAND" in ln)  # fmt: skip
    assert landing - dropped == pytest.approx(2.0, abs=0.05)  # held, then landed
    sitl.finish(10)


def test_sigusr1_terminates_the_flight(procs):  # noqa: F811
    sitl, port = procs.sitl("--lockstep")
    ctl = procs.control(port, "--duration", "30")
    ctl.wait_for(r"in offboard", timeout=30)
    ctl.proc.send_signal(signal.SIGUSR1)
    assert ctl.finish(30, sig=None) == EXIT_CODES["killed"] == 13
    st = _control_stats(ctl)
    assert st["result"] == "killed" and st["terminated"] == "accepted"
    sitl.wait_for(r"-> DISARMED: flight termination", timeout=10)


def test_the_kill_key_on_a_terminal_terminates_the_flight(procs):  # noqa: F811
    """stdin a terminal (a pty): the kill switch is announced, the flypend SITL is a
    simulator (no confirmation asked), and the key k terminates the flight."""
    _sitl, port = procs.sitl("--lockstep")
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "control", "--connect",
         f"udpout:127.0.0.1:{port}", "--duration", "30"],
        stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    os.close(slave)
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line.rstrip())
            if "in offboard" in line:
                os.write(master, b"k")
                break
        out, _ = proc.communicate(timeout=30)
        lines += out.splitlines()
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    text = "\n".join(lines)
    assert proc.returncode == 13, text[-3000:]
    assert "kill switch: press k or the space bar" in text
    assert "pre-flight: vehicle 1/1 px4, mode LOITER, disarmed, a simulator" in text
    assert "Arm and fly?" not in text
    assert "flight termination accepted" in text


# --- the pre-flight confirmation ------------------------------------------------------


class Answer:
    """A scripted operator: answers ``reply`` when asked."""

    def __init__(self, reply: bool) -> None:
        self.reply, self.asked = reply, []

    def ask(self, text: str) -> None:
        self.asked.append(text)

    def answer(self) -> bool | None:
        return self.reply if self.asked else None


def _client(v, confirm=None, **opt):
    tx = UdpTransport.open(remote=("127.0.0.1", v.port))
    opts = ClientOptions(lockstep="off", autopilot="px4", wait_s=10.0, **opt)
    c = ControlClient(load_scenario("hover", {}), tx, options=opts, out=io.StringIO(),
                      confirm=confirm)  # fmt: skip
    return c, tx


def test_a_vehicle_not_known_as_a_simulator_is_armed_only_when_confirmed(vehicle_factory):  # noqa: F811
    v = vehicle_factory()  # answers no simulator parameter
    no = Answer(False)
    c, tx = _client(v, confirm=no)
    try:
        with pytest.raises(ClientError, match="not confirmed") as e:
            c.run(lambda: False)
    finally:
        tx.close()
    assert e.value.result == "not_confirmed" and EXIT_CODES["not_confirmed"] == 14
    assert no.asked and "not known to be a simulator" in no.asked[0]
    assert 400 not in v.commands  # nothing armed
    text = c.out.getvalue()
    assert "pre-flight: vehicle 1/1 px4" in text and "not known to be a simulator" in text


def test_a_confirmed_flight_flies(vehicle_factory):  # noqa: F811
    v = vehicle_factory()
    yes = Answer(True)
    c, tx = _client(v, confirm=yes, duration_s=0.5)
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    assert yes.asked and summary["result"] == "flight complete" and 400 in v.commands
    assert "confirmed by the operator" in c.out.getvalue()


# --- the pose forwarded to the estimator -----------------------------------------------


def test_forward_pose_sends_odometry_and_the_ardupilot_origin(vehicle_factory):  # noqa: F811
    """--forward-pose inside the client: the motion-capture poses go back to the
    autopilot as ODOMETRY (frame LOCAL_FRD, NED, from the vehicle's companion component
    197) at most at the rate, and ArduPilot gets its EKF origin until it reports one."""
    got: list = []
    origin_at: list[float] = []

    def on_message(v, m):
        got.append((time.monotonic(), m))
        if m.get_type() == "COMMAND_LONG" and m.command == 176 and m.param2 == 20:
            v.custom_mode = 20  # GUIDED_NOGPS
        if m.get_type() == "SET_GPS_GLOBAL_ORIGIN" and len(origin_at) == 1:
            reply = v.mav.gps_global_origin_encode(m.latitude, m.longitude, m.altitude)
            v.send(bytes(reply.pack(v.mav)))
        if m.get_type() == "SET_GPS_GLOBAL_ORIGIN":
            origin_at.append(time.monotonic())

    v = vehicle_factory(on_message=on_message, mocap_position=lambda v: (0.25, -0.5, 1.5))
    tx = UdpTransport.open(remote=("127.0.0.1", v.port))
    opts = ClientOptions(lockstep="off", autopilot="ardupilot", duration_s=2.0,
                         forward_rate_hz=25.0)  # fmt: skip
    c = ControlClient(load_scenario("hover", {}), tx, options=opts, out=io.StringIO())
    try:
        summary = c.run(lambda: False)
    finally:
        tx.close()
    odo = [(t, m) for t, m in got if m.get_type() == "ODOMETRY"]
    assert len(odo) >= 25, c.out.getvalue()[-2000:]
    t, m = odo[-1]
    assert (m.x, m.y, m.z) == pytest.approx((-0.5, 0.25, -1.5), abs=1e-6)  # O -> NED
    assert (m.frame_id, m.child_frame_id, m.get_srcComponent(), m.get_srcSystem()) == (
        20, 12, 197, 1,
    )  # fmt: skip
    stamps = [m.time_usec for _, m in odo]
    assert stamps == sorted(set(stamps))  # each pose once, in order
    rate = (len(odo) - 1) / (odo[-1][0] - odo[0][0])
    assert rate <= 25.0 * 1.1
    assert len(origin_at) == 2  # until the autopilot reported its origin
    assert summary["forward"]["origin_confirmed"] and summary["forward"]["poses_sent"] == len(odo)


# --- motion-capture systems through libmotioncapture -----------------------------------


def test_the_mock_backend_outside_the_fence_is_refused_before_arming(procs):  # noqa: F811
    pytest.importorskip("motioncapture", reason="needs the [mocap] extra (libmotioncapture)")
    sitl, port = procs.sitl("--mocap-port", "0")  # its own capture elsewhere
    ctl = procs.control(
        port, "--lockstep", "off", "--mocap-source", "mock",
        "--mocap-option", "rigid_bodies=quad(2.5,0,0.1,1,0,0,0)", "--body", "quad",
        "--fence=-1,1,-1,1,-0.5,2", "--wait", "10",
    )  # fmt: skip
    assert ctl.finish(60, sig=None) == EXIT_CODES["fence"]
    text = "\n".join(ctl.lines)
    assert "pre-flight: pose (mock, vehicle: rigid body quad" in text
    assert "at (2.500, 0.000, 0.100) m" in text
    assert "the vehicle is outside the fence before take-off (x 2.500 > 1)" in text
    sitl.finish(10)
    assert "armed" not in "\n".join(sitl.lines)


def test_a_missing_system_is_one_line_and_exit_1(procs):  # noqa: F811
    pytest.importorskip("motioncapture", reason="needs the [mocap] extra (libmotioncapture)")
    silent = UdpTransport.open()
    try:
        r = subprocess.run(
            [sys.executable, "-m", "flypend.harness", "control", "--connect",
             "udpout:127.0.0.1:9", "--mocap-source",
             f"optitrack:127.0.0.1:{silent.local_address[1]}", "--body", "quad", "--wait", "1"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        silent.close()
    assert r.returncode == 1
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith("flypend control:")]
    assert "no answer on NatNet's command port" in line


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--mocap-source", "mock"], "--mocap-source needs --body"),
        (["--body", "quad"], "--body has no effect without --mocap-source"),
        (["--mocap", "udpout:127.0.0.1:1", "--mocap-source", "mock", "--body", "q"], "one motion"),
        (["--forward-pose"], "--forward-pose forwards the motion capture"),
        (["--fence-action", "terminate"], "--fence-action has no effect"),
        (["--forward-message", "vision"], "--forward-message has no effect"),
        (["--forward-frame", "ned"], "--forward-frame has no effect"),
        (
            [
                "--mocap",
                "udpout:127.0.0.1:1",
                "--forward-pose",
                "--forward-message",
                "vision",
                "--forward-frame",
                "ned",
            ],
            "--forward-frame is ODOMETRY's frame id: no effect on --forward-message vision",
        ),  # fmt: skip
        (["--fence", "0,1,0,1,1,0"], "z0 must be below z1"),
    ],
)
def test_lab_options_that_cannot_work_are_one_line(args, says, capsys):
    from flypend.harness.cli.main import main

    try:
        code = main(["control", "--connect", "udpout:127.0.0.1:9", *args])
    except SystemExit as e:  # refused while parsing
        code = e.code
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert says in line


def test_a_natnet_stream_of_the_truth_in_yup_flies_a_balance(procs):  # noqa: F811
    """flypend's SITL (the FMU on the wall clock, noise-free motion capture on its own
    port) -> tests/support/natnet_bridge.py (its poses and the pendulum marker as two NatNet
    rigid bodies in Motive's Y-up frame) -> libmotioncapture's OptiTrack backend in
    flypend control (--mocap-source optitrack, --body quad, --marker-body pole):
    balancing engages and holds, no drop."""
    pytest.importorskip("motioncapture", reason="needs the [mocap] extra (libmotioncapture)")
    sitl, _port = procs.sitl(
        "--mocap-port", "0", *HAND, "--set", "mocap.position_noise_m=0",
        "--set", "mocap.attitude_noise_rad=0", "--set", "mocap.marker_noise_m=0",
    )  # fmt: skip
    mocap_port = next(
        int(ln.split("mocap: udp ")[1].split(";")[0]) for ln in sitl.lines if "mocap: udp" in ln
    )
    bridge = subprocess.Popen(
        [sys.executable, str(BRIDGE), str(mocap_port)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        word, host, cmd = bridge.stdout.readline().split()
        assert word == "command"
        ctl = procs.control(
            _port, "--lockstep", "off", "--mocap-source", f"optitrack:{host}:{cmd}",
            "--body", "quad", "--marker-body", "pole", "--duration", "8", "--wait", "20",
        )  # fmt: skip
        rc = ctl.finish(90, sig=None)
    finally:
        bridge.stdin.close()
        try:
            bridge.wait(5)
        except subprocess.TimeoutExpired:
            bridge.kill()
    st = _control_stats(ctl)
    assert rc == 0 and st["result"] == "flight complete", "\n".join(ctl.lines[-40:])
    assert st["balanced"] and "DROPPED" not in st["modes"], st["modes"]
    text = "\n".join(ctl.lines)
    assert f"motion capture: optitrack:{host}:{cmd} (up axis y), vehicle quad" in text
    assert "vehicle: rigid body quad, pendulum: rigid body pole" in text
    # the arrival stamps and the nominal latency: the samples reached the controller
    assert st["mocap_rx"]["delivered"] > 1000 and st["clock_refused"] == {}
    sitl.finish(10)
    flight = stats_of(sitl)
    assert flight["pendulum_released"] and not flight["pendulum_dropped"]
    assert flight["max_angle_after_release_rad"] < 0.05


def test_the_predicted_tip_is_the_marker_in_the_sources_frame():
    """For the unlabelled marker nearest the tip: after samples of a vehicle at rest (nose
    at 30 deg, the pendulum a little off the vertical) the tip the controller predicts,
    turned back from its heading-held frame into the source's, is the marker sent."""
    from flypend.controllers.interface import MocapSample
    from flypend.controllers.observer import marker_position
    from flypend.link import frames as f

    sc = load_scenario("hover", {})
    tx = UdpTransport.open(remote=("127.0.0.1", 9))
    c = ControlClient(sc, tx, options=ClientOptions(autopilot="px4"), out=io.StringIO())
    c.lockstep, c._lockstep_base = True, 0.0  # every sample on the controller's clock
    q = f.euler_zyx_to_quat(0.0, 0.0, math.radians(30.0))
    p = (0.4, -0.3, 1.0)
    marker = marker_position(p, q, 0.01, -0.005, c.controller.config.plant)
    try:
        assert c.predicted_tip() is None
        for k in range(200):
            t = k * 0.005
            c.frame.observe(MocapSample(t, p, q, marker))
            if k % 4 == 3:
                c.controller.step(t)
                c._publish_tip()
    finally:
        tx.close()
    assert c.frame.heading == pytest.approx(math.radians(30.0))
    assert c.predicted_tip() == pytest.approx(marker, abs=2e-3)


# --- PX4 without a global position: OFFBOARD first, then arming in it --------------------

PX4_LOITER, PX4_OFFBOARD_MODE = 0x03040000, 6 << 16


def _px4_ground(offboard_first: bool):
    from flypend.controllers.controller import PendulumController
    from flypend.harness.nodes.ground import GroundNode
    from flypend.link.codec import LinkEnd, ThrustScale

    scale = ThrustScale(20.0)
    ground = GroundNode(
        PendulumController(),
        LinkEnd.ground(thrust_scale=scale),
        LinkEnd.mocap(system_id=255, component_id=190, peer_system=1),
        request_arm=True,
        offboard_first=offboard_first,
    )
    return ground, LinkEnd.vehicle(thrust_scale=scale)  # the vehicle parses the ground's


def _requests(ground, px4, t0: float, n: int) -> list[tuple[float, int, tuple]]:
    """(time, command, params) of every COMMAND_LONG over n ticks of 20 ms from t0."""
    out = []
    for k in range(n):
        t = t0 + 0.02 * k
        for frame in ground.tick(t):
            out += [(t, m.command, m.params) for m in px4.feed(frame, t) if hasattr(m, "params")]
    return out


def test_the_ground_requests_offboard_first_and_arms_in_it():
    """offboard_first: OFFBOARD is requested while the vehicle is disarmed (after 0.1 s
    of streaming), arming only once the vehicle reports OFFBOARD; a DENIED mode change
    then ends the handshake (nobody is armed whom it could mean)."""
    ground, px4 = _px4_ground(offboard_first=True)
    ground.receive_radio(0.0, px4.pack_heartbeat(2, 12, 1, PX4_LOITER, 3))
    reqs = _requests(ground, px4, 0.0, 50)
    assert [c for _, c, _ in reqs] == [176, 176]  # retried each 0.5 s, never an arm
    assert reqs[0][0] == pytest.approx(0.1) and reqs[0][2][:2] == (1.0, 6.0)
    ground.receive_radio(1.0, px4.pack_heartbeat(2, 12, 1, PX4_OFFBOARD_MODE, 3))
    assert ground.vehicle_offboard and not ground.vehicle_armed
    reqs = _requests(ground, px4, 1.0, 30)
    assert [c for _, c, _ in reqs] == [400, 400] and reqs[0][2][0] == 1.0
    ground.receive_radio(1.6, px4.pack_heartbeat(2, 12, 1 | 128, PX4_OFFBOARD_MODE, 3))
    assert ground.vehicle_armed and _requests(ground, px4, 1.6, 50) == []
    # a DENIED mode change is final with offboard first (arming first, it may only
    # mean that the vehicle disarmed before it got the request: the next heartbeat says)
    for first, final in ((True, True), (False, False)):
        g, v = _px4_ground(offboard_first=first)
        g.receive_radio(0.0, v.pack_heartbeat(2, 12, 1, PX4_LOITER, 3))
        g.receive_radio(0.2, v.pack_command_ack(176, 2, 255, 190))  # MAV_RESULT_DENIED
        assert (g.final_refusal is not None) is final


def test_the_ground_arms_first_by_default():
    ground, px4 = _px4_ground(offboard_first=False)
    ground.receive_radio(0.0, px4.pack_heartbeat(2, 12, 1, PX4_LOITER, 3))
    assert [c for _, c, _ in _requests(ground, px4, 0.0, 50)] == [400, 400]  # no OFFBOARD


@pytest.mark.parametrize(
    "autopilot,flags,first",
    [
        ("px4", 1 | 2 | 4 | 8 | 32, True),  # a room: a local position only
        ("px4", 1 | 2 | 4 | 32 | 128, False),  # no position yet: a GPS fix may come
        ("px4", 1 | 2 | 4 | 8 | 16 | 32, False),  # GPS: a global position
        ("ardupilot", 1 | 2 | 4 | 8 | 32, False),  # arms in its mode, then GUIDED_NOGPS
        ("px4", None, False),  # no ESTIMATOR_STATUS (yet): the usual order
    ],
)
def test_the_client_orders_arming_by_the_estimators_global_position(autopilot, flags, first):
    from flypend.link.messages import EstimatorStatus

    c = ControlClient(load_scenario("hover", {}), FakeTransport(), out=io.StringIO())
    c.autopilot = autopilot
    if flags is not None:
        c.ground.status["estimator"] = EstimatorStatus("ESTIMATOR_STATUS", flags, 0, 0, 0, 1, 1)
    c._arm_order()
    c._arm_order()  # said once
    assert c.ground.offboard_first is first
    said = c.out.getvalue().count("requesting OFFBOARD first, then arming in it")
    assert said == int(first)
    if first:  # the position comes (a GPS fix): back to the usual order, said
        c.ground.status["estimator"] = EstimatorStatus("ESTIMATOR_STATUS", 31, 0, 0, 0, 1, 1)
        c._arm_order()
        assert not c.ground.offboard_first
        assert "arming first, then PX4 OFFBOARD" in c.out.getvalue()


class FakeTransport:
    framing = "datagram"

    def send(self, data: bytes) -> None:
        pass

    def recv(self, timeout_s: float) -> bytes:
        return b""

    def close(self) -> None:
        pass
