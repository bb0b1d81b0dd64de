"""Nominal trajectories (III), linear models (IV) and LQR designs (V)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.controllers import layout
from flypend.controllers.dynamics import full_dynamics_array, rotating_dynamics_array
from flypend.controllers.linear import (
    LinearModel,
    circle_matrices,
    circle_model,
    hover_full,
    hover_lateral_x,
    hover_lateral_y,
    hover_vertical,
)
from flypend.controllers.lqr import NoDesignError, circle_design, hover_design, lqr_design
from flypend.controllers.nominal import (
    circle_nominal,
    hover_nominal,
    omega_from_p0,
    p0_from_omega,
)
from flypend.controllers.params import CircleTuning, HoverTuning, PlantModel

P = PlantModel()
RADII = (0.05, 0.1, 0.3, 0.5)


def _jacobians(f, x0, u0, h=1e-6):
    n, m = len(x0), len(u0)
    A, B = np.zeros((n, n)), np.zeros((n, m))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        A[:, i] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    for j in range(m):
        e = np.zeros(m)
        e[j] = h
        B[:, j] = (f(x0, u0 + e) - f(x0, u0 - e)) / (2 * h)
    return A, B


# ---------------------------------------------------------------- nominal
@pytest.mark.parametrize("R", RADII)
def test_equilibrium_33_holds(R):
    n = circle_nominal(R)
    assert n.p0 == -R / 2
    assert abs(n.omega**2 * (R + n.p0) + P.g * n.p0 / n.zeta0) < 1e-12
    assert math.isclose(n.zeta0, math.sqrt(P.L**2 - n.p0**2))
    assert math.isclose(math.tan(n.mu0), -(n.omega**2) * R / P.g)  # (23)
    assert n.nu0 == 0.0  # (24)
    assert math.isclose(n.a0, math.hypot(P.g, n.omega**2 * R))  # (25)


@pytest.mark.parametrize("R", RADII)
@pytest.mark.parametrize("omega", (0.5, 3.0, -4.0, 20.0))
def test_p0_from_omega_inverts_omega_from_p0(R, omega):
    p0 = p0_from_omega(R, omega)
    assert -R < p0 < 0
    assert abs(omega**2 * (R + p0) + P.g * p0 / math.sqrt(P.L**2 - p0**2)) < 1e-9
    assert math.isclose(omega_from_p0(R, p0), abs(omega), rel_tol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"radius": 0.0}, "radius must be > 0"),
        ({"radius": -0.1}, "radius must be > 0"),
        ({"radius": math.inf}, "radius must be > 0"),
        ({"radius": 0.1, "p0": 0.01}, "strictly inside"),
        ({"radius": 0.1, "p0": -0.1}, "strictly inside"),
        ({"radius": 0.1, "p0": -0.2}, "strictly inside"),
        ({"radius": 0.1, "p0": 0.0}, "strictly inside"),
        ({"radius": 2.0, "p0": -0.6}, "below the pendulum's L"),
        ({"radius": 0.1, "omega": 0.0}, "must be nonzero"),
        ({"radius": 0.1, "omega": math.nan}, "must be nonzero"),
        ({"radius": 0.1, "p0": -0.05, "omega": 3.0}, "not both"),
    ],
)
def test_no_equilibrium_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        circle_nominal(**kwargs)


def test_hover_nominal():
    n = hover_nominal((1.0, 2.0, 3.0))
    x = n.state()
    assert list(x[:3]) == [1.0, 2.0, 3.0] and not x[3:].any()
    assert np.allclose(full_dynamics_array(x, n.inputs(), P.g, P.L), 0)  # (17)-(18)
    with pytest.raises(ValueError, match="3 finite"):
        hover_nominal((0.0, math.nan, 1.0))


@pytest.mark.parametrize("R", RADII)
def test_nominal_circle_solves_the_full_model(R):
    """The nominal states in O and the body rates from (26)-(28), (6) satisfy (5), (7), (12)."""
    n = circle_nominal(R)
    h = 1e-6
    for t in np.linspace(0.0, 2 * math.pi / n.omega, 7):
        dxdt = (n.state(t + h) - n.state(t - h)) / (2 * h)
        f = full_dynamics_array(n.state(t), n.inputs(t), P.g, P.L)
        assert np.allclose(dxdt, f, atol=1e-6), t


@pytest.mark.parametrize("R", RADII)
def test_nominal_rates_match_27_28(R):
    n = circle_nominal(R)
    W, a0 = n.omega, n.a0
    for t in np.linspace(0.0, 1.0, 5):
        _, b0, g0 = n.attitude(t)
        _, bd, gd = n.euler_rates(t)
        c, s = math.cos(W * t), math.sin(W * t)
        bd27 = R * W**3 / math.cos(g0) * (math.tan(b0) * math.tan(g0) * c + s / math.cos(b0)) / a0
        gd28 = R * W**3 / math.cos(g0) * c / a0
        assert math.isclose(bd, bd27, rel_tol=1e-9, abs_tol=1e-12)
        assert math.isclose(gd, gd28, rel_tol=1e-9, abs_tol=1e-12)


@pytest.mark.parametrize("R", RADII)
def test_nominal_body_rate_derivatives(R):
    n = circle_nominal(R)
    h = 1e-5
    for t in np.linspace(0.0, 1.5, 7):
        fd = (np.array(n.body_rates(t + h)) - np.array(n.body_rates(t - h))) / (2 * h)
        assert np.allclose(n.body_rate_derivatives(t), fd, atol=1e-6)
        assert np.max(np.abs(fd)) > 0.1 * R  # not trivially zero


@pytest.mark.parametrize("R", RADII)
def test_rotating_frame_equilibrium(R):
    n = circle_nominal(R)
    f = rotating_dynamics_array(n.rotating_state(1.0), n.rotating_inputs(), n.omega, P.g, P.L)
    assert np.allclose(f, 0.0, atol=1e-12)


# ---------------------------------------------------------------- linear
def test_hover_full_matches_finite_differences():
    n = hover_nominal()
    lin = hover_full()
    A, B = _jacobians(lambda x, u: full_dynamics_array(x, u, P.g, P.L), n.state(), n.inputs())
    assert np.allclose(A, lin.A, atol=1e-6)
    assert np.allclose(B, lin.B, atol=1e-6)


def test_hover_submodels_are_34_to_40():
    g, L = P.g, P.L
    mx, my, mz = hover_lateral_x(), hover_lateral_y(), hover_vertical()
    ix = {n: i for i, n in enumerate(mx.states)}
    iy = {n: i for i, n in enumerate(my.states)}
    assert mx.A[ix["r_dot"], ix["r"]] == g / L and mx.A[ix["r_dot"], ix["beta"]] == -g  # (34)
    assert my.A[iy["s_dot"], iy["s"]] == g / L and my.A[iy["s_dot"], iy["gamma"]] == g  # (35)
    assert mx.A[ix["vx"], ix["beta"]] == g and my.A[iy["vy"], iy["gamma"]] == -g  # (36)-(37)
    assert mz.B[1, 0] == 1.0  # (40)
    full = hover_full()
    for m in (mx, my, mz):
        idx = layout.index(m.states)
        assert np.array_equal(full.A[np.ix_(idx, idx)], m.A)


def test_hover_poles_include_pendulum():
    eig = np.linalg.eigvals(hover_lateral_x().A)
    w = math.sqrt(P.g / P.L)
    assert np.min(np.abs(eig - w)) < 1e-9 and np.min(np.abs(eig + w)) < 1e-9
    assert np.sum(np.abs(eig) < 1e-9) == 3  # triple integrator of the vehicle


@pytest.mark.parametrize("R", RADII)
@pytest.mark.parametrize("p0_frac", (-0.5, -0.2, -0.8))
def test_circle_model_matches_finite_differences(R, p0_frac):
    n = circle_nominal(R, p0=p0_frac * R)
    lin = circle_model(n)
    assert lin.states == layout.CIRCLE_STATES and lin.inputs == layout.CIRCLE_INPUTS
    A, B = _jacobians(
        lambda x, u: rotating_dynamics_array(x, u, n.omega, P.g, P.L),
        n.rotating_state(1.0),
        n.rotating_inputs(),
    )
    assert np.allclose(A, lin.A, atol=1e-6, rtol=1e-6)
    assert np.allclose(B, lin.B, atol=1e-6, rtol=1e-6)


def _hover_in_circle_layout() -> np.ndarray:
    """The hover model (34)-(40) permuted into CIRCLE_STATES order, mu=beta, nu=gamma."""
    ren = dict(u="x", v="y", w="z", p="r", q="s", u_dot="vx", v_dot="vy", w_dot="vz",
               p_dot="r_dot", q_dot="s_dot", mu="beta", nu="gamma")  # fmt: skip
    idx = layout.index(tuple(ren[c] for c in layout.CIRCLE_STATES))
    return hover_full().A[np.ix_(idx, idx)]


def test_circle_model_reduces_to_hover():
    # R = 0 and Omega = 0: exactly (34)-(40)
    A, B = circle_matrices(0.0, 0.0, 0.0, P.g, P.L)
    assert np.allclose(A, _hover_in_circle_layout())
    # R -> 0 at fixed Omega: hover seen from a frame rotating at Omega
    omega = 3.0
    A0, B0 = circle_matrices(omega, 0.0, 0.0, P.g, P.L)
    H = _hover_in_circle_layout()
    i = {n: k for k, n in enumerate(layout.CIRCLE_STATES)}
    for pos, other, sign in (("u", "v", 1), ("v", "u", -1), ("p", "q", 1), ("q", "p", -1)):
        H[i[pos + "_dot"], i[pos]] += omega**2
        H[i[pos + "_dot"], i[other + "_dot"]] += sign * 2 * omega
    assert np.allclose(A0, H)
    for R in (1e-3, 1e-5):
        n = circle_nominal(R, omega=omega)
        A, B = circle_matrices(n.omega, R, n.p0, P.g, P.L)
        assert np.allclose(A, A0, atol=50 * R) and np.allclose(B, B0, atol=50 * R)
    # the paper's choice p0 = -R/2 as R -> 0 tends to Omega^2 = g / L
    assert math.isclose(circle_nominal(1e-6).omega ** 2, P.g / P.L, rel_tol=1e-5)


def test_linear_model_shapes_and_statespace():
    lin = hover_lateral_x()
    ss = lin.to_statespace()
    assert ss.state_labels == list(lin.states) and ss.input_labels == ["omega_y"]
    with pytest.raises(ValueError, match="do not match"):
        LinearModel(np.zeros((2, 2)), np.zeros((2, 1)), ("a",), ("u",))


# ---------------------------------------------------------------- LQR
def test_lqr_scalar_integrator():
    """x' = u, cost q x^2 + r u^2: S = sqrt(q r), K = sqrt(q / r)."""
    m = LinearModel(np.zeros((1, 1)), np.ones((1, 1)), ("x",), ("u",))
    d = lqr_design(m, [[4.0]], [[9.0]])
    assert math.isclose(d.S[0, 0], 6.0) and math.isclose(d.K[0, 0], 2.0 / 3.0)


