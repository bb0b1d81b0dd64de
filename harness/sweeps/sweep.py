"""Monte Carlo robustness sweeps over radio loss, loss bursts, latency and outages.

A sweep runs every cell of a grid ``loss x burst x latency x outage`` ``seeds``
times and writes, into its output directory:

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

An axis not given is fixed at the base scenario's uplink value (applied to both
directions). Each run's seed comes from one base seed through
``numpy.random.SeedSequence((base_seed, *cell_hash, replicate))``, so the table
does not depend on worker count, order or which runs were resumed.

Runs go to a :class:`concurrent.futures.ProcessPoolExecutor` (each worker process
holds one :class:`~flypend.harness.cosim.master.Runner`, i.e. one FMU instance reset
between runs), run in-process with ``workers=1``, or go to a Dask cluster through
its ``concurrent.futures`` executor. Workers return summaries only; no time series
is kept, so memory stays flat over any number of runs.

The files are handled in :mod:`flypend.harness.sweeps.store`, the statistics in
:mod:`flypend.harness.sweeps.stats`, the figures in :mod:`flypend.harness.sweeps.plots`.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import hashlib
import itertools
import json
import math
import os
import signal
import struct
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flypend.harness.cosim.workers import process_pool, worker_runner
from flypend.harness.results import json_text
from flypend.harness.sweeps.stats import ERROR_FIGURES, cell_table
from flypend.harness.sweeps.store import (
    AXES,
    LINK_CHANNELS,
    LINK_FIELDS,
    RUN_COLUMNS,
    DirLock,
    RunStore,
    SweepError,
    check_manifest,
    iter_runs,
    read_runs,
    write_cells,
)

__all__ = [
    "AXES",
    "DEFAULT_LOSS",
    "RUN_COLUMNS",
    "SweepConfig",
    "SweepError",
    "SweepGrid",
    "SweepResult",
    "bench_sweep",
    "build_config",
    "check_can_engage",
    "format_bench",
    "iter_runs",
    "read_runs",
    "run_seed",
    "run_sweep",
]

#: Default loss grid [fraction], both radio directions.
DEFAULT_LOSS: tuple[float, ...] = (0.0, 0.001, 0.01, 0.05, 0.1, 0.2)
#: Balancing engages about 0.5 s after the pendulum is placed; an outage must start later.
ENGAGE_MARGIN_S = 1.0
#: Most runs per cell: beyond this the Wilson interval is narrower than 0.3 %.
MAX_SEEDS = 100_000
#: Most runs in one sweep (a sweep directory keeps one key per run in memory).
MAX_RUNS = 1_000_000
#: How often one run may kill its worker process while it runs alone before the sweep
#: stops with an error naming it (a worker killed from outside costs no attempt).
MAX_WORKER_DEATHS = 2
#: Test hook: ``SEED`` or ``SEED:MARKER``. A pool worker given the run of that seed
#: kills itself with SIGKILL (with MARKER: only if it can create that file first).
KILL_HOOK_ENV = "FLYPEND_TEST_KILL_WORKER"
#: Which links an ``--outage`` cuts: the scenario keys of their outage windows.
OUTAGE_LINKS: dict[str, tuple[str, ...]] = {
    "uplink": ("uplink.outages",),
    "mocap": ("mocap.link.outages",),
    "radio": ("uplink.outages", "downlink.outages"),
    "all": ("uplink.outages", "downlink.outages", "mocap.link.outages"),
}
#: Scenario keys the sweep sets itself (and the outage keys of its ``outage_link``);
#: ``overrides`` may not touch them.
_SWEPT_KEYS = frozenset(
    {"seed"}
    | {
        f"{d}.{k}"
        for d in ("uplink", "downlink")
        for k in ("loss_rate", "burst_length", "latency_s")
    }
)
_COMPENSATED_KEY = "controller.timing.command_latency"
_MANIFEST_FORMAT = "flypend-sweep/1"

Cell = tuple[float, float, float, float]


# --- configuration ------------------------------------------------------------------------


def _axis(name: str, values: Iterable[float], low: float, high: float, what: str) -> tuple:
    vals = tuple(values)
    if not vals:
        raise SweepError(f"--{name}: give at least one value")
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SweepError(f"--{name}: {v!r} is not a finite number")
        if not low <= v <= high:
            raise SweepError(f"--{name}: {v!r} is out of range; {what}")
        out.append(float(v))
    dup = sorted({v for v in out if out.count(v) > 1})
    if dup:
        raise SweepError(f"--{name}: repeated value(s) {', '.join(map(repr, dup))}")
    return tuple(out)


@dataclass(frozen=True)
class SweepGrid:
    """The grid of a sweep; every combination of the four axes is one cell.

    Attributes
    ----------
    loss : tuple of float
        Radio frame-loss rate, uplink and downlink [fraction, 0..0.5].
    burst : tuple of float
        Mean loss-burst length, uplink and downlink [frames, >= 1].
    latency : tuple of float
        One-way radio latency, uplink and downlink [s, 0..1].
    outage : tuple of float
        Uplink outage duration [s, >= 0; 0 = no outage].
    """

    loss: tuple[float, ...]
    burst: tuple[float, ...]
    latency: tuple[float, ...]
    outage: tuple[float, ...]

    def __post_init__(self) -> None:
        for name, low, high, what in (
            ("loss", 0.0, 0.5, "a loss rate is in [0, 0.5]"),
            ("burst", 1.0, 1e6, "a mean burst length is >= 1 frame"),
            ("latency", 0.0, 1.0, "a one-way latency is in [0, 1] s"),
            ("outage", 0.0, 1e6, "an outage duration is >= 0 s"),
        ):
            object.__setattr__(self, name, _axis(name, getattr(self, name), low, high, what))

    def cells(self) -> list[Cell]:
        """Every cell, values in :data:`AXES` order, the last axis fastest."""
        return list(self.iter_cells())

    def iter_cells(self) -> Iterator[Cell]:
        """The cells of :meth:`cells`, one at a time."""
        return itertools.product(self.loss, self.burst, self.latency, self.outage)

    @property
    def n_cells(self) -> int:
        return math.prod(len(getattr(self, a)) for a in AXES)

    def __contains__(self, cell: object) -> bool:
        return (
            isinstance(cell, tuple)
            and len(cell) == len(AXES)
            and all(v in getattr(self, a) for a, v in zip(AXES, cell, strict=True))
        )

    def varying(self) -> tuple[str, ...]:
        """Names of the axes with more than one value, in :data:`AXES` order."""
        return tuple(a for a in AXES if len(getattr(self, a)) > 1)


@dataclass(frozen=True)
class SweepConfig:
    """Everything that determines a sweep's results (the ``sweep.json`` manifest).

    Build it with :func:`build_config`, which fills axes left open from the scenario.

    Attributes
    ----------
    scenario : str
        Built-in scenario name or a scenario ``.toml`` path.
    grid : SweepGrid
        The grid.
    seeds : int
        Runs per cell (replicates), >= 1.
    base_seed : int
        The one seed every run's seed is derived from, >= 0.
    outage_at_s : float
        Start of the uplink outage [s, simulation time].
    overrides : tuple of (str, value)
        Extra dotted scenario overrides (``duration_s`` among them, if given).
    compensate_latency : bool
        True: the controller's assumed command latency
        (``controller.timing.command_latency``) follows each cell's ``latency``.
        False (default): it keeps the scenario's assumption (20 ms), so a latency
        axis measures robustness to latency the controller does not know about.
    outage_link : str
        What an outage cuts (:data:`OUTAGE_LINKS`): ``"uplink"`` (the commands,
        default), ``"mocap"`` (the motion-capture feed), ``"radio"`` (both radio
        directions) or ``"all"``.
    """

    scenario: str
    grid: SweepGrid
    seeds: int
    base_seed: int
    outage_at_s: float
    overrides: tuple[tuple[str, Any], ...] = ()
    compensate_latency: bool = False
    outage_link: str = "uplink"
    _base: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        from flypend.harness.scenario import load_scenario

        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise SweepError(f"--seeds must be an integer >= 1, got {self.seeds!r}")
        if self.seeds > MAX_SEEDS:
            raise SweepError(f"--seeds must be at most {MAX_SEEDS:,}, got {self.seeds:,}")
        if self.n_runs > MAX_RUNS:
            raise SweepError(
                f"{self.grid.n_cells:,} cells x {self.seeds:,} seeds = {self.n_runs:,} runs; a "
                f"sweep does at most {MAX_RUNS:,}: split it or give fewer seeds"
            )
        if (
            isinstance(self.base_seed, bool)
            or not isinstance(self.base_seed, int)
            or self.base_seed < 0
        ):
            raise SweepError(f"--seed must be an integer >= 0, got {self.base_seed!r}")
        if not isinstance(self.compensate_latency, bool):
            raise SweepError(
                f"compensate_latency must be True or False, got {self.compensate_latency!r}"
            )
        if self.outage_link not in OUTAGE_LINKS:
            raise SweepError(
                f"--outage-link must be one of {', '.join(OUTAGE_LINKS)}, got {self.outage_link!r}"
            )
        for key, _ in self.overrides:
            if (
                key in _SWEPT_KEYS
                or key in OUTAGE_LINKS[self.outage_link]
                or (self.compensate_latency and key == _COMPENSATED_KEY)
            ):
                raise SweepError(
                    f"override {key} is set by the sweep itself; use --loss, --burst, "
                    "--latency, --outage or --seed"
                )
        base = load_scenario(self.scenario, self.overrides)
        object.__setattr__(self, "_base", base)
        duration = base.duration_s
        if self.grid.outage != (0.0,):
            start = self.outage_at_s
            if not math.isfinite(start):
                raise SweepError(f"--outage-at must be a finite time, got {start!r}")
            earliest = base.hand.place_at_s + ENGAGE_MARGIN_S
            if start < earliest:
                raise SweepError(
                    f"the outage starts at {start:g} s, before balancing has engaged (the "
                    f"pendulum is placed at {base.hand.place_at_s:g} s); it must start at "
                    f">= {earliest:g} s: lengthen --duration or set --outage-at"
                )
            end = start + max(self.grid.outage)
            if end > duration:
                raise SweepError(
                    f"an outage of {max(self.grid.outage):g} s from {start:g} s ends after "
                    f"the run ({duration:g} s); shorten --outage or lengthen --duration"
                )
        for pick in (min, max):
            cell = tuple(pick(getattr(self.grid, a)) for a in AXES)
            self.scenario_for(cell, 0)  # the scenario validates the radio values

    @property
    def base(self):
        """The base scenario (overrides applied, grid not) [flypend.harness.scenario.Scenario]."""
        return self._base

    @property
    def duration_s(self) -> float:
        return self._base.duration_s

    @property
    def n_runs(self) -> int:
        return self.grid.n_cells * self.seeds

    def cell_overrides(self, cell: Cell) -> list[tuple[str, Any]]:
        """Scenario overrides of one cell (both radio directions; the outage on the
        links of :attr:`outage_link`)."""
        loss, burst, latency, outage = cell
        out: list[tuple[str, Any]] = []
        for d in ("uplink", "downlink"):
            out += [(f"{d}.loss_rate", loss), (f"{d}.burst_length", burst)]
            out.append((f"{d}.latency_s", latency))
        window = ((self.outage_at_s, self.outage_at_s + outage),) if outage > 0 else ()
        out += [(key, window) for key in OUTAGE_LINKS[self.outage_link]]
        if self.compensate_latency:
            out.append((_COMPENSATED_KEY, latency))
        return out

    def scenario_for(self, cell: Cell, replicate: int):
        """The scenario of one run (validated), with its derived seed."""
        from flypend.harness.scenario import load_scenario

        seed = run_seed(self.base_seed, cell, replicate)
        try:
            return load_scenario(
                self.scenario, [*self.overrides, *self.cell_overrides(cell), ("seed", seed)]
            )
        except ValueError as exc:
            raise SweepError(f"cell {_cell_text(cell)}: {exc}") from None

    def manifest(self) -> dict[str, Any]:
        """Plain-data description; two sweeps with equal manifests give equal tables."""
        data = {
            "format": _MANIFEST_FORMAT,
            "scenario": self.scenario,
            "grid": {a: list(getattr(self.grid, a)) for a in AXES},
            "seeds": self.seeds,
            "base_seed": self.base_seed,
            "outage_at_s": self.outage_at_s,
            "compensate_latency": self.compensate_latency,
            **({} if self.outage_link == "uplink" else {"outage_link": self.outage_link}),
            "overrides": [[k, v] for k, v in self.overrides],
            "columns": list(RUN_COLUMNS),
            "scenario_config": self._base.to_dict() | {"seed": None},
        }
        return json.loads(json_text(data, default=str))


def build_config(
    scenario: str = "circle",
    *,
    loss: Sequence[float] | None = DEFAULT_LOSS,
    burst: Sequence[float] | None = None,
    latency: Sequence[float] | None = None,
    outage: Sequence[float] | None = None,
    seeds: int = 20,
    base_seed: int = 0,
    duration_s: float | None = None,
    outage_at_s: float | None = None,
    overrides: Sequence[tuple[str, Any]] = (),
    compensate_latency: bool = False,
    outage_link: str = "uplink",
) -> SweepConfig:
    """Make a :class:`SweepConfig`; an axis given as None takes the scenario's value.

    Parameters
    ----------
    scenario : str
        ``"hover"``, ``"circle"`` or a scenario ``.toml`` path.
    loss, burst, latency, outage : sequence of float or None
        Axis values (see :class:`SweepGrid`); None fixes the axis at the base
        scenario's uplink value (outage: 0, none).
    seeds : int
        Runs per cell.
    base_seed : int
        Base of every run's seed.
    duration_s : float, optional
        Simulated time per run [s]; default the scenario's.
    outage_at_s : float, optional
        Start of the outage [s]; default half the duration.
    overrides : sequence of (str, value)
        Extra dotted scenario overrides (``--set``).
    compensate_latency : bool
        Let the controller's assumed command latency follow the cell's latency
        (see :class:`SweepConfig`).
    outage_link : str
        What an outage cuts (see :class:`SweepConfig`).
    """
    from flypend.harness.scenario import load_scenario

    ov = list(overrides)
    if duration_s is not None:
        if isinstance(duration_s, bool) or not (
            isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0
        ):
            raise SweepError(f"--duration must be > 0 s, got {duration_s!r}")
        ov.append(("duration_s", float(duration_s)))
    for key, _ in ov:
        if key in _SWEPT_KEYS or key in OUTAGE_LINKS.get(outage_link, ()):
            raise SweepError(
                f"override {key} is set by the sweep itself; use --loss, --burst, "
                "--latency, --outage or --seed"
            )
    base = load_scenario(scenario, ov)
    grid = SweepGrid(
        loss=(base.uplink.loss_rate,) if loss is None else tuple(loss),
        burst=(base.uplink.burst_length,) if burst is None else tuple(burst),
        latency=(base.uplink.latency_s,) if latency is None else tuple(latency),
        outage=(0.0,) if outage is None else tuple(outage),
    )
    start = base.duration_s / 2 if outage_at_s is None else float(outage_at_s)
    return SweepConfig(
        str(scenario), grid, seeds, base_seed, start, tuple(ov), compensate_latency, outage_link
    )


def check_can_engage(config: SweepConfig) -> None:
    """Raise :class:`SweepError` if every run of ``config`` ends before balancing can
    engage (a sweep of such runs can only report 0 % success)."""
    base = config.base
    if base.duration_s <= base.earliest_engage_s:
        raise SweepError(
            f"every run ends at {base.duration_s:g} s, before balancing can engage (the "
            f"pendulum is placed at {base.hand.place_at_s:g} s, and the controller engages "
            f"{base.controller.modes.engage_hold_time:g} s later at the earliest): "
            f"lengthen --duration beyond {base.earliest_engage_s:g} s"
        )


def _cell_text(cell: Cell) -> str:
    return ", ".join(f"{a}={v:g}" for a, v in zip(AXES, cell, strict=True))


def run_seed(base_seed: int, cell: Sequence[float], replicate: int) -> int:
    """Seed of one run, from the base seed, the cell's values and the replicate index.

    The cell enters through the SHA-256 of its values' IEEE-754 bytes, so the seed
    depends on what the cell is, not on where it sits in a grid.

    Returns
    -------
    int
        A seed in [0, 2**63).
    """
    digest = hashlib.sha256(struct.pack(f"<{len(cell)}d", *map(float, cell))).digest()
    words = struct.unpack("<4I", digest[:16])
    ss = np.random.SeedSequence([int(base_seed), *words, int(replicate)])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


# --- the runs -----------------------------------------------------------------------------


def _run_one(scenario, runner=None) -> dict[str, Any]:
    """Run one scenario; return its summary flattened to ``runs.csv`` fields."""
    runner = runner if runner is not None else worker_runner()
    s = runner.run(scenario, None, progress=False, figures=False).summary
    out = {k: s[k] for k in ("balanced", "engaged_at_s", "dropped_at_s", "failsafe")}
    out |= {k: s[k] for k in ERROR_FIGURES}
    out["sim_time_s"] = s["sim_time_s"]
    for ch in LINK_CHANNELS:
        rec = s["link"][ch]
        out |= {f"{ch}_{f}": rec[f] for f in LINK_FIELDS}
    out["wall_time_s"] = s["wall_time_s"]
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


def _pool_run(scenario) -> dict[str, Any]:
    """:func:`_run_one` in a pool worker."""
    _kill_hook(scenario)
    return _run_one(scenario)


def _dask_executor(address: str, workers: int):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SweepError("--dask needs dask.distributed: pip install 'flypend[dask]'") from None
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
            raise SweepError(f"--dask {address}: cannot reach the scheduler ({exc})") from None
    # worker threads now, or --workers for a cluster that is still scaling up
    slots = max(workers, sum(client.nthreads().values()))

    def close() -> None:
        client.close()
        if cluster is not None:
            cluster.close()

    return client.get_executor(pure=False), slots, close


def _run_failed(cell: Cell, rep: int, exc: BaseException) -> Exception:
    """The error to raise for a run that failed: a :class:`SweepError` (one line at the
    CLI) when the run's set-up was bad (e.g. a plant value the FMU refuses, a run too
    long to preallocate), a RuntimeError otherwise. Either names the run."""
    what = f"run {_cell_text(cell)}, replicate {rep} failed: {exc}"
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
    if dask is None and workers == 1:
        from flypend.harness.cosim.master import Runner

        runner = Runner()
        try:
            for cell, rep in todo:
                try:
                    result = _run_one(config.scenario_for(cell, rep), runner)
                except (ValueError, MemoryError) as exc:
                    raise _run_failed(cell, rep, exc) from exc
                yield cell, rep, result
        finally:
            runner.close()
        return
    if dask is not None:
        executor, slots, close = _dask_executor(dask, workers)
    else:
        executor = process_pool(workers)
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
        pending[executor.submit(_pool_run, config.scenario_for(*run))] = run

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
                        f"run {_cell_text(run[0])}, replicate {run[1]} failed: its worker "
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
            executor = process_pool(workers)
    finally:
        for fut in pending:
            fut.cancel()
        if dask is None:
            executor.shutdown(wait=True, cancel_futures=True)
        else:
            close()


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
        Worker processes (default ``os.cpu_count()``); 1 runs in this process. With
        ``dask="local"``: the LocalCluster's worker count.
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
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"--workers must be an integer >= 1, got {workers!r}")
    if dask is not None and not (dask == "local" or "://" in dask):
        raise SweepError(
            f"--dask takes 'local' or a scheduler address like tcp://host:8786, got {dask!r}"
        )
    wall0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lock = DirLock(out_dir)
    try:
        check_manifest(out_dir, config.manifest())
        store = RunStore(out_dir / "runs.csv")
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
                    store.append(row)
                    ran += 1
                    if on_row is not None:
                        on_row(row)
                    if bar is not None:
                        bar.set_postfix_str(f"not balanced {store.failed}", refresh=False)
                        bar.update()
            finally:
                if bar is not None:
                    bar.close()
        finally:
            store.close()
        cells = cell_table(iter_runs(store.path), AXES, config.grid.cells())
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


# --- benchmark ----------------------------------------------------------------------------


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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flypend.harness.sweeps.sweep --bench [--runs N] [--workers N]``."""
    p = argparse.ArgumentParser(
        prog="python -m flypend.harness.sweeps.sweep", description=main.__doc__
    )
    p.add_argument("--bench", action="store_true", required=True, help="run the benchmark")
    p.add_argument("--runs", type=int, default=100, help="runs (default 100)")
    p.add_argument("--workers", type=int, default=None, help="workers (default: all cores)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated s per run")
    p.add_argument("--scenario", default="circle")
    p.add_argument("--dask", default=None, metavar="ADDRESS|local")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    b = bench_sweep(
        args.runs,
        workers=args.workers,
        scenario=args.scenario,
        duration_s=args.duration,
        dask=args.dask,
    )
    print(json_text(b, indent=2) if args.json else format_bench(b))
    return 0


if __name__ == "__main__":
    sys.exit(main())
