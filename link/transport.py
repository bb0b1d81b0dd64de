"""Wall-clock transports: UDP sockets, pymavlink connection strings, and radio emulation.

Nothing here opens a socket in a constructor: :meth:`UdpTransport.open` and
:meth:`MavutilTransport.open` do, explicitly, and the result is injected where it
is needed. Sockets bind to 127.0.0.1 by default.

- :class:`UdpTransport`: one UDP socket, datagram framing (one frame per datagram).
  Without a fixed remote it is a server: it answers the peer its
  :class:`flypend.link.peer.PeerGate` chose (the project's one rule for whom a UDP
  server answers). With ``lane=True`` the peer's datagrams get a queue of their own
  (below), so a flood from anyone else cannot delay or drop them.
- :class:`TcpServer`: a TCP port that serves one client, the first whose bytes pass
  a hello check (PX4's simulator link: the first client that speaks HIL); other
  clients wait, idle ones are closed, later ones are refused.
- :class:`MavutilTransport`: any pymavlink ``mavutil`` connection string
  (``udpin:0.0.0.0:14550``, ``udpout:127.0.0.1:14540``, ``tcp:127.0.0.1:5760``,
  ``/dev/ttyUSB0`` with ``baud``) for real vehicles and SITL; raw bytes only, the
  parsing stays in :class:`flypend.link.codec.LinkEnd`. UDP server strings
  (``udpin:``, ``udp:``, bare ``HOST:PORT``, ``udpbcast:``) open a gated
  :class:`UdpTransport` instead of mavutil's own, which answers every address that
  ever sent it anything (``udpbcast:``: the first); it listens only to its peer
  once it has one (``peer_only``). ``udpout:`` opens a :class:`UdpTransport`
  connected to its remote, so the kernel drops datagrams from any other address
  (mavutil's takes them from anyone).
- :class:`TcpClientTransport` (``tcp:HOST:PORT``) and :class:`TcpServerTransport`
  (``tcpin:HOST:PORT``): byte streams that survive a peer that connects late,
  drops or reconnects (the client redials, the server takes the newest
  connection); what is sent while nobody is connected is dropped and counted.
- :class:`TtyTransport`: a serial device at a baud rate (termios, raw 8N1), or a
  new pseudo-terminal pair (``pty:``) whose other end a ground station opens.
- :func:`open_endpoint`: any of these from a connection string, as ``flypend
  radio`` takes them (:func:`check_endpoint`: the same string checked, nothing
  opened); :func:`open_autopilot_port`: the physics' client connection to an
  autopilot's MAVLink port.
- :class:`WallClockChannel`: puts the emulated radio (:class:`RadioModel`) in front
  of any transport's send side: a scheduler thread hands each copy to the
  transport at its emulated wall-clock arrival time.
- :class:`LinkEmulator`: two endpoints, A (the ground's side) and B (the vehicle's),
  joined by two wall-clock channels of the one radio model, frame by frame
  (:class:`flypend.link.relay.FrameFeed`): ``flypend radio``. The two channels share
  their time origin, so a TDM schedule's windows line up between the directions.
- :class:`RadioTransport`: one transport seen through the emulated radio on the
  client's side (``flypend control --loss ...``).

The peer's lane (Linux). A server socket has one receive queue: a flood of junk fills
it, the kernel drops what no longer fits, the peer's datagrams among it, and those it
keeps wait behind the junk. Once the gate locks a peer, :class:`UdpTransport` (with
``lane=True``) binds a second socket to the same address and port and connects it
to the peer: Linux delivers a datagram to the bound socket that matches it best, so
the peer's go to the connected one and everyone else's to the first. While the
lane is open and the peer heard, the first socket is read only in batches
(``STRANGER_BATCH`` datagrams every ``STRANGER_EVERY_S``): refusing a flood costs a
few percent of a core instead of all of it, and what the batches leave the kernel
drops (counted, :meth:`UdpTransport.drops`). Binding the second socket
needs ``SO_REUSEPORT`` on both; it is set on the server socket only while the lane
is bound and cleared at once, so no other socket can join the port before or
after. Where that fails (another kernel), the server runs without a lane (counted).
Datagrams from the lane still pass the gate like any other.
"""

from __future__ import annotations

import contextlib
import errno
import heapq
import math
import os
import queue
import re
import select
import socket
import threading
import time
from collections.abc import Callable, Container, Iterator, Sequence
from typing import Literal, Protocol, runtime_checkable

from .framing import frame_msgid
from .peer import DEFAULT_PEER_TIMEOUT_S, FrameCheck, Offer, PeerGate
from .radio import ChannelStats, RadioConfig, RadioModel
from .relay import FrameFeed

__all__ = [
    "Transport",
    "UdpTransport",
    "UdpPort",
    "UdpPorts",
    "DATAGRAM_BATCH_BYTES",
    "FDS_CHANGES",
    "MavutilTransport",
    "TcpClientTransport",
    "TcpServerTransport",
    "TtyTransport",
    "WallClockChannel",
    "LinkEmulator",
    "RadioTransport",
    "open_endpoint",
    "open_autopilot_port",
    "check_endpoint",
    "check_tty_baud",
    "NatNetServer",
    "probe_udp",
    "probe_tcp",
    "port_free",
    "free_tcp_port",
    "free_udp_port",
    "unix_socket_free",
    "TcpServer",
    "TcpClient",
    "check_connection",
    "udp_drops",
]

# what mavutil opens as a UDP server (udpin:, udp:, a bare HOST:PORT) or lets the first
# sender of anything take (udpbcast:)
_UDP_SERVER = re.compile(r"^(udpin:|udp:|udpbcast:)?([A-Za-z0-9_.\-]+):(\d+)$")
# mavutil's network connection prefixes, each followed by HOST:PORT; True: a peer's
_NETWORK_PREFIXES = {
    "tcp:": True, "udpout:": True, "udpbcast:": True,
    "tcpin:": False, "udpin:": False, "udp:": False,
}  # fmt: skip
_UDP_OUT = re.compile(r"^udpout:([A-Za-z0-9_.\-]+):(\d+)$")

# send errors of a link that comes and goes (Wi-Fi, a telemetry radio's IP bridge): the
# datagram is lost, as on the air, and the link goes on
_TRANSIENT_SEND_ERRORS = frozenset(
    getattr(errno, name)
    for name in ("ENETUNREACH", "EHOSTUNREACH", "ENETDOWN", "EHOSTDOWN", "ENOBUFS", "EAGAIN")
    if hasattr(errno, name)
)


def check_connection(device: str) -> None:
    """Raise ValueError (one line) unless a network connection string (``tcp:``,
    ``tcpin:``, ``udpout:``, ``udpin:``, ``udp:``, ``udpbcast:``, a bare ``HOST:PORT``)
    has a host and a port 0..65535, 1..65535 where it names a peer (``tcp:``,
    ``udpout:``, ``udpbcast:``). Other strings (serial devices) pass."""
    prefix = next((p for p in _NETWORK_PREFIXES if device.startswith(p)), None)
    if prefix is not None:
        _split_host_port(device, prefix, peer=_NETWORK_PREFIXES[prefix])
    elif _UDP_SERVER.match(device):  # mavutil's UDP server on a bare HOST:PORT
        _split_host_port(device, "", peer=False)