def test_lqr_double_integrator_closed_form():
    """x'' = u, Q = diag(q, 0), R = 1: K = [sqrt(q), sqrt(2 sqrt(q))]."""
    m = hover_vertical()
    for q in (1.0, 25.0, 100.0):
        d = lqr_design(m, np.diag([q, 0.0]), np.eye(1))
        assert np.allclose(d.K, [[math.sqrt(q), math.sqrt(2 * math.sqrt(q))]])
        s = q**0.25
        assert np.allclose(
            d.S, [[math.sqrt(2) * s**3, math.sqrt(q)], [math.sqrt(q), math.sqrt(2) * s]]
        )
        assert np.allclose(sorted(d.poles.imag), [-s / math.sqrt(2), s / math.sqrt(2)])


@pytest.mark.parametrize("ratio", (0.5, 4.0, 40.0))
def test_hover_designs_stable_and_mirrored(ratio):
    h = hover_design(
        tuning=HoverTuning(lateral_ratio=ratio, vertical_ratio=ratio, hold_ratio=ratio)
    )
    for d in (h.x, h.y, h.z, h.hold_x, h.hold_y):
        assert d.stable and np.all(d.poles.real < -1e-3)
    # only position is penalised
    assert np.count_nonzero(h.x.Q) == 1 and h.x.Q[0, 0] == ratio
    # mirrored signs: y-s gain is the x-r gain with the angle entry kept and the rest flipped
    assert np.allclose(h.y.K, h.x.K * np.array([-1, -1, -1, -1, 1]))
    # the unpenalised unstable pendulum pole is mirrored
    assert np.min(np.abs(h.x.poles + math.sqrt(P.g / P.L))) < 1e-4  # a double pole


