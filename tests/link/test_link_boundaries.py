"""link/ imports only what its README allows; sockets only in transport.py."""

from __future__ import annotations

from pathlib import Path

from importgraph import imports as _imports

import flypend.link

LINK = Path(flypend.link.__file__).parent
FORBIDDEN = ("flypend.fmu", "flypend.controllers", "flypend.harness", "fmpy")


def test_link_imports_no_other_project_area_and_no_fmpy():
    files = sorted(LINK.glob("*.py"))
    assert len(files) >= 9
    for f in files:
        bad = {n for n in _imports(f) if n.startswith(FORBIDDEN)}
        assert not bad, f"{f.name} imports {bad}"


def test_only_the_transport_module_touches_sockets():
    for f in sorted(LINK.glob("*.py")):
        uses = {"socket", "select", "threading"} & _imports(f)
        if f.name != "transport.py":
            assert not uses, f"{f.name} imports {uses}"


def test_the_check_resolves_relative_imports(tmp_path):
    src = tmp_path / "x.py"
    src.write_text(
        "from . import dialect\n"
        "from .codec import LinkEnd\n"
        "def late():\n"
        "    from ..harness import results\n"
        "    from ..harness.cosim.master import run\n"
    )
    got = _imports(src, package="flypend.link")
    assert got == {
        "flypend.link",
        "flypend.link.dialect",
        "flypend.link.codec",
        "flypend.harness",
        "flypend.harness.results",
        "flypend.harness.cosim.master",
    }
    assert {n for n in got if n.startswith(FORBIDDEN)} == {
        "flypend.harness",
        "flypend.harness.results",
        "flypend.harness.cosim.master",
    }
