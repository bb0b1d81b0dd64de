"""Decoded link messages: typed, immutable, in the project's frames.

Every message a :class:`flypend.link.codec.LinkEnd` delivers is one of these
named tuples (cheap to build on the hot path, immutable, typed). Positions and
velocities are in O (ENU, z up) [m, m/s], body rates about body FLU axes
[rad/s], quaternions scalar first, body FLU -> O. Time stamps keep MAVLink's
integer units (``time_boot_ms`` [ms], ``time_usec`` [us]) of the sender's clock.
"""

from __future__ import annotations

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
    "Decoded",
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
]

# MAVLink common.xml constants used on this link (values fixed by the standard).
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE = 0x80
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4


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


Decoded = (
    AttitudeTargetCmd
    | MocapPose
    | MarkerSample
    | Heartbeat
    | CommandLong
    | CommandAck
    | Attitude
    | LocalPosition
)
