"""Thrust that finds itself in the FMU co-simulation.

The vehicle's full thrust is ``vehicle.thrust_gain`` times the ground's (a mis-set
``--full-thrust``): the paper's controller then hovers off the set point, the
hover-thrust estimator (``controller.thrust_estimator``) brings the height error under
1 cm within 5 s, with the pendulum placed and balanced on the way.
"""

import numpy as np
import pytest

from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import ScenarioError, load_scenario


@pytest.fixture(scope="module")
def runner():
    r = Runner()
    yield r
    r.close()


def _hover(runner, k: float, estimator: bool, scenario: str = "hover"):
    sc = load_scenario(
        scenario,
        [
            ("vehicle.thrust_gain", k),
            ("controller.thrust_estimator", estimator),
            ("duration_s", 8.0),
        ],
    )
    res = runner.run(sc)
    ts = res.timeseries
    return res, ts["t"], ts["z"] - sc.controller.setpoint[2]  # (the circle is level)


@pytest.mark.parametrize("k", [0.7, 1.3])
def test_a_wrong_thrust_scale_is_a_height_offset_without_the_estimator(runner, k):
    _, t, ez = _hover(runner, k, False)
    assert np.abs(ez[t > 3.0]).min() > 0.1


@pytest.mark.parametrize(
    ("k", "scenario"),
    [(0.7, "hover"), (1.3, "hover"), (1.3, "circle"), (0.7, "circle_integral")],
)
def test_the_estimator_holds_the_height_within_a_centimetre_after_five_seconds(runner, k, scenario):
    """In every mode: position hold, balancing, and on the circle (from 2 s); with the
    integral option the estimator is the vertical integral action."""
    res, t, ez = _hover(runner, k, True, scenario)
    assert res.summary["balanced"], res.summary["events"]
    assert np.abs(ez[t >= 5.0]).max() < 0.01
    assert np.abs(ez[t < 2.0]).max() > 0.05  # it did start off


def test_the_thrust_gain_knob_is_checked():
    with pytest.raises(ScenarioError, match="thrust_gain"):
        load_scenario("hover", [("vehicle.thrust_gain", 0.0)])


def test_the_controllers_events_are_the_runs_events(runner):
    """Declared on the ground while flying at 0.7x thrust: it sinks, which only a flying
    vehicle can; the controller's lift-off event is in the run's events, and the height
    still converges."""
    sc = load_scenario(
        "hover",
        [
            ("vehicle.thrust_gain", 0.7),
            ("controller.thrust_estimator", True),
            ("controller.start_on_ground", True),
            ("duration_s", 8.0),
        ],
    )
    res = runner.run(sc)
    events = [e["event"] for e in res.summary["events"]]
    assert any(e.startswith("controller: lift-off: fell") for e in events), events
    ts = res.timeseries
    assert np.abs(ts["z"][ts["t"] >= 5.0] - 1.0).max() < 0.01
