"""The plant's FMU description: fmpy's reading, kept on disk by the description's bytes."""

from __future__ import annotations

import os
import zipfile

import pytest
from fmpy import read_model_description

from flypend.fmu.build import build_fmu
from flypend.harness.core.plant import FmuPlant, describe


@pytest.fixture
def unzipped(tmp_path):
    folder = tmp_path / "fmu"
    with zipfile.ZipFile(build_fmu()) as z:
        z.extractall(folder)
    return folder


def _fmpy(folder):
    md = read_model_description(str(folder))
    return md.guid, md.coSimulation.modelIdentifier, frozenset(v.name for v in md.modelVariables)


def test_cold_and_warm_give_what_fmpy_reads(unzipped, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path / "cache"))
    expected = _fmpy(unzipped)
    assert describe(unzipped) == expected  # read by fmpy, then written
    (entry,) = (tmp_path / "cache" / "fmu-descriptions").iterdir()
    assert oct(entry.stat().st_mode & 0o777) == "0o600"
    import flypend.harness.core.plant as plant

    monkeypatch.setattr("fmpy.read_model_description", None)  # the warm path reads none
    assert plant.describe(unzipped) == expected


@pytest.mark.parametrize("damage", ["garbage", "other key", "truncated", "writable"])
def test_a_damaged_entry_is_read_again(unzipped, tmp_path, monkeypatch, damage):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path / "cache"))
    expected = describe(unzipped)
    (entry,) = (tmp_path / "cache" / "fmu-descriptions").iterdir()
    text = entry.read_text()
    if damage == "garbage":
        entry.write_bytes(b"\xff\xfe nonsense")
    elif damage == "other key":
        entry.write_text("0" * 64 + text[64:])
    elif damage == "truncated":
        entry.write_text(text[: len(text) // 2])
    else:
        entry.write_text(text.replace("=FlyingPendulum", "=Elsewhere"))
        os.chmod(entry, 0o666)
    assert describe(unzipped) == expected
    assert entry.read_text() == text  # rewritten


def test_an_edited_description_is_a_new_key(unzipped, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path / "cache"))
    describe(unzipped)
    xml = unzipped / "modelDescription.xml"
    xml.write_text(xml.read_text().replace('guid="{', 'guid="{0'))
    assert describe(unzipped)[0] == read_model_description(str(unzipped)).guid
    assert len(list((tmp_path / "cache" / "fmu-descriptions").iterdir())) == 2


def test_the_plant_loads_cold_and_warm(tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path / "cache"))
    for _ in range(2):
        with FmuPlant() as plant:
            assert plant.step_to(0.01)
            assert plant.time == pytest.approx(0.01)