def udp_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped for ``sock`` because its receive queue was full
    (the ``drops`` column of Linux's ``/proc/self/net/udp``); None where that is not
    readable."""
    try:
        inode = str(os.fstat(sock.fileno()).st_ino)
        with open("/proc/self/net/udp") as f:
            next(f)
            for line in f:
                cols = line.split()
                if len(cols) > 12 and cols[9] == inode:
                    return int(cols[-1])
    except (OSError, ValueError, StopIteration):
        return None
    return None


#: Receive buffer a flooded server asks for [bytes] (Linux caps it at
#: net.core.rmem_max, 4 MiB here, and doubles it for its bookkeeping). Assumed.
SERVER_RCVBUF = 4 << 20
#: While a server's peer has its lane: datagrams of others read per batch, and the
#: time between batches [s] (at most 12,800 refusals a second, a few percent of a
#: core; a restarted peer on a new port is still seen within milliseconds). Assumed.
STRANGER_BATCH = 64
STRANGER_EVERY_S = 0.005
#: ``[n]``: bumped whenever the ``fds()`` of a :class:`UdpTransport` or a
#: :class:`TcpClientTransport` may return another list than before (a socket, a lane or a
#: connection opened or closed; a lane's batch of others' datagrams used up or open
#: again). A loop that selects on such lists may keep them while ``n`` stays and none of
#: its transports is ``fds_timed()``.
FDS_CHANGES = [0]
#: Largest datagram :meth:`UdpPort.send_frames` joins frames into [bytes]: an Ethernet
#: MTU of 1500 bytes (RFC 894) less the IPv4 and UDP headers (20 + 8, RFC 791, RFC 768),
#: so a batch is never fragmented on a LAN.
DATAGRAM_BATCH_BYTES = 1472


@runtime_checkable
class Transport(Protocol):
    """Raw byte transport. ``framing`` tells the LinkEnd how to parse what it returns."""

    framing: Literal["datagram", "stream"]

    def send(self, data: bytes) -> None:
        """Send bytes (best effort, never blocks for long)."""

    def recv(self, timeout_s: float) -> bytes:
        """Wait up to ``timeout_s`` [s]; return received bytes, ``b""`` on timeout."""

    def close(self) -> None:
        """Release the OS resources."""


class UdpTransport:
    """A UDP socket talking to one remote address.

    Parameters
    ----------
    sock : socket.socket
        A bound UDP socket (see :meth:`open`).
    remote : (str, int) or None
        Where :meth:`send` goes. None: a server, replying to the peer that ``gate``
        chose from what :meth:`recv` received (see :mod:`flypend.link.peer`); sends
        before that are dropped and counted in ``unsent``.
    gate : PeerGate or None
        The server's peer rule; None: unsigned checks
        (``PeerGate(FrameCheck(None))``). Ignored with a fixed ``remote``.
    until_peer : (str, int) or None
        A server's sends before its gate has a peer go here (``udpbcast:``: the
        broadcast address), instead of being dropped.
    lane : bool
        A server: give the peer's datagrams a socket of their own (module doc).
        Select on :meth:`fds`, not :meth:`fileno`, then.
    peer_only : bool
        A server hands on only what comes from its peer's address once it has one
        (a client's socket that faces one vehicle); the rest is dropped and counted
        in ``not_from_peer``. False: everything received is handed on.

    Attributes
    ----------
    gate : PeerGate or None
        The peer rule of a server (None with a fixed remote).
    received, sent, unsent : int
        Datagrams received, sent, and dropped on send.
    lanes, lane_failures : int
        Lanes opened for a peer, and peers served without one (the kernel refused).
    not_from_peer : int
        Datagrams a ``peer_only`` server dropped.
    """

    framing: Literal["datagram", "stream"] = "datagram"

    def __init__(
        self,
        sock: socket.socket,
        remote: tuple[str, int] | None,
        gate: PeerGate | None = None,
        until_peer: tuple[str, int] | None = None,
        *,
        lane: bool = False,
        peer_only: bool = False,
    ) -> None:
        self._sock = sock
        self.remote = remote if remote is not None else until_peer
        self.gate = None if remote is not None else gate or PeerGate(FrameCheck(None))
        self.peer_only = peer_only
        self.received = 0
        self.sent = 0
        self.unsent = 0
        self.not_from_peer = 0
        self.send_errors: dict[str, int] = {}
        self.last_addr: tuple[str, int] | None = None
        """Sender of the last datagram received."""
        self._use_lane = lane and remote is None
        self._lane: socket.socket | None = None
        self._lane_peer: tuple[str, int] | None = None
        self._lane_drops = 0  # kernel drops of closed lanes
        self._strangers_due = 0.0  # monotonic time of the next batch of others' datagrams
        self._strangers_left = 0
        self.lanes = 0
        self.lane_failures = 0
        # what fds() returns, built when the sockets change, not per call
        self._fds_sock: list[int] = []  # [server socket's fd], from the first fds()
        self._fds_lane: list[int] = []
        self._fds_both: list[int] = []

    @classmethod
    def open(
        cls,
        local: tuple[str, int] = ("127.0.0.1", 0),
        remote: tuple[str, int] | None = None,
        gate: PeerGate | None = None,
        *,
        lane: bool = False,
        rcvbuf: int | None = None,
        peer_only: bool = False,
        connect: bool = False,
    ) -> UdpTransport:
        """Bind a UDP socket to ``local`` (port 0: any free port) and wrap it.

        ``rcvbuf``: ask for that receive buffer [bytes] (capped by the kernel).
        ``connect``: connect the socket to ``remote``, so that only datagrams from
        there are received (the kernel drops the rest).
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if rcvbuf is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            sock.bind(local)
            if connect:
                if remote is None:
                    raise ValueError("connect needs a remote")
                sock.connect(remote)
                remote = sock.getpeername()
            sock.setblocking(False)
        except (OSError, ValueError):
            sock.close()
            raise
        return cls(sock, remote, gate, lane=lane, peer_only=peer_only)

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        return self._sock.getsockname()

    def fileno(self) -> int:
        """The server socket's file descriptor (for ``select``; with a lane see
        :meth:`fds`)."""
        return self._sock.fileno()

    def fds(self) -> list[int]:
        """The file descriptors to select on now: the peer's lane, and the server
        socket unless others' datagrams wait for their next batch (module doc).

        The same list object while they stay the same (do not modify it)."""
        if self._lane is None:
            if not self._fds_sock:
                self._fds_sock = [self._sock.fileno()]
            return self._fds_sock
        # a batch left is open whether or not the peer is alive: no clock read then
        if self._strangers_left > 0 or self._strangers_open(time.monotonic()):
            return self._fds_both
        return self._fds_lane

    def fds_timed(self) -> bool:
        """:meth:`fds` may return another list with the clock alone (a lane whose
        batch of others' datagrams is used up: it opens again after a while, or when
        the peer falls silent); otherwise it changes only with a bump of
        :data:`FDS_CHANGES`."""
        return self._lane is not None and self._strangers_left <= 0

    def _strangers_open(self, now: float) -> bool:
        if self._lane is None or not self.gate.alive():
            return True
        if self._strangers_left <= 0 and now >= self._strangers_due:
            self._strangers_left = STRANGER_BATCH
            self._strangers_due = now + STRANGER_EVERY_S
            FDS_CHANGES[0] += 1
        return self._strangers_left > 0

    def _take_stranger(self) -> tuple[bytes, tuple[str, int]] | None:
        if not self._strangers_open(time.monotonic()):
            return None
        got = self._take(self._sock)
        if got is not None and self._lane is not None:
            self._strangers_left -= 1
            if self._strangers_left <= 0:
                FDS_CHANGES[0] += 1
        return got

    @property
    def lane_enabled(self) -> bool:
        """A server that gives its peer a lane (``lane=True``)."""
        return self._use_lane

    @property
    def has_lane(self) -> bool:
        """The peer's datagrams have a socket of their own now."""
        return self._lane is not None

    def send(self, data: bytes) -> None:
        """Send one datagram, best effort: a full buffer, a refused port or a network
        that is down or unreachable for a moment drops it (counted in ``unsent``, the
        errno names in ``send_errors``); any other OSError (a bad address) raises.

        To the peer of a lane it goes out through the lane (connected to the peer and
        bound to the server's address: the same datagram from the same port, without
        an address to resolve and route per send)."""
        remote = self.remote
        if remote is None:
            self.unsent += 1
            return
        try:
            lane = self._lane
            if lane is not None and remote is self._lane_peer:
                lane.send(data)
            else:
                self._sock.sendto(data, remote)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError):
            self.unsent += 1
        except OSError as e:
            if e.errno not in _TRANSIENT_SEND_ERRORS:
                raise
            self.unsent += 1
            name = errno.errorcode.get(e.errno, str(e.errno))
            self.send_errors[name] = self.send_errors.get(name, 0) + 1

    def recv(self, timeout_s: float) -> bytes:
        got = self.recv_datagram(timeout_s)
        return got[0] if got is not None else b""

    @staticmethod
    def _take(sock: socket.socket, tries: int = 3) -> tuple[bytes, tuple[str, int]] | None:
        for _ in range(tries):  # an ICMP error of an earlier send surfaces here once
            try:
                return sock.recvfrom(65535)
            except ConnectionRefusedError:
                continue
            except BlockingIOError:
                return None
        return None

    def recv_datagram(
        self, timeout_s: float, ready: Container[int] | None = None
    ) -> tuple[bytes, Offer | None] | None:
        """Wait up to ``timeout_s`` [s] for one datagram; ``(data, offer)`` or None.

        The peer's lane is read first. ``offer`` is the server gate's decision on it
        (None with a fixed remote). ``ready``: the file descriptors a ``select`` on
        :meth:`fds` found readable; a socket without its own is not read (no call
        that would find nothing); None: both are.
        """
        got = None
        lane = self._lane
        if lane is not None and (ready is None or self._fds_lane[0] in ready):
            # _take(lane), inline: the peer's datagram of each step
            try:
                got = lane.recvfrom(65535)
            except BlockingIOError:
                pass
            except ConnectionRefusedError:
                got = self._take(lane, 2)
        if got is None and (ready is None or self._sock.fileno() in ready):
            if lane is None:  # _take_stranger without a lane (always open): _take, inline
                try:
                    got = self._sock.recvfrom(65535)
                except BlockingIOError:
                    pass
                except ConnectionRefusedError:
                    got = self._take(self._sock, 2)
            else:
                got = self._take_stranger()
        if got is None and timeout_s > 0:
            r, _, _ = select.select(self.fds(), [], [], timeout_s)
            if r:
                lane = self._lane
                if lane is not None:
                    got = self._take(lane)
                if got is None:
                    got = self._take_stranger()
        if got is None:
            return None
        data, addr = got
        self.received += 1
        self.last_addr = addr
        gate = self.gate
        if gate is None:
            return data, None
        offer = gate.offer(data, addr)
        peer = gate.peer
        if peer is not None:
            self.remote = peer
            lane_peer = self._lane_peer  # (the lane's peer is the gate's object itself)
            if self._use_lane and peer is not lane_peer and peer != lane_peer:
                self._open_lane(peer)
            if self.peer_only and addr != peer:
                self.not_from_peer += 1
                return None
        return data, offer

    def recv_from_peer(self, timeout_s: float) -> bytes:
        """What the peer sent: one datagram that passed the gate from the peer, or one
        from the peer's address that the gate could not verify (frames of another
        dialect; the receiver checks them); ``b""`` on a timeout or for anyone else's
        (counted in ``not_from_peer``). A transport with a fixed remote returns what
        it receives."""
        got = self.recv_datagram(timeout_s)
        if got is None:
            return b""
        data, offer = got
        gate = self.gate
        if (
            gate is None
            or offer.from_peer
            or (gate.peer is not None and self.last_addr == gate.peer)
        ):
            return data
        self.not_from_peer += 1
        return b""

    def _open_lane(self, peer: tuple[str, int]) -> None:
        self._close_lane()
        self._lane_peer = peer
        lane = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        listener = self._sock
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            lane.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            lane.bind(listener.getsockname())
            lane.connect(peer)
            lane.setblocking(False)
        except (OSError, AttributeError):  # no SO_REUSEPORT, or the kernel said no
            lane.close()
            self.lane_failures += 1
            return
        finally:
            try:
                listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 0)
            except (OSError, AttributeError):
                pass
        lane.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 0)
        self._lane = lane
        self._fds_lane = [lane.fileno()]
        self._fds_both = [lane.fileno(), listener.fileno()]
        self.lanes += 1
        FDS_CHANGES[0] += 1

    def _close_lane(self) -> None:
        if self._lane is not None:
            self._lane_drops += udp_drops(self._lane) or 0
            self._lane.close()
            self._lane = None
            FDS_CHANGES[0] += 1

    def drops(self) -> dict[str, int | None]:
        """Datagrams the kernel dropped on a full receive queue: ``server`` (the
        server socket) and ``peer`` (its lanes); None where not readable."""
        lane = udp_drops(self._lane) if self._lane is not None else 0
        return {
            "server": udp_drops(self._sock),
            "peer": None if lane is None else lane + self._lane_drops,
        }

    def rcvbuf(self) -> int:
        """The server socket's receive buffer [bytes] as the kernel set it."""
        return self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def stats(self) -> dict[str, object]:
        """Plain-data counters: datagrams in and out, and a server's peer rule."""
        out: dict[str, object] = {
            "received": self.received,
            "sent": self.sent,
            "unsent": self.unsent,
        }
        if self.gate is not None:
            out.update(self.gate.stats(), not_from_peer=self.not_from_peer)
        return out

    def close(self) -> None:
        self._close_lane()
        self._sock.close()
        self._fds_sock = []  # fds() as before: the closed socket's -1
        FDS_CHANGES[0] += 1

    def __enter__(self) -> UdpTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UdpPort:
    """A server UDP port: answers the peer its gate chose (:mod:`flypend.link.peer`).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: any free port).
    name : str
        The port's name in messages and stats.
    gate : PeerGate
        Whom it answers.
    lane : bool
        The peer's datagrams get a socket of their own once the gate locks it, so a
        flood from anyone else neither drops nor delays them
        (:class:`flypend.link.transport.UdpTransport`); select on :meth:`fds`.
    rcvbuf : int or None
        Receive buffer to ask for [bytes] (None: the system's default).
    """

    def __init__(
        self,
        host: str,
        port: int,
        name: str,
        gate: PeerGate,
        *,
        lane: bool = False,
        rcvbuf: int | None = None,
    ) -> None:
        self.name = name
        try:
            self.udp = UdpTransport.open((host, port), None, gate, lane=lane, rcvbuf=rcvbuf)
        except OSError as exc:
            why = exc.strerror or str(exc)
            raise OSError(exc.errno, f"cannot listen on udp {host}:{port} ({name}): {why}") from exc
        self.gate = gate

    @classmethod
    def ground(
        cls,
        host: str,
        port: int,
        name: str,
        signing_key: bytes | None,
        peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S,
        *,
        lane: bool = False,
        rcvbuf: int | None = None,
    ) -> UdpPort:
        """A port the ground talks to: MAVLink 2 frames checked, signed with
        ``signing_key`` (None: unsigned), locked to the first verified sender."""
        gate = PeerGate(FrameCheck.for_key(signing_key), peer_timeout_s)
        return cls(host, port, name, gate, lane=lane, rcvbuf=rcvbuf)

    @property
    def address(self) -> tuple[str, int]:
        return self.udp.local_address

    @property
    def peer(self) -> tuple[str, int] | None:
        return self.gate.peer

    def fds(self) -> list[int]:
        """The file descriptors to select on (the peer's lane first)."""
        return self.udp.fds()

    def fds_timed(self) -> bool:
        """:meth:`UdpTransport.fds_timed` of its socket's."""
        return self.udp.fds_timed()

    def drain(
        self, limit: int | None = None, ready: Container[int] | None = None
    ) -> Iterator[tuple[bytes, Offer]]:
        """The waiting datagrams (at most ``limit``), each with its gate's decision,
        the peer's first; one at a time, so each is handled before the next is read.
        ``ready``: what a ``select`` on :meth:`fds` found readable (only those sockets
        are read, :meth:`UdpTransport.recv_datagram`); None: every socket."""
        recv = self.udp.recv_datagram
        n = 0
        while limit is None or n < limit:
            got = recv(0.0, ready)
            if got is None:
                return
            n += 1
            yield got

    def send(self, data: bytes) -> None:
        self.udp.send(data)

    def send_frames(self, frames: Sequence[bytes], limit: int = DATAGRAM_BATCH_BYTES) -> None:
        """Send whole frames in order, in as few datagrams as fit: consecutive frames
        joined up to ``limit`` bytes (a longer frame goes alone). A receiver that splits
        a datagram into frames sees the same frames in the same order."""
        batch: list[bytes] = []
        size = 0
        for f in frames:
            if batch and size + len(f) > limit:
                self.udp.send(b"".join(batch))
                batch, size = [], 0
            batch.append(f)
            size += len(f)
        if batch:
            self.udp.send(b"".join(batch) if len(batch) > 1 else batch[0])

    def stats(self) -> dict[str, object]:
        udp = self.udp
        d: dict[str, object] = {
            "datagrams_in": udp.received,
            "datagrams_out": udp.sent,
            "unsent": udp.unsent,
            **self.gate.stats(),
        }
        if udp.lane_enabled:
            d["lanes"] = {"opened": udp.lanes, "failed": udp.lane_failures}
            d["kernel_drops"] = udp.drops()
            d["rcvbuf"] = udp.rcvbuf()
        return d

    def close(self) -> None:
        self.udp.close()


