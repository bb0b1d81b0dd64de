"""Beyond the paper: the options as named controller settings (config, scenarios, CLI)."""

from __future__ import annotations

import pytest

from flypend.controllers.controller import ControllerConfig, PendulumController
from flypend.controllers.params import IntegralTuning, LearningTuning
from flypend.harness.scenario import builtin_scenarios, load_scenario, parse_override


def test_defaults_are_the_paper():
    cfg = ControllerConfig()
    assert (cfg.integral, cfg.design, cfg.learning, cfg.mount_model) == (
        False,
        "continuous",
        False,
        False,
    )
    assert cfg.design_period is None
    c = PendulumController(ControllerConfig(scenario="circle", radius=0.1))
    assert c.learner is None and c.circle.K.shape == (3, 12) and c.circle.dt is None


def test_from_mapping_builds_every_option():
    cfg = ControllerConfig.from_mapping(
        {
            "scenario": "circle",
            "radius": 0.2,
            "design": "discrete",
            "learning": True,
            "mount_model": True,
            "integral_tuning": {"circle_ratio": 2.0},
            "learning_tuning": {"gain": 0.2, "harmonics": 1},
            "timing": {"command_rate": 25.0},
            "plant": {"mount_offset": 0.05},
        }
    )
    assert cfg.integral_tuning == IntegralTuning(circle_ratio=2.0) and not cfg.integral
    assert cfg.learning_tuning == LearningTuning(gain=0.2, harmonics=1)
    assert cfg.design_period == pytest.approx(0.04)
    c = PendulumController(cfg)
    assert c.circle.dt == pytest.approx(0.04) and c.circle.K.shape == (3, 12)
    integ = PendulumController(ControllerConfig(scenario="circle", radius=0.2, integral=True))
    assert integ.circle.K.shape == (3, 17) and integ.hover.x.K.shape == (1, 6)
    assert c.learner is not None and c.learner.harmonics == 1
    assert c.observer.mount_dynamics
    # the mount-aware nominal is faster than the paper's for the same R and p0
    assert c.nominal.omega > ControllerConfig(scenario="circle", radius=0.2).circle().omega


@pytest.mark.parametrize(
    ("mapping", "match"),
    [
        ({"design": "fast"}, "design must be 'continuous' or 'discrete'"),
        ({"integral": "yes"}, "integral must be true or false"),
        ({"learning": True}, "learning applies to the circle scenario only"),
        (
            {"scenario": "circle", "radius": 0.1, "learning": True, "integral": True},
            "learning and integral cannot be combined",
        ),
        ({"integral_tuning": {"gain": 1.0}}, r"unknown keys \['gain'\] in integral_tuning"),
        ({"learning_tuning": {"gain": 2.0}}, r"gain must be in \(0, 2\)"),
        ({"learning_tuning": {"harmonics": 1.5}}, "harmonics must be an int"),
        ({"learning_tuning": {"forgetting": 1.0}}, r"forgetting must be in \[0, 1\)"),
        ({"learning_tuning": {"skip_laps": -1}}, "skip_laps must be >= 0"),
        ({"integral_tuning": {"limit": 0.0}}, "limit must be > 0"),
    ],
)
def test_bad_options_are_errors(mapping, match):
    with pytest.raises(ValueError, match=match):
        ControllerConfig.from_mapping(mapping)


def test_scenario_files_and_overrides_name_the_options():
    names = set(builtin_scenarios())
    assert {
        "hover_integral",
        "circle_integral",
        "circle_learning",
        "circle_mount",
        "hover_discrete",
    } <= names
    assert load_scenario("hover_integral").controller.integral
    assert load_scenario("hover_integral").biases.enabled
    assert load_scenario("circle_learning").controller.learning
    sc = load_scenario("circle_mount")
    assert sc.controller.mount_model and sc.controller.plant.mount_offset == 0.05
    assert sc.plant_values()["mount_offset"] == 0.05
    d = load_scenario("hover_discrete")
    assert d.controller.design == "discrete" and d.controller.timing.command_rate == 5.0
    # the CLI's --set spelling
    sc = load_scenario(
        "circle",
        [parse_override("controller.design=discrete"), parse_override("controller.integral=true")],
    )
    assert sc.controller.design == "discrete" and sc.controller.integral


def test_experiment_cli_rejects_unknown_names():
    from flypend.harness.experiments.beyond import run_experiment

    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment(["nope"])


def test_experiment_command_is_registered(capsys):
    from flypend.harness.cli.main import main

    with pytest.raises(SystemExit):
        main(["experiment", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["experiment", "integral", "--workers", "0"])
    assert stop.value.code == 2
    assert "--workers: must be an integer 1..1024, got 0" in capsys.readouterr().err
