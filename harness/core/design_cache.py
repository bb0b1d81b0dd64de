"""The LQR designs' Riccati solutions and the observer's Kalman gains on disk, between processes.

:class:`DiskDesignCache` implements :class:`flypend.controllers.lqr.SolutionCache`:
one ``<key>.npz`` per solution under ``$FLYPEND_CACHE/designs`` (default
``~/.cache/flypend/designs``), the key being :func:`flypend.controllers.lqr.solution_key`
(every input of the solve and the library versions). A process that finds its designs
there imports neither python-control nor scipy.linalg. An entry that cannot be read is ignored
(the solve runs again and rewrites it); writes are atomic (a temporary file in the same
folder, then a rename); a folder that cannot be written only costs the next process
the solve.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["DiskDesignCache", "default_dir"]

_KEY = re.compile(r"[0-9a-f]{64}")


def default_dir() -> Path:
    """``$FLYPEND_CACHE/designs``, or ``~/.cache/flypend/designs``."""
    root = os.environ.get("FLYPEND_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "flypend"
    )
    return Path(root) / "designs"


class DiskDesignCache:
    """Riccati solutions as ``.npz`` files in ``folder`` (default :func:`default_dir`).

    Two caches on the same folder are equal (and hash alike), so the designs' in-memory
    caches (``functools.lru_cache`` in :mod:`flypend.controllers.lqr`) hit across runs.
    """

    def __init__(self, folder: Path | str | None = None) -> None:
        self.folder = Path(folder) if folder is not None else default_dir()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DiskDesignCache) and other.folder == self.folder

    def __hash__(self) -> int:
        return hash((DiskDesignCache, self.folder))

    def _path(self, key: str) -> Path:
        if not _KEY.fullmatch(key):
            raise ValueError(f"design cache key must be 64 hex digits, got {key!r}")
        return self.folder / f"{key}.npz"

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        """The arrays saved under ``key``, or None (missing or unreadable entry)."""
        try:
            with np.load(self._path(key), allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            return None

    def save(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        """Write ``arrays`` under ``key`` atomically; an unwritable folder is ignored."""
        path = self._path(key)
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
            os.replace(tmp, path)
            tmp = None
        except OSError:
            pass
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
