"""Run results: the time series, the summary figures computed from it, atomic files.

Every file is written to a temporary name in its target folder and moved into place
with :func:`os.replace`, so a crash never leaves a half-written result file.
``summary.json`` is written last: a run directory without it is incomplete.

Units are SI throughout; positions in frame O (z up).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PendingFile",
    "TimeSeries",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_writable",
    "json_text",
    "jsonable",
    "read_timeseries",
    "summary_metrics",
    "write_json",
]


_UMASK = os.umask(0)
os.umask(_UMASK)


def check_writable(path: Path, *, folder: bool | None) -> None:
    """Check, before any work, that ``path`` can be written as a folder (``folder``
    True), a file (False) or either (None: a file, or a folder to put it in), without
    creating it: it exists as such and is writable, or it does not exist and its nearest
    existing parent is a writable folder (the writers here create missing folders). A
    probe is created and removed there, so the check holds for the user running it (root
    included, for whom permission bits say nothing, and /proc); nothing is left behind.

    Raises
    ------
    ValueError
        Saying which part of ``path`` is the problem.
    """
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise ValueError(f"{path} exists and is not a folder")
        if folder is False and path.is_dir():
            raise ValueError(f"{path} is a folder, not a file")
        probe_in = path if path.is_dir() else path.parent
    else:
        probe_in = next((p for p in path.absolute().parents if p.exists()), Path("/"))
        if not probe_in.is_dir():
            raise ValueError(f"cannot create {path}: {probe_in} is not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".flypend-probe-", dir=probe_in)).rmdir()
    except OSError as exc:
        why = f"cannot write {path}: {probe_in} is not writable ({exc.strerror})"
        raise ValueError(why) from None


class PendingFile:
    """A file written under a hidden temporary name beside ``path``
    (``.<name>.<random>.tmp``) and renamed to ``path`` by :meth:`commit`, so that
    ``path`` only ever holds a whole file: an end that never commits (a crash, a kill)
    leaves at most the hidden file, never a half-written ``path``.

    Parameters
    ----------
    path : path-like
        The final file; its folder is created.
    binary : bool
        Bytes (True) or UTF-8 text with ``newline=""``, as :mod:`csv` wants (False).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "log.csv"
    >>> with PendingFile(out) as f:
    ...     _ = f.file.write("t,x\\n")
    ...     out.exists()
    False
    >>> out.read_text()
    't,x\\n'
    """

    def __init__(self, path: Path | str, *, binary: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        try:
            os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are for sharing
            if binary:
                self.file = os.fdopen(fd, "wb")
            else:
                self.file = os.fdopen(fd, "w", newline="", encoding="utf-8")
        except BaseException:
            os.close(fd)
            os.unlink(self._tmp)
            raise

    def commit(self) -> None:
        """Flush and sync the file, then rename it to :attr:`path` (atomic)."""
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self.discard()
            raise

    def discard(self) -> None:
        """Close and remove the temporary file; :attr:`path` is left as it was."""
        self.file.close()
        try:
            os.unlink(self._tmp)
        except FileNotFoundError:
            pass

    def __enter__(self) -> PendingFile:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    with PendingFile(path, binary=True) as f:
        f.file.write(data)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: NaN and inf as None, numpy values as Python ones,
    mappings with string keys, tuples and arrays as lists, paths as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return jsonable(value.item())
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def json_text(data: Any, *, default: Callable[[Any], Any] = float, **kwargs: Any) -> str:
    """``data`` as strict JSON text: NaN and inf become null, numpy values plain ones.

    Parameters
    ----------
    data : any
        Plain data, numpy scalars and arrays allowed.
    default : callable
        Turns any other object into plain data (by default ``float``); a non-finite
        result becomes null too.
    **kwargs
        Passed to :func:`json.dumps` (``indent``, ``sort_keys``).
    """
    return json.dumps(
        jsonable(data), allow_nan=False, default=lambda o: jsonable(default(o)), **kwargs
    )


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON atomically; NaN and inf become null."""
    atomic_write_text(path, json_text(data, indent=2) + "\n")


