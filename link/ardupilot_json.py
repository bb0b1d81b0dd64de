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

Who may send servo packets: the protocol has no authentication. :class:`ServoCheck`
is its :class:`flypend.link.peer.Check`: a server's
:class:`flypend.link.peer.PeerGate` locks the port to the first sender of a packet
that passes it (ArduPilot sends from one unbound UDP socket, so from one address per
process) and refuses everyone else while that sender is heard.

Frame rates: ``frame_rate`` is ArduPilot's ``rate_hz`` (``SIM_RATE_HZ``, 1200 by
default), which it adjusts toward the physics' own step. Accepted are
:data:`MIN_FRAME_RATE_HZ` to :data:`MAX_FRAME_RATE_HZ`:

- 50 Hz at the least: ArduPilot's slowest main loop (``SCHED_LOOP_RATE``, 50-400 Hz;
  50 Hz on Plane and Rover), and the JSON readme asks for ``SIM_RATE_HZ`` above the
  loop rate. A physics step is then never longer than 20 ms (a packet claiming 1 Hz
  would be a one-second step with whatever the motors held).
- 10 kHz at the most: over 8 times the default 1200 Hz and 25 times the fastest
  loop rate ArduPilot documents (400 Hz). Assumed: only a broken sender goes there.
"""

from __future__ import annotations

import enum
import json
import math
import os
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from .frames import Quat, Vec3, enu_to_ned, flu_to_frd, quat_o_flu_to_ned_frd, rates_flu_to_frd
from .peer import Verdict

try:  # the reply in C where a compiler was found (link/_cwire.c)
    from . import _cwire
except ImportError:  # pragma: no cover - installs without a C compiler
    _cwire = None

__all__ = [
    "DEFAULT_PORT",
    "MAX_FRAME_RATE_HZ",
    "MIN_FRAME_RATE_HZ",
    "MAGIC_16",
    "MAGIC_32",
    "SERVO_16",
    "SERVO_32",
    "PWM_MIN_US",
    "PWM_MAX_US",
    "FrameKind",
    "ServoFrame",
    "ServoCheck",
    "SERVO_KINDS",
    "ServoReceiver",
    "pack_servo",
    "pack_state",
    "pack_state_at",
    "pack_state_at_c",
    "pack_state_json",
    "pwm_to_unit",
    "servo_motors_c",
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
#: Accepted ``frame_rate`` [Hz] (module doc: ArduPilot's loop and physics rates).
MIN_FRAME_RATE_HZ = 50
MAX_FRAME_RATE_HZ = 10_000


def _refusal(data: bytes) -> str:
    """Why a datagram is no valid servo packet (``length``, ``magic`` or
    ``frame_rate``), or ``""``: read from the header, without unpacking the channels."""
    n = len(data)
    if n < 4:
        return "length" if n < _MAGIC.size or data[:2] in _MAGIC_BYTES else "magic"
    layout = _BY_MAGIC_BYTES.get(data[:2])
    if layout is None:
        return "magic"
    if n != layout.size:
        return "length"
    if not MIN_FRAME_RATE_HZ <= data[2] | data[3] << 8 <= MAX_FRAME_RATE_HZ:
        return "frame_rate"
    return ""


def _parse(data: bytes) -> tuple[str, tuple[int, ...]]:
    """``("", (magic, frame_rate, frame_count, *pwm))`` of a valid servo packet, or
    ``(reason, ())`` (:func:`_refusal`)."""
    why = _refusal(data)
    if why:
        return why, ()
    return "", _BY_MAGIC_BYTES[data[:2]].unpack(data)


_MAGIC_BYTES = {_MAGIC.pack(m) for m in _BY_MAGIC}
_BY_MAGIC_BYTES = {_MAGIC.pack(m): layout for m, layout in _BY_MAGIC.items()}
_PASS = Verdict("")
#: ``_cwire.servo_ok``: True for a packet :class:`ServoCheck` passes, False for the rest.
_SERVO_OK_C = (
    getattr(_cwire, "servo_ok", None) if not os.environ.get("FLYPEND_NO_C_KERNELS") else None
)
_VERDICTS: dict[str, Verdict] = {"": _PASS}


class ServoCheck:
    """The :class:`flypend.link.peer.Check` of servo packets (layout, magic,
    frame rate): what a JSON port's :class:`flypend.link.peer.PeerGate` asks before
    it locks to a sender. Unauthenticated; servo packets have no system id."""

    authenticates = False

    def check(self, data: bytes) -> Verdict:
        if _SERVO_OK_C is not None and _SERVO_OK_C(data):  # a valid packet, in C (tested)
            return _PASS
        # a valid packet, _refusal's "" without its call (the usual: one a physics step)
        layout = _BY_MAGIC_BYTES.get(data[:2])
        if (
            layout is not None
            and len(data) == layout.size
            and MIN_FRAME_RATE_HZ <= data[2] | data[3] << 8 <= MAX_FRAME_RATE_HZ
        ):
            return _PASS
        why = _refusal(data)
        v = _VERDICTS.get(why)
        if v is None:
            v = _VERDICTS[why] = Verdict(why)  # frozen: one per reason serves all
        return v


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


_FIRST, _NEW = FrameKind.FIRST, FrameKind.NEW
_DUPLICATE, _RESET = FrameKind.DUPLICATE, FrameKind.RESET


@dataclass
class ServoReceiver:
    """Parses servo packets and tracks ``frame_count``; never raises on input.

    Attributes
    ----------
    counts : Counter
        ``received``, ``first``, ``new``, ``duplicate``, ``reset``, ``lost`` (frames),
        ``refused``.
    refused : Counter
        Refusals by reason: ``length``, ``magic``, ``frame_rate`` (outside
        :data:`MIN_FRAME_RATE_HZ` .. :data:`MAX_FRAME_RATE_HZ`).
    last_count : int or None
        ``frame_count`` of the last accepted packet (None: the next is ``FIRST``).
    """

    counts: Counter = field(default_factory=Counter)
    refused: Counter = field(default_factory=Counter)
    last_count: int | None = None

    def _refuse(self, reason: str) -> None:
        self.refused[reason] += 1
        self.counts["refused"] += 1

    def forget(self) -> None:
        """A new sender: its next packet is ``FIRST``, whatever its ``frame_count``."""
        self.last_count = None

    def feed(self, data: bytes) -> ServoFrame | None:
        """Parse one datagram; None (and a counted reason) if it is refused."""
        got = self.classify(data)
        if got is None:
            return None
        kind, fields, lost = got
        return ServoFrame(kind, fields[1], fields[2], fields[3:], lost)

    def classify(
        self, data: bytes, checked: bool = False
    ) -> tuple[FrameKind, tuple[int, ...], int] | None:
        """:meth:`feed` without the :class:`ServoFrame`: ``(kind, fields, lost)`` with
        ``fields = (magic, frame_rate, frame_count, *pwm)``, or None (refused, counted).

        ``checked``: ``data`` already passed :class:`ServoCheck` (a gate's verdict on
        these bytes), so its header is not checked again.
        """
        counts = self.counts
        counts["received"] += 1
        if checked:
            fields = _BY_MAGIC_BYTES[data[:2]].unpack(data)
        else:
            why, fields = _parse(data)
            if why:
                self._refuse(why)
                return None
        count = fields[2]
        last, lost = self.last_count, 0
        if last is None:
            kind = _FIRST
        elif count == last:
            kind = _DUPLICATE
        elif count == (last + 1) % _U32:
            kind = _NEW
        elif count < last and last - count < _U32 // 2:
            kind = _RESET
        else:
            kind = _NEW
            lost = (count - last - 1) % _U32
        self.last_count = count
        counts[kind._value_] += 1
        counts["lost"] += lost
        return kind, fields, lost

    def motors(
        self, data: bytes, at: tuple[int, int, int, int]
    ) -> tuple[FrameKind, int, int, tuple[float, float, float, float]]:
        """A packet that passed :class:`ServoCheck` (``classify(data, checked=True)``,
        counted as there) as ``(kind, frame_rate, frame_count, motors)``: ``motors``
        the :func:`pwm_to_unit` of the fields at the places ``at`` (``3 + channel``
        in ``fields``) [0, 1]. :data:`servo_motors_c` is this method in C."""
        kind, fields, _ = self.classify(data, True)
        a, b, c, d = at
        return (
            kind,
            fields[1],
            fields[2],
            (
                pwm_to_unit(fields[a]),
                pwm_to_unit(fields[b]),
                pwm_to_unit(fields[c]),
                pwm_to_unit(fields[d]),
            ),
        )

    def stats(self) -> dict[str, object]:
        """Counters as plain data."""
        return {**{k: int(v) for k, v in self.counts.items()}, "refused_by": dict(self.refused)}


#: ``(FIRST, NEW, DUPLICATE, RESET)``, the ``kinds`` argument of :data:`servo_motors_c`.
SERVO_KINDS = (_FIRST, _NEW, _DUPLICATE, _RESET)

#: :meth:`ServoReceiver.motors` in C: ``servo_motors_c(rx, data, at, SERVO_KINDS)`` is
#: ``rx.motors(data, at)`` (the same result and the same counts, tested), or None, with
#: ``rx`` untouched, for what it leaves to the Python twin (another layout, a place
#: outside the channels, counts that are not ints); None itself where
#: ``flypend.link._cwire`` is not built or ``FLYPEND_NO_C_KERNELS`` is set.
servo_motors_c = (
    getattr(_cwire, "servo_motors", None) if not os.environ.get("FLYPEND_NO_C_KERNELS") else None
)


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


#: The reply's bytes with every value a ``%r`` (Python's shortest float repr, which is
#: what ``json.dumps`` writes for a finite float): the JSON of :func:`pack_state_json`,
#: byte for byte, without building and encoding a dict per physics step.
_STATE_FORMAT = (
    '\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},'
    '"position":[%r,%r,%r],"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r]}\n'
)
_isfinite = math.isfinite
_S = math.sqrt(0.5)  # as quat_o_flu_to_ned_frd's (the same double)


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

    Notes
    -----
    The same bytes as :func:`pack_state_json` (tested): each value a Python float
    formatted as ``json.dumps`` formats it, into a fixed template.
    """
    values = tuple(
        map(
            float,
            (
                timestamp_s,
                *rates_flu_to_frd(gyro_flu),
                *flu_to_frd(accel_flu),
                *enu_to_ned(position_o),
                *enu_to_ned(velocity_o),
                *quat_o_flu_to_ned_frd(quat_o_flu),
            ),
        )
    )
    if not _isfinite(sum(values)):  # one value not finite (or a sum past 1e308: see which)
        return pack_state_json(timestamp_s, gyro_flu, accel_flu, position_o, velocity_o, quat_o_flu)
    return (_STATE_FORMAT % values).encode()


