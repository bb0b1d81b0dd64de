"""Wall-clock transports on loopback: UDP round trip, the radio on the wall clock, mavutil."""

from __future__ import annotations

import errno
import os
import socket
import time

import pytest

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.framing import FrameSplitter
from flypend.link.peer import FrameCheck, PeerGate
from flypend.link.radio import RadioConfig, VirtualChannel
from flypend.link.transport import (
    DATAGRAM_BATCH_BYTES,
    MavutilTransport,
    Transport,
    UdpPort,
    UdpTransport,
    WallClockChannel,
    check_connection,
    check_endpoint,
    check_tty_baud,
    open_endpoint,
    tty_baud_rates,
)

SCALE = ThrustScale(20.0)
#: Only keeps a broken run from hanging: no assertion here is a time budget. Every wait
#: ends on what must happen (n datagrams, nothing in flight, the thread's error), so a
#: slow machine only makes the test slower.
HANG_S = 120.0


def recv_all(tr, n):
    """The next ``n`` datagrams of ``tr`` with their arrival times (all of them,
    however long they take)."""
    out = []
    end = time.monotonic() + HANG_S
    while len(out) < n:
        assert time.monotonic() < end, f"{len(out)} of {n} datagrams arrived"
        data = tr.recv(0.05)
        if data:
            out.append((time.monotonic(), data))
    return out


def test_udp_loopback_round_trip_on_random_ports():
    with UdpTransport.open() as a, UdpTransport.open() as b:
        assert a.local_address[0] == "127.0.0.1" and a.local_address[1] != 0
        assert isinstance(a, Transport)
        a.remote = b.local_address
        b_reply = b  # replies go to the last sender (udpin style)
        g = LinkEnd.ground(thrust_scale=SCALE)
        v = LinkEnd.vehicle(thrust_scale=SCALE)
        a.send(g.pack_command(42, (0.1, 0.2, 0.3), 12.0))
        a.send(g.pack_arm(True))
        got = []
        for t, data in recv_all(b, 2):
            got += v.feed(data, t)
        assert [type(m).__name__ for m in got] == ["AttitudeTargetCmd", "CommandLong"]
        assert got[0].time_boot_ms == 42 and got[0].a_mps2 == pytest.approx(12.0)
        b_reply.send(v.pack_command_ack(400, 0, 255, 190))
        ((t, data),) = recv_all(a, 1)
        (ack,) = g.feed(data, t)
        assert ack.command == 400 and ack.result == 0
        assert b.recv(0.01) == b""  # nothing more: a timeout gives empty bytes


def test_udp_port_joins_frames_into_datagrams_that_split_into_the_same_frames():
    """A lockstep step's frames in as few datagrams as fit the batch size: each
    datagram whole frames, none over the limit unless one frame is, the order kept."""
    g = LinkEnd.ground(thrust_scale=SCALE)
    frames = [g.pack_command(k, (0.1 * k, 0.0, 0.0), 9.8) for k in range(40)]
    frames.insert(7, g.pack_heartbeat(6, 8, 0, 0, 4))
    n = len(frames[0])
    with UdpTransport.open() as client:
        port = UdpPort("127.0.0.1", 0, "radio", PeerGate(FrameCheck(None)))
        try:
            client.remote = port.address
            client.send(g.pack_heartbeat(6, 8, 0, 0, 4))  # the port takes its peer
            ((_, offer),) = list(_wait_drain(port))
            assert offer.from_peer
            limit = 3 * n + 1  # three commands fit, a fourth does not
            port.send_frames(frames, limit=limit)
            port.send_frames([frames[0]], limit=n - 1)  # a frame longer than the limit
            port.send_frames([])  # nothing: no datagram
            got = [data for _, data in recv_all(client, 15)]
            assert client.recv(0.05) == b""
        finally:
            port.close()
    batches = got[:-1]
    assert all(len(d) <= limit for d in batches) and got[-1] == frames[0]
    sp = FrameSplitter()
    assert [f for d in batches for f in sp.feed(d)] == frames and sp.flush() == 0
    # as few as fit: each datagram is full, the next one's first frame would not fit
    firsts = [len(FrameSplitter().feed(d)[0]) for d in batches[1:]]
    assert all(len(d) + f > limit for d, f in zip(batches, firsts, strict=False))
    assert DATAGRAM_BATCH_BYTES == 1500 - 20 - 8


def _wait_drain(port):
    end = time.monotonic() + HANG_S
    while time.monotonic() < end:
        got = list(port.drain())
        if got:
            return got
        time.sleep(0.005)
    raise AssertionError("nothing arrived")


def test_udp_without_remote_drops_and_counts():
    with UdpTransport.open() as a:
        a.send(b"x")
        assert a.unsent == 1


