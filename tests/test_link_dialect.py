"""The flypend dialect: a free message id, generation into a hash-keyed cache."""

from __future__ import annotations

import re
from pathlib import Path

import pymavlink
import pytest

from flypend.link import dialect


def test_marker_id_is_unused_by_every_shipped_dialect():
    xml_dir = Path(pymavlink.__file__).parent / "dialects" / "v20"
    files = sorted(xml_dir.glob("*.xml"))
    assert any(p.name == "common.xml" for p in files)
    assert any(p.name == "ardupilotmega.xml" for p in files)
    used = set()
    for p in files:
        used |= {int(i) for i in re.findall(r'<message id="(\d+)"', p.read_text())}
    assert len(used) > 300
    assert dialect.PENDULUM_MARKER_ID not in used
    ours = re.findall(r'<message id="(\d+)"', dialect.DIALECT_XML.read_text())
    assert ours == [str(dialect.PENDULUM_MARKER_ID)]


def test_generates_into_cache_keyed_by_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path))
    mod = dialect.load()
    files = list((tmp_path / "mavlink").glob("*.py"))
    assert [p.name for p in files] == [f"flypend_v20_{dialect.dialect_hash()}.py"]
    assert not list((tmp_path / "mavlink").glob(".gen-*"))  # temp dir cleaned up
    assert mod.WIRE_PROTOCOL_VERSION == "2.0"
    assert mod.MAVLINK_MSG_ID_PENDULUM_MARKER == dialect.PENDULUM_MARKER_ID
    # includes common.xml: standard messages are there with common's CRC extras
    from pymavlink.dialects.v20 import common

    for name in ("SET_ATTITUDE_TARGET", "ATT_POS_MOCAP", "HEARTBEAT", "COMMAND_LONG"):
        mid = getattr(common, f"MAVLINK_MSG_ID_{name}")
        assert mod.mavlink_map[mid].crc_extra == common.mavlink_map[mid].crc_extra
    assert "DO NOT EDIT" in files[0].read_text()[:400]


def test_hash_changes_with_the_xml(tmp_path):
    xml = tmp_path / "flypend.xml"
    xml.write_bytes(dialect.DIALECT_XML.read_bytes())
    h1 = dialect.dialect_hash(xml)
    xml.write_bytes(dialect.DIALECT_XML.read_bytes().replace(b"48100", b"48101"))
    assert dialect.dialect_hash(xml) != h1
    assert dialect.dialect_hash(dialect.DIALECT_XML) == dialect.dialect_hash()


def test_unwritable_cache_is_a_clear_error(tmp_path, monkeypatch):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    monkeypatch.setenv("FLYPEND_CACHE", str(blocker))
    with pytest.raises(OSError, match="set FLYPEND_CACHE"):
        dialect.load()


def test_bytecode_is_cached_even_with_dont_write_bytecode(tmp_path):
    """Compiling the generated source is most of its import cost: its bytecode is
    written beside it even where PYTHONDONTWRITEBYTECODE is set."""
    import importlib.util
    import os
    import shutil
    import subprocess
    import sys

    src = dialect.cache_dir() / f"flypend_v20_{dialect.dialect_hash()}.py"
    dialect.mavlink()  # makes sure the source exists
    (tmp_path / "mavlink").mkdir()
    target = tmp_path / "mavlink" / src.name
    shutil.copyfile(src, target)
    cfile = Path(importlib.util.cache_from_source(str(target)))
    env = {**os.environ, "FLYPEND_CACHE": str(tmp_path), "PYTHONDONTWRITEBYTECODE": "1"}
    code = "from flypend.link import dialect; print(dialect.load().__spec__.cached)"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert Path(out.stdout.strip()) == cfile
    assert cfile.read_bytes()[:4] == importlib.util.MAGIC_NUMBER
    assert [p.name for p in (tmp_path / "mavlink").glob("*.py")] == [src.name]  # not regenerated
