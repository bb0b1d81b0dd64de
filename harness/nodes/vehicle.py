"""The vehicle node: what the flight controller on the quadrotor does with the radio.

It speaks MAVLink through a :class:`flypend.link.codec.LinkEnd` and behaves like a
PX4 vehicle in offboard mode:

- answers COMMAND_LONG arm/disarm (400), set mode (176), land (21) and flight
  termination (185, param1 = 1: it disarms at once, as ArduCopter does) with
  COMMAND_ACK, and every other command with MAV_RESULT_UNSUPPORTED; set mode is a
  custom mode only with the MAV_MODE_FLAG_CUSTOM_MODE_ENABLED bit in a valid base mode
  (param1 an integer 0..255; anything else is DENIED);
- answers PARAM_REQUEST_READ of its parameters (:data:`PARAMETERS`; ``FLYPEND_SITL``
  says it is a simulator) with PARAM_VALUE, and ignores the others, as PX4 does;
- clamps commanded body rates to :class:`VehicleLimits`, as PX4 and ArduPilot
  limit their rate setpoints, and counts the clamped commands;
- enters OFFBOARD only while armed and with the setpoint stream already flowing;
- in OFFBOARD applies each SET_ATTITUDE_TARGET (body rates + thrust) at once and
  holds it (zero-order hold) until the next one;
- without a command for ``failsafe_timeout_s`` it enters FAILSAFE: it levels
  (body rates proportional to roll and pitch) and holds hover thrust, and reports
  the event; after ``land_after_s`` more it descends (LAND);
- sends HEARTBEAT (PX4-style custom mode) and ATTITUDE / LOCAL_POSITION_NED.

The node is clock-agnostic: every call gets the time [s] of whatever clock runs it
(virtual in co-simulation, the wall clock in SITL). It never reads the plant: the
caller passes the on-board attitude estimate where the node needs it.
Attitudes are quaternions body (FLU) to O (z up), scalar first.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

from flypend.link.codec import LinkEnd
from flypend.link.messages import (
    MAV_AUTOPILOT_PX4,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_QUADROTOR,
    PX4_CUSTOM_MAIN_MODE_AUTO,
    PX4_CUSTOM_MAIN_MODE_OFFBOARD,
    PX4_CUSTOM_SUB_MODE_AUTO_LAND,
    PX4_CUSTOM_SUB_MODE_AUTO_LOITER,
    AttitudeTargetCmd,
    CommandLong,
    ParamRequest,
)
from flypend.link.vehicle_status import px4_custom_mode

__all__ = ["PARAMETERS", "VehicleLimits", "VehicleMode", "VehicleNode"]

#: The parameters the vehicle node answers PARAM_REQUEST_READ for: ``FLYPEND_SITL`` = 1
#: tells a ground station that it is flypend's simulator (``flypend control`` then asks
#: no confirmation before arming).
PARAMETERS: dict[str, float] = {"FLYPEND_SITL": 1.0}


class VehicleMode(IntEnum):
    """Flight modes of the vehicle node; the value is logged as ``vehicle_mode``."""

    DISARMED = 0
    HOLD = 1
    """Armed, levelling at hover thrust (PX4 AUTO.LOITER stand-in)."""
    OFFBOARD = 2
    """Applying the ground's body-rate and thrust commands."""
    FAILSAFE = 3
    """Commands stopped: levelling at hover thrust."""
    LAND = 4
    """Commands stopped for long: levelling and descending."""


# the members the per-command checks compare with, as module globals: CPython 3.11
# reads an enum member through its class about 4 times slower than a global
_OFFBOARD, _FAILSAFE, _LAND = VehicleMode.OFFBOARD, VehicleMode.FAILSAFE, VehicleMode.LAND