class UdpPorts:
    """Server UDP ports that carry one stream, each answering its own peer by its own
    gate (the rules of :class:`UdpPort`, key and lane included): ``flypend physics``'
    mocap port and its pose port, so that ``flypend control`` and ``flypend
    forward-pose`` both read the capture. Used where a :class:`UdpPort` is: the first
    port names the group (``name``, ``address``); :meth:`send` goes to every port that
    has a peer; :attr:`peer` is the peer of the port whose peer changed last.

    Parameters
    ----------
    ports : sequence of UdpPort
        At least one.
    """

    def __init__(self, ports: Sequence[UdpPort]) -> None:
        if not ports:
            raise ValueError("UdpPorts needs at least one port")
        self.ports = list(ports)
        self.name = self.ports[0].name
        self._last = self.ports[0]

    @property
    def address(self) -> tuple[str, int]:
        return self.ports[0].address

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._last.peer

    def fds(self) -> list[int]:
        return [fd for p in self.ports for fd in p.fds()]

    def fds_timed(self) -> bool:
        """:meth:`UdpTransport.fds_timed` of a port's (the lists change with theirs)."""
        return any(p.fds_timed() for p in self.ports)

    def drain(
        self, limit: int | None = None, ready: Container[int] | None = None
    ) -> Iterator[tuple[bytes, Offer]]:
        """Each port's waiting datagrams in turn (at most ``limit`` each), with its
        gate's decision (``ready``: :meth:`UdpPort.drain`)."""
        for p in self.ports:
            for data, offer in p.drain(limit, ready):
                if offer.changed:
                    self._last = p
                yield data, offer

    def send(self, data: bytes) -> None:
        for p in self.ports:
            if p.peer is not None:
                p.send(data)

    def stats(self) -> dict[str, object]:
        """The first port's counters, and each other's under its name."""
        first, *rest = self.ports
        return {**first.stats(), **{p.name: p.stats() for p in rest}}

    def close(self) -> None:
        for p in self.ports:
            p.close()


