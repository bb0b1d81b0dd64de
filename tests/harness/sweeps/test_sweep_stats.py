"""Sweep statistics and configuration: Wilson intervals, seeds, option checking."""

from __future__ import annotations

import math

import pytest
from scipy.stats import binomtest

from flypend.harness.sweeps.config import SweepGrid, build_config, run_seed
from flypend.harness.sweeps.stats import cell_table, wilson_interval
from flypend.harness.sweeps.store import AXES, SweepError


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # Textbook values (e.g. Newcombe, Stat. Med. 17, 1998, Table I, method 3)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
        # k = 0 and k = n closed forms: hi = z^2 / (n + z^2), lo = n / (n + z^2)
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (5, 10, 0.2366, 0.7634),
    ],
)
def test_wilson_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)


@pytest.mark.parametrize("n", [1, 3, 20, 137])
def test_wilson_matches_scipy(n):
    for k in range(n + 1):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_wilson_all_success_closed_form():
    z = 1.959963984540054
    for n in (1, 5, 100):
        assert wilson_interval(n, n)[0] == pytest.approx(n / (n + z * z), rel=1e-12)
        assert wilson_interval(0, n)[1] == pytest.approx(z * z / (n + z * z), rel=1e-12)


@pytest.mark.parametrize(
    ("k", "n", "match"),
    [(0, 0, "n must be"), (3, 2, "successes must"), (-1, 5, "successes must"), (1.0, 2, "integer")],
)
def test_wilson_rejects_bad_input(k, n, match):
    with pytest.raises(ValueError, match=match):
        wilson_interval(k, n)


def _row(cell, balanced, err=0.01, dropped=None):
    row = dict(zip(AXES, cell, strict=True))
    row |= {"balanced": balanced, "dropped_at_s": dropped}
    row |= {
        "max_pendulum_angle_deg": 10 * err,
        "rms_position_error_m": err,
        "steady_position_error_m": err / 2,
        "rms_pendulum_error_m": err / 4,
    }
    return row


def test_cell_table_counts_and_error_statistics():
    air = (0.0, 0.0, 0.0)  # wind, turbulence, push
    a, b, empty = ((x, 1.0, 0.02, 0.0, *air) for x in (0.0, 0.1, 0.2))
    rows = [_row(a, True, 0.01), _row(a, True, 0.03), _row(a, True, 0.05)]
    rows += [_row(b, True, 0.02), _row(b, False, 9.0, 3.0), _row(b, False, 9.0, 5.0)]
    table = cell_table(rows, AXES, [a, b, empty])
    ta, tb, te = table
    assert (ta["runs"], ta["balanced"], ta["success_rate"]) == (3, 3, 1.0)
    assert (ta["success_lo"], ta["success_hi"]) == wilson_interval(3, 3)
    assert ta["rms_position_error_m_mean"] == pytest.approx(0.03)
    assert ta["rms_position_error_m_median"] == pytest.approx(0.03)
    assert ta["rms_position_error_m_max"] == pytest.approx(0.05)
    assert math.isnan(ta["dropped_at_s_median"])
    # only balanced runs enter the error statistics; drop times come from the others
    assert tb["success_rate"] == pytest.approx(1 / 3)
    assert tb["rms_position_error_m_max"] == pytest.approx(0.02)
    assert tb["dropped_at_s_median"] == pytest.approx(4.0)
    assert te["runs"] == 0 and math.isnan(te["success_rate"])
    with pytest.raises(ValueError, match="not a cell"):
        cell_table([_row((0.3, 1.0, 0.02, 0.0, *air), True)], AXES, [a])


def test_run_seed_depends_on_cell_replicate_and_base_only():
    cell = (0.05, 3.0, 0.06, 0.0)
    s = run_seed(7, cell, 2)
    assert s == run_seed(7, tuple(cell), 2)
    assert 0 <= s < 2**63
    others = {
        run_seed(8, cell, 2),
        run_seed(7, cell, 3),
        run_seed(7, (0.05, 3.0, 0.06, 0.5), 2),
        run_seed(7, (0.1, 3.0, 0.06, 0.0), 2),
    }
    assert s not in others and len(others) == 4
    # a cell's seeds do not depend on the rest of the grid
    small = build_config("circle", loss=(0.05,), burst=(3.0,), latency=(0.06,), seeds=2)
    big = build_config("circle", loss=(0.0, 0.05), burst=(1.0, 3.0), latency=(0.06,), seeds=2)
    assert (
        small.scenario_for(cell, 1).seed == big.scenario_for(cell, 1).seed == run_seed(0, cell, 1)
    )


