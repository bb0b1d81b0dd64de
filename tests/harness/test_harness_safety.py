"""The clock-free pieces of a lab flight: the fence, the tilt guard and the drop rule
(harness/nodes/safety.py), the pre-flight summary and its problems (preflight.py), the
predicted pendulum marker (controllers/observer.py: marker_position), the scenario's
path (nominal_path), and the ground clock taking a source's own latency."""

from __future__ import annotations

import math

import pytest

from flypend.controllers.controller import PendulumController
from flypend.controllers.observer import marker_position, measure
from flypend.controllers.params import PlantModel
from flypend.harness.live.control_client import GroundClock
from flypend.harness.nodes.preflight import PreflightFacts, preflight_lines, preflight_problems
from flypend.harness.nodes.safety import Fence, SafetyLimits, SafetyMonitor, tilt_deg
from flypend.harness.scenario import load_scenario
from flypend.link import frames as f
from flypend.link.messages import EstimatorStatus, SysStatus

LEVEL = (1.0, 0.0, 0.0, 0.0)
ROOM = Fence(-1.0, 1.0, -2.0, 2.0, -0.5, 2.5)


def test_fence_parses_and_says_which_bound_was_passed():
    assert Fence.parse("-1,1,-2,2,-0.5,2.5") == ROOM
    assert ROOM.outside((0.0, 0.0, 1.0)) is None
    assert ROOM.outside((1.25, 0.0, 1.0)) == "x 1.250 > 1"
    assert ROOM.outside((0.0, -2.5, 1.0)) == "y -2.500 < -2"
    assert ROOM.outside((0.0, 0.0, math.nan)) is not None  # no position is no proof
    assert str(ROOM) == "x -1..1, y -2..2, z -0.5..2.5 m"
    for bad, why in [("1,2,3", "6 numbers"), ("1,0,0,1,0,1", "x0 must be below x1"),
                     ("0,1,0,1,0,inf", "finite")]:  # fmt: skip
        with pytest.raises(ValueError, match=why):
            Fence.parse(bad)


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw", "tilt"),
    [(0, 0, 0, 0), (0, 0, 2.0, 0), (math.radians(30), 0, 1.0, 30), (0, math.radians(-45), 0, 45),
     (math.pi, 0, 0, 180)],
)  # fmt: skip
def test_tilt_is_the_angle_of_body_z_to_o_z(roll, pitch, yaw, tilt):
    assert tilt_deg(f.euler_zyx_to_quat(roll, pitch, yaw)) == pytest.approx(tilt, abs=1e-9)


def test_the_monitor_ends_on_the_fence_the_tilt_and_after_a_drop_hold():
    mon = SafetyMonitor(SafetyLimits(ROOM, max_tilt_deg=40.0, action="terminate", drop_hold_s=2))
    assert mon.check_pose((0.0, 0.0, 1.0), LEVEL) is None
    b = mon.check_pose((0.0, 2.01, 1.0), LEVEL)
    assert (b.reason, b.action) == ("fence", "terminate") and "y 2.010 > 2" in b.text
    b = mon.check_pose((0.0, 0.0, 1.0), f.euler_zyx_to_quat(math.radians(41), 0, 0))
    assert (b.reason, b.action) == ("tilt", "terminate") and "41.0 deg" in b.text
    assert mon.check_drop(10.0, True) is None  # the hold starts
    assert mon.check_drop(11.9, True) is None
    b = mon.check_drop(12.0, True)
    assert (b.reason, b.action) == ("dropped", "land")  # a drop always lands
    assert mon.check_drop(12.1, False) is None and mon.check_drop(13.0, True) is None  # again
    assert SafetyMonitor(SafetyLimits()).check_pose((99.0, 0.0, 0.0), LEVEL) is None
    with pytest.raises(ValueError, match="action"):
        SafetyLimits(action="hover")


