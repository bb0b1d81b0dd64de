"""The methods of flypend's dataclasses from the cache of their compiled code
(:mod:`flypend.harness.core.dataclass_cache`) are those ``dataclasses`` compiles: the
same code objects, annotations and defaults; nothing is written without bytecode; a
damaged table is ignored; other packages' dataclasses are left alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from flypend.harness.core import dataclass_cache

#: Prints {class: {method: marshalled code, annotations, defaults}} for the dataclasses of
#: flypend run's path, made with the cache installed (argv[1] == "1") or without it.
_PROBE = textwrap.dedent(
    """
    import dataclasses, json, marshal, sys
    if sys.argv[1] == "1":
        from flypend.harness.core import dataclass_cache
        dataclass_cache.install()
    import flypend.harness.scenario, flypend.harness.cosim.master, flypend.harness.results
    import flypend.harness.cli.options, flypend.harness.viz.recorder
    out = {}
    for name, mod in sorted(sys.modules.items()):
        if not name.startswith("flypend."):
            continue
        for cls in vars(mod).values():
            if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
                continue
            if cls.__module__ != name:
                continue
            row = {}
            for meth in ("__init__", "__repr__", "__eq__", "__hash__", "__setattr__",
                         "__delattr__"):
                fn = cls.__dict__.get(meth)
                code = getattr(fn, "__code__", None)
                if code is not None:
                    row[meth] = [marshal.dumps(code).hex(), repr(fn.__annotations__),
                                 repr(fn.__defaults__), repr(fn.__kwdefaults__), fn.__qualname__]
            out[f"{name}.{cls.__qualname__}"] = row
    print(json.dumps(out))
    """
)


def _env(prefix, **extra):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPYCACHEPREFIX": str(prefix), **extra}


def _probe(cached: bool, env: dict) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, "1" if cached else "0"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


def _tables(prefix) -> list:
    return sorted(p for p in prefix.rglob(f"*{dataclass_cache._SUFFIX}"))


def test_the_cached_methods_are_the_compiled_ones(tmp_path):
    env = _env(tmp_path / "pyc")
    plain = _probe(False, env)
    assert len(plain) >= 40 and all(plain.values())
    assert _tables(tmp_path) == []
    cold = _probe(True, env)  # compiles and writes the tables at exit
    tables = _tables(tmp_path)
    assert len(tables) >= 15
    stamps = {p: p.stat().st_mtime_ns for p in tables}
    warm = _probe(True, env)  # runs the cached code
    assert plain == cold == warm
    assert {p: p.stat().st_mtime_ns for p in _tables(tmp_path)} == stamps  # nothing new


def test_nothing_is_written_without_bytecode(tmp_path):
    env = _env(tmp_path / "pyc", PYTHONDONTWRITEBYTECODE="1")
    _probe(True, env)
    assert _tables(tmp_path) == []


@pytest.mark.parametrize(
    "damage",
    [b"", b"junk", None, "other magic"],
    ids=["empty", "junk", "cut short", "other magic"],
)
def test_a_damaged_table_is_ignored_and_written_again(tmp_path, damage):
    env = _env(tmp_path / "pyc")
    plain = _probe(False, env)
    _probe(True, env)
    tables = _tables(tmp_path)
    for p in tables:
        data = p.read_bytes()
        if damage is None:
            p.write_bytes(data[: len(data) // 2])
        elif damage == "other magic":
            p.write_bytes(b"\0\0\0\0" + data[4:])
        else:
            p.write_bytes(damage)
    assert _probe(True, env) == plain
    assert all(len(p.read_bytes()) > 100 for p in tables)  # whole again
    assert _probe(True, env) == plain


def test_a_table_of_wrong_entries_gives_none_of_them(tmp_path):
    import marshal

    path = tmp_path / "t.dataclasses"
    good = compile("x = 1", "<string>", "exec")
    table = {"a": good, "b": "not code", 3: good}
    path.write_bytes(dataclass_cache._MAGIC + marshal.dumps(table))
    assert dataclass_cache._read(str(path)) == {"a": good}
    path.write_bytes(dataclass_cache._MAGIC + marshal.dumps([good]))
    assert dataclass_cache._read(str(path)) == {}


def test_other_packages_dataclasses_and_other_execs_are_left_alone(tmp_path):
    code = textwrap.dedent(
        """
        import dataclasses, sys
        from flypend.harness.core import dataclass_cache
        dataclass_cache.install()
        @dataclasses.dataclass(frozen=True)
        class Mine:
            a: int = 1
        assert Mine() == Mine() and repr(Mine(2)) == "Mine(a=2)"
        assert dataclass_cache._tables == {}, dataclass_cache._tables
        ns = {"__name__": "flypend.fake"}
        dataclasses.exec(compile("y = 2", "<x>", "exec"), ns)
        assert ns["y"] == 2 and dataclass_cache._tables == {}
        """
    )
    env = _env(tmp_path / "pyc")
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    assert _tables(tmp_path) == []


def test_the_table_sits_beside_the_modules_bytecode():
    import importlib.util

    f = "/x/y/params.py"
    assert dataclass_cache.cache_path(f) == importlib.util.cache_from_source(f) + ".dataclasses"


def test_flypend_makes_its_classes_through_the_cache_from_its_command_line_on(tmp_path):
    code = textwrap.dedent(
        """
        import dataclasses
        from flypend.harness.cli.main import parse_command_line
        from flypend.harness.core import dataclass_cache
        parse_command_line(["run", "circle", "--no-figures", "--quiet"])
        assert dataclasses.exec is dataclass_cache._exec
        made = set(dataclass_cache._tables)
        assert {"flypend.controllers.params", "flypend.harness.scenario",
                "flypend.link.radio", "flypend.harness.cli.options"} <= made, made
        """
    )
    subprocess.run([sys.executable, "-c", code], env=_env(tmp_path / "pyc"), check=True)
