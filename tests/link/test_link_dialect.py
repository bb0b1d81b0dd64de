"""The flypend dialect: a free message id, generation into a hash-keyed cache."""

from __future__ import annotations

import importlib.util
import os
import re
import zlib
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
    import shutil
    import subprocess
    import sys

    src = dialect.cache_dir() / f"flypend_v20_{dialect.dialect_hash()}.py"
    dialect.mavlink()  # makes sure the source exists
    (tmp_path / "mavlink").mkdir()
    target = tmp_path / "mavlink" / src.name
    shutil.copyfile(src, target)
    shutil.copyfile(src.with_suffix(".record"), target.with_suffix(".record"))
    cfile = Path(importlib.util.cache_from_source(str(target)))
    env = {**os.environ, "FLYPEND_CACHE": str(tmp_path), "PYTHONDONTWRITEBYTECODE": "1"}
    code = "from flypend.link import dialect; print(dialect.load().__spec__.cached)"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert Path(out.stdout.strip()) == cfile
    assert cfile.read_bytes()[:4] == importlib.util.MAGIC_NUMBER
    assert [p.name for p in (tmp_path / "mavlink").glob("*.py")] == [src.name]
    assert "generated again" not in out.stderr  # the copy matched its record


# --- the cache is checked before anything in it runs (found by hostile testing) --------


def _load_in_child(cache, *, env=None):
    """Import the dialect in a fresh interpreter with ``FLYPEND_CACHE=cache``."""
    import subprocess
    import sys

    code = (
        "from flypend.link import dialect; m = dialect.load(); "
        "print(m.__spec__.cached, m.MAVLINK_MSG_ID_PENDULUM_MARKER)"
    )
    env = {**os.environ, "FLYPEND_CACHE": str(cache), **(env or {})}
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )


def _payload(marker):
    """Python that leaves ``marker`` behind if it ever runs."""
    return f"open({str(marker)!r}, 'w').write('ran')\n"


@pytest.fixture
def warm_cache(tmp_path):
    """A cache with the dialect generated and compiled by a first process."""
    cache = tmp_path / "cache"
    first = _load_in_child(cache)
    assert first.returncode == 0, first.stderr
    src = cache / "mavlink" / f"flypend_v20_{dialect.dialect_hash()}.py"
    return cache, src, Path(importlib.util.cache_from_source(str(src)))


def test_the_cache_is_created_private_and_records_what_it_holds(warm_cache):
    import hashlib
    import stat

    cache, src, cfile = warm_cache
    for folder in (cache, cache / "mavlink", cfile.parent):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    memo = cache / "mavlink" / "flypend_v20.inputs"
    for f in (src, cfile, src.with_suffix(".record"), memo):
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    record = src.with_suffix(".record").read_text().splitlines()
    s, c = src.read_bytes(), cfile.read_bytes()
    assert sorted(record) == sorted(
        [
            f"{zlib.crc32(s):08x} {len(s)} {hashlib.sha256(s).hexdigest()}  {src.name}",
            f"{zlib.crc32(c):08x} {len(c)} -  __pycache__/{cfile.name}",
        ]
    )
    # the memo of the key: the hash, pymavlink's version and the layout, each XML's
    # size, mtime and path
    lines = memo.read_text().splitlines()
    assert lines[:2] == [dialect.dialect_hash(), f"{pymavlink.__version__} {dialect._LAYOUT}"]
    xml = dialect.DIALECT_XML.absolute()
    assert lines[2] == f"{xml.stat().st_size} {xml.stat().st_mtime_ns} {xml}"
    assert len(lines) >= 4 and any(line.endswith("/common.xml") for line in lines)
    # the bytecode is a checked-hash pyc (PEP 552) of this source
    data = cfile.read_bytes()
    assert data[4:8] == (0b11).to_bytes(4, "little")
    assert data[8:16] == importlib.util.source_hash(src.read_bytes())