def test_a_cached_cell_scenario_equals_a_fresh_load(monkeypatch):
    """A run of a cell seen before is that cell's scenario with the run's seed: equal,
    field for field, to loading it from the file with every override; beyond
    SCENARIO_CACHE_CELLS cells each run is loaded."""
    import pickle

    from flypend.harness.scenario import load_scenario
    from flypend.harness.sweeps import config as sweep_config

    cfg = build_config(
        "hover",
        loss=(0.0, 0.05),
        burst=(1.0, 3.0),
        outage=(0.0, 0.5),
        wind=(0.0, 2.0),
        push=(0.0, 0.05),
        push_at_s=6.0,
        outage_at_s=7.0,
        seeds=3,
        duration_s=10.0,
        overrides=[("mocap.position_noise_m", 0.002)],
    )
    for rep in (0, 2, 1):
        for cell in cfg.grid.iter_cells():
            fresh = load_scenario(
                "hover",
                [*cfg.overrides, *cfg.cell_overrides(cell), ("seed", run_seed(0, cell, rep))],
            )
            got = cfg.scenario_for(cell, rep)
            assert got == fresh and got.seed == run_seed(0, cell, rep)
            assert pickle.dumps(got) == pickle.dumps(fresh)  # what a pool worker receives
    assert len(cfg._cell_scenarios) == cfg.grid.n_cells
    monkeypatch.setattr(sweep_config, "SCENARIO_CACHE_CELLS", 2)
    small = build_config("circle", loss=(0.0, 0.05, 0.1), seeds=2, duration_s=8.0)
    for cell in small.grid.iter_cells():
        assert small.scenario_for(cell, 1).seed == run_seed(0, cell, 1)
    assert len(small._cell_scenarios) == 2


def test_cell_scenario_sets_both_directions_and_the_uplink_outage():
    cfg = build_config(
        "circle", loss=(0.05,), burst=(3.0,), latency=(0.06,), outage=(0.5,), duration_s=8.0
    )
    sc = cfg.scenario_for(cfg.grid.cells()[0], 0)
    for link in (sc.uplink, sc.downlink):
        assert (link.loss_rate, link.burst_length, link.latency_s) == (0.05, 3.0, 0.06)
    assert sc.uplink.outages == ((4.0, 4.5),)  # starts at half the duration
    assert sc.downlink.outages == ()
    assert sc.mocap.link.latency_s == 0.010  # closed loop = 0.010 + latency
    assert sc.duration_s == 8.0
    assert sc.controller.timing.command_latency == 0.02  # the controller's own assumption
    matched = build_config("circle", latency=(0.06,), compensate_latency=True)
    sc = matched.scenario_for(matched.grid.cells()[0], 0)
    assert sc.controller.timing.command_latency == 0.06
    assert matched.manifest()["compensate_latency"] is True
    with pytest.raises(SweepError, match="set by the sweep itself"):
        build_config(
            "circle",
            compensate_latency=True,
            overrides=(("controller.timing.command_latency", 0.03),),
        )


