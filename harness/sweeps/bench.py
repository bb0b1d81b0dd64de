"""Sweep throughput: many runs of one cell over all workers (``flypend bench --target
sweep``), and the same with real firmware (``--target firmware-sweep``)."""

from __future__ import annotations

import contextlib
import math
import os
import resource
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flypend.harness.core.processes import bytecode_env
from flypend.harness.sweeps.config import SweepConfig, build_config
from flypend.harness.sweeps.sweep import SweepResult, run_sweep

__all__ = [
    "BENCH_SPEEDUP",
    "bench_autopilot",
    "bench_firmware_sweep",
    "bench_sweep",
    "format_bench",
    "format_firmware_bench",
]


def _cpu_s(who: int) -> float:
    use = resource.getrusage(who)
    return use.ru_utime + use.ru_stime


def _sweep(
    config: SweepConfig, prefix: str, workers: int, dask: str | None, rows: list[dict[str, Any]]
) -> SweepResult:
    """``run_sweep`` of ``config`` into a temporary folder named from ``prefix``, without
    progress or figures, each result row appended to ``rows``; its result."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        return run_sweep(
            config,
            Path(tmp),
            workers=workers,
            dask=dask,
            progress=False,
            figures=False,
            on_row=lambda row: rows.append(dict(row)),
        )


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

    Wall times depend on what else the machine runs; the CPU times less so. The
    sweep's CPU time (this process's and, with a process pool, its workers') is set
    against the same runs' own CPU time in the workers and against bare runs of that
    cell in this process afterwards (:class:`~flypend.harness.cosim.master.Runner`, as
    ``flypend bench`` runs them), so what a sweep costs beyond its runs shows under load.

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
        all workers together), ``run_wall_mean_s`` (one run's loop wall time, mean),
        ``startup_s``, ``efficiency`` (sum of run loop wall times / (workers x
        wall)), ``projected_1000_runs_s`` (from the steady rate plus start-up),
        ``load_before`` / ``load_after`` (1-minute load averages); CPU times [s]:
        ``run_cpu_mean_s`` (one whole run in its worker: set-up, loop, summary),
        ``bare_run_cpu_s`` (mean of 3 bare runs of the first 3 seeds, after a warm-up
        run), ``master_cpu_s`` (this process during the sweep), ``workers_cpu_s``
        (the pool's processes, start-up included; None on Dask, whose processes are
        not this one's children), ``cpu_per_run_s`` ((master + workers) / runs) and
        ``overhead_cpu_per_run_s`` (``cpu_per_run_s - bare_run_cpu_s``: start-up,
        dispatch and writing per run).
    """
    from flypend.harness.cosim.master import Runner

    workers = workers or os.cpu_count() or 1
    config = build_config(
        scenario, loss=(loss,), seeds=n_runs, duration_s=duration_s, base_seed=12345
    )
    rows: list[dict[str, Any]] = []
    load0 = os.getloadavg()[0]
    master0, children0 = _cpu_s(resource.RUSAGE_SELF), _cpu_s(resource.RUSAGE_CHILDREN)
    res = _sweep(config, "flypend-bench-sweep-", workers, dask, rows)
    master_cpu = _cpu_s(resource.RUSAGE_SELF) - master0
    # workers=1 runs in this process; Dask's processes are not this one's children
    in_process = dask is None and workers == 1
    pool_cpu = _cpu_s(resource.RUSAGE_CHILDREN) - children0 if dask is None else None
    sweep_cpu = master_cpu if in_process else None if dask else master_cpu + pool_cpu
    load1 = os.getloadavg()[0]
    cell = next(config.grid.iter_cells())
    runner = Runner()
    try:
        runner.run(config.scenario_for(cell, 0), figures=False)  # warm-up
        bare = []
        for rep in range(min(3, n_runs)):
            sc = config.scenario_for(cell, rep)
            cpu0 = time.process_time()
            runner.run(sc, figures=False)
            bare.append(time.process_time() - cpu0)
    finally:
        runner.close()
    bare_cpu = float(np.mean(bare))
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
        "load_before": load0,
        "load_after": load1,
        "run_cpu_mean_s": float(np.mean([r["cpu_time_s"] for r in rows])),
        "bare_run_cpu_s": bare_cpu,
        "master_cpu_s": master_cpu,
        "workers_cpu_s": None if in_process else pool_cpu,
        "cpu_per_run_s": None if sweep_cpu is None else sweep_cpu / n_runs,
        "overhead_cpu_per_run_s": None if sweep_cpu is None else sweep_cpu / n_runs - bare_cpu,
    }


