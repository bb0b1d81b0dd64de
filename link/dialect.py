"""The flypend MAVLink 2 dialect, generated from ``link/flypend.xml`` by pymavlink's mavgen.

The XML includes ``common.xml``; this module finds it (and what it includes) among
the XML files shipped with the installed pymavlink, copies them next to a copy of
``flypend.xml`` in a temporary directory, runs mavgen (Python3, wire protocol 2.0)
and moves the result atomically into a cache directory:

    ``$FLYPEND_CACHE/mavlink/flypend_v20_<hash>.py`` (default ``~/.cache/flypend``)

``<hash>`` covers the bytes of every XML involved, pymavlink's version and the
cache's layout (:data:`_LAYOUT`), so a changed dialect or pymavlink regenerates and a
stale file is never used. Hashing the XMLs (0.7 MB) costs more than the rest of a
warm load's checks, so ``flypend_v20.inputs`` keeps the hash with the size and
modification time (ns) of each XML it covers, pymavlink's version and the layout:
while all of them are as recorded the hash is taken from there, as Python's own
time-stamp pyc invalidation does for a module's source; any difference (or a damaged
memo) hashes the XMLs again. The bytecode is written beside the source
(``__pycache__``, a checked-hash pyc, PEP 552) even where ``PYTHONDONTWRITEBYTECODE``
is set: compiling the 1.8 MB source costs about 0.25 s of every process's start-up,
executing the compiled code about 0.02 s.

Nothing from the cache runs unchecked. ``flypend_v20_<hash>.record`` records the size
and CRC-32 of the source as generated and of the bytecode as compiled, and the
source's SHA-256. :func:`load` reads the bytecode once, compares its size and CRC-32
with the record and executes only the code it checked (through neither the import
system's time stamps nor a second read). The source runs only through a compile: it
is compiled only if its size, CRC-32 and SHA-256 are the recorded ones, and a warm
load, which does not read it, checks that it is there, the user's, and of the
recorded size. A file that does not match is generated or compiled again, and the log
says so once. The record is no signature (whoever may write the cache may rewrite the
record too; :mod:`flypend.link.cache` keeps other users out): it catches files that
were damaged, truncated, replaced or edited, and a CRC-32 does so as well as a SHA-256
at a tenth of its cost (about 7 M instructions for the bytecode against 52 M for its
SHA-256 where the CPU has no SHA instructions, as under valgrind).
The folders are the user's alone (:mod:`flypend.link.cache`). The package directory
is never written (it may be read-only). The generated code is never edited by hand
and never committed.

Message ids
-----------
``PENDULUM_MARKER`` has id :data:`PENDULUM_MARKER_ID` = 48100, unused by every XML
shipped with pymavlink 2.4.50 (common, ardupilotmega, all, ...).
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import importlib.machinery
import importlib.util
import io
import logging
import marshal
import os
import re
import shutil
import sys
import tempfile
import zlib
from pathlib import Path
from types import CodeType, ModuleType
from typing import NamedTuple

from .cache import (
    UntrustedCacheError,
    cache_root,
    private_folder,
    read_trusted,
    stat_trusted,
    write_atomic,
)

__all__ = [
    "PENDULUM_MARKER_ID",
    "DIALECT_XML",
    "cache_dir",
    "dialect_hash",
    "load",
    "mavlink",
]

PENDULUM_MARKER_ID = 48100
DIALECT_XML = Path(__file__).with_name("flypend.xml")

_INCLUDE = re.compile(rb"<include>\s*([^<\s]+)\s*</include>")
_RECORD = re.compile(r"([0-9a-f]{8}) ([0-9]+) ([0-9a-f]{64}|-)  (.+)")
_KEY = re.compile(r"[0-9a-f]{16}")
#: The cache's layout, hashed into its file names: a flypend that checks its files
#: another way (the SHA-256 of each in ``<name>.sha256``, before) keeps to its own.
_LAYOUT = "record-2"
_module: ModuleType | None = None
_tmp_folder: Path | None = None
_log = logging.getLogger(__name__)


def _pymavlink_xml_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def _collect_includes(xml: Path, search: Path) -> list[Path]:
    """Every XML that ``xml`` includes, transitively, resolved in ``search``."""
    out: list[Path] = []
    todo = [xml]
    seen: set[str] = set()
    while todo:
        f = todo.pop()
        for name in _INCLUDE.findall(f.read_bytes()):
            name_s = name.decode()
            if name_s in seen:
                continue
            seen.add(name_s)
            inc = search / name_s
            if not inc.is_file():
                raise FileNotFoundError(
                    f"{f.name} includes {name_s}, not found in pymavlink's XML dir {search}"
                )
            out.append(inc)
            todo.append(inc)
    return sorted(out)


def cache_dir() -> Path:
    """Directory for generated code: ``$FLYPEND_CACHE/mavlink`` or ``~/.cache/flypend/mavlink``."""
    return cache_root() / "mavlink"


def _inputs(xml: Path) -> list[Path]:
    return [xml, *_collect_includes(xml, _pymavlink_xml_dir())]


def _pymavlink_version() -> str:
    import pymavlink

    return getattr(pymavlink, "__version__", "unknown")


def _hash_of(files: list[Path]) -> str:
    h = hashlib.sha256()
    h.update(_LAYOUT.encode() + b"\0" + _pymavlink_version().encode())
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def dialect_hash(xml: Path = DIALECT_XML) -> str:
    """SHA-256 (first 16 hex digits) of the dialect XML, its includes, pymavlink's
    version and the cache's layout."""
    return _hash_of(_inputs(xml))


