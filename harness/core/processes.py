"""The environment of the processes a benchmark launches (``flypend bench``)."""

from __future__ import annotations

import os

__all__ = ["bytecode_env"]


def bytecode_env(pycache: str | None) -> dict[str, str]:
    """This process's environment for a timed child: its modules' bytecode in the
    folder ``pycache`` (written there when missing, as an installed flypend has it;
    ``PYTHONPYCACHEPREFIX``), or none at all (every module compiled at import, as
    ``PYTHONDONTWRITEBYTECODE=1`` in a source tree) if None."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPYCACHEPREFIX"}
    if pycache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = pycache
    return env