def format_bench(b: Mapping[str, Any]) -> str:
    """One line of :func:`bench_sweep` figures, for a terminal."""
    return (
        f"sweep bench: {b['runs']} runs of the {b['duration_s']:g} s {b['scenario']} on "
        f"{b['workers']} workers in {b['wall_s']:.1f} s: {b['runs_per_min']:.0f} runs/min, "
        f"{b['sim_s_per_wall_s']:.0f} sim s per wall s; one run {b['run_wall_mean_s']:.3f} s "
        f"wall; start-up {b['startup_s']:.1f} s; efficiency {100 * b['efficiency']:.0f} %; "
        f"1000 runs projected {b['projected_1000_runs_s']:.0f} s"
        + (
            ""
            if b.get("cpu_per_run_s") is None
            else f"; CPU per run {b['cpu_per_run_s']:.3f} s against {b['bare_run_cpu_s']:.3f} s "
            f"bare ({1e3 * b['overhead_cpu_per_run_s']:+.1f} ms)"
        )
        + f"; load {b['load_before']:.1f}-{b['load_after']:.1f}"
    )


def bench_firmware_sweep(
    n_runs: int = 30,
    *,
    workers: int | None = None,
    vehicle: str = "ardupilot",
    scenario: str = "circle",
    duration_s: float = 20.0,
    loss: float = 0.001,
    binary: str | None = None,
    speedup: float | None = None,
    dask: str | None = None,
) -> dict[str, Any]:
    """Real-firmware sweep throughput: ``n_runs`` whole flights of one cell
    (``flypend bench --target firmware-sweep``), start-up included, and where a run's
    wall time goes.

    Parameters
    ----------
    n_runs : int
        Flights (replicates of one cell).
    workers : int, optional
        Flights at once (default :func:`flypend.harness.sweeps.sweep.default_workers`).
    vehicle, binary, speedup
        The autopilot (:func:`flypend.harness.sweeps.firmware.find_firmware`).
    scenario, duration_s, loss, dask
        As in :func:`bench_sweep`.

    Returns
    -------
    dict
        ``runs``, ``workers``, ``wall_s`` (the whole sweep), ``runs_per_10_min``,
        ``run_wall_mean_s``, ``flown``, ``not_flown`` (each such run's outcome and
        reason), ``balanced``, ``load_before`` / ``load_after``
        (1-minute load averages), ``cores``, and ``profile``: a run's mean wall time
        [s] in its phases (``startup``: the programs start until the physics listens;
        ``boot``: the autopilot's boot, estimator and arming, to the mode change;
        ``takeoff``: take-off, steady hover and hand, to the release; ``flight``: the
        balanced flight; ``stop``: stopping the programs and writing results;
        ``other``: the rest), simulated phases scaled by each run's real-time factor;
        ``cpu_ms_per_sim_s`` (:func:`_cpu_per_sim_s`).
    """
    from flypend.harness.sweeps.firmware import find_firmware

    fw = find_firmware(vehicle, binary, speedup=speedup)
    config = build_config(
        scenario,
        loss=(loss,),
        seeds=n_runs,
        duration_s=duration_s,
        base_seed=12345,
        firmware=fw,
    )
    from flypend.harness.sweeps.sweep import default_workers

    workers = workers or default_workers(config)
    rows: list[dict[str, Any]] = []
    load0 = os.getloadavg()[0]
    res = _sweep(config, "flypend-bench-firmware-", workers, dask, rows)
    load1 = os.getloadavg()[0]
    phases: dict[str, list[float]] = {
        k: [] for k in ("startup", "boot", "takeoff", "flight", "stop", "other")
    }
    for r in rows:
        t = r.get("timings", {})
        rtf = r.get("real_time_factor")
        if r["outcome"] != "flown" or not rtf or not math.isfinite(rtf) or "stopped_s" not in t:
            continue
        ready = t.get("physics_ready_s", 0.0)
        boot = (r["offboard_at_s"] or 0.0) / rtf
        released = r["engaged_at_s"]
        takeoff = (released - r["offboard_at_s"]) / rtf if released is not None else 0.0
        flight = t["flight_end_s"] - ready - boot - takeoff
        phases["startup"].append(ready)
        phases["boot"].append(boot)
        phases["takeoff"].append(takeoff)
        phases["flight"].append(flight)
        phases["stop"].append(t["stopped_s"] - t["flight_end_s"])
        phases["other"].append(r["wall_time_s"] - t["stopped_s"])
    return {
        "vehicle": vehicle,
        "speedup": fw.speedup,
        "runs": n_runs,
        "workers": workers,
        "cores": os.cpu_count(),
        "scenario": scenario,
        "duration_s": duration_s,
        "wall_s": res.wall_s,
        "runs_per_10_min": 600.0 * n_runs / res.wall_s,
        "run_wall_mean_s": float(np.mean([r["wall_time_s"] for r in rows])),
        "real_time_factor_mean": float(np.nanmean([r["real_time_factor"] for r in rows])),
        "flown": sum(r["outcome"] == "flown" for r in rows),
        "not_flown": [f"{r['outcome']}: {r['reason']}" for r in rows if r["outcome"] != "flown"],
        "balanced": sum(bool(r["balanced"]) for r in rows),
        "max_angle_median_deg": float(
            np.nanmedian([r["max_pendulum_angle_deg"] for r in rows] or [math.nan])
        ),
        "load_before": load0,
        "load_after": load1,
        "profile": {k: float(np.mean(v)) if v else math.nan for k, v in phases.items()},
        "cpu_ms_per_sim_s": _cpu_per_sim_s(rows),
    }


