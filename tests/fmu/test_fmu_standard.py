"""The plant as a standard FMI 2.0 FMU: checkers, a second importer, ME vs CS, build."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2LastSuccessfulTime,
    fmi2Terminated,
)
from fmucallbacks import CALLBACKS, LOG

from flypend.fmu import build, spec
from flypend.harness.core.plant import FmuPlant

G = spec.default("g")


def test_fmpy_validate_finds_no_problems(fmu_path):
    res = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(fmu_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "No problems found" in res.stdout


def test_fmutool_check_finds_no_problems(fmu_path):
    exe = shutil.which("fmutool")
    if exe is None:
        pytest.skip("fmutool (fmu-manipulation-toolbox) not installed")
    res = subprocess.run(
        [exe, "-input", str(fmu_path), "-check"], capture_output=True, text=True, check=False
    )
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "compliant with FMI-2.0" in out
    assert "No semantic error" in out
    assert "ERROR" not in out


def test_model_description_matches_the_spec(fmu_path):
    md = read_model_description(str(fmu_path))
    assert md.fmiVersion == "2.0"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.modelExchange is not None and md.numberOfEventIndicators == 1
    got = {v.name: v for v in md.modelVariables}
    assert list(got) == [v.name for v in spec.VARIABLES]
    for v in spec.VARIABLES:
        m = got[v.name]
        assert (m.valueReference, m.causality, m.type) == (v.vr, v.causality, v.type), v.name
        assert (m.unit or "") == v.unit, v.name
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == [v.name for v in spec.STATES]
    assert [o.variable.name for o in md.outputs] == [v.name for v in spec.OUTPUTS]
    with zipfile.ZipFile(fmu_path) as z:
        names = set(z.namelist())
    assert "binaries/linux64/FlyingPendulum.so" in names
    for f in ("model.c", "fmi2.c", "model.h", "pendulum_eom.h", "fmu_vars.h"):
        assert f"sources/{f}" in names
    sources = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert set(sources) == {"model.c", "fmi2.c"}


def test_libcosimpy_runs_it_and_agrees_with_fmpy(fmu_path):
    lc = pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    del lc
    log_output_level(CosimLogLevel.ERROR)
    values = {
        "omega_x_cmd": 0.3,
        "omega_y_cmd": -0.2,
        "omega_z_cmd": 0.5,
        "a_cmd": 10.0,
        "mount_offset": 0.05,
        "drag": 0.1,
        "r": 0.001,
    }
    ex = CosimExecution.from_step_size(5_000_000)  # 5 ms in ns
    i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name="plant"))
    for k, v in values.items():
        assert ex.real_initial_value(i, spec.BY_NAME[k].vr, v)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(500_000_000)  # 0.5 s
    names = [v.name for v in spec.OUTPUTS if v.type == "Real"]
    y_lc = np.array(obs.last_real_values(i, [spec.BY_NAME[n].vr for n in names]))

    with FmuPlant(fmu_path) as p:
        p.reset({"mount_offset": 0.05, "drag": 0.1}, {"r": 0.001})
        p.set_command(0.3, -0.2, 0.5, 10.0)
        for k in range(1, 101):
            p.step_to(k * 0.005)
        y = p.read().copy()
    assert list(p.output_names) == names
    assert abs(y[names.index("x")]) > 0.01  # non-trivial motion
    np.testing.assert_allclose(y_lc, y, rtol=1e-12, atol=1e-14)


def _input_table():
    """Piecewise-constant commands, held pendulum released at 0.5 s."""
    tk = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    wx = [0.2, -0.3, 0.1, 0.4, -0.2, 0.0, 0.0]
    wy = [-0.1, 0.2, 0.3, -0.2, 0.1, 0.0, 0.0]
    wz = [0.5, 0.5, -0.5, 0.0, 0.2, 0.0, 0.0]
    ac = [10.2, 9.5, 9.9, 10.5, 9.81, 9.7, 9.7]
    held = [True, False, False, False, False, False, False]
    rows = []
    for i, t in enumerate(tk):
        if i > 0:
            rows.append((t, wx[i - 1], wy[i - 1], wz[i - 1], ac[i - 1], held[i - 1]))
        rows.append((t, wx[i], wy[i], wz[i], ac[i], held[i]))
    dtype = [(n, float) for n in ("time", "omega_x_cmd", "omega_y_cmd", "omega_z_cmd", "a_cmd")]
    return np.array(rows, dtype=[*dtype, ("pendulum_held", np.bool_)]), tk, wx, wy, wz, ac, held


def test_co_simulation_rk4_agrees_with_model_exchange_cvode(fmu_path):
    inp, tk, wx, wy, wz, ac, held = _input_table()
    params = {
        "mount_offset": 0.05,
        "drag": 0.1,
        "gyro_bias_x": 0.01,
        "terminate_on_drop": False,
    }
    starts = {"r": 0.02, "s_dot": 0.0}
    out = [v.name for v in spec.OUTPUTS]
    common = dict(stop_time=3.0, output_interval=0.01, input=inp, output=out)
    cs = simulate_fmu(
        fmu_path, fmi_type="CoSimulation", start_values={**params, **starts}, **common
    )
    me = simulate_fmu(
        fmu_path,
        fmi_type="ModelExchange",
        solver="CVode",
        relative_tolerance=1e-10,
        start_values={**params, **starts},
        **common,
    )
    # both dropped, at the same time (ME: the event row)
    t_me = me["time"][np.argmax(me["pendulum_dropped"])]
    with FmuPlant(fmu_path) as p:  # CS drop time to the microsecond: run until it terminates
        p.reset({k: v for k, v in params.items() if k != "terminate_on_drop"}, starts)
        n = 0
        for i in range(len(tk) - 1):
            p.set_command(wx[i], wy[i], wz[i], ac[i])
            p.set_held(held[i])
            while n * 0.005 < tk[i + 1] - 1e-12 and p.step_to((n + 1) * 0.005):
                n += 1
            if p.terminated:
                break
        t_cs = p.time
    assert 0.6 < t_me < 2.9
    assert t_cs == pytest.approx(t_me, abs=1e-6)
    # compare on the CS grid, away from the drop and the input steps
    t = cs["time"]
    keep = (np.abs(t - t_me) > 0.02) & (np.min(np.abs(t[:, None] - np.array(tk)), axis=1) > 1e-9)
    _, first = np.unique(me["time"], return_index=True)
    me_u = me[first]
    for name in out:
        if name == "pendulum_dropped":
            continue
        ref = np.interp(t[keep], me_u["time"], me_u[name])
        np.testing.assert_allclose(cs[name][keep], ref, rtol=0, atol=2e-6, err_msg=name)
    assert np.ptp(cs["x"]) > 0.3 and np.ptp(cs["r"]) > 0.3  # non-trivial


def _slave(unzipped, name):
    md = read_model_description(str(unzipped))
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    s.instantiate(callbacks=CALLBACKS)
    return s


def _init(s, reals=None):
    if reals:
        s.setReal([spec.BY_NAME[k].vr for k in reals], list(reals.values()))
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()


def test_many_instances_in_one_process_are_independent(unzipped):
    slaves = [_slave(unzipped, f"p{i}") for i in range(4)]
    vrs = [v.vr for v in spec.OUTPUTS if v.type == "Real"]
    try:
        for i, s in enumerate(slaves):
            _init(s, {"r": 0.001 * (i + 1), "omega_x_cmd": 0.1 * i})
        for k in range(100):  # interleaved
            for s in slaves:
                s.doStep(k * 0.005, 0.005)
        together = [s.getReal(vrs) for s in slaves]
        solo = []
        for i in range(4):  # one at a time, on one instance
            s = slaves[0]
            s.reset()
            _init(s, {"r": 0.001 * (i + 1), "omega_x_cmd": 0.1 * i})
            for k in range(100):
                s.doStep(k * 0.005, 0.005)
            solo.append(s.getReal(vrs))
        assert together == solo
        assert len({tuple(y) for y in together}) == 4
    finally:
        for s in slaves:
            s.fmi2FreeInstance(s.component)


def test_get_set_and_serialise_fmu_state(unzipped):
    s = _slave(unzipped, "state")
    _init(s, {"r": 0.01, "omega_x_cmd": 0.2})
    vrs = [v.vr for v in spec.OUTPUTS if v.type == "Real"]
    for k in range(40):
        s.doStep(k * 0.005, 0.005)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    for k in range(40, 80):
        s.doStep(k * 0.005, 0.005)
    y_ref = s.getReal(vrs)
    s.setFMUstate(state)
    for k in range(40, 80):
        s.doStep(k * 0.005, 0.005)
    assert s.getReal(vrs) == y_ref
    state2 = s.deSerializeFMUstate(blob)
    s.setFMUstate(state2)
    for k in range(40, 80):
        s.doStep(k * 0.005, 0.005)
    assert s.getReal(vrs) == y_ref
    with pytest.raises(FMICallException):
        s.deSerializeFMUstate(blob[:-3])
    s.freeFMUstate(state)
    s.freeFMUstate(state2)
    s.terminate()
    s.freeInstance()


def test_a_state_of_the_other_interface_is_refused(unzipped):
    md = read_model_description(str(unzipped))
    m = FMU2Model(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.modelExchange.modelIdentifier,
        instanceName="me_state",
    )
    m.instantiate(callbacks=CALLBACKS)
    s = _slave(unzipped, "cs_state")
    for fmu in (m, s):
        _init(fmu)
    me_state, cs_state = m.getFMUstate(), s.getFMUstate()
    with pytest.raises(FMICallException):
        s.setFMUstate(me_state)
    assert "a Model Exchange state cannot be set in a Co-Simulation instance" in last_log()
    with pytest.raises(FMICallException):
        m.setFMUstate(cs_state)
    assert "a Co-Simulation state cannot be set in a Model Exchange instance" in last_log()
    s.doStep(0.0, 0.01)  # both still healthy
    m.enterContinuousTimeMode()
    for fmu, state in ((m, me_state), (s, cs_state)):
        fmu.freeFMUstate(state)
        fmu.terminate()
        fmu.freeInstance()


def test_terminal_drop_is_discard_with_terminated_and_last_successful_time(unzipped):
    s = _slave(unzipped, "drop")
    _init(s, {"r": 0.05, "max_pendulum_angle": 0.2})
    t = 0.0
    with pytest.raises(FMICallException, match="discard"):
        for k in range(1000):
            s.doStep(k * 0.01, 0.01)
            t = (k + 1) * 0.01
    assert s.getBooleanStatus(fmi2Terminated)
    t_drop = s.getRealStatus(fmi2LastSuccessfulTime)
    assert t < t_drop < t + 0.01
    assert s.getBoolean([spec.BY_NAME["pendulum_dropped"].vr]) == [True]
    with pytest.raises(FMICallException, match="error"):
        s.doStep(t_drop, 0.01)
    s.terminate()
    s.freeInstance()


def last_log():
    msg = LOG[-1] if LOG else ""
    LOG.clear()
    return msg


def test_error_paths_log_and_never_crash(unzipped):
    s = _slave(unzipped, "errors")
    L_vr = spec.BY_NAME["L"].vr
    with pytest.raises(FMICallException):
        s.doStep(0.0, 0.01)  # before initialisation
    assert "fmi2DoStep: not allowed in state Instantiated" in last_log()
    with pytest.raises(FMICallException):
        s.setReal([9999], [1.0])
    assert "no Real variable with value reference 9999" in last_log()
    with pytest.raises(FMICallException):
        s.setReal([spec.BY_NAME["alpha"].vr], [1.0])
    assert "alpha cannot be set" in last_log()
    with pytest.raises(FMICallException):
        s.setReal([spec.BY_NAME["tau_rate"].vr], [math.nan])
    assert "tau_rate = nan is not a finite number" in last_log()
    s.setReal([L_vr], [-1.0])
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "L = -1 m is outside [0.01, 10] m" in last_log()
    s.reset()
    _init(s)
    with pytest.raises(FMICallException):
        s.setReal([L_vr], [1.0])
    assert "L cannot be set in state StepComplete" in last_log()
    with pytest.raises(FMICallException):
        s.doStep(0.5, 0.01)
    assert "is not the FMU time" in last_log()
    with pytest.raises(FMICallException):
        s.doStep(0.0, -0.01)
    assert "communicationStepSize = -0.01 must be > 0" in last_log()
    with pytest.raises(FMICallException):
        s.setDebugLogging(True, ["logNoSuchThing"])
    assert 'unknown log category "logNoSuchThing"' in last_log()
    s.doStep(0.0, 0.01)  # still healthy
    s.terminate()
    s.freeInstance()
    # a wrong GUID is refused at instantiation
    md = read_model_description(str(unzipped))
    bad = FMU2Slave(
        guid="{00000000-0000-0000-0000-000000000000}",
        unzipDirectory=str(unzipped),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="bad",
    )
    with pytest.raises(Exception, match="Failed to instantiate"):
        bad.instantiate(callbacks=CALLBACKS)
    assert "does not match" in last_log()


def test_start_values_settable_by_name_on_the_fmpy_command_line(fmu_path, tmp_path):
    out = tmp_path / "r.csv"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "fmpy",
            "simulate",
            str(fmu_path),
            "--start-values",
            "r",
            "0.01",
            "--stop-time",
            "0.5",
            "--output-file",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    lam = math.sqrt(G / spec.default("L"))
    assert data["r"][0] == 0.01
    assert data["r"][-1] == pytest.approx(0.01 * math.cosh(lam * 0.5), rel=1e-3)


def test_model_exchange_interface_events(unzipped):
    md = read_model_description(str(unzipped))
    m = FMU2Model(
        guid=md.guid,
        unzipDirectory=str(unzipped),
        modelIdentifier=md.modelExchange.modelIdentifier,
        instanceName="me",
    )
    m.instantiate(callbacks=CALLBACKS)
    m.setReal([spec.BY_NAME["r"].vr, spec.BY_NAME["max_pendulum_angle"].vr], [0.2, 0.3])
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.exitInitializationMode()
    buf = (ctypes.c_double * len(spec.STATES))()
    m.fmi2GetContinuousStates(m.component, buf, len(spec.STATES))
    assert buf[[v.name for v in spec.STATES].index("r")] == 0.2
    ind = (ctypes.c_double * 1)()
    m.fmi2GetEventIndicators(m.component, ind, 1)
    assert ind[0] < 0.0  # asin(0.2 / 0.565) = 0.36 rad from the body axis > 0.3
    info = m.newDiscreteStates()
    assert info[1] == 1  # terminateSimulation (terminate_on_drop)
    assert m.getBoolean([spec.BY_NAME["pendulum_dropped"].vr]) == [True]
    m.terminate()
    m.freeInstance()


def test_build_cache_is_keyed_by_every_source(tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "src"
    shutil.copytree(build.SOURCE_DIR, src)
    monkeypatch.setattr(build, "SOURCE_DIR", src)
    a = build.build_fmu()
    assert a.is_relative_to(tmp_path / "cache")
    mtime = a.stat().st_mtime_ns
    assert build.build_fmu() == a and a.stat().st_mtime_ns == mtime  # served from the cache
    (src / "model.c").write_text((src / "model.c").read_text() + "\n/* changed */\n")
    b = build.build_fmu()
    assert b != a and b.is_file()
    out = build.build_fmu(tmp_path / "out" / "X.fmu")
    assert out == tmp_path / "out" / "X.fmu" and out.read_bytes() == b.read_bytes()
    assert [p.name for p in out.parent.iterdir()] == ["X.fmu"]  # no temp file left behind
    (src / "model.c").write_text("this is not C\n")
    with pytest.raises(build.FmuBuildError, match="compiling the FMU failed"):
        build.build_fmu()


def test_missing_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc-flypend")
    with pytest.raises(build.FmuBuildError, match="no C compiler"):
        build.build_fmu()


def test_cli_fmu_build_prints_the_path(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "flypend.harness", "fmu", "build", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    path = Path(res.stdout.strip())
    assert path == tmp_path / "FlyingPendulum.fmu" and zipfile.is_zipfile(path)


def test_fmpy_compile_rebuilds_from_the_shipped_sources(fmu_path, tmp_path):
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed (fmpy's compile needs it)")
    # a source-only copy, as another platform would see it
    copy = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(fmu_path) as z0, zipfile.ZipFile(copy, "w") as z:
        for item in z0.infolist():
            if not item.filename.startswith("binaries/"):
                z.writestr(item, z0.read(item))
    res = subprocess.run(
        [sys.executable, "-m", "fmpy", "compile", str(copy)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    with zipfile.ZipFile(copy) as z:
        assert "binaries/linux64/FlyingPendulum.so" in z.namelist()
    kw = dict(stop_time=0.5, start_values={"r": 0.01, "mount_offset": 0.05}, output=["r", "x"])
    a = simulate_fmu(str(copy), **kw)
    b = simulate_fmu(str(fmu_path), **kw)
    np.testing.assert_allclose(a["r"], b["r"], rtol=1e-12)
