"""The controller's fast run-time path gives the same results as the plain implementation.

Two checks on fixed synthetic input sequences (open loop: the inputs do not depend on the
commands, so nothing is amplified by feedback):

- against :func:`reference_propagate` below, the straightforward list implementation
  of the propagation over ``full_dynamics``, over every call (all diagnostics and
  commands, to 1e-12);
- against commands pinned from the straightforward controller before the fast path
  existed (commit d1adfa9), so a change to the law itself is caught too. Those went
  through LAPACK (the Riccati and Kalman solutions), whose last bits differ by CPU
  kernel, so they are compared within a tolerance measured in the same process: the
  commands' spread when every design solve gets its inputs perturbed by a few units
  of rounding (what a backward-stable solver on other kernels amounts to).
"""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import sys
from bisect import bisect_right
from dataclasses import fields, replace
from types import SimpleNamespace

import numpy as np
import pytest

from flypend.controllers import DIAGNOSTIC_KEYS, _kernels_py, layout
from flypend.controllers import lqr as lqr_mod
from flypend.controllers import observer as observer_mod
from flypend.controllers.controller import ControllerConfig, PendulumController
from flypend.controllers.dynamics import euler_to_quat, full_dynamics, mount_point, rot_zyx
from flypend.controllers.interface import Command, MocapSample
from flypend.controllers.modes import Mode
from flypend.controllers.observer import Observer
from flypend.controllers.params import ModeTuning, PlantModel

_MODES = ModeTuning(engage_hold_time=0.1)


def _configs() -> dict[str, ControllerConfig]:
    return {
        # the paper's ideal tracking (no lags), ends with a drop
        "hover": ControllerConfig(
            setpoint=(0.1, -0.2, 1.0), plant=PlantModel(tau_rate=0.0, tau_thrust=0.0), modes=_MODES
        ),
        # default plant: input lags, mounting offset, rate lead on the circle
        "circle": ControllerConfig(scenario="circle", radius=0.1, circle_start=1.0, modes=_MODES),
    }


def _truth(t: float, L: float, drop: bool) -> list[float]:
    x = [0.0] * layout.N_STATES
    x[layout.I_X] = 0.1 + 0.05 * math.sin(1.3 * t)
    x[layout.I_Y] = -0.2 + 0.04 * math.cos(0.9 * t) - 0.04
    x[layout.I_Z] = 1.0 + 0.02 * math.sin(2.0 * t)
    x[layout.I_ALPHA] = 0.1 * math.sin(0.5 * t)
    x[layout.I_BETA] = 0.05 * math.sin(1.7 * t)
    x[layout.I_GAMMA] = 0.04 * math.sin(2.1 * t)
    x[layout.I_R] = 0.01 * math.sin(1.1 * t)
    x[layout.I_S] = 0.008 * math.cos(1.5 * t)
    if drop and t > 2.7:
        x[layout.I_R] = 0.7 * L
    return x


def _events(cfg: ControllerConfig, seconds: float, drop: bool):
    """("observe", MocapSample) at 200 Hz and ("step", t) at 50 Hz, noisy: no marker for
    the first 80 ms, a marker gap, a malformed sample and a stale (out-of-order) sample."""
    plant = cfg.plant
    rng = random.Random(1234)
    n = round(seconds * 200)
    for k in range(n):
        t = 0.005 * k
        x = _truth(t, plant.L, drop)
        a, b, c = x[layout.I_ALPHA], x[layout.I_BETA], x[layout.I_GAMMA]
        R = rot_zyx(a, b, c)
        r, s = x[layout.I_R], x[layout.I_S]
        zeta = math.sqrt(plant.L**2 - r * r - s * s)
        k_m = plant.pendulum_length / plant.L
        base = [x[i] + R[i, 2] * plant.mount_offset for i in range(3)]
        marker = tuple(base[i] + k_m * (r, s, zeta)[i] + 1e-3 * rng.gauss(0, 1) for i in range(3))
        pos = tuple(x[i] + 1e-3 * rng.gauss(0, 1) for i in range(3))
        if t < 0.08 or 1.20 <= t < 1.26:  # no pendulum yet (vehicle only), then a gap
            marker = (math.nan,) * 3
        if k == 150:
            pos = (math.nan, 0.0, 1.0)
        yield "observe", MocapSample(t, pos, euler_to_quat(a, b, c), marker)
        if k == 301:
            yield "observe", MocapSample(t - 0.0125, pos, euler_to_quat(a, b, c), marker)
        if k % 4 == 1:
            yield "step", t + 0.002


def _run(ctrl: PendulumController, events) -> list[tuple[tuple[float, ...], dict]]:
    out = []
    for kind, arg in events:
        if kind == "observe":
            ctrl.observe(arg)
        else:
            c = ctrl.step(arg)
            out.append(((c.omega_x, c.omega_y, c.omega_z, c.a), ctrl.diagnostics()))
    return out


def reference_propagate(
    self: Observer, xs: list[float], ua: list[float], t0: float, t1: float, pend: bool
) -> tuple[list[float], list[float]]:
    """The plain form of ``Observer._propagate`` (same arguments and results, ``self``
    the observer): lists and :func:`~flypend.controllers.dynamics.full_dynamics`, the
    readable reference the Python and C kernels are tested against."""
    g, L = self.plant.g, self.plant.L
    tr, tt = self.plant.tau_rate, self.plant.tau_thrust
    ht, hu = self._hist_t, self._hist_u
    i = bisect_right(ht, t0)
    uc = hu[i - 1] if i else self._hover_inputs
    a = t0
    while a < t1:
        # the segment ends where the next command starts acting, or at t1
        b = ht[i] if i < len(ht) and ht[i] < t1 else t1
        span = b - a
        if span <= 0.0:  # a command acting at the same instant as the previous one
            uc = hu[i]
            i += 1
            continue
        nsub = max(1, math.ceil(span / self.max_substep - 1e-9))
        h = span / nsub
        er = math.exp(-h / tr) if tr > 0.0 else 0.0
        et = math.exp(-h / tt) if tt > 0.0 else 0.0
        lr, lt = math.sqrt(er), math.sqrt(et)
        c0, c1, c2, c3 = uc
        for _ in range(nsub):
            # midpoint RK2; the lagged inputs are exact at the start and midpoint
            u0 = ua
            um = (
                c0 + (ua[0] - c0) * lr,
                c1 + (ua[1] - c1) * lr,
                c2 + (ua[2] - c2) * lr,
                c3 + (ua[3] - c3) * lt,
            )
            ua = [
                c0 + (ua[0] - c0) * er,
                c1 + (ua[1] - c1) * er,
                c2 + (ua[2] - c2) * er,
                c3 + (ua[3] - c3) * et,
            ]
            k1 = full_dynamics(xs, u0, g, L)
            hh = 0.5 * h
            mid = [xi + hh * ki for xi, ki in zip(xs, k1, strict=True)]
            if not pend:
                mid[layout.I_R] = mid[layout.I_S] = mid[layout.I_RD] = mid[layout.I_SD] = 0.0
            k2 = full_dynamics(mid, um, g, L)
            xs = [xi + h * ki for xi, ki in zip(xs, k2, strict=True)]
            if not pend:
                xs[layout.I_R] = xs[layout.I_S] = xs[layout.I_RD] = xs[layout.I_SD] = 0.0
        if b < t1 or (i < len(ht) and ht[i] == t1):
            uc = hu[i]
            i += 1
        a = b
    return xs, ua


def _reference_kernel(
    xs, ua, t0, t1, ht, hu, hover, pend, max_substep, g, L, tau_rate, tau_thrust, d, itau, based
):
    """:func:`reference_propagate` with ``_kernels_py.propagate``'s arguments."""
    assert not based, "the reference has no mount model"
    plant = PlantModel(g=g, L=L, tau_rate=tau_rate, tau_thrust=tau_thrust)
    obs = SimpleNamespace(plant=plant, _hist_t=ht, _hist_u=hu, _hover_inputs=hover)
    obs.max_substep = max_substep
    return reference_propagate(obs, list(xs), list(ua), t0, t1, pend)


def _reference(ctrl: PendulumController, monkeypatch) -> PendulumController:
    """``ctrl`` with its observer's propagations (in projections, predictions and the
    updates of ``_kernels_py.update``) all done by :func:`reference_propagate`."""
    monkeypatch.setattr(_kernels_py, "propagate", _reference_kernel)
    obs = ctrl.observer
    obs._propagate = lambda *a: reference_propagate(obs, *a)
    obs._kernel_propagate = _reference_kernel  # (project_with_input calls it itself)
    ctrl._circle_step_law = None  # the circle's projection by project_with_input too
    obs._kernel_update = _kernels_py.update
    return ctrl


