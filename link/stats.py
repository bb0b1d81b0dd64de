"""Counters of one link end: what :meth:`flypend.link.codec.LinkEnd.feed` did with
every frame, and what its pack methods sent."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["LinkStats"]


@dataclass(slots=True)
class LinkStats:
    """Counters of one link end (mutable; read them, don't write them).

    Attributes
    ----------
    sent : int
        Frames packed by this end.
    delivered : int
        Messages handed to the application by :meth:`LinkEnd.feed`.
    corrupted : int
        Frames dropped for bad CRC, framing or length.
    rejected : int
        Well-formed frames refused; reasons in ``rejected_reasons``.
    rejected_reasons : dict of str to int
        Rejections by reason (see the module docstring).
    ignored : int
        Valid frames of types this end does not take; reasons in ``ignored_reasons``.
    ignored_reasons : dict of str to int
        ``unexpected`` or ``unknown_msgid``.
    thrust_clipped : int
        Commands whose thrust was clipped into [0, 1] when packed.
    stamp_age_sum_s, stamp_age_max_s : float
        Sum and maximum of ``t_arrival - message time stamp`` [s] over delivered
        messages that carry one (commands, mocap, marker, telemetry). Meaningful
        when sender and receiver share a clock, as in co-simulation.
    stamp_age_count : int
        Number of messages in the age statistics.
    """

    sent: int = 0
    delivered: int = 0
    corrupted: int = 0
    rejected: int = 0
    rejected_reasons: dict[str, int] = field(default_factory=dict)
    ignored: int = 0
    ignored_reasons: dict[str, int] = field(default_factory=dict)
    thrust_clipped: int = 0
    stamp_age_sum_s: float = 0.0
    stamp_age_max_s: float = 0.0
    stamp_age_count: int = 0

    @property
    def mean_stamp_age_s(self) -> float:
        """Mean age on arrival [s] (NaN before the first stamped message)."""
        return self.stamp_age_sum_s / self.stamp_age_count if self.stamp_age_count else math.nan

    def as_dict(self) -> dict[str, object]:
        """Plain-dict copy, for logs and JSON."""
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "corrupted": self.corrupted,
            "rejected": self.rejected,
            "rejected_reasons": dict(self.rejected_reasons),
            "ignored": self.ignored,
            "ignored_reasons": dict(self.ignored_reasons),
            "thrust_clipped": self.thrust_clipped,
            "mean_stamp_age_s": self.mean_stamp_age_s,
            "max_stamp_age_s": self.stamp_age_max_s,
        }
