"""link/ imports only what its README allows; sockets only in transport.py."""

from __future__ import annotations

import ast
from pathlib import Path

import flypend.link

LINK = Path(flypend.link.__file__).parent
FORBIDDEN = ("flypend.fmu", "flypend.controllers", "flypend.harness", "fmpy")


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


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