@pytest.mark.parametrize("R", RADII)
def test_circle_design_stable(R):
    d = circle_design(circle_nominal(R))
    assert d.stable and np.all(d.poles.real < -1e-3)
    i = {n: k for k, n in enumerate(d.model.states)}
    nz = set(zip(*np.nonzero(d.Q), strict=False))
    assert nz == {(i["u"], i["u"]), (i["v"], i["v"]), (i["w"], i["w"])}


def test_lqr_bad_tuning_errors():
    m = hover_lateral_x()
    with pytest.raises(ValueError, match="positive definite"):
        lqr_design(m, np.eye(5), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="weights must be"):
        lqr_design(m, np.eye(4), np.eye(1))
    with pytest.raises(ValueError, match="symmetric"):
        lqr_design(m, np.triu(np.ones((5, 5))), np.eye(1))
    with pytest.raises(ValueError, match="semidefinite"):
        lqr_design(m, -np.eye(5), np.eye(1))
    with pytest.raises(ValueError, match="finite"):
        lqr_design(m, np.full((5, 5), np.nan), np.eye(1))
    # bad weights are plain ValueErrors, not "no design exists"
    for Q, R in ((np.eye(5), np.zeros((1, 1))), (-np.eye(5), np.eye(1))):
        with pytest.raises(ValueError) as info:
            lqr_design(m, Q, R)
        assert not isinstance(info.value, NoDesignError)
    # no position weight: the vehicle's integrators are unobservable on the imaginary axis
    with pytest.raises(NoDesignError, match="stabilising|stable"):
        lqr_design(m, np.zeros((5, 5)), np.eye(1))
    with pytest.raises(ValueError, match="thrust_weight"):
        CircleTuning(thrust_weight=0.0)


