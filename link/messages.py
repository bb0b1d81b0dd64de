"""Decoded link messages: typed, immutable, in the project's frames.

Every message a :class:`flypend.link.codec.LinkEnd` delivers is one of these
named tuples (cheap to build on the hot path, immutable, typed). Positions and
velocities are in O (ENU, z up) [m, m/s], body rates about body FLU axes
[rad/s], quaternions scalar first, body FLU -> O. Time stamps keep MAVLink's
integer units (``time_boot_ms`` [ms], ``time_usec`` [us]) of the sender's clock.
"""

from typing import NamedTuple

__all__ = [
    "AttitudeTargetCmd",
    "MocapPose",
    "MarkerSample",
    "Heartbeat",
    "CommandLong",
    "CommandAck",
    "Attitude",
    "LocalPosition",
    "AttitudeQuaternion",
    "StatusText",
    "ExtendedSysState",
    "ParamValue",
    "Event",
    "SysStatus",
    "BatteryStatus",
    "EstimatorStatus",
    "GpsOrigin",
    "ParamRequest",
    "Decoded",
    "MAV_RESULT_NAMES",
    "MAV_SEVERITY_NAMES",
    "MAV_CMD_NAV_LAND",
    "MAV_CMD_DO_FLIGHTTERMINATION",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_COMP_ID_AUTOPILOT1",
    "MAV_LANDED_STATE_ON_GROUND",
    "MAV_LANDED_STATE_IN_AIR",
    "ARM_DISARM_FORCE",
    "result_name",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "PX4_CUSTOM_MAIN_MODE_OFFBOARD",
    "ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_TEMPORARILY_REJECTED",
    "MAV_RESULT_DENIED",
    "MAV_RESULT_UNSUPPORTED",
    "MAV_RESULT_FAILED",
    "MAV_TYPE_QUADROTOR",
    "MAV_TYPE_GCS",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_INVALID",
    "MAV_AUTOPILOT_PX4",
    "MAV_STATE_STANDBY",
    "MAV_STATE_ACTIVE",
    "MAV_STATE_CRITICAL",
    "MAV_MODE_FLAG_HIL_ENABLED",
    "MAV_SEVERITY_WARNING",
    "MAV_SEVERITY_DEBUG",
    "MAV_LANDED_STATE_NAMES",
    "MAV_CMD_PLACE_PENDULUM",
    "PX4_CUSTOM_MAIN_MODE_AUTO",
    "PX4_CUSTOM_SUB_MODE_AUTO_LOITER",
    "PX4_CUSTOM_SUB_MODE_AUTO_LAND",
    "COPTER_MODE_GUIDED_NOGPS",
]

# MAVLink common.xml constants used on this link (values fixed by the standard).
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
#: Set in a HEARTBEAT's base_mode by a simulator that runs in lockstep with its ground.
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
#: A component that is no autopilot (a ground station, a companion computer).
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
# PX4's custom modes (px4_custom_mode.h): HEARTBEAT custom_mode has the main mode in
# bits 16-23 and the sub mode in bits 24-31 (:func:`flypend.link.vehicle_status.px4_custom_mode`).
PX4_CUSTOM_MAIN_MODE_AUTO = 4
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
PX4_CUSTOM_SUB_MODE_AUTO_LOITER = 3
PX4_CUSTOM_SUB_MODE_AUTO_LAND = 6
#: ArduCopter's mode number of GUIDED_NOGPS (ArduCopter's ``mode.h``; HEARTBEAT custom_mode).
COPTER_MODE_GUIDED_NOGPS = 20
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE = 0x80
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_CMD_NAV_LAND = 21
#: Flight termination: param1 = 1 stops the motors at once (ArduCopter disarms; PX4
#: forces its failsafe outputs and latches until a reboot).
MAV_CMD_DO_FLIGHTTERMINATION = 185
MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: The autopilot's component id by MAVLink convention (MAV_COMPONENT).
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
#: MAV_LANDED_STATE names (common.xml).
MAV_LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
#: flypend's own COMMAND_LONG to the physics' motion-capture port: place the pendulum
#: upright on the vehicle (MAV_CMD_USER_1).
MAV_CMD_PLACE_PENDULUM = 31010
#: COMMAND_LONG 400 param2 that forces an arm or disarm (PX4 and ArduPilot).
ARM_DISARM_FORCE = 21196.0

