"""Every option of every ``flypend`` command refuses a bad value while the command
line is parsed, so before any process, socket, FMU or flight starts: one line on
stderr, exit code 2, no traceback. The bad values are each option's type's own
(``bad_values``, harness/cli/options.py), so an option added later is tried as soon
as it has a type from there, and one without such a type fails here. The README's
Commands table is checked against the same argparse tree (python-control checks its
docstrings against its signatures the same way)."""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import threading

import pytest
from locations import REPO

from flypend.harness.cli.main import COMMANDS, build_parser

PARSER = build_parser()
README = REPO / "README.md"


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """``(path, parser)`` of every command that runs: the leaves of the tree."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for a in subs:
        for name, sub in a.choices.items():
            yield from _leaves(sub, (*path, name))


def _valued(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The actions that take a value (options with one, positionals)."""
    skip = (argparse._SubParsersAction, argparse._HelpAction, argparse._VersionAction)
    return [a for a in parser._actions if not isinstance(a, skip) and a.nargs != 0]


def _name(action: argparse.Action) -> str:
    return action.option_strings[-1] if action.option_strings else action.dest


LEAVES = dict(_leaves(PARSER))
CASES = [(path, _name(a)) for path, p in LEAVES.items() for a in _valued(p)]


def _action(path: tuple[str, ...], name: str) -> argparse.Action:
    return next(a for a in _valued(LEAVES[path]) if _name(a) == name)


def _good(action: argparse.Action) -> str:
    if action.choices:
        return next(iter(action.choices))
    example = getattr(action.type, "example", None)
    assert example is not None, f"{_name(action)}: its type has no example value"
    return example


def _argv(path: tuple[str, ...], replace: argparse.Action | None = None, value: str = ""):
    """A command line of ``path`` with every required argument, ``replace`` given
    ``value`` (options as ``--opt=value``, so that any text is its value)."""
    options, positionals = [], []
    for a in _valued(LEAVES[path]):
        if a is replace:
            if a.option_strings:
                options.append(f"{a.option_strings[-1]}={value}")
            else:
                positionals.append(value)
        elif not a.option_strings:
            positionals.append(_good(a))
        elif a.required:
            options.append(f"{a.option_strings[-1]}={_good(a)}")
    return [*path, *options, *(["--"] if positionals else []), *positionals]


@pytest.fixture
def nothing_starts(monkeypatch, tmp_path):
    """While the command line is parsed no socket, process or thread is made, and
    nothing is left in the working folder (the types' own checks leave nothing)."""
    made: list[str] = []

    def refuse(what: str):
        def refused(*args, **kwargs):
            made.append(what)
            raise AssertionError(f"{what} made while parsing")

        return refused

    monkeypatch.setattr(socket, "socket", refuse("a socket"))
    monkeypatch.setattr(subprocess, "Popen", refuse("a process"))
    monkeypatch.setattr(os, "fork", refuse("a fork"))
    monkeypatch.setattr(threading.Thread, "start", refuse("a thread"))
    monkeypatch.chdir(tmp_path)
    yield
    assert not made, made
    assert not os.listdir(tmp_path), os.listdir(tmp_path)


def _near_misses(choices) -> list[str]:
    """Texts next to a choice that argparse must not take for it."""
    out = ["not-a-choice", ""]
    for c in (str(c) for c in choices):
        out += [f"{c} ", c.upper() if c.upper() != c else c.lower(), c[:-1]]
    return [t for t in dict.fromkeys(out) if t not in map(str, choices)]


def test_the_tree_is_walked_whole():
    commands = {path[0] for path in LEAVES}
    assert commands == {c.__name__.rsplit(".", 1)[-1].replace("_", "-") for c in COMMANDS}
    assert ("fmu", "build") in LEAVES
    assert len(CASES) >= 90


@pytest.mark.parametrize("path", list(LEAVES), ids=[" ".join(p) for p in LEAVES])
def test_a_command_line_of_good_values_parses(path, nothing_starts):
    args = PARSER.parse_args(_argv(path))
    assert callable(args.func)


@pytest.mark.parametrize(("path", "name"), CASES, ids=[f"{' '.join(p)} {n}" for p, n in CASES])
def test_every_option_takes_its_example_every_choice_and_its_default(path, name, nothing_starts):
    """The good values are good for the option itself: its type's example, each of its
    choices, and its default (argparse runs a default through the type only if it is
    text, and never checks it against the choices)."""
    action = _action(path, name)
    goods = [str(c) for c in action.choices] if action.choices else []
    example = getattr(action.type, "example", None)
    if not action.choices and example is not None:
        goods.append(example)
    for value in goods:
        args = PARSER.parse_args(_argv(path, action, value))
        assert getattr(args, action.dest) is not None, (name, value)
    default = action.default
    if default is None or default is argparse.SUPPRESS or default == []:
        return
    if action.choices:
        assert default in action.choices, (name, default, action.choices)
    elif not isinstance(default, str):
        assert action.type is not None, (name, default)
        assert action.type(str(default)) == default, (name, default)


