"""Monte Carlo robustness sweeps over radio loss, loss bursts, latency, outages and the air.

A sweep runs every cell of a grid ``loss x burst x latency x outage x wind x turbulence
x push`` ``seeds`` times and writes, into its output directory:

``sweep.json``
    The manifest: scenario, grid and options. A rerun into the same directory must
    match it; a resume with other options is refused.
``runs.csv``
    One row per run, appended (whole line, flushed and fsynced) as each run ends.
    A rerun of the same command skips the runs already there: a killed sweep
    resumes, loses no finished run and repeats none.
``cells.csv``
    Per cell: success rate with its Wilson 95 % interval and error statistics
    (:func:`flypend.harness.sweeps.stats.cell_table`), written atomically.
``figures/success.png``, ``figures/heatmap.png``
    Success rate against loss; a heat map when two or more axes vary.

The grid axes (names as in the CLI and the CSV columns):

``loss``
    Mean radio frame-loss rate, both directions (uplink commands and downlink
    telemetry) [fraction, 0..0.5].
``burst``
    Mean length of a loss burst, both directions [frames, >= 1; 1 = independent].
``latency``
    One-way radio latency, both directions [s]. The closed-loop latency from a
    motion-capture sample to the command it causes arriving on the vehicle is
    ``mocap latency (10 ms by default) + latency``; the paper's ~30 ms is
    ``latency = 0.02``.
``outage``
    Duration of one outage [s], 0 = none, of the uplink (commands) or, with
    ``outage_link``, of the motion-capture feed, the radio or everything. It starts at
    ``outage_at_s``, by default half the run duration, after balancing has engaged.
``wind``
    Steady wind along +x of O [m/s, 0..50] (the FMU's air, :mod:`flypend.harness.nodes.wind`).
``turbulence``
    Dryden turbulence level: 0 off, 1 light, 2 moderate, 3 severe (MIL-F-8785C).
``push``
    Impulse [N s, 0 = none] of a 20 ms push along +x at the top of the tube at
    ``push_at_s``, by default half the run duration.

A swept air axis turns the FMU's air on in every run of the sweep (a wind of 0 is
still air with drag); an air axis not swept keeps the base scenario's air and its
column holds 0.

An axis not given is fixed at the base scenario's uplink value (applied to both
directions). Each run's seed comes from one base seed through
``numpy.random.SeedSequence((base_seed, *cell_hash, replicate))``, so the table
does not depend on worker count, order or which runs were resumed.

Runs go to a :class:`concurrent.futures.ProcessPoolExecutor` (each worker process
holds one :class:`~flypend.harness.cosim.master.Runner`, i.e. one FMU instance reset
between runs), run in-process with ``workers=1``, or go to a Dask cluster through
its ``concurrent.futures`` executor. Workers return summaries only; no time series
is kept, so memory stays flat over any number of runs.

With real firmware (``SweepConfig.firmware``, :mod:`flypend.harness.sweeps.firmware`)
a run is a whole flight of ArduCopter or PX4 on the FMU, three programs in a network
namespace of their own (:mod:`flypend.harness.sweeps.launch`); a worker (a pool
process, or a Dask worker, which needs the binary at the same path and ``unshare``)
starts and supervises them. ``runs.csv`` then has the columns of
:data:`~flypend.harness.sweeps.store.FIRMWARE_RUN_COLUMNS`; a run that was not flown
(the autopilot never armed, ...) is recorded with its outcome and reason and is not
counted in the success rate, and the last lines of its programs' logs go to
``flights/<replicate>-<cell>/``.

The files are handled in :mod:`flypend.harness.sweeps.store`, the statistics in
:mod:`flypend.harness.sweeps.stats`, the figures in :mod:`flypend.harness.sweeps.plots`.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flypend.harness.cosim.workers import process_pool, worker_runner
from flypend.harness.sweeps.config import Cell, SweepConfig, cell_text, run_seed
from flypend.harness.sweeps.stats import ERROR_FIGURES, cell_table
from flypend.harness.sweeps.store import (
    AXES,
    LINK_CHANNELS,
    LINK_FIELDS,
    DirLock,
    RunStore,
    SweepError,
    check_manifest,
    iter_runs,
    write_cells,
)

__all__ = [
    "FLIGHTS_PER_CORE",
    "KILL_HOOK_ENV",
    "MAX_WORKER_DEATHS",
    "SweepResult",
    "default_workers",
    "run_sweep",
]

#: How often one run may kill its worker process while it runs alone before the sweep
#: stops with an error naming it (a worker killed from outside costs no attempt).
MAX_WORKER_DEATHS = 2
#: Test hook: ``SEED`` or ``SEED:MARKER``. A pool worker given the run of that seed
#: kills itself with SIGKILL (with MARKER: only if it can create that file first).
KILL_HOOK_ENV = "FLYPEND_TEST_KILL_WORKER"


# --- the runs -----------------------------------------------------------------------------


def _run_one(scenario, runner=None, *, signing: bool = False) -> dict[str, Any]:
    """Run one scenario; return its summary flattened to ``runs.csv`` fields, and
    ``cpu_time_s``: this process's CPU time for the whole run (set-up, loop, summary)
    [s], for the benchmark (not a ``runs.csv`` column)."""
    cpu0 = time.process_time()
    runner = runner if runner is not None else worker_runner()
    opts = {"signing": True} if signing else {}
    res = runner.run(scenario, None, progress=False, figures=False, summary_config=False, **opts)
    s = res.summary
    out = {k: s[k] for k in ("balanced", "engaged_at_s", "dropped_at_s", "failsafe")}
    out |= {k: s[k] for k in ERROR_FIGURES}
    out["sim_time_s"] = s["sim_time_s"]
    for ch in LINK_CHANNELS:
        rec = s["link"][ch]
        out |= {f"{ch}_{f}": rec[f] for f in LINK_FIELDS}
    out["wall_time_s"] = s["wall_time_s"]
    out["cpu_time_s"] = time.process_time() - cpu0
    return out


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out_dir : Path
        The sweep directory.
    total : int
        Runs in the sweep.
    resumed : int
        Runs already in ``runs.csv`` at the start (skipped).
    ran : int
        Runs done now.
    wall_s : float
        Wall time of this invocation [s].
    startup_s : float
        Wall time before the first run started producing, roughly (pool start-up and
        FMU instantiation) [s].
    cells : list of dict
        The ``cells.csv`` rows.
    figures : list of Path
        Figures drawn.
    """

    out_dir: Path
    total: int
    resumed: int
    ran: int
    wall_s: float
    startup_s: float
    cells: list[dict[str, Any]]
    figures: list[Path] = field(default_factory=list)


