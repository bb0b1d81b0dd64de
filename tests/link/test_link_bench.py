"""The benchmark returns every figure (no timing is asserted)."""

from __future__ import annotations

import math

import pytest

from flypend.link import bench

KEYS = {
    "pack_command_us",
    "parse_command_us",
    "pack_command_us_signed",
    "parse_command_us_signed",
    "pack_mocap_us",
    "parse_mocap_us",
    "pack_marker_us",
    "parse_marker_us",
    "channel_us",
    "loop_ms_per_sim_s",
}


def test_bench_returns_all_figures():
    res = bench.run(n=50, repeat=1)
    assert set(res) == KEYS
    assert all(math.isfinite(v) and v > 0 for v in res.values())


def test_bench_rejects_bad_arguments():
    with pytest.raises(ValueError, match="must be >= 1"):
        bench.run(n=0)


def test_bench_main_prints_json(capsys):
    assert bench.main(["--n", "20", "--repeat", "1", "--json"]) == 0
    assert '"parse_command_us"' in capsys.readouterr().out
