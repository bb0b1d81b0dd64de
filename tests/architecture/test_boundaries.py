"""Each area imports only what its README allows: controllers/, fmu/, harness/nodes/,
and the CLI's command modules and the sweep modules among themselves."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

from importgraph import imports as _imports

import flypend.controllers
import flypend.fmu
import flypend.harness

CONTROLLERS = Path(flypend.controllers.__file__).parent
FMU = Path(flypend.fmu.__file__).parent
HARNESS = Path(flypend.harness.__file__).parent


def _loaded_after(imports: list[str]) -> set[str]:
    """The modules a fresh interpreter has loaded after ``imports``."""
    code = ";".join(f"import {m}" for m in imports) + ";import sys;print(*sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_controllers_import_no_fmpy_socket_link_or_harness():
    files = sorted(CONTROLLERS.glob("*.py"))
    assert len(files) >= 15
    forbidden = ("fmpy", "socket", "select", "flypend.harness", "flypend.link")
    for f in files:
        bad = {n for n in _imports(f) if n.split(".")[0] in forbidden or n.startswith(forbidden)}
        assert not bad, f"controllers/{f.name} imports {bad}"
    mods = [f"flypend.controllers.{f.stem}" for f in files if f.stem != "__init__"]
    loaded = _loaded_after(mods)
    assert not {m for m in loaded if m.startswith(("fmpy", "flypend.harness", "flypend.link"))}


def test_fmu_imports_the_standard_library_and_each_tool_only_where_its_readme_says():
    allowed = {"build.py": {"fmpy"}, "bench.py": {"fmpy"}, "derive.py": {"sympy"}}
    allowed["derive_flat.py"] = {"sympy"}
    files = sorted(FMU.glob("*.py"))
    assert {"spec.py", "build.py"} <= {f.name for f in files}
    for f in files:
        for name in _imports(f):
            top = name.split(".")[0]
            if name.startswith("flypend."):
                assert name.startswith("flypend.fmu"), f"fmu/{f.name} imports {name}"
            elif top not in sys.stdlib_module_names:
                assert top in allowed.get(f.name, set()), f"fmu/{f.name} imports {name}"


def test_harness_nodes_are_clock_free_and_know_no_fmu_or_socket():
    files = sorted((HARNESS / "nodes").glob("*.py"))
    assert {f.name for f in files} >= {"vehicle.py", "ground.py", "sensors.py", "recording.py"}
    forbidden = ("fmpy", "socket", "select", "time", "threading", "asyncio")
    for f in files:
        for name in _imports(f):
            assert name.split(".")[0] not in forbidden, f"nodes/{f.name} imports {name}"
            if name.startswith("flypend.harness"):
                assert name.startswith("flypend.harness.nodes"), f"nodes/{f.name}: {name}"
    loaded = _loaded_after([f"flypend.harness.nodes.{f.stem}" for f in files])
    assert not {m for m in loaded if m.startswith(("fmpy", "flypend.harness.core"))}


def test_the_cli_lists_every_command_and_commands_share_only_the_options_module():
    from flypend.harness.cli import main

    cli = HARNESS / "cli"
    commands = {f.stem for f in cli.glob("*.py")} - {"__init__", "main", "options"}
    assert {m.__name__.rsplit(".", 1)[1] for m in main.COMMANDS} == commands
    for name in commands:
        for imp in _imports(cli / f"{name}.py"):
            if imp.startswith("flypend.harness.cli"):
                assert imp == "flypend.harness.cli.options", f"cli/{name}.py imports {imp}"


def test_the_sweep_modules_import_no_cycle():
    sweeps = HARNESS / "sweeps"
    for name in ("config", "store", "stats", "plots"):
        imps = _imports(sweeps / f"{name}.py")
        for later in ("flypend.harness.sweeps.sweep", "flypend.harness.sweeps.bench"):
            assert later not in imps, f"sweeps/{name}.py imports {later}"


#: Which harness sub-packages each may import (besides itself, ``scenario`` and ``results``),
#: as their READMEs say.
HARNESS_LAYERS = {
    "nodes": set(),
    "core": {"nodes"},
    "figures": set(),
    "cosim": {"core", "nodes", "figures"},
    "live": {"core", "nodes"},
    "sweeps": {"cosim", "core"},
    "experiments": {"cosim", "sweeps"},
    "viz": {"cosim", "core", "nodes"},
}


def test_harness_sub_packages_import_only_the_layers_below():
    for pkg, allowed in HARNESS_LAYERS.items():
        for f in sorted((HARNESS / pkg).glob("*.py")):
            for name in _imports(f):
                parts = name.split(".")
                if parts[:2] != ["flypend", "harness"] or len(parts) < 3:
                    continue
                sub = parts[2]
                ok = sub in allowed | {pkg, "scenario", "results"}
                assert ok, f"harness/{pkg}/{f.name} imports {name}"


#: Names that say "a MAVLink id or constant" (``MAV_*``, ``MSGID_*``, an autopilot's custom
#: mode) or "a table of an autopilot's modes".
_MAVLINK_NAME = re.compile(
    r"^_?(MAV|MAVLINK|MSGID)_|^_?(PX4|ARDUPILOT|ARDUCOPTER|COPTER)_(CUSTOM|MAIN|SUB|MODE)"
    r"|_(MODES|MODE_NAMES|MSGID)$"
)


def _int_to_name_table(value: ast.expr | None) -> bool:
    """A dict literal from three or more integers to upper-case names: an enum's table."""
    if not isinstance(value, ast.Dict) or len(value.keys) < 3:
        return False
    keys = all(isinstance(k, ast.Constant) and type(k.value) is int for k in value.keys)
    names = all(
        isinstance(v, ast.Constant) and isinstance(v.value, str) and _ENUM_NAME.fullmatch(v.value)
        for v in value.values
    )
    return keys and names