@dataclass(frozen=True)
class VehicleLimits:
    """Largest body rates the vehicle's rate loop accepts; commands beyond are clamped.

    Attributes
    ----------
    max_roll_rate_rad_s, max_pitch_rate_rad_s : float
        About body x and y [rad/s]. Source: PX4 defaults MC_ACRO_R_MAX and
        MC_ACRO_P_MAX, 720 deg/s.
    max_yaw_rate_rad_s : float
        About body z [rad/s]. Source: PX4 default MC_ACRO_Y_MAX, 540 deg/s.

    The paper's controller commands at most 6 rad/s (x, y) and 4 rad/s (z)
    (``controllers.params`` limits), well inside these.
    """

    max_roll_rate_rad_s: float = math.radians(720.0)
    max_pitch_rate_rad_s: float = math.radians(720.0)
    max_yaw_rate_rad_s: float = math.radians(540.0)

    def __post_init__(self) -> None:
        for name in ("max_roll_rate_rad_s", "max_pitch_rate_rad_s", "max_yaw_rate_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"vehicle limit {name} must be finite and > 0, got {v}")


_AUTO_LOITER = px4_custom_mode(PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LOITER)
_CUSTOM = {
    VehicleMode.DISARMED: _AUTO_LOITER,
    VehicleMode.HOLD: _AUTO_LOITER,
    VehicleMode.OFFBOARD: px4_custom_mode(PX4_CUSTOM_MAIN_MODE_OFFBOARD),
    VehicleMode.FAILSAFE: _AUTO_LOITER,
    VehicleMode.LAND: px4_custom_mode(PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_LAND),
}


class VehicleNode:
    """The vehicle's MAVLink-facing logic.

    Parameters
    ----------
    link : LinkEnd
        The vehicle's radio end (``LinkEnd.vehicle(...)``).
    hover_thrust : float
        Mass-normalised thrust that holds altitude when level [m/s^2] (g).
    failsafe_timeout_s : float
        Command silence that triggers FAILSAFE [s].
    level_gain_per_s : float
        Levelling gain: body rate = -gain * tilt angle [1/s].
    land_after_s : float
        Time in FAILSAFE before LAND [s]; ``math.inf`` never lands.
    land_descent_mps2 : float
        Thrust reduction below hover in LAND [m/s^2].
    armed, offboard : bool
        Start state (a co-simulation starts in the air, armed).
    min_setpoints : int
        Commands needed within the last second before OFFBOARD is accepted (PX4
        wants a stream of more than 2 Hz).
    limits : VehicleLimits
        Body-rate limits of commands.

    Attributes
    ----------
    clamped_commands : int
        Commands with at least one body rate clamped to ``limits``.
    unsupported_commands : int
        COMMAND_LONGs answered MAV_RESULT_UNSUPPORTED.
    """

    def __init__(
        self,
        link: LinkEnd,
        *,
        hover_thrust: float,
        failsafe_timeout_s: float,
        level_gain_per_s: float,
        land_after_s: float = math.inf,
        land_descent_mps2: float = 1.0,
        armed: bool = True,
        offboard: bool = False,
        min_setpoints: int = 3,
        limits: VehicleLimits | None = None,
    ) -> None:
        if not hover_thrust > 0:
            raise ValueError(f"hover_thrust must be > 0, got {hover_thrust}")
        self.link = link
        self._feed_c = link.feed_kernel()
        self.hover_thrust = float(hover_thrust)
        self.failsafe_timeout_s = float(failsafe_timeout_s)
        self.level_gain = float(level_gain_per_s)
        self.land_after_s = float(land_after_s)
        self.land_descent = float(land_descent_mps2)
        self.min_setpoints = int(min_setpoints)
        self.limits = lim = limits if limits is not None else VehicleLimits()
        self._max_rates = (
            lim.max_roll_rate_rad_s,
            lim.max_pitch_rate_rad_s,
            lim.max_yaw_rate_rad_s,
        )
        self._start = (armed, offboard)
        self.reset()

    def reset(self) -> None:
        """Back to the start state; forget commands, events and the outbox."""
        armed, offboard = self._start
        self.mode = (
            VehicleMode.OFFBOARD
            if armed and offboard
            else VehicleMode.HOLD
            if armed
            else VehicleMode.DISARMED
        )
        self.command: tuple[float, float, float, float] | None = None
        self.last_command_t = -math.inf
        #: When the vehicle first entered FAILSAFE [s], None if it never did.
        self.failsafe_at: float | None = None
        self._recent: deque[float] = deque(maxlen=64)
        self._failsafe_since = math.nan
        self.events: list[tuple[float, str]] = []
        self.outbox: list[bytes] = []
        self.clamped_commands = 0
        self.unsupported_commands = 0
        self.link.reset()

    @property
    def armed(self) -> bool:
        return self.mode is not VehicleMode.DISARMED

    def _set_mode(self, t: float, mode: VehicleMode, why: str) -> None:
        if mode is not self.mode:
            self.events.append((t, f"{self.mode.name} -> {mode.name}: {why}"))
            self.mode = mode
            if mode is VehicleMode.FAILSAFE and self.failsafe_at is None:
                self.failsafe_at = t

    def disarm(self, t: float, why: str) -> None:
        """Disarm on the vehicle's own decision at ``t`` [s] (e.g. landed or crashed)."""
        self.command = None
        self._set_mode(t, VehicleMode.DISARMED, why)

    def receive(self, t: float, data: bytes) -> bool:
        """Handle received bytes at time ``t`` [s]; True if a new command applies now."""
        applied = False
        fk = self._feed_c  # LinkEnd.feed in one C call where compiled (None: its Python)
        out = None if fk is None else fk(self.link, data, t)
        if out is None:
            out = self.link.feed(data, t)
        for msg in out:
            if type(msg) is AttitudeTargetCmd:
                self.last_command_t = t
                self._recent.append(t)
                mode = self.mode
                if mode is _FAILSAFE or mode is _LAND:
                    self.command = None
                elif mode is _OFFBOARD:
                    # the rates clamped to the limits, counted (msg[1], msg[2]: omega_flu,
                    # a_mps2; a named tuple's field by name is a generic attribute
                    # look-up in CPython 3.11)
                    mx, my, mz = self._max_rates
                    wx, wy, wz = msg[1]
                    if not (-mx <= wx <= mx and -my <= wy <= my and -mz <= wz <= mz):
                        self.clamped_commands += 1
                        wx, wy, wz = (
                            min(max(wx, -mx), mx),
                            min(max(wy, -my), my),
                            min(max(wz, -mz), mz),
                        )
                    self.command = (wx, wy, wz, msg[2])
                    applied = True
            elif type(msg) is CommandLong and msg.command == MAV_CMD_NAV_LAND:
                self._on_land(t, msg)
            elif type(msg) is CommandLong:
                self._on_command(t, msg)
            elif type(msg) is ParamRequest:
                self._on_param_request(msg)
        return applied

    def _on_param_request(self, msg: ParamRequest) -> None:
        names = list(PARAMETERS)
        if msg.name in PARAMETERS:
            k = names.index(msg.name)
        elif 0 <= msg.index < len(names):
            k = msg.index
        else:
            return  # unknown: no answer (PX4's behaviour)
        name = names[k]
        self.outbox.append(self.link.pack_param_value(name, PARAMETERS[name], len(names), k))

    def _on_land(self, t: float, msg: CommandLong) -> None:
        """MAV_CMD_NAV_LAND: descend where it is (LAND) until it touches the ground and
        disarms, as PX4's AUTO.LAND and ArduCopter's LAND do; DENIED when disarmed."""
        if not self.armed:
            self._ack(msg, MAV_RESULT_DENIED)
            return
        self.command = None
        self._set_mode(t, VehicleMode.LAND, "land requested by the ground")
        self._ack(msg, MAV_RESULT_ACCEPTED)

    def _ack(self, msg: CommandLong, result: int) -> None:
        self.outbox.append(
            self.link.pack_command_ack(msg.command, result, msg.source_system, msg.source_component)
        )

    def _on_command(self, t: float, msg: CommandLong) -> None:
        if msg.command == MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.params[0] == 1.0:
                if not self.armed:
                    self._set_mode(t, VehicleMode.HOLD, "armed")
            else:
                self.command = None
                self._set_mode(t, VehicleMode.DISARMED, "disarmed")
            self._ack(msg, MAV_RESULT_ACCEPTED)
        elif msg.command == MAV_CMD_DO_FLIGHTTERMINATION and msg.params[0] >= 0.5:
            if not self.armed:
                self._ack(msg, MAV_RESULT_DENIED)
                return
            self.command = None
            self._set_mode(t, VehicleMode.DISARMED, "flight termination")
            self._ack(msg, MAV_RESULT_ACCEPTED)
        elif msg.command == MAV_CMD_DO_SET_MODE:
            p1, main = msg.params[0], msg.params[1]
            if not (p1 == int(p1) and 0 <= p1 <= 255):  # param1 is a MAV_MODE bit field
                self._ack(msg, MAV_RESULT_DENIED)
            elif not int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main != (
                PX4_CUSTOM_MAIN_MODE_OFFBOARD
            ):
                self._ack(msg, MAV_RESULT_UNSUPPORTED)
            elif not self.armed:
                self._ack(msg, MAV_RESULT_DENIED)
            elif not self._stream_flowing(t):
                self._ack(msg, MAV_RESULT_TEMPORARILY_REJECTED)
            else:
                self.command = None
                self._set_mode(t, VehicleMode.OFFBOARD, "requested by the ground")
                self._ack(msg, MAV_RESULT_ACCEPTED)
        else:
            self.unsupported_commands += 1
            self._ack(msg, MAV_RESULT_UNSUPPORTED)

    def _stream_flowing(self, t: float) -> bool:
        recent = sum(1 for tc in self._recent if t - tc <= 1.0)
        return recent >= self.min_setpoints and t - self.last_command_t <= 0.5

    def command_at(self, t: float) -> tuple[float, float, float, float] | None:
        """What :meth:`control` returns at ``t`` [s] without the attitude: the last
        command in OFFBOARD while the stream flows (within ``failsafe_timeout_s``);
        None where :meth:`control` must decide (it needs the attitude)."""
        if (
            self.mode is _OFFBOARD
            and self.command is not None
            and t - self.last_command_t <= self.failsafe_timeout_s
        ):
            return self.command
        return None

    def control(self, t: float, quat: tuple[float, float, float, float]) -> tuple:
        """The plant inputs at time ``t``: ``(omega_x, omega_y, omega_z, a)``.

        Parameters
        ----------
        t : float
            Vehicle time [s].
        quat : tuple of 4 float
            On-board attitude estimate, body to O, scalar first.

        Returns
        -------
        tuple of 4 float
            Body rates [rad/s] (FLU) and mass-normalised thrust [m/s^2].
        """
        held = self.command_at(t)
        if held is not None:
            return held
        mode = self.mode
        if mode is VehicleMode.OFFBOARD:
            if t - self.last_command_t > self.failsafe_timeout_s:
                self._failsafe_since = t
                self._set_mode(
                    t, VehicleMode.FAILSAFE, f"no command for {self.failsafe_timeout_s:g} s"
                )
                mode = self.mode
        if mode is VehicleMode.FAILSAFE and t - self._failsafe_since > self.land_after_s:
            self._set_mode(t, VehicleMode.LAND, f"failsafe for {self.land_after_s:g} s")
            mode = self.mode
        if mode is VehicleMode.DISARMED:
            return (0.0, 0.0, 0.0, 0.0)
        descent = self.land_descent if mode is VehicleMode.LAND else 0.0
        return self._level(quat, self.hover_thrust - descent)

    def _level(self, quat: tuple, thrust: float) -> tuple[float, float, float, float]:
        w, x, y, z = quat
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        k = self.level_gain
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        return (-k * roll, -k * pitch * math.cos(roll), 0.0, thrust / tilt)

    def heartbeat(self, extra_flags: int = 0, *, direct: bool = False) -> bytes:
        """A HEARTBEAT frame: quadrotor, PX4, armed flag and PX4 custom mode.

        ``extra_flags`` are MAV_MODE_FLAG bits OR-ed into ``base_mode`` (the SITL
        sets MAV_MODE_FLAG_HIL_ENABLED to announce lockstep). ``direct``: sent past
        the emulated radio (:meth:`flypend.link.codec.LinkEnd.pack_heartbeat`).
        """
        base = (
            MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            | int(extra_flags)
        )
        status = (
            MAV_STATE_CRITICAL
            if self.mode in (VehicleMode.FAILSAFE, VehicleMode.LAND)
            else MAV_STATE_ACTIVE
            if self.armed
            else MAV_STATE_STANDBY
        )
        return self.link.pack_heartbeat(
            MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, _CUSTOM[self.mode], status, direct=direct
        )

    def telemetry(
        self,
        t: float,
        quat: tuple[float, float, float, float],
        omega: tuple[float, float, float],
        position: tuple[float, float, float],
        velocity: tuple[float, float, float],
    ) -> tuple[bytes, bytes]:
        """ATTITUDE and LOCAL_POSITION_NED frames from the on-board state (frame O, FLU)."""
        ms = int(t * 1000.0) & 0xFFFFFFFF
        return (
            self.link.pack_attitude(ms, quat, omega),
            self.link.pack_local_position(ms, position, velocity),
        )
