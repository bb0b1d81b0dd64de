"""A real-firmware sweep in CI: 2 loss values x 2 seeds with the real ArduCopter SITL on the
FMU (``flypend sweep --vehicle ardupilot``; skipped without the binary, see
tests/support/autopilots.py), each run a whole flight in a network namespace of its own.

The flight is as short as a meaningful one allows: take-off, the hand places the
pendulum after a steady hover, balancing engages, 1.5 s later the R = 0.1 m circle
starts and runs for 4 s (``duration_s = 6``, as the co-simulation's circle counts its
time). Every run must be flown and balance to the end; the loss counters of the link
the loss acts on must show the loss (binomial 99 % interval); the cells carry their
Wilson intervals; a rerun resumes all four runs and flies none. One PX4 run (skipped
without PX4) keeps its folder, to show which MAVLink links PX4 started.
"""

from __future__ import annotations

import math

import pytest
from autopilots import arducopter, copter_parm

from flypend.harness.sweeps import firmware as fwm
from flypend.harness.sweeps.config import build_config
from flypend.harness.sweeps.stats import wilson_interval
from flypend.harness.sweeps.store import FIRMWARE_RUN_COLUMNS, read_runs
from flypend.harness.sweeps.sweep import run_sweep

LOSS = (0.0, 0.05)


def _binomial_99(k: int, n: int, p: float) -> bool:
    """``k`` of ``n`` within the two-sided 99 % normal interval of Binomial(n, p)."""
    half = 2.5758 * math.sqrt(n * p * (1 - p))
    return abs(k - n * p) <= half + 1


def test_an_arducopter_sweep_of_2_losses_by_2_seeds(tmp_path):
    binary = arducopter()
    copter_parm(binary)
    fw = fwm.find_firmware("ardupilot", binary)
    cfg = build_config("circle", loss=LOSS, seeds=2, duration_s=6.0, base_seed=3, firmware=fw)
    out = tmp_path / "sweep"
    res = run_sweep(cfg, out, workers=4, progress=False)
    rows = read_runs(out / "runs.csv", FIRMWARE_RUN_COLUMNS)
    assert res.ran == 4 and len(rows) == 4
    for r in rows:
        what = {k: r[k] for k in ("loss", "replicate", "outcome", "reason", "client_result")}
        assert r["outcome"] == "flown", what
        assert r["balanced"], what | {"max_angle": r["max_pendulum_angle_deg"]}
        assert r["client_result"] == "flight complete"
        assert r["max_pendulum_angle_deg"] < 10.0
        assert r["balanced_s"] >= 6.0 - 0.5 - 0.3  # the scenario's time after engagement
        assert r["offboard_at_s"] is not None and r["engaged_at_s"] is not None
    flight_s = cfg.flight_for(cfg.grid.cells()[0], 0).flight_s
    for r in rows:  # the loss acts on the command link the physics carries
        sent, lost = r["uplink_sent"], r["uplink_lost"]
        assert sent > 45 * flight_s  # the 50 Hz setpoints of the client's whole flight
        assert _binomial_99(lost, sent, r["loss"]), (r["loss"], lost, sent)
    lo, hi = wilson_interval(2, 2)
    for c in res.cells:
        assert (c["runs"], c["balanced"], c["not_flown"]) == (2, 2, 0)
        assert (c["success_lo"], c["success_hi"]) == pytest.approx((lo, hi))
    assert (out / "figures" / "success.png").is_file()
    again = run_sweep(cfg, out, workers=4, progress=False, figures=False)
    assert (again.resumed, again.ran) == (4, 0)


def test_a_px4_sweep_run_starts_only_the_offboard_link_and_flies(tmp_path):
    """One run of a PX4 sweep (hover, real time), its folder kept: PX4 sourced flypend's
    ``px4-rc.mavlink`` (docs/autopilots) from the run's PATH, so its log shows one MAVLink
    instance, the offboard link on UDP 14580 + instance, where the build's own file
    starts four; the flight is flown and balances through it."""
    from autopilots import px4

    from flypend.harness.scenario import load_scenario
    from flypend.harness.sweeps.launch import run_flight

    fw = fwm.find_firmware("px4", px4())
    flight = fwm.flight_for(fw, "hover", load_scenario("hover", [("duration_s", 4.0)]), [], 7)
    kept = tmp_path / "run"
    row = run_flight(flight, keep_dir=kept)
    assert row["outcome"] == "flown", {k: row.get(k) for k in ("outcome", "reason", "logs")}
    assert row["balanced"] and row["client_result"] == "flight complete", row["reason"]
    log = (kept / "px4.log").read_text(errors="replace")
    starts = [ln for ln in log.splitlines() if "[mavlink] mode:" in ln]
    slot = row["timings"]["slot"]
    assert len(starts) == 1, starts
    assert "Onboard" in starts[0] and f"udp port {14580 + slot}" in starts[0], starts[0]
    assert (kept / "px4bin" / "px4-rc.mavlink").read_text() == fw.scripts[0].read_text()
