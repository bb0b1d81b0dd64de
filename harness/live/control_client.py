"""``flypend control``: the controller, unchanged, against any MAVLink vehicle.

The client runs the SAME :class:`flypend.harness.nodes.ground.GroundNode` and
:class:`flypend.controllers.controller.PendulumController` as the co-simulation,
behind pymavlink connection strings (``udpout:127.0.0.1:14540``, ``udpin:0.0.0.0:14550``,
``tcp:127.0.0.1:5760``, ``/dev/ttyUSB0`` with a baud rate): the flypend SITL, PX4,
ArduPilot or a serial radio. The sequence is PX4's offboard recipe:

1. send a ground-station HEARTBEAT once a second until the vehicle's HEARTBEAT, its
   hover throttle (PARAM_REQUEST_READ) and a steady pose stream arrive (mocap, or the
   autopilot's estimate, asked for with MAV_CMD_SET_MESSAGE_INTERVAL);
2. stream SET_ATTITUDE_TARGET at the controller's rate (50 Hz) from the first tick,
   and request arming (COMMAND_LONG 400) until the vehicle reports armed;
3. once armed and with the stream flowing, request OFFBOARD (COMMAND_LONG 176,
   p1 = 1, p2 = 6; on ArduPilot GUIDED_NOGPS, p2 = 20) until the vehicle reports it;
   refusals are retried while they may pass, up to ``wait_s``;
4. fly the scenario for ``duration_s`` in offboard, then stop sending and run the exit
   steps: LAND, wait for landed, disarm (as the options ask).

The flight ends with a result of :data:`EXIT_CODES` (``vehicle_lost`` when the
heartbeat goes silent, ``refused``, ``no_mocap``, ``dropped``, ``grounded`` when the
vehicle lands or disarms unasked, ``pose_jumps``, ...). The vehicle's state is taken
only from its autopilot component (:class:`~flypend.harness.nodes.ground.GroundNode`).
The ground's HEARTBEAT goes out at least once a second of wall time on every
connection, whatever drives the ticks, so that the ground keeps the ports it is the
peer of (a physics back-end's motion capture) when the ticks stop.

Frames and clocks
-----------------
The controller's frame O is turned about z to the heading held (the vehicle's at the
first pose sample after the pre-flight summary, or ``yaw_deg``): :class:`_Reframe`
rotates poses and markers into it. Ground time is the clock of the pose stamps (see
:class:`GroundClock`, which also refuses implausible stamps); in lockstep (module
:mod:`flypend.harness.live.sitl`) it is the vehicle's barrier time and the client ticks
once per barrier.
"""

from __future__ import annotations

import csv
import json
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal, Protocol, TextIO

from flypend.controllers.controller import DIAGNOSTIC_KEYS, PendulumController
from flypend.controllers.modes import Mode
from flypend.controllers.observer import marker_position
from flypend.fmu import spec
from flypend.harness.core.flight_log import CONTROL_LOG_COLUMNS
from flypend.harness.core.ground_side import GroundSide, Reframe
from flypend.harness.core.wiring import GROUND_COMPONENT, GROUND_SYSTEM, signing_config
from flypend.harness.live.ground_clock import GroundClock
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.nodes.pose_forward import ForwardOptions, Pose, PoseForward
from flypend.harness.nodes.preflight import PreflightFacts, preflight_lines, preflight_problems
from flypend.harness.nodes.recording import NULL_RECORDER, Recorder
from flypend.harness.nodes.safety import Breach, SafetyLimits, SafetyMonitor
from flypend.harness.scenario import Scenario
from flypend.link import external_nav as _xn
from flypend.link import frames as _f
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.events import EventMetadata
from flypend.link.framing import (
    MSGID_ATT_POS_MOCAP,
    MSGID_ATTITUDE_QUATERNION,
    MSGID_EXTENDED_SYS_STATE,
    MSGID_LOCAL_POSITION_NED,
    MSGID_PENDULUM_MARKER,
    MSGID_TIMESYNC,
    FrameSplitter,
    frame_msgid,
    frame_stamp_s,
)
from flypend.link.messages import (
    ARM_DISARM_FORCE,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_NAV_LAND,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_MODE_FLAG_HIL_ENABLED,
    Heartbeat,
    MocapPose,
)
from flypend.link.signing import timestamp_from_unix
from flypend.link.transport import Transport
from flypend.link.vehicle_status import (
    OFFBOARD_MODES,
    OffboardMode,
    has_local_position_only,
    mode_name,
)

