"""The pose for the autopilot's estimator (link/external_nav.py): every packer byte for
byte against pymavlink's own packing of hand-computed NED/FRD values, decoded by a stock
pymavlink parser, and the frame conversions on known axes."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from flypend.link import dialect  # noqa: E402
from flypend.link import external_nav as xn  # noqa: E402
from flypend.link import frames as f  # noqa: E402
from flypend.link.codec import LinkEnd  # noqa: E402

mav_mod = dialect.mavlink()
S = math.sqrt(0.5)


def _ends():
    """Our end and a pymavlink instance in the same state (ids, sequence, no signing)."""
    end = LinkEnd.mocap(system_id=1, component_id=197, peer_system=1)
    ref = mav_mod.MAVLink(None, srcSystem=1, srcComponent=197)
    return end, ref


def _decode(data: bytes):
    m = mav_mod.MAVLink(None)
    out = m.parse_buffer(data)
    assert out, "not decoded"
    return out


# A vehicle at (east 1, north 2, up 3) m, nose north (ENU yaw +90 deg), moving east at
# 0.5 m/s: NED (2, 1, -3), attitude NED yaw 0 (the identity), velocity NED (0, 0.5, 0),
# i.e. 0.5 m/s to the body's right.
NORTH = xn.NavPose(
    1_234_567,
    (1.0, 2.0, 3.0),
    (S, 0.0, 0.0, S),
    (0.5, 0.0, 0.0),
    quality=90,
    reset_counter=3,
)
UNKNOWN21 = [math.nan] + [0.0] * 20


def test_odometry_bytes_match_pymavlink_for_a_known_pose():
    end, ref = _ends()
    got = xn.pack_odometry(end, NORTH)
    want = ref.odometry_encode(
        1_234_567, 20, 12, 2.0, 1.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.5, 0.0,
        math.nan, math.nan, math.nan, UNKNOWN21, UNKNOWN21, 3, 2, 90,
    ).pack(ref)  # fmt: skip
    assert got == bytes(want)
    (m,) = _decode(got)
    assert m.get_type() == "ODOMETRY"
    assert (m.frame_id, m.child_frame_id, m.estimator_type) == (
        xn.MAV_FRAME_LOCAL_FRD,
        xn.MAV_FRAME_BODY_FRD,
        xn.MAV_ESTIMATOR_TYPE_VISION,
    )
    assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0))
    assert list(m.q) == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-7)
    assert (m.vx, m.vy, m.vz) == pytest.approx((0.0, 0.5, 0.0), abs=1e-7)
    assert math.isnan(m.pose_covariance[0]) and math.isnan(m.velocity_covariance[0])
    assert math.isnan(m.rollspeed) and (m.quality, m.reset_counter) == (90, 3)


def test_odometry_ned_frame_and_unknown_velocity():
    end, ref = _ends()
    pose = xn.NavPose(5, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))  # nose east
    got = xn.pack_odometry(end, pose, frame="ned")
    want = ref.odometry_encode(
        5, 1, 12, 0.0, 0.0, -1.0, [S, 0.0, 0.0, S], math.nan, math.nan, math.nan,
        math.nan, math.nan, math.nan, UNKNOWN21, UNKNOWN21, 0, 2, 100,
    ).pack(ref)  # fmt: skip
    assert got == bytes(want)
    with pytest.raises(ValueError, match="frd or ned"):
        xn.pack_odometry(end, pose, frame="enu")


def test_vision_position_and_speed_bytes_match_pymavlink():
    end, ref = _ends()
    # nose east, pitched 0.1 rad nose up: NED roll 0, pitch 0.1, yaw +90 deg
    q_ned = f.euler_zyx_to_quat(0.0, 0.1, math.pi / 2)
    pose = xn.NavPose(77, (1.0, 2.0, 3.0), f.quat_ned_frd_to_o_flu(q_ned), (0.5, -0.2, 0.1))
    got = xn.pack_vision_position_estimate(end, pose)
    roll, pitch, yaw = f.quat_to_euler_zyx(q_ned)
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.1, math.pi / 2))
    want = ref.vision_position_estimate_encode(77, 2.0, 1.0, -3.0, roll, pitch, yaw, UNKNOWN21, 0)
    assert got == bytes(want.pack(ref))
    ref.seq = 1  # our end numbered its first frame 0; pymavlink's pack does not count
    got = xn.pack_vision_speed_estimate(end, pose)
    want = ref.vision_speed_estimate_encode(77, -0.2, 0.5, -0.1, [math.nan] + [0.0] * 8, 0)
    assert got == bytes(want.pack(ref))
    (m,) = _decode(got)
    assert (m.x, m.y, m.z) == pytest.approx((-0.2, 0.5, -0.1))
    with pytest.raises(ValueError, match="finite velocity"):
        xn.pack_vision_speed_estimate(end, xn.NavPose(1, (0, 0, 0), (1, 0, 0, 0)))


def test_set_gps_global_origin_bytes_match_pymavlink():
    end, ref = _ends()
    got = xn.pack_set_gps_global_origin(end, 47.397742, 8.545594, 488.0)
    want = ref.set_gps_global_origin_encode(1, 473977420, 85455940, 488000, 0)
    assert got == bytes(want.pack(ref))
    for bad in ((91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, math.nan)):
        with pytest.raises(ValueError):
            xn.pack_set_gps_global_origin(end, *bad)


def test_velocity_in_body_frd_known_axes():
    # nose north: east is body right (+y FRD), up is body -z
    q_north = (S, 0.0, 0.0, S)
    assert xn.velocity_body_frd(q_north, (1.0, 0.0, 0.0)) == pytest.approx((0, 1, 0), abs=1e-15)
    assert xn.velocity_body_frd(q_north, (0.0, 1.0, 0.0)) == pytest.approx((1, 0, 0), abs=1e-15)
    assert xn.velocity_body_frd(q_north, (0.0, 0.0, 1.0)) == pytest.approx((0, 0, -1), abs=1e-15)
    # and back: R_ned_frd * v_body = v_ned, for any attitude (ArduPilot's "q * vel")
    rng = np.random.default_rng(5)
    for _ in range(100):
        q = rng.normal(size=4)
        q = tuple(q / np.linalg.norm(q))
        v = tuple(rng.normal(size=3))
        vb = xn.velocity_body_frd(q, v)
        r = np.asarray(f.quat_to_matrix(f.quat_o_flu_to_ned_frd(q)))
        assert r @ np.asarray(vb) == pytest.approx(f.enu_to_ned(v), abs=1e-12)


def test_nav_pose_refuses_bad_values():
    for kw, why in [
        ({"position_o": (math.nan, 0, 0)}, "finite"),
        ({"quat_o_flu": (2.0, 0, 0, 0)}, "unit"),
        ({"quality": 101}, "quality"),
        ({"time_usec": -1}, "time_usec"),
    ]:
        args = {"time_usec": 1, "position_o": (0, 0, 0), "quat_o_flu": (1, 0, 0, 0)} | kw
        with pytest.raises(ValueError, match=why):
            xn.NavPose(**args)


def test_signed_end_signs_what_it_forwards():
    from flypend.link.signing import SigningConfig

    key = bytes(range(32))
    end = LinkEnd.mocap(
        system_id=1, component_id=197, peer_system=1, signing=SigningConfig(key, 5, 1000)
    )
    data = xn.pack_odometry(end, NORTH)
    assert data[2] & 1  # signed
    m = mav_mod.MAVLink(None)
    m.signing.secret_key = key
    m.signing.sign_outgoing = False
    assert m.parse_buffer(data)[0].get_type() == "ODOMETRY"
