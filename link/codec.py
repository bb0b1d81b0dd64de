"""MAVLink 2 codec: one :class:`LinkEnd` per end of a link, packing and parsing bytes.

A link end owns one pymavlink ``MAVLink`` instance (flypend dialect, no file)
that frames and signs what it sends and parses what it receives. Its API takes
and returns the project's frames (O = ENU, body FLU, scalar-first quaternions,
SI units); the conversion to MAVLink's NED/FRD is :mod:`flypend.link.frames`'.

The five high-rate messages are framed and unframed by the fast wire path
(:mod:`flypend.link._wire`, byte-identical to pymavlink: tests/link/test_link_wire.py
compares them); everything else goes through pymavlink. What is accepted is
:mod:`flypend.link.validate`'s; the counters are :class:`flypend.link.stats.LinkStats`;
the signing state is :mod:`flypend.link.signing`'s.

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
  peer), ``foreign_component`` (the vehicle's state from another component than the
  one :meth:`LinkEnd.lock_component` named), ``not_for_us`` (addressed elsewhere),
  ``bad_value`` (NaN, out-of-range thrust, non-unit quaternion), ``bad_type_mask``,
  ``unsigned_command``.

A COMMAND_LONG for this end is delivered whatever its command id, so that the
application answers the ones it does not support (MAV_RESULT_UNSUPPORTED), as
autopilots do; only arm/disarm and set mode have their parameters checked here.

Malformed or unexpected bytes never become a command.
"""

from __future__ import annotations

import functools
import math
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Literal

from . import _wire
from . import dialect as _dialect
from . import events as _events
from . import frames as _f
from . import vehicle_status as _status
from .framing import (
    MIN_FRAME_V2,
    MSGID_TIMESYNC,
    SIGNATURE_LEN,
    STX_V2,
    frame_bounds,
    frame_msgid,
)
from .messages import (
    ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    PX4_CUSTOM_MAIN_MODE_OFFBOARD,
    Attitude,
    AttitudeTargetCmd,
    Decoded,
    LocalPosition,
    MarkerSample,
    MocapPose,
)
from .signing import (
    ClockedSigning,
    SafeMAVLink,
    SignatureVerifier,
    SigningConfig,
    direct_link_id,
    signed_mavlink,
    timestamp_from_unix,
)
from .stats import LinkStats
from .validate import HOT_VALIDATORS, QUAT_NORM_TOL, Validators

try:  # the datagram path and the high-rate frames in C, built where a compiler was found
    from . import _cwire
except ImportError:  # pragma: no cover - installs without a C compiler
    _cwire = None

__all__ = [
    "COMPILED",
    "Capture",
    "ThrustScale",
    "LinkStats",
    "LinkEnd",
    "VEHICLE_ACCEPTS",
    "GROUND_ACCEPTS",
    "MOCAP_ACCEPTS",
    "COMMAND_MESSAGES",
    "STATE_MESSAGES",
    "SUPPORTED_COMMANDS",
]

_mod = _dialect.mavlink()