def test_wall_clock_channel_applies_the_same_model():
    cfg = RadioConfig(latency_s=0.02, loss_rate=0.3)
    with UdpTransport.open() as rx, UdpTransport.open(remote=rx.local_address) as tx:
        g = LinkEnd.ground(thrust_scale=SCALE)
        v = LinkEnd.vehicle(thrust_scale=SCALE)
        frames = [g.pack_command(i, (0.0, 0.0, 0.0), 5.0) for i in range(60)]
        sent_at = {}
        with WallClockChannel(tx, cfg, seed=9, name="uplink") as ch:
            for i, fr in enumerate(frames):
                sent_at[i] = time.monotonic()
                ch.send(fr)
            assert ch.flush(HANG_S)  # returns as soon as nothing is in flight
            got = []
            for t, data in recv_all(rx, 60 - ch.stats.lost):
                got += [(t, m) for m in v.feed(data, t)]
        # the same seed on virtual time loses exactly the same frames
        vc = VirtualChannel(cfg, 9, "uplink")
        for i, fr in enumerate(frames):
            vc.send(i * 0.001, fr)
        expected = [int(m.time_boot_ms) for _, fr in vc.pop_due(1e9) for m in v.feed(fr, 0.0)]
        assert [m.time_boot_ms for _, m in got] == expected
        assert ch.stats.lost == vc.stats.lost > 0
        # arrival never earlier than the emulated latency
        assert all(t - sent_at[m.time_boot_ms] >= 0.02 for t, m in got)
        assert ch.stats.mean_latency_s >= 0.02


def test_wall_clock_channel_refuses_sends_before_start_and_after_close():
    with UdpTransport.open() as tr:
        ch = WallClockChannel(tr, RadioConfig.ideal(), seed=1, name="x")
        with pytest.raises(RuntimeError, match="not started"):
            ch.send(b"x")
        ch.start()
        ch.close()
        with pytest.raises(RuntimeError, match="closed"):
            ch.send(b"x")


def test_wall_clock_outage_is_relative_to_start():
    cfg = RadioConfig.ideal(outages=((0.0, 30.0),))
    with UdpTransport.open() as rx, UdpTransport.open(remote=rx.local_address) as tx:
        with WallClockChannel(tx, cfg, seed=1, name="x") as ch:
            for _ in range(5):
                ch.send(b"frame")
            assert ch.flush(HANG_S)
        assert ch.stats.lost_outage == 5 and rx.recv(0.05) == b""


def test_transport_contract():
    """Every transport: framing declared, empty bytes on timeout, send never raises."""
    with UdpTransport.open() as probe:
        port = probe.local_address[1]
    made = [UdpTransport.open(), MavutilTransport.open(f"udpin:127.0.0.1:{port}")]
    try:
        for tr in made:
            assert isinstance(tr, Transport)
            assert tr.framing in ("datagram", "stream")
            assert tr.recv(0.01) == b""
            tr.send(b"nobody listens")  # no peer yet: dropped, no exception
    finally:
        for tr in made:
            tr.close()


def test_mavutil_connection_strings_on_loopback():
    with UdpTransport.open() as probe:
        port = probe.local_address[1]
    server = MavutilTransport.open(f"udpin:127.0.0.1:{port}")
    client = MavutilTransport.open(f"udpout:127.0.0.1:{port}")
    try:
        assert server.framing == client.framing == "datagram"
        g = LinkEnd.ground(thrust_scale=SCALE)
        v = LinkEnd.vehicle(thrust_scale=SCALE)
        client.send(g.pack_heartbeat(6, 8, 0, 0, 4))
        ((t, data),) = recv_all(server, 1)
        (hb,) = v.feed(data, t)
        assert hb.system_id == 255
        server.send(v.pack_heartbeat(2, 12, 0, 0, 3))  # back to the client that spoke
        ((t, data),) = recv_all(client, 1)
        assert g.feed(data, t)[0].mav_type == 2
    finally:
        server.close()
        client.close()


class _FailingSocket:
    """A UDP socket stand-in whose sendto fails with one errno (no traffic anywhere)."""

    def __init__(self, code):
        self.code = code
        self.closed = False

    def sendto(self, data, addr):
        raise OSError(self.code, os.strerror(self.code))

    def close(self):
        self.closed = True


@pytest.mark.parametrize("code", [errno.ENETUNREACH, errno.EHOSTUNREACH, errno.ENOBUFS])
def test_udp_send_rides_out_a_network_that_comes_and_goes(code):
    tr = UdpTransport(_FailingSocket(code), ("127.0.0.1", 9))
    tr.send(b"a")
    tr.send(b"b")
    assert tr.unsent == 2 and tr.send_errors == {errno.errorcode[code]: 2}