def _close(a: float, b: float, tol: float = 1e-12) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(b))


@pytest.mark.parametrize("name", ["hover", "circle"])
def test_fast_path_matches_reference_implementation(name, monkeypatch):
    cfg = _configs()[name]
    fast = _run(PendulumController(cfg), _events(cfg, 3.0, drop=name == "hover"))
    ref = _run(
        _reference(PendulumController(cfg), monkeypatch), _events(cfg, 3.0, drop=name == "hover")
    )
    assert len(fast) == len(ref) == 150
    modes = {d["mode"] for _, d in ref}
    assert modes == ({0.0, 1.0, 2.0, 4.0} if name == "hover" else {0.0, 1.0, 2.0, 3.0})
    for (cf, df), (cr, dr) in zip(fast, ref, strict=True):
        assert all(_close(a, b) for a, b in zip(cf, cr, strict=True)), (cf, cr)
        assert tuple(df) == tuple(dr) == DIAGNOSTIC_KEYS
        bad = [k for k in DIAGNOSTIC_KEYS if not _close(df[k], dr[k])]
        assert not bad, [(k, df[k], dr[k]) for k in bad]
    assert ref[-1][1]["rejected_samples"] == 1.0


@pytest.mark.parametrize("compiled", [False, None])
def test_fast_propagation_matches_reference_across_command_boundaries(compiled):
    """Segments, coinciding command times, lags, pendulum on and off, long spans; the
    Python kernels and (where built) the C one."""
    plant = PlantModel()
    cfg = ControllerConfig()
    obs = Observer(plant, cfg.timing, cfg.observer, compiled=compiled)
    rng = random.Random(7)
    t = 0.0
    for _ in range(40):
        t += rng.choice((0.0, 0.0031, 0.02, 0.02))
        obs.record_command(
            t, (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), 9.7)
        )
    x0 = [0.1, -0.2, 1.0, 0.3, -0.1, 0.05, 0.2, 0.01, -0.008, 0.02, -0.01, 0.02, -0.01]
    ua = [0.1, -0.2, 0.05, 9.5]
    for t0, t1 in ((0.0, 0.005), (0.001, 0.0371), (0.0031, 0.2), (0.02, 0.06), (0.0, 0.5)):
        for pend in (True, False):
            xf, uf = obs._propagate(list(x0), list(ua), t0, t1, pend)
            xr, ur = reference_propagate(obs, list(x0), list(ua), t0, t1, pend)
            assert all(_close(a, b, 1e-13) for a, b in zip(xf, xr, strict=True)), (xf, xr)
            assert all(_close(a, b, 1e-13) for a, b in zip(uf, ur, strict=True))
            assert len(xf) == layout.N_STATES and len(uf) == 4


# commands at every 15th step, from the straightforward implementation at d1adfa9
_PINNED: dict[str, list[tuple[float, float, float, float]]] = {
    "hover": [
        (0.00547706044816362, 0.0028527404369707177, -0.0001294778650977044, 9.796339096504342),
        (-0.6554063985361348, -0.19207358057580304, -0.02657642635017335, 9.682032681950487),
        (-0.6486857176202815, -0.1878355171962257, -0.051023858659903935, 9.703025287916502),
        (-0.42648577974563495, -0.15172463877200051, -0.07721071883034078, 9.766533672301463),
        (-0.030765869829769154, -0.12922546052144016, -0.10203601350516321, 9.839141963233185),
        (0.3416756540587107, 0.08168017582175298, -0.12749410657717802, 9.916396096753974),
        (0.8000355295700294, 0.25877912152005855, -0.14662552805498977, 9.939516478832868),
        (0.9239766906518477, 0.3730494379624485, -0.1590185476937728, 9.946696196473242),
        (0.8541521373005698, 0.5921381759278591, -0.1705069387429701, 9.89425940044105),
        (-0.17285972312126832, 0.38083794500924917, -0.18040858593706446, 9.826166524419328),
    ],
    "circle": [
        (-0.39452293955183537, -0.19714725845796016, -0.00010845341095433117, 9.796339096504342),
        (-0.4286668662862211, -0.051380557575042354, -0.026672158524034675, 9.683703882668258),
        (-0.3970103032582415, -0.08374245910406526, -0.0522790965505652, 9.707359861116663),
        (-0.17472459490811054, -0.010872435104609033, -0.08021298804225814, 9.76858798360022),
        (0.19925544937439865, -0.29937730194185586, -0.10539302382665573, 10.106697761450322),
        (0.7234302517819174, -0.3622518204872342, -0.1095143604120117, 9.935085652176701),
        (1.3073224753015853, -0.32084837483274686, -0.14623065027568527, 9.37854498864879),
        (1.4005802846515096, -0.011660063569065224, -0.16178706792488642, 9.366983729301747),
        (1.216411764213803, 0.3475975084862288, -0.16998337452667694, 9.763123842419333),
        (0.635936366954543, 0.22819190530838654, -0.1921931788025419, 9.893563540423685),
    ],
}


def _clear_design_caches() -> None:
    for cached in (lqr_mod._hover_design, lqr_mod._circle_design, observer_mod.observer_gains):
        cached.cache_clear()


def _solved_commands(cfg, name, monkeypatch, rel: float = 0.0, seed: int = 0):
    """The pinned steps' commands, every design solved afresh in this process; with ``rel``
    each solve's input matrices are scaled entrywise by ``1 +- rel`` (random signs)."""
    import control
    import scipy.linalg

    rng = np.random.default_rng(seed)

    def wiggle(m):
        m = np.asarray(m, dtype=float)
        return m * (1.0 + rel * rng.choice((-1.0, 1.0), size=m.shape))

    with monkeypatch.context() as mp:
        if rel:
            lqr, dlqr, dare = control.lqr, control.dlqr, scipy.linalg.solve_discrete_are
            mp.setattr(control, "lqr", lambda A, B, Q, R: lqr(wiggle(A), wiggle(B), wiggle(Q), R))
            mp.setattr(control, "dlqr", lambda A, B, Q, R: dlqr(wiggle(A), wiggle(B), wiggle(Q), R))
            mp.setattr(
                scipy.linalg,
                "solve_discrete_are",
                lambda a, b, q, r: dare(wiggle(a), wiggle(b), wiggle(q), r),
            )
        _clear_design_caches()
        try:
            ctrl = PendulumController(cfg, design_cache=None)
        finally:
            _clear_design_caches()
    got = [c for c, _ in _run(ctrl, _events(cfg, 3.0, drop=name == "hover"))]
    return np.array(got[::15])


@pytest.mark.parametrize("name", ["hover", "circle"])
def test_commands_pinned_from_straightforward_implementation(name, monkeypatch):
    """The commands match the pinned ones within what LAPACK's rounding can move them.

    The tolerance is measured here: each Riccati/Kalman solve's inputs are perturbed by
    8 eps relative (a backward-stable solver's error on any kernel is a few eps), three
    draws; the commands' largest relative spread, times 1000, bounds what another CPU can
    give. A change to the law (tuning, model, observer) moves them by far more: checked
    with a 0.1 % change of one LQR weight.
    """
    cfg = _configs()[name]
    pinned = np.array(_PINNED[name])
    assert pinned.shape == (10, 4)
    ref = _solved_commands(cfg, name, monkeypatch)
    eps = np.finfo(float).eps
    spread = max(
        float(np.max(np.abs(_solved_commands(cfg, name, monkeypatch, 8 * eps, s) - ref)))
        for s in (1, 2, 3)
    )
    scale = np.maximum(1.0, np.abs(pinned))
    tol = max(1000.0 * spread, 1e-12)
    assert tol < 1e-8, f"the design is ill-conditioned: spread {spread:.3g}"
    err = np.abs(ref - pinned) / scale
    assert np.all(err <= tol), (float(err.max()), tol, ref, pinned)
    # the same check catches a changed law
    tuning = replace(cfg.hover_tuning, lateral_ratio=cfg.hover_tuning.lateral_ratio * 1.001)
    changed = replace(cfg, hover_tuning=tuning)
    moved = np.abs(_solved_commands(changed, name, monkeypatch) - pinned) / scale
    assert moved.max() > 100 * tol


# -- the compiled kernel (controllers/_kernels.c) -------------------------------------------