def _stamp(path: Path) -> str:
    st = os.stat(path)
    return f"{st.st_size} {st.st_mtime_ns} {path}"


def _key(xml: Path, folder: Path) -> str:
    """:func:`dialect_hash` of ``xml``: from the memo in ``folder`` while the XMLs it
    covers have the size and modification time it records (and pymavlink and the
    layout the version), else hashed (and the memo written)."""
    xml = xml.absolute()
    memo = folder / f"{xml.stem}_v20.inputs"
    version = f"{_pymavlink_version()} {_LAYOUT}"  # a memo of another layout is not used
    try:
        lines = (read_trusted(memo) or b"").decode("utf-8").splitlines()
        if (
            len(lines) > 2
            and _KEY.fullmatch(lines[0])
            and lines[1] == version
            and lines[2].split(" ", 2)[2] == str(xml)
            and all(_stamp(Path(line.split(" ", 2)[2])) == line for line in lines[2:])
        ):
            return lines[0]
    except (OSError, ValueError, IndexError):  # damaged, gone or not the user's: hashed
        pass
    files = _inputs(xml)
    stamps = [_stamp(f) for f in files]  # before the hash's reads: a later edit shows
    key = _hash_of(files)
    with contextlib.suppress(OSError):  # an unwritable folder only costs the hash
        write_atomic(memo, "".join(f"{line}\n" for line in [key, version, *stamps]).encode())
    return key


def _generate(xml: Path, target: Path) -> None:
    from pymavlink.generator import mavgen

    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".gen-") as tmp:
        tmpdir = Path(tmp)
        shutil.copyfile(xml, tmpdir / xml.name)
        for inc in _collect_includes(xml, _pymavlink_xml_dir()):
            shutil.copyfile(inc, tmpdir / inc.name)
        out = tmpdir / "generated.py"
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=True)
        log = io.StringIO()
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            ok = mavgen.mavgen(opts, [str(tmpdir / xml.name)])
        if not ok or not out.is_file():
            raise RuntimeError(f"mavgen failed for {xml}:\n{log.getvalue()}")
        os.chmod(out, 0o600)
        os.replace(out, target)  # atomic on one filesystem: readers never see a partial file


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class _Entry(NamedTuple):
    """A file's line in the record."""

    crc32: int
    size: int  #: [bytes]
    sha256: str  #: hex; "" if not recorded

    @classmethod
    def of(cls, data: bytes, *, sha256: bool) -> _Entry:
        return cls(zlib.crc32(data), len(data), _sha256(data) if sha256 else "")

    def matches(self, data: bytes) -> bool:
        """Whether ``data`` has the recorded size and CRC-32."""
        return self.size == len(data) and self.crc32 == zlib.crc32(data)