def _plan(config: SweepConfig, done: set[tuple]) -> Iterator[tuple[Cell, int]]:
    """The runs still to do, replicate-major so a partial sweep covers every cell; made
    one at a time, so the plan takes no memory however many runs there are."""
    for rep in range(config.seeds):
        for cell in config.grid.iter_cells():
            if (*cell, rep) not in done:
                yield cell, rep


def _kill_hook(scenario) -> None:
    """:data:`KILL_HOOK_ENV`: for tests, a worker that dies on a chosen run."""
    seed, _, marker = os.environ.get(KILL_HOOK_ENV, "").partition(":")
    if not seed or int(seed) != scenario.seed:
        return
    if marker:
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
    os.kill(os.getpid(), signal.SIGKILL)


def _pool_run(task) -> dict[str, Any]:
    """A run in a pool worker: :func:`_run_one` of a scenario, or a real-firmware
    flight (:func:`flypend.harness.sweeps.launch.run_flight`)."""
    _kill_hook(task)
    return _run_task(task)


def _run_task(task, runner=None) -> dict[str, Any]:  # noqa: ANN001
    from flypend.harness.sweeps.config import Cosim
    from flypend.harness.sweeps.firmware import Flight

    if isinstance(task, Flight):
        from flypend.harness.sweeps.launch import run_flight

        return run_flight(task)
    if isinstance(task, Cosim):
        return _run_one(task.scenario, runner, signing=task.signing)
    return _run_one(task, runner)


def _dask_executor(address: str, workers: int):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SweepError("`dask` needs dask.distributed: pip install 'flypend[dask]'") from None
    if address == "local":
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            host="127.0.0.1",
        )
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"`dask` {address}: cannot reach the scheduler ({exc})") from None
    # worker threads now, or --workers for a cluster that is still scaling up
    slots = max(workers, sum(client.nthreads().values()))

    def close() -> None:
        client.close()
        if cluster is not None:
            cluster.close()

    return client.get_executor(pure=False), slots, close


def _new_pool(workers: int, fmu: bool):  # noqa: ANN202
    return process_pool(workers) if fmu else process_pool(workers, fmu=False)


def _run_failed(cell: Cell, rep: int, exc: BaseException) -> Exception:
    """The error to raise for a run that failed: a :class:`SweepError` (one line at the
    CLI) when the run's set-up was bad (e.g. a plant value the FMU refuses, a run too
    long to preallocate), a RuntimeError otherwise. Either names the run."""
    what = f"run {cell_text(cell)}, replicate {rep} failed: {exc}"
    if isinstance(exc, (ValueError, MemoryError)):
        return SweepError(what)
    return RuntimeError(what)


