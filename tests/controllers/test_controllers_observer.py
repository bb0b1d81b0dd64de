"""Observer (VI-A): marker geometry, convergence on noisy data, latency projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.controllers import layout
from flypend.controllers.dynamics import euler_to_quat, full_dynamics, rot_zyx
from flypend.controllers.observer import Observer, kalman_gain, measure
from flypend.controllers.params import ObserverTuning, PlantModel, Timing

P = PlantModel(tau_rate=0.0, tau_thrust=0.0)  # the paper's ideal input tracking
DT = 0.005


class _Lag:
    """First-order lag of the inputs, the truth for observers that model it."""

    def __init__(self, tau_rate, tau_thrust, u0):
        self.tr, self.tt, self.u = tau_rate, tau_thrust, list(u0)

    def step(self, uc, h):
        er = math.exp(-h / self.tr) if self.tr else 0.0
        et = math.exp(-h / self.tt) if self.tt else 0.0
        mid = [c + (a - c) * (math.sqrt(er) if i < 3 else math.sqrt(et))
               for i, (a, c) in enumerate(zip(self.u, uc, strict=True))]  # fmt: skip
        self.u = [c + (a - c) * (er if i < 3 else et)
                  for i, (a, c) in enumerate(zip(self.u, uc, strict=True))]  # fmt: skip
        return tuple(mid)


def _rk4(x, u, h):
    g, L = P.g, P.L
    k1 = full_dynamics(x, u, g, L)
    k2 = full_dynamics([a + h / 2 * b for a, b in zip(x, k1, strict=True)], u, g, L)
    k3 = full_dynamics([a + h / 2 * b for a, b in zip(x, k2, strict=True)], u, g, L)
    k4 = full_dynamics([a + h * b for a, b in zip(x, k3, strict=True)], u, g, L)
    return [
        a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
    ]


def _sample(x, plant=P, rng=None, noise=0.0):
    """Mocap sample of state x: position, quaternion, marker (with optional noise)."""
    a, b, c = x[layout.I_ALPHA], x[layout.I_BETA], x[layout.I_GAMMA]
    R = rot_zyx(a, b, c)
    r, s = x[layout.I_R], x[layout.I_S]
    zeta = math.sqrt(plant.L**2 - r * r - s * s)
    base = np.array(x[:3]) + R[:, 2] * plant.mount_offset
    marker = base + plant.pendulum_length / plant.L * np.array([r, s, zeta])
    pos = np.array(x[:3])
    if rng is not None:
        pos = pos + noise * rng.standard_normal(3)
        marker = marker + noise * rng.standard_normal(3)
    return tuple(pos), euler_to_quat(a, b, c), tuple(marker)


def _inputs(t):
    return (0.05 * math.sin(7 * t), 0.05 * math.sin(5 * t), 0.1, P.g + 0.5 * math.sin(3 * t))


def test_measure_geometry_with_mount_offset():
    plant = PlantModel(mount_offset=0.05)
    x = [0.0] * 13
    x[:3] = [0.3, -0.2, 1.1]
    x[layout.I_ALPHA], x[layout.I_BETA], x[layout.I_GAMMA] = 0.4, 0.2, -0.15
    x[layout.I_R], x[layout.I_S] = 0.05, -0.08
    pos, q, marker = _sample(x, plant)
    meas, seen = measure(pos, q, marker, plant)
    assert seen
    assert np.allclose(meas, [0.3, -0.2, 1.1, 0.4, 0.2, -0.15, 0.05, -0.08], atol=1e-12)
    # without the offset the base would be wrong: r, s come out biased
    wrong, _ = measure(pos, q, marker, PlantModel(), tolerance=0.5)
    assert not np.allclose(wrong[6:], meas[6:], atol=1e-3)


@pytest.mark.parametrize(
    "marker", [(math.nan,) * 3, (0.0, 0.0, 1.0 - 1.15), (0.0, 0.0, 1.0 + 0.5), (2.0, 0.0, 1.0)]
)
def test_measure_rejects_absent_or_misplaced_marker(marker):
    meas, seen = measure((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), marker, P)
    assert not seen and math.isnan(meas[6]) and math.isnan(meas[7])


def _run(noise, seconds=0.8, seed=1):
    rng = np.random.default_rng(seed)
    obs = Observer(P, Timing(), ObserverTuning())
    x = [0.0] * 13
    x[:3] = [0.0, 0.0, 1.0]
    x[layout.I_VX], x[layout.I_VY], x[layout.I_VZ] = 0.5, -0.3, 0.2  # not measured
    x[layout.I_R], x[layout.I_RD] = 0.001, 0.01
    errs = []
    n = int(round(seconds / DT))
    for k in range(n):
        t = k * DT
        pos, q, marker = _sample(x, rng=rng, noise=noise)
        meas, seen = measure(pos, q, marker, P)
        assert seen
        obs.update(t, meas, seen)
        errs.append(np.array(x) - obs.x)
        u = _inputs(t)
        obs.record_command(t, u)
        for _ in range(5):
            x = _rk4(x, u, DT / 5)
    return np.array(errs)


def test_observer_converges_without_noise():
    e = _run(0.0)
    assert np.abs(e[0, layout.I_VX]) == pytest.approx(0.5)  # starts wrong
    assert np.max(np.abs(e[-40:])) < 1e-4  # model matches: the error goes to zero


def test_observer_converges_on_noisy_data():
    noise = 1e-3
    e = _run(noise)
    tail = e[-80:]  # last 0.4 s
    rms = np.sqrt(np.mean(tail**2, axis=0))
    i = layout.index
    assert np.all(rms[list(i(("x", "y", "z")))] < noise)  # filtered below the raw noise
    assert np.all(rms[list(i(("vx", "vy", "vz")))] < 0.03)
    assert np.all(rms[list(i(("r", "s")))] < 2 * noise)
    assert np.all(rms[list(i(("r_dot", "s_dot")))] < 0.05)
    # finite-differenced raw positions would be far noisier: sqrt(2) noise / dt = 0.28 m/s
    assert rms[layout.I_VX] < 0.1 * math.sqrt(2) * noise / DT


@pytest.mark.parametrize("tau", (0.0, 0.02))
def test_projection_removes_known_lag(tau):
    """The estimate is 10 ms old and the command acts 20 ms later; project 30 ms ahead.

    With ``tau`` > 0 the vehicle follows the commands through the on-board lag, which the
    observer models (PlantModel.tau_rate, tau_thrust).
    """
    timing = Timing()
    plant = PlantModel(tau_rate=tau, tau_thrust=tau)
    obs = Observer(plant, timing, ObserverTuning())
    lag = _Lag(tau, tau, (0.0, 0.0, 0.0, P.g))
    x = [0.0] * 13
    x[:3] = [0.0, 0.0, 1.0]
    x[layout.I_VX] = 1.0
    x[layout.I_BETA] = 0.01
    truth = {}
    n = 100
    for k in range(n + 10):
        t = k * DT
        truth[k] = list(x)
        # command known in advance: rates change every 20 ms
        u = (0.0, 0.3 * math.sin(9 * t), 0.0, P.g + 1.0 * math.cos(2 * t))
        obs.record_command(t, u)
        if k < n:
            meas, seen = measure(*_sample(x), P)
            obs.update(t, meas, seen)
        for _ in range(20):
            x = _rk4(x, lag.step(u, DT / 20), DT / 20)
    t_last = (n - 1) * DT
    ahead = 6  # 30 ms
    true_future = np.array(truth[n - 1 + ahead])
    proj = np.array(obs.project(t_last + ahead * DT))
    lag_err = np.abs(obs.x - true_future)
    proj_err = np.abs(proj - true_future)
    for name in ("x", "vx", "vz", "beta", "r"):
        i = layout.STATE_NAMES.index(name)
        assert lag_err[i] > 1e-3, name  # the lag is visible ...
        assert proj_err[i] < 0.02 * lag_err[i], name  # ... and the projection removes it


def test_projection_is_pure_and_needs_a_sample():
    obs = Observer(P, Timing(), ObserverTuning())
    with pytest.raises(ValueError, match="no sample"):
        obs.project(0.1)
    meas, seen = measure((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15), P)
    obs.update(0.0, meas, seen)
    before = obs.x.copy()
    obs.project(0.05)
    assert np.array_equal(before, obs.x)
    with pytest.raises(ValueError, match="time order"):
        obs.record_command(1.0, (0, 0, 0, 9.81))
        obs.record_command(0.5, (0, 0, 0, 9.81))


@pytest.mark.parametrize("bad", [0.0, -0.01, math.nan])
def test_observer_rejects_a_bad_substep(bad):
    with pytest.raises(ValueError, match="max_substep must be > 0 s"):
        Observer(P, Timing(), ObserverTuning(), max_substep=bad)


def test_pendulum_states_held_until_seen():
    obs = Observer(P, Timing(), ObserverTuning())
    absent = (math.nan, math.nan, math.nan)
    for k in range(20):
        meas, seen = measure((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), absent, P)
        obs.update(k * DT, meas, seen)
    assert not obs.pendulum_valid and not obs.x[list(layout.index(("r", "s")))].any()
    marker = (0.1 * 1.15 / P.L, 0.0, 1.0 + 1.15 / P.L * math.sqrt(P.L**2 - 0.01))
    meas, seen = measure((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), marker, P)
    obs.update(20 * DT, meas, seen)
    assert obs.pendulum_valid and obs.x[layout.I_R] == pytest.approx(0.1)


def test_kalman_gain_rejects_undetectable():
    Ad = np.array([[1.1]])
    with pytest.raises(ValueError, match="observer"):
        kalman_gain(Ad, np.zeros((1, 1)), np.eye(1), np.eye(1))
