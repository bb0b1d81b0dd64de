"""Closed loop on the controller's own model (no FMU): 50 Hz, 10 ms mocap + 20 ms uplink.

The simulated vehicle follows the commands through the on-board lag of fmu/spec.py
(``tau_rate`` = 20 ms on the rates, the same constant on thrust), as the FMU does.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.controllers import DIAGNOSTIC_KEYS, layout
from flypend.controllers.controller import ControllerConfig, PendulumController
from flypend.controllers.modes import Mode
from flypend.controllers.params import ModeTuning, PlantModel
from flypend.controllers.sim import simulate

NOW = ModeTuning(engage_hold_time=0.0)  # the pendulum starts balanced: engage at once
TAU = PlantModel().tau_rate


def _x0(r=0.0, s=0.0):
    x = np.zeros(layout.N_STATES)
    x[layout.I_Z] = 1.0
    x[layout.I_R], x[layout.I_S] = r, s
    return x


@pytest.mark.parametrize("noise", (0.0, 1e-3))
def test_hover_balances_from_r_offset(noise):
    ctrl = PendulumController(ControllerConfig(modes=NOW))
    res = simulate(ctrl, _x0(r=0.015, s=-0.01), 6.0, noise=noise, seed=2, tau_rate=TAU)
    modes = {d["mode"] for d in res.diagnostics}
    assert res.fell_at is None and float(Mode.DROPPED) not in modes
    tail = res.states[res.t > 4.0]
    assert np.max(np.abs(tail[:, [layout.I_R, layout.I_S]])) < 0.005
    assert np.max(np.abs(tail[:, [layout.I_X, layout.I_Y]])) < 0.02
    assert np.max(np.abs(tail[:, layout.I_Z] - 1.0)) < 0.01
    assert np.max(np.abs(res.commands[:, :3])) < 3.0  # rates stay moderate


def test_hover_returns_to_setpoint():
    ctrl = PendulumController(ControllerConfig(setpoint=(0.3, -0.2, 1.2), modes=NOW))
    res = simulate(ctrl, _x0(), 8.0, tau_rate=TAU)
    end = res.states[-1]
    assert np.allclose(end[[layout.I_X, layout.I_Y, layout.I_Z]], (0.3, -0.2, 1.2), atol=0.01)
    assert abs(end[layout.I_R]) < 0.005


@pytest.mark.parametrize(("radius", "tau"), [(0.1, TAU), (0.3, TAU), (0.5, TAU), (0.1, 0.0)])
def test_circle_balances(radius, tau):
    plant = PlantModel(tau_rate=tau, tau_thrust=tau)
    cfg = ControllerConfig(
        scenario="circle", radius=radius, circle_start=1.0, modes=NOW, plant=plant
    )
    ctrl = PendulumController(cfg)
    res = simulate(ctrl, _x0(r=0.002), 7.0, tau_rate=tau, noise=1e-3)
    assert res.fell_at is None
    d = res.diagnostics
    assert d[-1]["mode"] == float(Mode.CIRCLING)
    late = [k for k, t in enumerate(res.t) if t > 5.0]
    for key, bound in (("u_est_err", 0.03), ("v_est_err", 0.03), ("w_est_err", 0.02),
                       ("p_est_err", 0.02), ("q_est_err", 0.02)):  # fmt: skip
        assert max(abs(d[k][key]) for k in late) < bound * max(1.0, radius / 0.1), key
    # the vehicle really flies the circle in O
    cx = 0.0 - radius
    rad = np.hypot(res.states[late, layout.I_X] - cx, res.states[late, layout.I_Y])
    assert np.all(np.abs(rad - radius) < 0.03)
    ang = np.unwrap(np.arctan2(res.states[late, layout.I_Y], res.states[late, layout.I_X] - cx))
    omega = np.polyfit(res.t[late], ang, 1)[0]
    assert omega == pytest.approx(ctrl.nominal.omega, rel=0.02)


def test_diagnostic_keys_documented():
    ctrl = PendulumController(ControllerConfig(modes=NOW))
    res = simulate(ctrl, _x0(r=0.01), 0.5, tau_rate=TAU)
    d = res.diagnostics[-1]
    assert tuple(d) == DIAGNOSTIC_KEYS
    for name in layout.STATE_NAMES:
        assert math.isfinite(d[f"est_{name}"])
    for k in ("r_est_err", "s_est_err", "x_est_err", "y_est_err"):
        assert math.isfinite(d[k])
    assert math.isnan(d["p_est_err"])  # not on the circle
    # the estimate used by the law is the state 20 ms ahead: close to the truth
    assert abs(d["est_r"] - res.states[-1][layout.I_R]) < 5e-3


def test_latency_projection_is_what_keeps_it_up():
    """With an 80 ms uplink the projection (VI-A) balances; without it the pendulum falls."""
    from flypend.controllers.params import Timing

    results = {}
    for assumed in (0.08, 0.0):
        cfg = ControllerConfig(modes=NOW, timing=Timing(command_latency=assumed))
        res = simulate(PendulumController(cfg), _x0(r=0.01), 6.0, uplink_delay=0.08, tau_rate=TAU)
        fell = res.fell_at is not None or res.diagnostics[-1]["mode"] == float(Mode.DROPPED)
        results[assumed] = fell
    assert results == {0.08: False, 0.0: True}
