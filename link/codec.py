"""MAVLink 2 codec: one :class:`LinkEnd` per end of a link, packing and parsing bytes.

A link end owns one pymavlink ``MAVLink`` instance (flypend dialect, no file)
that frames and signs what it sends and parses what it receives. Its API takes
and returns the project's frames (O = ENU, body FLU, scalar-first quaternions,
SI units); the conversion to MAVLink's NED/FRD happens here, through
:mod:`flypend.link.frames`, and nowhere else.

Wire formats
------------
- Command: SET_ATTITUDE_TARGET, ``type_mask = 0x80`` (attitude ignored, all three
  body rates and thrust used), ``q = (1, 0, 0, 0)``, rates ``(p, q, r)`` FRD [rad/s],
  ``thrust = clip(a / full_scale, 0, 1)`` with ``a`` the mass-normalised collective
  thrust [m/s^2] and ``full_scale`` the :class:`ThrustScale` both ends must agree on
  (PX4 reads thrust as the 0..1 fraction of full thrust; ArduPilot does so with
  ``GUID_OPTIONS`` bit 3).
- Vehicle pose: ATT_POS_MOCAP, ``q`` body FRD -> NED, ``x, y, z`` NED [m],
  ``covariance[0] = NaN`` (unknown).
- Pendulum marker: PENDULUM_MARKER (flypend dialect, id 48100), NED [m].
- HEARTBEAT, COMMAND_LONG (arm 400, set mode 176), COMMAND_ACK, ATTITUDE,
  LOCAL_POSITION_NED.

Receiving
---------
:meth:`LinkEnd.feed` never raises on input bytes. Each frame ends as exactly one of:

- *delivered*: a typed message of :mod:`flypend.link.messages`;
- *corrupted*: bad CRC, bad framing or length. In ``"datagram"`` framing this
  counts datagrams with at least one such error (a frame cut short at the end of a
  datagram is discarded and counted too); in ``"stream"`` framing, error events;
- *ignored*, with a reason in ``stats.ignored_reasons``: ``unexpected`` (a valid
  message of a type this end does not take, e.g. the many telemetry streams a real
  autopilot sends) or ``unknown_msgid`` (an id outside the dialect);
- *rejected*, with a reason in ``stats.rejected_reasons``: ``unsigned``,
  ``bad_signature``, ``future_timestamp``, ``replay`` (signing, see
  :mod:`flypend.link.signing`), ``mavlink1``, ``foreign_system`` (not from the
  peer), ``not_for_us`` (addressed elsewhere), ``bad_value`` (NaN, out-of-range
  thrust, non-unit quaternion), ``bad_type_mask``, ``unsigned_command``.

A COMMAND_LONG for this end is delivered whatever its command id, so that the
application answers the ones it does not support (MAV_RESULT_UNSUPPORTED), as
autopilots do; only arm/disarm and set mode have their parameters checked here.

Malformed or unexpected bytes never become a command.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

from . import _wire
from . import dialect as _dialect
from . import events as _events
from . import frames as _f
from .messages import (
    ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    PX4_CUSTOM_MAIN_MODE_OFFBOARD,
    Attitude,
    AttitudeQuaternion,
    AttitudeTargetCmd,
    CommandAck,
    CommandLong,
    Decoded,
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    MarkerSample,
    MocapPose,
    ParamValue,
    StatusText,
)
from .peer import frame_bounds as _frame_bounds
from .signing import SignatureVerifier, SigningConfig, timestamp_from_unix

__all__ = [
    "ThrustScale",
    "LinkStats",
    "LinkEnd",
    "VEHICLE_ACCEPTS",
    "GROUND_ACCEPTS",
    "MOCAP_ACCEPTS",
    "COMMAND_MESSAGES",
    "SUPPORTED_COMMANDS",
]

_mod = _dialect.mavlink()

COMMAND_MESSAGES = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG"})
VEHICLE_ACCEPTS = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG", "HEARTBEAT"})
GROUND_ACCEPTS = frozenset(
    {
        "HEARTBEAT",
        "COMMAND_ACK",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "ATT_POS_MOCAP",
        "PENDULUM_MARKER",
        "ATTITUDE_QUATERNION",
        "STATUSTEXT",
        "EXTENDED_SYS_STATE",
        "PARAM_VALUE",
        "EVENT",
    }
)
MOCAP_ACCEPTS = frozenset({"ATT_POS_MOCAP", "PENDULUM_MARKER"})
SUPPORTED_COMMANDS = frozenset(
    {MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND}
)

_ID = {
    "SET_ATTITUDE_TARGET": _mod.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    "COMMAND_LONG": _mod.MAVLINK_MSG_ID_COMMAND_LONG,
    "COMMAND_ACK": _mod.MAVLINK_MSG_ID_COMMAND_ACK,
    "HEARTBEAT": _mod.MAVLINK_MSG_ID_HEARTBEAT,
    "ATTITUDE": _mod.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": _mod.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ATT_POS_MOCAP": _mod.MAVLINK_MSG_ID_ATT_POS_MOCAP,
    "PENDULUM_MARKER": _mod.MAVLINK_MSG_ID_PENDULUM_MARKER,
    "ATTITUDE_QUATERNION": _mod.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "STATUSTEXT": _mod.MAVLINK_MSG_ID_STATUSTEXT,
    "EXTENDED_SYS_STATE": _mod.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "PARAM_VALUE": _mod.MAVLINK_MSG_ID_PARAM_VALUE,
    "EVENT": _events.EVENT_MSGID,  # not in pymavlink 2.4.50: decoded by link/events.py
}
_COMMAND_IDS = frozenset(_ID[n] for n in COMMAND_MESSAGES)
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
_NAN_COV = (math.nan,) + (0.0,) * 20
_isfinite = math.isfinite
_MAVError = _mod.MAVError
_BadData = _mod.MAVLink_bad_data
_Unknown = _mod.MAVLink_unknown
_SIG_PREFIX = "Invalid signature"


class _Hot:
    """Wire layout of one high-rate message (see :mod:`flypend.link._wire`)."""

    def __init__(self, name: str) -> None:
        cls = _wire.HOT[name]
        self.id = cls.id
        self.extra = bytes((cls.crc_extra,))
        self.pack = cls.unpacker.pack
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        self.idx = _wire.flat_index(cls)


_SAT = _Hot("SET_ATTITUDE_TARGET")
_MOCAP = _Hot("ATT_POS_MOCAP")
_MARK = _Hot("PENDULUM_MARKER")
_ATT = _Hot("ATTITUDE")
_LPOS = _Hot("LOCAL_POSITION_NED")
_pack_frame = _wire.pack_frame
# ATT_POS_MOCAP up to the covariance, and the covariance (NaN, 0, ...) packed once
_MOCAP_HEAD = struct.Struct("<Q7f")
_NAN_COV_BYTES = struct.pack("<21f", *_NAN_COV)
if _MOCAP_HEAD.size + len(_NAN_COV_BYTES) != _MOCAP.size:  # pragma: no cover
    raise ImportError("unexpected ATT_POS_MOCAP layout")
_crc16 = _wire.crc16
_S2 = 0.7071067811865476


@dataclass(frozen=True, slots=True)
class ThrustScale:
    """Full-scale collective thrust: wire thrust 1.0 means ``full_scale_mps2``.

    Attributes
    ----------
    full_scale_mps2 : float
        Mass-normalised thrust [m/s^2] at wire thrust 1.0. No default: the caller
        gives it (the harness passes the plant's ``a_max``; on a real vehicle it is
        the vehicle's maximum thrust over its mass).
    """

    full_scale_mps2: float

    def __post_init__(self) -> None:
        if not (_isfinite(self.full_scale_mps2) and self.full_scale_mps2 > 0.0):
            raise ValueError(f"full_scale_mps2 must be finite and > 0, got {self.full_scale_mps2}")


@dataclass(slots=True)
class LinkStats:
    """Counters of one link end (mutable; read them, don't write them).

    Attributes
    ----------
    sent : int
        Frames packed by this end.
    delivered : int
        Messages handed to the application by :meth:`LinkEnd.feed`.
    corrupted : int
        Frames dropped for bad CRC, framing or length.
    rejected : int
        Well-formed frames refused; reasons in ``rejected_reasons``.
    rejected_reasons : dict of str to int
        Rejections by reason (see the module docstring).
    ignored : int
        Valid frames of types this end does not take; reasons in ``ignored_reasons``.
    ignored_reasons : dict of str to int
        ``unexpected`` or ``unknown_msgid``.
    thrust_clipped : int
        Commands whose thrust was clipped into [0, 1] when packed.
    stamp_age_sum_s, stamp_age_max_s : float
        Sum and maximum of ``t_arrival - message time stamp`` [s] over delivered
        messages that carry one (commands, mocap, marker, telemetry). Meaningful
        when sender and receiver share a clock, as in co-simulation.
    stamp_age_count : int
        Number of messages in the age statistics.
    """

    sent: int = 0
    delivered: int = 0
    corrupted: int = 0
    rejected: int = 0
    rejected_reasons: dict[str, int] = field(default_factory=dict)
    ignored: int = 0
    ignored_reasons: dict[str, int] = field(default_factory=dict)
    thrust_clipped: int = 0
    stamp_age_sum_s: float = 0.0
    stamp_age_max_s: float = 0.0
    stamp_age_count: int = 0

    @property
    def mean_stamp_age_s(self) -> float:
        """Mean age on arrival [s] (NaN before the first stamped message)."""
        return self.stamp_age_sum_s / self.stamp_age_count if self.stamp_age_count else math.nan

    def as_dict(self) -> dict[str, object]:
        """Plain-dict copy, for logs and JSON."""
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "corrupted": self.corrupted,
            "rejected": self.rejected,
            "rejected_reasons": dict(self.rejected_reasons),
            "ignored": self.ignored,
            "ignored_reasons": dict(self.ignored_reasons),
            "thrust_clipped": self.thrust_clipped,
            "mean_stamp_age_s": self.mean_stamp_age_s,
            "max_stamp_age_s": self.stamp_age_max_s,
        }


class _ClockedSigning(_mod.MAVLinkSigning):
    """pymavlink's signing state whose outgoing time stamp never falls behind a clock.

    Reading ``timestamp`` gives ``max(stored, config.now())``; pymavlink's and
    :func:`flypend.link._wire.pack_frame`'s ``timestamp += 1`` store the next one.
    """

    def __init__(self, config: SigningConfig) -> None:
        super().__init__()
        self._now = config.now
        self._ts = int(config.initial_timestamp)

    @property
    def timestamp(self) -> int:
        now = self._now()
        return now if now > self._ts else self._ts

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._ts = int(value)


class _SafeMAVLink(_mod.MAVLink):
    """pymavlink's MAVLink with the signature check of :class:`SignatureVerifier`.

    pymavlink 2.4.50 stores a stream's time stamp *before* checking the HMAC (one
    forged frame with a far-future time stamp locks out the genuine sender), takes
    any time stamp ahead of its own clock, raises its clock to it (one signed frame
    stamped a year ahead makes every new stream a "replay") and accepts new streams
    up to a minute older than its clock (a frame captured before a restart). Here
    the HMAC comes first, the future is bounded, incoming time stamps never move
    the clock, and new streams older than start-up are refused.
    """

    sig_failure = ""
    verifier: SignatureVerifier | None = None

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 - pymavlink API
        why = self.verifier.check(msgbuf, self.signing.timestamp)
        if why:
            self.sig_failure = why
            return False
        return True


def _check_ids(system_id: int, component_id: int) -> None:
    if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
        raise ValueError(f"bad MAVLink ids system={system_id} component={component_id}")


class LinkEnd:
    """One end of a MAVLink 2 link: packs outgoing frames, parses incoming bytes.

    Parameters
    ----------
    system_id, component_id : int
        This end's MAVLink ids (e.g. vehicle 1/1, ground station 255/190).
    peer_system, peer_component : int
        The other end's ids: targets of outgoing commands and acks. Incoming
        messages from another system are rejected (``foreign_system``) unless
        ``peer_system`` is 0 (accept any).
    accept : iterable of str
        Message names this end delivers, a subset of the link's messages
        (:data:`VEHICLE_ACCEPTS`, :data:`GROUND_ACCEPTS`, :data:`MOCAP_ACCEPTS`).
    thrust_scale : ThrustScale or None
        Full-scale thrust; required for packing or accepting commands.
    signing : SigningConfig or None
        MAVLink 2 signing of everything sent and required on everything received.
    framing : {"datagram", "stream"}
        ``"datagram"``: each :meth:`feed` call holds whole frames (UDP, the emulated
        radio); a partial frame left at its end is dropped as corrupted.
        ``"stream"``: bytes may split frames anywhere (serial).
    fast_path : bool
        Frame and unframe the five high-rate messages directly with the generated
        classes' layouts (byte-identical to pymavlink, about 3x faster). False sends
        everything through pymavlink's own pack and decode (the reference path).
    """

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        peer_system: int,
        peer_component: int,
        accept: Iterable[str],
        thrust_scale: ThrustScale | None,
        signing: SigningConfig | None = None,
        framing: Literal["datagram", "stream"] = "datagram",
        fast_path: bool = True,
    ) -> None:
        _check_ids(system_id, component_id)
        if not (0 <= peer_system <= 255 and 0 <= peer_component <= 255):
            raise ValueError(f"bad peer ids {peer_system}/{peer_component}")
        accept = frozenset(accept)
        unknown = accept - set(_ID)
        if unknown:
            raise ValueError(f"unknown message names in accept: {sorted(unknown)}")
        if framing not in ("datagram", "stream"):
            raise ValueError(f"framing must be 'datagram' or 'stream', got {framing!r}")
        if thrust_scale is not None and not isinstance(thrust_scale, ThrustScale):
            raise TypeError("thrust_scale must be a ThrustScale or None")
        if "SET_ATTITUDE_TARGET" in accept and thrust_scale is None:
            raise ValueError("an end that accepts SET_ATTITUDE_TARGET needs a thrust_scale")
        self.system_id = system_id
        self.component_id = component_id
        self.peer_system = peer_system
        self.peer_component = peer_component
        self.accept = accept
        self.thrust_scale = thrust_scale
        self.signing = signing
        self.framing = framing
        self.stats = LinkStats()
        self._full = thrust_scale.full_scale_mps2 if thrust_scale else math.nan
        self._inv_full = 1.0 / self._full if thrust_scale else math.nan
        self._datagram = framing == "datagram"
        self._nbad = 0
        # plain functions, called with self: bound methods here would make each end a
        # reference cycle that only the cyclic GC frees
        cls = type(self)
        self._handlers = {_ID[n]: getattr(cls, "_on_" + n.lower()) for n in accept if n != "EVENT"}
        self.fast_path = bool(fast_path)
        self._fast = (
            {
                h.id: (h, getattr(cls, "_fast_" + n.lower()))
                for n, h in (
                    ("SET_ATTITUDE_TARGET", _SAT),
                    ("ATT_POS_MOCAP", _MOCAP),
                    ("PENDULUM_MARKER", _MARK),
                    ("ATTITUDE", _ATT),
                    ("LOCAL_POSITION_NED", _LPOS),
                )
                if n in accept
            }
            if fast_path
            else {}
        )
        self._mav = self._new_mav()

    def _new_mav(self) -> _SafeMAVLink:
        mav = _SafeMAVLink(None, self.system_id, self.component_id)
        mav.robust_parsing = True
        s = self.signing
        if s is not None:
            if s.clock is not None:
                mav.signing = _ClockedSigning(s)
            mav.verifier = SignatureVerifier(s)
            mav.signing.secret_key = s.key
            mav.signing.link_id = s.link_id
            mav.signing.timestamp = s.initial_timestamp
            mav.signing.sign_outgoing = True
            if s.allow_unsigned:
                ok = frozenset(getattr(_mod, "MAVLINK_MSG_ID_" + n) for n in s.allow_unsigned)
                ok = ok - _COMMAND_IDS
                mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in ok
        return mav

    # --- factories -------------------------------------------------------------------

    @classmethod
    def vehicle(
        cls,
        *,
        thrust_scale: ThrustScale,
        signing: SigningConfig | None = None,
        system_id: int = 1,
        component_id: int = 1,
        ground_system: int = 255,
        ground_component: int = 190,
        framing: Literal["datagram", "stream"] = "datagram",
        fast_path: bool = True,
    ) -> LinkEnd:
        """The vehicle's radio end: accepts commands and heartbeats from the ground."""
        return cls(
            system_id=system_id,
            component_id=component_id,
            peer_system=ground_system,
            peer_component=ground_component,
            accept=VEHICLE_ACCEPTS,
            thrust_scale=thrust_scale,
            signing=signing,
            framing=framing,
            fast_path=fast_path,
        )

    @classmethod
    def ground(
        cls,
        *,
        thrust_scale: ThrustScale,
        signing: SigningConfig | None = None,
        system_id: int = 255,
        component_id: int = 190,
        vehicle_system: int = 1,
        vehicle_component: int = 1,
        framing: Literal["datagram", "stream"] = "datagram",
        fast_path: bool = True,
    ) -> LinkEnd:
        """The ground station's radio end: sends commands, accepts telemetry and acks."""
        return cls(
            system_id=system_id,
            component_id=component_id,
            peer_system=vehicle_system,
            peer_component=vehicle_component,
            accept=GROUND_ACCEPTS - MOCAP_ACCEPTS,
            thrust_scale=thrust_scale,
            signing=signing,
            framing=framing,
            fast_path=fast_path,
        )

    @classmethod
    def mocap(
        cls,
        *,
        system_id: int,
        component_id: int,
        peer_system: int,
        signing: SigningConfig | None = None,
        framing: Literal["datagram", "stream"] = "datagram",
        fast_path: bool = True,
    ) -> LinkEnd:
        """A motion-capture end: the sender (mocap system) or the ground's receiver."""
        return cls(
            system_id=system_id,
            component_id=component_id,
            peer_system=peer_system,
            peer_component=0,
            accept=MOCAP_ACCEPTS,
            thrust_scale=None,
            signing=signing,
            framing=framing,
            fast_path=fast_path,
        )

    # --- housekeeping ----------------------------------------------------------------

    def reset(self) -> None:
        """Forget parser state, sequence numbers, signing streams and statistics."""
        self.stats = LinkStats()
        self._mav = self._new_mav()

    def update_signing_clock(self, unix_time_s: float) -> None:
        """Raise the outgoing signing time stamp to the wall clock (real links only)."""
        if self.signing is None:
            raise ValueError("this link end has no signing configured")
        ts = timestamp_from_unix(unix_time_s)
        if ts > self._mav.signing.timestamp:
            self._mav.signing.timestamp = ts

    @property
    def mavlink(self) -> _mod.MAVLink:
        """The underlying pymavlink instance (for inspection; don't share it)."""
        return self._mav

    # --- packing -----------------------------------------------------------------------

    def _finish(self, msg) -> bytes:
        mav = self._mav
        try:
            buf = msg.pack(mav)
        except struct.error as e:
            raise ValueError(f"{msg.msgname}: field out of range: {e}") from None
        mav.seq = (mav.seq + 1) & 0xFF
        self.stats.sent += 1
        return buf

    def _hot(self, h: _Hot, name: str, msg_cls_args: tuple, *wire: object) -> bytes:
        try:
            payload = h.pack(*wire)
        except struct.error as e:
            raise ValueError(f"{name}: field out of range: {e}") from None
        if not self.fast_path:
            return self._finish(getattr(_mod, f"MAVLink_{name.lower()}_message")(*msg_cls_args))
        self.stats.sent += 1
        return _pack_frame(self._mav, h.id, h.extra, payload)

    def pack_command(
        self, time_boot_ms: int, omega_flu: tuple[float, float, float], a_mps2: float
    ) -> bytes:
        """SET_ATTITUDE_TARGET frame for body rates (FLU) and thrust [m/s^2].

        Parameters
        ----------
        time_boot_ms : int
            Sender's time stamp [ms], 0..2^32-1.
        omega_flu : tuple of 3 float
            Body rates about body FLU x, y, z [rad/s]; must be finite.
        a_mps2 : float
            Mass-normalised collective thrust [m/s^2]; must be finite. Sent as
            ``clip(a_mps2 / full_scale, 0, 1)`` (clips are counted).

        Raises
        ------
        ValueError
            Non-finite input, missing thrust scale, or a field out of range.
        """
        inv = self._inv_full
        if inv != inv:
            raise ValueError("pack_command needs a thrust_scale")
        wx, wy, wz = omega_flu
        if not (_isfinite(a_mps2) and _isfinite(wx) and _isfinite(wy) and _isfinite(wz)):
            raise ValueError(f"non-finite command: omega={omega_flu}, a={a_mps2}")
        th = a_mps2 * inv
        if th < 0.0:
            th = 0.0
            self.stats.thrust_clipped += 1
        elif th > 1.0:
            th = 1.0
            self.stats.thrust_clipped += 1
        ps, pc, mask = (
            self.peer_system,
            self.peer_component,
            ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        )
        if self.fast_path:
            try:
                payload = _SAT.pack(
                    time_boot_ms, 1.0, 0.0, 0.0, 0.0, wx, -wy, -wz, th, ps, pc, mask
                )
            except struct.error as e:
                raise ValueError(f"SET_ATTITUDE_TARGET: field out of range: {e}") from None
            self.stats.sent += 1
            return _pack_frame(self._mav, _SAT.id, _SAT.extra, payload)
        return self._finish(
            _mod.MAVLink_set_attitude_target_message(
                time_boot_ms, ps, pc, mask, _IDENTITY_Q, wx, -wy, -wz, th
            )
        )

    def pack_mocap(
        self,
        time_usec: int,
        position_o: tuple[float, float, float],
        quat_o_flu: tuple[float, float, float, float],
    ) -> bytes:
        """ATT_POS_MOCAP frame for a vehicle pose.

        Parameters
        ----------
        time_usec : int
            Capture time stamp [us].
        position_o : tuple of 3 float
            Vehicle position in O (ENU) [m]; sent as NED.
        quat_o_flu : tuple of 4 float
            Unit quaternion body FLU -> O, scalar first; sent as body FRD -> NED.

        Non-finite values are sent as given (a tracking loss); a receiving LinkEnd
        rejects them, and quaternions off the unit sphere, as ``bad_value``.
        """
        x, y, z = position_o
        w, qx, qy, qz = quat_o_flu
        s = _S2  # frames.quat_o_flu_to_ned_frd, inlined on the hot path
        if self.fast_path:  # the covariance (NaN, 0, ...) is fixed: its bytes are too
            try:
                head = _MOCAP_HEAD.pack(
                    time_usec, s * (w + qz), s * (qx + qy), s * (qx - qy), s * (w - qz), y, x, -z
                )
            except struct.error as e:
                raise ValueError(f"ATT_POS_MOCAP: field out of range: {e}") from None
            self.stats.sent += 1
            return _pack_frame(self._mav, _MOCAP.id, _MOCAP.extra, head + _NAN_COV_BYTES)
        qn = (s * (w + qz), s * (qx + qy), s * (qx - qy), s * (w - qz))
        return self._hot(
            _MOCAP,
            "ATT_POS_MOCAP",
            (time_usec, qn, y, x, -z, _NAN_COV),
            time_usec,
            *qn,
            y,
            x,
            -z,
            *_NAN_COV,
        )

    def pack_marker(
        self, time_usec: int, marker_o: tuple[float, float, float], quality: int = 255
    ) -> bytes:
        """PENDULUM_MARKER frame for the marker position in O (ENU) [m]; quality 0 = lost."""
        x, y, z = marker_o
        if self.fast_path:
            try:
                payload = _MARK.pack(time_usec, y, x, -z, quality)
            except struct.error as e:
                raise ValueError(f"PENDULUM_MARKER: field out of range: {e}") from None
            self.stats.sent += 1
            return _pack_frame(self._mav, _MARK.id, _MARK.extra, payload)
        return self._hot(
            _MARK, "PENDULUM_MARKER", (time_usec, y, x, -z, quality), time_usec, y, x, -z, quality
        )

    def pack_heartbeat(
        self, mav_type: int, autopilot: int, base_mode: int, custom_mode: int, system_status: int
    ) -> bytes:
        """HEARTBEAT frame (MAV_TYPE, MAV_AUTOPILOT, MAV_MODE_FLAG, custom mode, MAV_STATE)."""
        return self._finish(
            _mod.MAVLink_heartbeat_message(
                mav_type, autopilot, base_mode, custom_mode, system_status, 3
            )
        )

    def pack_barrier(self, t_s: float) -> bytes:
        """A lockstep barrier: TIMESYNC(tc1 = 0, ts1 = ``t_s`` in ns), "my clock is at
        ``t_s`` [s] and you have everything up to it". Sent outside the emulated link,
        so not counted in :attr:`stats`."""
        mav = self._mav
        buf = _mod.MAVLink_timesync_message(0, int(round(t_s * 1e9))).pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return bytes(buf)

    def pack_command_long(
        self, command: int, params: tuple[float, ...], confirmation: int = 0
    ) -> bytes:
        """COMMAND_LONG frame to the peer; ``params`` holds param1..param7 (shorter is 0-padded)."""
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        return self._finish(
            _mod.MAVLink_command_long_message(
                self.peer_system, self.peer_component, command, confirmation, *p
            )
        )

    def pack_param_request_read(self, name: str) -> bytes:
        """PARAM_REQUEST_READ of parameter ``name`` (up to 16 ASCII characters) from the peer."""
        raw = name.encode("ascii")
        if not 0 < len(raw) <= 16:
            raise ValueError(f"parameter name must be 1..16 ASCII characters, got {name!r}")
        return self._finish(
            _mod.MAVLink_param_request_read_message(self.peer_system, self.peer_component, raw, -1)
        )

    def pack_arm(self, arm: bool, confirmation: int = 0) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM (400): param1 = 1 arm, 0 disarm."""
        return self.pack_command_long(
            MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,), confirmation
        )

    def pack_set_mode(
        self, custom_main_mode: int, custom_sub_mode: int = 0, confirmation: int = 0
    ) -> bytes:
        """MAV_CMD_DO_SET_MODE (176) with custom mode: p1 = 1, p2 = main, p3 = sub mode."""
        return self.pack_command_long(
            MAV_CMD_DO_SET_MODE,
            (
                float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(custom_main_mode),
                float(custom_sub_mode),
            ),
            confirmation,
        )

    def pack_set_offboard(self, confirmation: int = 0) -> bytes:
        """PX4 OFFBOARD: MAV_CMD_DO_SET_MODE, p1 = 1, p2 = 6."""
        return self.pack_set_mode(PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0, confirmation)

    def pack_command_ack(
        self, command: int, result: int, target_system: int, target_component: int
    ) -> bytes:
        """COMMAND_ACK frame (MAV_RESULT ``result``) for ``command`` to the given target."""
        return self._finish(
            _mod.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)
        )

    def pack_attitude(
        self,
        time_boot_ms: int,
        quat_o_flu: tuple[float, float, float, float],
        omega_flu: tuple[float, float, float],
    ) -> bytes:
        """ATTITUDE telemetry: attitude body FLU -> O and body rates FLU [rad/s]."""
        roll, pitch, yaw = _f.quat_to_euler_zyx(_f.quat_o_flu_to_ned_frd(quat_o_flu))
        wx, wy, wz = omega_flu
        v = (time_boot_ms, roll, pitch, yaw, wx, -wy, -wz)
        return self._hot(_ATT, "ATTITUDE", v, *v)

    def pack_local_position(
        self,
        time_boot_ms: int,
        position_o: tuple[float, float, float],
        velocity_o: tuple[float, float, float],
    ) -> bytes:
        """LOCAL_POSITION_NED telemetry from position [m] and velocity [m/s] in O (ENU)."""
        x, y, z = position_o
        vx, vy, vz = velocity_o
        v = (time_boot_ms, y, x, -z, vy, vx, -vz)
        return self._hot(_LPOS, "LOCAL_POSITION_NED", v, *v)

    # --- receiving ---------------------------------------------------------------------

    def _reject(self, reason: str) -> None:
        st = self.stats
        st.rejected += 1
        st.rejected_reasons[reason] = st.rejected_reasons.get(reason, 0) + 1

    def _ignore(self, reason: str) -> None:
        st = self.stats
        st.ignored += 1
        st.ignored_reasons[reason] = st.ignored_reasons.get(reason, 0) + 1

    def _age(self, age: float) -> None:
        st = self.stats
        st.stamp_age_sum_s += age
        st.stamp_age_count += 1
        if age > st.stamp_age_max_s:
            st.stamp_age_max_s = age

    def feed(self, data: bytes, t_arrival: float) -> list[Decoded]:
        """Parse received bytes; return the messages delivered, in order.

        Parameters
        ----------
        data : bytes
            Received bytes: whole frames (``"datagram"``) or any chunk (``"stream"``).
        t_arrival : float
            Arrival time [s] on the receiver's clock (for the age statistics).

        Returns
        -------
        list
            Typed messages (see :mod:`flypend.link.messages`). Never raises on
            bad input; corrupted and rejected frames are counted in :attr:`stats`.
        """
        mav = self._mav
        out: list[Decoded] = []
        self._nbad = 0
        # fast path: whole MAVLink 2 frames, as the radio and UDP deliver them
        if self._datagram and mav.buf_index == len(mav.buf):
            n = len(data)
            if n >= 12 and data[0] == 0xFD and data[1] + (25 if data[2] & 1 else 12) == n:
                self._feed_frame(data, t_arrival, out)  # the usual case: one frame
                return out
            bounds = _frame_bounds(data)
            if bounds is not None:
                before = self.stats.corrupted
                for start, end in bounds:  # two or more: one frame was taken above
                    self._feed_frame(data[start:end], t_arrival, out)
                if self.stats.corrupted > before + 1:
                    self.stats.corrupted = before + 1  # one per corrupted datagram
                return out
        try:
            m = mav.parse_char(data)
            while m is not None:
                self._dispatch(m, t_arrival, out)
                if mav.buf_index == len(mav.buf):
                    break
                m = mav.parse_char(b"")
        except Exception:
            self._nbad += 1
            self._flush()
        if self._datagram:
            if len(mav.buf) != mav.buf_index:
                self._nbad += 1
                self._flush()
            if self._nbad:
                self.stats.corrupted += 1  # one per corrupted datagram
        else:
            self.stats.corrupted += self._nbad
        return out

    def _feed_frame(self, data: bytes, t_arrival: float, out: list) -> None:
        """Parse one whole MAVLink 2 frame (``data`` holds exactly that frame)."""
        flags = data[2]
        if flags & 0xFE:
            self.stats.corrupted += 1
            return
        fast = self._fast.get(data[7] | (data[8] << 8) | (data[9] << 16))
        if fast is not None:
            try:
                self._feed_fast(data, flags, fast, t_arrival, out)
            except Exception:  # never raise on input bytes
                self.stats.corrupted += 1
            return
        try:
            m = self._mav.decode(bytearray(data))
        except _MAVError as e:
            self._nbad = 0
            self._bad(e.message, data)
            self.stats.corrupted += self._nbad
            return
        except Exception:
            self.stats.corrupted += 1
            return
        self._nbad = 0
        self._dispatch(m, t_arrival, out)
        self.stats.corrupted += self._nbad

    def _flush(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = 8  # HEADER_LEN_V1 + 2, pymavlink's idle state

    def _bad(self, reason: str, frame) -> None:
        if reason.startswith(_SIG_PREFIX):
            # byte 2 is the incompat flags only in MAVLink 2 (in MAVLink 1 it is the seq)
            if len(frame) > 2 and frame[0] == 0xFD and frame[2] & 1:
                self._reject(self._mav.sig_failure or "bad_signature")
            else:
                self._reject("unsigned")
            self._mav.sig_failure = ""
        else:
            self._nbad += 1

    def _dispatch(self, m, t_arrival: float, out: list) -> None:
        cls = m.__class__
        if cls is _BadData:
            self._bad(m.reason, m._msgbuf)
            return
        # the id from the header: never m.id, which a field named "id" shadows
        # (STATUSTEXT, BATTERY_STATUS, RAW_IMU, HIGHRES_IMU, DISTANCE_SENSOR, ...)
        msg_id = m.get_msgId()
        if cls is _Unknown:  # its header says MAVLINK_MSG_ID_UNKNOWN: the id is in the bytes
            b = m._msgbuf
            if (
                len(b) > 9
                and b[0] == 0xFD
                and b[7] | (b[8] << 8) | (b[9] << 16) == _events.EVENT_MSGID
                and "EVENT" in self.accept
            ):
                self._on_event_frame(m._msgbuf, out)
            else:
                self._ignore("unknown_msgid")
            return
        buf = m._msgbuf
        if buf[0] != 0xFD:
            self._reject("mavlink1")
            return
        handler = self._handlers.get(msg_id)
        if handler is None:
            self._ignore("unexpected")
            return
        hdr = m._header
        if self.peer_system and hdr.srcSystem != self.peer_system:
            self._reject("foreign_system")
            return
        if msg_id in _COMMAND_IDS and self.signing is not None and not m._signed:
            self._reject("unsigned_command")  # e.g. through an allow_unsigned whitelist
            return
        r = handler(self, m, t_arrival)
        if r is not None:
            self.stats.delivered += 1
            out.append(r)

    def _feed_fast(self, data: bytes, flags: int, fast: tuple, t: float, out: list) -> None:
        """Unframe one hot message; the same checks, in the same order, as the slow path."""
        h, fn = fast
        mlen = data[1]
        crc = _crc16(data[1 : 10 + mlen], h.extra)  # _wire.crc_ok, inlined
        if data[10 + mlen] != (crc & 0xFF) or data[11 + mlen] != (crc >> 8):
            self.stats.corrupted += 1
            return
        mav = self._mav
        signing = mav.signing
        signed = False
        if signing.secret_key is not None:
            if flags & 1:
                signed = mav.check_signature(data, data[5], data[6])
            if not signed:
                cb = signing.allow_unsigned_callback
                if cb is None or not cb(mav, h.id):
                    self._reject((mav.sig_failure or "bad_signature") if flags & 1 else "unsigned")
                    mav.sig_failure = ""
                    return
                mav.sig_failure = ""
        if self.peer_system and data[5] != self.peer_system:
            self._reject("foreign_system")
            return
        if h.id in _COMMAND_IDS and self.signing is not None and not signed:
            self._reject("unsigned_command")
            return
        payload = data[10 : 10 + mlen]
        size = h.size
        if mlen < size:
            payload += bytes(size - mlen)
        elif mlen > size:
            payload = payload[:size]
        r = fn(self, h.unpack(payload), t, signed)
        if r is not None:
            self.stats.delivered += 1
            out.append(r)

    def _for_us(self, m) -> bool:
        # as PX4's receiver: a command must name this system (target_system 0, broadcast,
        # is not taken for arming or mode changes); component 0 means any component
        if m.target_system != self.system_id or m.target_component not in (
            self.component_id,
            0,
        ):
            self._reject("not_for_us")
            return False
        return True

    # validators shared by the fast and the pymavlink path (NED/FRD in, O/FLU out)

    def _cmd(self, tb, ts, tc, mask, p, q, r, th, signed, t):
        if ts != self.system_id or (tc != self.component_id and tc != 0):
            self._reject("not_for_us")
            return None
        if mask != ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self._reject("bad_type_mask")
            return None
        if not (_isfinite(p) and _isfinite(q) and _isfinite(r) and 0.0 <= th <= 1.0):
            self._reject("bad_value")
            return None
        self._age(t - tb * 1e-3)
        return AttitudeTargetCmd(tb, (p, -q, -r), th * self._full, signed)

    def _pose(self, tu, w, x, y, z, px, py, pz, t):
        return self._fast_att_pos_mocap((tu, w, x, y, z, px, py, pz), t, False)

    def _marker(self, tu, x, y, z, quality, t):
        return self._fast_pendulum_marker((tu, x, y, z, quality), t, False)

    def _att(self, tb, roll, pitch, yaw, rs, ps, ys, t):
        if not (
            _isfinite(roll)
            and _isfinite(pitch)
            and _isfinite(yaw)
            and _isfinite(rs)
            and _isfinite(ps)
            and _isfinite(ys)
        ):
            self._reject("bad_value")
            return None
        q = _f.quat_ned_frd_to_o_flu(_f.euler_zyx_to_quat(roll, pitch, yaw))
        self._age(t - tb * 1e-3)
        return Attitude(tb, q, (rs, -ps, -ys))

    def _lpos(self, tb, x, y, z, vx, vy, vz, t):
        if not (
            _isfinite(x)
            and _isfinite(y)
            and _isfinite(z)
            and _isfinite(vx)
            and _isfinite(vy)
            and _isfinite(vz)
        ):
            self._reject("bad_value")
            return None
        self._age(t - tb * 1e-3)
        return LocalPosition(tb, (y, x, -z), (vy, vx, -vz))

    # fast path: v is the flat struct tuple in wire order (see _wire._EXPECTED_ORDER)

    def _fast_set_attitude_target(self, v, t, signed):
        return self._cmd(v[0], v[9], v[10], v[11], v[5], v[6], v[7], v[8], signed, t)

    def _fast_att_pos_mocap(self, v, t, signed):
        tu, w, x, y, z, px, py, pz = v[:8]
        nn = w * w + x * x + y * y + z * z
        if not (abs(nn - 1.0) < 1e-3 and _isfinite(px) and _isfinite(py) and _isfinite(pz)):
            self._reject("bad_value")
            return None
        self._age(t - tu * 1e-6)
        s = _S2  # frames.quat_ned_frd_to_o_flu, inlined on the hot path
        return MocapPose(tu, (py, px, -pz), (s * (w + z), s * (x + y), s * (x - y), s * (w - z)))

    def _fast_pendulum_marker(self, v, t, signed):
        tu, x, y, z, quality = v
        if quality and not (_isfinite(x) and _isfinite(y) and _isfinite(z)):
            self._reject("bad_value")
            return None
        self._age(t - tu * 1e-6)
        return MarkerSample(tu, (y, x, -z), quality)

    def _fast_attitude(self, v, t, signed):
        return self._att(v[0], v[1], v[2], v[3], v[4], v[5], v[6], t)

    def _fast_local_position_ned(self, v, t, signed):
        return self._lpos(v[0], v[1], v[2], v[3], v[4], v[5], v[6], t)

    # pymavlink path: m is a decoded pymavlink message

    def _on_set_attitude_target(self, m, t):
        return self._cmd(
            m.time_boot_ms,
            m.target_system,
            m.target_component,
            m.type_mask,
            m.body_roll_rate,
            m.body_pitch_rate,
            m.body_yaw_rate,
            m.thrust,
            m._signed,
            t,
        )

    def _on_att_pos_mocap(self, m, t):
        w, x, y, z = m.q
        return self._pose(m.time_usec, w, x, y, z, m.x, m.y, m.z, t)

    def _on_pendulum_marker(self, m, t):
        return self._marker(m.time_usec, m.x, m.y, m.z, m.quality, t)

    def _on_heartbeat(self, m, t):
        h = m._header
        return Heartbeat(
            h.srcSystem,
            h.srcComponent,
            m.type,
            m.autopilot,
            m.base_mode,
            m.custom_mode,
            m.system_status,
        )

    def _on_command_long(self, m, t):
        if not self._for_us(m):
            return None
        cmd = m.command
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM and params[0] not in (0.0, 1.0):
            self._reject("bad_value")
            return None
        if cmd == MAV_CMD_DO_SET_MODE and not (_isfinite(params[0]) and _isfinite(params[1])):
            self._reject("bad_value")
            return None
        h = m._header
        return CommandLong(cmd, params, m.confirmation, h.srcSystem, h.srcComponent, m._signed)

    def _on_command_ack(self, m, t):
        if m.target_system and m.target_system != self.system_id:
            self._reject("not_for_us")
            return None
        h = m._header
        return CommandAck(m.command, m.result, h.srcSystem, h.srcComponent)

    def _on_attitude(self, m, t):
        return self._att(
            m.time_boot_ms, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed, t
        )

    def _on_local_position_ned(self, m, t):
        return self._lpos(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz, t)

    def _on_attitude_quaternion(self, m, t):
        q = (m.q1, m.q2, m.q3, m.q4)
        rates = (m.rollspeed, m.pitchspeed, m.yawspeed)
        if not all(_isfinite(v) for v in q + rates) or abs(sum(v * v for v in q) - 1.0) > 1e-3:
            self._reject("bad_value")
            return None
        self._age(t - m.time_boot_ms * 1e-3)
        wx, wy, wz = rates
        return AttitudeQuaternion(m.time_boot_ms, _f.quat_ned_frd_to_o_flu(q), (wx, -wy, -wz))

    def _on_statustext(self, m, t):
        text = m.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        h = m._header
        return StatusText(
            m.severity, text.rstrip("\0"), m.id, m.chunk_seq, h.srcSystem, h.srcComponent
        )

    def _on_extended_sys_state(self, m, t):
        return ExtendedSysState(m.vtol_state, m.landed_state)

    def _on_param_value(self, m, t):
        name = m.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        return ParamValue(name.rstrip("\0"), float(m.param_value), m.param_type)

    def _on_event_frame(self, buf, out: list) -> None:
        """EVENT (410), unknown to pymavlink: CRC, signature and peer checked here."""
        r = _events.decode_event_frame(buf)
        if r is None:
            self._nbad += 1
            return
        ev, dest = r
        if self.signing is not None:
            if not (buf[2] & 1 and self._mav.check_signature(buf, buf[5], buf[6])):
                self._reject(
                    (self._mav.sig_failure or "bad_signature") if buf[2] & 1 else "unsigned"
                )
                self._mav.sig_failure = ""
                return
        if self.peer_system and ev.source_system != self.peer_system:
            self._reject("foreign_system")
            return
        if dest and dest != self.system_id:
            self._reject("not_for_us")
            return
        self.stats.delivered += 1
        out.append(ev)
