"""Sweeps against faults: a worker process killed mid-run, a damaged sweep directory,
absurd sizes and runs too short to balance. Clear errors, no traceback, no lost run."""

from __future__ import annotations

import concurrent.futures as cf
import types
from concurrent.futures.process import BrokenProcessPool

import pytest

from flypend.harness.cli.main import main
from flypend.harness.sweeps import sweep
from flypend.harness.sweeps.config import MAX_SEEDS, build_config, check_can_engage, run_seed
from flypend.harness.sweeps.store import RUN_COLUMNS, SweepError, read_runs
from flypend.harness.sweeps.sweep import KILL_HOOK_ENV, run_sweep

# one cell, 4 replicates of a 1 s circle (the pendulum is placed at 0 s, engaged at 0.5 s)
OPTIONS = {"loss": (0.001,), "seeds": 4, "base_seed": 3, "duration_s": 1.0}


def _config():
    return build_config("circle", **OPTIONS)


def _comparable(rows):
    return sorted(tuple(r[c] for c in RUN_COLUMNS if c != "wall_time_s") for r in rows)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    run_sweep(_config(), out, workers=1, progress=False, figures=False)
    return read_runs(out / "runs.csv")


def test_a_worker_killed_mid_run_is_replaced_and_its_run_redone(
    reference, tmp_path, monkeypatch, capsys
):
    cfg = _config()
    cell = cfg.grid.cells()[0]
    marker = tmp_path / "killed-once"
    monkeypatch.setenv(KILL_HOOK_ENV, f"{run_seed(cfg.base_seed, cell, 2)}:{marker}")
    out = tmp_path / "sweep"
    res = run_sweep(cfg, out, workers=2, progress=False, figures=False)
    assert marker.exists(), "the hook did not kill a worker"
    assert "sweep: a worker process died (killed, or crashed); redoing" in capsys.readouterr().err
    assert (res.resumed, res.ran) == (0, 4)
    rows = read_runs(out / "runs.csv")
    assert _comparable(rows) == _comparable(reference)


def test_a_run_that_always_kills_its_worker_is_a_clear_error(tmp_path, monkeypatch):
    cfg = _config()
    cell = cfg.grid.cells()[0]
    seed = run_seed(cfg.base_seed, cell, 1)
    monkeypatch.setenv(KILL_HOOK_ENV, str(seed))
    with pytest.raises(SweepError, match=r"replicate 1 failed: its worker process died 2 times"):
        run_sweep(cfg, tmp_path, workers=2, progress=False, figures=False)
    rows = read_runs(tmp_path / "runs.csv")
    assert seed not in {r["seed"] for r in rows}