def test_udp_send_raises_other_os_errors():
    tr = UdpTransport(_FailingSocket(errno.EINVAL), ("127.0.0.1", 9))
    with pytest.raises(OSError):
        tr.send(b"a")


class _BrokenTransport:
    framing = "datagram"

    def __init__(self):
        self.sent = 0

    def send(self, data):
        self.sent += 1
        raise OSError(errno.EINVAL, "broken")

    def recv(self, timeout_s):
        return b""

    def close(self):
        pass


def test_wall_clock_channel_reports_a_dead_delivery_thread():
    tx = _BrokenTransport()
    with WallClockChannel(tx, RadioConfig.ideal(), seed=1, name="up") as ch:
        ch.send(b"x")
        end = time.monotonic() + HANG_S
        while ch.error is None:
            assert time.monotonic() < end, "the delivery thread never reported its error"
            time.sleep(0.005)
        assert isinstance(ch.error, OSError) and tx.sent == 1
        with pytest.raises(RuntimeError, match="delivery stopped") as info:
            ch.send(b"y")
        assert info.value.__cause__ is ch.error
        assert not ch.flush(0.1)  # the frame never reached the transport...
        assert ch.stats.lost == 1 and ch.stats.delivered == 0  # ...and counts as lost


def test_tcp_server_serves_the_first_client_that_says_hello():
    """Connecting proves nothing: the client that passes its hello check is served,
    silent ones wait and are closed (idle, crowded), talkers that never pass too
    (no_hello), and every client after the chosen one at once."""
    import socket

    from flypend.link.transport import TcpServer

    class Clock:
        t = 0.0

        def __call__(self):
            return self.t

    clock = Clock()

    def hello():
        seen = bytearray()

        def check(data):
            seen.extend(data)
            return b"HELLO" in seen

        return check

    server = TcpServer.open(
        ("127.0.0.1", 0), hello, max_pending=3, idle_timeout_s=5.0, max_greeting=64,
        clock=clock,
    )  # fmt: skip
    addr = server.local_address

    def pump(until, hang_s=HANG_S):
        end = time.monotonic() + hang_s
        while not until():
            assert time.monotonic() < end
            r, _, _ = __import__("select").select(server.fds(), [], [], 0.05)
            server.service(r)

    def closed(c):
        c.settimeout(HANG_S)
        try:
            return c.recv(100) == b""
        except ConnectionResetError:
            return True

    clients = []
    try:
        silent = [socket.create_connection(addr) for _ in range(3)]
        clients += silent
        pump(lambda: server.accepted == 3)
        assert server.waiting == 3 and server.client is None
        crowd = socket.create_connection(addr)  # a fourth: the longest waiting goes
        clients.append(crowd)
        pump(lambda: server.accepted == 4)
        assert closed(silent[0]) and server.refused == {"crowded": 1}
        talker = socket.create_connection(addr)  # the next-longest waiting goes
        clients.append(talker)
        pump(lambda: server.accepted == 5)
        assert closed(silent[1])
        talker.sendall(b"x" * 100)  # talks, but never the hello
        pump(lambda: "no_hello" in server.refused)
        clock.t = 6.0  # the silent ones have waited too long
        pump(lambda: "idle" in server.refused)
        assert server.refused == {"crowded": 2, "no_hello": 1, "idle": 2}
        assert closed(silent[2]) and closed(crowd)
        px4 = socket.create_connection(addr)
        clients.append(px4)
        px4.sendall(b"HEL")
        pump(lambda: server.accepted == 6)
        px4.sendall(b"LO, I am PX4")
        pump(lambda: server.client is not None)
        chosen = server.client
        assert chosen.greeting == b"HELLO, I am PX4"
        assert chosen.address == px4.getsockname()
        chosen.send(b"sensors")
        px4.settimeout(HANG_S)
        assert px4.recv(100) == b"sensors"
        late = socket.create_connection(addr)
        clients.append(late)
        pump(lambda: "second_client" in server.refused)
        assert closed(late) and server.waiting == 0
    finally:
        for c in clients:
            c.close()
        server.close()


@pytest.mark.parametrize(
    "url",
    [
        "udpin:127.0.0.1", "udpout:127.0.0.1:0", "tcp:127.0.0.1:65536", "tcpin::5760",
        "udpout: :14550", "udpin:127.0.0.1:\u00b2", "tcp:h:" + "9" * 5000, "http://x",
        "serial:", "ttyUSB0", "", "pty",
    ],
)  # fmt: skip
def test_check_endpoint_refuses_what_open_endpoint_refuses_with_its_words(url):
    """One parser: the check (nothing opened) and the opener refuse alike."""
    with pytest.raises(ValueError) as checked:
        check_endpoint(url)
    with pytest.raises(ValueError) as opened:
        open_endpoint(url).close()
    assert str(checked.value) == str(opened.value)
    assert "\n" not in str(checked.value)