def pack_state_at(
    timestamp_s: float,
    v: Sequence[float],
    gyro: int,
    accel: int,
    position: int,
    velocity: int,
    quat: int,
) -> bytes:
    """:func:`pack_state` of values read from one flat list: ``v[gyro : gyro + 3]``
    are ``gyro_flu``, ``v[accel : accel + 3]`` ``accel_flu``, ``v[position : position
    + 3]`` ``position_o``, ``v[velocity : velocity + 3]`` ``velocity_o`` and ``v[quat :
    quat + 4]`` ``quat_o_flu`` (units and frames as there).

    ``v`` holds Python floats (e.g. ``ndarray.tolist()``, a physics step's plant
    outputs). The same bytes as :func:`pack_state` of those tuples (tested), and the
    same ``ValueError`` for a value that is not finite, without the tuples and the
    frame functions' calls of a physics step.
    """
    w, x, y, z = v[quat], v[quat + 1], v[quat + 2], v[quat + 3]
    values = (
        float(timestamp_s),
        v[gyro], -v[gyro + 1], -v[gyro + 2],
        v[accel], -v[accel + 1], -v[accel + 2],
        v[position + 1], v[position], -v[position + 2],
        v[velocity + 1], v[velocity], -v[velocity + 2],
        _S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z),
    )  # fmt: skip
    if not _isfinite(sum(values)):
        return pack_state_json(
            timestamp_s,
            tuple(v[gyro : gyro + 3]),
            tuple(v[accel : accel + 3]),
            tuple(v[position : position + 3]),
            tuple(v[velocity : velocity + 3]),
            tuple(v[quat : quat + 4]),
        )
    return (_STATE_FORMAT % values).encode()


#: :func:`pack_state_at` in C (``flypend.link._cwire.pack_json_state``), the same bytes
#: (tested), or None where it is not built or ``FLYPEND_NO_C_KERNELS`` is set. It returns
#: None for what it leaves to the Python twin (a value that is not a finite float, a
#: place outside ``v``): call :func:`pack_state_at` then.
pack_state_at_c = (
    getattr(_cwire, "pack_json_state", None) if not os.environ.get("FLYPEND_NO_C_KERNELS") else None
)


def pack_state_json(
    timestamp_s: float,
    gyro_flu: Vec3,
    accel_flu: Vec3,
    position_o: Vec3,
    velocity_o: Vec3,
    quat_o_flu: Quat,
) -> bytes:
    """:func:`pack_state` through a dict and ``json.dumps`` (its reference, and the
    path that names a value that is not finite)."""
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
