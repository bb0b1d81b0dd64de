"""Thrust that finds itself, and a vehicle that starts on the ground.

Closed loops on the controller's own model (:mod:`flypend.controllers.sim`) whose
vehicle makes ``thrust_gain`` times the commanded specific thrust (a mis-set full
thrust), and sits on a ground, clamped there for 2.5 s after the mode change as
ArduCopter spooling up. The FMU co-simulation test is in tests/harness/test_harness_thrust.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.controllers import ControllerConfig, Mode, PendulumController
from flypend.controllers.interface import MocapSample
from flypend.controllers.params import PlantModel
from flypend.controllers.sim import simulate

G = PlantModel().g
TAU = PlantModel().tau_rate
Z_GROUND = 0.011  # m: where ArduCopter's pose sat on the ground


def _hover(k: float, seconds: float = 10.0, **cfg):
    ctrl = PendulumController(ControllerConfig(**cfg))
    x0 = np.zeros(13)
    x0[2] = 1.0
    res = simulate(ctrl, x0, seconds, noise=2e-4, tau_rate=TAU, thrust_gain=k, marker=False)
    return ctrl, res


def _diag(res, key):
    return np.array([d[key] for d in res.diagnostics])


@pytest.mark.parametrize("k", [0.7, 1.3])
def test_without_the_estimator_a_wrong_thrust_scale_is_a_height_offset(k):
    _, res = _hover(k, 6.0)
    ez = res.states[res.t > 4.0, 2] - 1.0
    assert np.abs(ez).min() > 0.1  # the issue's 0.65 m, in this loop's gains


@pytest.mark.parametrize("k", [0.7, 0.85, 1.15, 1.3])
def test_the_estimator_finds_the_thrust_gain(k):
    ctrl, res = _hover(k, thrust_estimator=True)
    late = res.t >= 5.0
    assert np.abs(res.states[late, 2] - 1.0).max() < 0.01
    assert ctrl.thrust_gain == pytest.approx(k, abs=0.01)
    d = ctrl.diagnostics()
    assert d["est_thrust_gain"] == pytest.approx(ctrl.thrust_gain, abs=1e-3)
    assert d["est_hover_thrust"] == pytest.approx(G / k, rel=0.01)
    # the command that hovers is the estimate's, in the vehicle's command units
    assert np.median(res.commands[late, 3]) == pytest.approx(G / k, rel=0.01)


def test_the_estimate_also_serves_the_level_law_without_motion_capture():
    ctrl, _ = _hover(0.8, 6.0, thrust_estimator=True)
    k = ctrl.thrust_gain
    t = 6.0 + 0.5  # no sample since 6 s: NO_MOCAP levels at the estimated hover thrust
    c = ctrl.step(t)
    assert ctrl.mode is Mode.NO_MOCAP
    assert c.a == pytest.approx(G / k) and k == pytest.approx(0.8, abs=0.01)


def test_a_seed_from_the_autopilot_is_used_from_the_first_command_and_kept_across_reset():
    ctrl = PendulumController(ControllerConfig())
    ctrl.set_hover_thrust(0.375 * 20.0)  # MOT_THST_HOVER 0.375 with --full-thrust 20
    assert ctrl.thrust_gain == pytest.approx(G / 7.5)
    ctrl.reset()
    assert ctrl.hover_thrust == pytest.approx(7.5)
    assert ctrl.step(0.0).a == pytest.approx(7.5)  # no sample yet: hover thrust
    assert ctrl.diagnostics()["est_hover_thrust"] == pytest.approx(7.5)
    # a right seed, no estimator: the hover is right from the start
    ctrl, res = _hover(G / 7.5, 6.0, hover_thrust=7.5)
    assert np.abs(res.states[res.t > 1.0, 2] - 1.0).max() < 0.01
    assert ctrl.thrust_gain == pytest.approx(G / 7.5)  # fixed without the estimator


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, 100.0, 2.0])
def test_an_implausible_seed_is_a_clear_error(bad):
    ctrl = PendulumController(ControllerConfig())
    with pytest.raises(ValueError, match="hover_thrust"):
        ctrl.set_hover_thrust(bad)
    with pytest.raises(ValueError, match="hover_thrust"):
        ControllerConfig(hover_thrust=bad)


def test_the_estimate_is_clipped():
    ctrl, _ = _hover(3.0, 3.0, thrust_estimator=True)  # beyond gain_max
    assert ctrl.thrust_gain <= ctrl.config.thrust_tuning.gain_max


def test_the_options_are_config_keys():
    cfg = ControllerConfig.from_mapping(
        {
            "thrust_estimator": True,
            "start_on_ground": True,
            "hover_thrust": 7.5,
            "thrust_tuning": {"gain_std": 0.2},
            "liftoff": {"climb": 0.05},
            "gate": {"recover_samples": 5},
        }
    )
    assert cfg.thrust_tuning.gain_std == 0.2 and cfg.liftoff.climb == 0.05
    with pytest.raises(ValueError, match="unknown keys"):
        ControllerConfig.from_mapping({"liftoff": {"height": 1.0}})


# -- on the ground ---------------------------------------------------------------------------


def _from_ground(k: float, on_ground: bool, seconds: float = 10.0):
    ctrl = PendulumController(ControllerConfig(thrust_estimator=True, start_on_ground=on_ground))
    x0 = np.zeros(13)
    x0[2] = Z_GROUND
    res = simulate(
        ctrl, x0, seconds, noise=2e-4, tau_rate=TAU, thrust_gain=k,
        ground_z=Z_GROUND, clamped_until=2.5, marker=False,
    )  # fmt: skip
    return ctrl, res


def test_on_the_ground_the_observer_does_not_climb_before_the_fix():
    """The issue's symptom, with the ground handling off: est_vz climbs on the ground
    and the thrust estimate runs into its clip."""
    ctrl, res = _from_ground(1.0, on_ground=False, seconds=2.5)
    assert np.nanmax(_diag(res, "est_vz")) > 0.2
    assert _diag(res, "est_thrust_gain")[-1] == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize("k", [0.7, 1.0, 1.3])
def test_clamped_for_two_and_a_half_seconds_then_lift_off(k):
    ctrl, res = _from_ground(k, on_ground=True)
    t, z, vz = res.t, res.states[:, 2], res.states[:, 5]
    est_vz, est_z = _diag(res, "est_vz"), _diag(res, "est_z")
    ground = _diag(res, "on_ground")
    clamped = (t > 0.0) & (t < 2.5)
    assert np.all(est_vz[clamped] == 0.0)  # not integrated into the ground
    assert np.abs(est_z[clamped] - Z_GROUND).max() < 0.002
    assert np.all(ground[clamped] == 1.0)
    assert np.all(_diag(res, "est_thrust_gain")[clamped] == 1.0)  # frozen
    # lift-off detected after the clamp, once the vehicle climbed
    t_lift = t[np.argmax(ground == 0.0)]
    assert 2.5 < t_lift < 3.0
    assert not ctrl.on_ground
    assert any(m.startswith("lift-off: climbed") for _, m in ctrl.events)
    # no bias after lift-off: once the thrust estimate has converged (a wrong thrust
    # model biases any observer), the estimate (projected over the 20 ms latency, one
    # log row) follows the true vertical velocity
    after = (t > t_lift + 2.0)[:-1]
    err = est_vz[:-1][after] - vz[1:][after]
    assert abs(np.mean(err)) < 0.005
    assert np.abs(err).max() < 0.05
    # and the height holds within 1 cm from 5 s after lift-off
    assert np.abs(z[t > t_lift + 5.0] - 1.0).max() < 0.01


def test_a_fall_is_flight_too():
    """A vehicle declared on the ground that is really flying (it sinks): the fall
    ends the ground state."""
    ctrl = PendulumController(ControllerConfig(start_on_ground=True))
    for k in range(100):
        t = 0.005 * k
        z = 1.0 - 2.0 * t * t
        ctrl.observe(MocapSample(t, (0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3))
        if k % 4 == 0:
            ctrl.step(t + 0.001)
    assert not ctrl.on_ground
    assert any(m.startswith("lift-off: fell") for _, m in ctrl.events)
    ctrl.set_on_ground(True)
    assert ctrl.on_ground and ctrl.observer.hold
    assert ctrl.diagnostics()["on_ground"] == 1.0
