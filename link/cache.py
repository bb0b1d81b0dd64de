"""flypend's cache folder: where it is, and what in it may be read back.

What flypend keeps under ``$FLYPEND_CACHE`` (default ``~/.cache/flypend``) is executed
(the generated MAVLink dialect and its bytecode) or flown (the designs' Riccati
solutions), so what is read back from there must be the user's own:

- every folder created there is created 0700 (the user's alone), one level at a time;
- a folder is used only if it is the user's (owned by the effective uid). One of the
  user's that is group- or world-writable is made not so (``chmod go-w``) first; its
  entries are then checked one by one, as anything may have been put there;
- an entry is read only if it is a regular file (not a symbolic link), the user's, and
  neither group- nor world-writable. It is opened once (``O_NOFOLLOW``) and checked on
  that descriptor, so it cannot be swapped between the check and the read;
- writes are atomic and private: a temporary file (0600) in the same folder, then a
  rename.

These checks keep other users out. The content checks of the callers (the dialect's
SHA-256, the designs' Riccati residuals) catch entries that were damaged or edited.
Neither stops a process that runs as the user: it could as well edit the user's shell
start-up files.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

__all__ = [
    "UntrustedCacheError",
    "cache_root",
    "private_folder",
    "read_trusted",
    "stat_trusted",
    "write_atomic",
]

_OTHERS_WRITE = stat.S_IWGRP | stat.S_IWOTH


class UntrustedCacheError(OSError):
    """A cache folder or entry that is not the user's alone (the message says why)."""


def cache_root() -> Path:
    """``$FLYPEND_CACHE``, or ``~/.cache/flypend``."""
    env = os.environ.get("FLYPEND_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "flypend"


def _whose(st: os.stat_result, path: Path) -> None:
    uid = os.geteuid()
    if st.st_uid != uid:
        raise UntrustedCacheError(f"{path} belongs to uid {st.st_uid}, not to you (uid {uid})")


def private_folder(path: Path, *, top: Path | None = None) -> Path:
    """Create ``path`` and every missing folder above it 0700, and check that each
    folder from ``top`` (default: ``path`` itself) down to ``path`` is the user's; a
    group- or world-writable one of the user's loses those bits.

    Raises
    ------
    UntrustedCacheError
        If one of them belongs to someone else.
    OSError
        If a folder cannot be created, or one is not a folder (NotADirectoryError).
    """
    path = Path(path)
    top = path if top is None else Path(top)
    if path != top and top not in path.parents:
        raise ValueError(f"{top} is not {path} or one of its parents")
    rel = path.relative_to(top).parts
    levels = [top] + [top.joinpath(*rel[: i + 1]) for i in range(len(rel))]
    above = []
    for parent in top.parents:
        if parent.exists():
            break
        above.append(parent)
    for folder in above[::-1] + levels:
        with contextlib.suppress(FileExistsError):
            os.mkdir(folder, 0o700)  # the umask may only take bits away
    for folder in levels:
        st = os.stat(folder)
        if not stat.S_ISDIR(st.st_mode):
            raise NotADirectoryError(f"{folder} is not a folder")
        _whose(st, folder)
        if st.st_mode & _OTHERS_WRITE:
            os.chmod(folder, stat.S_IMODE(st.st_mode) & ~_OTHERS_WRITE)
    return path


def read_trusted(path: Path) -> bytes | None:
    """The bytes of ``path``; None if it does not exist.

    Raises
    ------
    UntrustedCacheError
        If it is a symbolic link or not a regular file, belongs to someone else, or is
        group- or world-writable.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # O_NOFOLLOW met a symbolic link
            raise UntrustedCacheError(f"{path} is a symbolic link") from None
        raise
    with os.fdopen(fd, "rb") as f:
        _entry_checks(os.fstat(f.fileno()), path)
        return f.read()


def _entry_checks(st: os.stat_result, path: Path) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise UntrustedCacheError(f"{path} is not a regular file")
    _whose(st, path)
    if st.st_mode & _OTHERS_WRITE:
        raise UntrustedCacheError(
            f"{path} is writable by others (mode {stat.S_IMODE(st.st_mode):04o})"
        )


def stat_trusted(path: Path) -> os.stat_result | None:
    """The status of ``path`` (not followed if a symbolic link), checked as
    :func:`read_trusted` checks it, for an entry that is not read; None if it does not
    exist.

    Raises
    ------
    UntrustedCacheError
        As :func:`read_trusted`.
    """
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    if stat.S_ISLNK(st.st_mode):
        raise UntrustedCacheError(f"{path} is a symbolic link")
    _entry_checks(st, path)
    return st


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all: a temporary file (0600) in the
    same folder, renamed over ``path``.

    Raises
    ------
    OSError
        If it cannot be written (nothing is left behind).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:24]}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