def test_compiled_kernel_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler: the install runs the Python kernels")
    assert observer_mod._kernels_c is not None, "pip install did not build _kernels.c"
    cfg = ControllerConfig()
    # FLYPEND_NO_C_KERNELS chooses the Python kernels over the built ones
    wanted = not os.environ.get("FLYPEND_NO_C_KERNELS")
    assert Observer(cfg.plant, cfg.timing, cfg.observer).compiled is wanted


def _observer_pair(plant: PlantModel, mount: bool, rng: random.Random):
    cfg = ControllerConfig()
    pair = [
        Observer(plant, cfg.timing, cfg.observer, mount_dynamics=mount, compiled=c)
        for c in (True, False)
    ]
    t = 0.0
    for _ in range(30):
        t += rng.choice((0.0, 0.0031, 0.02, 0.02, 0.05))
        u = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(5, 15))
        for obs in pair:
            obs.record_command(t, u)
    return pair


_needs_c = pytest.mark.skipif(observer_mod._kernels_c is None, reason="no compiled kernel")


@_needs_c
@pytest.mark.parametrize("mount", [False, True])
@pytest.mark.parametrize("taus", [(0.0, 0.0), (0.02, 0.03)])
def test_compiled_kernel_gives_the_same_floats_as_python(mount, taus):
    """Bit for bit: random states, inputs, spans and command histories."""
    rng = random.Random(hash((mount, taus)) & 0xFFFF)
    plant = PlantModel(tau_rate=taus[0], tau_thrust=taus[1])
    c, py = _observer_pair(plant, mount, rng)
    for _ in range(300):
        x0 = [rng.uniform(-1, 1) for _ in range(6)]
        x0 += [rng.uniform(-3, 3), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)]
        x0 += [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)]
        x0 += [rng.uniform(-1, 1), rng.uniform(-1, 1)]
        ua = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(5, 15)]
        t0 = rng.choice((0.0, 0.02, rng.uniform(-0.05, 0.8)))
        t1 = t0 + rng.choice((0.005, 0.0371, 0.02, rng.uniform(0.0, 0.3)))
        for pend in (True, False):
            got = c._propagate(list(x0), list(ua), t0, t1, pend)
            want = py._propagate(list(x0), list(ua), t0, t1, pend)
            assert got == want, (x0, ua, t0, t1, pend)


def _outcome(f, *args):
    """What ``f(*args)`` gives: its result, or the type and text of what it raises."""
    try:
        return f(*args)
    except (ValueError, ZeroDivisionError, OverflowError, TypeError) as exc:
        return type(exc), str(exc)


def _random_propagate_args(rng: random.Random) -> tuple:
    """The 16 arguments of ``propagate``: states near and beyond the pendulum's reach,
    inf and NaN now and then, histories with coinciding and far times, every model."""
    L = rng.choice((0.5, 0.565, 1.0))
    x0 = [rng.uniform(-1, 1) for _ in range(6)]
    x0 += [rng.uniform(-3.5, 3.5), rng.uniform(-1.6, 1.6), rng.uniform(-1.6, 1.6)]
    x0 += [rng.uniform(-0.75, 0.75) * L, rng.uniform(-0.75, 0.75) * L]
    x0 += [rng.uniform(-2, 2), rng.uniform(-2, 2)]
    odd = rng.random()
    if odd < 0.03:
        x0[rng.randrange(13)] = rng.choice((math.inf, -math.inf, math.nan))
    elif odd < 0.06:
        x0[6 + rng.randrange(7)] = rng.choice((0, 1, -2))  # ints, as the C reads them
    elif odd < 0.08:  # exactly horizontal: zeta = 0
        x0[9], x0[10] = rng.choice(((L, 0.0), (0.0, -L)))
    ua = [rng.uniform(-2, 2) for _ in range(3)] + [rng.uniform(0, 20)]
    ht = sorted(rng.choice((0.0, 0.02, rng.uniform(-0.1, 0.4))) for _ in range(rng.randrange(8)))
    hu = [(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(5, 15))
          for _ in ht]  # fmt: skip
    t0 = rng.choice((0.0, 0.02, rng.uniform(-0.1, 0.4)))
    t1 = t0 + rng.choice((0.0, 0.005, 0.02, rng.uniform(-0.01, 0.35)))
    return (
        x0, ua, t0, t1, ht, hu, (0.0, 0.0, 0.0, 9.81), rng.random() < 0.7,
        rng.choice((0.02, 0.005, 0.0137)), 9.81, L, rng.choice((0.0, 0.02, 0.05)),
        rng.choice((0.0, 0.0225)), rng.choice((0.0, 0.05, -0.03)), rng.choice((0.0, 50.0)),
        rng.random() < 0.5,
    )  # fmt: skip


@_needs_c
def test_c_and_python_kernels_are_one_function():
    """``_kernels.propagate`` and ``_kernels_py.propagate`` on 4000 random argument
    sets: the same floats, or the same exception with the same text."""
    rng = random.Random(2022)
    kinds = set()
    for _ in range(4000):
        args = _random_propagate_args(rng)
        got = _outcome(observer_mod._kernels_c.propagate, *args)
        want = _outcome(_kernels_py.propagate, *args)
        assert _same(got, want), (args, got, want)
        kinds.add(got[0] if isinstance(got[0], type) else "floats")
    # every path was taken: results, a fallen pendulum, an infinite angle, 0 / 0
    assert kinds == {"floats", ValueError, ZeroDivisionError}, kinds


@_needs_c
@pytest.mark.parametrize("seed", range(4))
def test_c_and_python_updates_are_one_function(seed):
    """``_kernels.update`` and ``_kernels_py.update`` (prediction and correction with
    one sample) on 1500 random argument sets each: samples with and without the
    marker, near the estimate and far from it (refused by the limits), alpha across
    +-pi, NaN and infinite measurements, on the ground, pendulums that fall over on
    the way: the same floats, or the same exception with the same text."""
    rng = random.Random(seed)
    cfg = ControllerConfig()
    obs = Observer(cfg.plant, cfg.timing, cfg.observer)
    gains = (obs.gain, obs.gain_vehicle)
    codes = set()
    for _ in range(1500):
        args = list(_random_propagate_args(rng))
        xs = args[0]
        meas = [xs[0], xs[1], xs[2], xs[6], xs[7], xs[8], xs[9], xs[10]]
        spread = rng.choice((1e-3, 0.05, 0.5, 7.0))
        meas = [m + rng.gauss(0.0, spread) if isinstance(m, float) else m for m in meas]
        if rng.random() < 0.05:
            meas[rng.randrange(8)] = rng.choice((math.nan, math.inf, -math.inf))
        seen = rng.random() < 0.7
        if not seen:
            meas[6] = meas[7] = math.nan
        limits = rng.choice((None, (0.25, 0.5), (0.01, 0.02)))
        full = (*args, tuple(meas), seen, *gains, limits, rng.random() < 0.2)
        got = _outcome(observer_mod._kernels_c.update, *full)
        want = _outcome(_kernels_py.update, *full)
        assert _same(got, want), (full, got, want)
        codes.add(got[0] if isinstance(got[0], int) else got[0].__name__)
    assert {0, 1, 2} <= codes, codes


def test_python_kernel_follows_the_model_in_dynamics():
    """``_kernels_py.propagate`` against a midpoint RK2 written directly over
    ``full_dynamics`` (no lags, no history): to rounding, and to second order in h
    against a much finer solution of the same model."""
    g, L = 9.81, 0.5
    x0 = [0.1, -0.2, 1.0, 0.3, -0.1, 0.05, 0.2, 0.1, -0.08, 0.03, -0.02, 0.1, -0.05]
    u = (0.4, -0.3, 0.2, 10.5)

    def rk2(h: float, n: int) -> list[float]:
        x = list(x0)
        for _ in range(n):
            k1 = full_dynamics(x, u, g, L)
            k2 = full_dynamics([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)], u, g, L)
            x = [a + h * b for a, b in zip(x, k2, strict=True)]
        return x

    def kernel(max_sub: float) -> list[float]:
        return _kernels_py.propagate(
            x0, u, 0.0, 0.1, [], [], u, True, max_sub, g, L, 0.0, 0.0, 0.0, 0.0, False
        )[0]

    assert np.allclose(kernel(0.005), rk2(0.005, 20), rtol=0, atol=1e-13)
    fine = np.array(rk2(0.1 / 2000, 2000))
    e1 = np.abs(np.array(kernel(0.01)) - fine).max()
    e2 = np.abs(np.array(kernel(0.005)) - fine).max()
    assert 3.0 < e1 / e2 < 5.0, (e1, e2)  # second order