def test_check_endpoint_takes_every_kind_open_endpoint_opens():
    for url in ("udpin:127.0.0.1:0", "udpout:127.0.0.1:9", "tcpin:127.0.0.1:0",
                "tcp:127.0.0.1:9", "pty:", "/dev/ttyUSB7", "serial:ttyS0"):  # fmt: skip
        check_endpoint(url)
    end = open_endpoint("pty:")
    try:
        assert os.path.exists(end.path)
    finally:
        end.close()


def test_tty_baud_rates_are_the_termios_constants():
    import termios

    rates = tty_baud_rates()
    assert 0 not in rates and {50, 9600, 57600, 115200, 921600} <= set(rates)
    assert all(getattr(termios, f"B{r}") is not None for r in rates)
    check_tty_baud(57600)
    for bad in (250000, 57601, 0, -9600):
        with pytest.raises(ValueError, match="not a standard termios rate"):
            check_tty_baud(bad)


def test_check_connection_checks_mavutils_bare_host_port_too():
    check_connection("127.0.0.1:14550")  # mavutil's UDP server
    check_connection("/dev/ttyUSB0")  # a serial device passes
    for bad in ("127.0.0.1:99999", "udpin:0.0.0.0:65536", "udpout:127.0.0.1:0"):
        with pytest.raises(ValueError, match="with a port"):
            check_connection(bad)
    with pytest.raises(ValueError, match="with a port 0..65535"):
        MavutilTransport.open("localhost:70000")


def test_port_free_sees_a_bound_port_and_free_tcp_port_gives_one():
    import socket

    from flypend.link.transport import free_tcp_port, port_free

    port = free_tcp_port()
    assert 0 < port < 65536
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        assert not port_free("tcp", port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        u.bind(("127.0.0.1", 0))
        taken = u.getsockname()[1]
        assert not port_free("udp", taken)
    assert port_free("udp", taken)  # closed again: free (nobody else binds in a test)


def test_unix_socket_free_removes_only_a_leftover(tmp_path):
    import socket

    from flypend.link.transport import unix_socket_free

    path = tmp_path / "px4-sock-1"
    assert unix_socket_free(path)  # absent
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as server:
        server.bind(str(path))
        server.listen()
        assert not unix_socket_free(path) and path.exists()  # someone listens
    assert path.exists()  # closed without unlink: a leftover, as a killed PX4 leaves
    assert unix_socket_free(path) and not path.exists()


def test_tcp_server_keeps_its_fd_list_while_no_client_waits():
    """``fds()`` is the same list object while no client waits (a serve loop compares
    it by identity), a new one with the waiting client, and the closed socket's -1
    after ``close``."""
    import select
    import socket

    from flypend.link.transport import TcpServer

    server = TcpServer.open(("127.0.0.1", 0), lambda: lambda data: False)
    try:
        idle = server.fds()
        assert server.fds() is idle and idle == [server._sock.fileno()]
        with socket.create_connection(server.local_address):
            end = time.monotonic() + HANG_S
            while not server.waiting:
                assert time.monotonic() < end
                server.service(select.select(server.fds(), [], [], 0.05)[0])
            assert len(server.fds()) == 2 and server.fds()[0] == idle[0]
    finally:
        server.close()
    assert server.fds() == [-1]


def test_tcp_client_recv_without_a_wait_reads_what_is_there_and_sees_the_close():
    """``recv(0.0)`` (the relay's read) is one non-blocking read: nothing there is b""
    with the connection kept, the server's bytes come whole, its close drops the
    connection (to redial)."""
    from flypend.link.transport import TcpClientTransport

    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    cli = TcpClientTransport(*srv.getsockname(), retry_s=0.05)
    try:
        assert cli.recv(0.0) == b""  # dials
        conn, _ = srv.accept()
        assert cli.fds() and cli.recv(0.0) == b"" and cli.fds()  # nothing yet: still connected
        conn.sendall(b"abc" * 1000)
        got, end = b"", time.monotonic() + 5.0
        while len(got) < 3000 and time.monotonic() < end:
            got += cli.recv(0.0) or cli.recv(0.05)
        assert got == b"abc" * 1000 and cli.bytes_in == 3000
        conn.close()
        end = time.monotonic() + 5.0
        while cli.fds() and time.monotonic() < end:
            cli.recv(0.0)
        assert cli.fds() == []  # dropped, to redial
    finally:
        cli.close()
        srv.close()
