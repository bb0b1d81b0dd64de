"""The pose for the autopilot's estimator ("external navigation"), clock-free: poses in,
frames out. The one forwarder of flypend: ``flypend forward-pose`` runs it as a process
of its own (:class:`flypend.harness.live.forward_pose.PoseForwarder`), ``flypend control
--forward-pose`` inside the control client.

:class:`PoseForward` takes each pose as it arrives (:meth:`~PoseForward.offer`) and,
when asked at a time (:meth:`~PoseForward.due`), gives the newest one at most
``rate_hz`` times a second, in the message each autopilot's documentation asks for
(:mod:`flypend.link.external_nav`):

- ``odometry`` (default, both autopilots): ODOMETRY, frame LOCAL_FRD, velocity in body
  FRD from a finite difference of the poses over ``velocity_window_s``;
- ``vision``: VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE;
- ``mocap``: ATT_POS_MOCAP (ArduPilot only; PX4's EKF2 does not read it).

Only new poses are sent, and none that arrived more than ``max_age_s`` after the least
delayed pose of the last ``offset_window_s`` (on the sender's clock, at the rate that
clock runs: a simulator on a loaded machine runs slower than the wall clock), so when
the motion capture stops (or a backlog arrives after a stall) the autopilot's estimator
sees the dropout and its own failsafe acts. For ArduPilot
:meth:`~PoseForward.housekeeping` also gives the EKF origin (SET_GPS_GLOBAL_ORIGIN,
once a second until the autopilot reports GPS_GLOBAL_ORIGIN or ``origin_repeat_s``
passed): without GPS, ArduPilot's EKF estimates no position before it has one.

Every time is the caller's [s, local monotonic]; a pose's stamp is its sender's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

from flypend.harness.nodes.air_sensors import GeoOrigin
from flypend.link import external_nav as xn

__all__ = ["ForwardOptions", "Pose", "PoseForward", "FORWARD_MESSAGES"]

#: The messages a pose can be forwarded as (see the module docstring).
FORWARD_MESSAGES = ("odometry", "vision", "mocap")


@dataclass(frozen=True, slots=True)
class Pose:
    """A vehicle pose: capture stamp [s, the sender's monotonic clock], position in O
    [m], attitude body FLU -> O, and the local arrival time [s]."""

    stamp_s: float
    position_o: tuple[float, float, float]
    quat_o_flu: tuple[float, float, float, float]
    arrival_s: float


@dataclass(frozen=True)
class ForwardOptions:
    """How the pose is forwarded.

    Attributes
    ----------
    autopilot : {"ardupilot", "px4"}
        Who gets it: ArduPilot also gets the EKF origin; ``message="mocap"`` and
        ``frame="ned"`` are ArduPilot- and PX4-only respectively.
    rate_hz : float
        Most poses sent per second [Hz] (assumed 50: PX4's documentation asks for 30-50
        Hz, ArduPilot's for at least 4 Hz).
    message : {"odometry", "vision", "mocap"}
        The message (see the module docstring).
    frame : {"frd", "ned"}
        ODOMETRY's frame id: LOCAL_FRD (O's heading arbitrary) or LOCAL_NED (O's y axis
        is true north; PX4 only).
    max_age_s : float
        A pose older than this on arrival [s, the sender's clock against ours] is not
        sent (assumed: 0.1 s, the controller's own mocap timeout).
    velocity_window_s : float
        Span of the finite difference that gives the velocity [s] (assumed: 4 samples of
        200 Hz motion capture).
    offset_window_s : float
        Span of arrivals [s] whose least delayed pose defines "on time" for
        ``max_age_s`` (assumed, as the ground clock's window).
    rate_window_s : float
        Span of arrivals [s], ending ``offset_window_s`` before the newest, over which
        the sender clock's rate against the local one is measured (assumed: a simulator
        with its physics in lockstep ran at 0.4-0.7x on a loaded machine here, PX4 SIH in
        spells of 0.6-0.7x).
    origin : GeoOrigin
        The EKF origin sent to ArduPilot.
    origin_repeat_s : float
        How long the origin is repeated at most [s] (assumed).
    system_id : int
        The forwarder's MAVLink system: the vehicle's (a companion component of it).
    heartbeat_timeout_s : float
        Silence of the autopilot link [s] that is reported (not fatal: the pose keeps
        flowing).
    """

    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    rate_hz: float = 50.0
    message: Literal["odometry", "vision", "mocap"] = "odometry"
    frame: Literal["frd", "ned"] = "frd"
    max_age_s: float = 0.1
    velocity_window_s: float = 0.02
    offset_window_s: float = 0.25
    rate_window_s: float = 2.0
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    origin_repeat_s: float = 30.0
    system_id: int = 1
    heartbeat_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if self.autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot must be ardupilot or px4, got {self.autopilot!r}")
        if self.message not in FORWARD_MESSAGES:
            raise ValueError(f"message must be odometry, vision or mocap, got {self.message!r}")
        if self.frame not in ("frd", "ned"):
            raise ValueError(f"frame must be frd or ned, got {self.frame!r}")
        if self.autopilot == "px4" and self.message == "mocap":
            raise ValueError("PX4's EKF2 does not fuse ATT_POS_MOCAP: use odometry or vision")
        if self.autopilot == "ardupilot" and self.frame == "ned":
            raise ValueError("ArduPilot takes ODOMETRY only in frame LOCAL_FRD: frame frd, not ned")
        for name in (
            "rate_hz",
            "max_age_s",
            "velocity_window_s",
            "offset_window_s",
            "rate_window_s",
            "heartbeat_timeout_s",
        ):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be 1..255, got {self.system_id}")


class _Velocity:
    """Velocity in O [m/s] by a finite difference of positions over at least ``window_s``
    of stamps (NaN until the window is filled)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._hist: deque[tuple[float, tuple[float, float, float]]] = deque()

    def update(self, t: float, p: tuple[float, float, float]) -> tuple[float, float, float]:
        h = self._hist
        if h and t <= h[-1][0]:
            h.clear()  # the sender's clock went back: start again
        h.append((t, p))
        while len(h) > 2 and t - h[1][0] >= self.window_s:
            h.popleft()
        t0, p0 = h[0]
        dt = t - t0
        if dt < self.window_s:
            return (math.nan, math.nan, math.nan)
        return ((p[0] - p0[0]) / dt, (p[1] - p0[1]) / dt, (p[2] - p0[2]) / dt)


class PoseForward:
    """Poses in, the autopilot's external-navigation frames out (module doc).

    Parameters
    ----------
    end : LinkEnd
        Packs (and signs) what goes to the autopilot; its system and component are the
        forwarder's (the vehicle's system, component 197), its peer the autopilot's
        system.
    options : ForwardOptions

    Attributes
    ----------
    events : list of str
        What changed (first pose, dropout, back, origin confirmed), for the caller to
        show and clear.
    read, sent, stale, skipped_no_velocity, origin_sent : int
        Poses offered; poses sent; fresh poses held back as too late; ODOMETRY not sent
        before the velocity is known (ArduPilot fuses its velocity); origins sent.
    """

    def __init__(self, end: Any, options: ForwardOptions) -> None:
        self.end = end
        self.options = options
        self._vel = _Velocity(options.velocity_window_s)
        self._recent: deque[tuple[float, float]] = deque()  # (arrival, stamp), in order
        self.latest: Pose | None = None
        self._velocity = (math.nan, math.nan, math.nan)
        self._last_sent_stamp = -math.inf
        self._next_tick = -math.inf
        self._next_second = -math.inf
        self._start: float | None = None
        self._lost = False
        self.events: list[str] = []
        self.read = 0
        self.sent = 0
        self.stale = 0
        self.skipped_no_velocity = 0
        self.origin_sent = 0
        self.origin_confirmed = False

    def offer(self, pose: Pose) -> None:
        """A pose arrived (non-finite ones are counted and dropped)."""
        self.read += 1
        if not all(map(math.isfinite, (*pose.position_o, *pose.quat_o_flu, pose.stamp_s))):
            return
        if self.latest is None:
            x, y, z = pose.position_o
            self.events.append(f"first pose at ({x:.3f}, {y:.3f}, {z:.3f}) m (O)")
        self._velocity = self._vel.update(pose.stamp_s, pose.position_o)
        self.latest = pose
        r = self._recent
        if r and (pose.arrival_s < r[-1][0] or pose.stamp_s <= r[-1][1]):
            r.clear()  # a clock went back
        r.append((pose.arrival_s, pose.stamp_s))
        keep = self.options.offset_window_s + self.options.rate_window_s
        while r[0][0] < pose.arrival_s - keep:
            r.popleft()

    def _rate(self, now_arrival: float) -> float:
        """The sender clock's rate against the local one [-]: stamps over arrivals across
        the poses of ``rate_window_s`` that arrived before the offset window (1 until
        half a second of them is known; kept within 0.05..2)."""
        edge = now_arrival - self.options.offset_window_s
        old = [(a, st) for a, st in self._recent if a <= edge]
        if len(old) < 2 or old[-1][0] - old[0][0] < 0.5:
            return 1.0
        rate = (old[-1][1] - old[0][1]) / (old[-1][0] - old[0][0])
        return min(max(rate, 0.05), 2.0)

    def _age(self, p: Pose) -> float:
        """How much later than the least delayed recent pose ``p`` arrived [s]: the
        largest ``(a_p - a_q) - (s_p - s_q) / rate`` over the poses ``q`` that arrived in
        the last ``offset_window_s`` (``a`` arrival, ``s`` stamp, ``rate`` the sender
        clock's, :meth:`_rate`). A sender clock that runs slow (a simulator on a loaded
        machine) does not make every pose look late; a backlog after a stall does."""
        rate = self._rate(p.arrival_s)
        edge = p.arrival_s - self.options.offset_window_s
        worst = 0.0
        for a, st in reversed(self._recent):
            if a < edge:
                break
            if a <= p.arrival_s:
                worst = max(worst, (p.arrival_s - a) - (p.stamp_s - st) / rate)
        return worst

    def next_due(self) -> float:
        """The earliest time [s] :meth:`due` may send."""
        return self._next_tick

    def due(self, now: float) -> bytes:
        """The frames to send at ``now`` [s]: the newest pose if it is new, on time and
        the rate allows; ``b""`` otherwise."""
        p = self.latest
        if p is None or now < self._next_tick:
            return b""
        o = self.options
        self._next_tick = max(self._next_tick + 1.0 / o.rate_hz, now)
        fresh = p.stamp_s > self._last_sent_stamp
        if fresh and self._age(p) + (now - p.arrival_s) <= o.max_age_s:
            if self._lost:
                self._lost = False
                self.events.append("poses are back; forwarding")
            vel = self._velocity
            if o.message == "odometry" and not all(map(math.isfinite, vel)):
                self.skipped_no_velocity += 1  # ArduPilot fuses ODOMETRY's velocity
                return b""
            self.sent += 1
            self._last_sent_stamp = p.stamp_s
            return b"".join(self._pack(p, vel))
        if not fresh and now - p.arrival_s > o.max_age_s and not self._lost:
            self._lost = True
            self.events.append(
                f"no pose for {now - p.arrival_s:.2f} s: not forwarding (the autopilot's "
                "estimator sees the dropout)"
            )
        elif fresh:
            self.stale += 1
        return b""

    def _pack(self, p: Pose, vel: tuple[float, float, float]) -> list[bytes]:
        o, end = self.options, self.end
        usec = int(round(p.stamp_s * 1e6))
        if o.message == "mocap":
            return [end.pack_mocap(usec, p.position_o, p.quat_o_flu)]
        nav = xn.NavPose(usec, p.position_o, p.quat_o_flu, vel)
        if o.message == "vision":
            out = [xn.pack_vision_position_estimate(end, nav)]
            if all(map(math.isfinite, vel)):
                out.append(xn.pack_vision_speed_estimate(end, nav))
            return out
        return [xn.pack_odometry(end, nav, frame=o.frame)]

    def housekeeping(self, now: float, heartbeat: bool = True) -> bytes:
        """Once a second: the forwarder's HEARTBEAT (a companion component of the vehicle,
        MAV_TYPE_ONBOARD_CONTROLLER: never the ground station's) and, for ArduPilot, the
        EKF origin until it is confirmed; ``b""`` between."""
        if self._start is None:
            self._start = now
        if now < self._next_second:
            return b""
        self._next_second = now + 1.0
        o = self.options
        frames = [xn.pack_heartbeat(self.end)] * heartbeat
        if (
            o.autopilot == "ardupilot"
            and not self.origin_confirmed
            and now - self._start < o.origin_repeat_s
        ):
            g = o.origin
            frames.append(xn.pack_set_gps_global_origin(self.end, g.lat_deg, g.lon_deg, g.alt_m))
            self.origin_sent += 1
        return b"".join(frames)

    def origin_reported(self) -> None:
        """The autopilot reported its EKF origin (GPS_GLOBAL_ORIGIN): stop sending ours."""
        if not self.origin_confirmed:
            self.origin_confirmed = True
            self.events.append("the autopilot reports its EKF origin (GPS_GLOBAL_ORIGIN)")

    def summary(self) -> dict[str, Any]:
        """The counters, as plain data."""
        return {
            "poses_read": self.read,
            "poses_sent": self.sent,
            "stale": self.stale,
            "skipped_no_velocity": self.skipped_no_velocity,
            "origin_sent": self.origin_sent,
            "origin_confirmed": self.origin_confirmed,
            "message": self.options.message,
            "autopilot": self.options.autopilot,
        }