@_needs_c
@pytest.mark.parametrize(
    "L, xs, error",
    [
        (0.5, [0.0] * 9 + [0.5, 0.5, 0.0, 0.0], ValueError),  # r^2 + s^2 > L^2: sqrt < 0
        (0.5, [0.0] * 9 + [0.5, 0.0, 0.0, 0.0], ZeroDivisionError),  # exactly horizontal
        (0.5, [0.0] * 6 + [math.inf, 0.0, 0.0] + [0.0] * 4, ValueError),  # cos(inf)
        # within 1e-16 of r^2 + s^2 = L^2 the 2x2 determinant cancels to zero
        (0.565, [0.0] * 9 + [0.5471161540835147, 0.14102806082785008, 0.0, 0.0], ZeroDivisionError),
    ],
)
def test_compiled_kernel_raises_what_python_raises(L, xs, error):
    plant = PlantModel(L=L)
    c, py = _observer_pair(plant, False, random.Random(3))
    for obs in (c, py):
        with pytest.raises(error):
            obs._propagate(list(xs), [0.0, 0.0, 0.0, 9.81], 0.0, 0.01, True)
        if not math.isfinite(sum(xs[:9])):
            continue
        # the observer treats both as the pendulum estimate having fallen over
        obs.update(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), True)
        obs._x = list(xs)
        obs.predict(0.01)
        assert not obs.pendulum_valid and obs.t == 0.01


@_needs_c
def test_compiled_kernel_refuses_malformed_arguments():
    cfg = ControllerConfig()
    obs = Observer(cfg.plant, cfg.timing, cfg.observer, compiled=True)
    with pytest.raises(ValueError, match="13 values"):
        obs._propagate([0.0] * 12, [0.0] * 4, 0.0, 0.01, True)
    with pytest.raises(TypeError):
        obs._propagate(["x"] * 13, [0.0] * 4, 0.0, 0.01, True)
    with pytest.raises(TypeError, match="16 arguments"):
        observer_mod._kernels_c.propagate([0.0] * 13)
    with pytest.raises(TypeError, match="22 arguments"):
        observer_mod._kernels_c.update([0.0] * 13)
    obs.update(0.0, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), True)
    for kernels in (observer_mod._kernels_c, _kernels_py):  # a short measurement
        obs._kernel_update = kernels.update
        with pytest.raises(ValueError, match="8 values"):
            obs.update(0.01, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), True)
    assert obs.t == 0.0
    py = Observer(cfg.plant, cfg.timing, cfg.observer, compiled=False)
    with pytest.raises(ValueError, match="13 values"):
        py._propagate([0.0] * 12, [0.0] * 4, 0.0, 0.01, True)
    with pytest.raises(TypeError):
        py._propagate(["x"] * 13, [0.0] * 4, 0.0, 0.01, True)


def test_compiled_true_without_the_kernel_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(observer_mod, "_kernels_c", None)
    monkeypatch.setattr(observer_mod, "COMPILED", False)
    cfg = ControllerConfig()
    with pytest.raises(ValueError, match="not built"):
        Observer(cfg.plant, cfg.timing, cfg.observer, compiled=True)
    assert not Observer(cfg.plant, cfg.timing, cfg.observer).compiled


@_needs_c
def test_compiled_correction_gives_the_same_floats_as_python():
    rng = random.Random(11)
    cfg = ControllerConfig()
    obs = Observer(cfg.plant, cfg.timing, cfg.observer)
    for gain in (obs.gain, obs.gain_vehicle):
        rows = tuple(map(tuple, gain.tolist()))
        for _ in range(200):
            xs = [rng.uniform(-2, 2) for _ in range(13)]
            innov = [rng.gauss(0, 0.01) for _ in range(gain.shape[1])]
            got = observer_mod._kernels_c.correct(xs, innov, gain)
            assert got == _kernels_py.correct(xs, innov, rows)
            assert got == _kernels_py.correct(xs, innov, gain)
            assert got[gain.shape[0] :] == xs[gain.shape[0] :]
    with pytest.raises(ValueError, match="float64"):
        observer_mod._kernels_c.correct([0.0] * 13, [0.0] * 7, obs.gain)
    with pytest.raises(ValueError, match="float64"):
        observer_mod._kernels_c.correct([0.0] * 13, [0.0] * 8, obs.gain.astype("float32"))


@_needs_c
def test_compiled_and_python_observers_agree_bit_for_bit():
    """A noisy sample sequence with commands, marker gaps and projections."""
    cfg = ControllerConfig()
    pair = [Observer(cfg.plant, cfg.timing, cfg.observer, compiled=c) for c in (True, False)]
    rng = random.Random(5)
    for k in range(600):
        t = 0.005 * k
        meas = (
            0.01 * math.sin(t) + rng.gauss(0, 1e-3),
            rng.gauss(0, 1e-3),
            1.0 + rng.gauss(0, 1e-3),
            0.02 * math.sin(0.5 * t),
            rng.gauss(0, 2e-3),
            rng.gauss(0, 2e-3),
            0.01 * math.sin(1.1 * t) + rng.gauss(0, 1e-3),
            rng.gauss(0, 1e-3),
        )
        seen = not (100 <= k < 130)
        u = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0, 9.81 + rng.gauss(0, 0.1))
        projections = []
        for obs in pair:
            obs.update(t, meas, seen)
            if k % 4 == 0:
                projections.append(obs.project_with_input(t + 0.03))
                obs.record_command(t + 0.02, u)
        assert pair[0].x.tolist() == pair[1].x.tolist()
        assert pair[0].pendulum_valid == pair[1].pendulum_valid
        if projections:
            assert projections[0] == projections[1]


def test_the_environment_can_turn_the_c_kernels_off():
    code = "from flypend.controllers import observer as o; print(o.COMPILED)"
    env = dict(os.environ, FLYPEND_NO_C_KERNELS="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


def _same(a, b) -> bool:
    """Equal, floats by their bits (the sign of zero included); any NaN is a NaN (the C
    compiler may move a negation across a division, which flips only a NaN's sign)."""
    if isinstance(a, (tuple, list)):
        return type(b) is type(a) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float):
        if math.isnan(a):
            return type(b) is float and math.isnan(b)
        return type(b) is float and np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


@_needs_c
@pytest.mark.parametrize("mount_offset", [0.0, 0.05, -0.03])
def test_compiled_measure_gives_the_same_floats_as_python(mount_offset):
    rng = random.Random(23)
    plant = PlantModel(mount_offset=mount_offset)
    for k in range(3000):
        q = tuple(rng.gauss(0.0, 1.0) for _ in range(4))
        if k % 7 == 0:  # nearly level, unnormalised, and the gimbal-lock edges
            q = (1.0 + rng.uniform(-1e-3, 1e-3), 0.0, rng.choice((0.0, 1e-9, -1e-9)), 0.0)
        if k % 11 == 0:
            q = (
                0.7071067811865476,
                0.0,
                rng.choice((0.7071067811865475, -0.7071067811865476)),
                0.0,
            )
        p = tuple(rng.uniform(-3.0, 3.0) for _ in range(3))
        # the marker on the tube (seen), off it, below the base, or lost (NaN)
        r, s = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)
        base = mount_point(*p, q, plant.mount_offset)
        ell = plant.pendulum_length * rng.choice((1.0, 1.0, 1.05, 1.2, 0.5))
        zeta = math.sqrt(max(1.0 - r * r - s * s, 0.0)) * rng.choice((1.0, 1.0, -1.0))
        m = (base[0] + ell * r, base[1] + ell * s, base[2] + ell * zeta)
        if k % 5 == 0:
            m = (math.nan, math.nan, math.nan)
        tol = rng.choice((0.1, 0.02, 0.5))
        args = (plant.mount_offset, plant.pendulum_length, plant.L, tol)
        want = _kernels_py.measure(p, q, m, *args)
        got = observer_mod._kernels_c.measure(p, q, m, *args)
        assert _same(got, want), (p, q, m, got, want)
        assert _same(observer_mod.measure(p, q, m, plant, tol), want)
        assert _same(observer_mod.measurer(plant, tol)(p, q, m), want)


