"""``flypend bench``'s plumbing: every goal row is reported, a missing autopilot makes
its row say so, the lockstep figures come from real processes (no timing is asserted)."""

from __future__ import annotations

import json
import math
import os

import pytest

from flypend.harness.cli import bench as cli_bench
from flypend.harness.cli.main import main
from flypend.harness.live.bench import bench_lockstep
from flypend.harness.sweeps.bench import bench_autopilot

MEASURES = (
    "closed loop, real time",
    "closed loop, overhead ratio",
    "lockstep SITL, steady state",
    "lockstep SITL, start-up of both processes",
    "ArduCopter on the FMU, real time",
    "PX4 on the FMU, lockstep",
    "1000 x 20 s circle runs",
    "start-up of flypend run, CPU to the first step",
)


def test_closed_loop_bench_returns_finite_figures_and_says_which_kernels_ran():
    from flypend.controllers.observer import COMPILED
    from flypend.harness.cosim.bench import bench_closed_loop
    from flypend.link.codec import COMPILED as LINK_COMPILED

    b = bench_closed_loop("hover", duration_s=0.5, runs=1)
    for key in ("real_time_factor", "bare_fmu_real_time_factor", "overhead_ratio"):
        assert math.isfinite(b[key]) and b[key] > 0, key
    assert b["overhead_ratio"] == pytest.approx(
        b["bare_fmu_real_time_factor"] / b["real_time_factor"]
    )
    assert len(b["wall_time_s"]) == 1 and b["events_per_sim_s"] > 200  # 200 Hz mocap at least
    assert b["observer_compiled"] is COMPILED and b["link_compiled"] is LINK_COMPILED


def test_lockstep_bench_times_a_real_process_pair():
    b = bench_lockstep(duration_s=0.5, runs=1)
    assert b["lockstep"] is True and len(b["flights"]) == 1
    for key in ("real_time_factor", "startup_s", "sitl_listening_s"):
        assert math.isfinite(b[key]) and b[key] > 0, key
    f = b["flights"][0]
    # the flight's span of ground time is --duration (the lockstep grid of 20 ms)
    assert f["flight_sim_s"] == pytest.approx(0.5, abs=0.021)
    assert f["real_time_factor"] == b["real_time_factor"]
    assert f["startup_s"] > f["sitl_listening_s"]  # the client's handshake came after


def test_lockstep_bench_refuses_bad_arguments():
    with pytest.raises(ValueError, match="runs >= 1"):
        bench_lockstep(runs=0)


def test_startup_child_reports_its_cpu_to_the_first_step_and_to_its_exit(tmp_path):
    """One real start-up child (no timing asserted): the row's CPU is the child's own
    up to its first step, at most its CPU to exit, and the phases add up."""
    from flypend.harness.cosim.startup import _once

    t = _once("hover", None, str(tmp_path / "pyc"))
    assert set(t) == {
        "to_first_step_s", "process_cpu_s", "process_cpu_to_exit_s",
        "interpreter_s", "imports_s", "setup_s",
    }  # fmt: skip
    assert 0.0 < t["process_cpu_s"] <= t["process_cpu_to_exit_s"]
    assert all(t[k] >= 0.0 for k in ("interpreter_s", "imports_s", "setup_s"))
    assert t["interpreter_s"] + t["imports_s"] + t["setup_s"] == pytest.approx(t["to_first_step_s"])


@pytest.mark.parametrize("vehicle", ["ardupilot", "px4"])
def test_missing_autopilot_makes_its_row_say_so(vehicle, tmp_path):
    row = bench_autopilot(vehicle, binary=str(tmp_path / "absent"))
    assert row["vehicle"] == vehicle
    assert "real_time_factor" not in row
    assert row["skipped"]  # the binary, or the namespace, named in one line


def _fake_parts(monkeypatch, px4_row):
    """Every measuring function replaced by a canned row (the plumbing only)."""
    from flypend.fmu import bench as fmu_bench
    from flypend.harness.cosim import bench as cosim_bench
    from flypend.harness.cosim import startup
    from flypend.harness.live import bench as live_bench
    from flypend.harness.sweeps import bench as sweeps_bench
    from flypend.link import bench as link_bench

    closed = {
        "scenario": "circle", "duration_s": 20.0, "real_time_factor": 80.0,
        "bare_fmu_real_time_factor": 1200.0, "overhead_ratio": 15.0, "events_per_sim_s": 255.0,
        "uplink_loss_rate": 0.001, "closed_loop_latency_s": 0.03, "observer_compiled": True,
    }  # fmt: skip
    seen = {}

    def autopilot(vehicle, **kw):
        seen[vehicle] = kw
        if vehicle == "px4":
            return px4_row
        return {"vehicle": vehicle, "real_time_factor": 25.0, "balanced": True}

    def sweep(n, **kw):
        seen["sweep"] = n
        return {"projected_1000_runs_s": 90.0}

    monkeypatch.setattr(cosim_bench, "bench_closed_loop", lambda *a, **k: dict(closed))
    monkeypatch.setattr(fmu_bench, "run", lambda: {"step_us": 1.0})
    monkeypatch.setattr(link_bench, "run", lambda: {"pack_command_us": 1.0})
    monkeypatch.setattr(startup, "bench_startup", lambda *a, **k: {"warm": {"process_cpu_s": 0.25}})
    monkeypatch.setattr(
        live_bench, "bench_lockstep", lambda: {"real_time_factor": 30.0, "startup_s": 2.0}
    )
    monkeypatch.setattr(sweeps_bench, "bench_autopilot", autopilot)
    monkeypatch.setattr(sweeps_bench, "bench_sweep", sweep)
    return seen


