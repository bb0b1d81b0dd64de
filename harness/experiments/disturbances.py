"""``flypend experiment disturbances``: the largest steady wind, gust and push that the
hover and the circle survive, for the paper's baseline, integral action and the discrete
design.

Beyond the paper: its flights were indoors, in still air. Every number is a closed-loop
run of the FMU co-simulation through the link (the scenario's seed, 0.1 % loss) with
the FMU's air on (drag on vehicle and tube, :mod:`flypend.harness.nodes.wind`), found by
bisection (:func:`flypend.harness.experiments.cases.bisect`):

- steady wind along +x of O from the start [m/s];
- a 1-cosine gust along +x of 1 s [peak m/s], at 6 s;
- a push of 20 ms along +x at the top of the tube [N s], at 6 s.

Hover: the pendulum placed at 1 s, 12 s runs; circle: R = 0.1 m from 2 s, 10 s runs.
Success (``circle_ok``): balanced to the end, never dropped (the FMU's 50 deg, the
controller's 40 deg). Not ``balanced_ok``'s 20 deg: in a steady wind the tube must lean
upwind until gravity's moment holds the drag's (a 40 g tube leans 20 deg at 4.4 m/s
whatever the controller does, ``tests/fmu/test_fmu_air.py``).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor, ThreadPoolExecutor
from typing import Any

import numpy as np

from flypend.harness.experiments.cases import OPTIONS, Case, Table, bisect, circle_ok, edge_text

__all__ = ["DESIGNS", "DISTURBANCES", "disturbances_experiment", "lean_series", "limits"]

DESIGNS = ("baseline", "integral", "discrete")
#: name -> (label, unit, bisection range (good, bad))
DISTURBANCES: dict[str, tuple[str, str, tuple[float, float]]] = {
    "wind": ("steady wind", "m/s", (0.0, 12.0)),
    "gust": ("1-cosine gust, 1 s", "m/s peak", (0.0, 16.0)),
    "push": ("push at the top, 20 ms", "N s", (0.0, 0.04)),
}
AT_S = 6.0  # when the gust and the push come [s]
HOVER_S, CIRCLE_S = 12.0, 10.0


def _air(kind: str, value: float) -> tuple[tuple[str, Any], ...]:
    """Scenario overrides of one disturbance (the air on in every case: 0 is still air)."""
    if kind == "wind":
        return (("wind.velocity_mps", [value, 0.0, 0.0]),)
    if kind == "gust":
        gust = {"time_s": AT_S, "amplitude_mps": [value, 0.0, 0.0], "duration_s": 1.0}
        return (("wind.gusts", [gust]),)
    if kind == "push":
        return (("push.time_s", AT_S), ("push.impulse_Ns", [value, 0.0, 0.0]))
    raise ValueError(f"unknown disturbance {kind!r}")


def _case(trial: str, design: str, kind: str, value: float) -> Case:
    air = (("plant.air", True),) + _air(kind, value)
    if trial == "hover":
        base = (
            ("duration_s", HOVER_S),
            ("hand.place_at_s", 1.0),
            ("vehicle.failsafe_timeout_s", 3.0),
        )
        return Case("hover", base + OPTIONS[design] + air, f"{trial} {design} {kind}")
    return Case(
        "circle", (("duration_s", CIRCLE_S),) + OPTIONS[design] + air, f"{trial} {design} {kind}"
    )


def lean_series(case: Case, every_s: float = 0.05) -> dict[str, list[float]]:
    """Run ``case`` here and return its time series of the pendulum lean and the vehicle
    position every ``every_s`` [s]: ``t``, ``r``, ``s``, ``x``, ``y``, ``beta`` (pitch)."""
    from flypend.harness.cosim.workers import worker_runner
    from flypend.harness.scenario import load_scenario

    ts = worker_runner().run(load_scenario(case.scenario, case.overrides), figures=False)
    ts = ts.timeseries
    t = ts["t"]
    keep = np.searchsorted(t, np.arange(0.0, t[-1], every_s))
    return {k: ts[k][keep].tolist() for k in ("t", "r", "s", "x", "y", "beta")}


def disturbances_experiment(pool: Executor, *, quick: bool = False) -> Table:
    """The largest steady wind, gust and push each design survives, hover and circle."""
    from flypend.harness.experiments.cases import run_case

    steps = 3 if quick else 6

    def ok(trial: str, design: str, kind: str):
        def test(value: float) -> bool:
            return circle_ok(pool.submit(run_case, _case(trial, design, kind, value)).result())

        return test

    jobs = {}
    with ThreadPoolExecutor(18) as threads:
        for trial in ("hover", "circle"):
            for design in DESIGNS:
                for kind, (_, _, (good, bad)) in DISTURBANCES.items():
                    jobs[(trial, design, kind)] = threads.submit(
                        bisect, ok(trial, design, kind), good, bad, steps
                    )
        lean = {
            d: pool.submit(lean_series, _case("hover", d, "wind", 3.0))
            for d in ("baseline", "integral")
        }
        res = {k: f.result() for k, f in jobs.items()}
        lean = {d: f.result() for d, f in lean.items()}
    columns = ["disturbance", "trial"] + list(DESIGNS)
    t = Table(
        "Disturbances (beyond the paper, whose flights were indoors): the largest each "
        "design survives",
        columns,
    )
    for kind, (label, unit, _) in DISTURBANCES.items():
        for trial in ("hover", "circle"):
            row = [f"{label} [{unit}]", trial]
            row += [edge_text(res[(trial, d, kind)], ">=") for d in DESIGNS]
            t.rows.append(row)
    from flypend.fmu import spec

    closed = spec.default("L") * math.sin(spec.steady_lean(3.0))
    lean_r = {d: float(np.mean(np.array(s["r"])[np.array(s["t"]) > 8.0])) for d, s in lean.items()}
    lean_x = {d: float(np.mean(np.array(s["x"])[np.array(s["t"]) > 8.0])) for d, s in lean.items()}
    t.notes += [
        "Beyond the paper: its experiments flew indoors (Hehn & D'Andrea 2011, VI). The FMU's "
        "air (`air = true`): rotor momentum drag and body drag of ArduPilot's SITL quad "
        "(3 kg), the tube's drag along its length (1 cm, Cd 1.1, 40 g). Wind, gust and push "
        f"along +x of O; the gust (1-cosine, 1 s) and the push (20 ms at the top of the "
        f"tube) at {AT_S:g} s. Hover: pendulum placed at 1 s, {HOVER_S:g} s runs; circle: "
        f"R = 0.1 m from 2 s, {CIRCLE_S:g} s runs. Success (`circle_ok`): balanced to the "
        "end, never dropped (50 deg in the FMU, 40 deg for the controller). Bisection with "
        f"{steps} steps between 0 and the range's end; the value is the last that passed.",
        "In a steady 3 m/s wind the pendulum leans upwind (r < 0, wind along +x): "
        + ", ".join(
            f"{d} r = {1000 * lean_r[d]:.0f} mm, offset x = {lean_x[d]:.2f} m" for d in lean_r
        )
        + f" (mean from 8 s; the closed form on a base at rest: r = {-1000 * closed:.0f} "
        "mm, `spec.steady_lean`): the lean is the physics', whatever the controller; the "
        "baseline has no integral action, so the drag moves it downwind until its position "
        "error pays for the tilt that holds it.",
    ]
    t.data = {
        "bisections": {
            f"{trial}/{design}/{kind}": {"good": r[0], "bad": r[1], "trials": r[2]}
            for (trial, design, kind), r in res.items()
        },
        "lean_3mps": lean,
        "lean_3mps_closed_form_m": -closed,
        "steps": steps,
    }
    return t


def limits(data: dict[str, Any]) -> dict[tuple[str, str, str], float]:
    """The last passing value of each bisection in ``Table.data`` (nan if none passed;
    the range's end if all did)."""
    out = {}
    for key, r in data["bisections"].items():
        trial, design, kind = key.split("/")
        good, bad = r["good"], r["bad"]
        out[(trial, design, kind)] = good if good == good else math.nan
        if bad != bad:  # even the range's end passed
            out[(trial, design, kind)] = good
    return out
