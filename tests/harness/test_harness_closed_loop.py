"""Closed loop: FMU + MAVLink link + controller, against the paper's experiments."""

import json
import math
import os
import stat

import numpy as np
import pytest

from flypend.harness.cosim.master import TIMESERIES_COLUMNS, Runner
from flypend.harness.nodes.vehicle import VehicleMode
from flypend.harness.results import read_timeseries, summary_metrics
from flypend.harness.scenario import load_scenario


@pytest.fixture(scope="module")
def runner():
    r = Runner()
    yield r
    r.close()


@pytest.fixture(scope="module")
def hover_run(runner, tmp_path_factory):
    out = tmp_path_factory.mktemp("hover")
    return runner.run(load_scenario("hover"), out_dir=out)


def test_hover_replays_fig4(hover_run):
    s = hover_run.summary
    assert s["balanced"] and s["dropped_at_s"] is None
    # placed at 4.25 s, engaged once r~, s~ stayed small for 0.5 s (paper: ~4.75 s)
    assert 4.7 <= s["engaged_at_s"] <= 4.9
    assert s["released_at_s"] == pytest.approx(s["engaged_at_s"])
    # biases off: the hover position error settles below 1 cm
    assert s["steady_position_error_m"] < 0.01
    assert s["max_pendulum_angle_deg"] < 10.0
    ts = hover_run.timeseries
    assert ts["vehicle_mode"][-1] == VehicleMode.OFFBOARD
    assert not np.any(ts["failsafe"] > 0)


def test_biases_give_the_papers_offset(runner):
    res = runner.run(load_scenario("hover", [("biases.enabled", True)]))
    s = res.summary
    assert s["balanced"]
    # paper VI-B: "a stationary offset on the order of 5 cm", from attitude and gyro biases
    assert 0.02 < s["steady_position_error_m"] < 0.1


@pytest.mark.parametrize("radius", [0.1, 0.5])
def test_circle_balances(runner, radius):
    sc = load_scenario("circle", [("controller.radius", radius), ("duration_s", 10.0)])
    res = runner.run(sc)
    s = res.summary
    assert s["balanced"], s["events"]
    ts = res.timeseries
    circling = ts["circling"] > 0.5
    assert circling.any()
    assert ts["t"][np.argmax(circling)] == pytest.approx(2.0, abs=0.021)
    # in the rotating frame the errors become nearly stationary (Fig. 5): compare
    # the last two seconds' spread with the radius
    late = ts["t"] > ts["t"][-1] - 2.0
    assert np.ptp(ts["u_err"][late]) < 0.5 * radius
    assert np.ptp(ts["p_err"][late]) < 0.5 * radius


def test_run_is_bit_for_bit_repeatable(runner):
    sc = load_scenario("circle", [("duration_s", 4.0), ("uplink.loss_rate", 0.05)])
    a = runner.run(sc).timeseries
    b = runner.run(sc).timeseries
    np.testing.assert_array_equal(a.data[: a.n], b.data[: b.n])
    c = runner.run(load_scenario("circle", [("duration_s", 4.0), ("seed", 2)])).timeseries
    assert not np.array_equal(a["x"], c["x"])


def test_summary_is_computed_from_the_timeseries(hover_run):
    out = hover_run.out_dir
    summary = json.loads((out / "summary.json").read_text())
    ts = read_timeseries(out / "timeseries.csv")
    assert ts.columns == TIMESERIES_COLUMNS
    again = summary_metrics(ts)
    for key, value in again.items():
        if isinstance(value, float):
            assert summary[key] == pytest.approx(value, rel=1e-6), key
        else:
            assert summary[key] == value, key
    # one figure by hand: rms of |(r~, s~)| while balancing
    bal = ts["balancing"] > 0.5
    rms = math.sqrt(np.mean(ts["r_err"][bal] ** 2 + ts["s_err"][bal] ** 2))
    assert summary["rms_pendulum_error_m"] == pytest.approx(rms, rel=1e-6)
    assert not list(out.rglob("*.tmp"))
    umask = os.umask(0)
    os.umask(umask)
    for name in ("summary.json", "timeseries.csv", "figures/fig4.png"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask
    # Fig. 4 by content: the figure draws these columns, and the PNG shows its lines
    from pngcheck import assert_drawn

    from flypend.harness.figures.paper import fig4

    fig = fig4(ts)
    top, bottom = fig.axes
    for ax, cols in ((top, ("r_err", "s_err")), (bottom, ("x_err", "y_err"))):
        lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == len(ts["t"])]
        assert len(lines) == 2
        for ln, col in zip(lines, cols, strict=True):
            np.testing.assert_array_equal(ln.get_ydata(), ts[col])
    import matplotlib.pyplot as plt

    plt.close(fig)
    assert_drawn(out / "figures" / "fig4.png", line_colours=("C0", "C1"))


