"""Sweeps that run: determinism over worker counts and Dask, resume after a kill, physics."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flypend.harness.sweeps.config import build_config, run_seed
from flypend.harness.sweeps.stats import wilson_interval
from flypend.harness.sweeps.store import AXES, RUN_COLUMNS, SweepError, read_runs
from flypend.harness.sweeps.sweep import run_sweep

# 2 x 2 cells x 3 seeds of a 4 s circle (the circle starts at 2 s): 12 short runs
OPTIONS = {
    "loss": (0.001, 0.2),
    "burst": (1.0, 10.0),
    "seeds": 3,
    "base_seed": 11,
    "duration_s": 4.0,
}


def _config():
    return build_config("circle", **OPTIONS)


def _comparable(rows):
    """Rows without the wall time, sorted by cell and replicate."""
    out = [tuple(r[c] for c in RUN_COLUMNS if c != "wall_time_s") for r in rows]
    n = len(AXES) + 1  # the cell's axes, then the replicate
    return sorted(out, key=lambda t: tuple(-1.0 if v is None else v for v in t[:n]))


def _group_alive(pgid: int) -> bool:
    """Any live (non-zombie) process in process group ``pgid`` (Linux /proc)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            return True
    return False


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run in-process (workers=1), uninterrupted."""
    out = tmp_path_factory.mktemp("ref")
    res = run_sweep(_config(), out, workers=1, progress=False)
    return out, res


def test_reference_sweep_writes_its_files(reference):
    out, res = reference
    cfg = _config()
    assert (res.total, res.ran, res.resumed) == (12, 12, 0)
    rows = read_runs(out / "runs.csv")
    assert len(rows) == 12
    assert {(r["loss"], r["burst"], r["replicate"]) for r in rows} == {
        (loss, burst, rep) for loss in (0.001, 0.2) for burst in (1.0, 10.0) for rep in range(3)
    }
    for r in rows:
        cell = tuple(r[a] for a in AXES)
        assert r["seed"] == run_seed(11, cell, r["replicate"])
        assert r["latency"] == 0.02 and r["outage"] == 0.0
        assert r["sim_time_s"] == pytest.approx(4.0) or not r["balanced"]
        assert r["uplink_sent"] > 0 and r["mocap_sent"] > 0
    with (out / "cells.csv").open() as fh:
        cells = list(csv.DictReader(fh))
    assert len(cells) == len(cfg.grid.cells())
    for c in cells:
        mine = [r for r in rows if all(r[a] == float(c[a]) for a in AXES)]
        k = sum(r["balanced"] for r in mine)
        assert int(c["runs"]) == len(mine) == 3
        assert float(c["success_rate"]) == pytest.approx(k / 3)
        lo, hi = wilson_interval(k, 3)
        assert (float(c["success_lo"]), float(c["success_hi"])) == pytest.approx((lo, hi))
    from pngcheck import assert_drawn, distinct_colours

    assert_drawn(out / "figures" / "success.png", line_colours=("C0", "C1"))  # two bursts
    heat = assert_drawn(out / "figures" / "heatmap.png", line_colours=(), min_ink=0.1)
    assert distinct_colours(heat) > 20  # loss and burst vary: a colour map, not one fill
    assert (out / "sweep.json").exists()


def test_rerun_of_a_finished_sweep_runs_nothing(reference):
    out, res = reference
    again = run_sweep(_config(), out, workers=1, progress=False, figures=False)
    assert (again.ran, again.resumed) == (0, 12)
    assert repr(again.cells) == repr(res.cells)  # repr: NaN == NaN


def test_resume_with_other_options_is_refused(reference):
    out, _ = reference
    other = build_config("circle", **(OPTIONS | {"seeds": 4}))
    with pytest.raises(SweepError, match=r"other options \(seeds 3 -> 4\)"):
        run_sweep(other, out, workers=1, progress=False)
    other = build_config("circle", **(OPTIONS | {"loss": (0.001, 0.3)}))
    with pytest.raises(SweepError, match=r"`loss` \[0.001, 0.2\] -> \[0.001, 0.3\]"):
        run_sweep(other, out, workers=1, progress=False)


def test_two_workers_give_the_same_runs(reference, tmp_path):
    out, _ = reference
    res = run_sweep(_config(), tmp_path, workers=2, progress=False, figures=False)
    assert res.ran == 12
    assert _comparable(read_runs(tmp_path / "runs.csv")) == _comparable(read_runs(out / "runs.csv"))


@pytest.mark.parametrize("where", ["local", "address"])
def test_dask_gives_the_same_runs(reference, tmp_path, where):
    distributed = pytest.importorskip("distributed")
    out, _ = reference
    if where == "local":  # run_sweep makes its own loopback LocalCluster
        res = run_sweep(_config(), tmp_path, workers=2, dask="local", progress=False)
    else:  # an existing cluster, reached by its scheduler address
        with distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            host="127.0.0.1",
        ) as cluster:
            res = run_sweep(
                _config(), tmp_path, dask=cluster.scheduler_address, progress=False, figures=False
            )
    assert res.ran == 12
    assert _comparable(read_runs(tmp_path / "runs.csv")) == _comparable(read_runs(out / "runs.csv"))


@pytest.mark.parametrize("workers", [1, 2])
def test_a_run_the_fmu_refuses_is_a_clear_error_naming_the_run(tmp_path, workers):
    # in its range, so only the FMU's relation pendulum_length >= L refuses it
    cfg = build_config("hover", loss=(0.0,), seeds=1, duration_s=1.0, overrides=[("plant.L", 2.0)])
    with pytest.raises(SweepError, match=r"run loss=0.*replicate 0 failed: .*must be >= L"):
        run_sweep(cfg, tmp_path, workers=workers, progress=False, figures=False)


def test_dask_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails
    with pytest.raises(SweepError, match=r"pip install 'flypend\[dask\]'"):
        run_sweep(_config(), tmp_path, workers=2, dask="local", progress=False)


_KILLED_SWEEP = """
import os, signal, sys
from pathlib import Path
from flypend.harness.sweeps.config import build_config
from flypend.harness.sweeps.sweep import run_sweep
rows = 0
def on_row(row):  # kill -9 itself once the 3rd row is on disk: no clean-up at all
    global rows
    rows += 1
    if rows == 3:
        os.kill(os.getpid(), signal.SIGKILL)
