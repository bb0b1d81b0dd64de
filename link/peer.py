"""Whom a server answers: datagram checks and the peer gate.

Every UDP server of the project (the SITL's radio and mocap ports, the physics
back-ends' JSON and mocap ports, a :class:`flypend.link.transport.UdpTransport`
without a fixed remote, mavutil ``udpin:`` strings opened through
:class:`flypend.link.transport.MavutilTransport`) answers one peer address, chosen by
one rule, :class:`PeerGate`:

- The reply address moves only on a datagram that passes every check of its
  :class:`Check`. For MAVLink, :class:`FrameCheck`: nothing but whole MAVLink 2
  frames back to back, each of a known message id with a good CRC, all from one
  system, and, when a signing key is set, each validly signed with a fresh time
  stamp (:class:`flypend.link.signing.SignatureVerifier`, its own replay state).
  ArduPilot's servo packets have their own (``flypend.link.ardupilot_json.ServoCheck``).
- The first such datagram locks the port to its sender (address and system id).
  While the peer is alive (a passing datagram from the peer's address within
  ``peer_timeout_s``), no other address takes it: a passing datagram from another
  system is refused as ``other_system``, one from the same system as
  ``other_address`` (without a key a copied system id proves nothing). Only with
  an authenticating check (a signing key) may the peer's own system move the
  address (a restarted client on a new port: only a key holder can sign). After the
  timeout any passing datagram takes it.
- Every datagram that does not move the address, or cannot, is counted with its
  reason in :attr:`PeerGate.refused`.
- A client's server socket that waits for one vehicle (``udpin:`` towards PX4) is
  stricter: only the vehicle's system may become the peer (``system``), and while
  the peer's address is heard no other address takes it, not even a signed one of
  the peer's system (``hold``; ``other_address``): a vehicle does not change its
  port, and a flood with a copied system id must not carry the replies away.
- A ground-facing port in front of an autopilot (the physics' radio port) never takes
  the autopilot's own system as its peer (``exclude_system``; ``excluded_system``):
  PX4 sends its ground-station link to UDP 14550 by itself, and the relay must not
  answer the vehicle with its own frames.

Unsigned, nothing is authenticated: whoever sends the first passing datagram, or
the first after the peer fell silent, is the peer. Signing closes that.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from . import _wire
from . import dialect as _dialect
from .framing import frame_bounds
from .signing import SignatureVerifier, SigningConfig, timestamp_from_unix

__all__ = [
    "DEFAULT_PEER_TIMEOUT_S",
    "Check",
    "FrameCheck",
    "Offer",
    "PeerGate",
    "Verdict",
]

#: Silence after which another address may take a server's reply address [s].
#: Assumed: three missed 1 Hz heartbeats.
DEFAULT_PEER_TIMEOUT_S = 3.0

_mod = _dialect.mavlink()
_extras = {mid: bytes((cls.crc_extra,)) for mid, cls in _mod.mavlink_map.items()}
_crc16 = _wire.crc16


@dataclass(frozen=True, slots=True)
class Verdict:
    """What :meth:`FrameCheck.check` found.

    Attributes
    ----------
    reason : str
        ``""`` if the datagram passed, else the check's reason (:class:`FrameCheck`:
        ``not_mavlink``, ``unknown_msgid``, ``bad_crc``, ``mixed_systems``,
        ``unsigned``, ``bad_signature``, ``future_timestamp`` or ``replay``).
    system_id : int
        Source system of the frames (-1 if the datagram did not pass, or for a
        protocol without systems).
    msgids : tuple of int
        Message ids of the frames, in order (empty if it did not pass).
    """

    reason: str
    system_id: int = -1
    msgids: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.reason


class Check(Protocol):
    """What a :class:`PeerGate` asks of a datagram before it may change whom a server
    answers."""

    #: True if a passing datagram proves who sent it (a signing key).
    authenticates: bool

    def check(self, data: bytes) -> Verdict:
        """Check one datagram; never raises on its bytes."""


class FrameCheck:
    """Checks a MAVLink datagram before it may change whom a server answers (module doc).

    Parameters
    ----------
    signing : SigningConfig or None
        With a config every frame must be validly signed with a fresh time stamp
        (own replay state, apart from the link ends').
    """

    def __init__(self, signing: SigningConfig | None = None) -> None:
        self.signing = signing
        self.verifier = SignatureVerifier(signing) if signing is not None else None
        self.authenticates = signing is not None

    @classmethod
    def for_key(cls, key: bytes | None) -> FrameCheck:
        """Checks for a server with signing ``key`` (None: unsigned), on the wall clock."""
        if key is None:
            return cls(None)
        return cls(SigningConfig(key, 0, timestamp_from_unix(time.time()), clock=time.time))

    def check(self, data: bytes) -> Verdict:
        """Check one datagram; see :class:`Verdict`."""
        bounds = frame_bounds(data)
        if bounds is None:
            return Verdict("not_mavlink")
        verifier = self.verifier
        now = self.signing.now() if self.signing is not None else 0
        system = data[5]
        ids = []
        for start, _end in bounds:
            flags = data[start + 2]
            if flags & 0xFE:
                return Verdict("not_mavlink")
            mid = data[start + 7] | (data[start + 8] << 8) | (data[start + 9] << 16)
            extra = _extras.get(mid)
            if extra is None:
                return Verdict("unknown_msgid")
            mlen = data[start + 1]
            crc = _crc16(data[start + 1 : start + 10 + mlen], extra)
            if data[start + 10 + mlen] != (crc & 0xFF) or data[start + 11 + mlen] != (crc >> 8):
                return Verdict("bad_crc")
            if data[start + 5] != system:
                return Verdict("mixed_systems")
            ids.append(mid)
        if verifier is not None:  # after every CRC: junk never touches the replay state
            for start, end in bounds:
                if not data[start + 2] & 1:
                    return Verdict("unsigned")
                why = verifier.check(data[start:end], now)
                if why:
                    return Verdict(why)
        return Verdict("", system, tuple(ids))


@dataclass(frozen=True, slots=True)
class Offer:
    """What :meth:`PeerGate.offer` decided about one datagram.

    Attributes
    ----------
    verdict : Verdict
        The frame checks.
    from_peer : bool
        It passed and comes from the peer's address (now the reply address).
    changed : bool
        The reply address moved to its sender.
    """

    verdict: Verdict
    from_peer: bool
    changed: bool


class PeerGate:
    """The reply address of one UDP server (module doc).

    Parameters
    ----------
    check : Check
        Datagram checks (a :class:`FrameCheck`, signing or not, or a protocol's own).
    peer_timeout_s : float
        Silence of the peer after which another address may take the port [s].
    clock : callable
        Monotonic clock [s] (default ``time.monotonic``).
    system : int or None
        Only this MAVLink system may become the peer (``other_system`` otherwise);
        None: any.
    exclude_system : int or None
        This MAVLink system never becomes the peer (``excluded_system``); None: no
        such system.
    hold : bool
        While the peer's address is heard (a passing datagram from it within
        ``peer_timeout_s``), no other address takes it, the peer's system included
        (``other_address``), even with a signing key; False: with an authenticating
        check the peer's own system may move it at once (a restarted client on a new
        port), without one it may not either.

    Attributes
    ----------
    peer : (str, int) or None
        Where replies go.
    peer_system : int or None
        The peer's MAVLink system id.
    refused : dict of str to int
        Datagrams that did not move the address, by reason (:class:`Verdict`
        reasons, ``other_system``, ``other_address`` and ``excluded_system``).
    changes : int
        Times the reply address moved.
    """

    def __init__(
        self,
        check: Check,
        peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
        *,
        system: int | None = None,
        hold: bool = False,
        exclude_system: int | None = None,
    ) -> None:
        if not peer_timeout_s > 0:
            raise ValueError(f"peer_timeout_s must be > 0, got {peer_timeout_s}")
        self.check = check
        self.peer_timeout_s = float(peer_timeout_s)
        self._clock = clock
        self.system = system
        self.hold = hold
        self.exclude_system = exclude_system
        self.peer: tuple[str, int] | None = None
        self.peer_system: int | None = None
        self._heard = -float("inf")
        self.refused: dict[str, int] = {}
        self.changes = 0
        self._peer_verdict: Verdict | None = None  # of _peer_offer, Offer(it, True, False)
        self._peer_offer: Offer | None = None

    def _refuse(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def alive(self) -> bool:
        """The peer was heard within ``peer_timeout_s``."""
        return self.peer is not None and self._clock() - self._heard <= self.peer_timeout_s

    def offer(self, data: bytes, addr: tuple[str, int]) -> Offer:
        """A datagram ``data`` arrived from ``addr``: does it come from the peer, and
        does the reply address move to ``addr``?"""
        v = self.check.check(data)
        if v.reason:  # not v.ok
            self._refuse(v.reason)
            return Offer(v, False, False)
        if self.system is not None and v.system_id != self.system:
            self._refuse("other_system")
            return Offer(v, False, False)
        if v.system_id == self.exclude_system:
            self._refuse("excluded_system")
            return Offer(v, False, False)
        now = self._clock()
        if addr == self.peer:
            self._heard = now
            # the peer's usual datagram: one Offer per verdict object (both frozen; a
            # check that shares its verdicts, ServoCheck's, builds none per datagram)
            if v is not self._peer_verdict:
                self._peer_verdict, self._peer_offer = v, Offer(v, True, False)
            return self._peer_offer
        if self.peer is not None and now - self._heard <= self.peer_timeout_s:
            if v.system_id != self.peer_system:
                self._refuse("other_system")
                return Offer(v, False, False)
            if self.hold or not self.check.authenticates:
                self._refuse("other_address")
                return Offer(v, False, False)
        self.changes += 1
        self.peer, self.peer_system, self._heard = addr, v.system_id, now
        return Offer(v, True, True)

    def stats(self) -> dict[str, object]:
        """Plain-data counters: ``peer_changes``, ``refused`` (by reason)."""
        return {"peer_changes": self.changes, "refused": dict(self.refused)}
