"""The flypend MAVLink 2 dialect, generated from ``link/flypend.xml`` by pymavlink's mavgen.

The XML includes ``common.xml``; this module finds it (and what it includes) among
the XML files shipped with the installed pymavlink, copies them next to a copy of
``flypend.xml`` in a temporary directory, runs mavgen (Python3, wire protocol 2.0)
and moves the result atomically into a cache directory:

    ``$FLYPEND_CACHE/mavlink/flypend_v20_<hash>.py`` (default ``~/.cache/flypend``)

``<hash>`` covers the bytes of every XML involved and the pymavlink version, so a
changed dialect or pymavlink regenerates and a stale file is never used. Its
bytecode is written beside it (``__pycache__``, by :mod:`py_compile`) even where
``PYTHONDONTWRITEBYTECODE`` is set: compiling the 1.8 MB source costs about 0.25 s
of every process's start-up, executing the compiled code about 0.02 s. The
package directory is never written (it may be read-only). The generated code is
never edited by hand and never committed.

Message ids
-----------
``PENDULUM_MARKER`` has id :data:`PENDULUM_MARKER_ID` = 48100, unused by every XML
shipped with pymavlink 2.4.50 (common, ardupilotmega, all, ...).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import py_compile
import re
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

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
_module: ModuleType | None = None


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
    root = os.environ.get("FLYPEND_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "flypend"
    )
    return Path(root) / "mavlink"


def dialect_hash(xml: Path = DIALECT_XML) -> str:
    """SHA-256 (first 16 hex digits) of the dialect XML, its includes and pymavlink's version."""
    import pymavlink

    h = hashlib.sha256()
    h.update(getattr(pymavlink, "__version__", "unknown").encode())
    for f in [xml, *_collect_includes(xml, _pymavlink_xml_dir())]:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _generate(xml: Path, target: Path) -> None:
    from pymavlink.generator import mavgen

    target.parent.mkdir(parents=True, exist_ok=True)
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
        os.replace(out, target)  # atomic on one filesystem: readers never see a partial file


def _write_bytecode(target: Path, *, force: bool = False) -> None:
    """Write the bytecode of ``target`` where the import system reads it, if missing
    (or ``force``: a newly generated source).

    The import system reads bytecode whatever ``sys.dont_write_bytecode`` says, and
    checks it against the source's time stamp and size. A folder that cannot be
    written only costs the compile.
    """
    cfile = importlib.util.cache_from_source(str(target))
    if not force and os.path.isfile(cfile):
        return
    with contextlib.suppress(OSError, py_compile.PyCompileError):
        py_compile.compile(str(target), cfile=cfile, doraise=True)  # atomic write


def load(xml: Path = DIALECT_XML) -> ModuleType:
    """Generate (if needed) and import the dialect module for ``xml``.

    Returns
    -------
    module
        The mavgen output: ``MAVLink``, the ``MAVLink_*_message`` classes, enums.
    """
    target = cache_dir() / f"{xml.stem}_v20_{dialect_hash(xml)}.py"
    generated = not target.is_file()
    if generated:
        try:
            _generate(xml, target)
        except OSError as e:
            raise OSError(
                f"cannot write the generated MAVLink dialect to {target.parent} ({e}); "
                "set FLYPEND_CACHE to a writable directory"
            ) from e
    name = f"flypend_mavlink_{target.stem}"
    if name in sys.modules:
        return sys.modules[name]
    _write_bytecode(target, force=generated)
    spec = importlib.util.spec_from_file_location(name, target)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import generated dialect {target}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    if mod.WIRE_PROTOCOL_VERSION != "2.0":
        raise ImportError(f"{target} is not MAVLink 2 code")
    return mod


def mavlink() -> ModuleType:
    """The flypend dialect module (generated once per process, cached on disk)."""
    global _module
    if _module is None:
        _module = load()
    return _module
