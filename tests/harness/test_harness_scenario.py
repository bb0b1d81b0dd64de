"""Scenario files and overrides: validation with clear errors."""

import pytest

from flypend.harness.scenario import (
    SCENARIO_DIR,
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


def test_nesting_too_deep_is_a_clear_error_not_a_recursion_error(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("name = 'x'\nduration_s = 1.0\nv = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ScenarioError, match=r"deep.toml: nested deeper than 16 levels"):
        load_scenario(deep)
    with pytest.raises(ScenarioError, match=r"override uplink.loss_rate: nested deeper"):
        parse_override("uplink.loss_rate=" + "[" * 100_000)
    with pytest.raises(ScenarioError, match=r"override uplink.outages: nested deeper"):
        parse_override("uplink.outages=" + "[" * 20 + "]" * 20)


def test_a_binary_scenario_file_is_named(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01name = 'x'")
    with pytest.raises(ScenarioError, match=r"binary.toml is not UTF-8 text"):
        load_scenario(binary)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ('uplink.loss_rate="abc"', r"^uplink.loss_rate must be a number, got a string \('abc'\)"),
        ("uplink.loss_rate=1979-05-27", r"^uplink.loss_rate must be a number, got a date"),
        ("downlink.latency_s=07:32:00", r"^downlink.latency_s must be a number, got a time"),
        ('uplink.bandwidth_bps="fast"', r"^uplink.bandwidth_bps must be a number"),
        ("mocap.link.reorder=1", r"^mocap.link.reorder must be true or false"),
        ("uplink.outages=[[1, 'a']]", r"^uplink.outages\[0\]\[1\] must be a number"),
        ("controller.setpoint=[0, 'a', 1]", r"^controller.setpoint\[1\] must be a number"),
        ("controller.modes.engage_hold_time=[1]", r"^controller.modes.engage_hold_time must be"),
        ("controller.learning_tuning.harmonics=2.5", r"harmonics must be an integer, got a float"),
        ("controller.scenario='square'", r"^controller.scenario must be one of 'hover', 'circle'"),
        ("hand.place_at_s={a = 1}", r"^hand.place_at_s must be a number, got a table"),
        ("duration_s='long'", r"^duration_s must be a number"),
        ("seed=1.5", r"^seed must be an integer"),
        ("plant.L='x'", r"plant.L must be a finite number"),
    ],
)
def test_a_value_of_the_wrong_type_names_its_key(override, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("circle", [parse_override(override)])


@pytest.mark.parametrize("name", ["/abs/path", "../../x", "..", "a/b", "a\\b", "", "  ", "a\0b"])
def test_a_scenario_name_that_is_not_one_plain_file_name_is_refused(tmp_path, name):
    with pytest.raises(ScenarioError, match=r"name .* must be one plain file name"):
        load_scenario("hover", [("name", name)])
    toml = tmp_path / "s.toml"
    text = (SCENARIO_DIR / "hover.toml").read_text().replace('name = "hover"', "name = 'N'")
    toml.write_text(
        text.replace("'N'", '"' + name.replace("\\", "\\\\").replace("\0", "\\u0000") + '"')
    )
    with pytest.raises(ScenarioError, match=r"s.toml: name .* must be one plain file name"):
        load_scenario(toml)
    assert load_scenario("hover", [("name", "my run 2")]).name == "my run 2"


def test_earliest_engage_is_placement_plus_the_engage_hold():
    sc = load_scenario("hover", [("controller.modes.engage_hold_time", 0.3)])
    assert sc.earliest_engage_s == pytest.approx(4.25 + 0.3)
