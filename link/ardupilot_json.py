"""ArduPilot's JSON SITL physics protocol: servo packets in, JSON state out.

ArduPilot SITL started with ``--model JSON:IP`` sends one binary *servo packet* per
physics step to UDP port 9002 of the physics back-end and waits for the back-end's
JSON reply before the next step (lockstep). The format is ArduPilot's
``libraries/SITL/examples/JSON/readme.md`` and ``SIM_JSON.cpp``:

- servo packet, little-endian: ``uint16 magic, uint16 frame_rate [Hz], uint32
  frame_count, uint16 pwm[N]`` [us]; magic 18458 with N = 16 (40 bytes), 29569 with
  N = 32 (72 bytes, ``SERVO_32_ENABLE = 1``);
- ``frame_count`` goes up by one per step; the same count again is a resend (ArduPilot
  resends after a second without a reply), a smaller one means SITL restarted;
- the reply is one JSON object, preceded and followed by ``"\\n"``: ``timestamp`` [s]
  (absolute physics time), ``imu.gyro`` [rad/s] and ``imu.accel_body`` [m/s^2]
  (specific force) in body FRD, ``position`` [m] and ``velocity`` [m/s] in NED,
  ``quaternion`` ``(w, x, y, z)`` body FRD -> NED. ArduPilot's parser finds each key
  with ``strstr`` and reads the value right after ``"key":``, so the JSON is written
  without spaces.

The API takes the project's frames (O = ENU, body FLU); the conversion is
:mod:`flypend.link.frames`. Nothing here raises on received bytes: a bad packet is
refused and counted with its reason.
"""

from __future__ import annotations

import enum
import json
import math
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from .frames import Quat, Vec3, enu_to_ned, flu_to_frd, quat_o_flu_to_ned_frd, rates_flu_to_frd

__all__ = [
    "DEFAULT_PORT",
    "MAGIC_16",
    "MAGIC_32",
    "SERVO_16",
    "SERVO_32",
    "PWM_MIN_US",
    "PWM_MAX_US",
    "FrameKind",
    "ServoFrame",
    "ServoReceiver",
    "pack_servo",
    "pack_state",
    "pwm_to_unit",
]

DEFAULT_PORT = 9002
MAGIC_16 = 18458
MAGIC_32 = 29569
SERVO_16 = struct.Struct("<HHI16H")  # 40 bytes
SERVO_32 = struct.Struct("<HHI32H")  # 72 bytes
_BY_MAGIC = {MAGIC_16: SERVO_16, MAGIC_32: SERVO_32}
_MAGIC = struct.Struct("<H")
#: PWM range of ArduPilot's motor outputs [us] (MOT_PWM_MIN/MAX defaults in SITL).
PWM_MIN_US = 1000
PWM_MAX_US = 2000
_U32 = 1 << 32


class FrameKind(enum.Enum):
    """What a servo packet is, relative to the previous accepted one."""

    FIRST = "first"  #: the first packet since this receiver started
    NEW = "new"  #: frame_count + 1 (or more, with lost frames counted)
    DUPLICATE = "duplicate"  #: the same frame_count again (a resend): answer, do not step
    RESET = "reset"  #: frame_count went back: ArduPilot restarted


@dataclass(frozen=True)
class ServoFrame:
    """One accepted servo packet.

    Attributes
    ----------
    kind : FrameKind
    frame_rate : int
        Physics rate ArduPilot asks for [Hz]; a step is ``1 / frame_rate`` s.
    frame_count : int
    pwm : tuple of int
        16 or 32 servo outputs [us].
    lost : int
        Frames skipped before this one (``NEW`` only).
    """

    kind: FrameKind
    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]
    lost: int = 0

    @property
    def dt(self) -> float:
        """Physics step [s]."""
        return 1.0 / self.frame_rate


