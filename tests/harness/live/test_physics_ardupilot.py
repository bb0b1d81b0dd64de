"""``flypend physics ardupilot`` against a scripted ArduPilot: one physics step per new
servo frame, duplicates answered without a step, a restart a new flight, the JSON
state of a vehicle at rest, the motion capture served on its port, the hand on the
ground's request, the same replies however the frames are paced, results on SIGTERM."""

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

from flypend.fmu import spec
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import HandState
from flypend.harness.core.wiring import GROUND_COMPONENT, GROUND_SYSTEM, MOCAP_SYSTEM
from flypend.harness.live.physics import (
    ArduPilotServer,
    PhysicsOptions,
    PhysicsVehicle,
)
from flypend.harness.scenario import load_scenario
from flypend.link import ardupilot_json as aj
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import MAV_CMD_PLACE_PENDULUM, MarkerSample, MocapPose

IDLE = [1000] * 16
HOVER_PWM = 1000 + round(1000 * spec.motors_hover_command())


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


class Served:
    """An ArduPilotServer on free ports, served by a thread until closed."""

    def __init__(self, plant, scenario="hover", **opt):
        self.vehicle = PhysicsVehicle(plant, load_scenario(scenario, []), PhysicsOptions(**opt))
        import io

        self.log = io.StringIO()
        self.server = ArduPilotServer(self.vehicle, "127.0.0.1", 0, 0, out=self.log)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.serve, args=(self.stop.is_set,))
        self.thread.start()
        self.ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap.bind(("127.0.0.1", 0))
        self.ap.settimeout(5.0)

    def frame(self, count, pwm=IDLE, rate=1200, reply=True):
        self.ap.sendto(aj.pack_servo(rate, count, pwm), self.server.address)
        return self.ap.recv(4096) if reply else None

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.server.close()
        self.ap.close()


@pytest.fixture
def served(plant):
    made = []

    def make(**kw):
        s = Served(plant, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def test_one_step_per_new_frame_duplicates_answered_and_a_reset_restarts(served):
    s = served()
    first = json.loads(s.frame(0))
    assert first["timestamp"] == pytest.approx(1 / 1200)
    again = s.frame(0)  # ArduPilot's resend after a lost reply: the same answer, no step
    assert json.loads(again) == first
    assert json.loads(s.frame(1))["timestamp"] == pytest.approx(2 / 1200)
    assert json.loads(s.frame(5))["timestamp"] == pytest.approx(3 / 1200)  # 3 lost: one step
    assert s.server.rx.counts["lost"] == 3
    restarted = json.loads(s.frame(0))  # frame_count went back: a new flight
    assert restarted["timestamp"] == pytest.approx(1 / 1200)
    assert s.vehicle.restarts == 1
    # malformed packets are counted and never answered
    s.ap.sendto(b"\x00" * 40, s.server.address)
    s.ap.sendto(aj.pack_servo(1200, 1, IDLE)[:-2], s.server.address)
    assert json.loads(s.frame(1))["timestamp"] == pytest.approx(2 / 1200)
    assert s.server.json.gate.refused == {"magic": 1, "length": 1}


def test_a_vehicle_at_rest_on_the_ground_in_ardupilots_frames(served):
    s = served()
    for k in range(1200):
        d = json.loads(s.frame(k))
    assert d["timestamp"] == pytest.approx(1.0)
    assert d["imu"]["accel_body"] == pytest.approx([0, 0, -spec.default("g")], abs=1e-9)
    assert d["imu"]["gyro"] == pytest.approx([0, 0, 0], abs=1e-12)
    assert d["position"] == pytest.approx([0, 0, 0], abs=1e-12)  # on the ground: down = 0
    assert d["velocity"] == pytest.approx([0, 0, 0], abs=1e-12)
    h = math.sqrt(0.5)  # nose east (O's x): NED yaw +90 deg
    assert d["quaternion"] == pytest.approx([h, 0, 0, h], abs=1e-12)


def test_hover_pwm_lifts_off_and_the_motors_are_the_first_four_channels(served):
    s = served()
    up = [HOVER_PWM + 100] * 4 + [0] * 12
    for k in range(1200):
        d = json.loads(s.frame(k, up))
    assert d["position"][2] < -0.05 and d["velocity"][2] < 0  # climbing: down < 0
    assert s.vehicle.side.inputs == pytest.approx(tuple([(HOVER_PWM + 100 - 1000) / 1000] * 4))


def test_mocap_is_served_to_whoever_sends_and_the_ground_can_ask_for_the_pendulum(served):
    s = served()
    ground = LinkEnd.ground(thrust_scale=ThrustScale(20.0))
    rx = LinkEnd.mocap(
        system_id=GROUND_SYSTEM, component_id=GROUND_COMPONENT, peer_system=MOCAP_SYSTEM
    )
    g = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    g.bind(("127.0.0.1", 0))
    g.settimeout(5.0)
    try:
        g.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), s.server.mocap.address)
        deadline = time.monotonic() + 5
        while s.server.mocap.peer is None and time.monotonic() < deadline:
            s.frame(0)
        n = 1200
        for k in range(1, n):
            s.frame(k)
        got = []
        g.settimeout(0.5)
        try:
            while True:
                got.append(g.recv(4096))
        except TimeoutError:
            pass
        # one datagram per capture (200 Hz of simulated time, 10 ms feed latency)
        sc = s.vehicle.sc
        lat = sc.mocap.link.latency_s
        t_end = n / 1200
        due = sum(1 for k in range(300) if k / sc.mocap.rate_hz + lat <= t_end + 1e-12)
        assert abs(len(got) - due) <= 2  # the first ones went out before the peer was known
        msgs = [m for d in got for m in rx.feed(d, 0.0)]
        poses = [m for m in msgs if type(m) is MocapPose]
        markers = [m for m in msgs if type(m) is MarkerSample]
        assert len(poses) == len(markers) == len(got)
        assert all(m.quality == 0 for m in markers)  # no pendulum on the vehicle yet
        assert poses[-1].position_o == pytest.approx((0, 0, 0), abs=0.01)
        assert s.vehicle.side.hand.state is HandState.OFF
        g.sendto(ground.pack_command_long(MAV_CMD_PLACE_PENDULUM, ()), s.server.mocap.address)
        deadline = time.monotonic() + 5
        k = n
        while not s.vehicle.side.on_vehicle and time.monotonic() < deadline:
            s.frame(k)
            k += 1
        assert s.vehicle.side.on_vehicle
        assert "the ground asked for the pendulum" in s.log.getvalue()
    finally:
        g.close()


