"""Implausible motion capture and bounded work.

Closed loops on the controller's own model (:mod:`flypend.controllers.sim`), balancing
the pendulum at hover, with one kind of fault injected into the sample stream. Each
faulty run is compared with the same run on the healthy stream: the gate counts the
refused samples by reason, and the commands never go beyond the healthy run's.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from flypend.controllers import ControllerConfig, Mode, PendulumController
from flypend.controllers import observer as observer_mod
from flypend.controllers.interface import MocapSample
from flypend.controllers.observer import REINITIALISED, HorizonError, Observer
from flypend.controllers.params import ModeTuning, PlantModel
from flypend.controllers.sim import simulate

T_FAULT = 3.0  # s: the fault starts here, balancing from the start
TAU = PlantModel().tau_rate


class _Faulty:
    """A controller behind a sample stream that ``fault(sample) -> sample | None`` edits."""

    def __init__(self, inner: PendulumController, fault) -> None:
        self.inner, self.fault = inner, fault
        self.modes: list[Mode] = []

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, sample: MocapSample) -> None:
        out = self.fault(sample)
        if out is not None:
            self.inner.observe(out)

    def step(self, t: float):
        c = self.inner.step(t)
        self.modes.append(self.inner.mode)
        return c

    def diagnostics(self):
        return self.inner.diagnostics()


def _fly(fault, seconds: float = 6.0):
    ctrl = PendulumController(ControllerConfig(modes=ModeTuning(engage_hold_time=0.0)))
    wrapped = _Faulty(ctrl, fault)
    x0 = np.zeros(13)
    x0[2], x0[9] = 1.0, 0.01
    res = simulate(wrapped, x0, seconds, noise=2e-4, tau_rate=TAU)
    assert res.fell_at is None
    return ctrl, wrapped.modes, res


@pytest.fixture(scope="module")
def healthy():
    ctrl, modes, res = _fly(lambda s: s)
    assert ctrl.diagnostics()["mocap_refused"] == 0.0 and not ctrl.events
    return res


def _within_healthy(res, healthy) -> None:
    """No command beyond what the healthy stream produced (a small margin for the
    different noise path after the fault)."""
    after = res.t >= T_FAULT - 0.5
    h = healthy.commands[after]
    c = res.commands[after]
    assert np.abs(c[:, :3]).max() <= np.abs(h[:, :3]).max() + 0.05
    assert h[:, 3].min() - 0.1 <= c[:, 3].min() and c[:, 3].max() <= h[:, 3].max() + 0.1


def _at(t: float, k: float) -> bool:
    return abs(t - k) < 1e-9


def test_one_sample_stamped_ten_seconds_ahead_is_refused(healthy):
    def fault(s):
        return dataclasses.replace(s, t=s.t + 10.0) if _at(s.t, T_FAULT) else s

    ctrl, modes, res = _fly(fault)
    assert ctrl.refusals()["stamp_ahead"] == 1
    assert ctrl.diagnostics()["mocap_refused"] == 1.0
    assert Mode.NO_MOCAP not in modes and ctrl.mode is Mode.BALANCING
    assert ctrl.diagnostics()["gate_reinits"] == 0.0
    _within_healthy(res, healthy)


def test_stamps_jumping_five_seconds_back_recover_instead_of_latching_no_mocap(healthy):
    def fault(s):
        return dataclasses.replace(s, t=s.t - 5.0) if s.t >= T_FAULT - 1e-9 else s

    ctrl, modes, res = _fly(fault)
    d = ctrl.diagnostics()
    n = ctrl.config.gate.recover_samples
    # refused until the run of consistent samples re-bases the feed's clock
    assert ctrl.refusals()["stamp_back"] == n and d["gate_reinits"] == 1.0
    texts = [m for _, m in ctrl.events]
    assert any("refusing samples (stamp_back" in m for m in texts), texts
    found = (re.search(r"shifted by ([-+.\d]+) s", m) for m in texts)
    shifted = [float(f.group(1)) for f in found if f]
    assert shifted == [pytest.approx(5.0, abs=0.03)], texts  # within a command period
    # the feed is used again: no NO_MOCAP for the rest of the flight, still balancing
    assert Mode.NO_MOCAP not in modes and ctrl.mode is Mode.BALANCING
    assert ctrl.observer.t == pytest.approx(res.t[-1], abs=0.03)
    _within_healthy(res, healthy)


def test_one_sample_a_kilometre_away_is_refused(healthy):
    def fault(s):
        if _at(s.t, T_FAULT):
            return dataclasses.replace(s, position=(1000.0, s.position[1], s.position[2]))
        return s

    ctrl, modes, res = _fly(fault)
    assert ctrl.refusals()["position"] == 1 and ctrl.diagnostics()["mocap_refused"] == 1.0
    assert Mode.NO_MOCAP not in modes and ctrl.mode is Mode.BALANCING
    _within_healthy(res, healthy)


def test_a_flipped_attitude_sample_is_refused(healthy):
    def fault(s):
        return dataclasses.replace(s, quaternion=(0.0, 1.0, 0.0, 0.0)) if _at(s.t, T_FAULT) else s

    ctrl, _, res = _fly(fault)
    assert ctrl.refusals()["attitude"] == 1
    _within_healthy(res, healthy)


def test_finite_3e38_samples_are_refused_and_a_run_of_them_is_no_mocap(healthy):
    """One sample at 3e38 m, then 0.2 s of them: refused as implausible (never a new
    feed), the run is NO_MOCAP (the log's mode change) and an event; the vehicle
    levels, then balances on when the feed returns."""

    def fault(s):
        if _at(s.t, T_FAULT) or 4.0 <= s.t < 4.2:
            return dataclasses.replace(s, position=(3e38, 3e38, 3e38))
        return s

    ctrl, modes, res = _fly(fault)
    assert ctrl.refusals()["implausible"] == 1 + 40
    assert ctrl.diagnostics()["gate_reinits"] == 0.0
    assert Mode.NO_MOCAP in modes and ctrl.mode is Mode.BALANCING
    texts = [m for _, m in ctrl.events]
    assert any("refusing samples (implausible" in m for m in texts)
    assert any("accepting samples again after 40 refused" in m for m in texts)
    assert np.all(np.isfinite(res.commands))
    _within_healthy(res, healthy)


def test_the_feed_really_jumping_re_initialises_from_consistent_samples():
    """A feed whose origin moved 2 m for good: after recover_samples consistent
    samples the estimate restarts there (the position hold then flies back)."""
    ctrl = PendulumController(ControllerConfig())
    for k in range(400):
        t = 0.005 * k
        x = 0.0 if t < 1.0 else 2.0
        ctrl.observe(MocapSample(t, (x, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3))
        if k % 4 == 0:
            ctrl.step(t + 0.001)
    n = ctrl.config.gate.recover_samples
    assert ctrl.refusals()["position"] == n
    assert ctrl.diagnostics()["gate_reinits"] == 1.0
    assert ctrl.observer.x[0] == pytest.approx(2.0, abs=1e-3)
    assert not any("shifted" in m for _, m in ctrl.events)  # its stamps were fine


def test_duplicates_stay_silent_and_an_overtaken_sample_is_counted():
    ctrl = PendulumController(ControllerConfig())
    nan3 = (math.nan,) * 3
    s = [MocapSample(0.005 * k, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), nan3) for k in range(5)]
    for x in (s[0], s[1], s[1], s[2], s[0], s[3]):
        ctrl.observe(x)
    assert ctrl.refusals()["stamp_back"] == 1
    assert ctrl.diagnostics()["mocap_refused"] == 1.0 and not ctrl.events


# -- bounded work -------------------------------------------------------


def _spy(monkeypatch):
    """Record the span of every kernel call (C and Python)."""
    spans: list[float] = []
    for kernels in (observer_mod._kernels_py, observer_mod._kernels_c):
        if kernels is None:
            continue

        def spy(*args, _propagate=kernels.propagate):
            spans.append(args[3] - args[2])
            return _propagate(*args)

        monkeypatch.setattr(kernels, "propagate", spy)
    return spans


@pytest.mark.parametrize("compiled", [False, None])
def test_a_billion_second_jump_is_bounded_work_in_the_observer(monkeypatch, compiled):
    spans = _spy(monkeypatch)
    cfg = ControllerConfig()
    obs = Observer(cfg.plant, cfg.timing, cfg.observer, compiled=compiled)
    meas = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, math.nan, math.nan)
    obs.update(0.0, meas, False)
    obs.record_command(0.02, (0.1, 0.0, 0.0, 9.9))
    assert obs.update(1e9, meas, False) == REINITIALISED  # restarted from the sample
    assert obs.t == 1e9 and obs.x[2] == 1.0
    with pytest.raises(HorizonError, match="max_horizon"):
        obs.project(2e9)
    obs.predict(3e9)  # dead reckoning that long: the estimate is forgotten
    assert obs.t is None
    with pytest.raises(HorizonError):
        obs._propagate([0.0] * 13, [0.0, 0.0, 0.0, 9.81], 0.0, 1e9, False)
    # every kernel call spanned at most the horizon: at most max_horizon / max_substep
    # substeps per segment
    assert all(s <= cfg.observer.max_horizon for s in spans), spans
    assert len(spans) <= 2


def test_a_billion_second_jump_is_bounded_work_in_the_controller(monkeypatch):
    spans = _spy(monkeypatch)
    ctrl = PendulumController(ControllerConfig())
    for k in range(40):
        ctrl.observe(MocapSample(0.005 * k, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3))
        if k % 4 == 0:
            ctrl.step(0.005 * k + 0.001)
    ctrl.observe(MocapSample(1e9, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3))
    assert ctrl.refusals()["stamp_ahead"] == 1
    n_before = len(spans)
    c = ctrl.step(1e9)  # the clock itself jumped (a broken barrier)
    assert (c.omega_x, c.omega_y, c.omega_z, c.a) == (0.0, 0.0, 0.0, ctrl.config.plant.g)
    assert ctrl.observer.t is None
    assert any("estimate forgotten" in m for _, m in ctrl.events)
    assert all(s <= ctrl.config.observer.max_horizon for s in spans)
    assert len(spans) - n_before <= 1
    # samples on the old clock are stale for the new one: a consistent run re-bases them
    for k in range(40, 60):
        ctrl.observe(MocapSample(0.005 * k, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3))
    assert ctrl.diagnostics()["gate_reinits"] == 1.0
    assert ctrl.observer.t == pytest.approx(1e9 + 0.05, abs=0.01)
    ctrl.step(1e9 + 0.06)
    assert ctrl.mode is not Mode.NO_MOCAP


def test_the_horizon_covers_the_spans_a_slow_controller_needs():
    from flypend.controllers.params import ObserverTuning, Timing

    fast = PendulumController(ControllerConfig(observer=ObserverTuning(max_horizon=0.1)))
    assert fast.observer.max_horizon == pytest.approx(2 * (0.1 + 0.02) + 4 / 50)
    slow = PendulumController(ControllerConfig(timing=Timing(command_rate=2.0)))
    assert slow.observer.max_horizon == pytest.approx(2 * (0.1 + 0.02) + 2.0)
    assert PendulumController(ControllerConfig()).observer.max_horizon == 1.0
