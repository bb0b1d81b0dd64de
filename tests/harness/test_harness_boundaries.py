"""harness/ holds no MAVLink byte knowledge: it imports no pymavlink, and reaches the
generated dialect and the fast wire layouts only through link/'s API."""

from __future__ import annotations

from pathlib import Path

from importgraph import imports as _imports

import flypend.harness

HARNESS = Path(flypend.harness.__file__).parent
FORBIDDEN = ("pymavlink", "flypend.link.dialect", "flypend.link._wire")


def test_the_harness_imports_no_pymavlink_anywhere():
    files = sorted(HARNESS.rglob("*.py"))  # sub-packages too
    assert len(files) >= 20
    for f in files:
        bad = {n for n in _imports(f) if n.startswith(FORBIDDEN)}
        assert not bad, f"{f.relative_to(HARNESS)} imports {sorted(bad)}"


def test_the_check_sees_each_import_form(tmp_path):
    src = tmp_path / "x.py"
    src.write_text(
        "import pymavlink.mavutil\n"
        "from pymavlink import mavutil\n"
        "from flypend.link import dialect\n"
    )
    got = {n for n in _imports(src) if n.startswith(FORBIDDEN)}
    assert got == {"pymavlink.mavutil", "pymavlink", "flypend.link.dialect"}


#: What opens sockets: only link/transport.py may import these.
SOCKET_MODULES = ("socket", "socketserver", "asyncio", "ssl")


def test_sockets_live_only_in_link_transport():
    """harness/ (and fmu/, whose tools build and check the FMU) open no socket: their
    ports, probes and free-port look-ups are link/transport.py's."""
    import flypend.fmu

    files = sorted(HARNESS.rglob("*.py")) + sorted(Path(flypend.fmu.__file__).parent.glob("*.py"))
    found = {}
    for f in files:
        bad = {n for n in _imports(f) if n.split(".")[0] in SOCKET_MODULES}
        if bad:
            found[str(f)] = sorted(bad)
    assert not found, f"sockets outside link/transport.py: {found}"