_ENUM_NAME = re.compile(r"[A-Z][A-Z0-9_.]*")


def mavlink_definitions(path: Path) -> list[str]:
    """``line: name`` of each assignment in ``path`` that defines a MAVLink constant or a
    mode table (any scope: module, class or function)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
            names += [n.attr for t in targets for n in ast.walk(t) if isinstance(n, ast.Attribute)]
            bad = [n for n in names if _MAVLINK_NAME.search(n) and n.isupper()]
            if _int_to_name_table(node.value):
                bad.append(f"{names[0] if names else '?'} (a table of names by number)")
            found += [(node.lineno, n) for n in bad]
    return [f"{line}: {n}" for line, n in sorted(found)]


def test_mavlink_constants_and_mode_tables_live_only_in_link():
    files = sorted(HARNESS.rglob("*.py")) + sorted(CONTROLLERS.glob("*.py"))
    assert len(files) >= 80
    found = {str(f.relative_to(HARNESS.parent)): mavlink_definitions(f) for f in files}
    found = {name: defs for name, defs in found.items() if defs}
    assert not found, f"MAVLink constants or mode tables outside link/: {found}"


def test_the_mavlink_check_sees_each_kind_of_definition(tmp_path):
    src = tmp_path / "x.py"
    src.write_text(
        "MAV_TYPE_GCS = 6\n"
        "_MSGID_X: int = 49\n"
        "PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND = 4, 6\n"
        "_ARDUCOPTER_MODES = {0: 'STABILIZE', 20: 'GUIDED_NOGPS'}\n"
        "_LANDED = {0: 'UNDEFINED', 1: 'ON_GROUND', 2: 'IN_AIR'}\n"
        "class A:\n"
        "    def f(self):\n"
        "        self.MAV_CMD_X = 31010\n"
        "EXIT_CODES = {'stopped': 0, 'error': 1, 'lost': 2}\n"
        "_D_MODE = 3\n"
        "OFFBOARD_MODES = {'px4': 1}\n"
        "PX4_SOCKET = '/tmp/px4-sock-{}'\n"
        "_ARDUCOPTER_PARAMS = ('a.parm',)\n"
    )
    assert mavlink_definitions(src) == [
        "1: MAV_TYPE_GCS",
        "2: _MSGID_X",
        "3: PX4_MAIN_AUTO",
        "3: PX4_SUB_AUTO_LAND",
        "4: _ARDUCOPTER_MODES",
        "5: _LANDED (a table of names by number)",
        "8: MAV_CMD_X",
        "11: OFFBOARD_MODES",
    ]
