"""The vehicle side's event loop: :meth:`VehicleSide.advance_to` runs its times, plant
step and events inline; the method-by-method loop (``next_time``, ``step_plant``,
``events_at``, the order of the module doc, which the air subclass runs) is its
reference. Both give the same flight bit for bit, on the plant's C step and on its
ctypes twin; and the plant's C step refuses what step_read refuses."""

from __future__ import annotations

import numpy as np
import pytest

from flypend.harness.core import plant as plant_mod
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide, _AirVehicleSide
from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import load_scenario


def _flight(monkeypatch, reference: bool, ctypes_step: bool, overrides: list) -> tuple:
    captures, steps = [], []
    with monkeypatch.context() as m:
        if reference:  # the generic loop, on VehicleSide's own next_time and events_at
            m.setattr(VehicleSide, "advance_to", _AirVehicleSide.advance_to)
        if ctypes_step:
            m.setattr(FmuPlant, "_bind_hot", _without_c(FmuPlant._bind_hot))
        capture, in_flight, finish = (
            VehicleSide._capture,
            NodeDriver.in_flight,
            FmuPlant.finish_step,
        )
        m.setattr(VehicleSide, "_capture", lambda s, t: captures.append(t) or capture(s, t))
        m.setattr(NodeDriver, "in_flight", lambda d, s, t: captures.append(t) or in_flight(d, s, t))
        m.setattr(FmuPlant, "finish_step", lambda p, r, t: steps.append(t) or finish(p, r, t))
        runner = Runner()
        try:
            res = runner.run(load_scenario("circle", overrides), figures=False)
        finally:
            runner.close()
    # the methods ran only in the reference loop; the ctypes step only without C (the
    # C step leaves finish_step a terminating drop alone)
    assert bool(captures) == reference
    assert len(steps) > 100 if ctypes_step or not plant_mod.COMPILED else len(steps) <= 1
    ts = res.timeseries
    summary = {k: v for k, v in res.summary.items() if "wall" not in k and "real_time" not in k}
    summary.pop("setup_time_s", None)
    return {k: ts[k].copy() for k in ts.columns}, res.events, summary


def _without_c(bind):
    def bind_hot(self, dll):
        bind(self, dll)
        self._cstep = self._cset = self.fast_step = None

    return bind_hot


@pytest.mark.parametrize(
    "overrides",
    [
        [("duration_s", 4.0)],
        # a lossy, late uplink: failsafe levelling, a drop that ends the flight
        [
            ("duration_s", 6.0),
            ("uplink.outages", [[2.0, 6.0]]),
            ("uplink.latency_s", 0.013),
            ("downlink.loss_rate", 0.1),
            ("plant.terminate_on_drop", True),
        ],
    ],
)
def test_the_inline_loop_is_the_method_loop_bit_for_bit(monkeypatch, overrides):
    runs = [
        _flight(monkeypatch, ref, ct, overrides)
        for ref, ct in ((False, False), (True, False), (False, True))
    ]
    ts0, ev0, st0 = runs[0]
    assert len(ts0["t"]) > 100
    for ts, ev, st in runs[1:]:
        assert ev == ev0 and st == st0
        assert ts.keys() == ts0.keys()
        for k in ts0:
            assert np.array_equal(ts[k], ts0[k], equal_nan=True), k


@pytest.mark.skipif(not plant_mod.COMPILED, reason="the plant's C helper is not built or is off")
def test_the_plants_c_step_refuses_what_step_read_refuses(fmu_path):
    step = plant_mod._cplant.step
    plant = FmuPlant(fmu_path)
    try:
        assert plant.fast_step is step
        assert step(plant, 0.01) is True and plant.time == 0.01
        assert step(plant, 0.01) is False and plant.time == 0.01  # not after: not called
        assert step(plant, 0.005) is False and step(plant, float("nan")) is False
        assert step(plant, np.float64(0.02)) is None  # not a float: the ctypes path
        assert step(plant, 2) is None
        for r in (None, False):
            with pytest.raises(ValueError, match="must be after the current time"):
                plant.finish_step(r, 0.01)
        assert plant.step_read(np.float64(0.02)) is True and plant.time == 0.02
        with pytest.raises(TypeError, match="2 arguments"):
            step(plant)
        with pytest.raises(AttributeError):
            step(object(), 0.1)
        cstep = plant._cstep
        try:
            plant._cstep = None
            assert step(plant, 0.03) is None and plant.time == 0.02
            plant._cstep = cstep[:5]
            with pytest.raises(TypeError, match="tuple of 6"):
                step(plant, 0.03)
            plant._cstep = (0, *cstep[1:])
            with pytest.raises(ValueError, match="null address"):
                step(plant, 0.03)
        finally:
            plant._cstep = cstep
        assert plant.time == 0.02 and step(plant, 0.03) is True
        plant._terminated = True  # a terminated plant: the Python path says (False)
        assert step(plant, 0.04) is None and plant.step_read(0.04) is False
    finally:
        plant.close()
