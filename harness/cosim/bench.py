"""Closed-loop benchmark: real-time factor of the co-simulation against the bare FMU.

The closed loop is the 20 s circle scenario with every message MAVLink-framed,
0.1 % radio loss and 30 ms closed-loop latency (the scenario defaults). The bare
FMU loop steps the same FMU instance through the same number of events per
simulated second (``step_read``, the closed loop's own step, with a command change at every
controller tick) and does nothing else. ``overhead_ratio`` is how many times the
bare loop's speed the closed loop costs.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from flypend.controllers.observer import COMPILED
from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import load_scenario
from flypend.link.codec import COMPILED as LINK_COMPILED

__all__ = ["bench_closed_loop"]


def _bare_loop(runner: Runner, duration_s: float, steps: int, ctrl_rate: float) -> float:
    plant = runner.plant
    plant.reset()
    plant.set_held(False)
    every = max(1, round(steps / (duration_s * ctrl_rate)))
    wall0 = time.perf_counter()
    for k in range(1, steps + 1):
        t = duration_s * k / steps
        if k % every == 0:
            plant.set_command(0.0, 0.0, 0.0, 9.81 + 1e-6 * (k & 1))
        plant.step_read(t)  # the closed loop's own step (one C call where compiled)
    return duration_s / (time.perf_counter() - wall0)


def bench_closed_loop(
    scenario: str = "circle", *, duration_s: float = 20.0, runs: int = 5
) -> dict[str, Any]:
    """Measure the closed loop and the bare FMU loop; return the figures.

    Parameters
    ----------
    scenario : str
        Built-in scenario name or TOML path.
    duration_s : float
        Simulated time of each run [s].
    runs : int
        Timed runs after one warm-up run; the median is reported.

    Returns
    -------
    dict
        ``real_time_factor`` (median closed loop), ``bare_fmu_real_time_factor``,
        ``overhead_ratio`` (bare / closed), ``events_per_sim_s``, per-run
        ``wall_time_s`` list, ``balanced`` (every timed run), ``observer_compiled``
        (whether the observer ran its C kernels, ``flypend.controllers._kernels``),
        ``link_compiled`` (whether the link ends ran theirs, ``flypend.link._cwire``).
    """
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    sc = load_scenario(scenario, [("duration_s", duration_s)])
    runner = Runner()
    warm = runner.run(sc, figures=False)
    walls, balanced = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        res = runner.run(sc, figures=False)
        walls.append(time.perf_counter() - t0)
        balanced.append(res.summary["balanced"])
    steps = warm.summary["plant_steps"]
    rtf = duration_s / statistics.median(walls)
    bare = statistics.median(
        _bare_loop(runner, duration_s, steps, sc.controller.timing.command_rate) for _ in range(3)
    )
    runner.close()
    return {
        "scenario": sc.name,
        "duration_s": duration_s,
        "runs": runs,
        "real_time_factor": rtf,
        "bare_fmu_real_time_factor": bare,
        "overhead_ratio": bare / rtf,
        "events_per_sim_s": steps / duration_s,
        "wall_time_s": walls,
        "balanced": all(balanced),
        "uplink_loss_rate": sc.uplink.loss_rate,
        "closed_loop_latency_s": sc.uplink.latency_s + sc.mocap.link.latency_s,
        "observer_compiled": COMPILED,
        "link_compiled": LINK_COMPILED,
    }