#: MAV_RESULT names (common.xml).
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}
#: MAV_SEVERITY names (common.xml), 0 = most severe.
MAV_SEVERITY_NAMES = (
    "EMERGENCY",
    "ALERT",
    "CRITICAL",
    "ERROR",
    "WARNING",
    "NOTICE",
    "INFO",
    "DEBUG",
)
MAV_SEVERITY_WARNING = MAV_SEVERITY_NAMES.index("WARNING")  # 4
MAV_SEVERITY_DEBUG = MAV_SEVERITY_NAMES.index("DEBUG")  # 7


def result_name(result: int) -> str:
    """MAV_RESULT ``result`` by name (``"RESULT_<n>"`` for an unknown value)."""
    return MAV_RESULT_NAMES.get(result, f"RESULT_{result}")


class AttitudeTargetCmd(NamedTuple):
    """A body-rate + thrust command (from SET_ATTITUDE_TARGET, type_mask 0x80).

    Attributes
    ----------
    time_boot_ms : int
        Sender's time stamp [ms].
    omega_flu : tuple of 3 float
        Commanded body rates about body FLU x, y, z [rad/s].
    a_mps2 : float
        Mass-normalised collective thrust along body +z [m/s^2]
        (wire thrust in [0, 1] times the link's thrust scale).
    signed : bool
        True if the frame carried a valid MAVLink 2 signature.
    """

    time_boot_ms: int
    omega_flu: tuple[float, float, float]
    a_mps2: float
    signed: bool


class MocapPose(NamedTuple):
    """Vehicle pose from ATT_POS_MOCAP.

    Attributes
    ----------
    time_usec : int
        Capture time stamp [us].
    position_o : tuple of 3 float
        Vehicle position in O (ENU) [m].
    quat_o_flu : tuple of 4 float
        Attitude, body FLU -> O, scalar first.
    """

    time_usec: int
    position_o: tuple[float, float, float]
    quat_o_flu: tuple[float, float, float, float]


class MarkerSample(NamedTuple):
    """Pendulum top marker from PENDULUM_MARKER (flypend dialect, id 48100).

    Attributes
    ----------
    time_usec : int
        Capture time stamp [us], same base as :class:`MocapPose`.
    marker_o : tuple of 3 float
        Marker position in O (ENU) [m].
    quality : int
        0 = not tracked (``marker_o`` invalid), 1..255 = tracked.
    """

    time_usec: int
    marker_o: tuple[float, float, float]
    quality: int


class Heartbeat(NamedTuple):
    """HEARTBEAT: who is on the link and in which state.

    ``mav_type``, ``autopilot``, ``base_mode``, ``system_status`` use the MAV_TYPE,
    MAV_AUTOPILOT, MAV_MODE_FLAG and MAV_STATE enums of common.xml; ``custom_mode``
    is autopilot specific (PX4: main mode in bits 16-23).
    """

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        """True if MAV_MODE_FLAG_SAFETY_ARMED is set."""
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


class CommandLong(NamedTuple):
    """COMMAND_LONG addressed to this end (only supported commands are delivered).

    Attributes
    ----------
    command : int
        MAV_CMD id (400 arm/disarm, 176 set mode).
    params : tuple of 7 float
        param1..param7.
    confirmation : int
        0 for the first transmission, incremented on retries.
    source_system, source_component : int
        Who sent it (the ACK goes back there).
    signed : bool
        True if the frame carried a valid MAVLink 2 signature.
    """

    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int
    source_system: int
    source_component: int
    signed: bool


class CommandAck(NamedTuple):
    """COMMAND_ACK: result (MAV_RESULT) of a COMMAND_LONG."""

    command: int
    result: int
    source_system: int
    source_component: int


class Attitude(NamedTuple):
    """Vehicle attitude telemetry (from ATTITUDE), converted to the project's frames.

    Attributes
    ----------
    time_boot_ms : int
        Vehicle time stamp [ms].
    quat_o_flu : tuple of 4 float
        Attitude, body FLU -> O, scalar first.
    omega_flu : tuple of 3 float
        Body rates about FLU axes [rad/s].
    """

    time_boot_ms: int
    quat_o_flu: tuple[float, float, float, float]
    omega_flu: tuple[float, float, float]


class LocalPosition(NamedTuple):
    """Vehicle position telemetry (from LOCAL_POSITION_NED), in O (ENU) [m, m/s]."""

    time_boot_ms: int
    position_o: tuple[float, float, float]
    velocity_o: tuple[float, float, float]


class AttitudeQuaternion(Attitude):
    """Vehicle attitude from ATTITUDE_QUATERNION: the fields of :class:`Attitude`; its
    own type, so that a receiver can prefer it to ATTITUDE."""

    __slots__ = ()


