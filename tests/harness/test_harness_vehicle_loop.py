"""The vehicle side's event loop: :meth:`VehicleSide.advance_to` runs its times, plant
step and events in C where compiled (``_cplant.advance``), else inline in Python; the
method-by-method loop (``next_time``, ``step_plant``, ``events_at``, the order of the
module doc, which the air subclass runs) is their reference. All three give the same
flight bit for bit, on the plant's C step and on its ctypes twin, and the C loop is the
one that runs where compiled; the plant's C step refuses what step_read refuses."""

from __future__ import annotations

import numpy as np
import pytest

from flypend.harness.core import plant as plant_mod
from flypend.harness.core import vehicle_side
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide, _AirVehicleSide
from flypend.harness.cosim.master import Runner, Simulation
from flypend.harness.scenario import load_scenario
from flypend.link import radio

LOOPS = ("c", "python", "reference")


def _flight(
    monkeypatch,
    loop: str,
    ctypes_step: bool,
    overrides: list,
    side_kwargs: dict | None = None,
    python_channels: bool = False,
    **run_kwargs,
) -> tuple:
    """One circle flight with ``loop`` (the C loop, the Python inline loop or the
    method-by-method reference); its time series, events and summary."""
    captures, steps, taken = [], [], []
    with monkeypatch.context() as m:
        if loop == "reference":  # the generic loop, on VehicleSide's own next_time and events_at
            m.setattr(VehicleSide, "advance_to", _AirVehicleSide.advance_to)
        elif loop == "python":
            m.setattr(vehicle_side, "_cloop", None)
        elif vehicle_side._cloop is not None:  # the C loop: what each call returned
            cloop = vehicle_side._cloop
            m.setattr(vehicle_side, "_cloop", lambda *a: _taken(taken, cloop(*a)))
        if ctypes_step:
            m.setattr(FmuPlant, "_bind_hot", _without_c(FmuPlant._bind_hot))
        if python_channels:
            m.setattr(radio, "COMPILED", False)
        if side_kwargs:
            init = VehicleSide.__init__
            m.setattr(VehicleSide, "__init__", lambda s, *a, **k: init(s, *a, **k, **side_kwargs))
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
            res = runner.run(load_scenario("circle", overrides), figures=False, **run_kwargs)
        finally:
            runner.close()
    # the methods ran only in the reference loop; the ctypes step only without C (the
    # C step leaves finish_step a terminating drop alone)
    assert bool(captures) == (loop == "reference")
    assert len(steps) > 100 if ctypes_step or not plant_mod.COMPILED else len(steps) <= 1
    # the C loop took every call where compiled (None: it left the call to Python)
    assert bool(taken) == (loop == "c" and plant_mod.COMPILED)
    assert all(r is True or r is False for r in taken)
    ts = res.timeseries
    summary = {k: v for k, v in res.summary.items() if "wall" not in k and "real_time" not in k}
    summary.pop("setup_time_s", None)
    return {k: ts[k].copy() for k in ts.columns}, res.events, summary


def _taken(taken: list, r: bool | None) -> bool | None:
    taken.append(r)
    return r


def _without_c(bind):
    def bind_hot(self, dll):
        bind(self, dll)
        self._cstep = self._cset = self.fast_step = None

    return bind_hot


def _same(runs: list) -> None:
    ts0, ev0, st0 = runs[0]
    assert len(ts0["t"]) > 100
    for ts, ev, st in runs[1:]:
        assert ev == ev0 and st == st0
        assert ts.keys() == ts0.keys()
        for k in ts0:
            assert np.array_equal(ts[k], ts0[k], equal_nan=True), k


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
def test_the_c_and_inline_loops_are_the_method_loop_bit_for_bit(monkeypatch, overrides):
    runs = [_flight(monkeypatch, loop, False, overrides) for loop in LOOPS]
    runs += [_flight(monkeypatch, loop, True, overrides) for loop in ("c", "python")]
    _same(runs)
    if any(k == "plant.terminate_on_drop" for k, _ in overrides):
        assert any("dropped" in text for _, text in runs[0][1])


@pytest.mark.parametrize(
    "case",
    [
        # a hand with a fixed hold (its release at a capture), small noise blocks (the
        # sampler's reset), signed links (the sampler's Python capture)
        {
            "more": [("hand.place_at_s", 0.3)],
            "side_kwargs": {"hand_hold_s": 1.5, "mocap_capacity": 97},
            "signing": True,
        },
        # the Python channels (next_t through the attribute access), in whole seconds
        {"python_channels": True, "progress": True},
    ],
    ids=["hold-noise-signing", "python-channels-progress"],
)
def test_the_loops_agree_on_holds_noise_blocks_signing_and_channels(monkeypatch, case):
    case = dict(case)
    overrides = [("duration_s", 3.0), ("downlink.loss_rate", 0.05), *case.pop("more", [])]
    runs = [_flight(monkeypatch, loop, False, overrides, **case) for loop in LOOPS]
    _same(runs)
    if "side_kwargs" in case:  # placed at 0.3 s, let go 1.5 s later
        assert [t for t, text in runs[0][1] if text.startswith("hand:")] == [0.3, 1.8]


@pytest.mark.skipif(not plant_mod.COMPILED, reason="the plant's C helper is not built or is off")
def test_the_c_loop_is_the_one_that_runs_where_compiled(fmu_path):
    assert vehicle_side._cloop is plant_mod._cplant.advance
    advance = plant_mod._cplant.advance
    # not a VehicleSide's slots: nothing run, the Python loop's to do
    assert advance(object(), 1.0, None, None) is None
    with pytest.raises(TypeError, match="4 arguments"):
        advance(object(), 1.0)
    with pytest.raises(TypeError):
        advance(object(), "1.0", None, None)
    with pytest.raises(TypeError, match="6 arguments"):
        plant_mod._cplant.bind_loop(1, 2, 3)
    states = []
    for loop in (advance, None):  # the C loop, then the Python loop on a new flight
        plant = FmuPlant(fmu_path)
        try:
            sim = Simulation(plant, load_scenario("circle", [("duration_s", 1.0)]))
            side = sim.side
            with pytest.MonkeyPatch.context() as m:
                m.setattr(vehicle_side, "_cloop", loop)
                if loop is not None:  # called directly: it runs the events itself
                    assert advance(side, 0.25, sim, None) is True
                else:
                    assert side.advance_to(0.25, sim) is True
                ran = []
                assert side.advance_to(0.5, sim, ran.append) is True
            assert ran and ran == sorted(ran) and 0.25 < ran[0] and ran[-1] <= 0.5
            states.append((side.plant.time, side.plant_steps, list(side._t_ev), list(side._k),
                           side.out.tobytes(), side.inputs, side.events, ran))  # fmt: skip
        finally:
            plant.close()
    assert states[0] == states[1]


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
