"""Beyond the circle: the flat map, the time-varying LQR and the paths, against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from flypend.controllers import ControllerConfig
from flypend.controllers.dynamics import euler_to_quat, rotating_dynamics_array
from flypend.controllers.flat import ORDER, flat_map, jatan2, jdiv, jmul, jsincos, jsqrt
from flypend.controllers.linear import circle_model
from flypend.controllers.lqr import circle_design
from flypend.controllers.nominal import circle_nominal
from flypend.controllers.params import CircleTuning, PlantModel
from flypend.controllers.trajectories import (
    TrajectoryConfig,
    build_plan,
    circle_p0,
    linearise,
    pendulum_path,
    rotating_dynamics_tv,
    tvlqr,
    weights,
)

PLANT = PlantModel()


def _poly_jet(coef, t):
    p = np.polynomial.Polynomial(coef)
    return np.array([p.deriv(k)(t) if k else p(t) for k in range(ORDER + 1)])


def test_jets_give_the_exact_derivatives():
    t = np.linspace(0.1, 1.0, 7)
    a, b = _poly_jet([0.3, 1.0, -0.5, 0.2], t), _poly_jet([2.0, 0.1, 0.3], t)
    h = 1e-3
    pa = np.polynomial.Polynomial([0.3, 1.0, -0.5, 0.2])
    pb = np.polynomial.Polynomial([2.0, 0.1, 0.3])
    cases = {
        "mul": (jmul(a, b), lambda x: pa(x) * pb(x)),
        "div": (jdiv(a, b), lambda x: pa(x) / pb(x)),
        "sqrt": (jsqrt(b), lambda x: np.sqrt(pb(x))),
        "sin": (jsincos(a)[0], lambda x: np.sin(pa(x))),
        "atan2": (jatan2(a, b), lambda x: np.arctan2(pa(x), pb(x))),
    }
    for name, (jet, f) in cases.items():
        np.testing.assert_allclose(jet[0], f(t), rtol=1e-12, err_msg=name)
        d1 = (f(t + h) - f(t - h)) / (2 * h)
        d2 = (f(t + h) - 2 * f(t) + f(t - h)) / h**2
        np.testing.assert_allclose(jet[1], d1, rtol=1e-5, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(jet[2], d2, rtol=1e-4, atol=1e-4, err_msg=name)


def _steady_circle(radius=0.3, p0=-0.15, seconds=2.0):
    nom = circle_nominal(radius, p0, None, PLANT)
    w = nom.omega
    t = np.arange(0.0, seconds, 0.01)
    eta = np.zeros((ORDER + 1, len(t)))
    eta[0], eta[1] = w * t, w
    s, c = jsincos(eta)
    zeta = math.sqrt(PLANT.L**2 - p0**2)
    rp = radius + p0
    px, py = rp * c, rp * s
    pz = np.zeros_like(px)
    pz[0] = 1.0 + zeta
    return nom, t, flat_map(t, [px, py, pz], eta, (0.0, 0.0, 1.0), PLANT)


def test_flat_map_of_the_steady_circle_is_the_papers_equilibrium():
    nom, t, fl = _steady_circle()
    for row in fl.rotating:
        np.testing.assert_allclose(row, nom.rotating_state(0.0), atol=1e-12)
    np.testing.assert_allclose(fl.w_inputs, np.tile(nom.rotating_inputs(), (len(t), 1)), atol=1e-9)
    for k in (0, 57, 133):
        np.testing.assert_allclose(fl.inputs[k, :3], nom.body_rates(t[k]), atol=1e-9)
        np.testing.assert_allclose(fl.rate_dot[k], nom.body_rate_derivatives(t[k]), atol=1e-8)


def test_linearisation_at_constant_omega_is_the_papers_circle_model():
    nom = circle_nominal(0.5, -0.25, None, PLANT)
    A, B = linearise(nom.rotating_state(0.0), nom.rotating_inputs(), nom.omega, 0.0, PLANT)
    ref = circle_model(nom)
    np.testing.assert_allclose(A, ref.A, atol=2e-6)
    np.testing.assert_allclose(B, ref.B, atol=2e-6)


def test_time_varying_frame_adds_the_euler_terms():
    """The varying-rate model against the O-frame model seen from a frame turning at
    eta(t) = Omega t + Omega' t^2 / 2: at t = 0 the frames coincide, and the second
    derivative of u = Rz(-eta) x is x'' + Omega^2 u + 2 Omega J^T u' ... + Omega' J^T u."""
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 0.3, 10), rng.normal(0, 0.2, 2)])
    x[3:5] *= 0.3
    u = np.array([0.2, -0.1, 10.0])
    w, wd = 1.3, 0.7
    base = rotating_dynamics_array(x, u, w, PLANT.g, PLANT.L)
    tv = np.array(rotating_dynamics_tv(x, u, w, wd, PLANT.g, PLANT.L))
    diff = tv - base
    np.testing.assert_allclose(diff[[5, 6, 8, 9]], [wd * x[1], -wd * x[0], wd * x[4], -wd * x[3]])
    np.testing.assert_array_equal(diff[[0, 1, 2, 3, 4, 7, 10, 11]], 0.0)


def test_tvlqr_at_constant_omega_and_radius_is_the_papers_design():
    nom, t, fl = _steady_circle(0.5, -0.25, seconds=8.0)
    n = len(t)
    A = np.empty((n, 12, 12))
    B = np.empty((n, 12, 3))
    for i in range(n):
        A[i], B[i] = linearise(fl.rotating[i], fl.w_inputs[i], fl.omega[i], 0.0, PLANT)
    Q, R = weights(CircleTuning())
    paper = circle_design(nom, CircleTuning()).K
    K, _ = tvlqr(t, A, B, Q, R)  # from the algebraic solution at the end
    assert np.abs(K - paper).max() < 1e-5
    # from a larger terminal cost the backward solution returns to the paper's gain
    # (from zero it would not: the pendulum is not seen by the position cost, so the
    # minimal solution ignores it; the design starts from the stabilising solution)
    S_end = scipy.linalg.solve_continuous_are(A[-1], B[-1], Q, R)
    K1, _ = tvlqr(t, A, B, Q, R, terminal=2.0 * S_end + np.eye(12))
    assert np.abs(K1[0] - paper).max() < 1e-4
    assert np.abs(K1[-1] - paper).max() > 1.0


@pytest.mark.parametrize(
    "kind, extra", [("circle_smooth", {}), ("circle_smooth", {"exit_after_s": 4.0}),
                    ("circle_smooth", {"radius_to": 1.0, "change_after_s": 4.0}),
                    ("figure8", {}), ("waypoints", {})]
)  # fmt: skip
def test_nominal_obeys_the_model(kind, extra):
    """The flat map's C/W nominal satisfies the varying-rate model (central differences
    of the samples against the right-hand side), ramps included."""
    cfg = TrajectoryConfig(kind=kind, sample_s=0.002, laps=1, period_s=4.0, **extra)
    t, jets, eta, center = pendulum_path(cfg, (0.0, 0.0, 1.0), PLANT, radius=0.5)
    fl = flat_map(t, jets, eta, center, PLANT)
    x = fl.rotating
    dx = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    f = np.array(
        [
            rotating_dynamics_tv(xi, ui, w, wd, PLANT.g, PLANT.L)
            for xi, ui, w, wd in zip(
                x[1:-1], fl.w_inputs[1:-1], fl.omega[1:-1], fl.omega_dot[1:-1], strict=True
            )
        ]
    )
    assert np.abs(dx - f).max() < 2e-4
    # starts at rest, upright above the setpoint
    np.testing.assert_allclose(fl.state[0, [0, 1, 2, 9, 10]], [0.0, 0.0, 1.0, 0.0, 0.0], atol=1e-12)
    if "radius_to" in extra:  # ends on the new circle's equilibrium (32)-(33)
        new = circle_nominal(1.0, circle_p0(1.0, None, None, cfg, PLANT)[0], None, PLANT)
        np.testing.assert_allclose(fl.rotating[-1], new.rotating_state(0.0), atol=1e-9)
    if kind != "circle_smooth" or "exit_after_s" in extra:  # ends at rest, upright
        np.testing.assert_allclose(fl.state[-1, 3:6], 0.0, atol=1e-9)
        np.testing.assert_allclose(fl.state[-1, 7:13], 0.0, atol=1e-9)
        assert fl.inputs[-1, 3] == pytest.approx(PLANT.g)


def test_flat_map_open_loop_in_the_fmu_reproduces_the_pendulum_path():
    """Nominal inputs fed open-loop to the FMU (ideal rate and thrust loops) from the
    nominal state, mid figure-eight: the pendulum's centre of mass follows the path for
    1 s within 1 mm (the upright pendulum doubles an error every 0.17 s). The FMU's
    loops are at their fastest (1 ms) and the command leads them by tau d/dt."""
    from flypend.harness.core.plant import FmuPlant

    cfg = TrajectoryConfig(kind="figure8", sample_s=0.001, period_s=4.0, laps=2, size_m=0.6)
    t, jets, eta, center = pendulum_path(cfg, (0.0, 0.0, 1.0), PLANT)
    fl = flat_map(t, jets, eta, center, PLANT)
    i0 = int(round(4.0 / 0.001))  # in the middle of the fast laps
    n = 1000
    x0 = fl.state[i0]
    q = euler_to_quat(*x0[6:9])
    u0 = fl.inputs[i0]
    start = dict(zip(("x", "y", "z", "vx", "vy", "vz"), map(float, x0[:6]), strict=True))
    start |= dict(zip(("qw", "qx", "qy", "qz"), q, strict=True))
    start |= {"omega_x": u0[0], "omega_y": u0[1], "omega_z": u0[2], "a": u0[3]}
    start |= {"r": x0[9], "s": x0[10], "r_dot": x0[11], "s_dot": x0[12]}
    plant = FmuPlant()
    try:
        tau = 1e-3  # the FMU's fastest loops; the command leads them by tau d/dt
        lags = {"tau_rate": tau, "tau_thrust_up": tau, "tau_thrust_down": tau}
        plant.reset(lags | {"max_angular_accel": 1e4}, start)
        u = fl.inputs.copy()
        u[:, :3] += tau * fl.rate_dot
        u[:, 3] += tau * np.gradient(fl.inputs[:, 3], fl.t)
        worst = 0.0
        for k in range(n):
            mid = 0.5 * (u[i0 + k] + u[i0 + k + 1])  # midpoint hold
            plant.set_command(*map(float, mid))
            assert plant.step_to((k + 1) * 0.001)
            y = plant.read()
            r, s_ = y[plant.index("r")], y[plant.index("s")]
            com = np.array(
                [
                    y[plant.index("x")] + r,
                    y[plant.index("y")] + s_,
                    y[plant.index("z")] + math.sqrt(PLANT.L**2 - r * r - s_ * s_),
                ]
            )
            worst = max(worst, float(np.linalg.norm(com - fl.pendulum[i0 + k + 1])))
    finally:
        plant.close()
    assert worst < 1e-3, worst


def test_plan_holds_the_circle_beyond_its_samples():
    cfg = TrajectoryConfig(kind="circle_smooth", ramp_s=2.0)
    plan = build_plan(cfg, (0.0, 0.0, 1.0), PLANT, radius=0.3, p0=-0.15)
    paper = circle_design(circle_nominal(0.3, -0.15, None, PLANT), CircleTuning()).K
    end = plan.duration
    a, b = plan.row(end), plan.row(end + 0.4)
    assert b[0] - a[0] == pytest.approx(plan.nominal.omega[-1] * 0.4)
    np.testing.assert_allclose(b[2:53], a[2:53])  # constant in C
    np.testing.assert_allclose(np.array(b[17:53]).reshape(3, 12), paper, atol=1e-5)
    # the rate lead turns with the phase: the final circle's, not the last sample's
    fc = circle_nominal(0.3, -0.15, None, PLANT)
    np.testing.assert_allclose(b[53:56], fc.body_rate_derivatives(b[0] / b[1]), atol=1e-12)
    np.testing.assert_allclose(a[53:56], fc.body_rate_derivatives(a[0] / a[1]), atol=1e-6)
    # the nominal in O turns on: (x, y) stays on the circle about the centre
    cx = plan.nominal.center[0]
    assert math.hypot(b[56] - cx, b[57]) == pytest.approx(0.3, abs=1e-9)


def test_config_errors_name_the_key():
    with pytest.raises(ValueError, match="trajectory.kind"):
        TrajectoryConfig(kind="spiral")
    with pytest.raises(ValueError, match="trajectory.laps"):
        TrajectoryConfig(laps=0)
    with pytest.raises(ValueError, match="circle_smooth"):
        ControllerConfig(scenario="trajectory", radius=0.5)
    with pytest.raises(ValueError, match="learning"):
        ControllerConfig(scenario="trajectory", learning=True)
    cfg = ControllerConfig.from_mapping(
        {"scenario": "trajectory", "trajectory": {"kind": "waypoints", "waypoints": [[1, 0, 0]]}}
    )
    assert cfg.trajectory.waypoints == ((1.0, 0.0, 0.0),)


@pytest.fixture(scope="module")
def runner():
    from flypend.harness.cosim.master import Runner

    r = Runner()
    yield r
    r.close()


def test_figure8_balances_in_the_fmu_with_loss_and_latency(runner, tmp_path):
    """The lemniscate (A = 0.5 m, 5 s laps) through the link with 0.1 % loss both ways
    and 30 ms from command to action, in the FMU co-simulation."""
    from flypend.harness.scenario import load_scenario

    sc = load_scenario(
        "figure8",
        [
            ("duration_s", 11.0),
            ("controller.trajectory.laps", 1),
            ("controller.trajectory.period_s", 5.0),
            ("uplink.loss_rate", 0.001),
            ("downlink.loss_rate", 0.001),
            ("uplink.latency_s", 0.03),
            ("controller.timing.command_latency", 0.03),
        ],
    )
    res = runner.run(sc, figures=False)
    s = res.summary
    assert s["balanced"], s.get("events")
    ts = res.timeseries
    on = ts["circling"] > 0.5
    assert ts["nom_x"][on].max() > 0.3 and ts["nom_y"][on].min() < -0.15  # it flew the eight
    assert ts["x"][on].max() > 0.3
    assert s["rms_pendulum_error_m"] < 0.01
    assert s["rms_position_error_m"] < 0.02
    from flypend.harness.figures.paper import draw_figures
    from flypend.harness.figures.trajectories import trajectory_figure

    drawn = draw_figures(ts, "trajectory", tmp_path)
    assert sorted(p.name for p in drawn) == ["fig4.png", "fig6.png"]
    png = trajectory_figure(ts, ts, tmp_path / "paths.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_smooth_entry_flies_a_circle_of_1_5_m(runner):
    from flypend.harness.scenario import load_scenario

    sc = load_scenario("circle_smooth", [("controller.radius", 1.5), ("duration_s", 12.0)])
    res = runner.run(sc, figures=False)
    assert res.summary["balanced"], res.summary.get("events")
    ts = res.timeseries
    late = ts["t"] > 8.0
    cx = -1.5
    rad = np.hypot(ts["x"][late] - cx, ts["y"][late])
    assert np.all(np.abs(rad - 1.5) < 0.1)
    assert res.summary["max_pendulum_angle_deg"] < 35.0
