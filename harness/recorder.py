"""What a flight shows while it runs: the recorder the run paths call.

The run paths (co-simulation, ``flypend sitl``, ``flypend control``, the physics
back-ends) call a :class:`Recorder` at a few points: the vehicle side with the plant's
truth at each motion capture, the ground side with the motion-capture samples it
received and with each controller tick, both with events and link counters. Without
``--rerun`` the recorder is :data:`NULL_RECORDER`, whose ``next_*_t`` are infinite, so
each hook costs one comparison.

:class:`FlightRecorder` decimates (each stream at ``k / rate``, never accumulated),
keeps rows as plain tuples and hands them, in batches every ``flush_s`` of wall time,
to a separate process (:mod:`flypend.harness.rerun_view`, the only module that imports
``rerun``). The hand-over never blocks: if that process falls behind and its queue
is full, the batch is dropped and counted (:attr:`FlightRecorder.dropped_rows`).

Streams and their row layouts (SI units, frame O, body FLU):

- ``vehicle``: :data:`VEHICLE_FIELDS` -- the plant's truth (vehicle pose, pendulum
  ``r``, ``s``, ``zeta``, marker ``tip_*``) and the inputs the vehicle applies;
- ``mocap``: :data:`MOCAP_FIELDS` -- a sample as the ground received it (marker NaN
  when not seen);
- ``ground``: :data:`GROUND_FIELDS` -- the controller's estimate, nominal, the paper's
  error signals and the command;
- ``link``: one row per change of one of a link's counters (lost, late, rejected);
- ``event``: mode changes and events as text.

Every row also carries the wall time (Unix seconds) it was recorded at.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import operator
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = [
    "GROUND_FIELDS",
    "INSTALL_HINT",
    "MOCAP_FIELDS",
    "NULL_RECORDER",
    "VEHICLE_FIELDS",
    "EventFeed",
    "FlightRecorder",
    "NullRecorder",
    "Recorder",
    "RerunMode",
    "ViewOptions",
    "add_rerun_option",
    "close_recorder",
    "fields_getter",
    "open_recorder",
    "parse_rerun_mode",
    "scene_info",
]

INSTALL_HINT = "Rerun is not installed: pip install 'flypend[viz]'"

#: Row layout of the ``vehicle`` stream (after ``t`` and the wall time): plant outputs
#: by their FMU names, then the applied inputs.
VEHICLE_FIELDS: tuple[str, ...] = (
    "x", "y", "z", "qw", "qx", "qy", "qz", "r", "s", "zeta",
    "tip_x", "tip_y", "tip_z", "in_omega_x", "in_omega_y", "in_omega_z", "in_a",
)  # fmt: skip
#: Row layout of the ``mocap`` stream: position [m], attitude (w, x, y, z; O from
#: body FLU) and marker [m] in O as the ground received them.
MOCAP_FIELDS: tuple[str, ...] = (
    "x", "y", "z", "qw", "qx", "qy", "qz", "marker_x", "marker_y", "marker_z",
)  # fmt: skip
#: Row layout of the ``ground`` stream, named as the controller's diagnostics and the
#: co-simulation's ``timeseries.csv`` name them.
GROUND_FIELDS: tuple[str, ...] = (
    "est_x", "est_y", "est_z", "est_r", "est_s",
    "nom_x", "nom_y", "nom_z", "nom_r", "nom_s",
    "x_err", "y_err", "r_err", "s_err", "u_err", "v_err", "p_err", "q_err",
    "cmd_omega_x", "cmd_omega_y", "cmd_omega_z", "cmd_a",
)  # fmt: skip


def fields_getter(names: Sequence[str], fields: Sequence[str]) -> Callable[[Any], tuple]:
    """An itemgetter that picks ``fields`` (in that order) from a row laid out as
    ``names``; ValueError naming the first missing field."""
    missing = [f for f in fields if f not in names]
    if missing:
        raise ValueError(f"no column {missing[0]!r} to record")
    return operator.itemgetter(*(list(names).index(f) for f in fields))


@dataclass(frozen=True)
class ViewOptions:
    """How much is recorded, and how the scene is drawn.

    Attributes
    ----------
    scene_rate_hz : float
        Vehicle truth and motion-capture samples recorded per second [Hz]. Assumed:
        25 Hz moves smoothly and keeps the cost low (``flypend bench --target rerun``).
    plot_rate_hz : float
        Controller ticks recorded per second [Hz] (at most the command rate). Assumed.
    link_every : int
        The link counters are looked at with every ``link_every``-th vehicle or
        ground row (5 Hz at the default rates); a row only when one changed. Assumed.
    trail_s : float
        Length of the drawn trails [s]. Assumed.
    flush_s : float
        Wall time between hand-overs to the viewer process [s]. Assumed.
    queue_batches : int
        Batches the viewer process may lag behind before batches are dropped. Assumed.
    arm_m, rotor_m : float
        Drawn arm length and rotor radius [m] (a Hummingbird-sized vehicle; drawing
        only). Assumed.
    """

    scene_rate_hz: float = 25.0
    plot_rate_hz: float = 25.0
    link_every: int = 5
    trail_s: float = 3.0
    flush_s: float = 0.1
    queue_batches: int = 1024
    arm_m: float = 0.17
    rotor_m: float = 0.06

    def __post_init__(self) -> None:
        for name in ("scene_rate_hz", "plot_rate_hz", "trail_s", "flush_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"view option {name} must be finite and > 0, got {v}")
        if self.link_every < 1:
            raise ValueError(f"view option link_every must be >= 1, got {self.link_every}")
        if self.queue_batches < 1:
            raise ValueError(f"view option queue_batches must be >= 1, got {self.queue_batches}")


@dataclass(frozen=True)
class RerunMode:
    """Where the recording goes (``--rerun MODE``).

    Attributes
    ----------
    kind : str
        ``spawn`` (the native viewer), ``serve`` (the web viewer on 127.0.0.1),
        ``connect`` (a viewer already running) or ``save`` (an .rrd file).
    target : str
        ``save``: the file; ``connect``: the viewer's URL ("" for Rerun's default).
    """

    kind: str
    target: str = ""


def parse_rerun_mode(text: str) -> RerunMode:
    """Parse ``spawn``, ``serve``, ``connect[:URL]`` or ``save:PATH.rrd``.

    Raises
    ------
    ValueError
        For any other text, or when Rerun is not installed (:data:`INSTALL_HINT`).
    """
    kind, sep, target = text.partition(":")
    if kind not in ("spawn", "serve", "connect", "save") or (sep and kind in ("spawn", "serve")):
        raise ValueError(f"give spawn, serve, connect[:URL] or save:PATH.rrd, got {text!r}")
    if kind == "save" and not target.endswith(".rrd"):
        raise ValueError(f"give save:PATH.rrd (a file ending in .rrd), got {text!r}")
    if importlib.util.find_spec("rerun") is None:
        raise ValueError(INSTALL_HINT)
    return RerunMode(kind, target)


def _mode_arg(text: str) -> RerunMode:
    try:
        return parse_rerun_mode(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_rerun_option(p: argparse.ArgumentParser) -> None:
    """The ``--rerun MODE`` option of every command that flies."""
    p.add_argument(
        "--rerun",
        type=_mode_arg,
        metavar="MODE",
        help="watch the flight in Rerun: spawn (native viewer), serve (web viewer on "
        "127.0.0.1; stays up until Ctrl-C), connect[:URL] (a running viewer) or "
        "save:PATH.rrd (needs pip install 'flypend[viz]')",
    )


class Recorder(Protocol):
    """What the run paths call. Each ``next_*_t`` [s] is the time from which the
    matching stream takes its next row: callers compare before building a row."""

    next_vehicle_t: float
    next_mocap_t: float
    next_ground_t: float
    #: Callers report link counters with every ``link_every``-th row they record.
    link_every: int

    def vehicle(self, t: float, row: Sequence[float]) -> None:
        """Plant truth at ``t`` [s], laid out as :data:`VEHICLE_FIELDS`."""

    def mocap(self, t: float, row: Sequence[float]) -> None:
        """A motion-capture sample the ground received at ``t`` [s]
        (:data:`MOCAP_FIELDS`)."""

    def ground(self, t: float, row: Sequence[float]) -> None:
        """A controller tick at ``t`` [s] (:data:`GROUND_FIELDS`)."""

    def link(self, t: float, name: str, counts: Mapping[str, float]) -> None:
        """Counters of link ``name`` at ``t`` [s] (``lost``, ``late``, ``rejected``, as
        far as the caller knows them; callers look at them with each vehicle or ground
        row); each recorded only when it changed."""

    def event(self, t: float, text: str) -> None:
        """A mode change or event at ``t`` [s]."""

    def close(self) -> dict[str, Any]:
        """End the recording; the counts (``rows``, ``dropped_rows``)."""


class NullRecorder:
    """The recorder without ``--rerun``: takes nothing."""

    next_vehicle_t = next_mocap_t = next_ground_t = math.inf
    link_every = 1

    def vehicle(self, t: float, row: Sequence[float]) -> None:
        pass

    def mocap(self, t: float, row: Sequence[float]) -> None:
        pass

    def ground(self, t: float, row: Sequence[float]) -> None:
        pass

    def link(self, t: float, name: str, counts: Mapping[str, float]) -> None:
        pass

    def event(self, t: float, text: str) -> None:
        pass

    def close(self) -> dict[str, Any]:
        return {"rows": 0, "dropped_rows": 0}


NULL_RECORDER = NullRecorder()


class _Clock:
    """Decimation at ``k / rate`` [s] (never accumulated)."""

    __slots__ = ("rate", "k")

    def __init__(self, rate: float) -> None:
        self.rate, self.k = rate, 0

    def advance(self, t: float) -> float:
        """The next due time after a row taken at ``t``."""
        k = max(self.k + 1, math.floor(t * self.rate + 1e-9) + 1)
        self.k = k
        return k / self.rate


class FlightRecorder:
    """A :class:`Recorder` that batches rows to a sink without ever waiting for it.

    Parameters
    ----------
    sink : callable
        ``sink(batch) -> bool``: takes a batch (dict of stream name to list of rows)
        at once, or returns False if it cannot now (the batch is then dropped and
        counted). Called from the recording thread.
    options : ViewOptions
        Rates and batching.
    clock : callable
        The wall clock [Unix s] rows are stamped with.
    on_close : callable, optional
        Called at :meth:`close` after the last batch; its dict joins the counts.
    """

    def __init__(
        self,
        sink: Callable[[dict[str, list]], bool],
        options: ViewOptions | None = None,
        *,
        clock: Callable[[], float] = time.time,
        on_close: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.options = opt = options or ViewOptions()
        self._sink, self._clock, self._on_close = sink, clock, on_close
        self._scene = [_Clock(opt.scene_rate_hz), _Clock(opt.scene_rate_hz)]
        self._plot = _Clock(opt.plot_rate_hz)
        self.link_every = opt.link_every
        self.next_vehicle_t = self.next_mocap_t = self.next_ground_t = 0.0
        self._batch: dict[str, list] = self._empty()
        self._n = 0
        self._next_flush = clock() + opt.flush_s
        self._last_link: dict[str, float] = {}
        self.rows = 0
        self.dropped_rows = 0
        self.closed = False

    @staticmethod
    def _empty() -> dict[str, list]:
        return {"vehicle": [], "mocap": [], "ground": [], "link": [], "event": []}

    def _add(self, stream: str, row: tuple) -> None:
        self._batch[stream].append(row)
        self._n += 1
        if row[1] >= self._next_flush:
            self.flush()

    def vehicle(self, t: float, row: Sequence[float]) -> None:
        self.next_vehicle_t = self._scene[0].advance(t)
        self._add("vehicle", (t, self._clock(), *row))

    def mocap(self, t: float, row: Sequence[float]) -> None:
        self.next_mocap_t = self._scene[1].advance(t)
        self._add("mocap", (t, self._clock(), *row))

    def ground(self, t: float, row: Sequence[float]) -> None:
        self.next_ground_t = self._plot.advance(t)
        self._add("ground", (t, self._clock(), *row))

    def link(self, t: float, name: str, counts: Mapping[str, float]) -> None:
        last = self._last_link
        for key, value in counts.items():
            what = f"{name}/{key}"
            if last.get(what) != value:
                last[what] = value
                self._add("link", (t, self._clock(), what, float(value)))

    def event(self, t: float, text: str) -> None:
        self._add("event", (t, self._clock(), text))

    def flush(self) -> None:
        """Hand the rows so far to the sink (dropped and counted if it cannot take them)."""
        self._next_flush = self._clock() + self.options.flush_s
        if not self._n:
            return
        batch, n = self._batch, self._n
        self._batch, self._n = self._empty(), 0
        if self._sink(batch):
            self.rows += n
        else:
            self.dropped_rows += n

    def close(self) -> dict[str, Any]:
        """Flush, end the sink; the counts."""
        if not self.closed:
            self.flush()
            self.closed = True
            self._extra = self._on_close() if self._on_close is not None else {}
        return {"rows": self.rows, "dropped_rows": self.dropped_rows, **self._extra}


class EventFeed:
    """New entries of event lists (``(t, text)``, appended to by their owners) for a
    recorder, each list with a prefix; deques with a maxlen are followed by their
    last entry."""

    def __init__(self, recorder: Recorder, sources: Sequence[tuple[str, Any]]) -> None:
        self.recorder = recorder
        self.sources = list(sources)
        self._seen = [0] * len(sources)
        self._last: list[Any] = [None] * len(sources)

    def poll(self) -> None:
        rec = self.recorder
        for i, (prefix, items) in enumerate(self.sources):
            n = len(items)
            if n == self._seen[i] and (not n or items[-1] is self._last[i]):
                continue
            new = list(items)[self._seen[i] :] if n > self._seen[i] else []
            if not new and n:  # a full deque moved on: find where we were
                entries = list(items)
                last = self._last[i]
                k = next((j for j in range(n - 1, -1, -1) if entries[j] is last), -1)
                new = entries[k + 1 :]
            for t, text in new:
                rec.event(t, f"{prefix}{text}")
            self._seen[i] = n
            self._last[i] = items[-1] if n else None


def scene_info(scenario: Any) -> dict[str, Any]:
    """What the viewer draws beyond the rows, from a scenario: ``L`` [m], the command
    limits ``rate_limits`` (xy, z) [rad/s] and ``thrust_limits`` (min, max) [m/s^2]."""
    from flypend.harness.vehicle_side import PlantConstants
    from flypend.harness.wiring import plant_values

    params, _ = plant_values(scenario)
    lim = scenario.controller.limits
    return {
        "L": PlantConstants.of(params).L,
        "rate_limits": (lim.max_rate_xy, lim.max_rate_z),
        "thrust_limits": (lim.a_min, lim.a_max),
    }


def open_recorder(
    mode: RerunMode | None,
    scenario: Any,
    *,
    options: ViewOptions | None = None,
    say: Callable[[str], None] = print,
) -> Recorder:
    """The recorder for ``--rerun MODE`` (:data:`NULL_RECORDER` for None): a
    :class:`FlightRecorder` feeding a Rerun viewer process
    (:func:`flypend.harness.rerun_view.start`). ``say`` gets the lines for the user
    (where the recording goes; with ``serve`` the web viewer's URL)."""
    if mode is None:
        return NULL_RECORDER
    from flypend.harness.rerun_view import close_viewer, start

    opt = options or ViewOptions()
    proc = start(mode, name=scenario.name, options=opt, info=scene_info(scenario), say=say)
    return FlightRecorder(proc.put, opt, on_close=lambda: close_viewer(proc, say))


def close_recorder(recorder: Recorder, say: Callable[[str], None] = print) -> None:
    """Close ``recorder``; for a real one, one line with its counts."""
    counts = recorder.close()
    if recorder is NULL_RECORDER:
        return
    dropped = counts["dropped_rows"]
    tail = f", {dropped} dropped (the viewer was behind)" if dropped else ", none dropped"
    where = f" in {counts['file']}" if "file" in counts else ""
    say(f"rerun: {counts['rows']} rows recorded{where}{tail}")
