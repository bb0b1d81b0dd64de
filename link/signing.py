"""MAVLink 2 message signing: keys, configuration and time stamps.

Key files
---------
:func:`load_key` reads a 32-byte secret key from a file in one of three forms:

- exactly 32 bytes: the raw key;
- 64 hexadecimal characters (surrounding whitespace ignored);
- base64 of the 32 bytes (44 characters with padding, whitespace ignored).

Anything else is a ValueError. MAVProxy and QGroundControl derive keys from a
passphrase as SHA-256 of its UTF-8 bytes; :func:`key_from_passphrase` does the
same, so a key set up with ``signing setup <passphrase>`` interoperates.

Time stamps
-----------
MAVLink signing time stamps count 10 us since 2015-01-01 00:00:00 UTC (48 bits).
Each signed frame carries one; a receiver accepts a (link_id, system, component)
stream only with strictly increasing time stamps, which is what stops replay.
For co-simulation pass a fixed ``initial_timestamp`` (deterministic bytes); for a
real vehicle use :func:`timestamp_from_unix` of the wall clock.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import os
from dataclasses import dataclass, field

__all__ = [
    "SigningConfig",
    "load_key",
    "key_from_passphrase",
    "timestamp_from_unix",
    "UNSIGNED_ALLOWABLE",
    "SIGNING_EPOCH_UNIX_S",
]

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
_TS_MAX = (1 << 48) - 1

# Messages that may be whitelisted to arrive unsigned (pymavlink's
# allow_unsigned_callback). None of them can command the vehicle. pymavlink lets a
# whitelisted message through even with a *wrong* signature, so commands must
# never be here; SigningConfig enforces that and LinkEnd re-checks every command.
UNSIGNED_ALLOWABLE = frozenset(
    {
        "HEARTBEAT",
        "RADIO_STATUS",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "COMMAND_ACK",
        "ATT_POS_MOCAP",
        "PENDULUM_MARKER",
    }
)


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a 32-byte signing key from ``path`` (raw, hex or base64; see module doc).

    Raises
    ------
    ValueError
        If the file holds none of the three forms.
    """
    raw = open(path, "rb").read()  # noqa: SIM115 - tiny file, read at once
    if len(raw) == 32:
        return raw
    text = b"".join(raw.split())
    if len(text) == 64:
        try:
            return binascii.unhexlify(text)
        except binascii.Error:
            pass
    try:
        key = base64.b64decode(text, validate=True)
    except binascii.Error:
        key = b""
    if len(key) == 32:
        return key
    raise ValueError(
        f"signing key file {os.fspath(path)!r}: expected 32 raw bytes, 64 hex characters "
        f"or base64 of 32 bytes, got {len(raw)} bytes"
    )


def key_from_passphrase(passphrase: str) -> bytes:
    """SHA-256 of the UTF-8 passphrase (the MAVProxy / QGroundControl convention)."""
    if not passphrase:
        raise ValueError("empty signing passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def timestamp_from_unix(unix_time_s: float) -> int:
    """MAVLink signing time stamp [10 us since 2015-01-01 UTC] of a Unix time [s]."""
    ts = int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000)
    if not 0 <= ts <= _TS_MAX:
        raise ValueError(f"unix time {unix_time_s} is outside the signing time stamp range")
    return ts


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing for one link end.

    With a config, the end signs every frame it sends and accepts only frames with
    a valid signature and a fresh time stamp, except the message names in
    ``allow_unsigned`` (a subset of :data:`UNSIGNED_ALLOWABLE`, never a command).

    Attributes
    ----------
    key : bytes
        32-byte secret key (not shown in ``repr``). Source: key file, assumed.
    link_id : int
        Signing link id 0..255 of this end's outgoing frames.
    initial_timestamp : int
        First outgoing time stamp [10 us since 2015-01-01 UTC]; also the
        reference for "new stream not older than 1 minute" on receipt.
    allow_unsigned : frozenset of str
        Message names accepted without a valid signature. Default: none.
    """

    key: bytes = field(repr=False)
    link_id: int
    initial_timestamp: int
    allow_unsigned: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not 0 <= int(self.link_id) <= 255:
            raise ValueError(f"signing link_id must be 0..255, got {self.link_id}")
        if not 0 <= int(self.initial_timestamp) <= _TS_MAX:
            raise ValueError(f"signing initial_timestamp out of range: {self.initial_timestamp}")
        bad = set(self.allow_unsigned) - UNSIGNED_ALLOWABLE
        if bad:
            raise ValueError(
                f"allow_unsigned may not contain {sorted(bad)}: only non-command messages "
                f"{sorted(UNSIGNED_ALLOWABLE)} can be accepted unsigned"
            )
        object.__setattr__(self, "key", bytes(self.key))
        object.__setattr__(self, "allow_unsigned", frozenset(self.allow_unsigned))

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        *,
        link_id: int,
        initial_timestamp: int,
        allow_unsigned: frozenset[str] = frozenset(),
    ) -> SigningConfig:
        """Config with the key from ``path`` (see :func:`load_key`)."""
        return cls(load_key(path), link_id, initial_timestamp, frozenset(allow_unsigned))