class MavutilTransport:
    """Raw bytes over a pymavlink ``mavutil`` connection (serial, UDP, TCP).

    Parameters
    ----------
    conn : mavutil.mavfile
        An open connection (see :meth:`open`).
    framing : {"datagram", "stream"}
        ``"datagram"`` for UDP, ``"stream"`` for serial and TCP.
    """

    def __init__(self, conn: object, framing: Literal["datagram", "stream"]) -> None:
        self._conn = conn
        self.framing = framing

    @classmethod
    def open(
        cls,
        device: str,
        *,
        baud: int = 57600,
        signing_key: bytes | None = None,
        peer_system: int | None = None,
    ) -> MavutilTransport | UdpTransport:
        """Open a mavutil connection string, e.g. ``udpout:127.0.0.1:14540`` or ``/dev/ttyUSB0``.

        ``udpin:HOST:PORT``, ``udp:HOST:PORT`` and a bare ``HOST:PORT`` (mavutil's UDP
        servers) give a server :class:`UdpTransport` bound there, whose peer gate
        checks signatures with ``signing_key`` (None: unsigned checks), takes only
        ``peer_system`` (None: any system) as its peer and holds the peer's address
        while it is heard; it hands on only what comes from there
        (:class:`flypend.link.peer.PeerGate`, ``peer_only``). ``udpbcast:HOST:PORT``
        gives one that sends to that broadcast address until its gate has a peer
        (mavutil's locks onto the first sender of anything). ``udpout:HOST:PORT``
        gives a :class:`UdpTransport` connected to HOST:PORT: it receives only from
        there.
        """
        check_connection(device)
        out = _UDP_OUT.match(device)
        if out is not None:
            return UdpTransport.open(
                ("0.0.0.0", 0), (out.group(1), int(out.group(2))), connect=True
            )
        server = _UDP_SERVER.match(device)
        if server is not None:
            host, port = server.group(2), int(server.group(3))  # checked above
            gate = PeerGate(FrameCheck.for_key(signing_key), system=peer_system, hold=True)
            if server.group(1) != "udpbcast:":
                return UdpTransport.open((host, port), None, gate, peer_only=True)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                sock.bind(("0.0.0.0", 0))
                sock.setblocking(False)
            except OSError:
                sock.close()
                raise
            return UdpTransport(sock, None, gate, until_peer=(host, port), peer_only=True)
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(device, baud=baud, autoreconnect=True)
        framing: Literal["datagram", "stream"] = (
            "datagram" if device.startswith(("udp", "udpin", "udpout", "udpbcast")) else "stream"
        )
        return cls(conn, framing)

    def send(self, data: bytes) -> None:
        self._conn.write(data)

    def recv(self, timeout_s: float) -> bytes:
        conn = self._conn
        data = conn.recv(4096)
        if not data and conn.select(max(timeout_s, 0.0)):
            data = conn.recv(4096)
        if isinstance(data, str):  # mavutil returns "" on EAGAIN
            data = data.encode("latin-1")
        return bytes(data)

    def close(self) -> None:
        self._conn.close()


def _split_host_port(url: str, prefix: str, *, peer: bool) -> tuple[str, int]:
    host, sep, port = url[len(prefix) :].rpartition(":")
    low = 1 if peer else 0
    digits = port.isascii() and port.isdigit() and len(port) <= 5  # not "²", not 10^5000
    if not sep or not digits or not low <= int(port) <= 65535:
        raise ValueError(f"give {prefix}HOST:PORT with a port {low}..65535, got {url!r}")
    if not host.strip():
        raise ValueError(f"give {prefix}HOST:PORT with a host, got {url!r}")
    return host, int(port)


class _StreamCounters:
    """Counters shared by the stream transports."""

    def __init__(self) -> None:
        self.connects = 0
        self.disconnects = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.unsent_bytes = 0  # dropped: nobody connected, or the peer's buffer full

    def counters(self) -> dict[str, int]:
        return {
            "connects": self.connects,
            "disconnects": self.disconnects,
            "bytes_in": self.bytes_in,
            "bytes_out": self.bytes_out,
            "unsent_bytes": self.unsent_bytes,
        }


class _SocketStream(_StreamCounters):
    """What both TCP transports share: the one connected socket, dropped on error."""

    framing: Literal["datagram", "stream"] = "stream"

    def __init__(self) -> None:
        super().__init__()
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def _drop(self, sock: socket.socket) -> None:
        with self._lock:
            if self._sock is sock:
                self._sock = None
                self.disconnects += 1
                FDS_CHANGES[0] += 1
        sock.close()

    def send(self, data: bytes) -> None:
        """Send what the socket takes now; the rest (or all, while not connected) is
        dropped and counted in ``unsent_bytes``."""
        sock = self._sock
        if sock is None:
            self.unsent_bytes += len(data)
            return
        try:
            n = sock.send(data)
        except BlockingIOError:
            n = 0
        except OSError:
            self._drop(sock)
            n = 0
        self.bytes_out += n
        self.unsent_bytes += len(data) - n


class TcpClientTransport(_SocketStream):
    """``tcp:HOST:PORT``: a TCP client that dials until the server answers and redials
    when it drops (every ``retry_s``); nothing here blocks for long.

    Parameters
    ----------
    host, port : str, int
        The server.
    retry_s : float
        Wait between connection attempts [s].
    """

    def __init__(self, host: str, port: int, retry_s: float = 0.5) -> None:
        super().__init__()
        self.address = (host, port)
        self.retry_s = retry_s
        self._next_try = 0.0
        self._closed = False
        self._fds_of: socket.socket | None = None  # the socket of _fds
        self._fds: list[int] = []

    def _connect(self) -> socket.socket | None:
        now = time.monotonic()
        if self._closed or now < self._next_try:
            return None
        self._next_try = now + self.retry_s
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(min(self.retry_s, 1.0))
        try:
            sock.connect(self.address)
        except OSError:
            sock.close()
            return None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        with self._lock:
            self._sock = sock
        self.connects += 1
        FDS_CHANGES[0] += 1
        return sock

    def fds_timed(self) -> bool:
        """False: :meth:`fds` changes only with a bump of :data:`FDS_CHANGES`."""
        return False

    def fds(self) -> list[int]:
        """The file descriptor to select on while connected (none between dials); the
        same list object while the connection stays (do not modify it)."""
        sock = self._sock
        if sock is None:
            return []
        if sock is not self._fds_of:
            self._fds_of, self._fds = sock, [sock.fileno()]
        return self._fds

    def recv(self, timeout_s: float) -> bytes:
        sock = self._sock or self._connect()
        if sock is None:
            time.sleep(max(0.0, min(timeout_s, self._next_try - time.monotonic())))
            return b""
        try:
            if timeout_s > 0.0:
                r, _, _ = select.select([sock], [], [], timeout_s)
                if not r:
                    return b""
            data = sock.recv(65536)  # (non-blocking: nothing there is BlockingIOError)
        except BlockingIOError:
            return b""
        except (OSError, ValueError):
            self._drop(sock)
            return b""
        if not data:  # the server closed: redial
            self._drop(sock)
            return b""
        self.bytes_in += len(data)
        return data

    def close(self) -> None:
        self._closed = True
        sock = self._sock
        if sock is not None:
            self._drop(sock)


