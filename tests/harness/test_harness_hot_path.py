"""The co-simulation's hot path: what it asks the FMU for, counted (no timing)."""

import numpy as np
import pytest

from flypend.harness.core.plant import FmuPlant
from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import load_scenario

CAPTURE_S = 1.0 / 200.0  # the scenario's mocap rate


@pytest.fixture
def counted_drop_queries(monkeypatch):
    """Count the reads of ``FmuPlant.dropped`` (one fmi2GetBoolean each)."""
    calls = []
    plain = FmuPlant.dropped.fget

    def counted(self):
        calls.append(self.time)
        return plain(self)

    monkeypatch.setattr(FmuPlant, "dropped", property(counted))
    return calls


def test_a_drop_is_found_at_its_first_capture_without_asking_the_fmu_every_capture(
    counted_drop_queries,
):
    # the uplink goes silent at 6 s: failsafe levelling, the pendulum falls and the
    # plant flies on (terminate_on_drop off)
    sc = load_scenario(
        "hover",
        [
            ("uplink.outages", [[6.0, 8.0]]),
            ("duration_s", 8.0),
            ("plant.terminate_on_drop", False),
        ],
    )
    runner = Runner()
    try:
        res = runner.run(sc, figures=False)
    finally:
        runner.close()
    drops = [t for t, m in res.events if m == "plant: pendulum dropped"]
    assert len(drops) == 1
    t_drop = drops[0]
    assert t_drop > 6.0 and round(t_drop / CAPTURE_S) * CAPTURE_S == pytest.approx(t_drop)
    ts = res.timeseries
    t, flag = ts["t"], ts["pendulum_dropped"].astype(bool)
    # the logged flag agrees with the capture that found the drop
    assert not flag[t < t_drop - CAPTURE_S].any() and flag[t >= t_drop].all()
    # the FMU is asked (by a capture or the 50 Hz log) only when the released pendulum
    # stands still, as the FMU freezes a dropped one: not at each capture or log row
    released = [t for t, m in res.events if m == "hand: released the pendulum"][0]
    assert t_drop - released > 1.0  # it balanced for a while
    still = (ts["r_dot"] == 0.0) & (ts["s_dot"] == 0.0) & (t > released)
    assert np.count_nonzero(still & (t < t_drop)) == 0
    assert 1 <= len(counted_drop_queries) <= 3


def test_the_csv_text_is_numpy_savetxts():
    """TimeSeries.to_csv formats Python floats; the text is np.savetxt's, byte for byte."""
    import io

    from flypend.harness.results import TimeSeries

    rng = np.random.default_rng(7)
    data = rng.standard_normal((40, 9)) * 10.0 ** rng.integers(-40, 40, (40, 9))
    data[0] = [np.nan, np.inf, -np.inf, -0.0, 0.0, 5e-324, 1e308, 1.0, 123456789.5]
    ts = TimeSeries.empty([f"c{i}" for i in range(9)], 50)
    for row in data:
        ts.row()[:] = row
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    assert ts.to_csv() == ",".join(ts.columns) + "\n" + buf.getvalue()
    assert TimeSeries.empty(["a"], 3).to_csv() == "a\n"


def test_the_time_series_grows_past_its_preallocated_rows(monkeypatch):
    """GroundSide.log writes each row into the array's bytes; a series preallocated
    too short doubles (TimeSeries.row) and the log binds the new array: the same rows
    as a run with room enough."""
    from flypend.harness.core.ground_side import GroundSide

    sc = load_scenario("circle", [("duration_s", 3.0)])
    runner = Runner()
    try:
        want = runner.run(sc, figures=False).timeseries
        plain = GroundSide.log_truth
        monkeypatch.setattr(GroundSide, "log_truth", lambda self, side, rows: plain(self, side, 3))
        got = runner.run(sc, figures=False).timeseries
    finally:
        runner.close()
    assert got.n == want.n > 150 and got.data.shape[0] > want.n
    assert got.data[: got.n].tobytes() == want.data[: want.n].tobytes()
    assert np.isnan(got.data[got.n :]).all()


def test_the_log_row_takes_the_outputs_given_each_time():
    """GroundSide.log copies the plant outputs' bytes into the row (the array bound
    once): an array changed in place, another array, a list, a float32 array give the
    rows of their float64 values, as the values themselves (tolist) would; a wrong
    length is an error."""
    from flypend.harness.core.flight_log import PLANT_COLUMNS
    from flypend.harness.cosim.master import Simulation

    sc = load_scenario("hover", [("duration_s", 1.0)])
    runner = Runner()
    try:
        sim = Simulation(runner.plant, sc)
        gs, ts = sim.gs, sim.ts
        n_out = len(PLANT_COLUMNS)
        out = sim.side.out
        rng = np.random.default_rng(4)
        cases = [out] * 4 + [rng.normal(size=n_out), rng.normal(size=n_out).tolist(), out]
        cases += [rng.normal(size=n_out).astype(np.float32), np.arange(float(2 * n_out))[::2]]
        for k, o in enumerate(cases):
            if o is out:
                out[:] = rng.normal(size=n_out)  # in place: the bound array's new values
            want = np.asarray(o, dtype=np.float64).copy()
            gs.log(0.01 * k, o)
            assert ts.data[ts.n - 1, 0] == 0.01 * k
            assert ts.data[ts.n - 1, 1 : 1 + n_out].tobytes() == want.tobytes(), k
        with pytest.raises(ValueError, match="outputs"):
            gs.log(1.0, np.zeros(n_out - 1))
    finally:
        runner.close()
