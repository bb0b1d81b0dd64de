"""Whom a UDP server answers: the peer gate, the server transports, on loopback."""

from __future__ import annotations

import select
import socket
import time

import pytest

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.peer import FrameCheck, PeerGate
from flypend.link.signing import SigningConfig, timestamp_from_unix
from flypend.link.transport import MavutilTransport, UdpPort, UdpTransport

SCALE = ThrustScale(20.0)
#: Only keeps a broken run from hanging (no time budget).
HANG_S = 60.0
KEY = bytes(range(32))
UNIX0 = 1_800_000_000.0


class Clock:
    """A settable clock [s]."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _signed(key: bytes, link_id: int, wall: Clock, **ids) -> LinkEnd:
    cfg = SigningConfig(key, link_id, timestamp_from_unix(wall()), clock=wall)
    return LinkEnd.ground(thrust_scale=SCALE, signing=cfg, **ids)


A, B, C = ("127.0.0.1", 40001), ("127.0.0.1", 40002), ("127.0.0.1", 40003)


def test_signed_gate_moves_only_on_verified_frames():
    wall, mono = Clock(UNIX0), Clock()
    gate = PeerGate(
        FrameCheck(SigningConfig(KEY, 0, timestamp_from_unix(UNIX0), clock=wall)), 3.0, mono
    )
    ground = _signed(KEY, 2, wall)
    stranger = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    forger = _signed(bytes(32), 2, wall)
    assert not gate.offer(stranger.pack_heartbeat(6, 8, 0, 0, 4), C).changed
    assert gate.peer is None  # an unsigned stranger first gets nothing either
    first = ground.pack_command(0, (0.0, 0.0, 0.0), 9.8)
    o = gate.offer(first, A)
    assert o.from_peer and o.changed and gate.peer == A
    for _ in range(400):  # the flood: unsigned heartbeats from system 42
        o = gate.offer(stranger.pack_heartbeat(6, 8, 0, 0, 4), C)
        assert not o.from_peer and not o.changed
    assert not gate.offer(forger.pack_arm(True), C).changed  # wrong key
    assert not gate.offer(first, C).changed  # the peer's own frame replayed elsewhere
    junk = bytes.fromhex("fd 00 00 00 00 00 00 52 00 00 00 00")
    assert not gate.offer(junk, C).changed
    assert gate.peer == A and gate.changes == 1
    assert gate.refused == {"unsigned": 401, "bad_signature": 1, "replay": 1, "bad_crc": 1}
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), B).changed  # the peer moved
    assert gate.peer == B


def test_unsigned_gate_stays_with_the_first_system_while_it_is_alive():
    mono = Clock()
    gate = PeerGate(FrameCheck(None), peer_timeout_s=3.0, clock=mono)
    ground = LinkEnd.ground(thrust_scale=SCALE)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), A).changed
    mono.t = 2.9
    o = gate.offer(other.pack_heartbeat(6, 8, 0, 0, 4), C)
    assert not o.from_peer and not o.changed and gate.peer == A
    assert gate.offer(ground.pack_command(0, (0, 0, 0), 9.8), A).from_peer  # alive again
    mono.t = 5.8
    assert not gate.offer(other.pack_heartbeat(6, 8, 0, 0, 4), C).changed
    assert gate.refused == {"other_system": 2}
    mono.t = 5.9 + 3.0  # the peer fell silent for more than the timeout
    assert gate.offer(other.pack_heartbeat(6, 8, 0, 0, 4), C).changed and gate.peer == C
    assert gate.peer_system == 42
    # now the first system is the stranger, until 42 falls silent
    assert not gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), A).changed


def test_unsigned_gate_keeps_the_address_against_a_copied_system_id():
    """Without a key a system id proves nothing: the issue's stranger copying system 255
    from another port does not take the port while the peer is heard; a restarted
    client (a new port) gets it once the old one has been silent for the timeout."""
    mono = Clock()
    gate = PeerGate(FrameCheck(None), peer_timeout_s=3.0, clock=mono)
    ground = LinkEnd.ground(thrust_scale=SCALE)
    spoof = LinkEnd.ground(thrust_scale=SCALE)  # system 255 too
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), A).changed
    for k in range(200):
        mono.t = 0.01 * k
        o = gate.offer(spoof.pack_heartbeat(6, 8, 0, 0, 4), B)
        assert not o.from_peer and not o.changed
        if k % 50 == 0:
            assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), A).from_peer
    assert gate.peer == A and gate.changes == 1 and gate.refused == {"other_address": 200}
    mono.t = 1.5 + 3.1  # A silent for longer than the timeout: a restarted client may come
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), B).changed
    assert gate.peer == B and gate.changes == 2


def test_signed_gate_lets_the_peer_system_move_to_a_new_port():
    """With a key only a key holder can sign: the same system on a new port is the
    restarted client, another system is not."""
    wall, mono = Clock(UNIX0), Clock()
    gate = PeerGate(
        FrameCheck(SigningConfig(KEY, 0, timestamp_from_unix(UNIX0), clock=wall)), 3.0, mono
    )
    ground = _signed(KEY, 2, wall)
    other = _signed(KEY, 2, wall, system_id=42)
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), A).changed
    assert not gate.offer(other.pack_heartbeat(6, 8, 0, 0, 4), C).changed
    assert gate.offer(ground.pack_heartbeat(6, 8, 0, 0, 4), B).changed  # a restarted client
    assert gate.peer == B and gate.changes == 2 and gate.refused == {"other_system": 1}


def _send(sock: socket.socket, data: bytes, to: tuple[str, int]) -> None:
    sock.sendto(data, to)


def _recv_all(tr: UdpTransport, n: int) -> list[bytes]:
    out = []
    for _ in range(50):
        data = tr.recv(0.1)
        if data:
            out.append(data)
        if len(out) >= n:
            break
    return out


def test_udp_server_transport_answers_only_its_peer_on_loopback():
    server = UdpTransport.open()  # no remote: a server
    addr = server.local_address
    ground = LinkEnd.ground(thrust_scale=SCALE)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        server,
    ):
        peer.bind(("127.0.0.1", 0))
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.2)
        _send(stranger, b"\xfd\x00" + bytes(10), addr)  # junk first: no peer
        _send(peer, ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
        for _ in range(5):
            _send(stranger, other.pack_heartbeat(6, 8, 0, 0, 4), addr)
        got = _recv_all(server, 7)
        assert len(got) == 7  # everything is received and handed on...
        assert server.remote == peer.getsockname()  # ...but the peer keeps the address
        server.send(b"reply")
        peer.settimeout(5.0)
        assert peer.recvfrom(100)[0] == b"reply"
        with pytest.raises(TimeoutError):
            stranger.recvfrom(100)
        assert server.gate.refused == {"bad_crc": 1, "other_system": 5}


def test_mavutil_udpin_strings_open_a_gated_server_that_checks_signatures():
    with UdpTransport.open() as probe:
        port = probe.local_address[1]
    server = MavutilTransport.open(f"udpin:127.0.0.1:{port}", signing_key=KEY)
    try:
        assert isinstance(server, UdpTransport) and server.local_address[1] == port
        assert server.gate.check.verifier is not None
        unsigned = LinkEnd.ground(thrust_scale=SCALE)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(unsigned.pack_heartbeat(6, 8, 0, 0, 4), ("127.0.0.1", port))
            assert _recv_all(server, 1)
        assert server.remote is None and server.gate.refused == {"unsigned": 1}
    finally:
        server.close()
    for bad in ("udpin:127.0.0.1:99999", "udp:127.0.0.1:70000"):
        with pytest.raises(ValueError, match="with a port 0..65535"):
            MavutilTransport.open(bad)


def test_a_broadcast_client_locks_onto_the_first_verified_sender_only():
    ground = LinkEnd.ground(thrust_scale=SCALE)
    vehicle = LinkEnd.vehicle(thrust_scale=SCALE)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as announced,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as real,
    ):
        for s in (announced, stranger, real):
            s.bind(("127.0.0.1", 0))
            s.settimeout(5.0)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        # udpbcast's transport, with a loopback address standing in for the broadcast one
        tr = UdpTransport(
            sock, None, PeerGate(FrameCheck(None)), until_peer=announced.getsockname()
        )
        with tr:
            tr.send(ground.pack_heartbeat(6, 8, 0, 0, 4))
            assert announced.recvfrom(100)[0][0] == 0xFD  # before a peer: to the address
            stranger.sendto(b"hello", tr.local_address)  # mavutil would lock onto this
            assert _recv_all(tr, 1) and tr.remote == announced.getsockname()
            real.sendto(vehicle.pack_heartbeat(2, 12, 0, 0, 3), tr.local_address)
            assert _recv_all(tr, 1) and tr.remote == real.getsockname()
            tr.send(b"reply")
            assert real.recvfrom(100)[0] == b"reply"


def _drain_all(tr: UdpTransport, want: int, hang_s: float = 30.0) -> list:
    out = []
    end = time.monotonic() + hang_s
    while len(out) < want and time.monotonic() < end:
        got = tr.recv_datagram(0.05)
        if got is not None:
            out.append(got)
    return out


def test_the_peers_lane_takes_its_datagrams_and_only_its():
    """A server with ``lane=True``: once locked, the peer's datagrams arrive on a socket
    of their own (Linux prefers a connected socket), strangers' on the server socket;
    no third socket can join the port; the lane follows a new peer."""
    gate = PeerGate(FrameCheck(None), peer_timeout_s=0.3)
    server = UdpTransport.open(gate=gate, lane=True, rcvbuf=1 << 20)
    addr = server.local_address
    ground = LinkEnd.ground(thrust_scale=SCALE)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        server,
    ):
        peer.bind(("127.0.0.1", 0))
        stranger.bind(("127.0.0.1", 0))
        assert len(server.fds()) == 1 and not server.has_lane
        peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
        assert _drain_all(server, 1)[0][1].changed and server.has_lane
        assert server.lanes == 1 and server.lane_failures == 0
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        with pytest.raises(OSError):
            intruder.bind(addr)  # the port stays closed to others
        intruder.close()
        for _ in range(20):
            peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
            stranger.sendto(other.pack_heartbeat(6, 8, 0, 0, 4), addr)
        lane_fd, server_fd = server.fds()
        got = _drain_all(server, 40)
        assert [o.from_peer for _, o in got[:20]] == [True] * 20  # the peer's come first
        assert gate.refused == {"other_system": 20}
        assert server.drops() == {"server": 0, "peer": 0}
        server.send(b"reply")
        peer.settimeout(5.0)
        assert peer.recvfrom(100) == (b"reply", addr)
        time.sleep(0.4)  # the peer falls silent; the stranger takes the port and the lane
        stranger.sendto(other.pack_heartbeat(6, 8, 0, 0, 4), addr)
        assert _drain_all(server, 1)[0][1].changed and server.lanes == 2
        for _ in range(5):
            peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
        assert [o.from_peer for _, o in _drain_all(server, 5)] == [False] * 5


def test_a_flooded_lane_server_reads_strangers_in_batches(monkeypatch):
    from flypend.link import transport
    from flypend.link.transport import STRANGER_BATCH

    monkeypatch.setattr(transport, "STRANGER_EVERY_S", 600.0)  # one batch in this test
    gate = PeerGate(FrameCheck(None))
    server = UdpTransport.open(gate=gate, lane=True)
    addr = server.local_address
    ground = LinkEnd.ground(thrust_scale=SCALE)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        server,
    ):
        peer.bind(("127.0.0.1", 0))
        peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
        _drain_all(server, 1)
        for _ in range(3 * STRANGER_BATCH):
            stranger.sendto(b"junk", addr)
        time.sleep(0.1)
        n = 0
        while server.recv_datagram(0.0) is not None:  # without waiting: one batch
            n += 1
        assert n == STRANGER_BATCH
        assert server.fds() == server.fds()[:1]  # the server socket waits for its turn
        peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
        assert server.recv_datagram(5.0)[1].from_peer  # the peer still gets through


def test_a_drain_reads_only_the_sockets_select_found_ready():
    """``ready`` (what a ``select`` on ``fds()`` found): the lane and the server
    socket are each read only with their own file descriptor in it, so a drain makes
    no read that would find nothing; without ``ready`` both are read, as before."""
    gate = PeerGate(FrameCheck(None))
    port = UdpPort("127.0.0.1", 0, "radio", gate, lane=True)
    addr = port.address
    ground = LinkEnd.ground(thrust_scale=SCALE)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        try:
            peer.bind(("127.0.0.1", 0))
            stranger.bind(("127.0.0.1", 0))
            peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
            (server_fd,) = port.fds()
            r, _, _ = select.select(port.fds(), [], [], HANG_S)
            assert r == [server_fd] and len(list(port.drain(ready=r))) == 1
            lane_fd, server_fd = port.fds()  # the lane opened
            peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
            stranger.sendto(other.pack_heartbeat(6, 8, 0, 0, 4), addr)
            end = time.monotonic() + HANG_S
            while len(select.select(port.fds(), [], [], 0.05)[0]) < 2:
                assert time.monotonic() < end
            assert list(port.drain(ready=[])) == []  # none ready: nothing read
            (got,) = list(port.drain(ready=[lane_fd]))  # the lane's alone
            assert got[1].from_peer
            assert [o.from_peer for _, o in port.drain(ready=[server_fd])] == [False]
            assert select.select(port.fds(), [], [], 0.0)[0] == []
            for _ in range(2):
                peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
                stranger.sendto(other.pack_heartbeat(6, 8, 0, 0, 4), addr)
            while len(select.select(port.fds(), [], [], 0.05)[0]) < 2:
                assert time.monotonic() < end
            got = list(port.drain())  # None: every socket, the lane's first
            assert [o.from_peer for _, o in got] == [True, True, False, False]
        finally:
            port.close()


def test_fds_change_only_with_a_bump_or_while_timed(monkeypatch):
    """The contract of FDS_CHANGES: between two fds() calls of a lane server the list is
    the same object unless FDS_CHANGES moved or fds_timed() was true at the first (the
    lane opened, a stranger batch used up, opened again, the peer fell silent, close)."""
    from flypend.link import transport
    from flypend.link.transport import FDS_CHANGES, STRANGER_BATCH

    monkeypatch.setattr(transport, "STRANGER_EVERY_S", 0.05)
    gate = PeerGate(FrameCheck(None), peer_timeout_s=0.3)
    server = UdpTransport.open(gate=gate, lane=True, rcvbuf=1 << 20)
    addr = server.local_address
    ground = LinkEnd.ground(thrust_scale=SCALE)
    state = {"fds": server.fds(), "n": FDS_CHANGES[0], "timed": server.fds_timed()}
    seen = {"bumps": 0, "timed": 0}

    def watch() -> None:
        fds, n = server.fds(), FDS_CHANGES[0]
        if fds is not state["fds"]:
            assert n != state["n"] or state["timed"], (fds, state)
            seen["bumps" if n != state["n"] else "timed"] += 1
        state.update(fds=fds, n=n, timed=server.fds_timed())

    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        peer.bind(("127.0.0.1", 0))
        for k in range(6 * STRANGER_BATCH):
            if k % 3 == 0:
                peer.sendto(ground.pack_heartbeat(6, 8, 0, 0, 4), addr)
            stranger.sendto(b"junk", addr)
            if k % 50 == 0:
                time.sleep(0.06)
            watch()
            while server.recv_datagram(0.0) is not None:
                watch()
            watch()
        time.sleep(0.4)  # the peer falls silent
        watch()
        server.close()
        watch()
    assert server.lanes == 1 and seen["bumps"] >= 2
    assert not transport.TcpClientTransport("127.0.0.1", 9).fds_timed()


def test_a_tcp_client_bumps_fds_changes_on_connect_and_drop():
    from flypend.link.transport import FDS_CHANGES, TcpClientTransport

    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    client = TcpClientTransport(*listener.getsockname())
    try:
        n = FDS_CHANGES[0]
        assert client.fds() == []
        client.recv(0.0)  # dials
        assert FDS_CHANGES[0] == n + 1 and len(client.fds()) == 1
        conn, _ = listener.accept()
        conn.close()
        for _ in range(100):
            client.recv(0.05)
            if not client.fds():
                break
        assert client.fds() == [] and FDS_CHANGES[0] == n + 2
    finally:
        client.close()
        listener.close()