@_needs_c
def test_compiled_measure_leaves_other_arguments_to_python():
    plant = PlantModel()
    p, q, m = (0.1, 0.2, 1.0), (1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 1.5)
    args = (plant.mount_offset, plant.pendulum_length, plant.L, 0.1)
    for odd in ([0.1, 0.2, 1.0], np.array(p), (0.1, 0.2, 1), (np.float32(0.1), 0.2, 1.0)):
        assert observer_mod._kernels_c.measure(odd, q, m, *args) is None
        assert observer_mod._kernels_c.measure(p, q, odd, *args) is None
        assert _same(observer_mod.measure(odd, q, m, plant), _kernels_py.measure(odd, q, m, *args))
        assert _same(observer_mod.measurer(plant)(odd, q, m), _kernels_py.measure(odd, q, m, *args))
    assert observer_mod._kernels_c.measure(p, (1.0, 0.0, 0.0), m, *args) is None
    with pytest.raises(ValueError, match="zero norm"):
        observer_mod._kernels_c.measure(p, (0.0, 0.0, 0.0, 0.0), m, *args)
    with pytest.raises(ValueError, match="zero norm"):
        _kernels_py.measure(p, (0.0, 0.0, 0.0, 0.0), m, *args)


def test_observe_values_is_observe_without_the_sample():
    # the same stream, good, refused and bad samples, through both entry points
    rng = random.Random(5)
    pair = [PendulumController(ControllerConfig()) for _ in range(2)]
    t = 0.0
    for k in range(400):
        t += 0.005 if k % 37 else -0.01  # now and then a stamp back
        p = (rng.gauss(0.0, 0.01), rng.gauss(0.0, 0.01), 1.0 + rng.gauss(0.0, 0.01))
        if k == 200:
            p = (p[0] + 3.0, p[1], p[2])  # a jump the gate refuses
        q = (1.0, 0.0, 0.0, 0.0) if k % 50 else (math.nan, 0.0, 0.0, 0.0)
        m = (p[0] + rng.gauss(0.0, 0.005), p[1], p[2] + 0.9) if k % 3 else (math.nan,) * 3
        pair[0].observe(MocapSample(t, p, q, m))
        pair[1].observe_values(t, p, q, m)
        if k % 4 == 3:
            assert pair[0].step(t) == pair[1].step(t)
        assert _same(list(pair[0].diagnostic_values()), list(pair[1].diagnostic_values()))
    assert pair[0].refusals() == pair[1].refusals() and sum(pair[0].refusals().values())


def test_step_values_is_step_without_the_command():
    # the same stream through step and step_values: before the first sample, hovering,
    # circling; the same floats, and the same error for a non-finite time
    cfg = ControllerConfig(scenario="circle", radius=0.5, circle_start=0.3)
    pair = [PendulumController(cfg) for _ in range(2)]
    rng = random.Random(9)
    t = 0.0
    for k in range(300):
        t += 0.005
        if k % 4 == 0:
            got = [pair[0].step(t), pair[1].step_values(t)]
            assert isinstance(got[0], Command) and type(got[1]) is tuple
            want = (got[0].omega_x, got[0].omega_y, got[0].omega_z, got[0].a)
            assert _same(list(want), list(got[1]))
        if k >= 8:  # the first steps before any sample
            p = (rng.gauss(0.0, 0.01), rng.gauss(0.0, 0.01), 1.0 + rng.gauss(0.0, 0.01))
            m = (p[0] + rng.gauss(0.0, 0.005), p[1], p[2] + 0.9)
            for c in pair:
                c.observe_values(t, p, (1.0, 0.0, 0.0, 0.0), m)
        assert _same(list(pair[0].diagnostic_values()), list(pair[1].diagnostic_values()))
    assert pair[0].mode is pair[1].mode
    for f in (pair[0].step, pair[1].step_values):
        with pytest.raises(ValueError, match="finite"):
            f(math.nan)


def _circle_controller() -> PendulumController:
    return PendulumController(ControllerConfig(scenario="circle", radius=0.5, circle_start=1.0))


def _circle_inputs(rng: random.Random) -> tuple[list[float], float, float]:
    xs = [rng.gauss(0.0, 0.3) for _ in range(13)]
    xs[2] += 1.0
    for i in (6, 7, 8):  # alpha, beta, gamma [rad]
        xs[i] = rng.uniform(-0.6, 0.6)
    return xs, rng.uniform(-1.0, 30.0), rng.gauss(0.0, 0.5)


def test_circle_law_twin_is_the_controllers_general_law():
    # the kernel's Python twin against the law with integral action and learning off,
    # as the controller runs it without the kernel
    ctl = _circle_controller()
    assert ctl._circle_kernel is not None
    rng = random.Random(23)
    for tau_rate in (0.0, 0.02):
        ctl._tau_rate = tau_rate
        for _ in range(300):
            xs, tau_c, alpha_dot = _circle_inputs(rng)
            ctl._circle_t0 = 0.0
            dv = list(ctl._dv)
            ctl._circle_kernel = _kernels_py.circle_law
            got = ctl._circle_law(xs, tau_c, alpha_dot, dv)
            ref_dv = list(ctl._dv)
            ctl._circle_kernel = None
            want = ctl._circle_law(xs, tau_c, alpha_dot, ref_dv)
            assert _same(list(got), list(want)) and _same(dv, ref_dv)


@_needs_c
def test_compiled_circle_law_gives_the_same_floats_as_python():
    ctl = _circle_controller()
    rng = random.Random(29)
    # the nominal: a slots dataclass (its slots read at their offsets), the same values
    # through a __getattr__ (attribute access), one with an int (float() of it), one whose
    # class shadows a slot with a property, and one with a slot deleted (AttributeError)
    base = ctl.nominal

    class Proxy:  # (a __getattr__: attribute access the generic way)
        def __getattr__(self, name: str) -> object:
            return getattr(base, name)

    plain = Proxy()
    with_int = replace(base, p0=0)

    class Shadowed(type(base)):
        __slots__ = ()
        radius = property(lambda self: 0.7)

    shadowed = object.__new__(Shadowed)
    for f in fields(base):  # (through the slots: radius is the property's)
        vars(type(base))[f.name].__set__(shadowed, getattr(base, f.name))
    emptied = replace(base)
    object.__delattr__(emptied, "a0")
    noms = (base, plain, with_int, shadowed)
    for k in range(600):
        nom = noms[k % len(noms)]
        xs, tau_c, alpha_dot = _circle_inputs(rng)
        if k % 50 == 7:
            xs[rng.choice((0, 6, 7, 10))] = rng.choice((math.nan, math.inf))
        tau_rate = rng.choice((0.0, 0.02, 0.1))
        args = (xs, tau_c, nom, ctl._center, ctl._xc0, ctl._kc, tau_rate, alpha_dot)
        want = _outcome(_kernels_py.circle_law, *args)
        got = _outcome(observer_mod._kernels_c.circle_law, *args)
        assert _same(got, want), (k, got, want)
    for law in (_kernels_py.circle_law, observer_mod._kernels_c.circle_law):
        with pytest.raises(AttributeError, match="a0"):
            law(xs, tau_c, emptied, *args[3:])
    with pytest.raises(TypeError, match="8 arguments"):
        observer_mod._kernels_c.circle_law([0.0] * 13)
    with pytest.raises(ValueError, match="13 values"):
        observer_mod._kernels_c.circle_law([0.0] * 12, *args[1:])


@_needs_c
@pytest.mark.parametrize(
    "options",
    [{}, {"thrust_estimator": True}, {"start_on_ground": True, "thrust_estimator": True}],
)
def test_compiled_observe_takes_samples_as_the_python_does(options, monkeypatch):
    """PendulumController.observe_values with the C kernel's accepted sample
    (_kernels.observe) against the controller in pure Python, bit for bit: good samples,
    stamps back and ahead, duplicates, jumps the gate refuses and the run that
    re-initialises, NaN and zero quaternions, lost markers, on the ground and flying."""
    cfg = ControllerConfig(**options)
    c = PendulumController(cfg)
    monkeypatch.setattr(observer_mod, "COMPILED", False)
    py = PendulumController(cfg)
    assert c._c_observe is not None and py._c_observe is None and not py.observer.compiled
    taken = [0, 0]
    fast = c._c_observe

    def counted(*args):
        r = fast(*args)
        taken[r is None] += 1
        return r

    c._c_observe = counted
    _observe_stream(c, py, 900)
    assert sum(c.refusals().values()) > 20 and taken[0] > 500 and taken[1] > 50