class StatusText(NamedTuple):
    """One STATUSTEXT frame (a chunk; :class:`flypend.link.status.StatusJoiner` joins them).

    Attributes
    ----------
    severity : int
        MAV_SEVERITY, 0 (EMERGENCY) .. 7 (DEBUG).
    text : str
        This chunk's text (up to 50 characters, NUL padding removed).
    msg_id : int
        STATUSTEXT ``id``: 0 = a single-chunk text; otherwise all chunks of one text
        share it.
    chunk_seq : int
        Position of this chunk in its text, from 0.
    source_system, source_component : int
        Sender.
    """

    severity: int
    text: str
    msg_id: int
    chunk_seq: int
    source_system: int
    source_component: int


class ExtendedSysState(NamedTuple):
    """EXTENDED_SYS_STATE: ``landed_state`` is MAV_LANDED_STATE (1 on ground, 2 in air, ...)."""

    vtol_state: int
    landed_state: int


class ParamRequest(NamedTuple):
    """PARAM_REQUEST_READ addressed to this end: parameter ``name`` (``index`` -1: by
    name), from ``source_system``/``source_component`` (the PARAM_VALUE goes there)."""

    name: str
    index: int
    source_system: int
    source_component: int


class ParamValue(NamedTuple):
    """PARAM_VALUE: one parameter by name (``value`` as the float the wire carries)."""

    name: str
    value: float
    param_type: int


class Event(NamedTuple):
    """An EVENT (id 410, decoded by :mod:`flypend.link.events`; not in pymavlink 2.4.50).

    Attributes
    ----------
    event_id : int
        Event id: component namespace in bits 24-31, the event in bits 0-23.
    event_time_boot_ms : int
        Sender's time stamp [ms].
    sequence : int
        Event sequence number (wraps at 2^16).
    log_levels : int
        External log level in bits 0-3, internal in bits 4-7 (0 = EMERGENCY .. 7 = DEBUG).
    arguments : bytes
        The 40 argument bytes, decoded with the event's metadata.
    source_system, source_component : int
        Sender.
    """

    event_id: int
    event_time_boot_ms: int
    sequence: int
    log_levels: int
    arguments: bytes
    source_system: int
    source_component: int


class SysStatus(NamedTuple):
    """SYS_STATUS: the battery as the autopilot sees it, and its sensors' health.

    Attributes
    ----------
    voltage_v : float
        Battery voltage [V]; NaN when not reported (the wire's UINT16_MAX).
    current_a : float
        Battery current [A]; NaN when not reported (-1 on the wire).
    remaining_pct : int
        Remaining charge [%], -1 when not reported.
    sensors_present, sensors_health : int
        MAV_SYS_STATUS_SENSOR bit fields.
    """

    voltage_v: float
    current_a: float
    remaining_pct: int
    sensors_present: int
    sensors_health: int


class BatteryStatus(NamedTuple):
    """BATTERY_STATUS of battery ``battery_id``: voltage [V, its cells summed; NaN when
    not reported], current [A, NaN when not reported], remaining [%, -1 unknown]."""

    battery_id: int
    voltage_v: float
    current_a: float
    remaining_pct: int


class EstimatorStatus(NamedTuple):
    """The estimator's solution: ESTIMATOR_STATUS (PX4) or EKF_STATUS_REPORT (ArduPilot).

    Attributes
    ----------
    message : str
        ``"ESTIMATOR_STATUS"`` or ``"EKF_STATUS_REPORT"`` (their flag tables differ
        above bit 9: :func:`flypend.link.vehicle_status.flag_names`).
    flags : int
        ESTIMATOR_STATUS_FLAGS / EKF_STATUS_FLAGS.
    velocity, pos_horiz, pos_vert : float
        EKF_STATUS_REPORT's variances, ESTIMATOR_STATUS's innovation test ratios [-].
    source_system, source_component : int
        Sender.
    """

    message: str
    flags: int
    velocity: float
    pos_horiz: float
    pos_vert: float
    source_system: int
    source_component: int


class GpsOrigin(NamedTuple):
    """GPS_GLOBAL_ORIGIN: where the estimator's local origin is [deg, deg, m AMSL]."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float


Decoded = (
    AttitudeTargetCmd
    | MocapPose
    | MarkerSample
    | Heartbeat
    | CommandLong
    | CommandAck
    | Attitude
    | LocalPosition
    | AttitudeQuaternion
    | StatusText
    | ExtendedSysState
    | ParamValue
    | Event
    | SysStatus
    | BatteryStatus
    | EstimatorStatus
    | GpsOrigin
    | ParamRequest
)
