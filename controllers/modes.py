"""The controller's modes as an explicit state machine (paper VI-B, VI-C).

::

    WAITING --pendulum seen, |r~|,|s~| < threshold--> SETTLING
    SETTLING --lost or outside threshold--> WAITING
    SETTLING --held for engage_hold_time--> BALANCING
    BALANCING --t >= circle_start, or circle_delay after the first engagement
        (circle scenario)--> CIRCLING
    BALANCING, CIRCLING --angle > drop_angle or marker gone--> DROPPED (latched)
    any --no motion-capture sample for mocap_timeout--> NO_MOCAP
    NO_MOCAP --samples again--> the mode before if it was balancing and the pendulum
        is seen within drop_angle (waiting up to marker_timeout for the marker), else
        DROPPED; DROPPED if it was dropped; else WAITING

WAITING, SETTLING and DROPPED hold the vehicle's position with the vehicle-only
controller; BALANCING runs the hover design, CIRCLING the circle design. NO_MOCAP
(beyond the paper) levels the vehicle at hover thrust on the dead-reckoned attitude:
without motion capture neither position nor pendulum is known.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from .params import ModeTuning

__all__ = ["Mode", "ModeInputs", "ModeMachine"]


class Mode(IntEnum):
    """Controller modes; the int value is the ``mode`` diagnostic."""

    WAITING = 0
    """Position hold, no pendulum (or not upright) seen."""
    SETTLING = 1
    """Position hold, the pendulum is upright; waiting for it to stay so."""
    BALANCING = 2
    """Balancing about the hover point (V-A)."""
    CIRCLING = 3
    """Balancing on the circle (V-B)."""
    DROPPED = 4
    """The pendulum fell: position hold, latched until reset."""
    NO_MOCAP = 5
    """No motion-capture sample for ``mocap_timeout``: level at hover thrust (beyond the
    paper)."""

    @property
    def balancing(self) -> bool:
        """True in the modes that balance the pendulum."""
        return self is _BALANCING or self is _CIRCLING  # (no enum lookups: hot path)


class ModeInputs(NamedTuple):
    """What the mode logic looks at, at one command time.

    Attributes
    ----------
    t : float
        Ground time [s].
    pendulum_seen : bool
        The latest sample had a valid pendulum marker.
    last_seen : float
        Time of the latest sample with a valid marker [s] (-inf if none).
    r_err, s_err : float
        Pendulum position error from the hover nominal [m] (NaN if not seen).
    angle : float
        Pendulum angle from the vertical of O [rad] (NaN if not seen).
    last_sample : float
        Capture time of the latest accepted motion-capture sample [s].
    """

    t: float
    pendulum_seen: bool
    last_seen: float
    r_err: float
    s_err: float
    angle: float
    last_sample: float


class ModeMachine:
    """The mode state machine.

    Parameters
    ----------
    tuning : ModeTuning
        Thresholds and hold time.
    circle_start : float or None
        Ground time [s] at which BALANCING switches to CIRCLING; None for hover only.
    circle_delay : float or None
        If given (with a ``circle_start``), BALANCING switches to CIRCLING this long [s]
        after the first entry into BALANCING instead of at ``circle_start`` (beyond the
        paper: a pendulum placed at a time not known in advance).
    """

    def __init__(
        self,
        tuning: ModeTuning,
        circle_start: float | None = None,
        *,
        circle_delay: float | None = None,
    ) -> None:
        self.tuning = tuning
        self.circle_start = circle_start
        self.circle_delay = circle_delay if circle_start is not None else None
        self.reset()

    def reset(self) -> None:
        """Back to WAITING."""
        self.mode = Mode.WAITING
        self.since = float("-inf")
        """Time the current mode was entered [s]."""
        self._before_loss = Mode.WAITING
        self._back_at: float | None = None  # first command time with samples again
        self.engaged_at: float | None = None
        """Time of the first entry into BALANCING [s] (None before)."""
        self._switch_at = self.circle_start if self.circle_delay is None else None

    def _enter(self, mode: Mode, t: float) -> Mode:
        self.mode = mode
        self.since = t
        return mode

    def update(self, m: ModeInputs) -> Mode:
        """Advance the machine with the inputs at time ``m.t``; return the mode."""
        return self.update_values(*m)

    def update_values(
        self,
        t: float,
        seen: bool,
        last_seen: float,
        r_err: float,
        s_err: float,
        angle: float,
        last_sample: float,
    ) -> Mode:
        """:meth:`update` with the fields of :class:`ModeInputs` as arguments, in its
        order (the controller's hot path: no tuple built)."""
        tu = self.tuning
        mode = self.mode
        if t - last_sample > tu.mocap_timeout:
            if mode is not _NO_MOCAP:
                self._before_loss = mode
                mode = self._enter(_NO_MOCAP, t)
            self._back_at = None
            return mode
        if mode is _NO_MOCAP:  # samples again
            was = self._before_loss
            if not was.balancing:
                return self._enter(_DROPPED if was is _DROPPED else _WAITING, t)
            if seen:  # still up: balance on; else it fell
                return self._enter(was if angle <= tu.drop_angle else _DROPPED, t)
            if self._back_at is None:
                self._back_at = t
            if t - self._back_at > tu.marker_timeout:  # no marker since the return
                return self._enter(_DROPPED, t)
            return mode  # a marker frame may be missing: wait as while balancing
        if mode is not _BALANCING and mode is not _CIRCLING:  # (the usual case below)
            if mode is _DROPPED:  # latched
                return mode
            thr = tu.engage_threshold
            upright = seen and abs(r_err) < thr and abs(s_err) < thr
            if mode is _WAITING:
                if upright:
                    mode = self._enter(_SETTLING, t)
            if mode is not _SETTLING:
                return mode
            if not upright:
                return self._enter(_WAITING, t)
            if not t - self.since >= tu.engage_hold_time:
                return mode
            mode = self._enter(_BALANCING, t)
            if self.engaged_at is None:
                self.engaged_at = t
                if self.circle_delay is not None:
                    self._switch_at = t + self.circle_delay
        # BALANCING or CIRCLING: dropped, on to the circle, or on
        if t - last_seen > tu.marker_timeout or (seen and angle > tu.drop_angle):
            return self._enter(_DROPPED, t)
        if mode is _BALANCING:
            switch = self._switch_at
            if switch is not None and t >= switch:
                return self._enter(_CIRCLING, t)
        return mode


_WAITING, _SETTLING, _BALANCING = Mode.WAITING, Mode.SETTLING, Mode.BALANCING
_CIRCLING, _DROPPED, _NO_MOCAP = Mode.CIRCLING, Mode.DROPPED, Mode.NO_MOCAP