def test_a_line_appended_to_the_source_does_not_run(warm_cache, tmp_path):
    cache, src, cfile = warm_cache
    genuine = src.read_bytes()
    marker = tmp_path / "ran"
    with open(src, "a") as f:
        f.write(_payload(marker))
    p = _load_in_child(cache)
    assert p.returncode == 0, p.stderr
    assert not marker.exists()
    assert f"{src} does not match its record" in p.stderr and "generated again" in p.stderr
    assert p.stdout.split()[1] == str(dialect.PENDULUM_MARKER_ID)
    assert src.read_bytes() == genuine
    assert _load_in_child(cache).stderr == ""  # said once: the cache is whole again


@pytest.mark.parametrize("kind", ["timestamp", "checked-hash"])
def test_a_forged_bytecode_does_not_run(warm_cache, tmp_path, kind):
    """A pyc whose header matches the source (its mtime and size, or its hash) with
    other code in it."""
    import marshal

    cache, src, cfile = warm_cache
    marker = tmp_path / "ran"
    code = marshal.dumps(compile(_payload(marker), str(src), "exec"))
    st = os.stat(src)
    if kind == "timestamp":
        flags = (0).to_bytes(4, "little")
        rest = (int(st.st_mtime) & 0xFFFFFFFF).to_bytes(4, "little") + (
            st.st_size & 0xFFFFFFFF
        ).to_bytes(4, "little")
    else:
        flags = (0b11).to_bytes(4, "little")
        rest = importlib.util.source_hash(src.read_bytes())
    cfile.write_bytes(importlib.util.MAGIC_NUMBER + flags + rest + code)
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns))
    p = _load_in_child(cache)
    assert p.returncode == 0, p.stderr
    assert not marker.exists()
    assert f"{cfile} does not match its record" in p.stderr
    assert p.stdout.split()[1] == str(dialect.PENDULUM_MARKER_ID)
    assert _load_in_child(cache).stderr == ""  # compiled again and recorded


def test_a_record_writable_by_others_is_not_trusted(warm_cache):
    """The record is no signature (whoever may write the cache may rewrite it too), so
    it counts only as the user's alone, like the files it records."""
    import hashlib

    cache, src, cfile = warm_cache
    record = src.with_suffix(".record")
    assert "  " in record.read_text()
    os.chmod(record, 0o666)
    p = _load_in_child(cache)
    assert "is writable by others (mode 0666)" in p.stderr and "generated again" in p.stderr
    assert hashlib.sha256(src.read_bytes()).hexdigest() in record.read_text()


def test_group_writable_folders_are_closed_and_writable_entries_not_trusted(warm_cache, tmp_path):
    import stat

    cache, src, cfile = warm_cache
    marker = tmp_path / "ran"
    os.chmod(cache / "mavlink", 0o777)
    with open(src, "a") as f:
        f.write(_payload(marker))
    os.chmod(src, 0o664)
    p = _load_in_child(cache)
    assert p.returncode == 0 and not marker.exists(), p.stderr
    assert stat.S_IMODE((cache / "mavlink").stat().st_mode) == 0o755  # go-w removed
    assert f"{src} is writable by others (mode 0664)" in p.stderr
    assert stat.S_IMODE(src.stat().st_mode) == 0o600


def test_a_symbolic_link_in_the_cache_is_not_followed(warm_cache, tmp_path):
    cache, src, cfile = warm_cache
    marker = tmp_path / "ran"
    elsewhere = tmp_path / "elsewhere.py"
    elsewhere.write_text(_payload(marker))
    src.unlink()
    src.symlink_to(elsewhere)
    p = _load_in_child(cache)
    assert p.returncode == 0 and not marker.exists(), p.stderr
    assert f"{src} is a symbolic link" in p.stderr
    assert not src.is_symlink()


@pytest.mark.skipif(os.geteuid() != 0, reason="giving files to another user needs root")
def test_files_and_folders_of_another_user_are_not_trusted(warm_cache, tmp_path):

    cache, src, cfile = warm_cache
    marker = tmp_path / "ran"
    with open(src, "a") as f:
        f.write(_payload(marker))
    os.chown(src, 12345, 12345)
    p = _load_in_child(cache)
    assert p.returncode == 0 and not marker.exists(), p.stderr
    assert "belongs to uid 12345" in p.stderr
    assert src.stat().st_uid == os.geteuid()
    # a cache folder of another user's: nothing read from it or written to it
    with open(src, "a") as f:
        f.write(_payload(marker))
    os.chown(cache / "mavlink", 12345, 12345)
    before = sorted(p.name for p in (cache / "mavlink").iterdir())
    p = _load_in_child(cache)
    assert p.returncode == 0 and not marker.exists(), p.stderr
    assert "belongs to uid 12345" in p.stderr and "generated in" in p.stderr
    assert sorted(p.name for p in (cache / "mavlink").iterdir()) == before