COMMAND_MESSAGES = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_LONG"})
VEHICLE_ACCEPTS = frozenset(
    {"SET_ATTITUDE_TARGET", "COMMAND_LONG", "HEARTBEAT", "PARAM_REQUEST_READ"}
)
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
        "SYS_STATUS",
        "BATTERY_STATUS",
        "ESTIMATOR_STATUS",
        "EKF_STATUS_REPORT",
        "GPS_GLOBAL_ORIGIN",
    }
)
MOCAP_ACCEPTS = frozenset({"ATT_POS_MOCAP", "PENDULUM_MARKER"})
#: The vehicle's state, which carries no sender of its own once decoded: an end locked
#: to one component (:meth:`LinkEnd.lock_component`) takes these only from it. The
#: rest (HEARTBEAT, COMMAND_ACK, STATUSTEXT, EVENT) is delivered with its sender.
STATE_MESSAGES = frozenset(
    {"ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE", "PARAM_VALUE"}
    | {"SYS_STATUS", "BATTERY_STATUS", "GPS_GLOBAL_ORIGIN", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS"}
)
#: Messages of ArduPilot's dialect that flypend's lacks, decoded by hand (as EVENT).
_BY_HAND = {"EVENT": _events.EVENT_MSGID, "EKF_STATUS_REPORT": _status.EKF_STATUS_REPORT_MSGID}
SUPPORTED_COMMANDS = frozenset(
    {
        MAV_CMD_COMPONENT_ARM_DISARM,
        MAV_CMD_DO_SET_MODE,
        MAV_CMD_NAV_LAND,
        MAV_CMD_DO_FLIGHTTERMINATION,
    }
)

_ID = {
    n: _BY_HAND[n] if n in _BY_HAND else getattr(_mod, "MAVLINK_MSG_ID_" + n)
    for n in GROUND_ACCEPTS | VEHICLE_ACCEPTS
}  # EVENT is not in pymavlink 2.4.50 (link/events.py), EKF_STATUS_REPORT not in common.xml
_COMMAND_IDS = frozenset(_ID[n] for n in COMMAND_MESSAGES)
HOT_BY_ID = _wire.HOT_BY_ID
_SAT = HOT_BY_ID[_ID["SET_ATTITUDE_TARGET"]]
_MOCAP = HOT_BY_ID[_ID["ATT_POS_MOCAP"]]
_MARK = HOT_BY_ID[_ID["PENDULUM_MARKER"]]
_ATT = HOT_BY_ID[_ID["ATTITUDE"]]
_LPOS = HOT_BY_ID[_ID["LOCAL_POSITION_NED"]]
_pack_frame = _wire.pack_frame
_crc16 = _wire.crc16
_isfinite = math.isfinite
_MAVError = _mod.MAVError
_BadData = _mod.MAVLink_bad_data
_Unknown = _mod.MAVLink_unknown
_SIG_PREFIX = "Invalid signature"
# ATT_POS_MOCAP up to the covariance, and the covariance (NaN = unknown, 0, ...) packed once
_MOCAP_HEAD = struct.Struct("<Q7f")
_NAN_COV_BYTES = struct.pack("<21f", math.nan, *(0.0,) * 20)
if _MOCAP_HEAD.size + len(_NAN_COV_BYTES) != _MOCAP.size:  # pragma: no cover
    raise ImportError("unexpected ATT_POS_MOCAP layout")
# the lockstep barrier, TIMESYNC(tc1, ts1), framed directly (pymavlink's bytes)
_TIMESYNC = _mod.MAVLink_timesync_message
if list(_TIMESYNC.ordered_fieldnames) != ["tc1", "ts1"]:  # pragma: no cover
    raise ImportError(f"unexpected TIMESYNC layout: {_TIMESYNC.ordered_fieldnames}")
_TS = _TIMESYNC.unpacker
_TS_EXTRA = bytes((_TIMESYNC.crc_extra,))
_TS_PAD = bytes(_TS.size)
# total frame length over payload length, unsigned and signed (framing.frame_length)
_OVERHEAD = (MIN_FRAME_V2, MIN_FRAME_V2 + SIGNATURE_LEN)
_rates_flu_to_frd = _f.rates_flu_to_frd
_enu_to_ned = _f.enu_to_ned
_quat_o_flu_to_ned_frd = _f.quat_o_flu_to_ned_frd
#: The message each high-rate id decodes to (link/validate.py's ``hot_*``), for the C path.
_HOT_CLASSES = {
    "SET_ATTITUDE_TARGET": AttitudeTargetCmd,
    "ATT_POS_MOCAP": MocapPose,
    "PENDULUM_MARKER": MarkerSample,
    "ATTITUDE": Attitude,
    "LOCAL_POSITION_NED": LocalPosition,
}


@functools.cache
def _unheard_of(handled: frozenset[int]) -> dict[int, bytes]:
    return {i: bytes((c.crc_extra,)) for i, c in _mod.mavlink_map.items() if i not in handled}


def _unheard(handlers: dict) -> dict[int, bytes]:
    """The dialect's message ids without a handler, each with its CRC-extra byte."""
    return _unheard_of(frozenset(handlers))


_HOT_ORDER = tuple(HOT_BY_ID.values())  # the C kernel's order (_wire.HOT's)
#: One motion capture from :meth:`LinkEnd.feed_capture`: ``(time_usec, position_o,
#: quat_o_flu, marker_o, quality)``.
Capture = tuple[
    int,
    tuple[float, float, float],
    tuple[float, float, float, float],
    tuple[float, float, float],
    int,
]
#: True if link ends use the C kernel (``flypend.link._cwire``) by default: it is built
#: in this install and the environment variable ``FLYPEND_NO_C_KERNELS`` is unset or empty.
COMPILED: bool = _cwire is not None and not os.environ.get("FLYPEND_NO_C_KERNELS")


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


def _check_ids(system_id: int, component_id: int) -> None:
    if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
        raise ValueError(f"bad MAVLink ids system={system_id} component={component_id}")


class LinkEnd(Validators):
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
    compiled : bool or None
        Feed datagrams and pack the high-rate frames with the C kernel
        (``flypend.link._cwire``; the same bytes, messages and counters as the Python
        path, which it hands everything else). None: :data:`COMPILED`. True without
        it raises ValueError.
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
        compiled: bool | None = None,
    ) -> None:
        _check_ids(system_id, component_id)
        if compiled and _cwire is None:
            raise ValueError("the compiled link kernel is not built in this install")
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
        cls_v = Validators
        # plain functions, called with self: bound methods here would make each end a
        # reference cycle that only the cyclic GC frees
        self._handlers = {
            _ID[n]: Validators.on_hot if _ID[n] in HOT_BY_ID else getattr(cls_v, "on_" + n.lower())
            for n in accept
            if n not in _BY_HAND
        }
        self._fast = {
            _ID[n]: (HOT_BY_ID[_ID[n]], HOT_VALIDATORS[_ID[n]])
            for n in accept
            if _ID[n] in HOT_BY_ID
        }
        # the C kernel's view of _fast: one bit per high-rate message, _HOT_ORDER's
        self._hot_mask = sum(1 << i for i, h in enumerate(_HOT_ORDER) if h.id in self._fast)
        self.compiled = COMPILED if compiled is None else bool(compiled)
        self._cfeed = _cwire.feed if self.compiled else None
        self._mav, self._direct = self._new_mavs()
        self._signs = signing is not None
        # dialect messages this end has no handler for, with their CRC-extra byte: a
        # valid, unsigned one is ignored without pymavlink's decode (a signing end
        # decodes them all)
        self._unheard = {} if self._signs else _unheard(self._handlers)
        self._state_component = 0  # 0: the state from any component of the peer
        self._state_ids = frozenset(_ID[n] for n in accept & STATE_MESSAGES)

    def lock_component(self, component_id: int) -> None:
        """Take the peer's state (:data:`STATE_MESSAGES`) only from ``component_id``
        from now on, and address commands and parameter requests to it; 0 takes it
        from any component again (commands keep their target).

        Frames of those messages from another component of the peer system are
        rejected (``foreign_component``): a camera, a gimbal or a stranger that copies
        the vehicle's system id is not the autopilot. :meth:`reset` keeps the lock.
        """
        if not 0 <= component_id <= 255:
            raise ValueError(f"component id must be 0..255, got {component_id}")
        self._state_component = component_id
        if component_id:
            self.peer_component = component_id

    @property
    def locked_component(self) -> int | None:
        """The component :meth:`lock_component` named, None before."""
        return self._state_component or None

    def _new_mavs(self) -> tuple[SafeMAVLink, SafeMAVLink]:
        """The link's pymavlink instance, and the one that signs frames sent past the
        emulated link on their own link id (:func:`flypend.link.signing.direct_link_id`);
        one verifier checks what both receive."""
        s = self.signing
        ok = frozenset()
        verifier = None
        if s is not None:
            verifier = SignatureVerifier(s)
            ok = frozenset(getattr(_mod, "MAVLINK_MSG_ID_" + n) for n in s.allow_unsigned)
            ok -= _COMMAND_IDS
        mav = signed_mavlink(s, self.system_id, self.component_id, verifier, ok)
        direct = None if s is None else replace(s, link_id=direct_link_id(s.link_id))
        return mav, signed_mavlink(direct, self.system_id, self.component_id, verifier, ok)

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
        compiled: bool | None = None,
    ) -> LinkEnd:
        """The vehicle's radio end: accepts commands and heartbeats from the ground."""
        return cls(
            system_id=system_id, component_id=component_id, peer_system=ground_system,
            peer_component=ground_component, accept=VEHICLE_ACCEPTS, thrust_scale=thrust_scale,
            signing=signing, framing=framing, compiled=compiled,
        )  # fmt: skip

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
        compiled: bool | None = None,
    ) -> LinkEnd:
        """The ground station's radio end: sends commands, accepts telemetry and acks."""
        return cls(
            system_id=system_id, component_id=component_id, peer_system=vehicle_system,
            peer_component=vehicle_component, accept=GROUND_ACCEPTS - MOCAP_ACCEPTS,
            thrust_scale=thrust_scale, signing=signing, framing=framing, compiled=compiled,
        )  # fmt: skip

    @classmethod
    def mocap(
        cls,
        *,
        system_id: int,
        component_id: int,
        peer_system: int,
        signing: SigningConfig | None = None,
        framing: Literal["datagram", "stream"] = "datagram",
        compiled: bool | None = None,
    ) -> LinkEnd:
        """A motion-capture end: the sender (mocap system) or the ground's receiver."""
        return cls(
            system_id=system_id, component_id=component_id, peer_system=peer_system,
            peer_component=0, accept=MOCAP_ACCEPTS, thrust_scale=None,
            signing=signing, framing=framing, compiled=compiled,
        )  # fmt: skip

    # --- housekeeping ----------------------------------------------------------------

    def reset(self) -> None:
        """Forget parser state, sequence numbers, signing streams and statistics."""
        self.stats = LinkStats()
        self._mav, self._direct = self._new_mavs()

    def update_signing_clock(self, unix_time_s: float) -> None:
        """Raise the outgoing signing time stamp to the wall clock (real links only)."""
        if self.signing is None:
            raise ValueError("this link end has no signing configured")
        ts = timestamp_from_unix(unix_time_s)
        for mav in (self._mav, self._direct):
            if ts > mav.signing.timestamp:
                mav.signing.timestamp = ts

    @property
    def mavlink(self) -> _mod.MAVLink:
        """The underlying pymavlink instance (for inspection; don't share it)."""
        return self._mav

    # --- packing -----------------------------------------------------------------------

    def _finish(self, msg, mav: SafeMAVLink | None = None) -> bytes:
        """A message through pymavlink: on the link, counted, or past it (``mav``)."""
        counted = mav is None
        if counted:
            mav = self._mav
        try:
            buf = msg.pack(mav)
        except struct.error as e:
            raise ValueError(f"{msg.msgname}: field out of range: {e}") from None
        mav.seq = (mav.seq + 1) & 0xFF
        if counted:
            self.stats.sent += 1
        return bytes(buf)

    def _frame(self, h: _wire.Layout, payload: bytes) -> bytes:
        """``payload`` framed by this end's link instance (:func:`_wire.pack_frame`, in C
        when :attr:`compiled` and not signing: the same bytes)."""
        if self.compiled:
            b = _cwire.frame(self._mav, h.id, h.crc_extra, payload)
            if b is not None:
                return b
        return _pack_frame(self._mav, h.id, h.extra, payload)

    def _hot(self, h: _wire.Layout, *wire: object) -> bytes:
        try:
            payload = h.pack(*wire)
        except struct.error as e:
            raise ValueError(f"{h.name}: field out of range: {e}") from None
        self.stats.sent += 1
        return self._frame(h, payload)

    def pack_command(
        self, time_boot_ms: int, omega_flu: tuple[float, float, float], a_mps2: float
    ) -> bytes:
        """SET_ATTITUDE_TARGET frame for body rates (FLU) and thrust [m/s^2].

        Parameters
        ----------
        time_boot_ms : int
            Sender's time stamp [ms], 0..2^32-1.
        omega_flu : tuple of 3 float
            Body rates about body FLU x, y, z [rad/s]; must be finite. Sent as FRD.
        a_mps2 : float
            Mass-normalised collective thrust [m/s^2]; must be finite. Sent as
            ``clip(a_mps2 / full_scale, 0, 1)`` (clips are counted).

        Raises
        ------
        ValueError
            Non-finite input, missing thrust scale, or a field out of range.
        """
        inv = self._inv_full
        if self.compiled:  # exact floats, a thrust in [0, 1], an unsigned end: in C
            b = _cwire.pack_command(
                self._mav, time_boot_ms, omega_flu, a_mps2, inv, self.peer_system,
                self.peer_component,
            )  # fmt: skip
            if b is not None:
                self.stats.sent += 1
                return b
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
        try:  # q = identity: attitude ignored; the rates FLU -> FRD (rates_flu_to_frd)
            payload = _SAT.pack(
                time_boot_ms, 1.0, 0.0, 0.0, 0.0, wx, -wy, -wz, th,
                self.peer_system, self.peer_component, ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            )  # fmt: skip
        except struct.error as e:
            raise ValueError(f"SET_ATTITUDE_TARGET: field out of range: {e}") from None
        self.stats.sent += 1
        if self.compiled:  # (_frame, spelled out: the command's hot path)
            b = _cwire.frame(self._mav, _SAT.id, _SAT.crc_extra, payload)
            if b is not None:
                return b
        return _pack_frame(self._mav, _SAT.id, _SAT.extra, payload)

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

        The covariance is sent as unknown (``covariance[0] = NaN``, the rest 0).
        Non-finite values are sent as given (a tracking loss); a receiving LinkEnd
        rejects them, and quaternions off the unit sphere, as ``bad_value``.
        """
        if self.compiled:  # floats in tuples, an unsigned end: the same bytes in C
            b = _cwire.pack_mocap(self._mav, time_usec, position_o, quat_o_flu)
            if b is not None:
                self.stats.sent += 1
                return b
        w, x, y, z = _quat_o_flu_to_ned_frd(quat_o_flu)
        n, e, d = _enu_to_ned(position_o)
        try:  # the covariance is fixed: its bytes are too
            head = _MOCAP_HEAD.pack(time_usec, w, x, y, z, n, e, d)
        except struct.error as e:
            raise ValueError(f"ATT_POS_MOCAP: field out of range: {e}") from None
        self.stats.sent += 1
        return _pack_frame(self._mav, _MOCAP.id, _MOCAP.extra, head + _NAN_COV_BYTES)

    def pack_marker(
        self, time_usec: int, marker_o: tuple[float, float, float], quality: int = 255
    ) -> bytes:
        """PENDULUM_MARKER frame for the marker position in O (ENU) [m], sent as NED;
        quality 0 = lost."""
        if self.compiled:
            b = _cwire.pack_marker(self._mav, time_usec, marker_o, quality)
            if b is not None:
                self.stats.sent += 1
                return b
        x, y, z = _enu_to_ned(marker_o)
        try:
            payload = _MARK.pack(time_usec, x, y, z, quality)
        except struct.error as e:
            raise ValueError(f"PENDULUM_MARKER: field out of range: {e}") from None
        self.stats.sent += 1
        return _pack_frame(self._mav, _MARK.id, _MARK.extra, payload)

    def pack_capture(
        self,
        time_usec: int,
        outputs: object,
        ip: int,
        iq: int,
        im: int,
        noise: object,
        row: int,
        quality: int,
    ) -> bytes | None:
        """One motion capture's datagram in one C call, or None: the caller then
        samples and packs it itself (:meth:`flypend.harness.nodes.sensors.MocapSampler
        .capture`, the Python twin).

        The C kernel measures the float64 buffer ``outputs`` (the plant's output
        array) as ``MocapSampler.sample`` does
        with row ``row`` of the float64 noise block ``noise`` (rows of 10: the position at
        ``ip`` plus its first 3, the quaternion at ``iq`` times the error quaternion of
        the next 4, the marker at ``im`` plus the last 3;
        [m] in O, body FLU -> O) and packs :meth:`pack_mocap`'s then
        :meth:`pack_marker`'s frame (``quality``): the same bytes and counters. None
        without the kernel, for a signing end, and for whatever its Python twin must
        handle (a value out of a field's range)."""
        if self.compiled:
            b = _cwire.pack_capture(self._mav, time_usec, outputs, ip, iq, im, noise, row, quality)
            if b is not None:
                self.stats.sent += 2
                return b
        return None

    @property
    def capture_kernel(self):  # noqa: ANN201
        """The C call that samples and packs one motion capture with this end,
        ``capture(end, sampler, t, outputs, quality) -> bytes or None``, ``t`` [s] a
        float: what ``sampler.capture(outputs, end, round(t * 1e6), quality)``
        (:class:`~flypend.harness.nodes.sensors.MocapSampler`) returns through
        :meth:`pack_capture`, its counters kept alike, or None with nothing done (the
        caller then calls that capture, the Python twin). None without the kernel and
        for a signing end."""
        return _cwire.capture if self.compiled and not self._signs else None

    def pack_message(self, msg) -> bytes:
        """Any message of the dialect (a pymavlink message object, built in link/ only),
        framed, numbered and signed by this end, and counted in :attr:`stats`."""
        return self._finish(msg)

    def pack_heartbeat(
        self,
        mav_type: int,
        autopilot: int,
        base_mode: int,
        custom_mode: int,
        system_status: int,
        *,
        direct: bool = False,
    ) -> bytes:
        """HEARTBEAT frame (MAV_TYPE, MAV_AUTOPILOT, MAV_MODE_FLAG, custom mode, MAV_STATE).

        ``direct``: the frame goes past the emulated link (lockstep discovery), signed
        on the direct link id like :meth:`pack_barrier`, and is not counted.
        """
        msg = _mod.MAVLink_heartbeat_message(
            mav_type, autopilot, base_mode, custom_mode, system_status, 3
        )
        return self._finish(msg, self._direct if direct else None)

    def pack_barrier(self, t_s: float) -> bytes:
        """A lockstep barrier: TIMESYNC(tc1 = 0, ts1 = ``t_s`` in ns), "my clock is at
        ``t_s`` [s] and you have everything up to it".

        Sent past the emulated link, so not counted in :attr:`stats`, and signed on
        the direct link id (:func:`flypend.link.signing.direct_link_id`): its time
        stamps never interleave with those of frames still in the emulated link.
        """
        try:
            payload = _TS.pack(0, int(round(t_s * 1e9)))
        except struct.error as e:
            raise ValueError(f"TIMESYNC: field out of range: {e}") from None
        mav = self._direct
        if self.compiled:
            b = _cwire.frame(mav, _TIMESYNC.id, _TIMESYNC.crc_extra, payload)
            if b is not None:
                return b
        return _pack_frame(mav, _TIMESYNC.id, _TS_EXTRA, payload)

    def read_barrier(self, frame: bytes, system_id: int | None = None) -> float | None:
        """The time [s] of a lockstep barrier frame (:meth:`pack_barrier`), or None.

        None for anything else: another message, a TIMESYNC request of an autopilot
        (``tc1 != 0``), a bad CRC, a frame not from ``system_id`` (default: the peer),
        or, with signing, one not validly signed with a fresh time stamp. Not counted
        in :attr:`stats`; never raises on input bytes.
        """
        want = self.peer_system if system_id is None else system_id
        if frame_msgid(frame) != MSGID_TIMESYNC or frame[0] != STX_V2:
            return None
        if want and frame[5] != want:  # before the signature: no replay state for it
            return None
        n = frame[1]
        if not self._signs and frame[2] == 0 and len(frame) == n + 12 and n <= _TS.size:
            # unsigned, whole and not longer than TIMESYNC: what pymavlink's decode
            # checks here is the CRC (the payload was cut of its trailing zeros)
            if not _wire.crc_ok(frame, n, _TS_EXTRA):
                return None
            tc1, ts1 = _TS.unpack(frame[10 : 10 + n] + _TS_PAD[n:])
            return ts1 * 1e-9 if tc1 == 0 else None
        try:
            m = self._direct.decode(bytearray(frame))
        except Exception:
            self._direct.sig_failure = ""
            return None
        return m.ts1 * 1e-9 if m.tc1 == 0 else None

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

    def pack_setup_signing(
        self,
        secret_key: bytes,
        initial_timestamp: int,
        target_system: int | None = None,
        target_component: int | None = None,
    ) -> bytes:
        """SETUP_SIGNING (256): install ``secret_key`` (32 bytes) on the target (default
        the peer), its signing clock starting at ``initial_timestamp`` (10 us since
        2015-01-01). The key travels in the clear: send it only over a trusted link."""
        if len(secret_key) != 32:
            raise ValueError(f"a signing key is 32 bytes, got {len(secret_key)}")
        ts = self.peer_system if target_system is None else target_system
        tc = self.peer_component if target_component is None else target_component
        return self._finish(
            _mod.MAVLink_setup_signing_message(ts, tc, bytes(secret_key), int(initial_timestamp))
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

    def pack_param_value(self, name: str, value: float, count: int, index: int) -> bytes:
        """PARAM_VALUE of parameter ``name`` (a 32-bit float, MAV_PARAM_TYPE_REAL32),
        ``index`` of ``count``."""
        raw = name.encode("ascii")
        if not 0 < len(raw) <= 16:
            raise ValueError(f"parameter name must be 1..16 ASCII characters, got {name!r}")
        return self._finish(_mod.MAVLink_param_value_message(raw, float(value), 9, count, index))

    def pack_attitude(
        self,
        time_boot_ms: int,
        quat_o_flu: tuple[float, float, float, float],
        omega_flu: tuple[float, float, float],
    ) -> bytes:
        """ATTITUDE telemetry: attitude body FLU -> O and body rates FLU [rad/s], sent as
        ZYX Euler angles of body FRD -> NED [rad] and FRD rates."""
        roll, pitch, yaw = _f.quat_to_euler_zyx(_quat_o_flu_to_ned_frd(quat_o_flu))
        return self._hot(_ATT, time_boot_ms, roll, pitch, yaw, *_rates_flu_to_frd(omega_flu))

    def pack_local_position(
        self,
        time_boot_ms: int,
        position_o: tuple[float, float, float],
        velocity_o: tuple[float, float, float],
    ) -> bytes:
        """LOCAL_POSITION_NED telemetry from position [m] and velocity [m/s] in O (ENU)."""
        return self._hot(_LPOS, time_boot_ms, *_enu_to_ned(position_o), *_enu_to_ned(velocity_o))

    # --- receiving ---------------------------------------------------------------------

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
        self._nbad = 0
        # whole MAVLink 2 frames, as the radio and UDP deliver them
        if self._datagram and mav.buf_index == len(mav.buf):
            cfeed = self._cfeed
            if cfeed is not None:  # the same in C; None: not whole frames
                out = cfeed(self, data, t_arrival)
                if out is not None:
                    return out
            out = []
            n = len(data)
            if n >= MIN_FRAME_V2 and data[0] == 0xFD and data[1] + _OVERHEAD[data[2] & 1] == n:
                self._feed_frame(data, t_arrival, out)  # the usual case: one frame
                return out
            bounds = frame_bounds(data)
            if bounds is not None:
                before = self.stats.corrupted
                for start, end in bounds:
                    self._feed_frame(data[start:end], t_arrival, out)
                if self.stats.corrupted > before + 1:
                    self.stats.corrupted = before + 1  # one per corrupted datagram
                return out
        else:
            out = []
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

    def feed_capture(self, data: bytes, t_arrival: float) -> Capture | list[Decoded]:
        """:meth:`feed`, with one motion capture handed back as plain values.

        Where the datagram delivered exactly an ATT_POS_MOCAP and then a
        PENDULUM_MARKER of the same ``time_usec`` (one capture, as a mocap system
        sends it), returns ``(time_usec, position_o, quat_o_flu, marker_o, quality)``
        (the two messages' fields: [us], O [m], body FLU -> O, O [m], 0..255) instead
        of the two messages; else :meth:`feed`'s list. The counters, refusals and
        signing state are :meth:`feed`'s in every case (in C where :attr:`compiled`:
        ``_cwire.feed_capture``, the same result).
        """
        if self._cfeed is not None:  # (feed's _nbad is not read on this path)
            out = _cwire.feed_capture(self, data, t_arrival)  # None: the Python path
            if out is not None:
                return out
        return _capture(self.feed(data, t_arrival))

    def feed_kernel(self):  # noqa: ANN201
        """The C call of :meth:`feed`, for a caller that binds it once:
        ``feed_end(end, data, t_arrival)`` gives what ``end.feed(data, t_arrival)``
        gives, or None with nothing done where that takes its Python path (then call
        :meth:`feed`, the Python twin). None without the kernel, and for a class that
        overrides :meth:`feed`."""
        plain = type(self).feed is LinkEnd.feed
        return _cwire.feed_end if _cwire is not None and plain else None

    def feed_capture_kernel(self):  # noqa: ANN201
        """The C call of :meth:`feed_capture`, for a caller that binds it once:
        ``feed_capture(end, data, t_arrival)`` gives what ``end.feed_capture(data,
        t_arrival)`` gives, or None with nothing done where that takes its Python path
        (then call :meth:`feed_capture`, the Python twin). None without the kernel, and
        for a class that overrides :meth:`feed` or :meth:`feed_capture`."""
        cls = type(self)
        plain = cls.feed is LinkEnd.feed and cls.feed_capture is LinkEnd.feed_capture
        return _cwire.feed_capture if _cwire is not None and plain else None

    def _feed_frame(self, data: bytes, t_arrival: float, out: list) -> None:
        """Parse one whole MAVLink 2 frame (``data`` holds exactly that frame)."""
        flags = data[2]
        if flags & 0xFE:
            self.stats.corrupted += 1
            return
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        fast = self._fast.get(msg_id)
        if fast is None:
            extra = self._unheard.get(msg_id)
            if extra is None or flags:
                self._feed_pymavlink(data, t_arrival, out)
                return
            # what pymavlink's decode and _dispatch make of it: a bad CRC, or "unexpected"
            mlen = data[1]
            crc = _crc16(data[1 : 10 + mlen], extra)
            if data[10 + mlen] != (crc & 0xFF) or data[11 + mlen] != (crc >> 8):
                self.stats.corrupted += 1
            else:
                self._ignore("unexpected")
            return
        # a high-rate message: the checks of pymavlink's decode and _dispatch, in order
        try:  # never raise on input bytes
            h, fn = fast
            mlen = data[1]
            crc = _crc16(data[1 : 10 + mlen], h.extra)
            if data[10 + mlen] != (crc & 0xFF) or data[11 + mlen] != (crc >> 8):
                self.stats.corrupted += 1
                return
            signed = False
            if self._signs:
                signed = self._signature(data, h.id)
                if signed is None:
                    return
            if self.peer_system and data[5] != self.peer_system:
                self._reject("foreign_system")
                return
            comp = self._state_component
            if comp and data[6] != comp and h.id in self._state_ids:
                self._reject("foreign_component")
                return
            if not signed and self._signs and h.id in _COMMAND_IDS:
                self._reject("unsigned_command")
                return
            payload = bytes(data[10 : 10 + mlen])  # (a memoryview has no +)
            size = h.size
            if mlen < size:
                payload += bytes(size - mlen)
            elif mlen > size:
                payload = payload[:size]
            v = h.unpack(payload)
            r = fn(self, v, t_arrival, signed)
        except Exception:
            self.stats.corrupted += 1
            return
        if r is not None:
            st = self.stats
            st.delivered += 1
            age = t_arrival - v[0] * h.stamp_unit  # the first field is the time stamp
            st.stamp_age_sum_s += age
            st.stamp_age_count += 1
            if age > st.stamp_age_max_s:
                st.stamp_age_max_s = age
            out.append(r)

    def _signature(self, data: bytes, msg_id: int) -> bool | None:
        """A high-rate frame on a signing end: True if validly signed, False if unsigned
        but whitelisted (``allow_unsigned``), None if refused (counted). Both paths,
        Python and C, ask here."""
        mav = self._mav
        signed = False
        if data[2] & 1:
            signed = mav.check_signature(data, data[5], data[6])
        if not signed:
            cb = mav.signing.allow_unsigned_callback
            if cb is None or not cb(mav, msg_id):
                why = (mav.sig_failure or "bad_signature") if data[2] & 1 else "unsigned"
                self._reject(why)
                mav.sig_failure = ""
                return None
            mav.sig_failure = ""
        return signed

    def _feed_pymavlink(self, data: bytes, t_arrival: float, out: list) -> None:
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
            mid = b[7] | (b[8] << 8) | (b[9] << 16) if len(b) > 9 and b[0] == 0xFD else -1
            if mid == _events.EVENT_MSGID and "EVENT" in self.accept:
                self._on_event_frame(m._msgbuf, out)
            elif mid == _status.EKF_STATUS_REPORT_MSGID and "EKF_STATUS_REPORT" in self.accept:
                self._on_ekf_status_frame(m._msgbuf, out)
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
        comp = self._state_component
        if comp and hdr.srcComponent != comp and msg_id in self._state_ids:
            self._reject("foreign_component")
            return
        if msg_id in _COMMAND_IDS and self.signing is not None and not m._signed:
            self._reject("unsigned_command")  # e.g. through an allow_unsigned whitelist
            return
        r = handler(self, m, t_arrival)
        if r is not None:
            self.stats.delivered += 1
            out.append(r)

    def _signature_ok(self, buf) -> bool:
        """A hand-decoded frame's signature, with a key (counted as pymavlink's are)."""
        if self.signing is None:
            return True
        if buf[2] & 1 and self._mav.check_signature(buf, buf[5], buf[6]):
            return True
        self._reject((self._mav.sig_failure or "bad_signature") if buf[2] & 1 else "unsigned")
        self._mav.sig_failure = ""
        return False

    def _on_ekf_status_frame(self, buf, out: list) -> None:
        """EKF_STATUS_REPORT (193), not in flypend's dialect: CRC, signature, peer and
        component checked here."""
        st = _status.decode_ekf_status_frame(buf)
        if st is None:
            self._nbad += 1
            return
        if not self._signature_ok(buf):
            return
        if self.peer_system and st.source_system != self.peer_system:
            self._reject("foreign_system")
            return
        if self._state_component and st.source_component != self._state_component:
            self._reject("foreign_component")
            return
        self.stats.delivered += 1
        out.append(st)

    def _on_event_frame(self, buf, out: list) -> None:
        """EVENT (410), unknown to pymavlink: CRC, signature and peer checked here."""
        r = _events.decode_event_frame(buf)
        if r is None:
            self._nbad += 1
            return
        ev, dest = r
        if not self._signature_ok(buf):
            return
        if self.peer_system and ev.source_system != self.peer_system:
            self._reject("foreign_system")
            return
        if dest and dest != self.system_id:
            self._reject("not_for_us")
            return
        self.stats.delivered += 1
        out.append(ev)


def _capture(out: list[Decoded]) -> Capture | list[Decoded]:
    """:meth:`LinkEnd.feed_capture` of :meth:`LinkEnd.feed`'s list ``out`` (the Python
    twin of ``_cwire.feed_capture``'s last step)."""
    if len(out) == 2:
        pose, mark = out
        if (
            type(pose) is MocapPose
            and type(mark) is MarkerSample
            and pose.time_usec == mark.time_usec
        ):
            return (pose.time_usec, pose.position_o, pose.quat_o_flu, mark.marker_o, mark.quality)
    return out


if _cwire is not None:
    _cwire.configure(
        tuple(
            (h.id, h.crc_extra, h.format, h.stamp_unit, _HOT_CLASSES[h.name]) for h in _HOT_ORDER
        ),
        QUAT_NORM_TOL,
        ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        sum(1 << i for i, h in enumerate(_HOT_ORDER) if h.id in _COMMAND_IDS),
        LinkStats,
        (LinkEnd, SafeMAVLink, ClockedSigning, _mod.MAVLinkSigning),
    )
