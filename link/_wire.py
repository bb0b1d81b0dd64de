"""Fast MAVLink 2 framing for the hot messages, built on pymavlink's generated classes.

pymavlink spends most of its ~4 us pack and ~7 us decode in generic Python (header
objects, per-field loops). For the five high-rate messages of this link the
frame layout is fixed, so this module frames and unframes them directly with the
generated class's own ``struct`` layout (``cls.unpacker``), ``crc_extra`` and id,
the same CRC function pymavlink uses, and pymavlink's signing state. The bytes are
identical to pymavlink's (tests/link/test_link_wire.py checks that, byte for byte, and
that decoding agrees with pymavlink's decoder on valid and corrupted frames).
Everything else goes through pymavlink unchanged.
"""

from __future__ import annotations

import hashlib
import struct

from . import dialect as _dialect
from .framing import STAMPS

__all__ = ["HOT", "HOT_BY_ID", "Layout", "pack_frame", "crc16", "crc_ok"]

_mod = _dialect.mavlink()
_HDR = struct.Struct("<BBBBBBBHB")
_SIG = struct.Struct("<BIH")  # link_id, timestamp low 32 bits, high 16 bits
_U16 = struct.Struct("<H").pack
_sha256 = hashlib.sha256

if _mod.mcrf4xx is not None:
    _crc = _mod.mcrf4xx

    def _crc16(buf: bytes, extra: bytes) -> int:
        return _crc(extra, _crc(buf, 0xFFFF))

else:  # pragma: no cover - pymavlink without fastcrc

    def _crc16(buf: bytes, extra: bytes) -> int:
        x = _mod.x25crc(buf)
        x.accumulate(extra)
        return x.crc


crc16 = _crc16  # the MAVLink CRC of ``buf`` followed by ``extra`` (crc_extra)

HOT = {
    name: getattr(_mod, f"MAVLink_{name.lower()}_message")
    for name in (
        "SET_ATTITUDE_TARGET",
        "ATT_POS_MOCAP",
        "PENDULUM_MARKER",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
    )
}
_EXPECTED_ORDER = {
    "SET_ATTITUDE_TARGET": [
        "time_boot_ms",
        "q",
        "body_roll_rate",
        "body_pitch_rate",
        "body_yaw_rate",
        "thrust",
        "target_system",
        "target_component",
        "type_mask",
    ],
    "ATT_POS_MOCAP": ["time_usec", "q", "x", "y", "z", "covariance"],
    "PENDULUM_MARKER": ["time_usec", "x", "y", "z", "quality"],
    "ATTITUDE": ["time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"],
    "LOCAL_POSITION_NED": ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"],
}
for _n, _cls in HOT.items():  # the hand-written wire orders in codec.py rely on these
    if list(_cls.ordered_fieldnames) != _EXPECTED_ORDER[_n]:
        raise ImportError(f"unexpected wire order of {_n}: {_cls.ordered_fieldnames}")


class Layout:
    """Wire layout of one high-rate message: id, CRC extra and payload struct.

    Attributes
    ----------
    name : str
        MAVLink message name.
    id : int
        Message id.
    extra : bytes
        The one CRC-extra byte (``crc_extra`` as an int).
    format : str
        The payload's ``struct`` format.
    pack, unpack : callable
        The generated class's payload ``struct`` (flat values in wire order).
    size : int
        Full payload length [bytes] (before trailing-zero truncation).
    stamp_unit : float
        Unit [s] of the first field, the sender's time stamp.
    """

    __slots__ = (
        "name", "id", "extra", "crc_extra", "format", "pack", "unpack", "size", "stamp_unit"
    )  # fmt: skip

    def __init__(self, name: str) -> None:
        cls = HOT[name]
        self.name = name
        self.id = cls.id
        self.crc_extra = cls.crc_extra
        self.extra = bytes((cls.crc_extra,))
        self.format = cls.unpacker.format
        self.pack = cls.unpacker.pack
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        self.stamp_unit = STAMPS[cls.id][1]


#: Layout of each high-rate message, by message id.
HOT_BY_ID = {layout.id: layout for layout in map(Layout, HOT)}


def pack_frame(mav: object, msg_id: int, extra: bytes, payload: bytes) -> bytes:
    """Frame ``payload`` as pymavlink would: MAVLink 2, trailing zeros cut, CRC, signature.

    Advances ``mav.seq`` and, when signing, ``mav.signing.timestamp``.
    """
    p = payload.rstrip(b"\x00") or payload[:1]
    signing = mav.signing
    sign = signing.sign_outgoing
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    body = (
        _HDR.pack(
            253,
            len(p),
            1 if sign else 0,
            0,
            seq,
            mav.srcSystem,
            mav.srcComponent,
            msg_id & 0xFFFF,
            msg_id >> 16,
        )
        + p
    )
    buf = body + _U16(_crc16(body[1:], extra))
    if sign:
        ts = signing.timestamp
        buf += _SIG.pack(signing.link_id, ts & 0xFFFFFFFF, (ts >> 32) & 0xFFFF)
        buf += _sha256(signing.secret_key + buf).digest()[:6]
        signing.timestamp = ts + 1
    return buf


def crc_ok(data: bytes, mlen: int, extra: bytes) -> bool:
    """True if the frame's CRC (over header and payload, with crc_extra) is right."""
    crc = _crc16(data[1 : 10 + mlen], extra)
    return data[10 + mlen] == (crc & 0xFF) and data[11 + mlen] == (crc >> 8)