__all__ = [
    "ClientOptions",
    "ControlClient",
    "GroundClock",
    "ClientError",
    "LOG_COLUMNS",
    "EXIT_CODES",
    "EXIT_MEANINGS",
    "HOVER_PARAMS",
    "SIMULATOR_PARAMS",
    "Confirmation",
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
#: Largest step of a lockstep barrier over the last one [s] (assumed); larger ones
#: (e.g. ts1 = 2**63-1) are refused and counted.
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

#: Columns of the ``--log`` CSV (:data:`flypend.harness.core.flight_log.CONTROL_LOG_COLUMNS`).
LOG_COLUMNS = CONTROL_LOG_COLUMNS
_D_REINITS = DIAGNOSTIC_KEYS.index("gate_reinits")
_D_POSE = [DIAGNOSTIC_KEYS.index(f"est_{n}") for n in ("x", "y", "z", "alpha", "beta", "gamma")]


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
        Write one CSV row per tick (:data:`LOG_COLUMNS`) to this file.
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


class _Reader(threading.Thread):
    def __init__(self, transport: Transport, idx: int, q: queue.Queue) -> None:
        super().__init__(name=f"mavlink-reader-{idx}", daemon=True)
        self.transport, self.idx, self.q = transport, idx, q
        self.stopped = threading.Event()
        self.error: BaseException | None = None
        """The latest error of the transport (a motion-capture source that stopped)."""
        self.reported = ""

    def run(self) -> None:
        tx, q, idx = self.transport, self.q, self.idx
        # a motion-capture source gives each datagram with its frame's arrival time and
        # the latency the system reported (mocap_source.SourceTransport)
        stamped = getattr(tx, "recv_stamped", None)
        while not self.stopped.is_set():
            try:
                if stamped is not None:
                    got = stamped(0.1)
                    if got is not None:
                        data, arrival, age = got
                        q.put((arrival, idx, data, age))
                    continue
                data = tx.recv(0.1)
            except (OSError, ValueError) as exc:  # ValueError: closed under us
                if self.stopped.is_set():
                    return
                self.error = exc
                time.sleep(0.05)
                continue
            if data:
                q.put((time.monotonic(), idx, data))


class ControlClient:
    """The ground station of one flight over real transports.

    Parameters
    ----------
    scenario : Scenario
        Controller configuration, flight duration, nominal mocap latency.
    radio : Transport
        The vehicle's MAVLink connection (commands, telemetry, and mocap unless
        ``mocap`` is given).
    mocap : Transport or None
        A separate motion-capture connection.
    options : ClientOptions
    out : text stream
        Where event lines go.
    recorder : Recorder
        Where the flight is recorded (``--rerun``).
    confirm : Confirmation or None
        Asks the operator to confirm the pre-flight summary before arming, when the
        vehicle is not known to be a simulator; None: never asked.
    kill : callable or None
        True once the operator asks to kill the flight (the kill key, SIGUSR1): flight
        termination at once.
    """

    def __init__(
        self,
        scenario: Scenario,
        radio: Transport,
        mocap: Transport | None = None,
        options: ClientOptions | None = None,
        out: TextIO = sys.stdout,
        *,
        recorder: Recorder = NULL_RECORDER,
        confirm: Confirmation | None = None,
        kill: Callable[[], bool] | None = None,
    ) -> None:
        self.sc = scenario
        self.recorder = recorder
        self.options = opt = options or ClientOptions()
        self.out = out
        self.transports = [radio] + ([mocap] if mocap is not None else [])
        a_max = scenario.plant.get("a_max")
        full = opt.full_thrust_mps2 or float(a_max if a_max is not None else spec.default("a_max"))
        self.full_thrust_mps2 = full
        scale = ThrustScale(full)
        key = opt.signing_key
        self.vehicle_pose = opt.pose_source == "vehicle"
        self.mocap_clock = GroundClock(scenario.mocap.link.latency_s)
        lat = opt.telemetry_latency_s
        self.vehicle_clock = GroundClock(scenario.downlink.latency_s if lat is None else lat)
        # the clock of the pose samples is the ground clock
        self.clock = self.vehicle_clock if self.vehicle_pose else self.mocap_clock
        metadata = EventMetadata.load(opt.px4_events) if opt.px4_events else None
        heading = None if opt.yaw_deg is None else math.radians(90.0 - opt.yaw_deg)
        self.core = GroundSide(
            scenario.controller,
            LinkEnd.ground(
                thrust_scale=scale,
                signing=signing_config(key, 2),
                vehicle_system=opt.vehicle_system,
                vehicle_component=opt.vehicle_component,
                framing=radio.framing,
            ),
            LinkEnd.mocap(
                system_id=GROUND_SYSTEM,
                component_id=GROUND_COMPONENT,
                peer_system=opt.mocap_system,
                signing=signing_config(key, 3),
            ),
            recorder=recorder,
            feed=False,  # the client records the events as it says them
            reframe=self._on_stamp,
            heading=heading,
            request_offboard=True,
            request_arm=True,
            pose_source=opt.pose_source,
            event_metadata=metadata,
            vehicle_component=opt.vehicle_component,
        )
        self.frame: Reframe = self.core.frame
        self.ground = self.core.node
        self.period = 1.0 / scenario.controller.timing.command_rate
        self.duration_s = opt.duration_s if opt.duration_s is not None else scenario.duration_s
        self.lockstep = False
        self._splitters = [FrameSplitter() for _ in self.transports]
        self._framing = [t.framing for t in self.transports]
        self._barriers = [-math.inf for _ in self.transports]
        self.barriers_refused = 0
        self._lockstep_base: float | None = None
        self._arrival = 0.0
        self._age: float | None = None
        self._last_hb_local = -math.inf
        self._last_hb_seen = -math.inf
        self._handshake_end = math.inf
        self._first_hb_local = math.inf
        self._mode_since = 0.0
        self.ticks = 0
        self.ticks_skipped = 0  # wall clock: grid ticks skipped after a stall
        self.first_tick_g = math.nan
        self.max_tick_late_s = 0.0
        self.g = 0.0
        self._last_tick_g = -math.inf
        self._modes_seen: list[str] = []
        self._vehicle_modes: list[dict[str, object]] = []
        self._printed_ground = 0
        self.offboard_at: float | None = None
        self._ended: str | None = None  # a result the vehicle or the feed forced
        self._airborne = False  # EXTENDED_SYS_STATE IN_AIR seen in offboard
        self._reinits_at_offboard = 0.0
        self._interleaved_at_offboard = 0
        self._hb_sent = -math.inf
        self._unsigned_since = math.inf
        self._unsigned_base = (0, 0)
        self.autopilot: str | None = None
        self.hover_thrust: float | None = None
        self.exit_steps: list[str] = []
        self._log = None
        self._confirm = confirm
        self._kill = kill or (lambda: False)
        self.safety = SafetyMonitor(opt.safety)
        self.breach: Breach | None = None
        """Why the safety rules ended the flight (fence, tilt, drop), None if they did not."""
        self.simulator: bool | None = None
        self.preflight: list[str] = []
        self.terminated: str | None = None
        """The flight termination's outcome, None if none was sent."""
        self._readers: list[_Reader] = []
        # the pose to the autopilot's estimator: the core is built once the autopilot
        # is known (its messages and the EKF origin depend on it)
        self.forward: PoseForward | None = None
        self._forward_end = None
        if opt.forward_rate_hz is not None:
            self._forward_end = LinkEnd.mocap(
                system_id=opt.vehicle_system,
                component_id=_xn.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                peer_system=opt.vehicle_system,
                signing=signing_config(key, 6),
                framing=radio.framing,
            )
            self.ground.pose_listener = self._on_mocap_pose
        self._tip: tuple[float, float, float] | None = None
        self._tip_asked = False
        self._terminating = False
        self._heading_said = False

    @property
    def controller(self) -> PendulumController:
        """The ground side's controller (:class:`GroundSide`; replaced before the first
        tick when the vehicle calls for its thrust estimator or ground state)."""
        return self.core.controller

    # --- receiving --------------------------------------------------------------------

    def _on_stamp(self, stamp_s: float) -> float | None:
        if self.lockstep:
            return self._lockstep_base
        if not self.clock.observe(stamp_s, self._arrival, self._age):
            return None
        return self.clock.base

    def _say(self, text: str) -> None:
        print(f"[control {self.g:9.3f}] {text}", file=self.out, flush=True)
        self.recorder.event(self.g, text)

    def _sender_time(self, clock: GroundClock, local: float, frame: bytes) -> float:
        """Arrival time on the sender's clock (for the link's stamp-age statistics)."""
        if self.lockstep:
            b = max(self._barriers)
            return b if b > -math.inf else 0.0
        if clock.ready:
            return clock.stamp_clock(local)
        return math.nan

    def _route(self, arrival: float, idx: int, data: bytes, age: float | None = None) -> None:
        """Bytes of connection ``idx`` that arrived at ``arrival`` [s, local]; ``age`` the
        age on arrival a motion-capture source reported [s], None if not."""
        sp = self._splitters[idx]
        frames = sp.feed(data)
        if self._framing[idx] == "datagram":
            sp.flush()
        self._arrival = arrival
        self._age = age
        gn = self.ground
        for f in frames:
            msgid = frame_msgid(f)
            if msgid == MSGID_ATT_POS_MOCAP or msgid == MSGID_PENDULUM_MARKER:
                t = self._sender_time(self.mocap_clock, arrival, f)
                if t != t:  # the first sample: its age is the nominal latency
                    t = frame_stamp_s(f) + self.mocap_clock.nominal_latency_s
                gn.receive_mocap(t, f, local_s=arrival)
            elif msgid == MSGID_TIMESYNC:
                self._on_timesync(idx, f)
            else:
                t = self._sender_time(self.vehicle_clock, arrival, f)
                if t != t:
                    t = (frame_stamp_s(f) or 0.0) + self.vehicle_clock.nominal_latency_s
                gn.receive_radio(t, f, local_s=arrival)
                if gn.last_heartbeat_t != self._last_hb_seen:
                    self._last_hb_seen = gn.last_heartbeat_t
                    self._last_hb_local = arrival

    # --- the pose to the autopilot's estimator (--forward-pose) --------------------------

    def _start_forwarding(self) -> None:
        """Build the forwarder once the autopilot is known."""
        opt = self.options
        if self._forward_end is None or self.forward is not None:
            return
        try:
            fo = ForwardOptions(
                autopilot=self.autopilot,
                rate_hz=opt.forward_rate_hz,
                message=opt.forward_message,
                frame=opt.forward_frame,
                system_id=opt.vehicle_system,
            )
        except ValueError as exc:
            raise ClientError(f"--forward-pose: {exc}") from None
        self.forward = PoseForward(self._forward_end, fo)
        self._say(
            f"forwarding the motion-capture pose to the {self.autopilot} estimator as "
            f"{fo.message} at up to {fo.rate_hz:g} Hz"
        )

    def _on_mocap_pose(self, msg: MocapPose, local: float) -> None:
        fw = self.forward
        if fw is None:
            return
        fw.offer(Pose(msg.time_usec * 1e-6, msg.position_o, msg.quat_o_flu, local))
        self._forward_send(local)

    def _forward_send(self, now: float) -> None:
        fw = self.forward
        if fw is None:
            return
        if "origin" in self.ground.status:
            fw.origin_reported()
        data = fw.housekeeping(now, heartbeat=False) + fw.due(now)
        if data:
            self.transports[0].send(data)
        for text in fw.events:
            self._say(f"forward-pose: {text}")
        fw.events.clear()

    # --- the pendulum's predicted tip (a motion-capture source without a marker body) -----

    def _publish_tip(self) -> None:
        """After a tick: where the controller expects the pendulum's marker [m, O of the
        pose source], from its projected estimate; None without a pendulum estimate."""
        d = self.controller.diagnostics()
        state = [d.get(f"est_{n}", math.nan) for n in ("x", "y", "z", "alpha", "beta", "gamma")]
        r, s_ = d.get("est_r", math.nan), d.get("est_s", math.nan)
        if not all(map(math.isfinite, (*state, r, s_))):
            self._tip = None
            return
        x, y, z, a, b, c = state
        q = _f.euler_zyx_to_quat(c, b, a)
        m = marker_position((x, y, z), q, r, s_, self.controller.config.plant)
        self._tip = self.frame.to_source(m) if all(map(math.isfinite, m)) else None

    def predicted_tip(self) -> tuple[float, float, float] | None:
        """The pendulum marker the controller expects [m, O of the pose source], or None;
        safe to call from a reader thread (it reads one tuple). The estimate is the one
        the last tick projected over the command latency, so it is at most a command
        period old for the frames that arrive before the next tick."""
        self._tip_asked = True
        return self._tip

    def _on_timesync(self, idx: int, frame: bytes) -> None:
        # each connection's barriers through the link end that reads its signing streams
        end = self.ground.radio if idx == 0 else self.ground.mocap
        t = end.read_barrier(frame, self.options.vehicle_system)
        if t is None:
            return
        if self.ground.vehicle_heartbeat is not None and not self.lockstep:
            return  # a time-sync request of an autopilot (ArduPilot sends them), no barrier
        last = self._barriers[idx]
        if last > -math.inf and not (t <= last + MAX_BARRIER_STEP_S):
            self.barriers_refused += 1  # e.g. ts1 = 2**63-1: refused, counted
            return
        if t > last:
            self._barriers[idx] = t

    def _send_heartbeat(self) -> None:
        hb = self.ground.heartbeat()
        for tx in self.transports:
            tx.send(hb)
        self._hb_sent = time.monotonic()

    def _keepalive(self) -> None:
        """A ground HEARTBEAT on every connection if none went out for
        :data:`HEARTBEAT_PERIOD_S` of wall time: the ground stays the peer of the ports
        it talks to whether or not anything ticks (lockstep barriers, pose stamps)."""
        now = time.monotonic()
        if now - self._hb_sent >= HEARTBEAT_PERIOD_S:
            self._send_heartbeat()
        self._forward_send(now)

    def _drain(self, q: queue.Queue, timeout: float) -> bool:
        self._keepalive()
        try:
            item = q.get(timeout=max(min(timeout, 0.1), 0.0))
        except queue.Empty:
            return False
        self._route(*item)
        deadline = time.monotonic() + 0.05  # back to the caller's stop check soon
        while time.monotonic() < deadline:
            try:
                item = q.get_nowait()
            except queue.Empty:
                return True
            self._route(*item)
        return True

    # --- ticking ----------------------------------------------------------------------

    def _arm_order(self) -> None:
        """PX4 arms in the mode it is in, LOITER on the ground, which needs a global
        position: while its estimator has a local position only (ESTIMATOR_STATUS with
        pos_horiz_rel, without pos_horiz_abs: a motion-capture room), request OFFBOARD
        first and arm in it. With no position yet (a GPS fix to come) the usual order
        waits for it: armed in OFFBOARD then, PX4 SIH's estimate jumped by up to 1 m
        when its GPS was fused. ArduPilot arms in its current mode and then takes
        GUIDED_NOGPS, with or without a position."""
        gn = self.ground
        est = gn.status.get("estimator")
        first = self.autopilot == "px4" and est is not None and has_local_position_only(est)
        if first != gn.offboard_first:
            gn.offboard_first = first
            self._say(
                "PX4 has no global position: requesting OFFBOARD first, then arming in it"
                if first
                else f"arming first, then {gn.offboard_mode.name}"
            )

    def _tick(self, g: float, with_heartbeat: bool) -> None:
        self.g = g
        if not self.ground.vehicle_armed:
            self._arm_order()
        # one datagram per step, frames in the order they were packed (and signed):
        # the SET_ATTITUDE_TARGET first, then mode/arm requests and the heartbeat
        frames = self.core.tick(g)
        if with_heartbeat:
            hb = self.ground.heartbeat()
            frames.append(hb)
            for tx in self.transports[1:]:
                tx.send(hb)
            self._hb_sent = time.monotonic()
        self.transports[0].send(b"".join(frames))
        if self._tip_asked:
            self._publish_tip()
        if g >= self.recorder.next_ground_t:
            self.core.record(g)
        if self._log is not None:
            gn = self.ground
            d = self.controller.diagnostics()
            self._log.writerow(
                [g, int(gn.vehicle_armed), int(gn.vehicle_offboard)]
                + [d.get(k, math.nan) for k in DIAGNOSTIC_KEYS]
            )
        hb = self.ground.vehicle_heartbeat
        if hb is not None:
            vm = self._vehicle_modes
            if not vm or (vm[-1]["custom_mode"], vm[-1]["armed"]) != (hb.custom_mode, hb.armed):
                vm.append({"t": g, "custom_mode": hb.custom_mode, "armed": bool(hb.armed)})
        if not self.ticks:
            self.first_tick_g = g
        self.ticks += 1
        self._last_tick_g = g
        self._report(g)

    def _report(self, g: float) -> None:
        for r in self._readers:
            err, r.error = r.error, None
            if err is not None and str(err) != r.reported:
                r.reported = str(err)
                self._say(f"connection {r.idx}: {err}")
        ev = self.ground.events
        for _t, text in ev[self._printed_ground :]:
            self._say(f"vehicle link: {text}")
        self._printed_ground = len(ev)
        for text in self.clock.events:
            self._say(f"clock: {text}")
        self.clock.events.clear()
        cev = getattr(self.controller, "events", None)
        while cev:
            _t, text = cev.popleft()
            self._say(f"controller: {text}")
        if self.frame.heading is not None and not self._heading_said and self.ticks:
            self._heading_said = True
            self._say(
                f"heading held: {90.0 - math.degrees(self.frame.heading):.1f} deg (compass); "
                "frame O's x axis points there"
            )
        mode = self.controller.mode.name
        if not self._modes_seen or self._modes_seen[-1] != mode:
            self._modes_seen.append(mode)
            self._mode_since = g
            self._say(f"controller: {mode}")
        gn = self.ground
        if self.offboard_at is None:
            if gn.vehicle_offboard and gn.vehicle_armed:
                self.offboard_at = g
                self._reinits_at_offboard = self.controller.diagnostic_values()[_D_REINITS]
                self._interleaved_at_offboard = self.clock.interleaved
                if self.controller.on_ground:  # rest height from here: EKF drift before
                    self.controller.set_on_ground(True)  # arming is no climb
                self._say(f"in offboard; flying {self.sc.name} for {self.duration_s:g} s")
        elif self._ended is None and not self.exit_steps:
            self._check_flight(gn)

    def _check_flight(self, gn: GroundNode) -> None:
        """During the flight: end it if the vehicle landed, disarmed or left offboard
        unasked, if the pose feed jumped more than :data:`MAX_POSE_REINITS` times, or if
        two pose feeds interleave (:class:`GroundClock`)."""
        if gn.landed_state == MAV_LANDED_STATE_IN_AIR:
            self._airborne = True
        why = None
        breach = None if not gn.vehicle_armed else self._safety_breach()
        if not gn.vehicle_armed:
            why, text = "grounded", "the vehicle disarmed during the flight; stopping"
        elif breach is not None:
            self.breach = breach
            why, text = breach.reason, f"{breach.text}; stopping ({breach.action})"
        elif self._airborne and gn.landed_state == MAV_LANDED_STATE_ON_GROUND:
            why, text = "grounded", "the vehicle reports on the ground after lift-off; stopping"
        elif not gn.vehicle_offboard:
            why, text = "left_offboard", "the vehicle left offboard; stopping"
        else:
            n = self.controller.diagnostic_values()[_D_REINITS] - self._reinits_at_offboard
            if n > MAX_POSE_REINITS:
                why = "pose_jumps"
                text = f"the pose feed jumped: estimate re-initialised {n:g} times; stopping"
            elif self.clock.interleaved > self._interleaved_at_offboard:
                why = "pose_jumps"
                text = "two pose feeds interleave (stamps refused as out of order); stopping"
        if why is not None:
            self._ended = why
            self._say(text)

    def _safety_breach(self) -> Breach | None:
        """The safety rules on the tick's projected estimate, turned back into the pose
        source's O (fence, tilt), and the controller's mode (a drop: hold, then land)."""
        d = self.controller.diagnostic_values()
        est = [d[i] for i in _D_POSE]
        if all(map(math.isfinite, est)):
            x, y, z, a, b, c = est
            breach = self.safety.check_pose(
                self.frame.to_source((x, y, z)), _f.euler_zyx_to_quat(c, b, a)
            )
            if breach is not None:
                return breach
        return self.safety.check_drop(self.g, self.controller.mode is Mode.DROPPED)

    def _check_vehicle(self) -> None:
        """Raise ClientError(vehicle_lost) if the vehicle's heartbeat went silent."""
        silent = time.monotonic() - self._last_hb_local
        if silent > self.options.heartbeat_timeout_s:
            raise ClientError(
                f"no HEARTBEAT from the vehicle for {silent:.1f} s "
                f"(--heartbeat-timeout {self.options.heartbeat_timeout_s:g} s)",
                "vehicle_lost",
            )

    def _done(self, g: float) -> str | None:
        self._check_vehicle()
        if self._ended is not None:
            return self._ended
        if self.offboard_at is not None and g - self.offboard_at >= self.duration_s:
            mode = self.controller.mode
            if mode is Mode.NO_MOCAP:
                if g - self._mode_since < NO_MOCAP_END_S:
                    return None  # a gap at the very end: give the samples a chance
                return "no_mocap"
            if Mode.DROPPED.name in self._modes_seen:
                if self.breach is None:  # the drop came within drop_hold_s of the end
                    self.breach = Breach("dropped", "land", "the pendulum dropped; landing")
                return "dropped"
            if self.ground.landed_state == MAV_LANDED_STATE_ON_GROUND:
                self._say("the vehicle reports on the ground at the end: it never took off")
                return "grounded"
            return "flight complete"
        if self.offboard_at is None and self.ticks:
            gn = self.ground
            what = "arm" if not gn.vehicle_armed else "enter offboard"
            r = gn.final_refusal
            if r is not None:
                raise ClientError(f"the vehicle did not {what}: {r}", "refused")
            r = gn.refusal
            if time.monotonic() > self._handshake_end:
                why = f": {r}" if r is not None else ""
                if not why and gn.last_reason:
                    why = f" (last text: {gn.last_reason})"
                raise ClientError(
                    f"the vehicle did not {what} within --wait {self.options.wait_s:g} s{why}",
                    "refused",
                )
        return None

    # --- the flight -------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> dict[str, object]:
        """Fly; return the summary (also printed as one ``control stats`` line).

        Raises
        ------
        ClientError
            The flight could not start or ended abnormally; ``result`` says how (the
            summary is printed first, with that result).
        """
        q: queue.Queue = queue.Queue()
        readers = [_Reader(tx, i, q) for i, tx in enumerate(self.transports)]
        self._readers = readers
        for r in readers:
            r.start()
        asked_to_stop = should_stop

        def should_stop() -> bool:  # a kill stops whatever runs, then terminates
            return asked_to_stop() or self._kill()

        why = "error"
        error: ClientError | None = None
        log_file = None
        if self.options.log_path is not None:
            log_file = open(self.options.log_path, "w", newline="")  # noqa: SIM115
            self._log = csv.writer(log_file)
            self._log.writerow(LOG_COLUMNS)
        try:
            try:
                if self.options.setup_signing:
                    self._setup_signing(q, should_stop)
                self._wait_for_vehicle(q, should_stop)
                if not should_stop():
                    self._preflight(q, should_stop)
                if should_stop():  # before the stream: nothing flew
                    why = "interrupted"
                elif self.lockstep:
                    why = self._fly_lockstep(q, should_stop)
                elif self.options.tick_clock == "stamps":
                    why = self._fly_stamps(q, should_stop)
                else:
                    why = self._fly_realtime(q, should_stop)
            except ClientError as exc:
                error, why = exc, exc.result
                self._say(f"error: {exc}")
            if self._kill() and why in ("interrupted", "flight complete"):
                why = "killed"
                self._say("kill: flight termination")
            if why in ("fence", "tilt", "killed"):
                error = ClientError(self.breach.text if self.breach else "killed", why)
            if self.ticks:
                self._say(f"stopping the setpoint stream ({why})")
            else:
                self._say(f"stopping before the setpoint stream started ({why})")
            if (self.ticks or why == "killed") and why != "vehicle_lost":
                try:
                    ok = self._exit_steps(q, should_stop, why)
                except ClientError as exc:
                    ok = True
                    self._say(f"error: {exc}")
                    if error is None:
                        error, why = exc, exc.result
                if not ok and why in ("flight complete", "interrupted"):
                    why = "not_landed"
                    error = ClientError("the vehicle did not report landed; not disarmed", why)
        finally:
            for r in readers:
                r.stopped.set()
            for r in readers:
                r.join(timeout=1.0)
            if log_file is not None:
                log_file.close()
                self._log = None
        summary = self.summary(why)
        from flypend.harness.results import jsonable  # strict JSON: NaN and inf as null

        strict = json.dumps(jsonable(summary), sort_keys=True, allow_nan=False, default=float)
        print("control stats " + strict, file=self.out)
        self.out.flush()
        if error is not None:
            raise error
        return summary

    def _send_command(self, frame: bytes) -> None:
        self.transports[0].send(frame)

    def _request_streams(self) -> None:
        """Ask for the pose (and landed-state) telemetry with MAV_CMD_SET_MESSAGE_INTERVAL."""
        r = self.ground.radio
        us = 1e6 / self.options.telemetry_rate_hz
        msgs = [(MSGID_EXTENDED_SYS_STATE, 2e5)]
        if self.vehicle_pose:
            msgs += [(MSGID_LOCAL_POSITION_NED, us), (MSGID_ATTITUDE_QUATERNION, us)]
        status = self.ground.status
        if not ("sys_status" in status and "estimator" in status):
            msgs += list(STATUS_STREAMS.get(self.autopilot or "", ()))
        for msgid, interval in msgs:
            self._send_command(r.pack_command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (msgid, interval)))
        params = self.ground.params
        wanted = [HOVER_PARAMS[self.autopilot]] + list(SIMULATOR_PARAMS[self.autopilot])
        if not any(n in params for n in SIMULATOR_PARAMS[self.autopilot]):
            for name in wanted:
                if name not in params:
                    self._send_command(r.pack_param_request_read(name))
        elif wanted[0] not in params:
            self._send_command(r.pack_param_request_read(wanted[0]))

    def _answers_done(self, now: float, end: float) -> bool:
        """The hover throttle, the simulator parameter and the status messages arrived,
        or :data:`PARAM_WAIT_S` passed since the first heartbeat (or ``--wait`` ends)."""
        params, status = self.ground.params, self.ground.status
        sim = any(n in params for n in SIMULATOR_PARAMS[self.autopilot])
        got = HOVER_PARAMS[self.autopilot] in params and sim and "sys_status" in status
        return got or now - self._first_hb_local > PARAM_WAIT_S or now > end - 0.2

    def _wait_for_vehicle(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        end = time.monotonic() + self.options.wait_s
        self._say(
            f"waiting for the vehicle (system {self.options.vehicle_system}) up to "
            f"--wait {self.options.wait_s:g} s"
        )
        next_req = math.inf
        reasons = self.ground.radio.stats.rejected_reasons
        self._unsigned_base = (reasons.get("unsigned", 0), reasons.get("bad_signature", 0))
        while not should_stop():
            now = time.monotonic()
            self._keepalive()
            hb = self.ground.vehicle_heartbeat
            if hb is None and self.options.signing_key is not None:
                self._check_signed(now)
            if hb is not None:
                if self.autopilot is None:
                    self.ground.offboard_mode = self._offboard_mode(hb.autopilot)
                    self._first_hb_local = now
                    next_req = now
                    self._start_forwarding()
                if now >= next_req:  # until the answers come
                    self._request_streams()
                    next_req = now + 1.0
                self._report(self.g)
                mode = self.options.lockstep
                self.lockstep = mode == "on" or (
                    mode == "auto" and bool(hb.base_mode & MAV_MODE_FLAG_HIL_ENABLED)
                )
                params_done = self._answers_done(now, end)
                if self.lockstep and max(self._barriers) > -math.inf:
                    break
                steady = self.clock.ready and self.clock.accepted_run >= STEADY_SAMPLES
                if not self.lockstep and steady and params_done:
                    break
            if now > end:
                if hb is None:
                    foreign = self.ground.radio.stats.rejected_reasons.get("foreign_system", 0)
                    missing = "HEARTBEAT"
                    if foreign:
                        raise ClientError(
                            f"no HEARTBEAT from the vehicle within {self.options.wait_s:g} s "
                            f"(system {self.options.vehicle_system}; {foreign} frames from "
                            "other systems refused: --vehicle-system?)"
                        )
                elif self.lockstep:
                    missing = "lockstep barrier (TIMESYNC)"
                elif self.vehicle_pose:
                    missing = (
                        "pose (LOCAL_POSITION_NED + ATTITUDE_QUATERNION; the autopilot "
                        "has no position estimate yet?)"
                    )
                else:
                    missing = (
                        "motion capture (ATT_POS_MOCAP from system "
                        f"{self.options.mocap_system}; a real vehicle needs --mocap URL "
                        "or --pose-source vehicle)"
                    )
                raise ClientError(f"no {missing} from the vehicle within {self.options.wait_s:g} s")
            self._drain(q, 0.05)
        if should_stop():
            return
        self._handshake_end = time.monotonic() + self.options.wait_s
        self._configure_controller()
        hb = self.ground.vehicle_heartbeat
        if hb is not None:
            self._last_hb_local = time.monotonic()
            mode = self.ground.offboard_mode
            self._say(
                f"vehicle {hb.system_id}/{hb.component_id}: type {hb.mav_type}, autopilot "
                f"{hb.autopilot}, armed {hb.armed}, custom mode 0x{hb.custom_mode:08x}; "
                f"lockstep {'on' if self.lockstep else 'off'}; will request {mode.name}"
            )

    def _pose_source_text(self) -> str:
        if self.vehicle_pose:
            return "the autopilot's estimate (LOCAL_POSITION_NED + ATTITUDE_QUATERNION)"
        tx = self.transports[-1]
        desc = getattr(tx, "description", None)
        return desc or f"motion capture, ATT_POS_MOCAP from system {self.options.mocap_system}"

    def _preflight(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        """Before arming: the summary (battery, estimator, mode, pose, fence, tilt guard,
        forwarding), the problems that stop the flight (the vehicle outside the fence or
        tilted), and the operator's confirmation when the vehicle is not known to be a
        simulator (``confirm``; the links stay alive while it waits)."""
        gn, opt = self.ground, self.options
        hb = gn.vehicle_heartbeat
        sim_names = SIMULATOR_PARAMS.get(self.autopilot or "", ())
        if self.lockstep or any(n in gn.params for n in sim_names):
            self.simulator = True
        sample = self.frame.last_seen if self.lockstep else self.frame.last_sample
        path = [self.frame.to_source(p) for p in self.controller.nominal_path()]
        fw = self.forward
        facts = PreflightFacts(
            vehicle=f"{opt.vehicle_system}/{opt.vehicle_component} {self.autopilot}",
            mode="unknown" if hb is None else mode_name(
                hb.autopilot, hb.custom_mode, hb.base_mode, hb.mav_type
            ),
            armed=bool(hb is not None and hb.armed),
            simulator=self.simulator,
            status=dict(gn.status),
            pose_source=self._pose_source_text(),
            position_o=None if sample is None else sample.position,
            quat_o_flu=None if sample is None else sample.quaternion,
            limits=opt.safety,
            path_o=path,
            forwarding=None
            if fw is None
            else f"{fw.options.message} at up to {fw.options.rate_hz:g} Hz",
        )  # fmt: skip
        self.preflight = preflight_lines(facts)
        for line in self.preflight:
            self._say(f"pre-flight: {line}")
        problems = preflight_problems(facts)
        if problems:
            why = "fence" if "fence" in problems[0] else "tilt"
            raise ClientError("; ".join(problems), why)
        if self._confirm is not None and self.simulator is not True:
            self._confirm.ask(
                "The vehicle is not known to be a simulator. Arm and fly? [y/N] (--yes skips this)"
            )
            while True:
                ans = self._confirm.answer()
                if ans is not None or should_stop():
                    break
                self._drain(q, 0.05)
                self._report(self.g)
                self._check_vehicle()
            if should_stop():
                return
            if not ans:
                raise ClientError("not confirmed: nothing armed", "not_confirmed")
            self._say("confirmed by the operator")
        if not self.frame.fixed_heading:
            # the heading to hold is the vehicle's now, at the stream's start: an
            # autopilot's estimate aligns its yaw only after its first samples (PX4's EKF2
            # to the external vision's); the controller starts again from the next sample
            self.frame.reset()
        self._handshake_end = time.monotonic() + opt.wait_s

    def _check_signed(self, now: float) -> None:
        """With a key: a vehicle heard only unsigned (or signed with another key) for
        :data:`UNSIGNED_WAIT_S` does not have the key, or no signing at all: say so at
        once rather than wait out --wait."""
        reasons = self.ground.radio.stats.rejected_reasons
        unsigned = reasons.get("unsigned", 0) - self._unsigned_base[0]
        forged = reasons.get("bad_signature", 0) - self._unsigned_base[1]
        if unsigned <= 0 and forged <= 0:
            return
        self._unsigned_since = min(self._unsigned_since, now)
        if now - self._unsigned_since < UNSIGNED_WAIT_S:
            return
        span = f"in {now - self._unsigned_since:.1f} s"
        if forged > 0:
            raise ClientError(
                f"the vehicle signs with another key ({forged} frames refused {span}): "
                "check --signing-key"
            )
        raise ClientError(
            f"the vehicle sends unsigned frames only ({unsigned} refused {span}): it has "
            "no signing key. ArduPilot: install it with --setup-signing; PX4 1.17 has no "
            "MAVLink 2 signing: fly it without --signing-key (README, security model)"
        )

    def _setup_signing(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        """Install the key on the vehicle: SETUP_SIGNING once a second (signed with the
        key itself; a vehicle without a key takes it unsigned too) until a HEARTBEAT of
        the vehicle verifies with it, within ``wait_s``. ArduPilot takes it only while
        disarmed and stores it (eeprom); PX4 1.17 ignores it."""
        opt, radio = self.options, self.ground.radio

        def reader(key: bytes | None) -> LinkEnd:  # the flight's counters stay the flight's
            return LinkEnd.ground(
                thrust_scale=radio.thrust_scale,
                signing=signing_config(key, 2),
                vehicle_system=opt.vehicle_system,
                vehicle_component=opt.vehicle_component,
                framing=radio.framing,
            )

        plain, signed_end = reader(None), reader(opt.signing_key)
        target = (opt.vehicle_system, opt.vehicle_component)
        end = time.monotonic() + opt.wait_s
        seen = None
        next_send = 0.0
        while not should_stop():
            now = time.monotonic()
            if now >= next_send:
                self._send_heartbeat()
                ts = timestamp_from_unix(time.time() - SETUP_SIGNING_LEAD_S)
                self._send_command(radio.pack_setup_signing(opt.signing_key, ts, *target))
                next_send = now + 1.0
            try:
                _arrival, idx, data = q.get(timeout=0.1)[:3]
            except queue.Empty:
                data, idx = b"", -1
            if idx == 0:
                for m in plain.feed(data, 0.0):
                    if type(m) is Heartbeat and m.component_id == target[1]:
                        if m.armed:
                            raise ClientError(
                                "--setup-signing: the vehicle is armed; it takes a key only "
                                "disarmed"
                            )
                        if seen is None:
                            seen = m
                            self._say(f"installing the signing key on {target[0]}/{target[1]}")
                signed = [
                    m
                    for m in signed_end.feed(data, 0.0)
                    if type(m) is Heartbeat and m.component_id == target[1]
                ]
                if signed:
                    self._say("the vehicle signs with the key: installed")
                    return
            if time.monotonic() > end:
                px4 = seen is not None and seen.autopilot == MAV_AUTOPILOT_PX4
                raise ClientError(
                    "--setup-signing: no HEARTBEAT signed with the key within "
                    f"--wait {opt.wait_s:g} s"
                    + (
                        " (PX4 1.17 has no MAVLink 2 signing)"
                        if px4
                        else " (is the link one the vehicle takes a key on?)"
                        if seen is not None
                        else f" (nothing heard from system {opt.vehicle_system})"
                    )
                )

    def _configure_controller(self) -> None:
        """Before the first tick: the thrust estimator and the ground state, if they apply.

        A vehicle that answers the hover-throttle parameter is a real autopilot: the
        controller then estimates its thrust gain (seeded from that parameter), and
        starts on the ground if the vehicle reports landed (EXTENDED_SYS_STATE).
        """
        name = HOVER_PARAMS.get(self.autopilot or "")
        value = self.ground.params.get(name) if name else None
        on_ground = self.ground.landed_state == MAV_LANDED_STATE_ON_GROUND
        cfg = self.sc.controller
        estimate = cfg.thrust_estimator or value is not None
        if estimate != cfg.thrust_estimator or on_ground != cfg.start_on_ground:
            self.core.set_controller(
                replace(cfg, thrust_estimator=estimate, start_on_ground=on_ground)
            )
        self._say(
            f"thrust estimator {'on' if estimate else 'off'}; "
            f"{'on the ground' if on_ground else 'in the air'} at the start"
        )
        if value is None:
            return
        if not 0.0 < value < 1.0:
            self._say(f"{name} = {value:g} is no hover throttle; not used")
            return
        a = value * self.full_thrust_mps2
        try:
            self.controller.set_hover_thrust(a)
        except ValueError as exc:
            raise ClientError(
                f"{name} = {value:.3f} at --full-thrust {self.full_thrust_mps2:g} m/s^2: {exc}"
            ) from None
        self.hover_thrust = value
        self._say(f"{name} = {value:.3f}: hover thrust seeded at {a:.2f} m/s^2 of command")

    def _offboard_mode(self, autopilot: int) -> OffboardMode:
        choice = self.options.autopilot
        if choice == "auto":
            if autopilot == MAV_AUTOPILOT_PX4:
                choice = "px4"
            elif autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
                choice = "ardupilot"
            else:
                raise ClientError(
                    f"the vehicle's autopilot is {autopilot}, neither PX4 (12) nor ArduPilot "
                    "(3); pass --autopilot px4 or --autopilot ardupilot"
                )
        self.autopilot = choice
        return OFFBOARD_MODES[choice]

    def _fly_realtime(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        clock, P = self.clock, self.period
        k = math.ceil(clock.ground(time.monotonic()) / P)
        hb_every = max(1, round(1.0 / P))
        caught_up = False
        while not should_stop():
            t_tick = clock.local(k * P)
            now = time.monotonic()
            if now < t_tick:
                self._drain(q, t_tick - now)
                continue
            late = now - t_tick
            if late > 5 * P and not caught_up:
                # the process stalled: first what arrived meanwhile (the newest pose is
                # in the backlog), once, then the tick
                caught_up = True
                self._drain(q, P)
                continue
            caught_up = False
            if late > self.max_tick_late_s:
                self.max_tick_late_s = late
            if late > 5 * P:  # the process stalled: skip the missed ticks, keep the grid
                k_now = math.ceil(clock.ground(now) / P)
                self.ticks_skipped += max(0, k_now - k)
                k = max(k, k_now)
            self._tick(k * P, k % hb_every == 0)
            k += 1
            why = self._done(self.g)
            if why:
                return why
        return "interrupted"

    def _stamp_ground(self) -> float:
        clock = self.clock
        return clock.last_stamp - clock.base if clock.ready else -math.inf

    def _fly_stamps(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        """Tick at every ``k P`` of ground time the accepted pose stamps reach.

        Items are routed one at a time and the due ticks run before the next one, so
        the controller sees the same samples before each tick whatever the wall-clock
        pacing (a burst of queued samples is not read ahead of its ticks).
        """
        P = self.period
        k = max(0, math.floor(self._stamp_ground() / P + 1e-9))
        hb_every = max(1, round(1.0 / P))
        last_tick = time.monotonic()
        while not should_stop():
            while k * P <= self._stamp_ground() + 1e-9:
                self._tick(k * P, k % hb_every == 0)
                k += 1
                last_tick = time.monotonic()
                why = self._done(self.g)
                if why:
                    return why
            self._keepalive()  # no stamp, no tick: the heartbeat goes on
            try:
                item = q.get(timeout=0.1)
            except queue.Empty:
                self._check_vehicle()
                silent = time.monotonic() - last_tick
                if silent > self.options.heartbeat_timeout_s:
                    raise ClientError(
                        f"no motion-capture stamp for {silent:.1f} s (--tick-clock stamps)",
                        "no_mocap",
                    ) from None
                continue
            self._route(*item)
        return "interrupted"

    def _fly_lockstep(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        hb_every = max(1, round(1.0 / self.period))
        last_progress = time.monotonic()
        while not should_stop():
            b = min(self._barriers)
            if self._lockstep_base is None and b > -math.inf:
                self._lockstep_base = b
            if b > -math.inf and b - self._lockstep_base > self._last_tick_g + 1e-9:
                g = b - self._lockstep_base
                self._tick(g, self.ticks % hb_every == 0)
                last_progress = time.monotonic()
                why = self._done(g)
                if why:
                    return why
                continue
            if time.monotonic() - last_progress > 5.0:
                raise ClientError("lockstep: no barrier from the vehicle for 5 s", "vehicle_lost")
            self._drain(q, 0.1)
        return "interrupted"

    # --- ending the flight ------------------------------------------------------------

    def _wait(self, q, should_stop, seconds: float, done: Callable[[], bool], every, send) -> bool:
        """Drain telemetry until ``done()``, calling ``send()`` every ``every`` s."""
        end = time.monotonic() + seconds
        next_send = 0.0
        while time.monotonic() < end:
            if done():
                return True
            if self._kill() and not self._terminating:
                return False  # the caller terminates the flight
            if time.monotonic() >= next_send:
                send()
                next_send = time.monotonic() + every
            self._drain(q, 0.05)
            self._report(self.g)
        return done()

    def _land_accepted(self) -> bool:
        return any(text == "land ack: ACCEPTED" for _t, text in self.ground.events)

    def _landed(self) -> bool:
        # armed as the latest heartbeat or ACK says (a lockstep flight of a second may
        # have seen no heartbeat since arming)
        gn = self.ground
        return gn.landed_state == MAV_LANDED_STATE_ON_GROUND or not gn.vehicle_armed

    def _termination_refused(self) -> bool:
        r = self.ground.refusal
        return r is not None and r.command == MAV_CMD_DO_FLIGHTTERMINATION

    def _terminated(self) -> bool:
        """The vehicle accepted the flight termination or reports disarmed."""
        gn = self.ground
        accepted = any(text == "flight termination ack: ACCEPTED" for _t, text in gn.events)
        return accepted or not gn.vehicle_armed

    def _terminate(self, q, should_stop) -> bool:
        """MAV_CMD_DO_FLIGHTTERMINATION (param1 = 1: the motors stop; ArduCopter disarms,
        PX4 forces its failsafe outputs and latches until a reboot), sent every
        :data:`TERMINATE_EVERY_S` until the vehicle accepts it or reports disarmed."""
        gn = self.ground
        self._terminating = True
        self.exit_steps.append("terminate")
        self._say("FLIGHT TERMINATION (MAV_CMD_DO_FLIGHTTERMINATION): the motors stop")
        gn.refusal = None
        ok = self._wait(
            q,
            should_stop,
            TERMINATE_WAIT_S,
            lambda: self._terminated() or (self._termination_refused() and gn.refusal.permanent),
            TERMINATE_EVERY_S,
            lambda: self._send_command(
                gn.radio.pack_command_long(MAV_CMD_DO_FLIGHTTERMINATION, (1.0,))
            ),
        )
        if ok and self._terminated():
            self.terminated = "accepted"
            self._say("flight termination accepted")
        else:
            refused = self._termination_refused()
            self.terminated = "refused" if refused else "unconfirmed"
            why = f": {gn.refusal}" if refused else ""
            self._say(f"flight termination not confirmed by the vehicle{why}")
        return True

    def _exit_steps(self, q, should_stop, why: str) -> bool:
        """LAND, wait for landed, disarm, as the options and the end ask; or flight
        termination (a kill, or the safety rules with action ``terminate``). False if
        the vehicle did not report landed."""
        opt, gn = self.options, self.ground
        gn.request_arm = False
        gn.request_offboard = False
        radio = gn.radio
        action = self.breach.action if self.breach is not None else None
        if why == "killed" or action == "terminate":
            return self._terminate(q, should_stop)
        land = opt.land_on_exit or action == "land"
        if land and not self._landed():
            self._say("commanding LAND (MAV_CMD_NAV_LAND)")
            self.exit_steps.append("land")
            gn.refusal = None
            ok = self._wait(
                q,
                should_stop,
                max(opt.wait_s, 30.0),
                self._landed,
                1.0,
                lambda: (
                    None
                    if self._land_accepted()
                    else self._send_command(radio.pack_command_long(MAV_CMD_NAV_LAND, ()))
                ),
            )
            if self._kill():
                return self._terminate(q, should_stop)
            if not ok:
                self._say("the vehicle did not report landed")
                return False
            self._say("landed")
            self.exit_steps.append("landed")
            self.controller.set_on_ground(True)
        if not (opt.disarm_on_exit or land or opt.force_disarm):
            return True
        if not gn.vehicle_armed:
            self._say("disarmed")
            self.exit_steps.append("disarmed")
            return True
        force = False
        if gn.landed_state != MAV_LANDED_STATE_ON_GROUND:
            if not opt.force_disarm:
                self._say(
                    "not disarming: the vehicle does not report landed "
                    "(--land-on-exit lands first; --force-disarm disarms in the air)"
                )
                return not land
            force = True
        self.exit_steps.append("force disarm" if force else "disarm")
        p = (0.0, ARM_DISARM_FORCE) if force else (0.0,)
        disarmed = self._wait(
            q,
            should_stop,
            3.0 if self.lockstep else 2.0,
            lambda: gn.vehicle_heartbeat is not None and not gn.vehicle_heartbeat.armed,
            0.3,
            lambda: self._send_command(radio.pack_command_long(MAV_CMD_COMPONENT_ARM_DISARM, p)),
        )
        if self._kill() and not disarmed:
            return self._terminate(q, should_stop)
        if disarmed:
            self._say("disarmed")
            self.exit_steps.append("disarmed")
        else:
            self._say("disarm sent; no confirmation from the vehicle")
        return True

    def summary(self, why: str) -> dict[str, object]:
        """Plain-data summary of the flight."""
        modes = self._modes_seen
        final = self.controller.mode
        return {
            "result": why,
            "exit_code": EXIT_CODES.get(why, 1),
            "lockstep": self.lockstep,
            "pose_source": self.options.pose_source,
            "ticks": self.ticks,
            "ticks_skipped": self.ticks_skipped,
            "ground_time_s": self.g,
            "first_tick_s": self.first_tick_g,
            "offboard_at_s": self.offboard_at,
            "flight_s": None if self.offboard_at is None else self.g - self.offboard_at,
            "modes": modes,
            "final_mode": final.name,
            "balanced": final.balancing and Mode.DROPPED.name not in modes,
            "max_tick_late_s": self.max_tick_late_s,
            "clock_offset_s": self.clock.offset if self.clock.ready else None,
            "clock_base_s": self.clock.base,
            "vehicle_modes": list(self._vehicle_modes),
            "clock_refused": dict(self.clock.refused),
            "clock_resyncs": self.clock.resyncs,
            "clock_interleaved_s": self.clock.interleaved,
            "barriers_refused": self.barriers_refused,
            "heading_deg": None
            if self.frame.heading is None
            else 90.0 - math.degrees(self.frame.heading),
            "hover_throttle": self.hover_thrust,
            "landed_state": self.ground.landed_state,
            "autopilot_component": self.ground.vehicle_component,
            "other_components": dict(self.ground.ignored),
            "pose_reinits": self.controller.diagnostic_values()[_D_REINITS],
            "exit_steps": list(self.exit_steps),
            "breach": None
            if self.breach is None
            else {
                "reason": self.breach.reason,
                "action": self.breach.action,
                "text": self.breach.text,
            },
            "terminated": self.terminated,
            "simulator": self.simulator,
            "safety": {
                "fence": None
                if self.options.safety.fence is None
                else str(self.options.safety.fence),
                "max_tilt_deg": self.options.safety.max_tilt_deg,
                "action": self.options.safety.action,
            },
            "forward": None if self.forward is None else self.forward.summary(),
            "radio_rx": self.ground.radio.stats.as_dict(),
            "mocap_rx": self.ground.mocap.stats.as_dict(),
            "garbage_bytes": sum(s.garbage_bytes for s in self._splitters),
            "transports": [
                t.stats() if callable(getattr(t, "stats", None)) else {} for t in self.transports
            ],
            "last_command": list(self.ground.last_command),
            "estimate": {
                k: v for k, v in self.controller.diagnostics().items() if k.startswith("est_")
            },
        }