def _sampled_delay_radius(design, delay=0.03, period=0.02):
    """Spectral radius of the LQR loop run at 50 Hz (ZOH) with an uncompensated delay.

    Command u_k, computed at k T from x_k, acts on [k T + delay, (k+1) T + delay). With
    T < delay < 2 T the period splits at ``2 T - delay`` and the loop is exact in
    z_k = (x_k, u_{k-1}, u_{k-2}).
    """
    import scipy.linalg

    A, B, K = design.model.A, design.model.B, design.K
    n, m = B.shape

    def zoh(h):
        M = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
        return M[:n, :n], M[:n, n:]

    h1 = 2 * period - delay
    A1, B1 = zoh(h1)
    A2, B2 = zoh(period - h1)
    F = np.zeros((n + 2 * m, n + 2 * m))
    F[:n, :n] = A2 @ A1
    F[:n, n + m :] = A2 @ B1  # u_{k-2} acts first
    F[:n, n : n + m] = B2  # then u_{k-1}
    F[n : n + m, :n] = -K
    F[n + m :, n : n + m] = np.eye(m)
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def test_default_designs_tolerate_30ms_at_50hz_uncompensated():
    """The default tuning stays stable run at 50 Hz with the paper's 30 ms total latency
    even without the observer's projection (the projection only adds margin)."""
    h = hover_design()
    for d in (h.x, h.y, h.z, h.hold_x, h.hold_y):
        assert _sampled_delay_radius(d) < 0.999
    for R in RADII:
        assert _sampled_delay_radius(circle_design(circle_nominal(R))) < 0.999
    # and the check can fail: a far more aggressive circle design does not tolerate it
    hot = circle_design(circle_nominal(0.1), CircleTuning(horizontal_ratio=4e5))
    assert _sampled_delay_radius(hot) > 1.0


def test_designs_are_cached_and_read_only():
    assert hover_design() is hover_design(PlantModel(), HoverTuning())
    n = circle_nominal(0.1)
    d = circle_design(n)
    assert d is circle_design(circle_nominal(0.1))
    with pytest.raises(ValueError, match="read-only"):
        d.K[0, 0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        d.model.A[0, 0] = 1.0
    # the caller's weight arrays are copied, not frozen
    Q = np.diag([1.0, 0.0])
    lqr_design(hover_vertical(), Q, np.eye(1))
    Q[0, 0] = 2.0