def _execute(
    config: SweepConfig,
    todo: Iterable[tuple[Cell, int]],
    workers: int,
    dask: str | None,
) -> Iterator[tuple[Cell, int, dict[str, Any]]]:
    """Yield ``(cell, replicate, result)`` as runs finish."""
    fmu = config.firmware is None  # a real-firmware worker only supervises programs
    if dask is None and workers == 1:
        from flypend.harness.cosim.master import Runner

        runner = Runner()
        try:
            for cell, rep in todo:
                try:
                    result = _run_task(config.task_for(cell, rep), runner)
                except (ValueError, MemoryError) as exc:
                    raise _run_failed(cell, rep, exc) from exc
                yield cell, rep, result
        finally:
            runner.close()
        return
    if dask is not None:
        executor, slots, close = _dask_executor(dask, workers)
    else:
        executor = _new_pool(workers, fmu)
        slots = workers
    window = 2 * max(slots, 1)  # bounded in flight: flat memory, prompt stop on a kill
    pending: dict[cf.Future, tuple[Cell, int]] = {}
    queue = iter(todo)
    unsent: list[tuple[Cell, int]] = []  # refused by a pool that had just broken
    # Runs in flight when a worker process died: redone on a new pool, one at a time,
    # so a run that kills its worker is known and given up after MAX_WORKER_DEATHS.
    suspects: collections.deque[tuple[Cell, int]] = collections.deque()
    deaths: dict[tuple[Cell, int], int] = {}
    idle_rebuilds = 0  # pools rebuilt in a row with no run in flight

    def submit(run: tuple[Cell, int]) -> None:
        pending[executor.submit(_pool_run, config.task_for(*run))] = run

    try:
        while True:
            alone = bool(suspects)
            broke = False  # the pool refused a submit: a worker died since the last wait
            try:
                if alone:
                    if not pending:
                        submit(suspects[0])
                        suspects.popleft()
                else:
                    while len(pending) < window:
                        nxt = unsent.pop() if unsent else next(queue, None)
                        if nxt is None:
                            break
                        try:
                            submit(nxt)
                        except BrokenProcessPool:
                            unsent.append(nxt)
                            raise
            except BrokenProcessPool:
                broke = True
            if not pending and not broke:
                break
            lost: list[tuple[Cell, int]] = []
            finished = cf.wait(pending, return_when=cf.FIRST_COMPLETED)[0] if pending else set()
            while finished:
                for fut in sorted(finished, key=lambda f: _order(pending[f])):
                    cell, rep = pending.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        lost.append((cell, rep))
                        continue
                    except Exception as exc:
                        raise _run_failed(cell, rep, exc) from exc
                    idle_rebuilds = 0
                    yield cell, rep, result
                # a dead worker breaks the whole pool: collect every run still in flight
                finished = cf.wait(pending)[0] if lost or broke else set()
            if not lost and not broke:
                continue
            if alone and lost:
                run = lost[0]
                deaths[run] = deaths.get(run, 0) + 1
                if deaths[run] >= MAX_WORKER_DEATHS:
                    raise SweepError(
                        f"run {cell_text(run[0])}, replicate {run[1]} failed: its worker "
                        f"process died {deaths[run]} times while running it alone (killed, "
                        "a crash in the plant, or out of memory)"
                    )
                suspects.appendleft(run)
            else:
                suspects.extend(lost)
            idle_rebuilds = 0 if lost else idle_rebuilds + 1
            if idle_rebuilds > MAX_WORKER_DEATHS:
                raise SweepError("the sweep's worker processes keep dying before they run anything")
            n = len(lost)
            print(
                "sweep: a worker process died (killed, or crashed); "
                + (
                    f"redoing the {n} run{'s' if n > 1 else ''} in flight on a new pool, one at "
                    "a time"
                    if lost
                    else "starting a new pool"
                ),
                file=sys.stderr,
                flush=True,
            )
            executor.shutdown(wait=True, cancel_futures=True)
            executor = _new_pool(workers, fmu)
    finally:
        for fut in pending:
            fut.cancel()
        if dask is None:
            executor.shutdown(wait=True, cancel_futures=True)
        else:
            close()


def _not_flown(out_dir: Path, row: Mapping[str, Any], bar) -> None:  # noqa: ANN001
    """A real-firmware run that was not flown: a line on stderr, and the last lines of
    its programs' logs in ``flights/<replicate>-<cell>/`` (written here: a Dask worker
    may have no access to the sweep's folder)."""
    from flypend.harness.results import atomic_write_text

    cell = tuple(row[a] for a in AXES)
    name = f"{row['replicate']}-" + "-".join(f"{a}{row[a]:g}" for a in AXES)
    where = out_dir / "flights" / name
    for prog, text in row["logs"].items():
        atomic_write_text(where / f"{prog}.log", text + "\n")
    line = (
        f"sweep: run {cell_text(cell)}, replicate {row['replicate']} not flown "
        f"({row['outcome']}: {row['reason']}); logs in {where}"
    )
    if bar is not None:
        bar.write(line, file=sys.stderr)
    else:
        print(line, file=sys.stderr, flush=True)


