"""The ``flypend`` command line.

Each subcommand lives in its own module of this package, listed in :data:`COMMANDS`,
with a ``register(subparsers)`` function that adds its parser and sets ``func``.
Modules keep their heavy imports inside the command function, so ``flypend
--help`` stays fast. A command line that names its command imports and builds that
command's parser alone (:func:`parse_command_line`); ``flypend --help``, a bad command
and anything unusual build them all.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import select
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import NoReturn

from flypend.harness.core import dataclass_cache

__all__ = ["COMMANDS", "build_parser", "limit_blas_threads", "main", "parse_command_line"]  # noqa: F822

#: The subcommands' modules in this package, in the order ``flypend --help`` lists them;
#: a command's name is its module's with ``-`` for ``_`` (``forward-pose``).
_COMMAND_MODULES = (
    "bench", "control", "design", "experiment", "fmu", "forward_pose", "link", "physics",
    "plot", "radio", "run", "sitl", "sweep",
)  # fmt: skip
_BY_NAME = {m.replace("_", "-"): m for m in _COMMAND_MODULES}
#: The top-level options that take no value; any other before the command's name
#: (``-h`` too) has every command's parser built.
_PLAIN_OPTIONS = ("--traceback",)


def _command_module(module: str) -> ModuleType:
    return importlib.import_module(f"{__package__}.{module}")


def __getattr__(name: str) -> tuple[ModuleType, ...]:
    # COMMANDS, the subcommands' modules in help order, imported when first asked for
    if name == "COMMANDS":
        return tuple(_command_module(m) for m in _COMMAND_MODULES)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line on stderr, exit code 2
    (``flypend run: error: argument --duration: must be in (0, 1e+06] s, got -1``);
    ``--help`` shows the usage. Its subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Return the top-level parser with every subcommand registered, or only the one
    named ``command`` (e.g. ``"forward-pose"``): the same parser for a command line
    that names it, without importing and building the others."""
    parser = _Parser(
        prog="flypend",
        description="Co-simulate, test and fly the flying inverted pendulum.",
    )
    parser.add_argument(
        "--traceback", action="store_true", help="show the full traceback on errors"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = _COMMAND_MODULES if command is None else (_BY_NAME[command],)
    for module in modules:
        _command_module(module).register(sub)
    return parser


def _named_command(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names, if its parser alone parses it as every command's
    parser would: only :data:`_PLAIN_OPTIONS` before a known command's name; else
    None (``--help``, no command, a bad one)."""
    for arg in argv:
        if arg in _PLAIN_OPTIONS:
            continue
        return arg if arg in _BY_NAME else None
    return None


#: Exit code after stdout was closed under us: 128 + SIGPIPE, as a shell reports for a
#: command a pipe ended (``flypend run hover | head -1``).
EXIT_BROKEN_PIPE = 128 + 13


def _stdout_closed() -> bool:
    """True if stdout is a pipe whose reader is gone (then stdout is pointed at
    /dev/null, so the interpreter's last flush at exit cannot fail again)."""
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        closed = any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError):  # no file descriptor: not a pipe we can check
        return False
    if closed:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    return closed


def limit_blas_threads() -> None:
    """One OpenBLAS thread unless the user's environment says otherwise
    (``OPENBLAS_NUM_THREADS``): flypend's linear algebra is on small matrices (the
    states, the designs' Riccati equations), below OpenBLAS's threading thresholds, so
    its threads only cost their start-up (about 0.05 s of CPU at numpy's import) and
    contention on a busy machine (controllers/README.md); a sweep's workers inherit it.
    Effective only before numpy is imported (no command's parser imports it)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def parse_command_line(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """``argv`` parsed by :func:`build_parser` (after :func:`limit_blas_threads`), with
    the cyclic garbage collector off meanwhile; what is loaded by then (a scenario's
    name loads the scenarios, and with them numpy, the controllers and the link) is
    then frozen out of its scans (``gc.freeze``): imports make few cycles but many
    objects, and the collections that walk them again and again cost about 7 % of
    ``flypend run``'s start-up. A command's own objects are collected as usual.
    A command line that names its command builds that command's parser alone
    (``build_parser(command)``). The methods of flypend's dataclasses are compiled
    through :mod:`flypend.harness.core.dataclass_cache` from then on."""
    limit_blas_threads()
    dataclass_cache.install()
    gc.disable()
    try:
        command = _named_command(sys.argv[1:] if argv is None else argv)
        return build_parser(command).parse_args(argv)
    finally:
        gc.freeze()
        gc.enable()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the process exit code.

    Bad input (``ValueError``, ``OSError``, and ``MemoryError``, e.g. a duration
    whose preallocated time series cannot fit) ends with a one-line message and
    exit code 2 instead of a traceback, unless ``--traceback`` is given. A closed
    stdout (a pipe whose reader ended) ends the output quietly with exit code
    :data:`EXIT_BROKEN_PIPE`.
    """
    args = parse_command_line(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except KeyboardInterrupt:
        print("flypend: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        if _stdout_closed():
            return EXIT_BROKEN_PIPE
        if args.traceback:
            raise
        print(f"flypend {args.command}: error: broken pipe", file=sys.stderr)
        return 2
    except (ValueError, OSError, MemoryError) as exc:
        if args.traceback:
            raise
        why = f"out of memory ({exc})" if isinstance(exc, MemoryError) else exc
        print(f"flypend {args.command}: error: {why}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
