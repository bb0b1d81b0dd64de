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
Each signed frame carries one. :class:`SignatureVerifier` applies the MAVLink
signing rules to what arrives, with a bounded future:

- the HMAC is checked first: a forged frame changes no state;
- a time stamp more than ``max_future_s`` ahead of the local clock is refused
  (``future_timestamp``): one frame stamped a year ahead can lock nobody out;
- each (link_id, system, component) stream must have strictly increasing time
  stamps (``replay``);
- a new stream must start no earlier than the verifier's start-up time stamp and
  no more than ``new_stream_window_s`` behind the local clock (``replay``): a frame
  captured before a restart is refused after it.

The local clock is the config's ``clock`` (Unix seconds, e.g. ``time.time``), or,
without one, the fixed ``initial_timestamp`` (co-simulation: deterministic bytes).
Incoming time stamps never move the local clock.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field

from . import dialect as _dialect

__all__ = [
    "SigningConfig",
    "SignatureVerifier",
    "load_key",
    "key_from_passphrase",
    "timestamp_from_unix",
    "UNSIGNED_ALLOWABLE",
    "SIGNING_EPOCH_UNIX_S",
    "DIRECT_LINK_OFFSET",
    "direct_link_id",
    "ClockedSigning",
    "SafeMAVLink",
    "signed_mavlink",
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
        First outgoing time stamp [10 us since 2015-01-01 UTC]; without a
        ``clock`` also the local clock of the receive rules (module doc).
    allow_unsigned : frozenset of str
        Message names accepted without a valid signature. Default: none.
    clock : callable or None
        Local wall clock [Unix s], e.g. ``time.time``: outgoing time stamps are at
        least its time stamp, and the receive rules measure against it. None: the
        fixed ``initial_timestamp`` (deterministic bytes in co-simulation).
    max_future_s : float
        Largest lead of an incoming time stamp over the local clock [s]. Assumed
        (60 s: the spec's one-minute window for new streams, mirrored forward;
        the spec itself sets no bound).
    new_stream_window_s : float
        Largest lag of a new stream's first time stamp behind the local clock [s].
        Source: MAVLink signing spec and pymavlink (one minute).
    """

    key: bytes = field(repr=False)
    link_id: int
    initial_timestamp: int
    allow_unsigned: frozenset[str] = frozenset()
    clock: Callable[[], float] | None = field(default=None, compare=False)
    max_future_s: float = 60.0
    new_stream_window_s: float = 60.0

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
        for name in ("max_future_s", "new_stream_window_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v < 1e7):
                raise ValueError(f"signing {name} must be in [0, 1e7) s, got {v!r}")
        if self.clock is not None and not callable(self.clock):
            raise TypeError("signing clock must be callable (Unix seconds) or None")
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
        clock: Callable[[], float] | None = None,
    ) -> SigningConfig:
        """Config with the key from ``path`` (see :func:`load_key`)."""
        return cls(
            load_key(path), link_id, initial_timestamp, frozenset(allow_unsigned), clock=clock
        )

    def now(self) -> int:
        """The local clock's time stamp [10 us since 2015-01-01 UTC] (module doc)."""
        c = self.clock
        return timestamp_from_unix(c()) if c is not None else int(self.initial_timestamp)


_sha256 = hashlib.sha256


class SignatureVerifier:
    """The receive rules of MAVLink 2 signing (module doc), state per stream.

    Parameters
    ----------
    config : SigningConfig
        Key, clock and bounds. The start-up time stamp is ``config.now()`` at
        construction (and at :meth:`reset`).

    Attributes
    ----------
    streams : dict
        Last accepted time stamp per ``(link_id, system, component)``.
    start : int
        Start-up time stamp: new streams older than this are replays.
    """

    __slots__ = ("config", "streams", "start", "_future", "_window", "_key")

    def __init__(self, config: SigningConfig) -> None:
        self.config = config
        self._key = config.key
        self._future = int(config.max_future_s * 100_000)
        self._window = int(config.new_stream_window_s * 100_000)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.start = config.now()

    def reset(self) -> None:
        """Forget every stream; start again from the local clock now."""
        self.streams.clear()
        self.start = self.config.now()

    def check(self, frame: bytes | bytearray, now: int | None = None) -> str:
        """Verify one whole signed MAVLink 2 frame; ``""`` if it passes, else the reason.

        Parameters
        ----------
        frame : bytes
            The frame, signature included (the caller checked length and CRC).
        now : int or None
            Local time stamp [10 us since 2015-01-01 UTC]; None: ``config.now()``.

        Returns
        -------
        str
            ``""``, ``"bad_signature"``, ``"future_timestamp"`` or ``"replay"``. Only
            a frame that passes updates its stream.
        """
        if _sha256(self._key + bytes(frame[:-6])).digest()[:6] != frame[-6:]:
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        if now is None:
            now = self.config.now()
        if ts > now + self._future:
            return "future_timestamp"
        stream = (frame[-13], frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replay"
        elif ts < self.start or ts + self._window < now:
            return "replay"
        self.streams[stream] = ts
        return ""


# --- pymavlink's signing state, fixed (used by LinkEnd) ---------------------------------

#: A link end signs what it sends outside its emulated link (lockstep barriers,
#: discovery heartbeats) on link id ``(link_id + DIRECT_LINK_OFFSET) % 256``: a stream
#: of its own, so that frames signed earlier and delayed in the emulated link are not
#: taken for replays of the direct ones (MAVLink 2 keeps replay state per link id).
DIRECT_LINK_OFFSET = 128


def direct_link_id(link_id: int) -> int:
    """The signing link id of the frames an end sends past its emulated link."""
    return (int(link_id) + DIRECT_LINK_OFFSET) % 256


_mod = _dialect.mavlink()


class ClockedSigning(_mod.MAVLinkSigning):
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


class SafeMAVLink(_mod.MAVLink):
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


def signed_mavlink(
    signing: SigningConfig | None,
    system_id: int,
    component_id: int,
    verifier: SignatureVerifier | None = None,
    allow_unsigned_ids: frozenset[int] = frozenset(),
) -> SafeMAVLink:
    """A :class:`SafeMAVLink` (no file, robust parsing) signing with ``signing``.

    ``verifier`` (default: a new one) checks what it decodes; ``allow_unsigned_ids``
    are the message ids it accepts unsigned.
    """
    mav = SafeMAVLink(None, system_id, component_id)
    mav.robust_parsing = True
    if signing is not None:
        if signing.clock is not None:
            mav.signing = ClockedSigning(signing)
        mav.verifier = verifier if verifier is not None else SignatureVerifier(signing)
        mav.signing.secret_key = signing.key
        mav.signing.link_id = signing.link_id
        mav.signing.timestamp = signing.initial_timestamp
        mav.signing.sign_outgoing = True
        if allow_unsigned_ids:
            ok = frozenset(allow_unsigned_ids)
            mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in ok
    return mav