def _read_record(path: Path) -> dict[str, _Entry]:
    """The record's lines (``<crc32> <size> <sha256 or ->  <name>``) as {name: entry};
    {} if there is none; lines of another form are left out."""
    data = read_trusted(path)
    out = {}
    for line in (data or b"").decode("ascii", "replace").splitlines():
        m = _RECORD.fullmatch(line)
        if m:
            sha = m[3] if m[3] != "-" else ""
            out[m[4]] = _Entry(int(m[1], 16), int(m[2]), sha)
    return out


def _write_record(path: Path, entries: dict[str, _Entry]) -> None:
    lines = (f"{c:08x} {n} {d or '-'}  {name}\n" for name, (c, n, d) in sorted(entries.items()))
    write_atomic(path, "".join(lines).encode())


def _folder() -> Path:
    """The private cache folder; a private temporary one for this process if the cache
    belongs to someone else (said once)."""
    global _tmp_folder
    try:
        return private_folder(cache_dir(), top=cache_root())
    except UntrustedCacheError as exc:
        if _tmp_folder is None:
            _tmp_folder = Path(tempfile.mkdtemp(prefix="flypend-mavlink-"))  # 0700
            atexit.register(shutil.rmtree, _tmp_folder, True)
            _log.warning(
                "flypend: %s: the MAVLink dialect is generated in %s for this process "
                "(set FLYPEND_CACHE to a folder of your own)",
                exc,
                _tmp_folder,
            )
        return _tmp_folder
    except OSError as exc:
        raise OSError(
            f"cannot write the generated MAVLink dialect to {cache_dir()} ({exc}); "
            "set FLYPEND_CACHE to a writable directory"
        ) from exc


def _source(
    xml: Path, target: Path, *, full: bool = False
) -> tuple[bytes | None, dict[str, _Entry]]:
    """The record, and the generated source if it has the recorded size (with
    ``full``: read, and its size, CRC-32 and SHA-256 the recorded ones), else generated
    now (also if it is not the user's). Without ``full`` the source is not read (None):
    it runs only through a compile, which asks for ``full``."""
    record_path = target.with_suffix(".record")
    try:
        record = _read_record(record_path)
        if full:
            source = read_trusted(target)
            found = source is not None
        else:
            st, source = stat_trusted(target), None
            found = st is not None
    except UntrustedCacheError as exc:
        _log.warning("flypend: %s: not used; the MAVLink dialect is generated again", exc)
        record, found = {}, False
    if found:
        entry = record.get(target.name)
        if entry is not None:
            if not full and entry.size == st.st_size:
                return None, record
            if full and entry.matches(source) and entry.sha256 == _sha256(source):
                return source, record
        _log.warning(
            "flypend: %s does not match its record in %s: not used; generated again",
            target,
            record_path.name,
        )
    try:
        _generate(xml, target)
    except OSError as exc:
        raise OSError(
            f"cannot write the generated MAVLink dialect to {target.parent} ({exc}); "
            "set FLYPEND_CACHE to a writable directory"
        ) from exc
    source = read_trusted(target)
    if source is None:
        raise OSError(f"the generated MAVLink dialect {target} vanished")
    record = {target.name: _Entry.of(source, sha256=True)}  # the old bytecode is not trusted
    _write_record(record_path, record)
    return source, record


