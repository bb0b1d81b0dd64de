"""Sweep throughput: many runs of one cell over all workers (``flypend bench --target sweep``)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flypend.harness.sweeps.config import build_config
from flypend.harness.sweeps.store import read_runs
from flypend.harness.sweeps.sweep import run_sweep

__all__ = ["bench_sweep", "format_bench"]


def bench_sweep(
    n_runs: int = 100,
    *,
    workers: int | None = None,
    scenario: str = "circle",
    duration_s: float = 20.0,
    loss: float = 0.001,
    dask: str | None = None,
) -> dict[str, Any]:
    """Measure sweep throughput: ``n_runs`` runs of one cell, over all workers.

    Parameters
    ----------
    n_runs : int
        Runs (replicates of one cell).
    workers : int, optional
        Worker processes, default ``os.cpu_count()``.
    scenario, duration_s, loss
        The run: by default the 20 s circle at 0.1 % loss.
    dask : str, optional
        As in :func:`run_sweep`.

    Returns
    -------
    dict
        ``runs``, ``workers``, ``wall_s`` (whole sweep incl. start-up [s]),
        ``runs_per_min``, ``sim_s_per_wall_s`` (simulated seconds per wall second,
        all workers together), ``run_wall_mean_s`` (one run's own wall time, mean),
        ``startup_s``, ``efficiency`` (sum of run wall times / (workers x wall)),
        ``projected_1000_runs_s`` (from the steady rate plus start-up).
    """
    workers = workers or os.cpu_count() or 1
    config = build_config(
        scenario, loss=(loss,), seeds=n_runs, duration_s=duration_s, base_seed=12345
    )
    with tempfile.TemporaryDirectory(prefix="flypend-bench-sweep-") as tmp:
        res = run_sweep(
            config, Path(tmp), workers=workers, dask=dask, progress=False, figures=False
        )
        rows = read_runs(Path(tmp) / "runs.csv")
    run_wall = [r["wall_time_s"] for r in rows]
    sim = sum(r["sim_time_s"] for r in rows)
    steady = (res.wall_s - res.startup_s) / n_runs
    return {
        "runs": n_runs,
        "workers": workers,
        "scenario": scenario,
        "duration_s": duration_s,
        "wall_s": res.wall_s,
        "runs_per_min": 60.0 * n_runs / res.wall_s,
        "sim_s_per_wall_s": sim / res.wall_s,
        "run_wall_mean_s": float(np.mean(run_wall)),
        "startup_s": res.startup_s,
        "efficiency": sum(run_wall) / (workers * res.wall_s),
        "projected_1000_runs_s": res.startup_s + 1000 * steady,
        "balanced": sum(r["balanced"] for r in rows),
    }


def format_bench(b: Mapping[str, Any]) -> str:
    """One line of :func:`bench_sweep` figures, for a terminal."""
    return (
        f"sweep bench: {b['runs']} runs of the {b['duration_s']:g} s {b['scenario']} on "
        f"{b['workers']} workers in {b['wall_s']:.1f} s: {b['runs_per_min']:.0f} runs/min, "
        f"{b['sim_s_per_wall_s']:.0f} sim s per wall s; one run {b['run_wall_mean_s']:.3f} s "
        f"wall; start-up {b['startup_s']:.1f} s; efficiency {100 * b['efficiency']:.0f} %; "
        f"1000 runs projected {b['projected_1000_runs_s']:.0f} s"
    )