def _cpu_per_sim_s(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Each program's CPU time (user + system, start-up included) per simulated second
    of its run's physics [ms/s], the mean over the flown runs: ``physics``,
    ``autopilot``, ``control``. Load moves it less than the real-time factor."""
    out: dict[str, list[float]] = {"physics": [], "autopilot": [], "control": []}
    for r in rows:
        sim, cpu = r.get("sim_time_s"), r.get("timings", {}).get("cpu_s", {})
        if r["outcome"] != "flown" or not sim or not math.isfinite(sim):
            continue
        for name, s in cpu.items():
            kind = name if name in out else "autopilot"
            if s is not None:
                out[kind].append(1e3 * s / sim)
    return {k: float(np.mean(v)) if v else math.nan for k, v in out.items()}


def format_firmware_bench(b: Mapping[str, Any]) -> str:
    """:func:`bench_firmware_sweep` figures for a terminal."""
    p = b["profile"]
    parts = ", ".join(f"{k} {v:.1f}" for k, v in p.items())
    return (
        f"firmware sweep bench: {b['runs']} flights of {b['vehicle']} (--speedup "
        f"{b['speedup']:g}) on the {b['duration_s']:g} s {b['scenario']}, {b['workers']} at "
        f"once on {b['cores']} cores, in {b['wall_s']:.0f} s: {b['runs_per_10_min']:.1f} runs "
        f"per 10 min (start-up included); {b['flown']} flown, {b['balanced']} balanced (largest "
        f"angle {b['max_angle_median_deg']:.1f} deg, median); one "
        f"run {b['run_wall_mean_s']:.1f} s wall at {b['real_time_factor_mean']:.2f}x real "
        f"time ({parts} s); load average {b['load_before']:.1f} before, "
        f"{b['load_after']:.1f} after"
    )


#: The flight of ``flypend bench --target ardupilot|px4`` that writes the programs'
#: bytecode before the timed one [s of flight after the release].
WARM_UP_S = 2.0


@contextlib.contextmanager
def _environ(env: Mapping[str, str]) -> Iterator[None]:
    """This process's environment is ``env`` in the block (the sweep's programs inherit
    it), and what it was after."""
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


#: The pace of ``flypend bench --target ardupilot|px4`` by default [x real time]: as
#: fast as the lockstep exchange with the physics goes (the largest ``speedup``).
BENCH_SPEEDUP = 1000.0


def bench_autopilot(
    vehicle: str,
    *,
    speedup: float | None = None,
    scenario: str = "circle",
    duration_s: float = 20.0,
    loss: float = 0.001,
    binary: str | None = None,
) -> dict[str, Any]:
    """One whole flight of a real autopilot on the FMU (``flypend bench --target
    ardupilot|px4``): its real-time factor and whether it balanced.

    The flight is one run of a real-firmware sweep (:func:`bench_firmware_sweep`, one
    worker), so the autopilot runs in its own network namespace; without one, or
    without the binary (``FLYPEND_ARDUCOPTER`` / ``FLYPEND_PX4``), nothing is flown and
    the row says why. A flight that is not flown (the autopilot did not start, e.g.
    its instance taken by another job) is tried once more. The programs have their
    modules' bytecode, as an installed flypend (in a private folder, written by a
    first, untimed flight of :data:`WARM_UP_S`:
    :func:`~flypend.harness.core.processes.bytecode_env`).

    Parameters
    ----------
    vehicle : {"ardupilot", "px4"}
    speedup : float, optional
        ArduCopter's ``--speedup``, PX4's pace (default :data:`BENCH_SPEEDUP`).
    scenario, duration_s, loss, binary
        As in :func:`bench_firmware_sweep`.

    Returns
    -------
    dict
        ``vehicle``, ``speedup``, ``real_time_factor`` (the flight's simulated over
        wall time, from the autopilot's boot to the end), ``balanced``, ``flown``,
        ``max_angle_deg``, ``run_wall_s`` (start-up included), ``cpu_ms_per_sim_s``
        (each program's CPU per simulated second), ``load_before`` /
        ``load_after``; or ``vehicle`` and ``skipped`` (the reason).
    """
    from flypend.harness.sweeps.launch import unshare_prefix
    from flypend.harness.sweeps.store import SweepError

    if unshare_prefix() is None:
        return {"vehicle": vehicle, "skipped": "no private network namespace (unshare -n)"}

    def fly(seconds: float) -> dict[str, Any]:
        return bench_firmware_sweep(
            1,
            workers=1,
            vehicle=vehicle,
            scenario=scenario,
            duration_s=seconds,
            loss=loss,
            binary=binary,
            speedup=BENCH_SPEEDUP if speedup is None else speedup,
        )

    with (
        tempfile.TemporaryDirectory(prefix="flypend-bytecode-") as pycache,
        _environ(bytecode_env(pycache)),
    ):
        try:
            fly(WARM_UP_S)
            for _ in range(2):
                b = fly(duration_s)
                if b["flown"]:
                    break
            else:
                return {"vehicle": vehicle, "skipped": f"not flown: {b['not_flown'][0]}"}
        except SweepError as e:
            return {"vehicle": vehicle, "skipped": str(e)}
    return {
        "vehicle": vehicle,
        "speedup": b["speedup"],
        "real_time_factor": b["real_time_factor_mean"],
        "balanced": b["balanced"] == 1,
        "flown": b["flown"] == 1,
        "max_angle_deg": b["max_angle_median_deg"],
        "run_wall_s": b["run_wall_mean_s"],
        "cpu_ms_per_sim_s": b["cpu_ms_per_sim_s"],
        "load_before": b["load_before"],
        "load_after": b["load_after"],
    }
