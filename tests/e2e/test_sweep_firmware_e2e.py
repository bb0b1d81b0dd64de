"""A real-firmware sweep in CI: 2 loss values x 2 seeds with the real ArduCopter SITL on the
FMU (``flypend sweep --vehicle ardupilot``; skipped without the binary, see
tests/support/autopilots.py), each run a whole flight in a network namespace of its own.

The flight is as short as a meaningful one allows: take-off, the hand places the
pendulum after a steady hover, balancing engages, 1.5 s later the R = 0.1 m circle
starts and runs for 4 s (``duration_s = 6``, as the co-simulation's circle counts its
time). Every run must be flown and balance to the end; the loss counters of the link
the loss acts on must show the loss (binomial 99 % interval); the cells carry their
Wilson intervals; a rerun resumes all four runs and flies none.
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