def test_replies_do_not_depend_on_the_pacing_of_the_frames(served):
    """Lockstep by construction: ArduPilot's --speedup only changes the pacing."""
    up = [HOVER_PWM + 50, HOVER_PWM + 40, HOVER_PWM + 50, HOVER_PWM + 40] + [0] * 12
    runs = []
    for pause in (0.0, 0.0005):
        s = served()
        out = []
        for k in range(600):
            out.append(s.frame(k, up))
            if pause and k % 50 == 0:
                time.sleep(pause * 50)
        runs.append(out)
        s.close()
    assert runs[0] == runs[1]


def test_steady_hover_has_the_hand_place_the_pendulum(plant):
    # a set point on the ground: the vehicle at rest there is steady from the start
    sc = load_scenario("hover", [("controller.setpoint", [0.0, 0.0, 0.0])])
    v = PhysicsVehicle(plant, sc, PhysicsOptions(steady_s=0.5))
    k = 0
    while not v.side.on_vehicle and k < 1200 * 3:
        k += 1
        v.step(k / 1200, (0.0, 0.0, 0.0, 0.0))
    placed = [t for t, e in v.side.events if e == "hand: placed the pendulum"]
    assert placed and placed[0] == pytest.approx(0.5, abs=0.006)  # first capture + 0.5 s
    hold = v.hand_hold_s
    while v.side.released_at is None and k < 1200 * 5:
        k += 1
        v.step(k / 1200, (0.0, 0.0, 0.0, 0.0))
    assert v.side.released_at == pytest.approx(placed[0] + hold, abs=0.006)
    far = load_scenario("hover", [])  # 1 m up: never steady on the ground
    w = PhysicsVehicle(plant, far, PhysicsOptions(steady_s=0.5))
    for k in range(1, 1200 * 2):
        w.step(k / 1200, (0.0, 0.0, 0.0, 0.0))
    assert w.side.hand.state is HandState.OFF


def test_cli_writes_results_on_sigterm(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ)
    p = subprocess.Popen(
        [sys.executable, "-m", "flypend.harness", "physics", "ardupilot", "--port", "0",
         "--mocap-port", "0", "--out", str(out), "--no-figures", "--autopilot-port", "none"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    try:
        line = p.stdout.readline()
        assert "ardupilot json on udp 127.0.0.1:" in line, line
        port = int(line.split("udp 127.0.0.1:")[1].split(";")[0])
        ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ap.settimeout(5)
        for k in range(600):
            ap.sendto(aj.pack_servo(1200, k, IDLE), ("127.0.0.1", port))
            ap.recv(4096)
        ap.close()
        p.send_signal(signal.SIGTERM)
        rest, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, rest
    assert "stopping (signal SIGTERM)" in rest
    s = json.loads((out / "summary.json").read_text())
    for key in ("balanced", "max_pendulum_angle_deg", "rms_position_error_m", "real_time_factor"):
        assert key in s
    assert s["sim_time_s"] == pytest.approx(0.5, abs=0.03) and s["json"]["new"] == 599
    assert (out / "timeseries.csv").read_text().startswith("t,")


def test_the_time_series_grows_past_the_scenarios_duration(plant):
    sc = load_scenario("hover", [("duration_s", 0.1)])
    v = PhysicsVehicle(plant, sc, PhysicsOptions(block_s=0.2))
    for k in range(1, 1200 // 2 + 1):
        v.step(k / 1200, (0.0, 0.0, 0.0, 0.0))
    t = v.ts["t"]
    assert len(t) == 26 and t[-1] == pytest.approx(0.5)  # 50 Hz rows from 0 to 0.5 s


def test_the_autopilots_modes_are_recorded_from_its_heartbeats():
    from flypend.harness.live.physics import AutopilotModes
    from flypend.link.vehicle_status import mode_name

    assert mode_name(3, 20) == "GUIDED_NOGPS" and mode_name(12, 6 << 16) == "OFFBOARD"
    ap = LinkEnd.vehicle(thrust_scale=ThrustScale(20.0))  # system 1
    beats = [ap.pack_heartbeat(2, 3, b, c, 4) for b, c in ((0, 0), (0, 0), (128, 20), (128, 20))]
    other = LinkEnd.vehicle(thrust_scale=ThrustScale(20.0), system_id=2)
    m = AutopilotModes(system_id=1)
    for t, frame in zip((1.0, 2.0, 3.0, 4.0), beats, strict=True):
        m.see(t, frame)
        m.see(t, other.pack_heartbeat(2, 3, 128, 4, 4))  # another system's: not its modes
    assert m.changes == [
        {"t": 1.0, "mode": "STABILIZE", "armed": False},
        {"t": 3.0, "mode": "GUIDED_NOGPS", "armed": True},
    ]
