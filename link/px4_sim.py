"""PX4's simulator MAVLink API: the messages between PX4 SITL and its physics.

PX4's ``simulator_mavlink`` (PX4 docs, "Simulation") connects as a TCP client to the
simulator on port 4560 (+ instance) and speaks MAVLink over the stream:

- simulator -> PX4: ``HIL_SENSOR`` (107: accelerometer [m/s^2] and gyro [rad/s] in
  body FRD, magnetometer [gauss] in FRD, absolute pressure [hPa], pressure altitude
  [m], temperature [degC]; ``fields_updated`` says which groups are new: bits 0-2
  accel, 3-5 gyro, 6-8 mag, 9 abs pressure, 10 diff pressure, 11 pressure altitude,
  12 temperature, 31 reset). Its ``time_usec`` is PX4's clock (lockstep).
  ``HIL_GPS`` (113: lat/lon [degE7], alt [mm] AMSL, eph/epv [cm], ground speed,
  vn/ve/vd [cm/s], cog [cdeg]) and ``HIL_STATE_QUATERNION`` (115: ground truth,
  quaternion body FRD -> NED, rates [rad/s], velocity [cm/s], acceleration [mG]).
- PX4 -> simulator: ``HIL_ACTUATOR_CONTROLS`` (93: ``controls[16]``, motors in
  [0, 1] for a multicopter, ``mode``, ``flags``; one per HIL_SENSOR step once armed
  or not), ``HEARTBEAT``, and ``COMMAND_LONG`` 511 (MAV_CMD_SET_MESSAGE_INTERVAL:
  param1 message id, param2 interval [us]) asking for HIL_STATE_QUATERNION.

The API takes the project's frames (O = ENU, body FLU) and converts through
:mod:`flypend.link.frames`. :meth:`Px4SimEnd.feed` never raises on received bytes:
what it cannot use is counted with a reason.

Who is PX4: the link has no authentication (and this PX4 build no MAVLink 2
signing). PX4's ``simulator_mavlink`` speaks as soon as it connects: a HEARTBEAT
(autopilot 12) from its sending thread and the COMMAND_LONG 511 that asks for
HIL_STATE_QUATERNION. :class:`SimulatorHello` is the check a simulator's
:class:`flypend.link.transport.TcpServer` gives each client: it is PX4 once it sent
one valid frame of this protocol (CRC good): a HEARTBEAT of an autopilot,
HIL_ACTUATOR_CONTROLS, or COMMAND_LONG 511. A client that connects and says nothing
is never served.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence
from typing import NamedTuple

from . import _wire
from . import dialect as _dialect
from .frames import Quat, Vec3, enu_to_ned
from .messages import MAV_AUTOPILOT_INVALID, MAV_CMD_SET_MESSAGE_INTERVAL

try:
    from . import _cwire
except ImportError:  # pragma: no cover - not built
    _cwire = None

__all__ = [
    "DEFAULT_PORT",
    "HIL_SENSOR_ACCEL",
    "HIL_SENSOR_GYRO",
    "HIL_SENSOR_MAG",
    "HIL_SENSOR_BARO",
    "HIL_SENSOR_RESET",
    "MSGID_HIL_STATE_QUATERNION",
    "ActuatorControls",
    "MAX_INTERVAL_US",
    "MessageIntervalRequest",
    "Px4SimEnd",
    "SimulatorHello",
]

_mod = _dialect.mavlink()

DEFAULT_PORT = 4560
HIL_SENSOR_ACCEL = 0b111
HIL_SENSOR_GYRO = 0b111 << 3
HIL_SENSOR_MAG = 0b111 << 6
#: abs pressure, pressure altitude, temperature (no differential pressure)
HIL_SENSOR_BARO = (1 << 9) | (1 << 11) | (1 << 12)
HIL_SENSOR_RESET = 1 << 31
MSGID_HIL_STATE_QUATERNION = 115
MSGID_HIL_ACTUATOR_CONTROLS = 93
#: Longest message interval a simulator takes [us]: 100 s (assumed; PX4 asks for
#: 5000). Longer, infinite or NaN intervals are refused.
MAX_INTERVAL_US = 1e8

# The per-step messages, framed with the generated classes' own payload structs, ids
# and CRC extras (flypend.link._wire): pymavlink's bytes without its message objects.
_SENSOR = _mod.MAVLink_hil_sensor_message
_STATE = _mod.MAVLink_hil_state_quaternion_message
_CONTROLS = _mod.MAVLink_hil_actuator_controls_message
_GPS = _mod.MAVLink_hil_gps_message
_GPS_PACK, _GPS_EXTRA, _GPS_ID = _GPS.unpacker.pack, bytes((_GPS.crc_extra,)), _GPS.id
_SENSOR_PACK, _SENSOR_EXTRA = _SENSOR.unpacker.pack, bytes((_SENSOR.crc_extra,))
_STATE_PACK, _STATE_EXTRA = _STATE.unpacker.pack, bytes((_STATE.crc_extra,))
_CONTROLS_UNPACK, _CONTROLS_SIZE = _CONTROLS.unpacker.unpack, _CONTROLS.unpacker.size
_CONTROLS_EXTRA = bytes((_CONTROLS.crc_extra,))
#: The zeros MAVLink 2 cut from a payload of each length.
_ZEROS = [bytes(_CONTROLS_SIZE - n) for n in range(_CONTROLS_SIZE + 1)]
#: pymavlink's CRC (``_wire.crc16``'s, called directly), or None without fastcrc.
_CRC = _mod.mcrf4xx
_new_tuple = tuple.__new__  # a NamedTuple's __new__, without its Python frame
if (
    list(_SENSOR.ordered_fieldnames) != list(_SENSOR.fieldnames)
    or list(_STATE.ordered_fieldnames) != list(_STATE.fieldnames)
    or list(_CONTROLS.ordered_fieldnames) != ["time_usec", "flags", "controls", "mode"]
    or list(_GPS.ordered_fieldnames)
    != [
        "time_usec",
        "lat",
        "lon",
        "alt",
        "eph",
        "epv",
        "vel",
        "vn",
        "ve",
        "vd",
        "cog",
        "fix_type",
        "satellites_visible",
        "id",
        "yaw",
    ]  # fmt: skip
):  # the packing below writes the fields in these orders
    raise ImportError(
        "unexpected wire order of HIL_SENSOR, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS "
        "or HIL_GPS"
    )
_SENSOR_ID = _SENSOR.id
_STATE_ID = _STATE.id
#: :func:`flypend.link._wire.pack_frame` in C (``flypend.link._cwire.frame``: the same
#: bytes; None while signing), unless FLYPEND_NO_C_KERNELS is set or it is not built.
_CFRAME = (
    _cwire.frame if _cwire is not None and not os.environ.get("FLYPEND_NO_C_KERNELS") else None
)
_S = math.sqrt(0.5)  # flypend.link.frames' quat_o_flu_to_ned_frd
_MG = 1000.0 / 9.80665  # [mG] per [m/s^2]
_I32_LO, _I32_HI = -(2**31), 2**31 - 1


class ActuatorControls(NamedTuple):
    """HIL_ACTUATOR_CONTROLS: ``controls`` (16 floats, motors in [0, 1]), ``mode``
    (MAV_MODE flags), ``flags`` (bit 0: lockstep), ``time_usec`` (PX4's clock)."""

    time_usec: int
    controls: tuple[float, ...]
    mode: int
    flags: int


class MessageIntervalRequest(NamedTuple):
    """COMMAND_LONG 511: send ``message_id`` every ``interval_us`` [us] (0: default,
    -1: stop); refused unless ``message_id`` is an id (0 .. 2**24 - 1) and
    ``interval_us`` is -1, 0, or in (0, :data:`MAX_INTERVAL_US`]."""

    message_id: int
    interval_us: float


def _sat(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    r = round(v)
    return lo if r < lo else hi if r > hi else r


def _i16(v: float) -> int:
    return _sat(v, -32768, 32767)


def _u16(v: float) -> int:
    return _sat(v, 0, 65535)


class Px4SimEnd:
    """The simulator's end of PX4's simulator link: packs its sensor messages and
    parses PX4's stream.

    Parameters
    ----------
    system_id, component_id : int
        Ids of the simulator's frames (PX4 does not filter them; assumed 1/51).
    """

    def __init__(self, system_id: int = 1, component_id: int = 51) -> None:
        self.mav = _mod.MAVLink(None, system_id, component_id)
        self.mav.robust_parsing = True
        self.counts: Counter = Counter()
        self.ignored: Counter = Counter()
        self.refused: Counter = Counter()

    def _pack(self, msg) -> bytes:
        """``msg`` framed with the next sequence number (pymavlink's ``pack`` leaves it
        alone, only ``MAVLink.send`` counts it; PX4 counts gaps in it as lost frames)."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    def _frame(self, msg_id: int, extra: bytes, payload: bytes) -> bytes:
        """``payload`` framed as :meth:`_pack` frames it (the next sequence number)."""
        if _CFRAME is not None:
            b = _CFRAME(self.mav, msg_id, extra[0], payload)
            if b is not None:
                return b
        return _wire.pack_frame(self.mav, msg_id, extra, payload)

    # --- simulator -> PX4 -------------------------------------------------------------

    def pack_hil_sensor(
        self,
        time_usec: int,
        accel_flu: Vec3,
        gyro_flu: Vec3,
        mag_flu_gauss: Vec3 | None = None,
        baro: tuple[float, float, float] | None = None,
        reset: bool = False,
    ) -> bytes:
        """HIL_SENSOR; ``fields_updated`` has accel and gyro, and mag or baro when given.

        Parameters
        ----------
        time_usec : int
            Simulation time [us].
        accel_flu : (3,) float
            Specific force [m/s^2] in body FLU (at rest ``(0, 0, +g)``).
        gyro_flu : (3,) float
            Body rates [rad/s] about FLU axes.
        mag_flu_gauss : (3,) float or None
            Magnetic field [gauss] in body FLU.
        baro : (abs_pressure_hpa, pressure_alt_m, temperature_degc) or None
        reset : bool
            Set the reset bit (31).
        """
        fields = HIL_SENSOR_ACCEL | HIL_SENSOR_GYRO
        # flu_to_frd and rates_flu_to_frd written out: (x, -y, -z)
        if mag_flu_gauss is not None:
            m0, m1, m2 = mag_flu_gauss[0], -mag_flu_gauss[1], -mag_flu_gauss[2]
            fields |= HIL_SENSOR_MAG
        else:
            m0 = m1 = m2 = 0.0
        p_hpa = alt = temp = 0.0
        if baro is not None:
            p_hpa, alt, temp = baro
            fields |= HIL_SENSOR_BARO
        if reset:
            fields |= HIL_SENSOR_RESET
        payload = _SENSOR_PACK(
            int(time_usec),
            accel_flu[0], -accel_flu[1], -accel_flu[2],
            gyro_flu[0], -gyro_flu[1], -gyro_flu[2],
            m0, m1, m2,
            p_hpa, 0.0, alt, temp, fields, 0,
        )  # fmt: skip
        return self._frame(_SENSOR_ID, _SENSOR_EXTRA, payload)

    def pack_hil_gps(
        self,
        time_usec: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        velocity_o: Vec3,
        eph_m: float = 0.3,
        epv_m: float = 0.4,
        satellites: int = 10,
    ) -> bytes:
        """HIL_GPS, a 3D fix.

        Parameters
        ----------
        time_usec : int
            Simulation time [us].
        lat_deg, lon_deg : float
            WGS-84 latitude and longitude [deg].
        alt_m : float
            Altitude AMSL [m].
        velocity_o : (3,) float
            Velocity [m/s] in O (ENU); sent NED [cm/s].
        eph_m, epv_m : float
            Horizontal and vertical dilution, sent as [cm] (assumed good fix).
        satellites : int
        """
        vn, ve, vd = enu_to_ned(velocity_o)
        ground = math.hypot(vn, ve)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0 if ground > 0.01 else None
        # the fields in their wire order (pymavlink's pack of the message object)
        payload = _GPS_PACK(
            int(time_usec),
            _sat(lat_deg * 1e7, _I32_LO, _I32_HI),
            _sat(lon_deg * 1e7, _I32_LO, _I32_HI),
            _sat(alt_m * 1e3, _I32_LO, _I32_HI),
            _u16(eph_m * 100),
            _u16(epv_m * 100),
            _u16(ground * 100),
            _i16(vn * 100),
            _i16(ve * 100),
            _i16(vd * 100),
            65535 if cog is None else _sat(cog * 100, 0, 35999),
            3,  # fix_type: 3D
            satellites,
            0,  # id
            0,  # yaw
        )
        return self._frame(_GPS_ID, _GPS_EXTRA, payload)

    def pack_hil_state_quaternion(
        self,
        time_usec: int,
        quat_o_flu: Quat,
        omega_flu: Vec3,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        velocity_o: Vec3,
        accel_flu: Vec3,
    ) -> bytes:
        """HIL_STATE_QUATERNION, the ground truth (speeds zero: no airspeed sensor).

        Quaternion body FRD -> NED, rates FRD [rad/s], lat/lon [degE7], alt [mm],
        velocity NED [cm/s], specific force FRD [mG] with g0 = 9.80665 m/s^2.
        """
        # quat_o_flu_to_ned_frd, rates_flu_to_frd, enu_to_ned and flu_to_frd written
        # out; _sat is round() alone for a value in range (NaN fails the test)
        qw, qx, qy, qz = quat_o_flu
        x = lat_deg * 1e7
        lat = round(x) if -2147483648.0 <= x <= 2147483647.0 else _sat(x, _I32_LO, _I32_HI)
        x = lon_deg * 1e7
        lon = round(x) if -2147483648.0 <= x <= 2147483647.0 else _sat(x, _I32_LO, _I32_HI)
        x = alt_m * 1e3
        alt = round(x) if -2147483648.0 <= x <= 2147483647.0 else _sat(x, _I32_LO, _I32_HI)
        x = velocity_o[1] * 100
        vn = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        x = velocity_o[0] * 100
        ve = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        x = -velocity_o[2] * 100
        vd = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        x = accel_flu[0] * _MG
        an = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        x = -accel_flu[1] * _MG
        ae = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        x = -accel_flu[2] * _MG
        ad = round(x) if -32768.0 <= x <= 32767.0 else _i16(x)
        payload = _STATE_PACK(
            int(time_usec),
            _S * (qw + qz), _S * (qx + qy), _S * (qx - qy), _S * (qw - qz),
            omega_flu[0], -omega_flu[1], -omega_flu[2],
            lat, lon, alt, vn, ve, vd, 0, 0, an, ae, ad,
        )  # fmt: skip
        return self._frame(_STATE_ID, _STATE_EXTRA, payload)

    def pack_heartbeat(self) -> bytes:
        """HEARTBEAT of a simulator (type generic, autopilot invalid)."""
        return self._pack(_mod.MAVLink_heartbeat_message(0, 8, 0, 0, 0, 3))

    def pack_command_long(self, command: int, params: Sequence[float]) -> bytes:
        """COMMAND_LONG to 1/1 (tests play PX4 with it)."""
        p = list(params) + [0.0] * (7 - len(params))
        return self._pack(_mod.MAVLink_command_long_message(1, 1, command, 0, *p))

    def pack_actuator_controls(
        self, time_usec: int, controls: Sequence[float], mode: int = 0, flags: int = 1
    ) -> bytes:
        """HIL_ACTUATOR_CONTROLS as PX4 sends it (tests play PX4 with it)."""
        c = list(controls) + [0.0] * (16 - len(controls))
        return self._pack(_mod.MAVLink_hil_actuator_controls_message(time_usec, c, mode, flags))

    # --- PX4 -> simulator -------------------------------------------------------------

    def feed(self, data: bytes) -> list[ActuatorControls | MessageIntervalRequest]:
        """Parse stream bytes (a frame may span calls); never raises.

        Counts ``frames`` and, per reason, ``ignored`` (a valid message this end does
        not use, by type name) and ``refused`` (``corrupted``: bad CRC or framing;
        ``bad_value``: a control not finite; ``bad_interval``: a 511 whose message id
        or interval is not one, e.g. ``inf``).
        """
        out: list[ActuatorControls | MessageIntervalRequest] = []
        if self.mav.buf_len() == 0:  # nothing of an earlier call waits in the parser
            data = self._controls_first(data, out)
            if not data:
                return out
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many types on garbage
            self.refused["corrupted"] += 1
            return out
        for m in msgs:
            mid = m.get_msgId()
            if mid < 0:
                self.refused["corrupted"] += 1
                continue
            self.counts["frames"] += 1
            if mid == MSGID_HIL_ACTUATOR_CONTROLS:
                controls = tuple(float(c) for c in m.controls)
                if not all(math.isfinite(c) for c in controls):
                    self.refused["bad_value"] += 1
                    continue
                out.append(ActuatorControls(int(m.time_usec), controls, int(m.mode), int(m.flags)))
            elif mid == 76 and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                req = _interval_request(float(m.param1), float(m.param2))
                if req is None:
                    self.refused["bad_interval"] += 1
                    continue
                out.append(req)
            else:
                self.ignored[m.get_type()] += 1
        return out

    def _controls_first(
        self, data: bytes, out: list[ActuatorControls | MessageIntervalRequest]
    ) -> bytes:
        """The whole unsigned HIL_ACTUATOR_CONTROLS frames with good CRCs at the start
        of ``data`` (PX4's one message per step), decoded as :meth:`feed` decodes them
        through pymavlink; the bytes from the first other frame on, for pymavlink."""
        i, n = 0, len(data)
        crc, fin = _CRC, math.isfinite
        while n - i >= 12 and data[i] == 0xFD and data[i + 2] == 0:
            mlen = data[i + 1]
            end = i + 12 + mlen
            if end > n or mlen > _CONTROLS_SIZE or data[i + 7] != 93 or data[i + 8] or data[i + 9]:
                break
            if _CRC is None:
                c = _wire.crc16(data[i + 1 : end - 2], _CONTROLS_EXTRA)
            else:  # _wire.crc_ok written out
                c = crc(_CONTROLS_EXTRA, crc(data[i + 1 : end - 2], 0xFFFF))
            if data[end - 2] != (c & 0xFF) or data[end - 1] != (c >> 8):
                break
            payload = data[i + 10 : end - 2]
            if mlen < _CONTROLS_SIZE:
                payload += _ZEROS[mlen]  # MAVLink 2 cuts trailing zeros
            fields = _CONTROLS_UNPACK(payload)
            self.counts["frames"] += 1
            controls = fields[2:18]
            # the sum of float32 values is finite exactly when each one is (it cannot
            # overflow a double); else each is looked at
            if fin(sum(controls)) or all(map(fin, controls)):
                out.append(
                    _new_tuple(ActuatorControls, (fields[0], controls, fields[18], fields[1]))
                )
            else:
                self.refused["bad_value"] += 1
            i = end
        return data[i:] if i else data

    def stats(self) -> dict[str, object]:
        return {
            "frames": int(self.counts["frames"]),
            "ignored": dict(self.ignored),
            "refused": dict(self.refused),
        }


def _interval_request(msgid: float, interval_us: float) -> MessageIntervalRequest | None:
    """A valid SET_MESSAGE_INTERVAL request, or None (see :class:`MessageIntervalRequest`)."""
    if not (math.isfinite(msgid) and msgid == int(msgid) and 0 <= msgid < 1 << 24):
        return None
    ok = interval_us in (-1.0, 0.0) or 0.0 < interval_us <= MAX_INTERVAL_US
    return MessageIntervalRequest(int(msgid), interval_us) if ok else None


class SimulatorHello:
    """One TCP client's check: True once its bytes hold a valid frame of PX4's
    simulator protocol (module doc); a frame split across calls is joined."""

    def __init__(self) -> None:
        self._mav = _mod.MAVLink(None)
        self._mav.robust_parsing = True

    def __call__(self, data: bytes) -> bool:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many types on garbage
            return False
        for m in msgs:
            mid = m.get_msgId()
            if mid == MSGID_HIL_ACTUATOR_CONTROLS:
                return True
            if mid == 0 and m.autopilot != MAV_AUTOPILOT_INVALID:
                return True
            if mid == 76 and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                return True
        return False