run_sweep(build_config("circle", **eval(sys.argv[2])), Path(sys.argv[1]), workers=2,
          progress=False, figures=False, on_row=on_row)
"""


def test_resume_after_a_kill_loses_and_repeats_nothing(reference, tmp_path):
    ref_out, _ = reference
    runs = tmp_path / "runs.csv"
    # the sweep kills itself at a fixed point (after its 3rd row), not after a wait: the
    # same test on any machine, with runs still in flight in the two workers
    cmd = [sys.executable, "-c", _KILLED_SWEEP, str(tmp_path), repr(OPTIONS)]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        assert proc.wait() == -signal.SIGKILL, proc.stderr.read().decode()
        # its worker processes notice and exit instead of lingering as orphans
        deadline = time.monotonic() + 60  # only against a hang: workers poll their parent
        while _group_alive(proc.pid):
            assert time.monotonic() < deadline, "worker processes outlived the killed sweep"
            time.sleep(0.1)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)  # only what this test started
        proc.wait()
        proc.stderr.close()
    before = read_runs(runs)
    assert len(before) == 3
    with runs.open("a") as fh:  # a row torn by the kill, mid-write
        fh.write("0.2,10.0,0.02,0.0,2,1234,tr")
    res = run_sweep(_config(), tmp_path, workers=2, progress=False, figures=False)
    assert (res.resumed, res.ran) == (len(before), 12 - len(before))
    after = read_runs(runs)
    keys = [(*(r[a] for a in AXES), r["replicate"]) for r in after]
    assert len(keys) == len(set(keys)) == 12
    assert after[: len(before)] == before  # finished runs kept as they were
    assert _comparable(after) == _comparable(read_runs(ref_out / "runs.csv"))
    assert (tmp_path / "cells.csv").exists()


def test_a_directory_in_use_is_refused(tmp_path):
    from flypend.harness.sweeps.store import DirLock

    lock = DirLock(tmp_path)
    try:
        with pytest.raises(SweepError, match="another sweep is writing"):
            run_sweep(_config(), tmp_path, workers=1, progress=False)
    finally:
        lock.close()


def test_torn_last_line_is_skipped_then_cut_and_bad_files_refused(tmp_path):
    from flypend.harness.sweeps.store import RunStore

    header = ",".join(RUN_COLUMNS) + "\n"
    path = tmp_path / "runs.csv"
    path.write_text(header + "0.1,1.0,0.0")
    assert read_runs(path) == []  # reading never writes
    assert path.read_text() == header + "0.1,1.0,0.0"
    RunStore(path).close()  # the writer cuts the torn line before appending
    assert path.read_text() == header
    path.write_text("a,b\n")
    with pytest.raises(SweepError, match="columns"):
        read_runs(path)
    path.write_text(header + "1,2,3\n")
    with pytest.raises(SweepError, match=r"runs.csv:2: 3 fields"):
        read_runs(path)


def test_success_is_one_at_the_papers_loss_and_an_outage_drops_the_pendulum(tmp_path):
    # 0.1 % loss, and 1.5 s with no commands from t = 3 s (engaged at ~0.5 s): the
    # vehicle holds its last command, levels after the 0.5 s failsafe timeout, and a
    # 1.15 m pendulum (time constant sqrt(L/g) ~ 0.3 s) falls well within the outage.
    cfg = build_config("circle", loss=(0.001,), outage=(0.0, 1.5), seeds=4, duration_s=6.0)
    res = run_sweep(cfg, tmp_path, workers=1, progress=False, figures=True)
    by_outage = {c["outage"]: c for c in res.cells}
    assert by_outage[0.0]["success_rate"] == 1.0
    assert by_outage[1.5]["success_rate"] == 0.0
    for r in read_runs(tmp_path / "runs.csv"):
        if r["outage"] == 1.5:
            assert 3.0 < r["dropped_at_s"] < 3.0 + 1.5 + 0.5
            # the run ends at the drop; every 50 Hz command until then was lost
            assert r["uplink_lost"] >= 0.9 * 50 * (r["dropped_at_s"] - 3.0)
        else:
            assert r["balanced"] and r["dropped_at_s"] is None


def test_long_loss_bursts_at_high_loss_drop_the_pendulum(tmp_path):
    # half the frames lost in bursts of 10 (200 ms of 50 Hz commands): longer than the
    # pendulum's time constant, so balancing fails
    cfg = build_config("circle", loss=(0.5,), burst=(10.0,), seeds=4, duration_s=6.0)
    res = run_sweep(cfg, tmp_path, workers=1, progress=False, figures=False)
    assert res.cells[0]["success_rate"] <= 0.25


def test_unmodelled_latency_drops_the_pendulum_and_compensation_restores_it(tmp_path):
    # 100 ms one-way radio latency (110 ms closed loop with the 10 ms mocap feed): the
    # controller predicts its state 20 ms ahead by default, so 80 ms go unmodelled;
    # told the true latency (--compensate-latency) its predictor covers it
    rates = {}
    for compensate in (False, True):
        cfg = build_config(
            "circle",
            loss=(0.001,),
            latency=(0.1,),
            seeds=3,
            duration_s=6.0,
            compensate_latency=compensate,
        )
        res = run_sweep(cfg, tmp_path / str(compensate), workers=1, progress=False, figures=False)
        rates[compensate] = res.cells[0]["success_rate"]
    assert rates == {False: 0.0, True: 1.0}


def test_a_motion_capture_outage_sweep_cuts_the_mocap_feed_only(tmp_path):
    # hover, 0.3 s without motion capture from t = 7 s: the controller levels on its
    # dead-reckoned estimate (NO_MOCAP) and balances on; the commands keep flowing
    cfg = build_config(
        "hover", loss=(0.0,), outage=(0.0, 0.3), outage_link="mocap", seeds=2,
        duration_s=9.0, outage_at_s=7.0,
    )  # fmt: skip
    cut = dict(cfg.cell_overrides((0.0, 1.0, 0.02, 0.3)))
    assert cut["mocap.link.outages"] == ((7.0, 7.3),) and "uplink.outages" not in cut
    assert cfg.manifest()["outage_link"] == "mocap"
    res = run_sweep(cfg, tmp_path, workers=1, progress=False, figures=False)
    assert all(c["success_rate"] == 1.0 for c in res.cells)
    for r in read_runs(tmp_path / "runs.csv"):
        assert r["uplink_lost"] == 0
        assert r["mocap_lost"] == (120 if r["outage"] == 0.3 else 0)
    with pytest.raises(SweepError, match="`outage_link`"):
        build_config("hover", outage=(0.3,), outage_link="wifi", duration_s=9.0)
    with pytest.raises(SweepError, match="set by the sweep"):
        build_config("hover", overrides=[("mocap.link.outages", [[1, 2]])], outage_link="mocap")
    # the links the sweep does not cut keep what --set gives them
    cfg = build_config("hover", overrides=[("mocap.link.outages", [[1, 2]])], duration_s=9.0)
    assert cfg.scenario_for(cfg.grid.cells()[0], 0).mocap.link.outages == ((1.0, 2.0),)


def test_the_sweep_bench_accounts_for_its_cpu_time():
    """`flypend bench --target sweep`: the pool's CPU time holds every run's own, the
    in-process sweep's CPU time holds its runs', and the overhead is the difference
    from bare runs of the same cell."""
    from flypend.harness.sweeps.bench import bench_sweep, format_bench

    pool = bench_sweep(3, workers=2, duration_s=4.0)
    alone = bench_sweep(2, workers=1, duration_s=4.0)
    for b, n in ((pool, 3), (alone, 2)):
        assert b["runs"] == n and b["balanced"] == n
        assert 0 < b["run_cpu_mean_s"] and 0 < b["bare_run_cpu_s"] and 0 < b["master_cpu_s"]
        assert b["overhead_cpu_per_run_s"] == pytest.approx(
            b["cpu_per_run_s"] - b["bare_run_cpu_s"]
        )
        assert "CPU per run" in format_bench(b)
    # the workers' CPU time includes each run's and their start-up (imports, the FMU)
    assert pool["workers_cpu_s"] > 3 * pool["run_cpu_mean_s"]
    assert pool["cpu_per_run_s"] > pool["run_cpu_mean_s"]
    assert alone["workers_cpu_s"] is None
    assert alone["cpu_per_run_s"] >= alone["run_cpu_mean_s"] - 0.01
