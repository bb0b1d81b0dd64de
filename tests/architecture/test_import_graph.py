"""flypend's modules import no cycle and use no other module's private names.

The import graph counts every import in a file, a function-level one too (an import
moved into a function hides a cycle from Python, not from the design). A private name
(one leading underscore) belongs to its module: another module may not import it
(``from m import _x``), reach it through the module (``m._x``), or reach a private
attribute that only another module defines (``side._event``, ``obs._x``). A private
*module* (``link/_wire.py``, ``controllers/_kernels``) is its package's: its siblings
import it, nobody else.

The attribute check knows no types: ``x._y`` counts when ``_y`` is defined only in other
modules, so a module that defines a ``_y`` of its own may still reach another class's.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

from importgraph import cycles, graph, import_list, is_module, modules


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _package(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rsplit(".", 1)[0]


def _private_imports(name: str, path: Path) -> list[str]:
    """``line: what`` for each import in ``path`` of another module's private name, or of
    a private module from outside its package."""
    own = _package(name, path)
    found = []
    for imp in import_list(path, own):
        if not imp.target.startswith("flypend."):
            continue
        parts = imp.target.split(".")
        # a private module anywhere on the path, imported from outside its package
        for i, part in enumerate(parts[1:], 1):
            if _is_private(part) and is_module(".".join(parts[: i + 1])):
                if ".".join(parts[:i]) != own:
                    found.append(f"{imp.line}: {imp.target} (a private module of another package)")
        if imp.name is not None and _is_private(imp.name) and imp.target == imp.module:
            found.append(f"{imp.line}: from {imp.module} import {imp.name}")
    return found


def _defined_private(tree: ast.AST) -> set[str]:
    """The private names a module defines: functions, classes, assigned names and
    attributes (``self._x = ...``)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
    return {n for n in names if _is_private(n)}


def _module_aliases(path: Path, package: str) -> dict[str, str]:
    """Local names bound to a flypend module by an import (``from flypend.link import
    frames as _f`` binds ``_f``; ``import flypend.harness.results`` is reached dotted),
    the module each is."""
    out = {}
    for imp in import_list(path, package):
        if imp.target.startswith("flypend.") and is_module(imp.target):
            local = imp.module if imp.name is None and imp.asname is None else imp.local
            out[local] = imp.target
    return out


def _dotted(node: ast.expr) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        return ".".join([node.id, *reversed(parts)])
    return None


def private_uses(files: dict[str, Path]) -> dict[str, list[str]]:
    """For each module of ``files``, ``line: what`` of each private name of another
    flypend module it uses."""
    trees = {name: ast.parse(path.read_text()) for name, path in modules().items()}
    trees |= {name: ast.parse(path.read_text()) for name, path in files.items()}
    owners: dict[str, set[str]] = defaultdict(set)
    for name, tree in trees.items():
        for attr in _defined_private(tree):
            owners[attr].add(name)
    out = {}
    for name, path in files.items():
        tree = trees[name]
        found = _private_imports(name, path)
        aliases = _module_aliases(path, _package(name, path))
        for node in ast.walk(tree):
            if not isinstance(node, ast.Attribute) or not _is_private(node.attr):
                continue
            base = node.value
            dotted = _dotted(base)
            module = aliases.get(dotted) if dotted else None
            if module is None and dotted in modules():
                module = dotted
            if module is not None:
                if module != name:
                    found.append(f"{node.lineno}: {module}.{node.attr}")
                continue
            if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
            if isinstance(base, ast.Call) and getattr(base.func, "id", None) == "super":
                continue
            others = owners.get(node.attr, set()) - {name}
            if others and name not in owners.get(node.attr, set()):
                found.append(f"{node.lineno}: {ast.unparse(node)} (private to {sorted(others)})")
        if found:
            out[name] = sorted(found, key=lambda s: int(s.split(":")[0]))
    return out


def test_flypend_has_no_import_cycle():
    edges = graph()
    assert len(edges) >= 110
    assert "flypend.harness.viz.recorder" in edges  # the namespace package's modules too
    assert not cycles(edges), f"import cycles: {cycles(edges)}"


def test_the_cycle_check_finds_cycles_hidden_in_functions(tmp_path):
    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text("import flypend.x.b\n")
    b.write_text("def late():\n    from flypend.x import c\n")
    c.write_text("from flypend.x.a import thing\n")
    files = {"flypend.x.a": a, "flypend.x.b": b, "flypend.x.c": c}
    edges = graph(files)
    assert edges["flypend.x.b"] == {"flypend.x"}  # flypend.x.c is no module of flypend's
    edges["flypend.x.b"] = {"flypend.x.c"}  # as it would be were c a module
    assert cycles(edges) == [["flypend.x.a", "flypend.x.b", "flypend.x.c"]]
    assert cycles({"m": {"m"}, "n": {"m"}}) == [["m"]]
    assert cycles({"m": {"n"}, "n": set()}) == []


def test_no_module_uses_another_modules_private_names():
    files = modules()
    assert len(files) >= 110
    found = private_uses(files)
    assert not found, f"private names used across modules: {found}"


def test_the_private_name_check_sees_each_form(tmp_path):
    src = tmp_path / "check.py"
    src.write_text(
        "from flypend.harness.cosim.master import Simulation, _est_values\n"
        "from flypend.link import _wire\n"
        "from flypend.link import frames as _f\n"
        "import flypend.harness.results\n"
        "from . import master\n"
        "def f(side, obs):\n"
        "    side._ipos_unused = 1\n"
        "    _f._private\n"
        "    master._ERROR_COLUMNS\n"
        "    flypend.harness.results._tmp_path\n"
        "    obs._hist_t\n"
        "    self._hist_t\n"
    )
    found = private_uses({"flypend.harness.cosim.check": src})["flypend.harness.cosim.check"]
    assert found == [
        "1: from flypend.harness.cosim.master import _est_values",
        "2: flypend.link._wire (a private module of another package)",
        "8: flypend.link.frames._private",
        "9: flypend.harness.cosim.master._ERROR_COLUMNS",
        "10: flypend.harness.results._tmp_path",
        "11: obs._hist_t (private to ['flypend.controllers.observer'])",
    ]