class TcpServerTransport(_SocketStream):
    """``tcpin:HOST:PORT``: listens and talks to the newest client; a client that
    connects replaces the one before (a ground station that reconnects).

    :meth:`open` binds; ``address`` is the bound ``(host, port)``.
    """

    def __init__(self, listener: socket.socket) -> None:
        super().__init__()
        self._listener = listener
        self.replaced = 0

    @classmethod
    def open(cls, host: str = "127.0.0.1", port: int = 0) -> TcpServerTransport:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(4)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        return cls(sock)

    @property
    def address(self) -> tuple[str, int]:
        return self._listener.getsockname()

    def recv(self, timeout_s: float) -> bytes:
        conn = self._sock
        watch = [self._listener] + ([conn] if conn is not None else [])
        try:
            r, _, _ = select.select(watch, [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            return b""
        if self._listener in r:
            try:
                new, _ = self._listener.accept()
            except OSError:
                new = None
            if new is not None:
                new.setblocking(False)
                new.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                with self._lock:
                    old, self._sock = self._sock, new
                self.connects += 1
                if old is not None:
                    self.replaced += 1
                    self.disconnects += 1
                    old.close()
                return b""
        if conn is None or conn not in r:
            return b""
        try:
            data = conn.recv(65536)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return b""
        self.bytes_in += len(data)
        return data

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "replaced": self.replaced}

    def close(self) -> None:
        conn = self._sock
        if conn is not None:
            self._drop(conn)
        self._listener.close()


class TtyTransport(_StreamCounters):
    """A terminal device as a byte stream: a serial port (raw, 8N1, at ``baud``) or
    the master side of a new pseudo-terminal (:meth:`pty`, whose ``path`` a ground
    station opens as its serial port).

    A pty's slave end stays open here too, so a ground station may close and reopen
    it; what is written while nobody reads fills the pty's buffer, and what does not
    fit is dropped and counted.
    """

    framing: Literal["datagram", "stream"] = "stream"

    def __init__(self, fd: int, path: str, keep: int | None = None) -> None:
        super().__init__()
        self._fd = fd
        self._keep = keep
        self.path = path

    @staticmethod
    def _raw(fd: int, baud: int | None) -> None:
        import termios
        import tty

        tty.setraw(fd)
        attrs = termios.tcgetattr(fd)
        attrs[2] = (attrs[2] & ~(termios.PARENB | termios.CSTOPB | termios.CSIZE)) | (
            termios.CS8 | termios.CLOCAL | termios.CREAD
        )
        if baud is not None:
            check_tty_baud(baud)
            attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        termios.tcsetattr(fd, termios.TCSANOW, attrs)

    @classmethod
    def open(cls, path: str, baud: int = 57600) -> TtyTransport:
        """Open the serial device ``path`` raw at ``baud``."""
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            cls._raw(fd, baud)
        except Exception:
            os.close(fd)
            raise
        t = cls(fd, path)
        t.connects = 1
        return t

    @classmethod
    def pty(cls) -> TtyTransport:
        """A new pseudo-terminal pair; ``path`` is the end to hand to the other program."""
        master, slave = os.openpty()
        try:
            cls._raw(slave, None)
            os.set_blocking(master, False)
            path = os.ttyname(slave)
        except Exception:
            os.close(master)
            os.close(slave)
            raise
        return cls(master, path, keep=slave)

    def send(self, data: bytes) -> None:
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError as e:
            if e.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        self.bytes_out += n
        self.unsent_bytes += len(data) - n

    def recv(self, timeout_s: float) -> bytes:
        try:
            r, _, _ = select.select([self._fd], [], [], max(timeout_s, 0.0))
            if not r:
                return b""
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:  # a pty whose other end is closed
                time.sleep(min(timeout_s, 0.05))
                return b""
            raise
        self.bytes_in += len(data)
        return data

    def close(self) -> None:
        for fd in (self._fd, self._keep):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._keep = None


def tty_baud_rates() -> tuple[int, ...]:
    """The baud rates :class:`TtyTransport` can set: this platform's termios ``B*``
    constants (Linux: 50 to 4000000), ``B0`` (hang up) left out."""
    import termios

    names = (n for n in dir(termios) if n[:1] == "B" and n[1:].isdigit())
    return tuple(sorted(r for r in (int(n[1:]) for n in names) if r > 0))


def check_tty_baud(baud: int) -> None:
    """Raise ValueError (one line) unless :class:`TtyTransport` can set ``baud``."""
    rates = tty_baud_rates()
    if baud not in rates:
        listed = ", ".join(map(str, rates))
        raise ValueError(f"baud rate {baud} is not a standard termios rate ({listed})")


#: open_endpoint's network prefixes, each followed by HOST:PORT; True: a peer's
_ENDPOINT_PREFIXES = {"udpin:": False, "udpout:": True, "tcpin:": False, "tcp:": True}


def _parse_endpoint(url: str) -> tuple[str, str, int]:
    """``(kind, host or device path, port)`` of an :func:`open_endpoint` string (kind
    one of its prefixes, ``pty:`` or ``serial:``; port 0 where there is none), or
    ValueError (one line)."""
    prefix = next((p for p in _ENDPOINT_PREFIXES if url.startswith(p)), None)
    if prefix is not None:
        return (prefix, *_split_host_port(url, prefix, peer=_ENDPOINT_PREFIXES[prefix]))
    if url == "pty:":
        return "pty:", "", 0
    if url.startswith("serial:") and len(url) > len("serial:"):
        return "serial:", url[len("serial:") :], 0
    if url.startswith("/"):
        return "serial:", url, 0
    raise ValueError(
        f"unknown endpoint {url!r}: give udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:HOST:PORT, pty: or a serial device path (/dev/ttyUSB0 or serial:PATH)"
    )


def check_endpoint(url: str) -> str:
    """Raise ValueError (one line) unless :func:`open_endpoint` takes ``url`` (the
    same parser; nothing is opened, a device's existence is not checked).

    Returns
    -------
    str
        Its kind: ``"udpin:"``, ``"udpout:"``, ``"tcp:"``, ``"tcpin:"``, ``"pty:"`` or
        ``"serial:"`` (the only kind a baud rate acts on).
    """
    return _parse_endpoint(url)[0]


def open_endpoint(url: str, *, baud: int = 57600) -> Transport:
    """Open one end of a link from a connection string.

    ``udpin:HOST:PORT`` (a UDP server answering one peer, :class:`PeerGate`),
    ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` (:class:`TcpClientTransport`),
    ``tcpin:HOST:PORT`` (:class:`TcpServerTransport`), ``pty:`` (a new pseudo-terminal:
    its ``path`` is the device to give the other program), or a serial device path
    (``/dev/ttyUSB0``, or ``serial:PATH``) at ``baud``.

    A ``udpout:`` socket binds 127.0.0.1 when HOST is a loopback address, else any
    address (port chosen by the system), to reach HOST.
    """
    kind, where, port = _parse_endpoint(url)
    if kind == "udpin:":
        return UdpTransport.open((where, port), None, PeerGate(FrameCheck(None)))
    if kind == "udpout:":
        local = "127.0.0.1" if where == "localhost" or where.startswith("127.") else "0.0.0.0"
        return UdpTransport.open((local, 0), (where, port))
    if kind == "tcpin:":
        return TcpServerTransport.open(where, port)
    if kind == "tcp:":
        return TcpClientTransport(where, port)
    if kind == "pty:":
        return TtyTransport.pty()
    return TtyTransport.open(where, baud)


def open_autopilot_port(url: str, system_id: int) -> Transport:
    """The connection to an autopilot's MAVLink port that a relay carries (``flypend
    physics --autopilot-port``): a client of the autopilot's, never a server for others.

    - ``tcp:HOST:PORT``: a :class:`TcpClientTransport` (ArduPilot SITL's serial ports;
      it dials until the autopilot listens and redials when it drops);
    - ``udpin:HOST:PORT``: a UDP port the autopilot sends to (PX4's offboard link,
      14540 + instance), whose gate takes only ``system_id`` as its peer and holds its
      address while it is heard; only what comes from there is handed on
      (:meth:`UdpTransport.recv_from_peer`);
    - ``udpout:HOST:PORT``: a UDP socket connected to the autopilot's port.

    Raises
    ------
    ValueError
        For any other connection string (one line).
    OSError
        If the port cannot be bound.
    """
    if url.startswith("udpin:"):
        host, port = _split_host_port(url, "udpin:", peer=False)
        gate = PeerGate(FrameCheck(None), system=system_id, hold=True)
        return UdpTransport.open((host, port), None, gate, peer_only=True)
    if url.startswith("udpout:"):
        host, port = _split_host_port(url, "udpout:", peer=True)
        return UdpTransport.open(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0),
                                 (host, port), connect=True)  # fmt: skip
    if url.startswith("tcp:"):
        host, port = _split_host_port(url, "tcp:", peer=True)
        return TcpClientTransport(host, port)
    raise ValueError(
        f"an autopilot port is tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT, got {url!r}"
    )


