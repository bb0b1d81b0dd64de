"""What the run paths hand a recording: the :class:`Recorder` Protocol and its rows.

The run paths (co-simulation, ``flypend sitl``, ``flypend control``, the physics
back-ends) call a :class:`Recorder` at a few points: the vehicle side with the plant's
truth at each motion capture, the ground side with the motion-capture samples it
received and with each controller tick, both with events and link counters. Without
``--rerun`` the recorder is :data:`NULL_RECORDER`, whose ``next_*_t`` are infinite, so
each hook costs one comparison. The recorder that decimates, batches and feeds a
viewer is :class:`flypend.harness.viz.recorder.FlightRecorder`.

Streams and their row layouts (SI units, frame O, body FLU):

- ``vehicle``: :data:`VEHICLE_FIELDS` -- the plant's truth (vehicle pose, pendulum
  ``r``, ``s``, ``zeta``, marker ``tip_*``) and the inputs the vehicle applies;
- ``mocap``: :data:`MOCAP_FIELDS` -- a sample as the ground received it (marker NaN
  when not seen);
- ``ground``: :data:`GROUND_FIELDS` -- the controller's estimate, nominal, the paper's
  error signals and the command;
- ``link``: one row per change of one of a link's counters (lost, late, rejected);
- ``event``: mode changes and events as text.

Clock-free: every call carries its time [s] on the run's clock.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

__all__ = [
    "GROUND_FIELDS",
    "MOCAP_FIELDS",
    "NULL_RECORDER",
    "VEHICLE_FIELDS",
    "EventFeed",
    "NullRecorder",
    "Recorder",
    "fields_getter",
]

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
#: Row layout of the ``ground`` stream, named as the co-simulation's ``timeseries.csv``
#: names them: there ``*_err`` are the true errors; ``flypend control``, which never
#: sees the truth, records the controller's estimated ones (``*_est_err``) in their place.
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

    def __init__(self) -> None:
        # the same values on the instance: CPython 3.11 reads an instance's own attribute
        # at an attribute load without a call, a class attribute through one
        self.next_vehicle_t = self.next_mocap_t = self.next_ground_t = math.inf
        self.link_every = 1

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
