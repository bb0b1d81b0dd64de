"""The controller's fast run-time path gives the same results as the plain implementation.

Two checks on fixed synthetic input sequences (open loop: the inputs do not depend on the
commands, so nothing is amplified by feedback):

- against ``Observer._propagate_reference``, the straightforward list implementation
  of the propagation kept in the package for this purpose,
  over every call (all diagnostics and commands, to 1e-12);
- against commands pinned from the straightforward controller before the fast path
  existed (commit d1adfa9), so a change to the law itself is caught too.
"""

from __future__ import annotations

import math
import random

import pytest

from flypend.controllers import DIAGNOSTIC_KEYS, layout
from flypend.controllers.controller import ControllerConfig, PendulumController
from flypend.controllers.dynamics import euler_to_quat, rot_zyx
from flypend.controllers.interface import MocapSample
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
    """("observe", MocapSample) at 200 Hz and ("step", t) at 50 Hz, noisy, with a marker
    gap, a malformed sample and a stale (out-of-order) sample."""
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
        if 1.20 <= t < 1.26:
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


def _reference(ctrl: PendulumController) -> PendulumController:
    obs = ctrl.observer
    obs._propagate = obs._propagate_reference
    return ctrl


def _close(a: float, b: float, tol: float = 1e-12) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(b))


@pytest.mark.parametrize("name", ["hover", "circle"])
def test_fast_path_matches_reference_implementation(name):
    cfg = _configs()[name]
    fast = _run(PendulumController(cfg), _events(cfg, 3.0, drop=name == "hover"))
    ref = _run(_reference(PendulumController(cfg)), _events(cfg, 3.0, drop=name == "hover"))
    assert len(fast) == len(ref) == 150
    modes = {d["mode"] for _, d in ref}
    assert modes == ({1.0, 2.0, 4.0} if name == "hover" else {1.0, 2.0, 3.0})
    for (cf, df), (cr, dr) in zip(fast, ref, strict=True):
        assert all(_close(a, b) for a, b in zip(cf, cr, strict=True)), (cf, cr)
        assert tuple(df) == tuple(dr) == DIAGNOSTIC_KEYS
        bad = [k for k in DIAGNOSTIC_KEYS if not _close(df[k], dr[k])]
        assert not bad, [(k, df[k], dr[k]) for k in bad]
    assert ref[-1][1]["rejected_samples"] == 1.0


def test_fast_propagation_matches_reference_across_command_boundaries():
    """Segments, coinciding command times, lags, pendulum on and off, long spans."""
    plant = PlantModel()
    cfg = ControllerConfig()
    obs = Observer(plant, cfg.timing, cfg.observer)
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
            xr, ur = obs._propagate_reference(list(x0), list(ua), t0, t1, pend)
            assert all(_close(a, b, 1e-13) for a, b in zip(xf, xr, strict=True)), (xf, xr)
            assert all(_close(a, b, 1e-13) for a, b in zip(uf, ur, strict=True))
            assert len(xf) == layout.N_STATES and len(uf) == 4


# commands at every 15th step, from the straightforward implementation at d1adfa9
_PINNED: dict[str, list[tuple[float, float, float, float]]] = {
    "hover": [
        (0.005480496499337856, 0.0028510420679908302, -0.00012947625014239592, 9.79633909648609),
        (-0.6554965666699507, -0.19215057754761175, -0.026555060033281296, 9.682032295147744),
        (-0.6486881404733501, -0.18783407945751482, -0.051023881474152974, 9.703025287220399),
        (-0.4264857838727858, -0.15172463626733645, -0.07721071890439125, 9.76653367230005),
        (-0.030765869837488656, -0.12922546051680672, -0.10203601350529816, 9.839141963233194),
        (0.3416756540586765, 0.0816801758217778, -0.12749410657717786, 9.916396096753978),
        (0.8000355295700295, 0.25877912152005883, -0.1466255280549898, 9.93951647883287),
        (0.9239766906518482, 0.37304943796244844, -0.1590185476937728, 9.94669619647324),
        (0.8541521373005718, 0.5921381759278587, -0.1705069387429701, 9.894259400441047),
        (-0.17285972312126688, 0.38083794500924917, -0.18040858593706444, 9.826166524419326),
    ],
    "circle": [
        (-0.39451950350066123, -0.1971489568375072, -0.00010855255977365968, 9.79633909648609),
        (-0.4250512290299811, -0.035991006612914045, -0.026866733176031433, 9.683634735919693),
        (-0.3970103854871855, -0.0837365390524719, -0.052279259737441006, 9.707359427882412),
        (-0.1747245935783332, -0.010872425499271952, -0.08021298833158327, 9.76858798461315),
        (0.19925544938157727, -0.29937730192749235, -0.1053930238268617, 10.106697761458614),
        (0.7234302517818681, -0.36225182048722016, -0.10951436041200811, 9.935085652176703),
        (1.3073224753015873, -0.32084837483274586, -0.1462306502756853, 9.378544988648787),
        (1.4005802846515112, -0.011660063569065737, -0.16178706792488642, 9.366983729301747),
        (1.2164117642138028, 0.34759750848622833, -0.16998337452667694, 9.763123842419333),
        (0.635936366954543, 0.22819190530838565, -0.1921931788025419, 9.893563540423683),
    ],
}


@pytest.mark.parametrize("name", ["hover", "circle"])
def test_commands_pinned_from_straightforward_implementation(name):
    cfg = _configs()[name]
    got = [c for c, _ in _run(PendulumController(cfg), _events(cfg, 3.0, drop=name == "hover"))]
    pinned = _PINNED[name]
    assert len(pinned) == 10
    for a, b in zip(got[::15], pinned, strict=True):
        assert all(_close(x, y) for x, y in zip(a, b, strict=True)), (a, b)