def test_link_statistics_are_reported(hover_run):
    link = hover_run.summary["link"]
    for name in ("uplink", "downlink", "mocap"):
        rec = link[name]
        assert set(rec) >= {"sent", "delivered", "lost", "corrupted", "duplicated", "rejected"}
        assert rec["sent"] > 0 and rec["corrupted"] == 0 and rec["rejected"] == 0
    up = link["uplink"]
    assert up["mean_latency_s"] == pytest.approx(0.020)
    assert link["mocap"]["lost"] == 0 and link["mocap"]["mean_latency_s"] == pytest.approx(0.010)
    for rec in link.values():
        assert rec["delivered"] + rec["in_flight"] == rec["sent"] - rec["lost"]


def test_uplink_outage_triggers_the_failsafe(runner):
    sc = load_scenario("hover", [("uplink.outages", [[6.0, 8.0]]), ("duration_s", 9.0)])
    res = runner.run(sc)
    s = res.summary
    assert s["failsafe"]
    failsafe = [t for t, m in res.events if "FAILSAFE" in m]
    timeout = sc.vehicle.failsafe_timeout_s
    assert failsafe and 6.0 + timeout - 0.03 <= failsafe[0] <= 6.0 + timeout + 0.03
    # levelling without the balance controller: the pendulum falls
    assert not s["balanced"] and s["dropped_at_s"] > failsafe[0]


def test_no_commands_no_offboard(runner):
    sc = load_scenario("hover", [("uplink.outages", [[0.0, 100.0]]), ("duration_s", 2.0)])
    res = runner.run(sc)
    ts = res.timeseries
    assert np.all(ts["vehicle_mode"] == VehicleMode.HOLD)
    assert res.summary["link"]["uplink"]["delivered"] == 0


def test_a_run_leaves_no_cyclic_garbage():
    """Everything a run allocates is freed by reference counting: no reference cycles
    (a bound method stored on its own instance, a ctypes type per call) that would pile
    up for the slow full collections of a long sweep."""
    from garbage import cyclic_garbage_of_a_run

    res = cyclic_garbage_of_a_run("circle", [("duration_s", 1.0)])
    assert res["garbage"] == 0, res["kinds"]


def test_a_motion_capture_outage_is_bridged(runner):
    """0.3 s without motion capture while balancing (the radio alive): the controller
    levels on its dead-reckoned estimate (NO_MOCAP), balances on when the samples return,
    and the vehicle never needs its failsafe."""
    from flypend.controllers.modes import Mode

    sc = load_scenario("hover", [("mocap.link.outages", [[7.0, 7.3]]), ("duration_s", 10.0)])
    res = runner.run(sc, figures=False)
    ts = res.timeseries
    lost = ts["t"][ts["mode"] == int(Mode.NO_MOCAP)]
    assert len(lost) and 7.1 <= lost[0] <= 7.15 and lost[-1] <= 7.35
    assert res.summary["balanced"] and not res.summary["failsafe"]
    after = ts["t"] > 8.0
    assert np.all(ts["mode"][after] == int(Mode.BALANCING))
    assert res.summary["link"]["mocap"]["lost"] > 100
    events = [m for _, m in res.events]
    i = events.index("controller: BALANCING -> NO_MOCAP")
    assert events[i + 1] == "controller: NO_MOCAP -> BALANCING"
    assert {"t": lost[0], "event": events[i]} in res.summary["events"]
