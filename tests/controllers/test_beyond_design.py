"""Beyond the paper, design level: sampled-data LQR, integral models, the mount-aware
nominal and observer kernel, and the lap-by-lap learner (no FMU; known answers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from flypend.controllers import _kernels_py, layout
from flypend.controllers.dynamics import pendulum_accel, rot_zyx
from flypend.controllers.learning import LapLearner, closed_loop_response
from flypend.controllers.linear import circle_model, hover_lateral_x
from flypend.controllers.lqr import (
    circle_design,
    circle_integral_model,
    discretize,
    dlqr_design,
    hover_design,
    with_input_lag,
    with_integrals,
)
from flypend.controllers.nominal import circle_nominal
from flypend.controllers.observer import _kernels_c
from flypend.controllers.params import IntegralTuning, LearningTuning, PlantModel

PLANT = PlantModel()


def test_discretize_matches_zoh_and_cost_quadrature():
    model = hover_lateral_x(PLANT)
    Q = np.diag([4.0, 0, 0, 0, 0])
    R = np.eye(1)
    T = 0.1
    Phi, Gamma, Qd, Rd, N = discretize(model, Q, R, T)
    A, B = model.A, model.B
    np.testing.assert_allclose(Phi, scipy.linalg.expm(A * T), atol=1e-12)
    gam = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, T)[0]
    np.testing.assert_allclose(Gamma, gam, atol=1e-10)
    # the cost of one period with x(0) = x0, u = u0 held, by quadrature
    rng = np.random.default_rng(3)
    x0, u0 = rng.normal(size=5), rng.normal(size=1)

    def cost(s):
        x = scipy.linalg.expm(A * s) @ x0 + (
            scipy.integrate.quad_vec(lambda r: scipy.linalg.expm(A * r) @ B, 0.0, s)[0] @ u0
        )
        return x @ Q @ x + u0 @ R @ u0

    exact = scipy.integrate.quad(cost, 0.0, T, epsabs=1e-12)[0]
    assert x0 @ Qd @ x0 + 2 * x0 @ N @ u0 + u0 @ Rd @ u0 == pytest.approx(exact, rel=1e-8)


def test_dlqr_tends_to_continuous_and_keeps_5hz_stable():
    hc = hover_design(PLANT)
    fine = dlqr_design(hc.x.model, hc.x.Q, hc.x.R, 1e-4)
    np.testing.assert_allclose(fine.K, hc.x.K, rtol=2e-3)
    # at 5 Hz the paper's continuous gain on the zero-order-hold model is unstable,
    # the sampled-data design is not
    T = 0.2
    Phi, Gamma, *_ = discretize(hc.x.model, hc.x.Q, hc.x.R, T)
    assert np.abs(np.linalg.eigvals(Phi - Gamma @ hc.x.K)).max() > 1.5
    hd = dlqr_design(hc.x.model, hc.x.Q, hc.x.R, T)
    assert hd.stable and hd.dt == T
    assert np.abs(hd.poles).max() < 0.9
    # the poles as continuous equivalents are in the left half plane
    assert np.all(hd.continuous_poles.real < 0)


def test_discrete_hover_design_knows_the_rate_lag():
    """On the plant with the on-board rate lag (tau_rate = 20 ms), held at 3.3 Hz: the
    lag-free sampled-data gain is unstable, the lag-aware one of ``hover_design(dt=)``
    is stable (|z| < 0.7)."""
    T = 0.3
    hd = hover_design(PLANT, dt=T)
    assert hd.x.model.states == (*layout.HOVER_X_STATES, "omega_y_act")
    assert hd.z.model.states == (*layout.HOVER_Z_STATES, "a_act")
    lagged = with_input_lag(hover_lateral_x(PLANT), PLANT.tau_rate)
    assert lagged.A[5, 5] == pytest.approx(-1 / PLANT.tau_rate)
    assert lagged.A[4, 5] == 1.0 and lagged.B[5, 0] == pytest.approx(1 / PLANT.tau_rate)
    Phi, Gamma, *_ = discretize(lagged, hd.x.Q, hd.x.R, T)
    lag_free = dlqr_design(hover_lateral_x(PLANT), hd.x.Q[:5, :5], hd.x.R, T).K
    K_free = np.hstack([lag_free, [[0.0]]])
    assert np.abs(np.linalg.eigvals(Phi - Gamma @ K_free)).max() > 1.05
    assert np.abs(np.linalg.eigvals(Phi - Gamma @ hd.x.K)).max() < 0.7
    assert with_input_lag(hover_lateral_x(PLANT), 0.0) is not None
    with pytest.raises(ValueError, match="one-input"):
        with_input_lag(circle_model(circle_nominal(0.1)), 0.02)


def test_dlqr_rejects_bad_period_and_weights():
    model = hover_lateral_x(PLANT)
    with pytest.raises(ValueError, match="sample period"):
        dlqr_design(model, np.diag([4.0, 0, 0, 0, 0]), np.eye(1), 0.0)
    with pytest.raises(ValueError, match="positive definite"):
        dlqr_design(model, np.diag([4.0, 0, 0, 0, 0]), np.zeros((1, 1)), 0.02)


def test_with_integrals_structure_and_hover_integral_poles():
    model = with_integrals(hover_lateral_x(PLANT), ("x",))
    assert model.states[-1] == "x_int"
    assert model.A[5, 0] == 1.0 and np.count_nonzero(model.A[5]) == 1
    h = hover_design(PLANT, integral=IntegralTuning())
    assert h.x.K.shape == (1, 6) and h.z.K.shape == (1, 3)
    assert h.x.stable and h.z.stable
    # without integral the model has a double zero eigenvalue too; with it, one more 0
    ev = np.linalg.eigvals(model.A)
    assert np.sum(np.abs(ev) < 1e-9) == 4


def test_circle_integral_model_rotates_at_omega():
    nom = circle_nominal(0.1)
    aug = circle_integral_model(circle_model(nom), nom.omega)
    assert aug.states[-5:] == ("u_int", "v_int", "w_int", "u_cint", "v_cint")
    i = {n: k for k, n in enumerate(aug.states)}
    # a constant error (1, 0) in O is (cos, -sin) in C; its O integral (t, 0) is
    # (t cos, -t sin) in C; the model's (u_int, v_int) rows must reproduce it
    W = nom.omega
    for t in (0.3, 1.1):
        c, s = math.cos(W * t), math.sin(W * t)
        iu, iv = t * c, -t * s
        du = c  # u~
        dv = -s
        expect = np.array([-t * W * s + c, -s - t * W * c])  # d/dt (t cos, -t sin)
        got = np.array(
            [du + aug.A[i["u_int"], i["v_int"]] * iv, dv + aug.A[i["v_int"], i["u_int"]] * iu]
        )
        np.testing.assert_allclose(got, expect, atol=1e-12)
    d = circle_design(nom, integral=IntegralTuning())
    assert d.stable and d.K.shape == (3, 17)


def test_mount_nominal_is_an_equilibrium_of_the_base_driven_pendulum():
    d = 0.05
    for R in (0.1, 0.3):
        nom = circle_nominal(R, plant=PLANT, mount_offset=d)
        W = nom.omega
        assert nom.base_radius == pytest.approx(R + d * math.sin(nom.mu0))
        # phase 0: CoM at (R, 0), thrust axis (sin mu0, 0, cos mu0) turning at Omega
        base_acc = (-W * W * (R + d * math.sin(nom.mu0)), 0.0, 0.0)
        rdd, sdd = pendulum_accel(nom.p0, 0.0, 0.0, W * nom.p0, *base_acc, PLANT.g, PLANT.L)
        # circular motion of the pendulum offset: (r, s)'' = -Omega^2 (r, s)
        assert rdd == pytest.approx(-W * W * nom.p0, abs=1e-9)
        assert sdd == pytest.approx(0.0, abs=1e-9)
        assert nom.p0 == pytest.approx(-R / 2)
        # without the offset it is the paper's (33)
        assert circle_nominal(R, plant=PLANT, mount_offset=0.0) == circle_nominal(R, plant=PLANT)
    # given Omega instead, p0 follows from the base's circle
    nom = circle_nominal(0.1, plant=PLANT, mount_offset=d)
    again = circle_nominal(0.1, omega=nom.omega, plant=PLANT, mount_offset=d)
    assert again.p0 == pytest.approx(nom.p0, abs=1e-10)


def _plain_mount_rk2(xs, ua, uc, h, nsub, tau, g, L, d):
    """Independent midpoint RK2 of the base-driven pendulum with numpy rotations."""
    x = np.array(xs, float)
    u = np.array(ua, float)
    c = np.array(uc, float)

    def lag(u0, t):
        e = math.exp(-t / tau)
        return c + (u0 - c) * e

    def f(x, u):
        al, be, ga = x[6], x[7], x[8]
        Rm = rot_zyx(al, be, ga)
        acc = Rm[:, 2] * u[3] - np.array([0, 0, g])
        w = u[:3]
        wd = (c[:3] - w) / tau
        dvec = np.array([0, 0, d])
        bacc = acc + Rm @ (np.cross(wd, dvec) + np.cross(w, np.cross(w, dvec)))
        cb, sb, cg, sg = math.cos(be), math.sin(be), math.cos(ga), math.sin(ga)
        ad = (sg * w[1] + cg * w[2]) / cb
        rdd, sdd = pendulum_accel(x[9], x[10], x[11], x[12], *bacc, g, L)
        return np.array(
            [*x[3:6], *acc, ad, cg * w[1] - sg * w[2], w[0] + sb * ad, x[11], x[12], rdd, sdd]
        )

    for _ in range(nsub):
        um = lag(u, h / 2)
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, um)
        x = x + h * k2
        u = lag(u, h)
    return x


@pytest.mark.parametrize("kernels", [_kernels_py, _kernels_c], ids=["python", "c"])
def test_mount_kernel_against_plain_model_and_zero_offset(kernels):
    if kernels is None:
        pytest.skip("no compiled kernel")
    xs = [0.1, -0.2, 1.0, 0.3, -0.1, 0.05, 0.2, 0.1, -0.08, 0.03, -0.02, 0.1, -0.05]
    ua = [0.4, -0.3, 0.2, 10.5]
    uc = (1.0, 0.5, -0.3, 9.0)
    g, L, tau, h, nsub = PLANT.g, PLANT.L, 0.02, 0.005, 4

    def run(tau_thrust: float, d: float | None) -> list[float]:
        """``nsub`` substeps of ``h`` towards the command ``uc`` (no history: it acts
        throughout), the base at ``d`` along body +z (None: the paper's model)."""
        return kernels.propagate(
            xs, ua, 0.0, h * nsub, [], [], uc, True, h, g, L, tau, tau_thrust,
            d or 0.0, 1 / tau, d is not None,
        )[0]  # fmt: skip

    # zero offset: bit for bit the paper's kernel
    assert run(0.0225, 0.0) == run(0.0225, None)
    got = run(tau, 0.05)  # the plain model lags the thrust like the rates
    want = _plain_mount_rk2(xs, ua, uc, h, nsub, tau, g, L, 0.05)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the offset matters: it moves the pendulum
    base = run(tau, None)
    assert abs(got[layout.I_RD] - base[layout.I_RD]) > 1e-4


def test_closed_loop_response_static_gain():
    nom = circle_nominal(0.1)
    d = circle_design(nom)
    G0 = closed_loop_response(d, 0.0)
    A, B, K = d.model.A, d.model.B, d.K
    want = -np.linalg.solve(A - B @ K, B)[[0, 1, 2]]
    np.testing.assert_allclose(G0, want, atol=1e-12)


def test_learner_removes_a_repeating_disturbance_on_the_linear_loop():
    """The circle's linear closed loop, 50 Hz, with an error that repeats every lap (a
    constant and an Omega component in C, as biases make): the learned feed-forward
    brings the lap RMS down by more than 20x in 12 laps, steadily after the start."""
    nom = circle_nominal(0.1)
    design = circle_design(nom)
    A, B, K = design.model.A, design.model.B, design.K
    T = 0.02
    Acl = A - B @ K
    Phi = scipy.linalg.expm(Acl * T)
    Gam = np.linalg.solve(Acl, (Phi - np.eye(12)) @ B)
    learner = LapLearner(design, nom.omega, LearningTuning(skip_laps=0))
    x = np.zeros(12)
    W = nom.omega
    t = 0.0
    while learner.laps < 12:
        eta = W * t
        # an input disturbance that repeats every lap (constant + first harmonic)
        dist = np.array([0.05 + 0.08 * math.cos(eta), 0.06 * math.sin(eta), 0.3])
        ff = np.array(learner.correction(eta))
        x = Phi @ x + Gam @ (dist + ff)
        t += T
        learner.record(W * t, x[0], x[1], x[2])
    rms = learner.lap_rms
    assert rms[0] > 0.01
    assert rms[-1] < rms[0] / 20
    assert all(b < a for a, b in zip(rms[2:], rms[3:], strict=False))
