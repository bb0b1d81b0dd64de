"""``flypend experiment radios`` on flypend's co-simulated vehicle, made small (two
presets, 4 s circles, 2 runs per cell, in-process): its tables have a row per preset and
a column per rate and signing, the cells are the sweeps' own (Wilson intervals), the
loss figure is drawn, and a rerun resumes every sweep and flies nothing."""

from __future__ import annotations

import json
import re

import pytest

from flypend.harness.experiments import radios
from flypend.harness.sweeps.stats import wilson_interval
from flypend.harness.sweeps.store import read_runs

CELL = re.compile(r"^(\d\.\d\d) \[(\d\.\d\d), (\d\.\d\d)\] \((\d+)\)$")


@pytest.fixture
def small(monkeypatch):
    import flypend.link.presets as presets

    monkeypatch.setattr(presets, "preset_names", lambda: ["paper", "sik-64"])
    monkeypatch.setattr(radios, "DURATION_S", 4.0)
    monkeypatch.setattr(radios, "QUICK_SEEDS", {"sitl": 2, "ardupilot": 1, "px4": 1})
    monkeypatch.setattr(radios, "QUICK_LOSS_GRID", (0.0, 0.5))


def test_the_radios_experiment_on_flypends_vehicle(small, tmp_path):
    said = []
    t, tt, lt = radios.radios_experiment(
        tmp_path, vehicles=("sitl",), workers=1, quick=True, say=said.append
    )
    assert [r[0] for r in t.rows] == ["paper", "sik-64"]
    assert t.columns[2:] == [
        "flypend 50 Hz", "flypend 50 Hz signed", "flypend 25 Hz", "flypend 25 Hz signed",
    ]  # fmt: skip
    for row in t.rows:
        for text in row[2:]:
            m = CELL.match(text)
            assert m, text
            k = round(float(m[1]) * int(m[4]))
            lo, hi = wilson_interval(k, int(m[4]))
            assert (float(m[2]), float(m[3])) == pytest.approx((lo, hi), abs=0.006)
    assert "%" in t.rows[1][1] and "ms" in t.rows[1][1]  # the link budget's load and delay
    folder = tmp_path / "table" / "sitl" / "sik-64-signed-25hz"
    rows = read_runs(folder / "runs.csv")
    assert len(rows) == 2 and all(r["uplink_sent"] > 0 for r in rows)
    manifest = json.loads((folder / "sweep.json").read_text())
    assert manifest["signing"] is True
    assert manifest["scenario_config"]["controller"]["timing"]["command_rate"] == 25.0
    assert manifest["scenario_config"]["uplink"]["tdm_round_s"] > 0  # the SiK hardware
    assert [r[0] for r in lt.rows] == [0.0, 0.5] and lt.columns == ["loss", "flypend"]
    # told the radio's delay: the budget's, in the controller's assumed command latency
    assert [r[0] for r in tt.rows] == ["paper", "sik-64"] and len(tt.columns) == 5
    _, delay = radios._budget("sik-64", 25.0, True)
    told = json.loads((tmp_path / "table/sitl/sik-64-signed-25hz-told/sweep.json").read_text())
    timing = told["scenario_config"]["controller"]["timing"]
    assert timing["command_latency"] == pytest.approx(delay) and delay > 0.05
    assert tt.rows[1][4].startswith(f"{1000 * delay:.0f} ms: ")
    assert (tmp_path / "loss.png").is_file()
    again = radios.radios_experiment(
        tmp_path, vehicles=("sitl",), workers=1, quick=True, say=said.append
    )
    assert [x.rows for x in again] == [t.rows, tt.rows, lt.rows]
    assert len(read_runs(folder / "runs.csv")) == 2


def test_signing_makes_the_radios_frames_longer(small):
    """A signed SiK cell: every command is 13 bytes longer, so the budget's load rises."""
    u0, _ = radios._budget("sik-64", 50.0, False)
    u1, _ = radios._budget("sik-64", 50.0, True)
    assert u1 > u0 > 0


def test_real_firmware_cells_need_their_firmware(small, tmp_path):
    with pytest.raises(ValueError, match="no firmware given for px4"):
        radios.radios_experiment(tmp_path, vehicles=("px4",))