def _observe_stream(
    c: PendulumController, py: PendulumController, n: int, seed: int = 23, t0: float = 0.0
) -> None:
    """The same samples to ``c`` and ``py`` (good ones, stamps back and ahead, duplicates,
    a jump the gate refuses and the run that re-initialises, NaN and zero quaternions,
    lost markers, a climb; from ``t0`` [s]), the two compared bit for bit after each."""
    rng = random.Random(seed)
    t, z = t0, 1.0
    for k in range(n):
        t += 0.005 if k % 37 else -0.01  # now and then a stamp back
        if k % 61 == 0:
            t += 0.5  # a gap ahead
        if k > 300:
            z = min(z + 0.002, 1.5)  # a climb: lift-off on the ground
        p = (rng.gauss(0.0, 0.01), rng.gauss(0.0, 0.01), z + rng.gauss(0.0, 0.01))
        if 500 <= k < 520:
            p = (p[0] + 3.0, p[1], p[2])  # a jump the gate refuses, then re-initialises
        q = (1.0, 0.0, 0.0, 0.0) if k % 50 else (math.nan, 0.0, 0.0, 0.0)
        if k % 83 == 0:
            q = (0.0, 0.0, 0.0, 0.0)
        m = (p[0] + rng.gauss(0.0, 0.005), p[1], p[2] + 0.9) if k % 3 else (math.nan,) * 3
        for ctl in (c, py):
            ctl.observe_values(t, p, q, m)
            if k % 13 == 5:
                ctl.observe_values(t, p, q, m)  # a duplicate
        if k % 4 == 3:
            assert c.step_values(t) == py.step_values(t)
        assert _same(list(c.diagnostic_values()), list(py.diagnostic_values()))
        assert _same(c.observer.estimate, py.observer.estimate)
        assert _same(c.observer.acting_input, py.observer.acting_input)
        assert (c.observer.t, c.observer.dvz, c.observer.dt_update) == (
            py.observer.t,
            py.observer.dvz,
            py.observer.dt_update,
        )
        assert (c.thrust_gain, c.on_ground, c.events) == (py.thrust_gain, py.on_ground, py.events)


def _pair(cls: type, monkeypatch, **options) -> tuple[PendulumController, PendulumController]:
    """A controller of ``cls`` with the C kernels and one in pure Python."""
    cfg = ControllerConfig(**options)
    c = cls(cfg)
    with monkeypatch.context() as m:
        m.setattr(observer_mod, "COMPILED", False)
        py = cls(cfg)
    return c, py


class _Noting(PendulumController):
    """Counts the writes of _last_sample (a __setattr__: not the plain attribute access)."""

    def __setattr__(self, name: str, value: object) -> None:
        if name == "_last_sample":
            self.__dict__["writes"] = self.__dict__.get("writes", 0) + 1
        super().__setattr__(name, value)


def _held_observer(obs: Observer) -> None:
    """``obs`` with ``hold`` a property (a data descriptor the kernel must not bypass)."""

    class Held(Observer):
        reads = 0

        @property
        def hold(self) -> bool:
            type(self).reads += 1
            return self.__dict__["_held"]

        @hold.setter
        def hold(self, value: bool) -> None:
            self.__dict__["_held"] = value

    obs.__dict__["_held"] = obs.hold  # (a slot of Observer's: Held's property shadows it)
    obs.__class__ = Held


@_needs_c
@pytest.mark.parametrize("options", [{}, {"start_on_ground": True, "thrust_estimator": True}])
def test_compiled_observe_goes_through_the_attribute_access_of_other_classes(options, monkeypatch):
    """_kernels.observe reads and writes the slots and instance dicts only for classes
    with the generic attribute access and no data descriptor of its names but slots: a
    controller with a __setattr__ and an observer whose hold is a property get the same
    floats as in pure Python, the writes and reads going through them."""
    c, py = _pair(_Noting, monkeypatch, **options)
    for ctl in (c, py):
        _held_observer(ctl.observer)
    assert c._c_observe is not None and py._c_observe is None
    reads = type(c.observer).reads
    _observe_stream(c, py, 600)
    assert c.writes == py.writes > 400
    assert type(c.observer).reads > reads + 400


@_needs_c
def test_compiled_observe_checks_a_class_again_when_it_changes(monkeypatch):
    # a plain class (its instance dict read directly), then a property put on the class
    # after the kernel has seen it: the kernel takes the property from then on
    class Later(PendulumController):
        pass

    c, py = _pair(Later, monkeypatch)
    _observe_stream(c, py, 200)
    seen_writes = []

    def set_seen(self, value):
        seen_writes.append(self is c)
        self.__dict__["_seen_v"] = value

    for ctl in (c, py):
        ctl.__dict__["_seen_v"] = ctl._seen  # (a slot: the property shadows it)
    Later._seen = property(lambda self: self.__dict__["_seen_v"], set_seen)
    _observe_stream(c, py, 200, seed=3, t0=10.0)
    assert seen_writes.count(True) == seen_writes.count(False) > 100


@_needs_c
def test_compiled_observe_reaches_slots_and_dict_entries_alike(monkeypatch):
    # the gate's and the observer's state in slots (read at their offsets); a subclass
    # that shadows some slots with plain class attributes keeps those in the instance
    # dict: the kernel reads each where the attribute access finds it, the same floats
    assert {"t", "_x", "hold"} <= set(Observer.__slots__)
    assert {"_run", "_last_sample", "observer"} <= set(PendulumController.__slots__)

    class Loose(PendulumController):
        _meas = _seen = None  # (no data descriptor: these two in the instance dict)

    c, py = _pair(Loose, monkeypatch, start_on_ground=True, thrust_estimator=True)
    for ctl in (c, py):
        obs = ctl.observer
        hold, dvz = obs.hold, obs.dvz
        obs.__class__ = type("LooseObserver", (Observer,), {"hold": None, "dvz": None})
        obs.hold, obs.dvz = hold, dvz  # (now instance-dict entries)
    assert "_seen" in vars(c) and "hold" in vars(c.observer)
    assert c._c_observe is not None
    _observe_stream(c, py, 600)
    assert vars(c)["_seen"] == c._seen and vars(c.observer)["dvz"] == c.observer.dvz
    t, z = c.observer.t + 0.005, c._meas[2]
    sample = ((0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, z + 0.9))
    assert observer_mod._kernels_c.observe(c, t, *sample) is True  # (taken in C)
    py.observe_values(t, *sample)
    assert _same(c.observer.estimate, py.observer.estimate) and c._seen == py._seen


@_needs_c
def test_compiled_observe_writes_in_place_only_what_nobody_else_holds(monkeypatch):
    # the estimate, the acting input, the measurement and the update's scalars: their
    # floats take the new values in place while only the observer (the controller) holds
    # them; a list, tuple or float held elsewhere keeps its values, the observer gets a
    # new one, as in the Python
    c, py = _pair(PendulumController, monkeypatch)
    p, q, m = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.01, 0.0, 1.9)
    t = 0.0
    for k in range(40):
        t += 0.005
        p = (0.001 * k, 0.0, 1.0 + 0.002 * k)
        ids = id(c.observer.estimate), id(c.observer.acting_input)
        held = None
        if k % 4 == 1:
            held = c.observer.estimate
        elif k % 4 == 2:
            held = c.observer.acting_input[2]  # one float of the list
        elif k % 4 == 3:
            held = c.observer.acting_input
        copy = list(held) if isinstance(held, list) else held
        # the sample's measurement and the update's scalars (a tuple, floats: the same)
        kept = (c._meas, c.observer.dvz, c.observer.dt_update) if k % 3 == 0 else None
        kept_values = None if kept is None else (tuple(kept[0]), *kept[1:])
        for ctl in (c, py):
            ctl.observe_values(t, p, q, m)
        assert _same(c.observer.estimate, py.observer.estimate)
        assert _same(c.observer.acting_input, py.observer.acting_input)
        assert _same(c._meas, py._meas) and c._seen == py._seen
        assert (c.observer.dvz, c.observer.dt_update) == (py.observer.dvz, py.observer.dt_update)
        if kept is not None:
            assert _same((tuple(kept[0]), *kept[1:]), kept_values)
        if isinstance(held, list):
            assert held == copy and held is not c.observer.estimate
            assert held is not c.observer.acting_input
        elif held is not None:
            assert held == copy
            assert id(c.observer.estimate) == ids[0]
        elif k > 1:  # (taken in C: the same lists, new values)
            assert (id(c.observer.estimate), id(c.observer.acting_input)) == ids


