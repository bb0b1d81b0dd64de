"""Scenario files and overrides: validation with clear errors."""

import pytest

from flypend.harness.scenario import (
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    parse_override,
)


def test_builtin_scenarios_load():
    assert {"hover", "circle"} <= set(builtin_scenarios())
    hover = load_scenario("hover")
    assert hover.controller.scenario == "hover"
    assert hover.hand.place_at_s == pytest.approx(4.25)  # paper VI-B
    circle = load_scenario("circle")
    assert circle.controller.radius == pytest.approx(0.1)  # paper VI-C
    assert circle.controller.circle_start == pytest.approx(2.0)
    # the paper's radio: 0.1 % loss, 30 ms closed loop = 10 ms mocap + 20 ms radio
    assert circle.uplink.loss_rate == pytest.approx(0.001)
    assert circle.uplink.latency_s + circle.mocap.link.latency_s == pytest.approx(0.030)
    assert circle.mocap.link.loss_rate == 0.0


def test_overrides_apply():
    sc = load_scenario(
        "circle",
        [("uplink.loss_rate", 0.05), ("controller.radius", 0.3), ("plant.mount_offset", 0.05)],
    )
    assert sc.uplink.loss_rate == 0.05
    assert sc.downlink.loss_rate == pytest.approx(0.001)
    assert sc.controller.radius == 0.3
    assert sc.plant_values()["mount_offset"] == 0.05


def test_biases_go_to_the_plant_only_when_enabled():
    assert "gyro_bias_x" not in load_scenario("hover").plant_values()
    values = load_scenario("hover", [("biases.enabled", True)]).plant_values()
    assert values["gyro_bias_x"] != 0.0


@pytest.mark.parametrize(
    ("override", "match"),
    [
        (("uplink.nope", 1), r"\[uplink\] unknown key\(s\) nope; known: .*loss_rate"),
        (("nope", 1), r"unknown key\(s\) nope"),
        (("controller.nope", 1), r"controller.*nope"),
        (("uplink.loss_rate", 2.0), r"\[uplink\]"),
        (("duration_s", -1.0), r"duration_s must be > 0"),
        (("seed", -3), r"seed must be a non-negative integer"),
        (("plant.not_a_parameter", 1.0), r"plant.not_a_parameter is not an FMU parameter"),
        (("plant.L", float("nan")), r"plant.L must be a finite number"),
        (("plant.g", 1e308), r"plant\.g = 1e\+308 m/s2 is outside \[0, 30\] m/s2"),
        (("plant.max_solver_step", 1e-300), r"plant\.max_solver_step = 1e-300 s is outside \["),
        (("plant.L", 0.0), r"plant\.L = 0 m is outside \[0\.01, 10\] m"),
        (("plant.terminate_on_drop", 1.0), r"must be true or false"),
        (("hand.place_at_s", -1.0), r"hand.place_at_s must be >= 0"),
        (("biases.gyro_bias_rad_s", [1.0, 2.0]), r"must have 3 elements"),
        (("controller.radius", -0.1), r"controller"),
        (("uplink", 3), r"is a table"),
    ],
)
def test_bad_values_are_refused(override, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("circle", [override])


def test_unknown_scenario_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="no scenario 'nope'; built-in: .*circle"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(ScenarioError, match="bad.toml"):
        load_scenario(bad)


def test_parse_override():
    assert parse_override("uplink.loss_rate=0.05") == ("uplink.loss_rate", 0.05)
    assert parse_override("plant.terminate_on_drop=false") == ("plant.terminate_on_drop", False)
    assert parse_override("uplink.outages=[[1.0, 2.0]]") == ("uplink.outages", [[1.0, 2.0]])
    assert parse_override("name=my run") == ("name", "my run")
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        parse_override("loss")
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        parse_override("a..b=1")


def test_a_mocap_feed_slower_than_the_controllers_timeout_is_refused():
    with pytest.raises(ScenarioError, match="mocap_timeout"):
        load_scenario("hover", [("mocap.link.latency_s", 0.1)])
    sc = load_scenario(
        "hover", [("mocap.link.latency_s", 0.1), ("controller.modes.mocap_timeout", 0.3)]
    )
    assert sc.controller.modes.mocap_timeout == 0.3
