"""A command line that names its command is parsed by that command's parser alone
(``build_parser(command)``, start-up): the same parser, help and errors as in the
tree of every command, which ``flypend --help`` and anything unusual still build."""

from __future__ import annotations

import argparse

import pytest

from flypend.harness.cli import main

FULL = main.build_parser()
NAMES = [m.replace("_", "-") for m in main._COMMAND_MODULES]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _helps(parser: argparse.ArgumentParser, path: str = ""):
    """``(path, help text)`` of ``parser`` and of every parser below it."""
    yield path, parser.format_help()
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _helps(sub, f"{path} {name}")


def test_the_names_are_every_commands_in_help_order():
    assert list(_subparsers(FULL)) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_a_commands_lone_parser_is_its_parser_in_the_whole_tree(name):
    lone = main.build_parser(name)
    assert list(_subparsers(lone)) == [name]
    assert lone.format_usage() == FULL.format_usage()
    assert dict(_helps(_subparsers(lone)[name])) == dict(_helps(_subparsers(FULL)[name]))


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["run", "circle"], "run"),
        (["--traceback", "forward-pose", "--help"], "forward-pose"),
        (["run", "--help"], "run"),
        ([], None),
        (["--help"], None),
        (["-h", "run"], None),
        (["--trace", "run", "circle"], None),  # an abbreviation argparse takes: all built
        (["forward_pose"], None),
        (["bogus", "run"], None),
        (["--", "run"], None),
    ],
)
def test_only_a_known_name_after_plain_options_picks_one_parser(argv, named):
    assert main._named_command(argv) == named


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "circle", "--no-figures", "--quiet"],
        ["--traceback", "run", "hover", "--duration", "2", "--seed", "3"],
        ["sweep", "--radio", "sik-64", "--loss", "0,0.1"],
        ["fmu", "build"],
    ],
)
def test_the_same_namespace_as_every_commands_parser(argv):
    args = main.parse_command_line(argv)
    assert vars(args) == vars(FULL.parse_args(argv))


@pytest.mark.parametrize(
    "argv",
    [["run"], ["run", "circle", "--duration", "-1"], ["bogus"], [], ["run", "circle", "--x"]],
)
def test_the_same_errors_as_every_commands_parser(argv, capsys):
    with pytest.raises(SystemExit) as lone:
        main.parse_command_line(argv)
    lone_err = capsys.readouterr()
    with pytest.raises(SystemExit) as full:
        FULL.parse_args(argv)
    assert lone.value.code == full.value.code == 2
    assert lone_err == capsys.readouterr()