@_needs_c
def test_compiled_observe_leaves_an_empty_slot_to_python(monkeypatch):
    # a slot deleted: the kernel changes nothing and hands the sample back; the Python
    # raises the AttributeError
    c, _ = _pair(PendulumController, monkeypatch)
    p, q, m = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.9)
    c.observe_values(0.01, p, q, m)
    c.observe_values(0.015, p, q, m)
    before = (list(c.observer.estimate), c.observer.t, c._last_sample)
    del c.observer.max_substep
    assert observer_mod._kernels_c.observe(c, 0.02, p, q, m) is None
    assert (list(c.observer.estimate), c.observer.t, c._last_sample) == before
    with pytest.raises(AttributeError):
        c.observe_values(0.02, p, q, m)


@_needs_c
def test_compiled_observe_leaves_a_subclass_taken_to_python(monkeypatch):
    # a controller that changes _taken gets no kernel; one that changes _ground_check
    # keeps it, and the kernel calls its own
    class Taking(PendulumController):
        def _taken(self, t, meas, seen):
            super()._taken(t, meas, seen)

    class Checking(PendulumController):
        def _ground_check(self, t, z):
            self.checks = getattr(self, "checks", 0) + 1
            super()._ground_check(t, z)

    assert Taking()._c_observe is None
    c, py = _pair(Checking, monkeypatch, start_on_ground=True)
    assert c._c_observe is not None
    _observe_stream(c, py, 400)
    assert c.checks == py.checks > 10 and not c.on_ground


@_needs_c
def test_compiled_observe_refuses_odd_arguments_to_python():
    # not exact floats, a non-controller, a wrong count: None (the Python decides) or
    # TypeError, and nothing changed
    c = PendulumController()
    p, q, m = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.9)
    c.observe_values(0.01, p, q, m)
    kernel = observer_mod._kernels_c.observe
    before = (list(c.observer.estimate), c.observer.t, c._last_sample)
    for args in (
        (c, 1, p, q, m),
        (c, 0.015, [0.0, 0.0, 1.0], q, m),
        (c, 0.015, p, (1.0, 0.0, 0.0), m),
        (c, 0.015, p, q, (0, 0, 2)),
        (SimpleNamespace(), 0.015, p, q, m),
        (c, math.nan, p, q, m),
    ):
        assert kernel(*args) is None
    assert (list(c.observer.estimate), c.observer.t, c._last_sample) == before
    assert kernel(c, 0.015, p, q, m) is True and c.observer.t == 0.015
    with pytest.raises(TypeError, match="5 arguments"):
        kernel(c, 0.02, p, q)


def _step_law(ctl: PendulumController, rng: random.Random) -> tuple:
    """A ``law`` argument of ``circle_step``: the controller's circle, a random lag and
    yaw gain."""
    return (
        ctl.nominal, ctl._center, ctl._xc0, ctl._kc, rng.choice((0.0, 0.02, 0.1)),
        rng.choice((0.0, 2.0, 0.7)),
    )  # fmt: skip