#: Real-firmware flights at once per core by default. A flight waits on its lockstep
#: exchange (a UDP round trip per 1/1200 s of simulated time) more than it computes:
#: one flight alone used 0.35 of a core (14 CPU-s in 41 s), and four at once on two
#: loaded cores flew 32.8 runs per 10 minutes against 23 for two (README).
FLIGHTS_PER_CORE = 2


def default_workers(config: SweepConfig) -> int:
    """Workers by default: ``os.cpu_count()``; with real firmware
    :data:`FLIGHTS_PER_CORE` times that."""
    cores = os.cpu_count() or 1
    return cores if config.firmware is None else FLIGHTS_PER_CORE * cores


def _order(run: tuple[Cell, int]) -> tuple:
    cell, rep = run
    return (rep, *cell)


def run_sweep(
    config: SweepConfig,
    out_dir: Path,
    *,
    workers: int | None = None,
    dask: str | None = None,
    progress: bool | None = None,
    figures: bool = True,
    on_row: Callable[[Mapping[str, Any]], None] | None = None,
) -> SweepResult:
    """Run (or resume) a sweep into ``out_dir``.

    Parameters
    ----------
    config : SweepConfig
        What to run (:func:`build_config`).
    out_dir : Path
        Sweep directory; created if missing. If it holds a sweep with the same
        manifest, only the missing runs are done.
    workers : int, optional
        Worker processes (default :func:`default_workers`); 1 runs in this process.
        With ``dask="local"``: the LocalCluster's worker count.
    dask : str, optional
        ``"local"`` for a loopback ``LocalCluster``, or a scheduler address
        (``"tcp://host:8786"``).
    progress : bool, optional
        Show a tqdm bar with ETA on stderr; default: only if stderr is a terminal.
    figures : bool
        Draw ``figures/success.png`` (and ``heatmap.png``).
    on_row : callable, optional
        Called with each new row after it is on disk.

    Raises
    ------
    SweepError
        For a directory that holds another sweep, or that another sweep is using.
    """
    if workers is None:
        workers = default_workers(config)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"`workers` must be an integer >= 1, got {workers!r}")
    if dask is not None and not (dask == "local" or "://" in dask):
        raise SweepError(
            f"`dask` takes 'local' or a scheduler address like tcp://host:8786, got {dask!r}"
        )
    wall0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lock = DirLock(out_dir)
    try:
        check_manifest(out_dir, config.manifest())
        store = RunStore(out_dir / "runs.csv", config.columns)
        try:
            stray = [
                k for k in store.keys if k[:-1] not in config.grid or not 0 <= k[-1] < config.seeds
            ]
            if stray:
                raise SweepError(f"{store.path} has runs outside the grid, e.g. {min(stray)}")
            resumed = len(store.keys)
            todo = _plan(config, store.keys)
            if progress is None:
                progress = sys.stderr.isatty()
            bar = None
            if progress and config.n_runs > resumed:
                from tqdm import tqdm

                bar = tqdm(
                    total=config.n_runs - resumed,
                    unit="run",
                    desc="sweep",
                    file=sys.stderr,
                    smoothing=0.05,
                )
            startup = math.nan
            ran = 0
            try:
                for cell, rep, result in _execute(config, todo, workers, dask):
                    if ran == 0:
                        startup = time.perf_counter() - wall0 - result["wall_time_s"]
                    row = dict(zip(AXES, cell, strict=True))
                    row |= {"replicate": rep, "seed": run_seed(config.base_seed, cell, rep)}
                    row |= result
                    if "logs" in row:
                        _not_flown(out_dir, row, bar)
                    store.append(row)
                    ran += 1
                    if on_row is not None:
                        on_row(row)
                    if bar is not None:
                        post = f"not balanced {store.failed}"
                        if config.firmware is not None:
                            post += f", not flown {store.not_flown}"
                        bar.set_postfix_str(post, refresh=False)
                        bar.update()
            finally:
                if bar is not None:
                    bar.close()
        finally:
            store.close()
        cells = cell_table(
            iter_runs(store.path, config.columns),
            AXES,
            config.grid.cells(),
            outcomes=config.firmware is not None,
        )
        write_cells(out_dir / "cells.csv", cells)
        figs: list[Path] = []
        if figures:
            from flypend.harness.sweeps.plots import draw_sweep_figures

            figs = draw_sweep_figures(cells, config.grid, out_dir / "figures", config.manifest())
    finally:
        lock.close()
    return SweepResult(
        out_dir=out_dir,
        total=config.n_runs,
        resumed=resumed,
        ran=ran,
        wall_s=time.perf_counter() - wall0,
        startup_s=startup,
        cells=cells,
        figures=figs,
    )