def test_all_reports_every_goal_row(monkeypatch, capsys):
    seen = _fake_parts(monkeypatch, {"vehicle": "px4", "skipped": "no PX4 SITL: set FLYPEND_PX4"})
    assert main(["bench", "--target", "all", "--json", "--speedup", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    goals = {g["measure"]: g for g in out["goals"]}
    assert tuple(goals) == MEASURES
    assert goals["closed loop, real time"] == {
        "measure": "closed loop, real time", "value": 80.0, "unit": "x", "goal": ">= 200x",
        "met": False,
    }  # fmt: skip
    assert goals["closed loop, overhead ratio"]["met"] is False
    assert goals["lockstep SITL, steady state"]["value"] == 30.0
    assert goals["lockstep SITL, start-up of both processes"]["met"] is False
    assert goals["ArduCopter on the FMU, real time"]["met"] is True
    assert goals["ArduCopter on the FMU, real time"]["balanced"] is True
    px4 = goals["PX4 on the FMU, lockstep"]
    assert px4["value"] is None and px4["met"] is None and "FLYPEND_PX4" in px4["note"]
    assert goals["1000 x 20 s circle runs"]["value"] == 90.0
    assert goals["start-up of flypend run, CPU to the first step"]["met"] is True
    assert seen["ardupilot"]["speedup"] == 4.0 and seen["sweep"] == cli_bench._ALL_SWEEP_RUNS


def test_an_autopilot_that_drops_the_pendulum_misses_its_goal(monkeypatch, capsys):
    _fake_parts(monkeypatch, {"vehicle": "px4", "real_time_factor": 50.0, "balanced": False})
    assert main(["bench", "--target", "all"]) == 0
    text = capsys.readouterr().out
    assert "goal: PX4 on the FMU, lockstep: 50x (goal >= 10x): not met" in text
    assert "goal: ArduCopter on the FMU, real time: 25x (goal >= 20x): met" in text
    assert "PX4 SITL" not in text


def test_speedup_without_an_autopilot_target_is_refused(capsys):
    assert main(["bench", "--target", "closed-loop", "--speedup", "4"]) == 2
    assert "--speedup is for" in capsys.readouterr().err


def test_cpu_per_simulated_second_of_each_program_from_flown_runs():
    from flypend.harness.sweeps.bench import _cpu_per_sim_s

    flown = {"outcome": "flown", "sim_time_s": 10.0}
    rows = [
        flown | {"timings": {"cpu_s": {"physics": 2.0, "arducopter": 1.0, "control": 0.5}}},
        flown | {"timings": {"cpu_s": {"physics": 4.0, "arducopter": 3.0, "control": None}}},
        {"outcome": "timeout", "sim_time_s": 1.0, "timings": {"cpu_s": {"physics": 9.0}}},
    ]
    got = _cpu_per_sim_s(rows)
    assert got == {"physics": 300.0, "autopilot": 200.0, "control": 50.0}
    assert all(math.isnan(v) for v in _cpu_per_sim_s([]).values())


def test_autopilot_bench_flies_with_bytecode_after_an_untimed_flight(monkeypatch):
    """Its programs find their modules' bytecode as in an installed flypend: a first,
    untimed flight writes it into a private folder, and the environment is this
    process's own again afterwards."""
    from flypend.harness.sweeps import bench as sweeps_bench
    from flypend.harness.sweeps import launch

    monkeypatch.setattr(launch, "unshare_prefix", lambda: ["unshare"])
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    before = dict(os.environ)
    flights = []

    def sweep(n, **kw):
        env = os.environ
        flights.append((kw["duration_s"], env.get("PYTHONPYCACHEPREFIX"), env.copy()))
        return {
            "flown": 1, "balanced": 1, "speedup": kw["speedup"], "real_time_factor_mean": 9.0,
            "max_angle_median_deg": 4.0, "run_wall_mean_s": 5.0, "cpu_ms_per_sim_s": {},
            "load_before": 0.1, "load_after": 0.2, "not_flown": [],
        }  # fmt: skip

    monkeypatch.setattr(sweeps_bench, "bench_firmware_sweep", sweep)
    row = bench_autopilot("px4", duration_s=20.0)
    assert row["real_time_factor"] == 9.0 and row["flown"]
    (warm_s, warm_dir, warm_env), (timed_s, timed_dir, timed_env) = flights
    assert (warm_s, timed_s) == (sweeps_bench.WARM_UP_S, 20.0)
    assert warm_dir and warm_dir == timed_dir  # the timed flight reads what the first wrote
    assert "PYTHONDONTWRITEBYTECODE" not in warm_env and "PYTHONDONTWRITEBYTECODE" not in timed_env
    assert dict(os.environ) == before
