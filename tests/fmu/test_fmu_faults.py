"""The FMU refuses wrong physics: parameter ranges, the substep bound, non-finite states,
crafted FMU states. Through fmpy's FMU2Slave / FMU2Model, simulate_fmu and FmuPlant."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import struct

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2LastSuccessfulTime,
)
from fmucallbacks import CALLBACKS, LOG

from flypend.fmu import build, spec
from flypend.harness.core.plant import FmuPlant, PlantError

VR = {v.name: v.vr for v in spec.VARIABLES}
RANGED = [v for v in spec.PARAMETERS if v.min is not None]


def _sim_logger(env, instance, status, category, message):  # simulate_fmu formats it
    LOG.append(message.decode())


def logged() -> str:
    text = " | ".join(LOG)
    LOG.clear()
    return text


@pytest.fixture(scope="module")
def plant(fmu_path):
    p = FmuPlant(fmu_path)
    yield p
    p.close()


def _slave(unzipped, name="faults"):
    md = read_model_description(str(unzipped))
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    s.instantiate(callbacks=CALLBACKS)
    LOG.clear()
    return s


def _init(fmu, reals=None):
    if reals:
        fmu.setReal([VR[k] for k in reals], list(reals.values()))
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


# ------------------------------------------------------------------ parameter ranges


def test_the_xml_carries_the_spec_ranges(fmu_path):
    md = read_model_description(str(fmu_path))
    got = {v.name: v for v in md.modelVariables}
    for v in spec.VARIABLES:
        m = got[v.name]
        if v.min is None:
            assert m.min is None and m.max is None, v.name
        else:
            assert (float(m.min), float(m.max)) == (v.min, v.max), v.name
            assert v.min <= v.start <= v.max, v.name
    assert {v.name for v in RANGED} == {
        v.name for v in spec.PARAMETERS if v.type == "Real"
    }  # every Real parameter has one


@pytest.mark.parametrize("var", RANGED, ids=lambda v: v.name)
def test_outside_its_range_each_parameter_is_refused_with_the_spec_text(plant, var):
    width = var.max - var.min
    for value in (var.min - 0.25 * width, var.max + 0.25 * width):
        with pytest.raises(PlantError, match="fmi2ExitInitializationMode") as exc:
            plant.reset({var.name: value})
        assert var.range_error(value) in str(exc.value)  # the C text is the spec's
    plant.reset()
    assert plant.step_to(0.005)


# what each bound needs of the other parameters (the relations the FMU also checks)
_PARTNERS = {
    ("L", "max"): {"pendulum_length": 20.0},
    ("pendulum_length", "min"): {"L": 0.01},
    ("a_max", "min"): {"a_min": 0.0},
    ("a_min", "max"): {"a_max": 200.0},
    ("spin_max", "min"): {"spin_min": 0.0},
    ("spin_min", "max"): {"spin_max": 1.0},
    **{
        (f"inertia_{p}", bound): {"inertia_xx": 1e4, "inertia_yy": 1e4, "inertia_zz": 1e4}
        for p in ("xy", "xz", "yz")
        for bound in ("min", "max")
    },
}


@pytest.mark.parametrize("bound", ["min", "max"])
@pytest.mark.parametrize("var", RANGED, ids=lambda v: v.name)
def test_each_bound_itself_is_accepted_and_steps_finite(plant, var, bound):
    params = {var.name: getattr(var, bound), **_PARTNERS.get((var.name, bound), {})}
    plant.reset({**params, "terminate_on_drop": False}, {"r": 0.001})
    for k in range(1, 41):
        assert plant.step_to(k * 0.005)
    assert np.all(np.isfinite(plant.read()))


def test_relations_between_parameters_are_refused(plant):
    with pytest.raises(PlantError, match=r"max_solver_step = 0\.005 s must be <= tau_rate"):
        plant.reset({"max_solver_step": 0.005, "tau_rate": 0.004})
    with pytest.raises(PlantError, match=r"pendulum_length = 1\.15 m must be >= L"):
        plant.reset({"L": 2.0})
    plant.reset()


@pytest.mark.parametrize(
    ("name", "value"), [("max_solver_step", 1e-300), ("max_solver_step", 1e-10), ("g", 1e308)]
)
def test_absurd_parameters_of_the_report_are_refused_through_fmpy(unzipped, name, value):
    s = _slave(unzipped)
    s.setReal([VR[name]], [value])
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert spec.BY_NAME[name].range_error(value) in logged()
    s.freeInstance()


@pytest.mark.parametrize(
    ("name", "value"), [("max_solver_step", 1e-300), ("max_solver_step", 1e-10), ("g", 1e308)]
)
@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
def test_absurd_parameters_are_refused_by_simulate_fmu(fmu_path, fmi_type, name, value):
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
        simulate_fmu(
            fmu_path,
            fmi_type=fmi_type,
            stop_time=0.01,
            start_values={name: value},
            logger=_sim_logger,
        )
    assert spec.BY_NAME[name].range_error(value) in logged()


# ------------------------------------------------------------------ the substep bound


def test_a_step_beyond_the_substep_bound_is_an_error_that_changes_nothing(unzipped):
    s = _slave(unzipped)
    _init(s, {"a_cmd": 15.0})
    vrs = [VR["z"], VR["vz"]]
    before = s.getReal(vrs)
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        s.doStep(0.0, 1e300)
    assert "needs 1e+303 RK4 substeps" in logged()
    assert s.getReal(vrs) == before and s.getRealStatus(fmi2LastSuccessfulTime) == 0.0
    with pytest.raises(FMICallException):  # one substep more than the bound
        s.doStep(0.0, (spec.MAX_SUBSTEPS + 1) * spec.default("max_solver_step"))
    assert f"more than {spec.MAX_SUBSTEPS:g}" in logged()
    s.doStep(0.0, 1.0)  # the instance is still usable, and a 1 s step integrates
    z, vz = s.getReal(vrs)
    assert vz == pytest.approx(1.0 * (15.0 - spec.default("g")), rel=0.02)
    assert z > before[0] + 2.0
    s.terminate()
    s.freeInstance()


def test_a_step_of_exactly_the_substep_bound_is_taken(plant):
    plant.reset({"max_solver_step": 0.01})  # 1e6 substeps of 10 ms, at rest in hover
    assert plant.step_to(spec.MAX_SUBSTEPS * 0.01)
    assert plant.time == spec.MAX_SUBSTEPS * 0.01


def test_simulate_fmu_with_a_huge_step_is_an_error(fmu_path):
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        simulate_fmu(
            fmu_path,
            fmi_type="CoSimulation",
            stop_time=1e300,
            output_interval=1e300,
            start_values={"a_cmd": 15.0},
            logger=_sim_logger,
        )
    assert "RK4 substeps of max_solver_step = 0.001 s, more than 1e+06" in logged()


# ------------------------------------------------------------------ non-finite states


def test_co_simulation_stops_at_the_first_non_finite_state(unzipped):
    s = _slave(unzipped)
    _init(s, {"vz": 1e308, "drag": 100.0})  # finite, but drag * vz overflows
    states = [v.vr for v in spec.STATES]
    good = s.getReal(states)
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        s.doStep(0.0, 0.005)
    msg = logged()
    assert "the state became non-finite (" in msg and "vz" in msg
    assert "in the RK4 substep from t = 0 s" in msg
    assert "error state" in msg
    assert s.getReal(states) == good  # the last finite state is kept, at its time
    assert s.getRealStatus(fmi2LastSuccessfulTime) == 0.0
    with pytest.raises(FMICallException):
        s.doStep(0.0, 0.005)
    assert "not allowed in state Error" in logged()
    s.reset()
    _init(s)
    s.doStep(0.0, 0.005)
    s.terminate()
    s.freeInstance()


def test_the_error_state_can_be_left_by_setting_an_earlier_fmu_state(unzipped):
    s = _slave(unzipped)
    _init(s, {"r": 0.01})
    for k in range(10):
        s.doStep(k * 0.005, 0.005)
    saved = s.getFMUstate()
    s2 = _slave(unzipped, "broken")  # into the error state: an overflowing start value
    _init(s2, {"a": 1e308})
    with pytest.raises(FMICallException):
        s2.doStep(0.0, 0.005)
    blob = s.serializeFMUstate(saved)
    state2 = s2.deSerializeFMUstate(blob)
    s2.setFMUstate(state2)  # allowed in the error state (FMI 2.0)
    for k in range(10, 20):
        s.doStep(k * 0.005, 0.005)
        s2.doStep(k * 0.005, 0.005)
    vrs = [v.vr for v in spec.OUTPUTS if v.type == "Real"]
    assert s.getReal(vrs) == s2.getReal(vrs)
    s.freeFMUstate(saved)
    s2.freeFMUstate(state2)
    for fmu in (s, s2):
        fmu.terminate()
        fmu.freeInstance()


def test_a_start_quaternion_of_overflowing_norm_is_refused(plant):
    with pytest.raises(PlantError, match=r"qw = 1e\+200 .*overflowing norm"):
        plant.reset(start_values={"qw": 1e200})  # it would normalise to (0, 0, 0, 0)
    plant.reset(start_values={"omega_x": 1e20})  # finite, but q overflows in one substep
    with pytest.raises(PlantError, match=r"non-finite \(qw, qx\)"):
        plant.step_to(0.005)
    plant.reset()
    assert plant.step_to(0.005)


def test_simulate_fmu_co_simulation_stops_at_a_non_finite_state(fmu_path):
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        simulate_fmu(
            fmu_path,
            fmi_type="CoSimulation",
            stop_time=0.1,
            start_values={"a": 1e308},
            logger=_sim_logger,
        )
    assert "the state became non-finite (" in logged()


def test_model_exchange_refuses_non_finite_derivatives(unzipped):
    md = read_model_description(str(unzipped))
    m = FMU2Model(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.modelExchange.modelIdentifier,
        instanceName="me_faults",
    )
    m.instantiate(callbacks=CALLBACKS)
    _init(m)
    m.enterContinuousTimeMode()
    n = len(spec.STATES)
    x = (ctypes.c_double * n)()
    m.fmi2GetContinuousStates(m.component, x, n)
    x[[v.name for v in spec.STATES].index("a")] = 1e308  # finite: the FMU takes it
    m.fmi2SetContinuousStates(m.component, x, n)
    dx = (ctypes.c_double * n)()
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2GetDerivatives"):
        m.fmi2GetDerivatives(m.component, dx, n)
    assert "der(a) = -inf is not finite" in logged()
    with pytest.raises(FMICallException):
        m.fmi2GetDerivatives(m.component, dx, n)
    assert "not allowed in state Error" in logged()
    m.reset()
    m.freeInstance()


# fmpy's CVode callback reports the FMU's error as an unraisable exception, then fails
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_simulate_fmu_model_exchange_stops_at_non_finite_derivatives(fmu_path):
    LOG.clear()
    with pytest.raises(Exception):  # noqa: B017 (fmpy's CVode wrapper re-raises its own)
        simulate_fmu(
            fmu_path,
            fmi_type="ModelExchange",
            stop_time=0.1,
            start_values={"a": 1e308},
            logger=_sim_logger,
        )
    assert "fmi2GetDerivatives: der(a) = -inf is not finite" in logged()


# ------------------------------------------------------------------ FMU states from outside

# The serialized state: two uint32 (magic, size), then the model data, which starts
# with every Real by value reference (8-byte aligned, native byte order).
_REAL0 = 8


def _with_real(blob: bytes, name: str, value: float) -> bytes:
    b = bytearray(blob)
    struct.pack_into("=d", b, _REAL0 + 8 * VR[name], value)
    return bytes(b)


def _serialized(s) -> bytes:
    st = s.getFMUstate()
    blob = s.serializeFMUstate(st)
    s.freeFMUstate(st)
    return bytes(blob)


@pytest.fixture()
def stepping(unzipped):
    s = _slave(unzipped, "crafted")
    _init(s, {"r": 0.01})
    for k in range(4):
        s.doStep(k * 0.005, 0.005)
    yield s
    s.freeInstance()


def test_the_layout_the_crafting_relies_on(stepping):
    blob = _serialized(stepping)
    assert struct.unpack_from("=d", blob, _REAL0 + 8 * VR["L"])[0] == spec.default("L")
    assert (
        struct.unpack_from("=d", blob, _REAL0 + 8 * VR["qw"])[0] == stepping.getReal([VR["qw"]])[0]
    )


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"L": 0.0, "r": math.nan, "s": math.nan}, "r = nan is not a finite number"),
        ({"L": 0.0}, "L = 0 m is outside [0.01, 10] m"),
        ({"vz": math.inf}, "vz = inf is not a finite number"),
        ({"a_cmd": math.nan}, "a_cmd = nan is not a finite number"),
        ({"max_solver_step": 1e-300}, "max_solver_step = 1e-300 s is outside"),
        ({"qw": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}, "the quaternion is degenerate"),
        ({"r": 0.6}, "farther than L"),
        ({"a_max": 0.5}, "a_max = 0.5 m/s2 must be > a_min"),
    ],
)
def test_a_crafted_serialized_state_is_refused(stepping, changes, match):
    blob = _serialized(stepping)
    for name, value in changes.items():
        blob = _with_real(blob, name, value)
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2DeSerializeFMUstate"):
        stepping.deSerializeFMUstate(blob)
    text = logged()
    assert "fmi2DeSerializeFMUstate: refused: " in text and match in text
    stepping.doStep(4 * 0.005, 0.005)  # the instance is untouched


def test_a_crafted_state_in_memory_is_refused_by_set_fmu_state(stepping):
    st = stepping.getFMUstate()
    bad = _with_real(_serialized(stepping), "r", math.nan)
    ctypes.memmove(st, bad, len(bad))  # what a stray pointer could hand over
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2SetFMUstate"):
        stepping.setFMUstate(st)
    assert "fmi2SetFMUstate: refused: r = nan is not a finite number" in logged()
    stepping.freeFMUstate(st)


def test_simulate_fmu_from_a_crafted_state_is_refused(unzipped):
    s = _slave(unzipped, "sim_state")
    _init(s)
    st = s.getFMUstate()
    bad = _with_real(_with_real(_serialized(s), "L", 0.0), "r", math.nan)
    ctypes.memmove(st, bad, len(bad))
    LOG.clear()
    with pytest.raises(FMICallException, match="fmi2SetFMUstate"):
        simulate_fmu(str(unzipped), fmu_instance=s, fmu_state=st, stop_time=0.1, terminate=False)
    assert "refused: r = nan" in logged()
    s.freeFMUstate(st)
    s.freeInstance()


def test_plant_restore_refuses_a_crafted_snapshot(plant):
    plant.reset(start_values={"r": 0.01})
    plant.step_to(0.1)
    blob = plant.snapshot()
    with pytest.raises(PlantError, match=r"refused: L = 0 m is outside"):
        plant.restore(_with_real(blob, "L", 0.0))
    plant.restore(blob)  # the genuine one still works
    assert plant.time == 0.1 and plant.step_to(0.105)


def test_genuine_states_round_trip_at_every_stage(plant):
    """Legal states the checks must not refuse: before initialisation, after a drop with
    the pendulum frozen near the horizontal, and after a terminating drop."""
    plant.reset({"terminate_on_drop": False}, {"r": 0.2})
    plant.set_command(0.0, 0.0, 0.0, spec.default("g"))
    k = 0
    while not plant.dropped:
        k += 1
        plant.step_to(k * 0.005)
    blob = plant.snapshot()
    plant.step_to((k + 1) * 0.005)
    y1 = plant.read().copy()
    plant.restore(blob)
    plant.step_to((k + 1) * 0.005)
    np.testing.assert_array_equal(plant.read(), y1)
    plant.reset(start_values={"r": 0.2})
    while plant.step_to(plant.time + 0.005):
        pass
    assert plant.terminated
    blob = plant.snapshot()
    plant.restore(blob)
    assert plant.terminated and not plant.step_to(plant.time + 0.005)


def test_a_state_from_before_initialisation_round_trips(unzipped):
    s = _slave(unzipped, "early")
    s.setReal([VR["L"]], [-1.0])  # not checked until fmi2ExitInitializationMode
    st = s.getFMUstate()
    blob = s.serializeFMUstate(st)
    st2 = s.deSerializeFMUstate(blob)
    s.setFMUstate(st2)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "L = -1 m is outside" in logged()
    s.freeFMUstate(st)
    s.freeFMUstate(st2)
    s.freeInstance()


def test_the_build_refuses_a_spec_whose_default_is_outside_its_range(monkeypatch):
    good = spec.VARIABLES
    bad = tuple(dataclasses.replace(v, max=0.5) if v.name == "L" else v for v in good)
    monkeypatch.setattr(spec, "VARIABLES", bad)
    with pytest.raises(build.FmuBuildError, match=r"L: the default L = 0\.565 m is outside"):
        build.vars_header("{x}")
    no_range = tuple(
        dataclasses.replace(v, min=None, max=None) if v.name == "drag" else v for v in good
    )
    monkeypatch.setattr(spec, "VARIABLES", no_range)
    with pytest.raises(build.FmuBuildError, match=r"drag: every Real parameter"):
        build.model_description_xml("{x}")
