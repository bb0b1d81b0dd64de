"""FmuPlant.step_read through its C helper (harness/core/_cplant.c) against the ctypes
path, its twin: the same outputs bit for bit, the same time, termination and errors,
on a flight with changing commands, a release and a terminating drop."""

from __future__ import annotations

import numpy as np
import pytest

from flypend.harness.core import plant as plant_mod
from flypend.harness.core.plant import FmuPlant, PlantError

pytestmark = pytest.mark.skipif(
    not plant_mod.COMPILED, reason="the plant's C helper is not built or is off"
)


@pytest.fixture(scope="module")
def plant(fmu_path):
    p = FmuPlant(fmu_path)
    yield p
    p.close()


def fly(plant: FmuPlant, c_path: bool) -> tuple[list, list, list]:
    """A seeded flight: random steps and commands, the pendulum released at 0.3 s, then
    a drop that ends it (terminate_on_drop); every step's result, time and outputs."""
    plant.reset({"max_pendulum_angle": 0.3}, {"r": 0.02})
    cstep, cset = plant._cstep, plant._cset
    if not c_path:
        plant._cstep = plant._cset = None
    try:
        rng = np.random.default_rng(8)
        plant.set_held(True)
        oks, times, outs = [], [], []
        t = 0.0
        for k in range(3000):
            if k % 7 == 0:
                w = rng.normal(size=3) * 0.5
                plant.set_command(float(w[0]), float(w[1]), float(w[2]), 9.81 + rng.normal())
            if k == 60:
                plant.set_held(False)
            t += float(rng.choice((0.005, 0.001, 0.0033, 1e-6)))
            oks.append(plant.step_read(t))
            times.append(plant.time)
            outs.append(plant.read().copy())
            if not oks[-1]:  # terminated: stays so
                oks.append(plant.step_read(t + 1.0))
                times.append(plant.time)
                outs.append(plant.read().copy())
                break
        return oks, times, outs
    finally:
        plant._cstep, plant._cset = cstep, cset


def test_c_step_is_the_ctypes_step_bit_for_bit(plant):
    """Steps and commands (set_command's C path too)."""
    assert plant._cstep is not None and plant._cset is not None
    c_oks, c_times, c_outs = fly(plant, True)
    p_oks, p_times, p_outs = fly(plant, False)
    assert c_oks == p_oks and c_times == p_times
    assert np.array_equal(np.array(c_outs), np.array(p_outs), equal_nan=True)
    assert not c_oks[-1] and plant.terminated and plant.dropped  # a drop ended it
    assert c_oks[-2:] == [False, False] and c_oks.count(False) == 2 and len(c_oks) > 100
    assert c_times[-1] == c_times[-2] and c_times[-3] < c_times[-1] <= c_times[-3] + 0.005


def test_c_step_refuses_what_the_ctypes_step_refuses(plant):
    plant.reset()
    assert plant.step_read(0.01) is True and plant.time == 0.01
    with pytest.raises(ValueError, match="must be after the current time"):
        plant.step_read(0.01)
    assert plant.step_read(np.float64(0.02)) is True  # not a float: the ctypes path
    assert plant.time == 0.02
    with pytest.raises(TypeError):
        plant_mod._cplant.step_read(*plant._cstep, 1, 0.1)
    with pytest.raises(ValueError, match="null address"):
        plant_mod._cplant.step_read(0, *plant._cstep[1:], 0.0, 0.1)
    assert isinstance(PlantError("fmi2DoStep", 3, ()), ValueError)


def test_c_command_is_the_ctypes_command(plant):
    """set_command in C stores what ctypes stores (ints and floats alike) and refuses
    what it refuses, with the same buffer left behind."""
    plant.reset()
    cset = plant._cset
    try:
        got = []
        for c_path in (True, False):
            plant._cset = cset if c_path else None
            plant.set_command(0.25, -1, np.float64(0.5), 9)
            got.append(list(plant._cmd_buf))
            with pytest.raises(TypeError):
                plant.set_command(1.0, 2.0, "x", 4.0)
            got.append(list(plant._cmd_buf))
        assert got[0] == got[2] == [0.25, -1.0, 0.5, 9.0] and got[1] == got[3]
    finally:
        plant._cset = cset
    with pytest.raises(TypeError):
        plant_mod._cplant.set_real(*cset[:3])
    with pytest.raises(ValueError, match="null address"):
        plant_mod._cplant.set_real(0, *cset[1:], 1.0)


def test_c_step_reads_the_plants_attributes_as_attribute_access_does():
    """step() reads _terminated, _time and _cstep from the slots and the instance dict only
    where that is what attribute access gives: a data descriptor of one of them is obeyed."""
    step = plant_mod._cplant.step

    class Plain:
        def __init__(self, time: float) -> None:
            self._terminated, self._time, self._cstep = False, time, None

    class Stopped(Plain):
        @property
        def _terminated(self) -> bool:  # a data descriptor: a dict entry is not read
            return True

        @_terminated.setter
        def _terminated(self, v: bool) -> None:
            pass

    class Later(Plain):
        _time = property(lambda self: 5.0, lambda self, v: None)

    assert step(Plain(0.5), 1.0) is None  # no C step: the ctypes path
    assert step(Plain(2.0), 1.0) is False  # not after the plant's time
    assert step(Stopped(0.5), 1.0) is None  # terminated, through the property
    assert step(Later(0.5), 1.0) is False  # the property's time, 5 s
    p = Plain(0.5)
    p.__dict__["_time"] = 3.0
    assert step(p, 1.0) is False
    with pytest.raises(AttributeError):
        step(object(), 1.0)

    # slots (FmuPlant's): read and written at their offsets, with a dict entry beside
    class Slotted:
        __slots__ = ("_terminated", "_time", "__dict__")

        def __init__(self, time: float) -> None:
            self._terminated, self._time, self._cstep = False, time, None

    assert {"_terminated", "_time", "_cstep"} <= set(plant_mod.FmuPlant.__slots__)
    assert step(Slotted(0.5), 1.0) is None and "_cstep" in vars(Slotted(0.5))
    assert step(Slotted(2.0), 1.0) is False
    s = Slotted(0.5)
    del s._time  # an empty slot: the AttributeError of attribute access
    with pytest.raises(AttributeError, match="_time"):
        step(s, 1.0)

    class Stopping(Slotted):
        _terminated = property(lambda self: True, lambda self, v: None)

    assert step(Stopping(0.5), 1.0) is None  # the property shadows the slot