@_needs_c
def test_c_and_python_circle_steps_are_one_function():
    """``_kernels.circle_step`` and ``_kernels_py.circle_step`` (projection, hold, circle
    law) on 3000 random argument sets: the same 32 floats, or the same exception; the
    pendulum falling on the way is projected again without it."""
    ctl = _circle_controller()
    rng = random.Random(2031)
    kinds, refalls = set(), 0
    # a few laws used again and again (the kernel keeps the last one it read), one with
    # lists (read at every call), and a new one now and then
    laws = [_step_law(ctl, rng) for _ in range(3)]
    nom, center, xc0, kc, lag, yaw = laws[0]
    laws.append((nom, list(center), list(xc0), [list(r) for r in kc], lag, yaw))
    for k in range(3000):
        prop = _random_propagate_args(rng)
        law = _step_law(ctl, rng) if k % 7 == 0 else laws[(k // 3) % len(laws)]
        args = (*prop, rng.random() < 0.3, rng.uniform(-1.0, 30.0), law)
        got = _outcome(observer_mod._kernels_c.circle_step, *args)
        want = _outcome(_kernels_py.circle_step, *args)
        assert _same(got, want), (args, got, want)
        kinds.add(got[0] if isinstance(got[0], type) else "floats")
        if not isinstance(got[0], type):
            assert len(got) == 32
            refalls += isinstance(_outcome(_kernels_py.propagate, *prop)[0], type)
    assert {"floats", ValueError} <= kinds, kinds  # (an infinite angle: ValueError)
    assert refalls > 20  # the projection again without the pendulum
    c = observer_mod._kernels_c
    with pytest.raises(TypeError, match="19 arguments"):
        c.circle_step(*args[:18])
    with pytest.raises(TypeError, match="law must be a tuple"):
        c.circle_step(*args[:18], list(args[18]))
    with pytest.raises(ValueError, match="13 values"):
        c.circle_step([0.0] * 12, *args[1:])


def test_circle_step_is_projection_then_circle_law():
    """The twin is ``propagate`` (again without the pendulum if it falls), the hold,
    then ``circle_law`` with the yaw rate ``-yaw_gain * alpha``: spelled out here."""
    ctl = _circle_controller()
    rng = random.Random(2032)
    for _ in range(1000):
        prop = _random_propagate_args(rng)
        hold, tau_c, law = rng.random() < 0.3, rng.uniform(-1.0, 30.0), _step_law(ctl, rng)
        got = _outcome(_kernels_py.circle_step, *prop, hold, tau_c, law)
        x = _outcome(_kernels_py.propagate, *prop)
        if isinstance(x[0], type) and x[0] is not OverflowError:
            x = _outcome(_kernels_py.propagate, *prop[:7], False, *prop[8:])
        if isinstance(x[0], type):
            assert got == x
            continue
        x = x[0]
        if hold:
            x[0:6] = [*prop[0][0:3], 0.0, 0.0, 0.0]
        nom, center, xc0, kc, tau_rate, yaw_gain = law
        r = _outcome(_kernels_py.circle_law, x, tau_c, nom, center, xc0, kc, tau_rate,
                     -yaw_gain * x[6])  # fmt: skip
        want = r if isinstance(r[0], type) else (*r[:4], *x, *r[9:19], *r[4:9])
        assert _same(got, want), (got, want)


@pytest.mark.parametrize("compiled", [False, None])
@pytest.mark.parametrize("options", [{}, {"start_on_ground": True}, {"thrust_estimator": True}])
def test_circle_step_path_is_the_general_path(compiled, options, monkeypatch):
    """The controller on the circle with the projection and law in one kernel call
    (``Observer.project_circle``) against the same controller projecting with
    ``project_with_input`` and calling the circle law: the same commands and
    diagnostics, bit for bit (C kernels and Python twins)."""
    if compiled is None and observer_mod._kernels_c is None:
        pytest.skip("no compiled kernel")
    monkeypatch.setattr(observer_mod, "COMPILED", observer_mod.COMPILED and compiled is None)
    cfg = replace(_configs()["circle"], **options)
    fast, general = PendulumController(cfg), PendulumController(cfg)
    assert fast._circle_step_law is not None
    general._circle_step_law = None
    got, want = _run(fast, _events(cfg, 3.0, False)), _run(general, _events(cfg, 3.0, False))
    assert {d["mode"] for _, d in got} >= {2.0, 3.0}
    for (cf, df), (cr, dr) in zip(got, want, strict=True):
        assert _same(list(cf), list(cr))
        assert _same(list(df.values()), list(dr.values()))


def test_project_circle_without_a_span_is_project_and_circle_law():
    """At or before the estimate's time there is nothing to propagate: the estimate
    itself into the law (as ``project``), and before any sample the same error."""
    ctl = _circle_controller()
    obs = ctl.observer
    law = (ctl.nominal, ctl._center, ctl._xc0, ctl._kc, 0.02, 2.0)
    with pytest.raises(ValueError, match="no sample yet"):
        obs.project_circle(1.0, 0.5, law)
    obs.initialise(1.0, (0.01, 0.02, 1.0, 0.1, 0.05, -0.03, 0.02, 0.01), True)
    for t in (1.0, 0.99):
        xs = obs.project(t)
        r = obs.kernels.circle_law(xs, 0.5, *law[:5], -2.0 * xs[layout.I_ALPHA])
        assert _same(obs.project_circle(t, 0.5, law), (*r[:4], *xs, *r[9:19], *r[4:9]))
    with pytest.raises(observer_mod.HorizonError):
        obs.project_circle(1.0 + 2.0 * obs.max_horizon, 0.5, law)


@_needs_c
def test_project_circle_in_one_c_call_is_its_python():
    """``_kernels.project_circle`` (circle_step on the observer's attributes) against
    the Python's call of circle_step: the same 32 floats or the same exception, with
    and without the pendulum, held or not, at times inside and beyond the horizon and
    at an int time (which the Python takes)."""
    rng = random.Random(77)
    pair = [_circle_controller(), _circle_controller()]
    assert pair[0].observer._kernel_project_circle is not None
    pair[1].observer._kernel_project_circle = None
    for k in range(300):
        x = [rng.gauss(0.0, 0.1) for _ in range(13)]
        x[9], x[10] = rng.choice(((0.01, -0.02), (0.9, 0.9), (x[9], x[10])))
        u = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(5, 15))
        t0 = 0.02 * k
        t = rng.choice((t0 + 0.02, t0 + rng.uniform(0.0, 0.3), t0, t0 - 0.01, k + 1))
        hold, valid, law = rng.random() < 0.3, rng.random() < 0.7, _step_law(pair[0], rng)
        tau_c, got = rng.uniform(-1.0, 30.0), []
        for ctl in pair:
            obs = ctl.observer
            obs.record_command(t0 - 0.01, u)
            obs.t, obs._x, obs._ua, obs.hold, obs.pendulum_valid = t0, list(x), u, hold, valid
            got.append(_outcome(obs.project_circle, t, tau_c, law))
        assert _same(got[0], got[1]), (k, got)


def test_record_command_takes_four_numbers_or_nothing():
    """The history's two lists stay one length: a command that is not four numbers is
    refused before either list changes; ints and numpy floats are kept as floats."""
    cfg = ControllerConfig()
    obs = Observer(cfg.plant, cfg.timing, cfg.observer)
    obs.record_command(0.0, (0, 0.1, np.float64(0.2), 9))
    assert obs._hist_u == [(0.0, 0.1, 0.2, 9.0)] and obs._hist_t == [0.0]
    assert all(type(v) is float for v in obs._hist_u[0])
    for bad in ((0.0, 0.0, 9.8), (0.0, 0.0, 0.0, 9.8, 1.0), (0.0, "x", 0.0, 9.8)):
        with pytest.raises((ValueError, TypeError)):
            obs.record_command(0.1, bad)
    with pytest.raises(TypeError):
        obs.record_command(None, (0.0, 0.0, 0.0, 9.8))
    assert len(obs._hist_t) == len(obs._hist_u) == 1


@_needs_c
def test_c_and_python_record_commands_are_one_function(monkeypatch):
    """``_kernels.record`` takes Observer.record_command's usual command (an exact float,
    a tuple of four exact floats, in time order, no trim due) and leaves the rest to the
    Python: the same histories (values and types), through the trims, the same errors."""
    c, py = _pair(PendulumController, monkeypatch)
    oc, op = c.observer, py.observer
    assert oc._kernel_record is not None and op._kernel_record is None
    rng = random.Random(7)
    t, taken, trims, prev = 0.0, 0, 0, 0
    for k in range(1200):
        t += rng.choice((0.0, 0.02, 0.01))
        u = tuple(rng.uniform(-2.0, 12.0) for _ in range(4))
        kind = k % 9
        args = (t, u)
        if kind == 1:
            args = (t, list(u))  # a list: the Python
        elif kind == 2:
            args = (t, (1, 2.0, 3.0, 9))  # ints: float() of them
        elif kind == 3:
            args = (t, u[:3])  # three: the Python's unpacking error
        elif kind == 4:
            args = (t - 1.0, u)  # out of order: ValueError
        if k == 600:
            args = (math.nan, u)  # (NaN compares false: appended, as in the Python)
        limit = observer_mod.HISTORY_MAX
        if kind == 0 and len(oc._hist_t) < limit:
            before = len(oc._hist_t)
            assert oc._kernel_record(oc._hist_t, oc._hist_u, *args, limit) is True
            del oc._hist_t[before:], oc._hist_u[before:]
            taken += 1
        outcomes = []
        for obs in (oc, op):
            try:
                obs.record_command(*args)
                outcomes.append(None)
            except (ValueError, TypeError) as exc:
                outcomes.append((type(exc), str(exc)))
        assert outcomes[0] == outcomes[1]
        assert _same(oc._hist_t, op._hist_t) and oc._hist_u == op._hist_u
        assert [type(v) for v in oc._hist_t] == [type(v) for v in op._hist_t]
        assert [tuple(map(type, u)) for u in oc._hist_u] == [
            tuple(map(type, u)) for u in op._hist_u
        ]
        if k == 600:  # (a NaN stamp ends the time order: start the histories again)
            for obs in (oc, op):
                obs.reset()
        if k == 900:  # an estimate: the trim keeps what its time can still need
            for obs in (oc, op):
                obs.t = t - 0.5
        trims += len(op._hist_t) < prev
        prev = len(op._hist_t)
    assert taken > 100 and trims >= 3
    for obs in (oc, op):
        obs.record_command(int(t) + 1, u)  # an int stamp: float() of it
    assert oc._hist_t[-1] == op._hist_t[-1] and type(oc._hist_t[-1]) is float
    kernel, n = observer_mod._kernels_c.record, observer_mod.HISTORY_MAX
    assert kernel([], [], 0.0, (0.0, 0.0, 0.0, 9.8), n) is True
    assert kernel([0.0] * n, [(0.0,) * 4] * n, 1.0, (0.0,) * 4, n) is None  # a trim due
    assert kernel([], [()], 0.0, (0.0,) * 4, n) is None  # (not one length)
    with pytest.raises(TypeError, match="5 arguments"):
        kernel([], [], 0.0, (0.0,) * 4)


def _track_args(rng: random.Random, n_out: int) -> list:
    """Random track_row arguments past ``dst`` and ``k``: NaNs, signed zeros, flags of
    several types (bools, ints, an IntEnum, a float) and lists or tuples."""

    def num() -> float:
        return rng.choice((rng.uniform(-2, 2), 0.0, -0.0, math.nan, rng.uniform(-1e3, 1e3)))

    out = memoryview(np.array([num() for _ in range(n_out)]))
    flags = [rng.choice((True, False, 0, 3, Mode.CIRCLING, 2.5)) for _ in range(8)]
    eta = rng.choice((0.0, -0.0, rng.uniform(-50, 50), math.nan))
    nominal = (*(num() for _ in range(5)), eta)
    ip, ir = rng.randrange(0, n_out - 2), rng.randrange(0, n_out - 1)
    tails = [[num() for _ in range(13)], tuple(num() for _ in range(4)), [num() for _ in range(4)]]
    return [rng.uniform(0, 30), out, ip, ir, rng.uniform(0.2, 1.0), nominal, *flags, *tails]


@_needs_c
def test_track_row_c_and_python_write_the_same_bytes():
    """Bit for bit (signed zeros too; a NaN as any NaN, as :func:`_same`): the same row
    at the same place, nothing written around it; the same errors for a bad row."""
    rng = random.Random(23)
    row = 8 * (1 + 20 + 9 + 16 + 21)
    for _ in range(400):
        args = _track_args(rng, 20)
        k = rng.randrange(0, 3) * row
        bufs = [bytearray(b"\xa5" * (3 * row + 5)) for _ in range(2)]
        for kernels, buf in zip((observer_mod._kernels_c, _kernels_py), bufs, strict=True):
            assert kernels.track_row(memoryview(buf), k, *args) is None
        c, py = (np.frombuffer(bytes(b), dtype=np.float64, count=3 * row // 8) for b in bufs)
        nan = np.isnan(c)
        assert (nan == np.isnan(py)).all() and c[~nan].tobytes() == py[~nan].tobytes()
        assert bufs[0][:k] == b"\xa5" * k and bufs[0][k + row :] == b"\xa5" * (2 * row + 5 - k)
        got = np.frombuffer(bytes(bufs[0][k : k + row]), dtype=np.float64)
        assert got[0] == args[0] and got[1:21].tobytes() == args[1].tobytes()
    args = _track_args(rng, 20)
    for kernels in (observer_mod._kernels_c, _kernels_py):
        with pytest.raises(ValueError, match="overruns"):
            kernels.track_row(memoryview(bytearray(row)), 8, *args)
        with pytest.raises(TypeError):  # a flag that is not a number
            kernels.track_row(memoryview(bytearray(row)), 0, *args[:6], "x", *args[7:])
        with pytest.raises(ValueError, match="nominal"):
            kernels.track_row(memoryview(bytearray(row)), 0, *args[:5], (0.0,), *args[6:])
        with pytest.raises(ValueError, match="out must be"):
            kernels.track_row(memoryview(bytearray(row)), 0, args[0], args[1], 18, *args[3:])