def _pyc_header(source: bytes) -> bytes:
    """The header of a checked-hash pyc of ``source`` (PEP 552), as ``py_compile``
    writes it with ``PycInvalidationMode.CHECKED_HASH``: magic, flags (hash-based,
    check source), the source's hash."""
    return importlib.util.MAGIC_NUMBER + _PYC_FLAGS + importlib.util.source_hash(source)


_PYC_FLAGS = (0b11).to_bytes(4, "little")


def _cfile(target: Path) -> tuple[Path, str]:
    cfile = Path(importlib.util.cache_from_source(str(target)))
    return cfile, f"{cfile.parent.name}/{cfile.name}"


def _bytecode(target: Path, record: dict[str, _Entry]) -> CodeType | None:
    """The code in ``target``'s bytecode if its size and CRC-32 are the recorded ones
    (recorded when it was compiled from the source the record holds) and it is a pyc
    of this Python's; else None."""
    cfile, rel = _cfile(target)
    try:
        pyc = read_trusted(cfile)
    except UntrustedCacheError as exc:
        _log.warning("flypend: %s: not used; compiled again", exc)
        return None
    if pyc is None:
        return None
    entry = record.get(rel)
    ours = pyc[:8] == importlib.util.MAGIC_NUMBER + _PYC_FLAGS
    if entry is not None and ours and entry.matches(pyc):
        return marshal.loads(memoryview(pyc)[16:])
    _log.warning("flypend: %s does not match its record: not used; compiled again", cfile)
    return None


def _compile(target: Path, source: bytes, record: dict[str, _Entry]) -> CodeType:
    """The code of ``source``, compiled, and its bytecode written and recorded (even
    where ``PYTHONDONTWRITEBYTECODE`` is set: compiling costs about 0.25 s)."""
    cfile, rel = _cfile(target)
    code = compile(source, str(target), "exec", dont_inherit=True)
    data = _pyc_header(source) + marshal.dumps(code)
    with contextlib.suppress(OSError):  # an unwritable folder only costs the compile
        private_folder(cfile.parent)
        write_atomic(cfile, data)
        entries = {**record, rel: _Entry.of(data, sha256=False)}
        _write_record(target.with_suffix(".record"), entries)
    return code


def load(xml: Path = DIALECT_XML) -> ModuleType:
    """Generate (if needed) and import the dialect module for ``xml``.

    The bytecode runs only if its size and CRC-32 are the ones the record
    (``<name>.record``) got when it was compiled from the source recorded there; the
    source must have its recorded size, and is compiled only if its size, CRC-32 and
    SHA-256 are the recorded ones. All must be the user's (:mod:`.cache`). Anything
    else is generated or compiled again, and said so on the log.

    Returns
    -------
    module
        The mavgen output: ``MAVLink``, the ``MAVLink_*_message`` classes, enums.
    """
    folder = _folder()
    stem = f"{xml.stem}_v20_{_key(xml, folder)}"
    name = f"flypend_mavlink_{stem}"
    target = folder / f"{stem}.py"
    _, record = _source(xml, target)
    if name in sys.modules:
        return sys.modules[name]
    code = _bytecode(target, record)
    if code is None:  # compiled only from a source whose SHA-256 is the recorded one
        source, record = _source(xml, target, full=True)
        assert source is not None
        code = _compile(target, source, record)
    spec = importlib.machinery.ModuleSpec(name, None, origin=str(target))
    spec.has_location = True
    spec.cached = str(_cfile(target)[0])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        exec(code, mod.__dict__)  # the verified code only
    except BaseException:
        del sys.modules[name]
        raise
    if mod.WIRE_PROTOCOL_VERSION != "2.0":
        raise ImportError(f"{target} is not MAVLink 2 code")
    return mod


def mavlink() -> ModuleType:
    """The flypend dialect module (generated once per process, cached on disk)."""
    global _module
    if _module is None:
        _module = load()
    return _module
