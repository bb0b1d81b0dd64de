"""Ground time from a sender's time stamps (:class:`GroundClock`).

``flypend control`` flies on the clock of the pose stamps (motion capture, or the
autopilot's estimate): this estimate of the sender's clock on the local monotonic
clock, with a plausibility gate on each stamp and a re-sync when the sender's clock
jumps. It reads no clock itself: every call carries its local time [s].
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["GroundClock"]


class GroundClock:
    """Ground time from a sender's time stamps on the local monotonic clock.

    The offset ``stamp - local`` is the largest ``stamp - arrival`` over the last
    ``window_s`` (the least delayed recent sample) plus ``nominal_latency_s``. It rises
    at once and falls at most ``max_slew`` seconds per second, so ground time never
    runs back, yet follows a sender clock that runs slower than the local one. A
    simulator's clock does that in spells: PX4 SIH advances its clock by its own
    physics steps, and on a loaded machine it ran at 0.6-0.7x for a second at a time
    and lost 5 % on average (measured here). The window is therefore short and the
    slew large: with a 2 s window and a 5 %/s slew, ground time ran up to 0.6 s ahead
    of PX4's pose stamps and the controller lost its pose (stale samples).

    Plausibility gate: once the clock runs, a stamp is refused (counted in
    ``refused`` by reason, not used) if it is not finite (``bad_stamp``), more than
    ``max_ahead_s`` ahead of the stamp expected at its arrival (``ahead``; a +10 s
    stamp does not move ground time), or older than the last accepted stamp
    (``back``). Re-sync rule: if the refused stamps keep one offset (within
    ``resync_tolerance_s``) for ``resync_s`` of local time, the sender's clock has
    really jumped (a restart): the clock takes the new offset and shifts its base by
    the same amount, so ground time continues without a jump (``resyncs`` counts it).

    Two feeds: a second in which ``interleave_min`` stamps or more were accepted and as
    many refused (``ahead``, ``back``) is two pose senders interleaving, one of which is
    not the vehicle's (``interleaved`` counts such seconds). A sender whose clock jumps
    has its stamps refused, none accepted; a reordering link refuses a few.

    Parameters
    ----------
    nominal_latency_s : float
        Assumed age of the least delayed sample on arrival [s].
    max_ahead_s, resync_s, resync_tolerance_s : float
        Gate and re-sync limits [s] (assumed).
    window_s : float
        Span of the running maximum [s] (assumed: about 12 samples of a 50 Hz
        estimate, 50 of 200 Hz mocap, against delivery jitter).
    max_slew : float
        Largest fall of the offset per second of local time [-] (assumed: follows a
        sender clock down to half speed; < 1).
    interleave_min : int
        Accepted and refused stamps in one second that make two feeds (assumed: a
        tenth of a 100 Hz feed, half of a 20 Hz one).
    """

    def __init__(
        self,
        nominal_latency_s: float,
        max_ahead_s: float = 0.5,
        resync_s: float = 1.0,
        resync_tolerance_s: float = 0.05,
        window_s: float = 0.25,
        max_slew: float = 0.5,
        interleave_min: int = 10,
    ) -> None:
        self.window_s = window_s
        self.max_slew = max_slew
        self._recent: deque[tuple[float, float]] = deque()  # (arrival, offset), falling
        self._last_arrival = -math.inf
        self.nominal_latency_s = float(nominal_latency_s)
        self.max_ahead_s = max_ahead_s
        self.resync_s = resync_s
        self.resync_tolerance_s = resync_tolerance_s
        self.base: float | None = None
        self.offset = -math.inf
        """Stamp clock minus local clock [s]: max(stamp - arrival) + nominal latency."""
        self.last_stamp = -math.inf
        self.refused: dict[str, int] = {}
        self.resyncs = 0
        self.events: list[str] = []
        """Refusal runs and re-syncs, as text (the client prints and clears them)."""
        self.accepted_run = 0
        """Stamps accepted in a row (the client starts flying after a few)."""
        self._refusing = False
        self._candidate: tuple[float, float] | None = None  # (offset, first local time)
        self.interleave_min = interleave_min
        self.interleaved = 0
        self._second = (-math.inf, 0, 0)  # (start [s, local], accepted, refused)

    def _tally(self, arrival: float, accepted: bool) -> None:
        start, ok, bad = self._second
        if arrival - start >= 1.0:
            if min(ok, bad) >= self.interleave_min:
                self.interleaved += 1
                self.events.append(f"two pose feeds? {ok} stamps accepted, {bad} refused in 1 s")
            start, ok, bad = arrival, 0, 0
        self._second = (start, ok + accepted, bad + (not accepted))

    def _refuse(self, reason: str, off: float, arrival: float) -> bool:
        self.accepted_run = 0
        if reason != "bad_stamp":
            self._tally(arrival, False)
        self.refused[reason] = self.refused.get(reason, 0) + 1
        if not self._refusing:
            self._refusing = True
            self.events.append(f"refusing stamps ({reason}, {off - self.offset:+.3f} s)")
        if reason == "bad_stamp":
            return False
        c = self._candidate
        if c is None or abs(off - c[0]) > self.resync_tolerance_s:
            self._candidate = (off, arrival)
        elif arrival - c[1] >= self.resync_s:
            shift = off - self.offset
            self.offset = off
            self.base += shift
            self._recent.clear()
            self.last_stamp = -math.inf
            self._candidate = None
            self.resyncs += 1
            self.events.append(f"re-synced to the sender's clock: it jumped {shift:+.3f} s")
        return False

    def observe(self, stamp_s: float, arrival_local_s: float, age_s: float | None = None) -> bool:
        """One sample stamped ``stamp_s`` [s, sender clock] arrived at ``arrival_local_s``.

        ``age_s`` is the sample's age on arrival where the sender reports it [s] (a
        motion-capture system's latency from capture to sending); None: the nominal
        latency. A sender that stamps on the receiver's clock (``stamp = arrival -
        latency``, a motion-capture source read in this process) then gives ground time
        exactly, each sample with its own age.

        Returns
        -------
        bool
            False if the stamp was refused (see the class docstring).
        """
        age = self.nominal_latency_s if age_s is None else age_s
        if not (math.isfinite(stamp_s) and math.isfinite(arrival_local_s) and math.isfinite(age)):
            return self._refuse("bad_stamp", 0.0, arrival_local_s)
        off = stamp_s - arrival_local_s + age
        if self.base is None:
            self.base = stamp_s
            self.offset = off
            self.last_stamp = stamp_s
            self.accepted_run = 1
            self._track(off, arrival_local_s)
            return True
        if off > self.offset + self.max_ahead_s:
            return self._refuse("ahead", off, arrival_local_s)
        if stamp_s < self.last_stamp:
            return self._refuse("back", off, arrival_local_s)
        self._candidate = None
        if self._refusing:
            self._refusing = False
            self.events.append("accepting stamps again")
        self.last_stamp = stamp_s
        self.accepted_run += 1
        self._track(off, arrival_local_s)
        self._tally(arrival_local_s, True)
        return True

    def _track(self, off: float, arrival: float) -> None:
        r = self._recent
        while r and r[-1][1] <= off:
            r.pop()
        r.append((arrival, off))
        while r[0][0] < arrival - self.window_s:
            r.popleft()
        peak = r[0][1]
        dt = max(arrival - self._last_arrival, 0.0)
        self._last_arrival = arrival
        if peak >= self.offset:
            self.offset = peak
        else:
            self.offset = max(peak, self.offset - self.max_slew * dt)

    @property
    def ready(self) -> bool:
        return self.base is not None

    def stamp_clock(self, local_s: float) -> float:
        """The sender's clock [s] at local time ``local_s`` (arrival times for age stats)."""
        return local_s + self.offset

    def ground(self, local_s: float) -> float:
        """Ground time [s] (zero at the first stamp) at local monotonic time ``local_s``."""
        return local_s + self.offset - self.base

    def local(self, ground_s: float) -> float:
        """Local monotonic time [s] at ground time ``ground_s``."""
        return ground_s - self.offset + self.base
