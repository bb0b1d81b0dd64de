"""How ``flypend control`` flies: :class:`ClientOptions`, its limits and waits (each
labelled: a MAVLink convention or "assumed"), the flight results and their exit codes
(:data:`EXIT_CODES`), :class:`ClientError` and the operator's :class:`Confirmation`.
The client itself is :mod:`flypend.harness.live.control_client`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

from flypend.harness.nodes.safety import SafetyLimits
from flypend.link.messages import MAV_COMP_ID_AUTOPILOT1

__all__ = [
    "ClientError",
    "ClientOptions",
    "Confirmation",
    "EXIT_CODES",
    "EXIT_MEANINGS",
    "HOVER_PARAMS",
    "SIMULATOR_PARAMS",
]

#: Hover throttle parameter per autopilot, read with PARAM_REQUEST_READ.
HOVER_PARAMS = {"ardupilot": "MOT_THST_HOVER", "px4": "MPC_THR_HOVER"}
#: Parameters that only a simulator has, per autopilot (ArduPilot SITL's SIM_SPEEDUP,
#: PX4 SITL's simulated battery, flypend sitl's own): one answered makes the vehicle a
#: simulator, and no confirmation is asked before arming.
SIMULATOR_PARAMS = {
    "ardupilot": ("SIM_SPEEDUP", "FLYPEND_SITL"),
    "px4": ("SIM_BAT_DRAIN", "FLYPEND_SITL"),
}
#: Status messages asked for before the flight, for the pre-flight summary, with their
#: interval [us]: SYS_STATUS, BATTERY_STATUS, GPS_GLOBAL_ORIGIN and the estimator's
#: (ESTIMATOR_STATUS on PX4, EKF_STATUS_REPORT on ArduPilot).
STATUS_STREAMS = {
    "ardupilot": ((1, 5e5), (147, 1e6), (49, 1e6), (193, 5e5)),
    "px4": ((1, 5e5), (147, 1e6), (49, 1e6), (230, 5e5)),
}
#: How often flight termination is sent until the vehicle accepts it [s], and for how
#: long at most [s] (assumed).
TERMINATE_EVERY_S, TERMINATE_WAIT_S = 0.2, 3.0
#: Largest step of a lockstep barrier over the last one [s] (assumed), on top of the wall
#: time since that one (a SITL without commands runs its clock free, at the wall clock's
#: pace); larger ones (e.g. ts1 = 2**63-1) are refused and counted.
MAX_BARRIER_STEP_S = 1.0
#: The flight ends as ``no_mocap`` if the controller is in NO_MOCAP this long [s] when
#: ``--duration`` is over (a shorter gap there is waited out).
NO_MOCAP_END_S = 1.0
#: Pose stamps accepted in a row before the flight starts (a stale first one re-syncs).
STEADY_SAMPLES = 10
#: How long to wait for the hover-throttle parameter after the first heartbeat [s].
PARAM_WAIT_S = 2.0
#: With a key, a vehicle heard only unsigned this long ends the wait [s] (assumed).
UNSIGNED_WAIT_S = 3.0
#: The ground's HEARTBEAT goes out at least this often [s, wall] (MAVLink: 1 Hz).
HEARTBEAT_PERIOD_S = 1.0
#: ... and this often until the vehicle is heard [s, wall] (assumed): a server that
#: answers only a peer it heard (the SITL) and started after the first one lost it.
DISCOVERY_HEARTBEAT_PERIOD_S = 0.2
#: Re-initialisations of the estimate from a jumping pose feed during the flight that
#: end it as ``pose_jumps`` ("more than once": one may be a real jump of the feed).
MAX_POSE_REINITS = 1
#: SETUP_SIGNING's initial time stamp is this much before the wall clock [s]: ArduPilot
#: signs from 60 s past it, and a receiver refuses stamps over 60 s ahead.
SETUP_SIGNING_LEAD_S = 5.0

#: Flight results and the exit code of ``flypend control`` for each.
EXIT_CODES: dict[str, int] = {
    "flight complete": 0,
    "interrupted": 0,
    "error": 1,
    "vehicle_lost": 3,
    "refused": 4,
    "no_mocap": 5,
    "dropped": 6,
    "left_offboard": 7,
    "not_landed": 8,
    "grounded": 9,
    "pose_jumps": 10,
    "fence": 11,
    "tilt": 12,
    "killed": 13,
    "not_confirmed": 14,
}
EXIT_MEANINGS: dict[str, str] = {
    "flight complete": "flew --duration in offboard (landed and disarmed if asked)",
    "interrupted": "Ctrl-C or SIGTERM; the stream (if it had started) stopped, the exit steps ran",
    "error": "bad arguments or files, no heartbeat or pose within --wait",
    "vehicle_lost": "no HEARTBEAT for --heartbeat-timeout",
    "refused": "arm or mode change refused (DENIED, or not accepted within --wait)",
    "no_mocap": "the controller ended the flight without pose samples (NO_MOCAP)",
    "dropped": "the pendulum dropped after balancing; the vehicle held its position, then landed",
    "left_offboard": "the vehicle left offboard during the flight",
    "not_landed": "--land-on-exit: the vehicle did not report landed; not disarmed",
    "grounded": "the vehicle landed, reported on the ground or disarmed during --duration, unasked",
    "pose_jumps": "the pose feed jumped and re-initialised the estimate more than once, or "
    "two pose feeds interleaved",
    "fence": "the vehicle left --fence (or was outside it before take-off): LAND, or flight "
    "termination with --fence-action terminate",
    "tilt": "the vehicle tilted beyond --max-tilt: as --fence-action",
    "killed": "the kill key or SIGUSR1: flight termination (MAV_CMD_DO_FLIGHTTERMINATION)",
    "not_confirmed": "the operator did not confirm the pre-flight summary; nothing armed",
}


class ClientError(RuntimeError):
    """The vehicle did not do what the flight needs (no heartbeat, no arming, ...).

    ``result`` is the key of :data:`EXIT_CODES` the flight ends with.
    """

    def __init__(self, message: str, result: str = "error") -> None:
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class ClientOptions:
    """How the client flies.

    Attributes
    ----------
    lockstep : {"auto", "on", "off"}
        "auto": lockstep iff the vehicle's HEARTBEAT sets MAV_MODE_FLAG_HIL_ENABLED
        (the flypend SITL with ``--lockstep``; pass "off" for PX4 HITL).
    autopilot : {"auto", "px4", "ardupilot"}
        Which offboard mode to request: PX4 OFFBOARD or ArduCopter GUIDED_NOGPS
        (which needs GUID_OPTIONS bit 3 for thrust to mean thrust). "auto": from the
        HEARTBEAT's autopilot field; any other autopilot is refused.
    full_thrust_mps2 : float or None
        Mass-normalised thrust at wire thrust 1.0 [m/s^2]; None: the scenario's
        plant ``a_max``. On PX4 this is the vehicle's maximum thrust over its mass.
    duration_s : float or None
        Flight time in offboard [s]; None: the scenario's ``duration_s``.
    disarm_on_exit : bool
        Disarm (COMMAND_LONG 400, p1 = 0) after the stream stops, only once the vehicle
        reports landed (or with ``force_disarm``).
    land_on_exit : bool
        Command LAND (MAV_CMD_NAV_LAND) when the flight ends, wait for landed
        (EXTENDED_SYS_STATE, or the autopilot's own disarm), then disarm.
    force_disarm : bool
        Allow a disarm while the vehicle is not known to be on the ground (param2 21196).
    pose_source : {"mocap", "vehicle"}
        Where the vehicle pose comes from: ATT_POS_MOCAP, or the autopilot's own
        estimate (LOCAL_POSITION_NED + ATTITUDE_QUATERNION, requested at
        ``telemetry_rate_hz``). A pendulum marker still needs a mocap source.
    yaw_deg : float or None
        Heading to hold [deg, compass: clockwise from north]; None: the heading of the
        first pose sample.
    telemetry_rate_hz : float
        Rate asked for LOCAL_POSITION_NED and ATTITUDE_QUATERNION [Hz] (assumed).
    telemetry_latency_s : float or None
        Nominal age of the least delayed vehicle pose on arrival [s]; None: the
        scenario's downlink latency.
    heartbeat_timeout_s : float
        A vehicle silent this long [s, wall] ends the flight as ``vehicle_lost``.
    px4_events : str or None
        PX4 event metadata (all_events.json[.xz]) to show EVENT texts.
    signing_key : bytes or None
        MAVLink 2 signing key for every connection.
    setup_signing : bool
        Install ``signing_key`` on the vehicle first (SETUP_SIGNING, while it is
        disarmed, over a link the vehicle trusts: ArduPilot's SERIAL0 or USB), until
        its HEARTBEAT arrives signed with it, then fly signed.
    vehicle_system, mocap_system : int
        MAVLink system ids of the vehicle and of the motion-capture sender.
    vehicle_component : int
        The autopilot's component id (1, MAV_COMP_ID_AUTOPILOT1, by MAVLink
        convention): the vehicle's state is taken from it only, and commands go to it.
    wait_s : float
        Longest wait for the vehicle's heartbeat and first pose, and for arming and
        offboard while the vehicle refuses them as not yet possible [s, wall].
    log_path : str or None
        Write one CSV row per tick to this file
        (:data:`flypend.harness.core.flight_log.CONTROL_LOG_COLUMNS`), through a hidden
        temporary file beside it renamed when the client ends
        (:class:`flypend.harness.results.PendingFile`).
    tick_clock : {"wall", "stamps"}
        "wall": tick every command period of ground time on the local clock (through
        :class:`GroundClock`). "stamps": tick once per command period of the
        motion-capture stamps, the sender's simulated time, so that a physics that
        runs faster (or slower) than real time gets the same controller; the tick at
        ``k P`` runs after the first sample stamped at or past ``k P`` and before the
        next one.
        Needs ``pose_source="mocap"``; not with lockstep.
    safety : SafetyLimits
        Fence, tilt guard and their action, the hold after a pendulum drop
        (:mod:`flypend.harness.nodes.safety`).
    forward_rate_hz : float or None
        Forward the motion-capture pose to the autopilot's estimator at most this often
        [Hz] (:class:`flypend.harness.nodes.pose_forward.PoseForward`, on the
        ``--connect`` link); None: not forwarded. Needs a motion-capture input.
    forward_message : {"odometry", "vision", "mocap"}
        The message the pose is forwarded as.
    forward_frame : {"frd", "ned"}
        ODOMETRY's frame id (:class:`flypend.harness.nodes.pose_forward.ForwardOptions`):
        "ned" (PX4 only) for a PX4 without a magnetometer, whose EKF2 aligns its heading
        to a NED pose only.
    """

    lockstep: Literal["auto", "on", "off"] = "auto"
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    full_thrust_mps2: float | None = None
    duration_s: float | None = None
    disarm_on_exit: bool = False
    land_on_exit: bool = False
    force_disarm: bool = False
    pose_source: Literal["mocap", "vehicle"] = "mocap"
    yaw_deg: float | None = None
    telemetry_rate_hz: float = 50.0
    telemetry_latency_s: float | None = None
    heartbeat_timeout_s: float = 3.0
    px4_events: str | None = None
    signing_key: bytes | None = field(default=None, repr=False)
    setup_signing: bool = False
    vehicle_system: int = 1
    mocap_system: int = 1
    vehicle_component: int = MAV_COMP_ID_AUTOPILOT1
    wait_s: float = 30.0
    log_path: str | None = None
    tick_clock: Literal["wall", "stamps"] = "wall"
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    forward_rate_hz: float | None = None
    forward_message: Literal["odometry", "vision", "mocap"] = "odometry"
    forward_frame: Literal["frd", "ned"] = "frd"

    def __post_init__(self) -> None:
        if self.tick_clock not in ("wall", "stamps"):
            raise ValueError(f"tick_clock must be wall or stamps, got {self.tick_clock!r}")
        if self.tick_clock == "stamps" and (self.pose_source != "mocap" or self.lockstep == "on"):
            raise ValueError("tick_clock stamps needs pose_source mocap and no lockstep")
        if self.lockstep not in ("auto", "on", "off"):
            raise ValueError(f"lockstep must be auto, on or off, got {self.lockstep!r}")
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ValueError(f"autopilot must be auto, px4 or ardupilot, got {self.autopilot!r}")
        if self.pose_source not in ("mocap", "vehicle"):
            raise ValueError(f"pose_source must be mocap or vehicle, got {self.pose_source!r}")
        for name in ("wait_s", "heartbeat_timeout_s", "telemetry_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if self.yaw_deg is not None and not math.isfinite(self.yaw_deg):
            raise ValueError(f"yaw_deg must be finite, got {self.yaw_deg}")
        if self.setup_signing and self.signing_key is None:
            raise ValueError("setup_signing needs a signing_key")
        if not 1 <= self.vehicle_component <= 255:
            raise ValueError(f"vehicle_component must be 1..255, got {self.vehicle_component}")
        r = self.forward_rate_hz
        if r is not None and not (math.isfinite(r) and r > 0):
            raise ValueError(f"forward_rate_hz must be finite and > 0, got {r}")


class Confirmation(Protocol):
    """How the operator confirms the pre-flight summary (a terminal: :mod:`flypend.harness
    .live.operator`). The client keeps its links alive while it waits."""

    def ask(self, text: str) -> None:
        """Show the question ``text``."""

    def answer(self) -> bool | None:
        """The operator's answer so far: True to fly, False not to, None not yet (it
        never blocks)."""