class TcpClient:
    """The client a :class:`TcpServer` serves.

    Attributes
    ----------
    address : (str, int)
        Where it connected from.
    greeting : bytes
        What it sent before it was chosen (the bytes that passed the hello check):
        the protocol's first messages, to be parsed like the rest.
    """

    def __init__(self, sock: socket.socket, address: tuple[str, int], greeting: bytes) -> None:
        self._sock = sock
        self.address = address
        self.greeting = greeting

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        """Send all of ``data`` (blocking; raises OSError if the client is gone)."""
        self._sock.sendall(data)

    def recv(self) -> bytes:
        """What arrived (``b""``: the client closed the connection; OSError: reset)."""
        return self._sock.recv(65536)

    def close(self) -> None:
        self._sock.close()


class _Waiting:
    __slots__ = ("sock", "address", "since", "greeting", "hello")

    def __init__(self, sock, address, since, hello) -> None:  # noqa: ANN001
        self.sock, self.address, self.since, self.hello = sock, address, since, hello
        self.greeting = bytearray()


class TcpServer:
    """A TCP port that serves one client: the first whose bytes pass a hello check.

    Connecting proves nothing: a client is chosen only once what it sent passes its
    hello check (e.g. a valid frame of the protocol). Until then it waits beside the
    others; one that stays silent for ``idle_timeout_s``, sends ``max_greeting``
    bytes without passing, or leaves, is closed; when ``max_pending`` wait, a new one
    closes the longest waiting. Once a client is chosen, the others are closed and
    every later one is closed at once. Each closed client is counted with its reason
    in :attr:`refused`: ``idle``, ``no_hello``, ``left``, ``crowded``,
    ``not_chosen``, ``second_client``.

    Parameters
    ----------
    sock : socket.socket
        A listening TCP socket (see :meth:`open`).
    hello : callable
        ``hello()`` gives one waiting client's check: called with each chunk of its
        bytes, True once they prove it speaks the protocol.
    max_pending : int
        Clients waiting to speak at once.
    idle_timeout_s : float
        How long a client may wait without passing its check [s].
    max_greeting : int
        Bytes a waiting client may send without passing its check.
    clock : callable
        Monotonic clock [s].

    Attributes
    ----------
    client : TcpClient or None
        The chosen client.
    """

    def __init__(
        self,
        sock: socket.socket,
        hello: Callable[[], Callable[[bytes], bool]],
        *,
        max_pending: int = 16,
        idle_timeout_s: float = 10.0,
        max_greeting: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not max_pending >= 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        if not idle_timeout_s > 0:
            raise ValueError(f"idle_timeout_s must be > 0, got {idle_timeout_s}")
        self._sock = sock
        self._hello = hello
        self.max_pending = int(max_pending)
        self.idle_timeout_s = float(idle_timeout_s)
        self.max_greeting = int(max_greeting)
        self._clock = clock
        self._waiting: dict[int, _Waiting] = {}
        self._fds_idle: list[int] = []  # fds() while none wait, from its first call
        self.client: TcpClient | None = None
        self.accepted = 0
        self.refused: dict[str, int] = {}

    @classmethod
    def open(
        cls,
        local: tuple[str, int],
        hello: Callable[[], Callable[[bytes], bool]],
        **kwargs: object,
    ) -> TcpServer:
        """Listen on ``local`` (port 0: any free port)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(local)
            sock.listen(int(kwargs.get("max_pending", 16)))
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        return cls(sock, hello, **kwargs)  # type: ignore[arg-type]

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    @property
    def waiting(self) -> int:
        """Clients connected and not yet chosen."""
        return len(self._waiting)

    def fds(self) -> list[int]:
        """File descriptors to select on: the listening socket and the waiting clients;
        while none wait, the same list object (do not modify it)."""
        if self._waiting:
            return [self._sock.fileno(), *self._waiting]
        if not self._fds_idle:
            self._fds_idle = [self._sock.fileno()]
        return self._fds_idle

    def _refuse(self, reason: str, sock: socket.socket) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        sock.close()

    def _drop(self, fd: int, reason: str) -> None:
        self._refuse(reason, self._waiting.pop(fd).sock)

    def service(self, readable: object = ()) -> TcpClient | None:
        """Accept, read the waiting clients among ``readable`` (file descriptors or
        objects with ``fileno``), close the idle ones; the client chosen by this call,
        else None."""
        ready = {r if isinstance(r, int) else r.fileno() for r in readable}  # type: ignore[union-attr]
        now = self._clock()
        if self._sock.fileno() in ready:
            self._accept(now)
        chosen = None
        for fd in [fd for fd in self._waiting if fd in ready]:
            w = self._waiting[fd]
            try:
                data = w.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(fd, "left")
                continue
            w.greeting += data
            if w.hello(data):
                del self._waiting[fd]
                w.sock.setblocking(True)
                w.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.client = chosen = TcpClient(w.sock, w.address, bytes(w.greeting))
                for other in list(self._waiting):
                    self._drop(other, "not_chosen")
                break
            if len(w.greeting) > self.max_greeting:
                self._drop(fd, "no_hello")
        for fd in [fd for fd, w in self._waiting.items() if now - w.since > self.idle_timeout_s]:
            self._drop(fd, "idle")
        return chosen

    def _accept(self, now: float) -> None:
        while True:
            try:
                conn, addr = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. the client reset before we took it
                return
            self.accepted += 1
            if self.client is not None:
                self._refuse("second_client", conn)
                continue
            conn.setblocking(False)
            if len(self._waiting) >= self.max_pending:
                oldest = min(self._waiting, key=lambda fd: self._waiting[fd].since)
                self._drop(oldest, "crowded")
            self._waiting[conn.fileno()] = _Waiting(conn, addr, now, self._hello())

    def stats(self) -> dict[str, object]:
        """Plain data: ``accepted``, ``waiting``, ``refused`` by reason."""
        return {"accepted": self.accepted, "waiting": self.waiting, "refused": dict(self.refused)}

    def close(self) -> None:
        for w in self._waiting.values():
            w.sock.close()
        self._waiting.clear()
        if self.client is not None:
            self.client.close()
        self._sock.close()
        self._fds_idle = []  # fds() as before: the closed socket's -1


class WallClockChannel:
    """The emulated radio on the wall clock, in front of a transport's send side.

    :meth:`send` runs the radio model at ``clock()`` and queues each surviving copy;
    a daemon thread hands it to ``transport.send`` at its arrival time. Latency in
    :attr:`stats` is measured when the copy is handed over.

    Parameters
    ----------
    transport : Transport
        Where the copies go.
    config : RadioConfig
        Knobs.
    seed : int
        Seed of the radio model.
    name : str
        Channel name (part of the seed).
    clock : callable
        Wall clock [s], default ``time.monotonic``. The radio model runs on
        ``clock() - t_start`` with ``t_start`` taken by :meth:`start`, so
        ``outages`` are in seconds since the channel started.
    """

    def __init__(
        self,
        transport: Transport,
        config: RadioConfig,
        seed: int,
        name: str,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._tx = transport
        self._model = RadioModel(config, seed, name)
        self._clock = clock
        self._heap: list[tuple[float, int, float, bytes, str | None]] = []
        self._seq = 0
        self._kind: str | None = None
        self._pending = 0
        self._cv = threading.Condition()
        self._closed = False
        self._t0 = math.nan
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        """What stopped the delivery thread (the transport's send raised), else None."""

    @property
    def stats(self) -> ChannelStats:
        return self._model.stats

    def start(self, t0: float | None = None) -> WallClockChannel:
        """Start the delivery thread (idempotent); the channel's time 0 is ``t0`` on its
        clock (default: now), so two channels of one link may share their origin."""
        if self._thread is None:
            self._t0 = self._clock() if t0 is None else t0
            self._thread = threading.Thread(
                target=self._run, name=f"radio-{self._model.name}", daemon=True
            )
            self._thread.start()
        return self

    def _emit(self, arrival: float, t_send: float, frame: bytes) -> None:
        self._seq += 1
        self._pending += 1
        heapq.heappush(self._heap, (arrival, self._seq, t_send, frame, self._kind))

    @property
    def config(self) -> RadioConfig:
        return self._model.config

    @property
    def name(self) -> str:
        return self._model.name

    @property
    def seed(self) -> int:
        return self._model.seed

    @property
    def in_flight(self) -> int:
        """Copies sent and not yet handed to the transport."""
        return self._pending

    def send(self, data: bytes, kind: str | None = None) -> None:
        """Send ``data`` now, through the emulated radio; ``kind`` (e.g. the MAVLink
        message name) also counts it in ``stats.by_kind``."""
        with self._cv:
            if self.error is not None:
                raise RuntimeError(
                    f"radio {self._model.name}: delivery stopped, the transport's send "
                    f"raised {self.error!r}"
                ) from self.error
            if self._closed:
                raise RuntimeError("channel is closed")
            if self._thread is None:
                raise RuntimeError("channel not started: call start() or use it as a context")
            self._kind = kind
            self._model.transmit(self._clock() - self._t0, data, self._emit, 1, kind)
            self._cv.notify()

    def _run(self) -> None:
        st = self._model.stats
        clock, t0 = self._clock, self._t0
        while True:
            with self._cv:
                while not self._closed:
                    wait = self._heap[0][0] - (clock() - t0) if self._heap else math.inf
                    if wait <= 0.0:
                        break
                    self._cv.wait(None if wait == math.inf else wait)
                if self._closed:
                    return
                _, _, ts, frame, kind = heapq.heappop(self._heap)
            try:
                self._tx.send(frame)
            except Exception as e:  # surfaced by send() and flush(); in flight is lost
                with self._cv:
                    self.error = e
                    self._closed = True
                    st.lost += 1 + len(self._heap)
                    self._pending = 0
                    self._heap.clear()
                return
            lat = clock() - t0 - ts
            with self._cv:
                self._pending -= 1
                st.delivered_copy(lat, 1, kind)

    def flush(self, timeout_s: float) -> bool:
        """Wait until nothing is in flight or ``timeout_s`` passed; True if everything
        sent was handed to the transport (False on a timeout, or if the delivery thread
        stopped: see :attr:`error`)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._cv:
                if self.error is not None:
                    return False
                if not self._pending:
                    return True
            time.sleep(0.001)
        return False

    def close(self) -> None:
        """Stop the thread; copies still in flight are dropped. Does not close the transport."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def __enter__(self) -> WallClockChannel:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _direction_record(ch: WallClockChannel, feed: FrameFeed) -> dict[str, object]:
    rec = ch.stats.as_dict()
    rec["garbage_bytes"] = feed.garbage_bytes
    rec["in_flight"] = ch.in_flight
    return rec


class _Pump(threading.Thread):
    """Reads one transport and sends each frame into a channel. From a UDP server it
    takes only what its peer sends: a datagram that passed the gate, or one from the
    peer's address (frames of another dialect, which the gate cannot verify); others
    are counted in ``refused`` and dropped."""

    def __init__(self, name: str, tx: Transport, feed: FrameFeed, sink: Callable) -> None:
        super().__init__(name=name, daemon=True)
        self.tx, self.feed, self.sink = tx, feed, sink
        self.stopped = threading.Event()
        self.error: BaseException | None = None
        self.refused = 0

    def _read(self) -> bytes:
        tx = self.tx
        if not isinstance(tx, UdpTransport) or tx.gate is None:
            return tx.recv(0.05)
        before = tx.not_from_peer
        data = tx.recv_from_peer(0.05)
        self.refused += tx.not_from_peer - before
        return data

    def run(self) -> None:
        try:
            while not self.stopped.is_set():
                data = self._read()
                if data:
                    for name, frame in self.feed.feed(data):
                        self.sink(name, frame)
        except BaseException as e:  # noqa: BLE001 - surfaced by the owner's check()
            if not self.stopped.is_set():
                self.error = e


class LinkEmulator:
    """Two endpoints joined by the emulated radio on the wall clock (module doc).

    Parameters
    ----------
    a, b : Transport
        The ground's side (uplink source) and the vehicle's (downlink source).
    uplink, downlink : RadioConfig
        One direction each: A -> B and B -> A.
    seed : int
        Seed of both channels (each mixes in its name).
    clock : callable
        Wall clock [s].
    """

    def __init__(
        self,
        a: Transport,
        b: Transport,
        uplink: RadioConfig,
        downlink: RadioConfig,
        seed: int,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.a, self.b = a, b
        self._clock = clock
        self.up = WallClockChannel(b, uplink, seed, "uplink", clock)
        self.down = WallClockChannel(a, downlink, seed, "downlink", clock)
        self.feed_a = FrameFeed(a.framing)
        self.feed_b = FrameFeed(b.framing)
        self._pumps = [
            _Pump("radio-in-a", a, self.feed_a, lambda k, f: self.up.send(f, k)),
            _Pump("radio-in-b", b, self.feed_b, lambda k, f: self.down.send(f, k)),
        ]
        self.t0: float | None = None

    def start(self) -> LinkEmulator:
        """Start both channels on one time origin, then the readers."""
        self.t0 = self._clock()
        self.up.start(self.t0)
        self.down.start(self.t0)
        for p in self._pumps:
            p.start()
        return self

    @property
    def elapsed_s(self) -> float:
        """Seconds since :meth:`start`."""
        return 0.0 if self.t0 is None else self._clock() - self.t0

    def check(self) -> None:
        """Raise the first error that stopped a reader or a delivery thread."""
        for p in self._pumps:
            if p.error is not None:
                raise RuntimeError(f"{p.name}: {p.error}") from p.error
        for ch in (self.up, self.down):
            if ch.error is not None:
                raise RuntimeError(f"radio {ch.name}: {ch.error}") from ch.error

    def stats(self) -> dict[str, object]:
        """Per direction: the channel's counters (per message type in ``by_kind``), the
        non-MAVLink bytes dropped (``garbage_bytes``) and the copies in flight; per
        endpoint the transport's counters where it keeps them."""
        out: dict[str, object] = {
            "elapsed_s": self.elapsed_s,
            "uplink": _direction_record(self.up, self.feed_a),
            "downlink": _direction_record(self.down, self.feed_b),
        }
        for side, tx, pump in (("a", self.a, self._pumps[0]), ("b", self.b, self._pumps[1])):
            counters = getattr(tx, "counters", None)
            if counters is not None:
                out[side] = counters()
            elif isinstance(tx, UdpTransport):
                out[side] = {
                    "datagrams_in": tx.received,
                    "datagrams_out": tx.sent,
                    "unsent": tx.unsent,
                    "not_from_peer": pump.refused,
                    **(tx.gate.stats() if tx.gate is not None else {}),
                }
        return out

    def close(self, flush_s: float = 0.0) -> None:
        """Stop reading, deliver what is in flight for up to ``flush_s`` [s], stop."""
        for p in self._pumps:
            p.stopped.set()
        if flush_s > 0:
            self.up.flush(flush_s)
            self.down.flush(flush_s)
        for p in self._pumps:
            p.join(timeout=0.5)
        self.up.close()
        self.down.close()


class _Inbox:
    """The client's side of a :class:`RadioTransport`: what the downlink delivers."""

    framing: Literal["datagram", "stream"] = "datagram"

    def __init__(self) -> None:
        self.q: queue.Queue[bytes] = queue.Queue()

    def send(self, data: bytes) -> None:
        self.q.put(data)

    def recv(self, timeout_s: float) -> bytes:
        try:
            return self.q.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return b""

    def close(self) -> None:
        pass


class RadioTransport:
    """A transport seen through the emulated radio, on the client's side, in wall time.

    What the client :meth:`send`\\ s is cut into frames and each crosses ``uplink`` to
    ``inner``; each frame ``inner`` receives crosses ``downlink`` before :meth:`recv`
    returns it (one frame per call: ``framing`` is ``"datagram"``), unless ``bypass``
    says it is not the radio's (the motion capture on the same connection).

    Parameters
    ----------
    inner : Transport
        The real connection.
    uplink, downlink : RadioConfig
        The radio's two directions.
    seed : int
        Seed of both channels.
    bypass : callable or None
        ``bypass(msgid) -> bool``: frames that skip the downlink.
    """

    framing: Literal["datagram", "stream"] = "datagram"

    def __init__(
        self,
        inner: Transport,
        uplink: RadioConfig,
        downlink: RadioConfig,
        seed: int,
        bypass: Callable[[int], bool] | None = None,
    ) -> None:
        self.inner = inner
        self._inbox = _Inbox()
        self._bypass = bypass
        self.up = WallClockChannel(inner, uplink, seed, "uplink")
        self.down = WallClockChannel(self._inbox, downlink, seed, "downlink")
        self.bypassed = 0
        self._out = FrameFeed("datagram")
        self._in = FrameFeed(inner.framing)
        self._pump = _Pump("client-radio-in", inner, self._in, self._arrived)
        t0 = time.monotonic()
        self.up.start(t0)
        self.down.start(t0)
        self._pump.start()

    def _arrived(self, name: str, frame: bytes) -> None:
        if self._bypass is not None and self._bypass(frame_msgid(frame)):
            self.bypassed += 1
            self._inbox.send(frame)
        else:
            self.down.send(frame, name)

    def send(self, data: bytes) -> None:
        for name, frame in self._out.feed(data):
            self.up.send(frame, name)

    def recv(self, timeout_s: float) -> bytes:
        if self._pump.error is not None:
            raise OSError(f"client radio: the connection failed: {self._pump.error}")
        return self._inbox.recv(timeout_s)

    def stats(self) -> dict[str, object]:
        """The two directions' counters (``by_kind`` per message type) and the frames
        that bypassed the downlink."""
        return {
            "uplink": _direction_record(self.up, self._out),
            "downlink": _direction_record(self.down, self._in),
            "bypassed": self.bypassed,
        }

    @property
    def channel_stats(self) -> tuple[ChannelStats, ChannelStats]:
        return self.up.stats, self.down.stats

    def close(self) -> None:
        self._pump.stopped.set()
        self.up.flush(0.2)
        self._pump.join(timeout=0.5)
        self.up.close()
        self.down.close()
        self.inner.close()


class NatNetServer:
    """A stand-in for OptiTrack Motive on one host: its NatNet command port and the
    unicast data stream (:mod:`flypend.link.natnet` packs the packets).

    A daemon thread answers the command port: NAT_CONNECT with NAT_SERVERINFO (NatNet
    ``version``, the data port, unicast), NAT_REQUEST_MODELDEF with the rigid bodies'
    descriptions, NAT_KEEPALIVE with nothing, anything else with
    NAT_UNRECOGNIZED_REQUEST. Every address that connected gets the frames
    :meth:`send_frame` sends, on ``data_port``, where a unicast client listens.

    Parameters
    ----------
    sock : socket.socket
        The bound command socket (see :meth:`open`).
    bodies : sequence of (int, str)
        Rigid-body ids and names of the data descriptions.
    version : (int, int)
        NatNet version of the stream.
    data_port : int
        Port the clients listen on for frames.
    clock_hz : int
        Ticks per second of the frames' high-resolution time stamps.

    Attributes
    ----------
    clients : list of (str, int)
        Addresses that sent NAT_CONNECT, in order.
    requests : dict of int to int
        Command-port requests by message id; ``malformed`` counts packets that were no
        NatNet packet.
    """

    def __init__(
        self,
        sock: socket.socket,
        bodies: list[tuple[int, str]],
        version: tuple[int, int],
        data_port: int,
        clock_hz: int,
    ) -> None:
        from . import natnet

        self._nn = natnet
        self._sock = sock
        self.bodies = list(bodies)
        self.version = version
        self.data_port = data_port
        self.clock_hz = clock_hz
        self.clients: list[tuple[str, int]] = []
        self.requests: dict[int, int] = {}
        self.malformed = 0
        self.frames_sent = 0
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="natnet-command", daemon=True)
        self._thread.start()

    @classmethod
    def open(
        cls,
        bodies: list[tuple[int, str]],
        *,
        version: tuple[int, int] = (4, 1),
        host: str = "127.0.0.1",
        command_port: int = 0,
        data_port: int | None = None,
        clock_hz: int = 10_000_000,
    ) -> NatNetServer:
        """Bind the command port on ``host`` (0: any free port); ``data_port`` None: a
        port free on ``host`` now (the client binds it when it connects)."""
        if data_port is None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind((host, 0))
                data_port = probe.getsockname()[1]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, command_port))
            sock.settimeout(0.1)
        except OSError:
            sock.close()
            raise
        return cls(sock, bodies, version, data_port, clock_hz)

    @property
    def command_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def _serve(self) -> None:
        nn = self._nn
        while not self._closed.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError, InterruptedError):
                continue
            except OSError:
                return  # closed
            got = nn.read_header(data)
            if got is None:
                self.malformed += 1
                continue
            mid = got[0]
            self.requests[mid] = self.requests.get(mid, 0) + 1
            if mid == nn.NAT_CONNECT:
                reply = nn.pack_server_info(
                    version=self.version, data_port=self.data_port, clock_hz=self.clock_hz
                )
                with self._lock:
                    if addr not in self.clients:
                        self.clients.append(addr)
            elif mid == nn.NAT_REQUEST_MODELDEF:
                reply = nn.pack_model_def(self.bodies, self.version)
            elif mid == nn.NAT_KEEPALIVE:
                continue
            else:
                reply = nn.pack_packet(nn.NAT_UNRECOGNIZED_REQUEST, b"")
            try:
                self._sock.sendto(reply, addr)
            except OSError:
                pass

    def send_frame(self, packet: bytes) -> int:
        """Send one NAT_FRAMEOFDATA packet to every connected client's data port; the
        number of clients it went to."""
        with self._lock:
            targets = [(host, self.data_port) for host, _ in self.clients]
        n = 0
        for t in dict.fromkeys(targets):
            try:
                self._data.sendto(packet, t)
                n += 1
            except OSError:
                pass
        self.frames_sent += 1
        return n

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=1.0)
        self._sock.close()
        self._data.close()

    def __enter__(self) -> NatNetServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def probe_udp(address: tuple[str, int], request: bytes, timeout_s: float) -> bytes | None:
    """Send ``request`` to a UDP ``address`` and return the first reply within
    ``timeout_s`` [s], or None (no answer, or the port refused)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(max(timeout_s, 1e-3))
        try:
            s.sendto(request, address)
            return s.recvfrom(65535)[0]
        except OSError:  # timeout, refused, unreachable
            return None


def probe_tcp(address: tuple[str, int], timeout_s: float) -> str | None:
    """None if a TCP connection to ``address`` opens within ``timeout_s`` [s], else why
    not (the OS's reason, or "timed out")."""
    try:
        with socket.create_connection(address, timeout=max(timeout_s, 1e-3)):
            return None
    except TimeoutError:
        return "timed out"
    except OSError as exc:
        return exc.strerror or str(exc)


def port_free(proto: str, port: int) -> bool:
    """True if ``port`` can be bound for ``proto`` ("tcp" or "udp") on 127.0.0.1 and on
    every address (0.0.0.0): nobody else listens there (the socket is closed again)."""
    kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
    for host in ("127.0.0.1", "0.0.0.0"):
        s = socket.socket(socket.AF_INET, kind)
        try:
            s.bind((host, port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the system's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (the system's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unix_socket_free(path: str | os.PathLike[str]) -> bool:
    """True if the Unix socket ``path`` is absent, or a leftover nobody listens on
    (removed here); False if something listens there (or cannot be asked)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        return True
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(path)
    except ConnectionRefusedError:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        return True
    except OSError:
        return False
    finally:
        s.close()
    return False