@dataclass
class TimeSeries:
    """Named columns of equal length, preallocated for the rows expected; a full one
    doubles its rows (a flight that runs longer than expected loses none).

    Parameters
    ----------
    columns : sequence of str
        Column names, in file order.
    capacity : int
        Rows preallocated.
    """

    columns: tuple[str, ...]
    data: np.ndarray
    n: int = 0

    @classmethod
    def empty(cls, columns: Sequence[str], capacity: int) -> TimeSeries:
        cols = tuple(columns)
        if len(set(cols)) != len(cols):
            dup = sorted({c for c in cols if cols.count(c) > 1})
            raise ValueError(f"duplicate time-series columns: {', '.join(dup)}")
        return cls(cols, np.full((capacity, len(cols)), np.nan))

    def row(self) -> np.ndarray:
        """Return the next row to fill (a view, NaN); the row is committed at once."""
        if self.n >= self.data.shape[0]:
            data = self.data
            self.data = np.full((max(2 * data.shape[0], 16), data.shape[1]), np.nan)
            self.data[: self.n] = data[: self.n]
        out = self.data[self.n]
        self.n += 1
        return out

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[: self.n, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def to_csv(self) -> str:
        """The table as CSV text, with a header line; NaN is written as ``nan``."""
        buf = io.StringIO()
        buf.write(",".join(self.columns) + "\n")
        # np.savetxt's text (``%.9g`` per value, comma-separated), formatted from Python
        # floats: savetxt iterates each row's numpy scalars, which costs more than the
        # formatting itself
        line = ",".join(["%.9g"] * self.data.shape[1]) + "\n"
        buf.write("".join([line % tuple(row) for row in self.data[: self.n].tolist()]))
        return buf.getvalue()

    def write(self, path: Path) -> None:
        """Write the CSV atomically."""
        atomic_write_text(path, self.to_csv())


def read_timeseries(path: Path) -> TimeSeries:
    """Read a ``timeseries.csv`` written by :meth:`TimeSeries.write`.

    Raises
    ------
    ValueError
        Naming the file, for one that is not UTF-8 text, has no header, or has a
        malformed row (e.g. the torn last line of a half-written file).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    first = text.split("\n", 1)[0]
    header = next(csv.reader([first]), [])
    if not first.strip() or not all(h.strip() for h in header):
        raise ValueError(f"{path} has no header line of column names")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # header only: no rows
            data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        why = str(exc).split("; use `usecols`")[0]  # numpy's advice does not apply
        raise ValueError(f"{path}: {why} (a half-written or damaged file?)") from None
    if data.size and data.shape[1] != len(header):
        raise ValueError(f"{path}: {data.shape[1]} values per row for {len(header)} columns")
    data = data.reshape(-1, len(header))
    return TimeSeries(tuple(header), data, data.shape[0])


def _rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if values.size else math.nan


def summary_metrics(ts: TimeSeries, *, steady_window_s: float = 3.0) -> dict[str, Any]:
    """Compute the summary figures of a run from its time series alone.

    Parameters
    ----------
    ts : TimeSeries
        Needs columns ``t``, ``balancing`` (1 while the balance controller is
        engaged), ``on_vehicle`` (1 while the pendulum is on the vehicle),
        ``pendulum_dropped``, ``x_err y_err z_err`` and ``r_err s_err`` (true
        errors against the nominal trajectory, frame O [m]) and ``r s`` and
        ``zeta`` (pendulum relative position [m]).
    steady_window_s : float
        Length of the final window [s] over which the steady offset is taken.

    Returns
    -------
    dict
        ``balanced`` (engaged and never dropped), ``engaged_at_s``,
        ``dropped_at_s`` (None if never), ``max_pendulum_angle_deg`` (from the
        vertical, while on the vehicle), ``rms_position_error_m`` (3-D, while
        balancing), ``steady_position_error_m`` (norm of the mean 3-D error over
        the final window, while balancing), ``rms_pendulum_error_m`` (norm of
        (r~, s~), while balancing), ``steady_rotating_error_m`` (on the circle: the
        mean u~, v~, w~, p~, q~ over the final window, in C; None otherwise). A
        positive u~ means the realised circle is larger than R.
    """
    t = ts["t"]
    balancing = ts["balancing"] > 0.5
    dropped = ts["pendulum_dropped"] > 0.5
    on = ts["on_vehicle"] > 0.5
    engaged_at = float(t[np.argmax(balancing)]) if balancing.any() else None
    dropped_at = float(t[np.argmax(dropped)]) if dropped.any() else None
    angle = np.degrees(np.arctan2(np.hypot(ts["r"], ts["s"]), ts["zeta"]))
    max_angle = float(np.max(angle[on])) if on.any() else math.nan
    bal = balancing & ~dropped
    err = np.stack([ts["x_err"], ts["y_err"], ts["z_err"]], axis=1)[bal]
    pend = np.hypot(ts["r_err"], ts["s_err"])[bal]
    rms_pos = _rms(np.linalg.norm(err, axis=1)) if len(err) else math.nan
    steady = math.nan
    if len(err):
        tb = t[bal]
        window = tb >= tb[-1] - steady_window_s
        steady = float(np.linalg.norm(np.mean(err[window], axis=0)))
    rotating = None
    if "circling" in ts:
        circ = (ts["circling"] > 0.5) & ~dropped
        if circ.any():
            tc = t[circ]
            window = tc >= tc[-1] - steady_window_s
            rotating = {
                k: float(np.mean(ts[f"{k}_err"][circ][window])) for k in ("u", "v", "w", "p", "q")
            }
    return {
        "balanced": engaged_at is not None and dropped_at is None,
        "engaged_at_s": engaged_at,
        "dropped_at_s": dropped_at,
        "max_pendulum_angle_deg": max_angle,
        "rms_position_error_m": rms_pos,
        "steady_position_error_m": steady,
        "rms_pendulum_error_m": _rms(pend),
        "steady_rotating_error_m": rotating,
    }