def test_air_heading_turns_the_swept_wind_and_push_in_o():
    """The wind and the push lie along the heading in O (from +x toward +y), with
    the magnitudes of the grid; the default is +x exactly, and the manifest of a
    default sweep is the one before the option existed."""
    base = build_config("hover", wind=(3.0,), push=(0.05,), push_at_s=6.0, duration_s=10.0)
    sc0 = base.scenario_for(base.grid.cells()[0], 0)
    assert sc0.wind.velocity_mps == (3.0, 0.0, 0.0)
    assert sc0.push.impulse_Ns == (0.05, 0.0, 0.0)
    assert "air_heading_deg" not in base.manifest()
    for heading in (90.0, -135.0, 180.0):
        cfg = build_config(
            "hover", wind=(3.0,), push=(0.05,), push_at_s=6.0, duration_s=10.0,
            air_heading_deg=heading,
        )  # fmt: skip
        sc = cfg.scenario_for(cfg.grid.cells()[0], 0)
        h = math.radians(heading)
        for vec, mag in ((sc.wind.velocity_mps, 3.0), (sc.push.impulse_Ns, 0.05)):
            assert vec[2] == 0.0
            assert math.hypot(vec[0], vec[1]) == pytest.approx(mag, rel=1e-12)
            assert math.atan2(vec[1], vec[0]) == pytest.approx(math.atan2(math.sin(h), math.cos(h)))
        assert cfg.manifest()["air_heading_deg"] == heading
        assert cfg.manifest() != base.manifest()  # a resumed sweep cannot mix headings
    with pytest.raises(SweepError, match="sweep one of them"):
        build_config("hover", loss=(0.0,), air_heading_deg=45.0)
    with pytest.raises(SweepError, match="sweep one of them"):
        build_config("hover", turbulence=("light",), air_heading_deg=45.0)
    for bad in (181.0, math.nan, True, "45"):
        with pytest.raises(SweepError, match=r"air_heading_deg"):
            build_config("hover", wind=(1.0,), air_heading_deg=bad)


def test_axes_left_open_take_the_scenario_values():
    cfg = build_config("hover", loss=(0.0, 0.01))
    assert cfg.grid.burst == (1.0,) and cfg.grid.latency == (0.02,) and cfg.grid.outage == (0.0,)
    assert cfg.grid.varying() == ("loss",)
    assert len(cfg.grid.cells()) == 2 and cfg.n_runs == 40


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"loss": (0.7,)}, r"`loss`: 0.7 is out of range"),
        ({"loss": ()}, "at least one value"),
        ({"loss": (0.1, 0.1)}, "repeated"),
        ({"loss": (math.nan,)}, "finite"),
        ({"burst": (0.5,)}, "burst length is >= 1"),
        ({"latency": (-0.01,)}, "`latency`"),
        ({"outage": (-1.0,)}, "`outage`"),
        ({"seeds": 0}, "`seeds` must be"),
        ({"base_seed": -3}, "`base_seed` must be"),
        ({"duration_s": 0.0}, "`duration_s` must be"),
        ({"outage": (1.0,), "duration_s": 10.0, "scenario": "hover"}, "before balancing"),
        ({"outage": (4.5,), "duration_s": 8.0}, "ends after the run"),
        ({"overrides": (("uplink.loss_rate", 0.1),)}, "set by the sweep itself"),
        ({"scenario": "nosuch"}, "no scenario 'nosuch'"),
    ],
)
def test_bad_options_are_refused(kwargs, match):
    kwargs = {"scenario": "circle"} | kwargs
    with pytest.raises(ValueError, match=match):
        build_config(kwargs.pop("scenario"), **kwargs)


def test_grid_rejects_non_numbers():
    with pytest.raises(SweepError, match="not a finite number"):
        SweepGrid(loss=("0.1",), burst=(1.0,), latency=(0.02,), outage=(0.0,))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--loss", "0,abc"], "--loss: 'abc' is not a number"),
        (["--loss", "0,,0.1"], "--loss: '' is not a number"),
        (["--seeds", "two"], "--seeds: must be an integer, got 'two'"),
        (["--duration", "1,2"], "--duration: must be in (0, 1e+06] s, got '1,2'"),
        (["--loss", "0.9"], "--loss: 0.9 is out of range"),
        (["--workers", "0"], "--workers must be an integer >= 1"),
        (["--dask", "nowhere"], "--dask: give local or tcp://HOST:PORT"),
    ],
)
def test_cli_prints_bad_options_on_one_line(argv, message, capsys, tmp_path):
    from flypend.harness.cli.main import main

    args = ["sweep", "--out", str(tmp_path / "s"), "--duration", "4", "--seeds", "1", *argv]
    try:
        code = main(args)
    except SystemExit as stop:  # refused while parsing
        code = stop.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and message in err
