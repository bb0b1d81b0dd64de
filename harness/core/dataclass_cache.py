"""Bytecode for the methods :mod:`dataclasses` generates for flypend's classes.

A dataclass's ``__init__``, ``__repr__``, ``__eq__``, ``__hash__`` and (frozen)
``__setattr__`` and ``__delattr__`` are generated as source text and compiled by
``exec`` each time the class is made, so at every import: about six compiles per
class, the ~50 classes on ``flypend run``'s path to its first step about 165 M
instructions (13 % of its start-up), none of which Python's own bytecode cache keeps.

:func:`install` has the ``exec`` that :mod:`dataclasses` calls take, for a class of
a ``flypend.*`` module only, the code compiled from the same text by an earlier
process: from ``<module's pyc>.dataclasses`` beside the module's own bytecode
(``importlib.util.cache_from_source``: its ``__pycache__`` or
``PYTHONPYCACHEPREFIX``). The text is the key, so the code is what ``exec`` would
compile from it (``"<string>"``, no inherited ``__future__`` flags) and the class the
same; a text not yet cached is compiled as before and the file rewritten at exit
with the texts this process used (none written where ``sys.dont_write_bytecode``,
as Python's own bytecode). A file that is not such a table is ignored. The file
is trusted as the module's own pyc beside it is. Every other ``exec`` (another
package's dataclasses, a text given as code) is ``exec`` itself.
"""

from __future__ import annotations

import atexit
import builtins
import contextlib
import dataclasses
import importlib.util
import marshal
import os
import sys
from types import CodeType

__all__ = ["install", "cache_path"]

#: The table's header: this interpreter's bytecode magic number (its code objects).
_MAGIC = importlib.util.MAGIC_NUMBER
_SUFFIX = ".dataclasses"


class _Table:
    """One module's texts and their code: ``known`` as read, ``used`` by this process."""

    __slots__ = ("path", "known", "used", "new")

    def __init__(self, path: str | None) -> None:
        self.path = path
        self.known: dict[str, CodeType] = _read(path) if path else {}
        self.used: dict[str, CodeType] = {}
        self.new = False


_tables: dict[str, _Table] = {}
_saving = False


def cache_path(module_file: str) -> str:
    """The table of the module whose source is ``module_file``: its bytecode's path
    (``importlib.util.cache_from_source``) with ``.dataclasses`` after it."""
    return importlib.util.cache_from_source(module_file) + _SUFFIX


def _read(path: str) -> dict[str, CodeType]:
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return {}
    if data[:4] != _MAGIC:
        return {}
    try:
        table = marshal.loads(memoryview(data)[4:])
    except (EOFError, ValueError, TypeError):
        return {}
    if type(table) is not dict:
        return {}
    return {k: v for k, v in table.items() if type(k) is str and type(v) is CodeType}


def _table(globals_: dict) -> _Table | None:
    name = globals_.get("__name__")
    if type(name) is not str or not name.startswith("flypend."):
        return None
    table = _tables.get(name)
    if table is None:
        file = globals_.get("__file__")
        path = None
        if type(file) is str and file.endswith(".py"):
            with contextlib.suppress(ValueError, NotImplementedError):
                path = cache_path(file)
        table = _tables[name] = _Table(path)
    return table


def _exec(source, globals=None, locals=None, /, **kwargs):
    """``exec`` for :mod:`dataclasses`: a ``flypend.*`` module's method text runs its
    cached code; anything else (a keyword such as ``closure=`` too) goes to ``exec``
    unchanged."""
    plain = type(source) is not str or type(globals) is not dict or kwargs
    table = None if plain else _table(globals)
    if table is None:
        return builtins.exec(source, globals, locals, **kwargs)
    code = table.used.get(source) or table.known.get(source)
    if code is None:
        # what exec(source) compiles from dataclasses (no __future__ flags of ours)
        code = compile(source, "<string>", "exec", dont_inherit=True)
        table.new = True
        _save_at_exit()
    table.used[source] = code
    return builtins.exec(code, globals, locals)


def _save_at_exit() -> None:
    global _saving
    if not _saving:
        _saving = True
        atexit.register(_save)


def _save() -> None:
    """Write each table that gained a text: the texts this process used."""
    if sys.dont_write_bytecode:
        return
    for table in _tables.values():
        if not table.new or table.path is None:
            continue
        data = _MAGIC + marshal.dumps(table.used)
        tmp = f"{table.path}.{os.getpid()}.tmp"
        try:
            os.makedirs(os.path.dirname(table.path), exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, table.path)  # readers see the old table or the new one
        except OSError:  # an unwritable folder only costs the compiles
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        table.new = False


def install() -> None:
    """Have :mod:`dataclasses` compile flypend's classes' methods through the cache
    (for this process; the same classes, see the module's doc). Idempotent."""
    dataclasses.exec = _exec  # dataclasses calls exec by its global name