@pytest.mark.parametrize(("path", "name"), CASES, ids=[f"{' '.join(p)} {n}" for p, n in CASES])
def test_every_bad_value_of_every_option_is_one_line_and_exit_2(path, name, capsys, nothing_starts):
    action = _action(path, name)
    if action.choices:
        bad = _near_misses(action.choices)
    else:
        bad = getattr(action.type, "bad_values", None)
        assert bad, (
            f"flypend {' '.join(path)} {name}: give it a type from harness/cli/options.py "
            "(with bad_values and example) or choices, so that bad values are refused "
            "while parsing"
        )
    prog = f"flypend {' '.join(path)}"
    for value in bad:
        with pytest.raises(SystemExit) as stop:
            PARSER.parse_args(_argv(path, action, value))
        assert stop.value.code == 2, (name, value)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1, (name, value, err)
        assert lines[0].startswith(f"{prog}: error: "), (name, value, err)
        assert "Traceback" not in err
        if action.option_strings:
            assert f"argument {name}" in lines[0], (name, value, err)


# --- the findings, as they were reported ---------------------------------------------


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["physics", "px4", "--max-speed", "1e-300"], "--max-speed: must be in [0.01, 1e+06]"),
        (["physics", "px4", "--autopilot-port", "tcp:127.0.0.1:99999"], "port 1..65535"),
        (["control", "--connect", "udpout:127.0.0.1:99999"], "port 1..65535"),
        (["physics", "ardupilot", "--out", "/proc/x"], "cannot write /proc/x"),
        (["run", "hover", "--out", "/proc/x"], "cannot write /proc/x"),
        (["sitl", "--port", "65536"], "0..65535"),
        (["sitl", "--lockstep-timeout", "inf"], "--lockstep-timeout: must be in (0, 1e+06] s"),
        (["run", "hover", "--rerun", "connect:rerun+http://127.0.0.1:99999/proxy"], "Port"),
        (["sweep", "--dask", "tcp://127.0.0.1:99999"], "port 1..65535"),
    ],
)
def test_the_reported_values_are_refused_before_anything_starts(argv, says, capsys, tmp_path):
    before = set(os.listdir(tmp_path))
    os.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        PARSER.parse_args(argv)
    assert stop.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert says in line, line
    assert set(os.listdir(tmp_path)) == before  # nothing left behind


def test_an_unwritable_default_run_directory_is_refused_before_the_flight(tmp_path, capsys):
    """No --out: runs/<scenario> under a folder that cannot be written (here a file
    where ``runs`` would go): one line, no flight."""
    from flypend.harness.cli.main import main

    (tmp_path / "runs").write_text("a file where the folder would go")
    os.chdir(tmp_path)
    assert main(["run", "hover", "--duration", "6", "--no-figures", "--quiet"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "runs/hover" in line and "is not a folder" in line, line


# --- the README's Commands table ----------------------------------------------------


def _commands_table() -> list[str]:
    text = README.read_text(encoding="utf-8")
    section = text.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in section.splitlines() if r.startswith("| `flypend")]
    assert rows, "no Commands table in the README"
    return [r.split(" | ")[0] for r in rows]


def _spans(cell: str) -> list[list[str]]:
    """The ``flypend ...`` code spans of a table cell, as words (``\\|`` unescaped)."""
    spans = re.findall(r"`(flypend [^`]*)`", cell)
    return [s.replace("\\|", "|").split() for s in spans]


def test_the_readme_commands_table_names_every_command_and_only_real_options():
    named = set()
    for cell in _commands_table():
        for words in _spans(cell):
            path = [words[1]]
            if len(words) > 2 and (words[1], words[2]) in LEAVES:
                path.append(words[2])  # fmu build
            named.add(words[1])
            parsers = [p for leaf, p in LEAVES.items() if leaf[: len(path)] == tuple(path)]
            assert parsers, f"README names `flypend {' '.join(path)}`, which does not exist"
            if words[-1] == "...":
                continue
            options = {o: a for p in parsers for a in p._actions for o in a.option_strings}
            for k, word in enumerate(words):
                for opt in re.findall(r"(--[a-z][\w-]*)", word):
                    assert opt in options, f"README: `flypend {path[0]}` has no {opt}"
                    choices = options[opt].choices
                    nxt = words[k + 1].strip("[]") if k + 1 < len(words) else ""
                    if choices and nxt and not nxt.startswith("-"):
                        assert set(nxt.split("|")) <= set(choices), (opt, nxt, choices)
    missing = {path[0] for path in LEAVES} - named
    assert not missing, f"the README's Commands table does not name {sorted(missing)}"