@dataclass
class ServoReceiver:
    """Parses servo packets and tracks ``frame_count``; never raises on input.

    Attributes
    ----------
    max_frame_rate : int
        Largest accepted ``frame_rate`` [Hz] (ArduPilot's SIM_RATE_HZ is 1200 by
        default for copters; assumed bound).
    counts : Counter
        ``received``, ``first``, ``new``, ``duplicate``, ``reset``, ``lost`` (frames),
        ``refused``.
    refused : Counter
        Refusals by reason: ``length``, ``magic``, ``frame_rate``.
    """

    max_frame_rate: int = 100_000
    counts: Counter = field(default_factory=Counter)
    refused: Counter = field(default_factory=Counter)
    last_count: int | None = None

    def _refuse(self, reason: str) -> None:
        self.refused[reason] += 1
        self.counts["refused"] += 1

    def feed(self, data: bytes) -> ServoFrame | None:
        """Parse one datagram; None (and a counted reason) if it is refused."""
        self.counts["received"] += 1
        if len(data) < _MAGIC.size:
            self._refuse("length")
            return None
        (magic,) = _MAGIC.unpack_from(data)
        layout = _BY_MAGIC.get(magic)
        if layout is None:
            self._refuse("magic")
            return None
        if len(data) != layout.size:
            self._refuse("length")
            return None
        _, rate, count, *pwm = layout.unpack(data)
        if not 0 < rate <= self.max_frame_rate:
            self._refuse("frame_rate")
            return None
        last, lost = self.last_count, 0
        if last is None:
            kind = FrameKind.FIRST
        elif count == last:
            kind = FrameKind.DUPLICATE
        elif count == (last + 1) % _U32:
            kind = FrameKind.NEW
        elif count < last and last - count < _U32 // 2:
            kind = FrameKind.RESET
        else:
            kind = FrameKind.NEW
            lost = (count - last - 1) % _U32
        self.last_count = count
        self.counts[kind.value] += 1
        self.counts["lost"] += lost
        return ServoFrame(kind, rate, count, tuple(pwm), lost)

    def stats(self) -> dict[str, object]:
        """Counters as plain data."""
        return {**{k: int(v) for k, v in self.counts.items()}, "refused_by": dict(self.refused)}


def pack_servo(frame_rate: int, frame_count: int, pwm: Sequence[int]) -> bytes:
    """A servo packet as ArduPilot sends it (16 channels: magic 18458, 32: 29569)."""
    if len(pwm) == 16:
        return SERVO_16.pack(MAGIC_16, frame_rate, frame_count, *pwm)
    if len(pwm) == 32:
        return SERVO_32.pack(MAGIC_32, frame_rate, frame_count, *pwm)
    raise ValueError(f"pwm must have 16 or 32 channels, got {len(pwm)}")


def pwm_to_unit(pwm_us: float, lo: float = PWM_MIN_US, hi: float = PWM_MAX_US) -> float:
    """A servo output [us] as a command in [0, 1] (``lo`` -> 0, ``hi`` -> 1, clipped)."""
    u = (pwm_us - lo) / (hi - lo)
    return 0.0 if u < 0.0 else 1.0 if u > 1.0 else u


def _vec(v: Sequence[float], name: str) -> list[float]:
    out = [float(c) for c in v]
    if not all(math.isfinite(c) for c in out):
        raise ValueError(f"JSON state: {name} is not finite: {out}")
    return out


def pack_state(
    timestamp_s: float,
    gyro_flu: Vec3,
    accel_flu: Vec3,
    position_o: Vec3,
    velocity_o: Vec3,
    quat_o_flu: Quat,
) -> bytes:
    """The JSON reply to a servo packet, framed by newlines, in ArduPilot's frames.

    Parameters
    ----------
    timestamp_s : float
        Absolute physics time [s].
    gyro_flu : (3,) float
        Body rates [rad/s] about FLU axes.
    accel_flu : (3,) float
        Specific force (accelerometer) [m/s^2] in body FLU (at rest: ``(0, 0, +g)``).
    position_o, velocity_o : (3,) float
        Position [m] and velocity [m/s] in O (ENU).
    quat_o_flu : (4,) float
        Attitude body FLU -> O, scalar first.

    Raises
    ------
    ValueError
        A value is not finite (ArduPilot's parser would read garbage).
    """
    obj = {
        "timestamp": _vec([timestamp_s], "timestamp")[0],
        "imu": {
            "gyro": _vec(rates_flu_to_frd(gyro_flu), "gyro"),
            "accel_body": _vec(flu_to_frd(accel_flu), "accel_body"),
        },
        "position": _vec(enu_to_ned(position_o), "position"),
        "velocity": _vec(enu_to_ned(velocity_o), "velocity"),
        "quaternion": _vec(quat_o_flu_to_ned_frd(quat_o_flu), "quaternion"),
    }
    return b"\n" + json.dumps(obj, separators=(",", ":")).encode() + b"\n"