def _facts(**kw) -> PreflightFacts:
    base = dict(
        vehicle="1/1 ardupilot", mode="GUIDED_NOGPS", armed=False, simulator=None,
        status={"sys_status": SysStatus(12.4, 1.5, 80, 0, 0),
                "estimator": EstimatorStatus("EKF_STATUS_REPORT", 1 | 2 | 8 | 32, 0, 0, 0, 1, 1)},
        pose_source="optitrack:10.0.0.2, vehicle: rigid body quad",
        position_o=(0.1, 0.2, 0.0), quat_o_flu=LEVEL, limits=SafetyLimits(ROOM, 45.0),
        path_o=[(0.0, 0.0, 1.0)], forwarding="odometry at up to 50 Hz",
    )  # fmt: skip
    return PreflightFacts(**(base | kw))


def test_the_preflight_summary_names_battery_estimator_mode_pose_and_fence():
    text = "\n".join(preflight_lines(_facts()))
    for part in ("mode GUIDED_NOGPS", "not known to be a simulator", "battery 12.40 V, 80 %",
                 "EKF_STATUS_REPORT): has a position", "pos_horiz_rel", "heading 90.0 deg",
                 "the vehicle is inside", "path stays inside", "tilt guard: 45 deg",
                 "odometry at up to 50 Hz"):  # fmt: skip
        assert part in text, part
    assert preflight_problems(_facts()) == []
    assert "battery: not reported" in "\n".join(preflight_lines(_facts(status={})))


def test_preflight_problems_and_the_path_warning():
    out = _facts(position_o=(1.5, 0.0, 0.0))
    assert preflight_problems(out) == ["the vehicle is outside the fence before take-off "
                                       "(x 1.500 > 1)"]  # fmt: skip
    tilted = _facts(quat_o_flu=f.euler_zyx_to_quat(0.0, math.radians(50), 0.0))
    assert "tilted 50.0 deg" in preflight_problems(tilted)[0]
    far = "\n".join(preflight_lines(_facts(path_o=[(0.0, 0.0, 1.0), (0.0, 0.0, 3.0)])))
    assert "WARNING: the scenario's path leaves the fence (z 3.000 > 2.5" in far


@pytest.mark.parametrize("mount", [0.0, 0.05])
def test_the_predicted_marker_is_what_measure_reads_back(mount):
    plant = PlantModel(mount_offset=mount)
    q = f.euler_zyx_to_quat(0.1, -0.2, 0.7)
    p = (0.3, -1.2, 1.05)
    m = marker_position(p, q, 0.02, -0.01, plant)
    values, seen = measure(p, q, m, plant)
    assert seen and values[6:] == pytest.approx((0.02, -0.01), abs=1e-12)
    upright = marker_position((0.0, 0.0, 1.0), LEVEL, 0.0, 0.0, PlantModel())
    assert upright == pytest.approx((0.0, 0.0, 1.0 + PlantModel().pendulum_length))
    assert all(map(math.isnan, marker_position(p, q, 1.0, 1.0, plant)))  # out of reach


def test_the_scenarios_path_for_the_fence_check():
    hover = PendulumController(load_scenario("hover", {}).controller).nominal_path()
    assert hover == [(0.0, 0.0, 1.0)]
    circle = PendulumController(load_scenario("circle", {}).controller).nominal_path()
    xs = [p[0] for p in circle]
    assert max(xs) == pytest.approx(0.0) and min(xs) == pytest.approx(-0.2, abs=1e-3)  # 2R


def test_a_source_latency_gives_each_sample_its_own_age():
    """Stamps on the receiver's clock (arrival - reported latency) with that latency as
    the age: ground time at each arrival is the stamp plus its own latency, whatever
    the least delayed sample of the window was (the nominal latency plays no part)."""
    clock = GroundClock(nominal_latency_s=0.01)
    for k, lat in enumerate([0.004, 0.009, 0.005, 0.012, 0.004]):
        arrival = 100.0 + 0.01 * k
        stamp = arrival - lat
        assert clock.observe(stamp, arrival, lat)
        assert clock.ground(arrival) - (stamp - clock.base) == pytest.approx(lat, abs=1e-12)
    nominal = GroundClock(nominal_latency_s=0.01)  # arrival stamps, no latency reported
    assert nominal.observe(50.0, 50.0)
    assert nominal.ground(50.0) == pytest.approx(0.01)
    assert not nominal.observe(50.1, 50.1, math.nan) and nominal.refused == {"bad_stamp": 1}
