"""Beyond the paper, in the FMU co-simulation: each option against the paper's baseline
on the same seed. Short runs; each run is shared between tests."""

from __future__ import annotations

import functools
import math

import pytest

from flypend.harness.experiments.cases import (
    BIASES,
    MOUNT,
    MOUNT_MEASURED,
    OPTIONS,
    Case,
    balanced_ok,
    bisect,
    run_case,
)

HOVER = (("duration_s", 10.0), ("hand.place_at_s", 1.0))
CIRCLE = (("duration_s", 14.0),)
LONG_CIRCLE = (("duration_s", 22.0),)


@functools.cache
def _run(scenario: str, *overrides: tuple) -> dict:
    return run_case(Case(scenario, tuple(overrides)))


def test_integral_removes_the_biased_hover_offset():
    base = _run("hover", *BIASES, *HOVER)
    integ = _run("hover", *BIASES, *HOVER, *OPTIONS["integral"])
    assert base["balanced"] and integ["balanced"]
    assert base["steady_position_error_m"] > 0.04  # the paper's ~5 cm
    assert integ["steady_position_error_m"] < 0.005


def test_integral_removes_the_circle_inertial_offset_and_radius_error():
    base = _run("circle", *BIASES, *CIRCLE)
    integ = _run("circle", *BIASES, *CIRCLE, *OPTIONS["integral"])
    assert base["balanced"] and integ["balanced"]
    assert base["steady_position_error_m"] > 0.03
    assert integ["steady_position_error_m"] < base["steady_position_error_m"] / 10
    assert abs(integ["steady_rotating_error_m"]["u"]) < 0.003
    assert abs(base["steady_rotating_error_m"]["u"]) > 0.005


def test_discrete_design_balances_at_5hz_where_the_paper_design_drops():
    rate = (("controller.timing.command_rate", 5.0),)
    cont = _run("hover", *HOVER, *rate)
    disc = _run("hover", *HOVER, *rate, *OPTIONS["discrete"])
    assert not balanced_ok(cont)
    assert balanced_ok(disc)
    assert disc["steady_position_error_m"] < 0.05


def test_learning_error_per_lap_falls_below_1cm_with_biases():
    base = _run("circle", *BIASES, *LONG_CIRCLE)
    learn = _run("circle", *BIASES, *LONG_CIRCLE, *OPTIONS["learning"])
    laps_b, laps_l = base["lap_rms_m"], learn["lap_rms_m"]
    assert len(laps_l) >= 12 and len(laps_b) == len(laps_l)
    assert min(laps_b[2:]) > 0.04  # the baseline repeats its ~5 cm lap after lap
    # falling over at least 10 laps from the first learned one ...
    learned = laps_l[2:]
    assert learned[0] > 0.03
    assert learned[-1] < 0.01 and max(learned[5:]) < 0.01
    assert sum(b < a for a, b in zip(learned, learned[1:], strict=False)) >= 5
    assert learned[-1] < learned[0] / 5
    # ... and not at the price of the balance
    assert learn["balanced"] and learn["max_pendulum_angle_deg"] < 10.0


def test_mount_offset_discrepancy_appears_and_the_mount_model_removes_it():
    paper = _run("circle", *CIRCLE)
    shifted = _run("circle", *CIRCLE, *MOUNT)
    aware = _run("circle", *CIRCLE, *MOUNT, *MOUNT_MEASURED, *OPTIONS["mount_model"])
    u = {
        k: m["steady_rotating_error_m"]["u"]
        for k, m in (("p", paper), ("s", shifted), ("a", aware))
    }
    assert u["s"] > 0.04  # the circle grows by ~6 cm: the paper's discrepancy
    assert abs(u["a"]) < 0.015
    assert abs(u["a"] - u["p"]) < 0.01  # back to what the loop does without an offset
    assert aware["lap_rms_m"][-1] < shifted["lap_rms_m"][-1] / 5
    assert aware["balanced"]


def test_bisect_finds_a_threshold():
    good, bad, trials = bisect(lambda v: v < 7.3, 1.0, 20.0, 10)
    assert good < 7.3 <= bad and bad - good < 20.0 / 2**9
    assert trials[0] == (1.0, True) and trials[1] == (20.0, False)
    g, b, _ = bisect(lambda v: v > 3.0, 10.0, 1.0, 8, log=True)
    assert g > 3.0 >= b and g / b < 1.05
    assert math.isnan(bisect(lambda v: False, 1.0, 2.0, 3)[0])
    assert math.isnan(bisect(lambda v: True, 1.0, 2.0, 3)[1])


@pytest.mark.parametrize("option", ["baseline", "integral"])
def test_large_circle_ends_in_a_drop(option):
    """The fast-circle table's criterion can fail: R = 1.0 m (5 m/s) drops the pendulum
    for the paper's design and the integral one; R = 0.3 m holds it."""
    big = _run("circle", ("duration_s", 6.0), ("controller.radius", 1.0), *OPTIONS[option])
    assert not big["balanced"] and big["dropped_at_s"] is not None


def test_a_set_up_without_a_design_is_a_failed_case_and_bad_config_still_raises():
    """The sampled-data design has no Riccati solution at 0.5 Hz: the case fails (for
    the bisections) with the reason; a bad value is the user's error and raises."""
    from flypend.controllers.lqr import NoDesignError
    from flypend.harness.scenario import ScenarioError

    m = run_case(
        Case(
            "hover",
            (("controller.design", "discrete"), ("controller.timing.command_rate", 0.5)),
            "0.5 Hz",
        )
    )
    assert m["balanced"] is False and "no stabilising solution" in m["error"]
    assert not balanced_ok(m) and m["label"] == "0.5 Hz"
    with pytest.raises(ScenarioError):
        run_case(Case("hover", (("controller.timing.command_rate", -1.0),)))
    assert issubclass(NoDesignError, ValueError)
