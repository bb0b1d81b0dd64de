"""Not a test: flypend's modules and what each one imports, read from the source.

Every ``import`` and ``from ... import`` anywhere in a file counts (module level, inside a
function, under a condition), and relative imports are resolved to absolute module names in
the file's package, so ``from ..harness import x`` in link/ is ``flypend.harness.x``. The
boundary tests, the private-name test and the import-cycle test read imports only from here.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from locations import REPO

#: The installed packages and their folders (pyproject.toml's ``package-dir``).
AREAS = ("fmu", "controllers", "link", "harness")


@cache
def _roots() -> tuple[tuple[Path, str], ...]:
    """Each area's folder: in this checkout, and where flypend is installed (``pip
    install .`` copies the sources into site-packages/flypend/AREA)."""
    import importlib

    out = [(REPO / area, area) for area in AREAS]
    for area in AREAS:
        mod = importlib.import_module(f"flypend.{area}")
        out.append((Path(mod.__file__).resolve().parent, area))
    return tuple(out)


def module_name(path: Path) -> str:
    """The absolute module name of a flypend source file (``harness/cli/main.py`` ->
    ``flypend.harness.cli.main``; a package's ``__init__.py`` -> the package), in this
    checkout or in the installed package."""
    path = path.resolve()
    for root, area in _roots():
        if path.is_relative_to(root):
            parts = [area, *path.relative_to(root).with_suffix("").parts]
            break
    else:
        raise ValueError(f"{path} is not in a flypend package")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["flypend", *parts])


@cache
def modules() -> dict[str, Path]:
    """Every flypend Python module by absolute name (packages under their ``__init__.py``;
    harness/viz/ is a namespace package, without one)."""
    return {module_name(f): f for area in AREAS for f in sorted((REPO / area).rglob("*.py"))}


def is_module(name: str) -> bool:
    """Whether ``name`` is a flypend module or package (a C extension such as
    ``flypend.controllers._kernels`` too: it has a ``.c`` source beside the modules)."""
    if name in modules():
        return True
    parts = name.split(".")
    if len(parts) < 3 or parts[0] != "flypend" or parts[1] not in AREAS:
        return False
    return REPO.joinpath(*parts[1:-1], f"{parts[-1]}.c").exists()


@dataclass(frozen=True)
class Import:
    """One imported name: ``module`` is the absolute module the statement reads from (for
    ``import a.b``, ``a.b``); ``name`` the name taken from it (``None`` for ``import a.b``);
    ``target`` the module the statement loads (``module.name`` when that is a module)."""

    module: str
    name: str | None
    line: int
    asname: str | None = None

    @property
    def local(self) -> str:
        """The name the statement binds in the importing module."""
        if self.asname is not None:
            return self.asname
        return self.name if self.name is not None else self.module.split(".")[0]

    @property
    def target(self) -> str:
        if self.name is not None and is_module(f"{self.module}.{self.name}"):
            return f"{self.module}.{self.name}"
        return self.module


def _package(path: Path) -> list[str]:
    """The package a file's relative imports start from, as name parts."""
    name = module_name(path).split(".")
    return name if path.name == "__init__.py" else name[:-1]


def import_list(path: Path, package: str | None = None) -> list[Import]:
    """Every import in ``path``, relative ones resolved in ``package`` (default: the file's
    own package; a file outside flypend, such as a test's scratch file, needs it given)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [Import(a.name, None, node.lineno, a.asname) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else _package(path)
                if node.level - 1 >= len(base):
                    raise ValueError(f"{path}:{node.lineno}: relative import beyond the top")
                parts = base[: len(base) - (node.level - 1)]
                module = ".".join(parts + ([node.module] if node.module else []))
            else:
                module = node.module
            out += [Import(module, a.name, node.lineno, a.asname) for a in node.names]
    return out


def imports(path: Path, package: str | None = None) -> set[str]:
    """Absolute names of the modules ``path`` imports: for ``from m import n`` ``m``, and
    ``m.n`` too when that is a flypend module (so ``from . import dialect`` in link/ is
    ``flypend.link`` and ``flypend.link.dialect``)."""
    names = set()
    for imp in import_list(path, package):
        names.add(imp.module)
        names.add(imp.target)
    return names


def graph(files: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """The import graph: each module (default: all of flypend's) to the flypend modules it
    imports anywhere in its file (a function-level import too). A package's own
    ``__init__`` counts only where it is imported by name, not as the parent every
    submodule's import runs first (that edge is Python's, and no cycle of the code)."""
    files = modules() if files is None else files
    out = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        targets = {imp.target for imp in import_list(path, package)}
        out[name] = {t for t in targets if t.startswith("flypend.") and t != name}
    return out


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each a set of modules
    that import one another round), and the modules that import themselves; sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(edges):
        if root in index:
            continue
        # iterative Tarjan: (node, iterator over its successors)
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, successors = work[-1]
            for w in successors:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1 or v in edges.get(v, ()):
                        found.append(sorted(comp))
    return sorted(found)