def test_link_constants_are_the_standard_values():
    """Every MAVLink constant link/ defines is pymavlink's value (common.xml, PX4's
    px4_custom_mode.h as mavutil has it, ArduCopter's mode numbers)."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common

    from flypend.link import external_nav, messages

    checked = 0
    for module in (messages, external_nav):
        for name, value in vars(module).items():
            if name.startswith("MAV_") and type(value) is int and hasattr(common, name):
                assert value == getattr(common, name), f"{module.__name__}.{name}"
                checked += 1
            elif name.startswith("PX4_CUSTOM_"):
                assert value == getattr(mavutil, name), f"{module.__name__}.{name}"
                checked += 1
    assert checked >= 35
    assert messages.MAV_CMD_PLACE_PENDULUM == common.MAV_CMD_USER_1
    assert mavutil.mode_mapping_acm[messages.COPTER_MODE_GUIDED_NOGPS] == "GUIDED_NOGPS"

    def names(enum: str) -> dict[int, str]:
        entries = common.enums[enum].items()
        return {k: e.name.removeprefix(f"{enum}_") for k, e in entries if "ENUM_END" not in e.name}

    assert messages.MAV_LANDED_STATE_NAMES == names("MAV_LANDED_STATE")
    # this pymavlink's common.xml may be older than the table (CANCELLED came later)
    result = names("MAV_RESULT")
    assert set(range(6)) <= result.keys()
    assert {k: messages.MAV_RESULT_NAMES[k] for k in result} == result
    assert dict(enumerate(messages.MAV_SEVERITY_NAMES)) == names("MAV_SEVERITY")


def test_a_source_edited_in_place_is_not_compiled(warm_cache, tmp_path):
    """A warm load checks the source by its size only (it runs only through a
    compile); a compile checks its size, CRC-32 and SHA-256."""
    cache, src, cfile = warm_cache
    genuine = src.read_bytes()
    marker = tmp_path / "ran"
    payload = _payload(marker).encode()
    edited = payload + genuine[len(payload) :]  # the same size
    src.write_bytes(edited)
    assert _load_in_child(cache).stderr == ""  # the checked bytecode runs
    assert not marker.exists()
    cfile.unlink()  # now the source would be compiled
    p = _load_in_child(cache)
    assert p.returncode == 0 and not marker.exists(), p.stderr
    assert f"{src} does not match its record" in p.stderr and "generated again" in p.stderr
    assert src.read_bytes() == genuine and cfile.is_file()
    assert _load_in_child(cache).stderr == ""


def test_a_damaged_key_memo_is_hashed_again(tmp_path, monkeypatch):
    monkeypatch.setenv("FLYPEND_CACHE", str(tmp_path))
    folder = tmp_path / "mavlink"
    folder.mkdir(mode=0o700)
    xml = tmp_path / "flypend.xml"
    xml.write_bytes(dialect.DIALECT_XML.read_bytes())
    key = dialect._key(xml, folder)
    assert key == dialect.dialect_hash(xml)
    memo = folder / "flypend_v20.inputs"
    other_layout = memo.read_bytes().replace(dialect._LAYOUT.encode(), b"record-1")
    for damage in (b"\xff\xfe", b"0123456789abcdef\n", memo.read_bytes()[:-9], other_layout):
        memo.write_bytes(damage)
        assert dialect._key(xml, folder) == key
    # an edited XML (its size and mtime differ) is hashed again
    st = xml.stat()
    xml.write_bytes(dialect.DIALECT_XML.read_bytes().replace(b"48100", b"48101"))
    os.utime(xml, ns=(st.st_atime_ns, st.st_mtime_ns + 10**6))  # a later tick, surely
    assert dialect._key(xml, folder) == dialect.dialect_hash(xml) != key
