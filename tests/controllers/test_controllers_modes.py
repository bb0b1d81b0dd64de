"""Mode logic (VI-B, VI-C) and frame conversions for the circle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.controllers import layout
from flypend.controllers.controller import ControllerConfig, PendulumController
from flypend.controllers.conversion import (
    body_rates_from_w_rates,
    from_rotating,
    to_rotating,
    yaw_rate_hold,
)
from flypend.controllers.dynamics import euler_rates_from_body_rates
from flypend.controllers.interface import MocapSample
from flypend.controllers.modes import Mode, ModeInputs, ModeMachine
from flypend.controllers.nominal import circle_nominal
from flypend.controllers.params import ModeTuning, PlantModel

P = PlantModel()
ELL = P.pendulum_length
ABSENT = (math.nan, math.nan, math.nan)


def _marker(tilt=0.0, pos=(0.0, 0.0, 1.0)):
    return (pos[0] + ELL * math.sin(tilt), pos[1], pos[2] + ELL * math.cos(tilt))


def _drive(ctrl, t_end, marker_at, t0=0.0):
    """Feed 200 Hz samples of a vehicle at rest, step at 50 Hz; return (t, mode) pairs."""
    modes = []
    for k in range(int(round(t0 / 0.005)), int(round(t_end / 0.005))):
        t = k * 0.005
        ctrl.observe(MocapSample(t, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), marker_at(t)))
        if k % 4 == 0:
            ctrl.step(t + 0.01)
            modes.append((t + 0.01, Mode(int(ctrl.diagnostics()["mode"]))))
    return modes


def _first(modes, mode):
    return next(t for t, m in modes if m is mode)


def test_engage_after_half_a_second_as_in_the_paper():
    """Pendulum placed at 4.25 s; balancing engages once r~, s~ stayed small 0.5 s."""
    ctrl = PendulumController(ControllerConfig())
    modes = _drive(ctrl, 6.0, lambda t: ABSENT if t < 4.25 else _marker())
    assert all(m is Mode.WAITING for t, m in modes if t < 4.25)
    assert 4.25 <= _first(modes, Mode.SETTLING) < 4.3
    assert 4.75 <= _first(modes, Mode.BALANCING) < 4.8
    assert modes[-1][1] is Mode.BALANCING


def test_settling_restarts_when_pendulum_moves():
    ctrl = PendulumController(ControllerConfig())
    modes = _drive(ctrl, 2.0, lambda t: _marker(0.2 if 0.3 < t < 0.4 else 0.0))
    assert 0.9 <= _first(modes, Mode.BALANCING) < 0.95  # 0.5 s after 0.4 s


def test_drop_reported_and_position_held():
    ctrl = PendulumController(ControllerConfig())
    modes = _drive(ctrl, 1.5, lambda t: _marker(0.0 if t < 1.0 else math.radians(45)))
    assert _first(modes, Mode.DROPPED) >= 1.0
    assert modes[-1][1] is Mode.DROPPED
    # latched even if the marker comes back upright
    modes = _drive(ctrl, 2.0, lambda t: _marker(), t0=1.5)
    assert all(m is Mode.DROPPED for _, m in modes)
    ctrl.reset()
    assert ctrl.mode is Mode.WAITING


def test_marker_loss_while_balancing_is_a_drop():
    ctrl = PendulumController(ControllerConfig())
    modes = _drive(ctrl, 1.5, lambda t: _marker() if t < 1.0 else ABSENT)
    t_drop = _first(modes, Mode.DROPPED)
    assert 1.1 <= t_drop < 1.15  # marker_timeout = 0.1 s


def _tilted(k, roll=0.1):
    """A hovering vehicle rolled by ``roll`` [rad] at sample k (quaternion w, x, y, z)."""
    return MocapSample(
        k * 0.005, (0.0, 0.0, 1.0), (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0), _marker()
    )


def test_motion_capture_loss_levels_the_vehicle_with_bounded_cost():
    """No samples for mocap_timeout: NO_MOCAP, level rates at hover thrust, and the
    estimate is dead-reckoned so projections and the command history stay bounded."""
    ctrl = PendulumController(ControllerConfig())
    _drive(ctrl, 1.0, lambda t: _marker())
    assert ctrl.mode is Mode.BALANCING
    for k in range(200, 240):  # the vehicle rolls by 0.1 rad, then the feed stops
        ctrl.observe(_tilted(k))
    obs = ctrl.observer
    cmds = []
    for j in range(500):  # 10 s without a sample
        t = 1.2 + 0.02 * j
        c = ctrl.step(t)
        cmds.append((t, ctrl.mode, c, ctrl.diagnostics()["est_gamma"]))
        assert t - obs.t <= ctrl.config.modes.mocap_timeout + 1e-9 or t < 1.3
        assert len(obs._hist_t) <= 260
    lost = [(t, c, roll) for t, m, c, roll in cmds if m is Mode.NO_MOCAP]
    assert len(lost) == 495 and lost[0][0] <= 1.2 + 0.1 + 0.02 + 1e-9
    assert all(math.isfinite(v) for _, c, _ in lost for v in (c.omega_x, c.omega_y, c.a))
    assert all(c.a == ctrl.config.plant.g for _, c, _ in lost)
    # the rate opposes the dead-reckoned roll, which decays to level
    assert all(c.omega_x * roll < 0.0 for _, c, roll in lost[:50])
    assert abs(lost[0][2]) > 0.03 and abs(lost[-1][2]) < 1e-6
    d = ctrl.diagnostics()
    assert d["mode"] == float(Mode.NO_MOCAP) and math.isnan(d["x_est_err"])
    # the feed returns with the pendulum up: balancing goes on from fresh estimates
    t0 = 1.2 + 0.02 * 500
    for k in range(round(t0 / 0.005), round(t0 / 0.005) + 40):
        ctrl.observe(MocapSample(k * 0.005, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), _marker()))
    ctrl.step(t0 + 0.2)
    assert ctrl.mode is Mode.BALANCING
    assert obs.t == pytest.approx(t0 + 39 * 0.005)


def test_motion_capture_back_with_the_pendulum_down_is_a_drop():
    ctrl = PendulumController(ControllerConfig())
    _drive(ctrl, 1.0, lambda t: _marker())
    assert ctrl.mode is Mode.BALANCING
    ctrl.step(1.5)
    assert ctrl.mode is Mode.NO_MOCAP
    _drive(ctrl, 1.7, lambda t: _marker(math.radians(60)), t0=1.6)
    assert ctrl.mode is Mode.DROPPED


def test_motion_capture_back_without_the_marker_waits_for_it():
    """A missing marker frame right after the return is tolerated as while balancing;
    no marker for marker_timeout after the return is a drop."""
    for gap, want in ((0.02, Mode.BALANCING), (0.3, Mode.DROPPED)):
        ctrl = PendulumController(ControllerConfig())
        _drive(ctrl, 1.0, lambda t: _marker())
        ctrl.step(1.5)
        assert ctrl.mode is Mode.NO_MOCAP
        modes = _drive(ctrl, 2.0, lambda t, g=gap: ABSENT if t < 1.6 + g else _marker(), t0=1.6)
        assert modes[0][1] is Mode.NO_MOCAP  # the first step back, no marker yet
        assert ctrl.mode is want, gap


def test_motion_capture_loss_before_the_pendulum_returns_to_waiting():
    ctrl = PendulumController(ControllerConfig())
    _drive(ctrl, 1.0, lambda t: ABSENT)
    ctrl.step(1.5)
    assert ctrl.mode is Mode.NO_MOCAP
    _drive(ctrl, 2.0, lambda t: ABSENT, t0=1.6)
    assert ctrl.mode is Mode.WAITING


def test_circle_switch_at_given_time():
    cfg = ControllerConfig(scenario="circle", radius=0.1, circle_start=2.0)
    ctrl = PendulumController(cfg)
    modes = _drive(ctrl, 2.5, lambda t: _marker())
    assert _first(modes, Mode.BALANCING) < 2.0
    assert 2.0 <= _first(modes, Mode.CIRCLING) < 2.03
    d = ctrl.diagnostics()
    assert math.isfinite(d["u_est_err"]) and math.isfinite(d["p_est_err"])


def test_circle_delay_counts_from_the_first_engagement():
    """With circle_delay the switch comes that long after balancing first engaged,
    whatever the ground time (a pendulum placed at 7.3 s: balancing at 7.8 s, the
    circle 1.5 s later); circle_start is then not used."""
    cfg = ControllerConfig(scenario="circle", radius=0.1, circle_start=2.0, circle_delay=1.5)
    ctrl = PendulumController(cfg)
    modes = _drive(ctrl, 9.6, lambda t: ABSENT if t < 7.3 else _marker())
    engaged = _first(modes, Mode.BALANCING)
    assert 7.8 <= engaged < 7.85
    assert all(m is not Mode.CIRCLING for t, m in modes if t < engaged + 1.5)
    assert engaged + 1.5 <= _first(modes, Mode.CIRCLING) < engaged + 1.53


def test_circle_delay_runs_from_the_first_engagement_through_a_mocap_gap():
    m = ModeMachine(ModeTuning(engage_hold_time=0.0, mocap_timeout=0.1), 0.0, circle_delay=1.0)
    up = lambda t: ModeInputs(t, True, t, 0.0, 0.0, 0.0, t)  # noqa: E731
    assert m.update(up(10.0)) is Mode.BALANCING and m.engaged_at == 10.0
    assert m.update(ModeInputs(10.5, True, 10.2, 0.0, 0.0, 0.0, 10.2)) is Mode.NO_MOCAP
    assert m.update(up(10.6)) is Mode.BALANCING  # back: the delay still counts from 10 s
    assert m.update(up(10.99)) is Mode.BALANCING
    assert m.update(up(11.0)) is Mode.CIRCLING
    m.reset()
    assert m.engaged_at is None
    assert m.update(up(20.0)) is Mode.BALANCING and m.update(up(20.5)) is Mode.BALANCING


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, True, "1"])
def test_circle_delay_is_a_time_or_unset(bad):
    with pytest.raises(ValueError, match="circle_delay"):
        ControllerConfig(scenario="circle", radius=0.1, circle_delay=bad)


def test_machine_direct():
    m = ModeMachine(ModeTuning(engage_hold_time=0.0), circle_start=None)
    assert m.update(ModeInputs(0.0, True, 0.0, 0.0, 0.0, 0.0, 0.0)) is Mode.BALANCING
    assert m.update(ModeInputs(100.0, True, 100.0, 0.0, 0.0, 0.0, 100.0)) is Mode.BALANCING
    assert m.update(ModeInputs(100.1, True, 100.1, 0.3, 0.0, 0.8, 100.1)) is Mode.DROPPED
    assert [int(x) for x in Mode] == [0, 1, 2, 3, 4, 5]


@pytest.mark.parametrize(
    "before, angle, after",
    [
        (Mode.BALANCING, 0.1, Mode.BALANCING),  # still up: balance on
        (Mode.BALANCING, 0.8, Mode.DROPPED),  # fell while the feed was away
        (Mode.WAITING, 0.1, Mode.WAITING),
    ],
)
def test_machine_no_mocap_and_back(before, angle, after):
    m = ModeMachine(ModeTuning(engage_hold_time=0.0, mocap_timeout=0.1))
    upright = before is Mode.BALANCING
    assert m.update(ModeInputs(1.0, upright, 1.0, 0.0 if upright else 0.5, 0.0, 0.0, 1.0)) is before
    assert m.update(ModeInputs(1.09, upright, 1.0, 0.0, 0.0, 0.0, 1.0)) is before  # not yet
    assert m.update(ModeInputs(1.12, upright, 1.0, 0.0, 0.0, 0.0, 1.0)) is Mode.NO_MOCAP
    assert m.update(ModeInputs(5.0, upright, 1.0, 0.0, 0.0, 0.0, 1.0)) is Mode.NO_MOCAP
    assert m.since == 1.12
    back = m.update(ModeInputs(5.02, True, 5.01, 0.0, 0.0, angle, 5.01))
    assert back is after and m.since == 5.02


# ---------------------------------------------------------------- conversions
@pytest.mark.parametrize("theta", (0.0, 0.7, -2.5))
def test_rotating_round_trip(theta):
    rng = np.random.default_rng(3)
    center = (0.3, -0.2, 1.0)
    for _ in range(5):
        xc = list(rng.normal(0, 0.1, 12))
        xs = from_rotating(xc, theta, 2.0, center, alpha=0.3)
        assert np.allclose(to_rotating(xs, theta, 2.0, center), xc, atol=1e-12)


def test_nominal_maps_to_constant_rotating_state():
    n = circle_nominal(0.3)
    center = (0.0, 0.0, 1.0)
    for t in (0.0, 0.4, 1.3):
        xc = to_rotating(list(n.state(t, center)), n.omega * t, n.omega, center)
        assert np.allclose(xc, n.rotating_state(0.0), atol=1e-12)


@pytest.mark.parametrize("R", (0.1, 0.5))
def test_w_rates_to_body_rates_reproduce_nominal(R):
    """(mu', nu') = 0 with yaw held at 0 gives the nominal body rates of (26)-(28), (6)."""
    n = circle_nominal(R)
    for t in (0.0, 0.3, 1.1):
        alpha, beta, gamma = n.attitude(t)
        wx, wy = body_rates_from_w_rates(
            alpha, beta, gamma, n.mu0, n.nu0, 0.0, 0.0, n.omega * t, n.omega
        )
        wz = yaw_rate_hold(beta, gamma, wy, 0.0)
        assert np.allclose((wx, wy, wz), n.body_rates(t), atol=1e-12)
        assert euler_rates_from_body_rates(beta, gamma, wx, wy, wz)[0] == pytest.approx(0.0)


def test_w_rates_turn_the_thrust_direction():
    """Finite check: the body rates make d = R e_z move as Ry(mu) Rx(nu) e_z asks."""
    from flypend.controllers.dynamics import rot_zyx, thrust_direction_w

    alpha, beta, gamma = 0.2, 0.1, -0.05
    R = rot_zyx(alpha, beta, gamma)
    dO = R[:, 2]
    theta, omega = 0.4, 3.0
    c, s = math.cos(theta), math.sin(theta)
    dw = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ dO
    nu = -math.asin(dw[1])
    mu = math.atan2(dw[0], dw[2])
    mu_dot, nu_dot = 0.7, -0.4
    wx, wy = body_rates_from_w_rates(alpha, beta, gamma, mu, nu, mu_dot, nu_dot, theta, omega)
    h = 1e-6
    d_next = (
        np.array([[math.cos(theta + omega * h), -math.sin(theta + omega * h), 0],
                  [math.sin(theta + omega * h), math.cos(theta + omega * h), 0], [0, 0, 1]])
        @ np.array(thrust_direction_w(mu + mu_dot * h, nu + nu_dot * h))
    )  # fmt: skip
    d_rate = (d_next - dO) / h
    assert np.allclose(d_rate, R @ np.array([wy, -wx, 0.0]), atol=1e-5)
    assert layout.CIRCLE_STATES[-2:] == ("mu", "nu")


def test_update_values_is_update_of_the_mode_inputs():
    """The controller's hot path (update_values) walks the machine as update does."""
    tu = ModeTuning(engage_hold_time=0.1)
    a, b = ModeMachine(tu, 1.0), ModeMachine(tu, 1.0)
    modes = set()
    rng = np.random.default_rng(3)
    last = -math.inf
    for k in range(400):
        t = 0.02 * k
        seen = bool(rng.random() < 0.97)
        last = t if seen else last
        sample_t = t if rng.random() < 0.98 else t - 1.0
        r, s = rng.normal(0.0, 0.008, 2) if seen else (math.nan, math.nan)
        angle = abs(float(rng.normal(0.0, 0.25))) if seen else math.nan
        m = ModeInputs(t, seen, last, float(r), float(s), angle, sample_t)
        assert a.update(m) is b.update_values(*m)
        assert (a.mode, a.since, a.engaged_at) == (b.mode, b.since, b.engaged_at)
        modes.add(a.mode)
    assert len(modes) >= 4, modes
