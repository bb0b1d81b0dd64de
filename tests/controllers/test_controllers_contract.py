"""Contract test over every Controller implementation (flypend.controllers.FACTORIES):
the paper's PendulumController (hover and circle configurations) and the plain
PositionHold. Each must take the same calls in the same order and give commands that
are finite and within the limits, be reproducible after reset, drop malformed samples,
refuse a non-finite time, and do its job in the closed loop of controllers/sim.py."""

from __future__ import annotations

import importlib
import inspect
import math
import pkgutil

import pytest

import flypend.controllers as pkg
from flypend.controllers import FACTORIES, Command, Controller, MocapSample
from flypend.controllers.params import Limits

ELL = 1.15


def _samples(n, t0=0.0):
    for k in range(n):
        t = t0 + 0.005 * k
        yield MocapSample(t, (0.01 * math.sin(t), 0.0, 1.0), (1.0, 0.0, 0.0, 0.0),
                          (0.002, 0.0, 1.0 + ELL))  # fmt: skip


def _run(ctrl, seconds=3.0):
    out = []
    for k, s in enumerate(_samples(int(seconds / 0.005))):
        ctrl.observe(s)
        if k % 4 == 0:
            c = ctrl.step(s.t + 0.01)
            out.append(((c.omega_x, c.omega_y, c.omega_z, c.a), dict(ctrl.diagnostics())))
    return out


def test_every_implementation_is_registered():
    found = set()
    for m in pkgutil.iter_modules(pkg.__path__):
        mod = importlib.import_module(f"{pkg.__name__}.{m.name}")
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if (
                cls.__module__ == mod.__name__
                and cls is not Controller
                and not cls.__name__.startswith("_")
            ):
                if all(callable(getattr(cls, a, None)) for a in ("reset", "observe", "step",
                                                                  "diagnostics")):  # fmt: skip
                    found.add(cls)
    registered = {type(f()) for f in FACTORIES.values()}
    assert found and found <= registered


@pytest.fixture(params=sorted(FACTORIES))
def ctrl(request):
    return FACTORIES[request.param]()


def test_every_implementation_flies_its_job_in_the_closed_loop(ctrl):
    """Behaviour, not the Protocol's shape: the hold brings the vehicle alone back from
    10 cm off its setpoint; the pendulum controller, its pendulum placed balanced
    (engaged at once), keeps it up for 6 s (at the setpoint when hovering)."""
    from dataclasses import replace

    import numpy as np

    from flypend.controllers import PendulumController, layout
    from flypend.controllers.params import ModeTuning
    from flypend.controllers.sim import simulate

    assert isinstance(ctrl, Controller)  # the interface every driver calls
    pendulum = isinstance(ctrl, PendulumController)
    sp = np.array(ctrl.config.setpoint)
    x0 = np.zeros(layout.N_STATES)
    x0[[layout.I_X, layout.I_Y, layout.I_Z]] = sp
    if pendulum:
        ctrl = PendulumController(replace(ctrl.config, modes=ModeTuning(engage_hold_time=0.0)))
        x0[layout.I_R] = 0.01
    else:
        x0[[layout.I_X, layout.I_Y]] += (0.1, -0.05)
    res = simulate(ctrl, x0, 6.0, noise=1e-4, marker=pendulum)
    assert res.fell_at is None
    end = res.states[-1]
    err = np.array([end[layout.I_X], end[layout.I_Y], end[layout.I_Z]]) - sp
    if not pendulum or ctrl.config.scenario == "hover":  # the circle tilts, off the setpoint
        assert np.linalg.norm(err) < 0.02, err
        assert abs(end[layout.I_ALPHA]) < 0.05 and abs(end[layout.I_BETA]) < 0.05


def test_step_before_any_sample_is_safe(ctrl):
    c = ctrl.step(0.0)
    assert isinstance(c, Command)
    assert all(math.isfinite(v) for v in (c.omega_x, c.omega_y, c.omega_z, c.a))
    assert Limits().a_min <= c.a <= Limits().a_max


def test_commands_finite_within_limits_and_diagnostics_floats(ctrl):
    lim = Limits()
    out = _run(ctrl)
    keys = set(out[0][1])
    assert "mode" in keys
    for cmd, diag in out:
        assert all(math.isfinite(v) for v in cmd)
        assert abs(cmd[0]) <= lim.max_rate_xy and abs(cmd[1]) <= lim.max_rate_xy
        assert abs(cmd[2]) <= lim.max_rate_z and lim.a_min <= cmd[3] <= lim.a_max
        assert set(diag) == keys
        assert all(type(v) is float for v in diag.values())


def test_reset_gives_the_same_run(ctrl):
    first = _run(ctrl, 2.5)
    ctrl.reset()
    second = _run(ctrl, 2.5)
    assert first == second


def test_diagnostics_is_a_copy(ctrl):
    _run(ctrl, 0.1)
    d = ctrl.diagnostics()
    d["mode"] = -1.0
    assert ctrl.diagnostics()["mode"] != -1.0


def test_diagnostic_values_are_the_diagnostics_in_key_order(ctrl):
    from flypend.controllers import DIAGNOSTIC_KEYS, PendulumController

    if not isinstance(ctrl, PendulumController):
        pytest.skip("diagnostic_values is PendulumController's")
    _run(ctrl, 2.5)
    values = ctrl.diagnostic_values()
    d = ctrl.diagnostics()
    assert len(values) == len(DIAGNOSTIC_KEYS)
    for k, v in zip(DIAGNOSTIC_KEYS, values, strict=True):
        assert v == d[k] or (math.isnan(v) and math.isnan(d[k])), k
    values[0] = -7.0  # a copy
    assert ctrl.diagnostic_values()[0] != -7.0


@pytest.mark.parametrize(
    "bad",
    [
        MocapSample(0.1, (math.nan, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15)),
        MocapSample(0.1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15)),
        MocapSample(0.1, (0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15)),
        MocapSample(math.nan, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15)),
    ],
)
def test_malformed_samples_are_dropped_not_fatal(ctrl, bad):
    for s in _samples(10):
        ctrl.observe(s)
    before = ctrl.step(0.06)
    ctrl.observe(bad)
    after = ctrl.step(0.06)
    assert all(math.isfinite(v) for v in (after.omega_x, after.omega_y, after.omega_z, after.a))
    assert math.isclose(before.a, after.a, rel_tol=1e-9)  # the estimate was not touched
    assert ctrl.diagnostics().get("rejected_samples", 1.0) >= 1.0


@pytest.mark.parametrize("t", [math.nan, math.inf])
def test_step_rejects_a_non_finite_time(ctrl, t):
    for s in _samples(10):
        ctrl.observe(s)
    with pytest.raises(ValueError, match="step time must be finite"):
        ctrl.step(t)
    before = ctrl.step(0.06)  # the controller is still usable, nothing was recorded
    assert all(math.isfinite(v) for v in (before.omega_x, before.omega_y, before.omega_z))


def test_a_duplicated_sample_is_taken_once():
    from flypend.controllers import ControllerConfig, PendulumController

    once, twice = PendulumController(ControllerConfig()), PendulumController(ControllerConfig())
    for k in range(100):
        s = MocapSample(
            0.005 * k, (0.01 * k / 100, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.15)
        )
        once.observe(s)
        twice.observe(s)
        twice.observe(s)  # the same datagram delivered twice
    assert once.observer.x.tolist() == twice.observer.x.tolist()
    assert once.step(0.5) == twice.step(0.5)
