"""flypend.fmu.fmi2, the run path's FMI 2.0 loader: what it reads of modelDescription.xml
agrees with fmpy's reading, it refuses malformed FMUs with one-line errors before
loading anything, and an instance steps like fmpy's FMU2Slave, bit for bit."""

from __future__ import annotations

import ctypes
import os
import shutil
import zipfile

import pytest
from fmpy import read_model_description as fmpy_description

from flypend.fmu import spec
from flypend.fmu.build import build_fmu
from flypend.fmu.fmi2 import CallbackLogger, Fmi2Slave, read_model_description
from flypend.harness.core.plant import FmuPlant


def _quiet_logger():
    return CallbackLogger(lambda *args: None)


def test_the_description_is_the_one_fmpy_reads():
    fmu = build_fmu()
    with zipfile.ZipFile(fmu) as z:
        md = read_model_description(z, str(fmu))
    ref = fmpy_description(str(fmu))
    assert md.guid == ref.guid
    assert md.model_identifier == ref.coSimulation.modelIdentifier == spec.MODEL_IDENTIFIER
    assert md.variable_names == {v.name for v in ref.modelVariables}


def _rewrite(tmp_path, name, change):
    """A copy of the FMU with ``change(members) -> members`` applied ({name: bytes})."""
    with zipfile.ZipFile(build_fmu()) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    out = tmp_path / name
    with zipfile.ZipFile(out, "w") as z:
        for member, data in change(members).items():
            z.writestr(member, data)
    return out


def _xml(change):
    def apply(members):
        members["modelDescription.xml"] = change(members["modelDescription.xml"].decode()).encode()
        return members

    return apply


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda m: {k: v for k, v in m.items() if k != "modelDescription.xml"},
            "no modelDescription",
        ),
        (_xml(lambda x: x[: len(x) // 2]), "not well-formed"),
        (_xml(lambda x: x.replace('fmiVersion="2.0"', 'fmiVersion="3.0"')), "not an FMI 2.0"),
        (_xml(lambda x: x.replace("CoSimulation", "NoSimulation")), "no Co-Simulation"),
        (
            _xml(lambda x: x.replace(f'"{spec.MODEL_IDENTIFIER}"', '"../evil"')),
            "is a path",
        ),
        (
            lambda m: {k: v for k, v in m.items() if not k.startswith("binaries/")},
            "has no binaries/linux64",
        ),
    ],
)
def test_malformed_fmus_are_refused_before_loading(tmp_path, change, message):
    bad = _rewrite(tmp_path, "bad.fmu", change)
    before = set(os.listdir(os.environ.get("TMPDIR", "/tmp")))
    with pytest.raises(ValueError, match=message):
        Fmi2Slave(bad, "plant", _quiet_logger())
    left = set(os.listdir(os.environ.get("TMPDIR", "/tmp"))) - before
    assert not [n for n in left if n.startswith("flypend-plant-")]  # nothing left behind


def test_a_plant_from_another_spec_is_refused(tmp_path):
    renamed = _rewrite(tmp_path, "other.fmu", _xml(lambda x: x.replace('name="a_cmd"', 'name="b"')))
    with pytest.raises(ValueError, match=r"lacks variables \['a_cmd'\]"):
        FmuPlant(renamed)


def test_an_instance_steps_as_fmpys_does():
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    fmu = build_fmu()
    ours = Fmi2Slave(fmu, "ours", _quiet_logger())
    ref_dir = ours.unpacked + "-fmpy"
    extract(str(fmu), ref_dir)
    md = fmpy_description(ref_dir)
    ref = FMU2Slave(
        guid=md.guid,
        unzipDirectory=ref_dir,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="ref",
    )
    ref.instantiate()
    n = len(spec.STATES)
    vrs = [v.vr for v in spec.STATES]
    try:
        for f in (ours, ref):
            lib, c = f.dll, ctypes.c_void_p(f.component)
            d, i = ctypes.c_double, ctypes.c_int
            lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, i, d, d, i, d]
            assert lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == 0
            assert lib.fmi2EnterInitializationMode(c) == 0
            assert lib.fmi2ExitInitializationMode(c) == 0
            lib.fmi2DoStep.argtypes = [
                ctypes.c_void_p,
                ctypes.c_double,
                ctypes.c_double,
                ctypes.c_int,
            ]
            for k in range(50):
                assert lib.fmi2DoStep(c, k * 0.005, 0.005, 1) == 0
        out = []
        for f in (ours, ref):
            values = (ctypes.c_double * n)()
            f.dll.fmi2GetReal(ctypes.c_void_p(f.component), (ctypes.c_uint * n)(*vrs), n, values)
            out.append(list(values))
        assert out[0] == out[1]
    finally:
        ours.free()
        ref.freeInstance()
        shutil.rmtree(ref_dir, ignore_errors=True)
    assert not os.path.exists(ours.unpacked)