def test_a_manifest_that_is_not_an_object_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text("[1, 2]")
    with pytest.raises(SweepError, match=r"sweep.json is not a sweep manifest; use another"):
        run_sweep(_config(), tmp_path, workers=1, progress=False)
    (tmp_path / "sweep.json").write_text('{"grid": [1]}')
    with pytest.raises(SweepError, match=r"sweep.json is not a sweep manifest"):
        run_sweep(_config(), tmp_path, workers=1, progress=False)
    (tmp_path / "sweep.json").write_bytes(b"\xff{}")
    with pytest.raises(SweepError, match=r"sweep.json is unreadable"):
        run_sweep(_config(), tmp_path, workers=1, progress=False)
    (tmp_path / "sweep.json").write_text("[1, 2]")
    args = ["sweep", "--scenario", "circle", "--loss", "0.001", "--seeds", "4", "--seed", "3"]
    assert main([*args, "--duration", "1", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"flypend sweep: error: {tmp_path / 'sweep.json'} is not a sweep manifest; "
                   "use another --out"]  # fmt: skip


def test_a_damaged_runs_csv_names_the_file(tmp_path):
    run_sweep(_config(), tmp_path, workers=1, progress=False, figures=False)
    runs = tmp_path / "runs.csv"
    lines = runs.read_bytes().splitlines(keepends=True)
    runs.write_bytes(lines[0] + b"\xff\xfe" + b"".join(lines[1:]))
    with pytest.raises(SweepError, match=rf"{runs} is not UTF-8 text"):
        read_runs(runs)
    with pytest.raises(SweepError, match=rf"{runs} is not UTF-8 text"):
        run_sweep(_config(), tmp_path, workers=1, progress=False)
    runs.write_bytes(lines[0] + b"0.1,\x00\n")
    with pytest.raises(SweepError, match=rf"{runs}:2: "):
        read_runs(runs)


def test_runs_outside_the_grid_are_still_found(tmp_path):
    run_sweep(_config(), tmp_path, workers=1, progress=False, figures=False)
    fewer = build_config("circle", **(OPTIONS | {"seeds": 2}))
    with pytest.raises(SweepError, match="other options"):
        run_sweep(fewer, tmp_path, workers=1, progress=False)
    (tmp_path / "sweep.json").unlink()
    run_sweep(fewer, tmp_path / "b", workers=1, progress=False, figures=False)
    (tmp_path / "b" / "runs.csv").write_text((tmp_path / "runs.csv").read_text())
    with pytest.raises(
        SweepError,
        match=r"runs outside the grid, e.g. \(0.001, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0, 2\)",
    ):
        run_sweep(fewer, tmp_path / "b", workers=1, progress=False)


def test_an_absurd_seed_count_is_refused_at_once(capsys):
    with pytest.raises(SweepError, match=rf"`seeds` must be at most {MAX_SEEDS:,}"):
        build_config("circle", seeds=100_000_000_000)
    with pytest.raises(SweepError, match=r"= 1,200,000 runs; a sweep does at most 1,000,000"):
        build_config("circle", loss=tuple(i / 100 for i in range(12)), seeds=MAX_SEEDS)
    assert main(["sweep", "--seeds", "100000000000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["flypend sweep: error: --seeds must be at most 100,000, got 100,000,000,000"]


def test_the_plan_is_made_lazily():
    cfg = build_config("circle", loss=(0.0, 0.001), seeds=MAX_SEEDS)
    air = (0.0, 0.0, 0.0)  # wind, turbulence, push
    plan = sweep._plan(cfg, {(0.0, 1.0, 0.02, 0.0, *air, 0)})
    assert isinstance(plan, types.GeneratorType)
    assert [next(plan) for _ in range(3)] == [
        ((0.001, 1.0, 0.02, 0.0, *air), 0),
        ((0.0, 1.0, 0.02, 0.0, *air), 1),
        ((0.001, 1.0, 0.02, 0.0, *air), 1),
    ]


def test_a_sweep_whose_runs_end_before_balancing_can_engage_is_refused(capsys):
    with pytest.raises(SweepError, match=r"every run ends at 4 s, before balancing can engage"):
        check_can_engage(build_config("hover", duration_s=4.0))
    with pytest.raises(SweepError, match=r"lengthen `duration_s` beyond 4.75 s"):
        check_can_engage(build_config("hover", duration_s=4.75))
    check_can_engage(build_config("hover", duration_s=6.0))
    assert main(["sweep", "--scenario", "hover", "--duration", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "before balancing can engage" in err[0]
    assert "lengthen --duration beyond 4.75 s" in err[0]  # the CLI names its own option


class _Pool:
    """A stand-in process pool: runs are done at submit; the ``refuse``-th submit of
    the pool raises BrokenProcessPool (as a pool whose worker just died does)."""

    made: list[_Pool] = []

    def __init__(self, refuse: int | None) -> None:
        self.refuse, self.submits = refuse, 0
        _Pool.made.append(self)

    def submit(self, fn, scenario):
        self.submits += 1
        if self.submits == self.refuse:
            raise BrokenProcessPool("a child process terminated abruptly")
        fut = cf.Future()
        fut.set_result({"seed": scenario.seed})
        return fut

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def test_a_pool_that_breaks_between_runs_is_rebuilt_and_no_run_lost(monkeypatch, capsys):
    cfg = _config()
    refusals = iter([3])  # the first pool refuses its third run; the next ones none
    _Pool.made.clear()
    monkeypatch.setattr(sweep, "process_pool", lambda workers: _Pool(next(refusals, None)))
    done = [(cell, rep) for cell, rep, _ in sweep._execute(cfg, sweep._plan(cfg, set()), 2, None)]
    assert sorted(done, key=lambda r: r[1]) == [(cfg.grid.cells()[0], r) for r in range(4)]
    assert len(_Pool.made) == 2
    assert "starting a new pool" in capsys.readouterr().err


def test_a_pool_that_keeps_breaking_with_nothing_in_flight_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(sweep, "process_pool", lambda workers: _Pool(1))
    cfg = _config()
    with pytest.raises(SweepError, match="worker processes keep dying before they run anything"):
        list(sweep._execute(cfg, sweep._plan(cfg, set()), 2, None))
