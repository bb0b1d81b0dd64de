"""Frame conversions: round trips, known axes, and consistency of vectors with attitudes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.link import frames as f


def _rand_quat(rng: np.random.Generator) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def _rot(q, v):
    return np.asarray(f.quat_to_matrix(q)) @ np.asarray(v)


def _same_rotation(a, b, tol=1e-12) -> bool:
    return np.allclose(f.quat_to_matrix(a), f.quat_to_matrix(b), atol=tol)


def _integrate(q, omega_body, dt):
    """Attitude after a constant body rate for dt (exact exponential map)."""
    w = np.asarray(omega_body, float)
    ang = np.linalg.norm(w) * dt
    axis = w / np.linalg.norm(w)
    dq = (math.cos(ang / 2), *(math.sin(ang / 2) * axis))
    return f.quat_multiply(q, dq)


def test_vector_known_axes():
    assert f.enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)  # east is NED +y
    assert f.enu_to_ned((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)  # north is NED +x
    assert f.enu_to_ned((0.0, 0.0, 1.0)) == (0.0, 0.0, -1.0)  # up is NED -z
    assert f.flu_to_frd((0.0, 1.0, 0.0)) == (0.0, -1.0, -0.0)  # left is -right
    assert f.flu_to_frd((0.0, 0.0, 1.0)) == (0.0, -0.0, -1.0)  # body up (thrust) is -down


def test_round_trips():
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = tuple(rng.normal(size=3))
        assert f.ned_to_enu(f.enu_to_ned(v)) == pytest.approx(v, abs=0)
        assert f.frd_to_flu(f.flu_to_frd(v)) == pytest.approx(v, abs=0)
        assert f.rates_frd_to_flu(f.rates_flu_to_frd(v)) == pytest.approx(v, abs=0)
        q = _rand_quat(rng)
        back = f.quat_ned_frd_to_o_flu(f.quat_o_flu_to_ned_frd(q))
        assert back == pytest.approx(q, abs=1e-15)
        qn = f.quat_o_flu_to_ned_frd(q)
        assert math.fsum(c * c for c in qn) == pytest.approx(1.0, abs=1e-14)


def test_attitude_maps_vectors_consistently():
    """R_ned(q_ned) * FRD(v) == NED(R_o(q) * v) for any attitude and body vector."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = _rand_quat(rng)
        v = rng.normal(size=3)
        lhs = _rot(f.quat_o_flu_to_ned_frd(q), f.flu_to_frd(tuple(v)))
        rhs = f.enu_to_ned(tuple(_rot(q, v)))
        assert lhs == pytest.approx(rhs, abs=1e-12)


def test_yaw_known_values():
    # ENU yaw 0 (nose east) is NED yaw +90 deg
    roll, pitch, yaw = f.quat_to_euler_zyx(f.quat_o_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0)))
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-15)
    assert yaw == pytest.approx(math.pi / 2, abs=1e-15)
    # ENU yaw +90 deg (nose north) is NED yaw 0
    q_north = f.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)
    assert f.quat_to_euler_zyx(f.quat_o_flu_to_ned_frd(q_north)) == pytest.approx(
        (0.0, 0.0, 0.0), abs=1e-15
    )
    # ENU yaw +30 deg (counter-clockwise seen from above) is NED yaw +60 deg
    q30 = f.euler_zyx_to_quat(0.0, 0.0, math.radians(30))
    yaw_ned = f.quat_to_euler_zyx(f.quat_o_flu_to_ned_frd(q30))[2]
    assert math.degrees(yaw_ned) == pytest.approx(60.0, abs=1e-12)


def test_hover_thrust_points_up_in_both_frames():
    q = (1.0, 0.0, 0.0, 0.0)
    assert _rot(q, (0, 0, 1)) == pytest.approx((0, 0, 1))  # body +z up in ENU
    thrust_ned = _rot(f.quat_o_flu_to_ned_frd(q), f.flu_to_frd((0.0, 0.0, 1.0)))
    assert thrust_ned == pytest.approx((0, 0, -1))  # -z_FRD is up (NED -z)


def test_positive_frd_pitch_rate_raises_the_nose():
    q_ned = f.quat_o_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0))
    q_ned2 = _integrate(q_ned, (0.0, 0.2, 0.0), 0.5)
    nose_ned = _rot(q_ned2, (1.0, 0.0, 0.0))
    assert nose_ned[2] < -0.09  # NED z negative: nose up
    # the same rate sent in FLU, integrated in O, gives the same attitude
    q_o2 = _integrate((1.0, 0.0, 0.0, 0.0), f.rates_frd_to_flu((0.0, 0.2, 0.0)), 0.5)
    assert f.rates_frd_to_flu((0.0, 0.2, 0.0)) == (0.0, -0.2, -0.0)
    assert _rot(q_o2, (1, 0, 0))[2] > 0.09  # ENU z positive: nose up
    assert _same_rotation(f.quat_o_flu_to_ned_frd(q_o2), q_ned2)


def test_positive_frd_roll_rate_drops_the_right_wing_and_yaw_rate_turns_right():
    q_ned = f.quat_o_flu_to_ned_frd(f.euler_zyx_to_quat(0.0, 0.0, math.pi / 2))  # nose north
    right = _rot(_integrate(q_ned, (0.3, 0.0, 0.0), 0.5), (0.0, 1.0, 0.0))
    assert right[2] > 0.1  # right wing (FRD +y) down (NED +z)
    nose = _rot(_integrate(q_ned, (0.0, 0.0, 0.3), 0.5), (1.0, 0.0, 0.0))
    assert nose[1] > 0.1  # from north towards east: a right turn
    for rate in ((0.3, 0.0, 0.0), (0.0, 0.0, 0.3), (0.1, -0.2, 0.4)):
        q_o = _integrate(f.euler_zyx_to_quat(0.0, 0.0, 0.0), f.rates_frd_to_flu(rate), 0.5)
        q_n = _integrate(f.quat_o_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0)), rate, 0.5)
        assert _same_rotation(f.quat_o_flu_to_ned_frd(q_o), q_n)


def test_euler_round_trip_and_matrix_convention():
    rng = np.random.default_rng(11)
    for _ in range(200):
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        q = f.euler_zyx_to_quat(r, p, y)
        assert f.quat_to_euler_zyx(q) == pytest.approx((r, p, y), abs=1e-9)
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        assert np.allclose(f.quat_to_matrix(q), rz @ ry @ rx, atol=1e-12)
