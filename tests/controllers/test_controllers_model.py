"""Parameters, layout and the controller's nonlinear model (paper (5), (6), (9)-(16))."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flypend.controllers import layout
from flypend.controllers.dynamics import (
    body_rates_from_euler_rates,
    euler_rates_from_body_rates,
    euler_to_quat,
    full_dynamics,
    pendulum_accel,
    pendulum_accel_newton,
    quat_to_euler,
    rot_zyx,
)
from flypend.controllers.params import (
    CircleTuning,
    HoverTuning,
    Limits,
    ModeTuning,
    ObserverTuning,
    PlantModel,
    Timing,
)
from flypend.fmu import spec

P = PlantModel()
angle = st.floats(-1.2, 1.2)


def test_state_names_are_fmu_outputs():
    outputs = {v.name for v in spec.OUTPUTS}
    assert set(layout.STATE_NAMES) <= outputs
    assert layout.N_STATES == 13 and len(layout.CIRCLE_STATES) == 12


def test_plant_defaults_come_from_spec():
    assert P.g == spec.default("g")
    assert P.L == spec.default("L") == 0.565
    assert P.pendulum_length == spec.default("pendulum_length")
    assert P.mount_offset == spec.default("mount_offset")
    assert Limits().a_max == spec.default("a_max")


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: PlantModel(L=0.0), "L must be > 0"),
        (lambda: PlantModel(L=2.0), "pendulum_length"),
        (lambda: PlantModel(g=math.nan), "g must be a finite"),
        (lambda: HoverTuning(lateral_ratio=0.0), "lateral_ratio must be > 0"),
        (lambda: CircleTuning(thrust_weight=-1.0), "thrust_weight"),
        (lambda: ObserverTuning(angle_noise=0.0), "angle_noise"),
        (lambda: Timing(command_rate=0.0), "command_rate"),
        (lambda: Timing(command_latency=-0.01), "command_latency"),
        (lambda: Limits(a_min=10.0, a_max=5.0), "a_max"),
        (lambda: ModeTuning(drop_angle=2.0), "drop_angle"),
    ],
)
def test_parameter_validation(factory, match):
    with pytest.raises(ValueError, match=match):
        factory()


def test_layout_index_rejects_unknown_name():
    with pytest.raises(ValueError, match="not one of"):
        layout.index(("x", "nope"))


@settings(max_examples=50, deadline=None)
@given(angle, angle, angle)
def test_quaternion_round_trip(a, b, g):
    q = euler_to_quat(a, b, g)
    assert np.allclose(quat_to_euler(*q), (a, b, g), atol=1e-9)
    # the quaternion's rotation matrix equals (1)
    w, x, y, z = q
    Rq = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    assert np.allclose(Rq, rot_zyx(a, b, g), atol=1e-12)


def test_rotation_known_axes():
    assert np.allclose(rot_zyx(math.pi / 2, 0, 0) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(
        rot_zyx(0, math.pi / 2, 0) @ [0, 0, 1], [1, 0, 0]
    )  # pitch tilts thrust to +x
    assert np.allclose(rot_zyx(0, 0, math.pi / 2) @ [0, 0, 1], [0, -1, 0])  # roll to -y


@settings(max_examples=30, deadline=None)
@given(angle, angle, angle, st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3))
def test_euler_rates_match_body_rates(a, b, g, wx, wy, wz):
    """dR/dt = R [omega]x with the Euler rates from the inverse of (6)."""
    ad, bd, gd = euler_rates_from_body_rates(b, g, wx, wy, wz)
    h = 1e-6
    dR = (
        rot_zyx(a + h * ad, b + h * bd, g + h * gd) - rot_zyx(a - h * ad, b - h * bd, g - h * gd)
    ) / (2 * h)
    W = np.array([[0, -wz, wy], [wz, 0, -wx], [-wy, wx, 0]])
    assert np.allclose(dR, rot_zyx(a, b, g) @ W, atol=1e-6)
    assert np.allclose(body_rates_from_euler_rates(b, g, ad, bd, gd), (wx, wy, wz), atol=1e-9)


pend = st.tuples(
    st.floats(-0.35, 0.35), st.floats(-0.35, 0.35), st.floats(-2, 2), st.floats(-2, 2),
    st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5),
)  # fmt: skip


@settings(max_examples=100, deadline=None)
@given(pend)
def test_lagrange_matches_newton(v):
    """Two independent derivations of (12) agree."""
    r, s, rd, sd, ax, ay, az = v
    a = pendulum_accel(r, s, rd, sd, ax, ay, az, P.g, P.L)
    b = pendulum_accel_newton(r, s, rd, sd, ax, ay, az, P.g, P.L)
    assert np.allclose(a, b, rtol=1e-9, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(pend)
def test_base_at_rest_reduces_to_15_16(v):
    r, s, rd, sd = v[:4]
    g, L = P.g, P.L
    zeta = math.sqrt(L * L - r * r - s * s)
    common = (g * zeta**3 - L * L * (rd * rd + sd * sd) + (s * rd - r * sd) ** 2) / (
        L * L * zeta**2
    )
    assert np.allclose(pendulum_accel(r, s, rd, sd, 0, 0, 0, g, L), (r * common, s * common))


def test_lagrangian_equations_residual():
    """The result satisfies (10)-(11) for the Lagrangian (9), by finite differences."""
    g, L = P.g, P.L
    r, s, rd, sd = 0.1, -0.07, 0.3, -0.2
    ax, ay, az = 1.0, -0.5, 0.7
    rdd, sdd = pendulum_accel(r, s, rd, sd, ax, ay, az, g, L)
    # base velocity chosen arbitrarily; only its derivative (ax, ay, az) enters
    vb = np.array([0.2, -0.1, 0.3])

    def lag(q, qd, vbase, zb):
        rr, ss = q
        zeta = math.sqrt(L * L - rr * rr - ss * ss)
        zd = -(rr * qd[0] + ss * qd[1]) / zeta
        return 0.5 * (
            (vbase[0] + qd[0]) ** 2 + (vbase[1] + qd[1]) ** 2 + (vbase[2] + zd) ** 2
        ) - g * (zb + zeta)

    h = 1e-5
    q, qd, qdd = np.array([r, s]), np.array([rd, sd]), np.array([rdd, sdd])
    acc = np.array([ax, ay, az])
    for i in range(2):
        e = np.eye(2)[i] * h

        def dl_dqd(t, e=e):
            qt, qdt, vt = q + qd * t + 0.5 * qdd * t * t, qd + qdd * t, vb + acc * t
            return (lag(qt, qdt + e, vt, 0.0) - lag(qt, qdt - e, vt, 0.0)) / (2 * h)

        ddt = (dl_dqd(1e-4) - dl_dqd(-1e-4)) / 2e-4
        dl_dq = (lag(q + e, qd, vb, 0.0) - lag(q - e, qd, vb, 0.0)) / (2 * h)
        assert abs(ddt - dl_dq) < 1e-5


def test_free_pendulum_conserves_energy():
    """Base at rest: the total energy of the pendulum is constant along (12)."""
    g, L = P.g, P.L
    x = [0.0] * 13
    x[layout.I_R], x[layout.I_S], x[layout.I_SD] = 0.3, 0.0, 1.0  # swinging, near upright
    u = (0.0, 0.0, 0.0, g)

    def energy(xs):
        r, s, rd, sd = xs[layout.I_R], xs[layout.I_S], xs[layout.I_RD], xs[layout.I_SD]
        zeta = math.sqrt(L * L - r * r - s * s)
        zd = -(r * rd + s * sd) / zeta
        return 0.5 * (rd * rd + sd * sd + zd * zd) + g * zeta

    e0 = energy(x)
    h = 1e-4
    for _ in range(1000):  # 0.1 s, RK4
        k1 = full_dynamics(x, u, g, L)
        k2 = full_dynamics([a + h / 2 * b for a, b in zip(x, k1, strict=False)], u, g, L)
        k3 = full_dynamics([a + h / 2 * b for a, b in zip(x, k2, strict=False)], u, g, L)
        k4 = full_dynamics([a + h * b for a, b in zip(x, k3, strict=False)], u, g, L)
        x = [
            a + h / 6 * (b + 2 * c + 2 * d + e)
            for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=False)
        ]
    assert abs(energy(x) - e0) < 1e-9 * abs(e0)
    assert x[layout.I_R] != 0.3  # it did move


def test_translational_dynamics_is_5():
    x = [0.0] * 13
    x[layout.I_ALPHA], x[layout.I_BETA], x[layout.I_GAMMA] = 0.3, 0.2, -0.1
    dx = full_dynamics(x, (0.0, 0.0, 0.0, 12.0), P.g, P.L)
    R = rot_zyx(0.3, 0.2, -0.1)
    expect = R @ [0, 0, 12.0] - [0, 0, P.g]
    assert np.allclose(dx[layout.I_VX : layout.I_VZ + 1], expect)
