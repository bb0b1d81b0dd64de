"""``flypend radio A B``: real MAVLink frames through real sockets (UDP, TCP, a pty),
the counters against the configured radio (binomial 99 % intervals), latency measured
on arrival, late and reconnecting TCP peers, signals and exit codes."""

from __future__ import annotations

import ast
import json
import os
import signal
import time

import pytest
from processes import Child, start_flypend, stats_of
from scipy.stats import binom

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.framing import FrameSplitter, frame_msgid
from flypend.link.transport import (
    TcpClientTransport,
    TcpServerTransport,
    UdpTransport,
)

SCALE = ThrustScale(20.0)


@pytest.fixture
def radios():
    children: list[Child] = []

    def start(*args: str) -> tuple[Child, list]:
        child = start_flypend("radio", *args)
        children.append(child)
        ends = []
        for side in ("A", "B"):
            m = child.wait_for(rf"\[radio\] {side} \(\w+\): \S+ -> (.+)$", timeout=30)
            text = m.group(1)
            ends.append(ast.literal_eval(text) if text.startswith("(") else text)
        child.wait_for(r"Ctrl-C stops", timeout=10)
        return child, ends

    yield start
    for child in children:
        child.kill()
        print(f"--- output of {child.argv[3:]}:", *child.lines[-40:], sep="\n")


def within_binomial(k: int, n: int, p: float) -> bool:
    lo, hi = binom.interval(0.99, n, p)
    return lo <= k <= hi


def frames_of(chunks: list[bytes]) -> list[bytes]:
    sp = FrameSplitter()
    return [f for c in chunks for f in sp.feed(c)]


def test_udp_loss_latency_and_per_message_counters(radios, tmp_path):
    vehicle = UdpTransport.open()  # the vehicle's port: B sends to it
    out = tmp_path / "radio.json"
    child, (a, _) = radios(
        "udpin:127.0.0.1:0",
        f"udpout:127.0.0.1:{vehicle.local_address[1]}",
        "--loss", "0.1", "--latency", "0.03", "--seed", "5", "--json", str(out),
    )  # fmt: skip
    ground = UdpTransport.open(remote=a)
    g = LinkEnd.ground(thrust_scale=SCALE)
    v = LinkEnd.vehicle(thrust_scale=SCALE)
    n, sent_at, seen, delays = 1000, {}, set(), []
    for i in range(n):
        sent_at[i] = time.monotonic()
        ground.send(g.pack_command(i, (0.1, 0.2, 0.3), 9.8))
        if i % 100 == 0:  # telemetry back: the udpin side answers its verified peer
            vehicle.send(v.pack_heartbeat(2, 12, 0, 0, 4))
        while (got := vehicle.recv_datagram(0.0)) is not None:
            for f in frames_of([got[0]]):
                k = int.from_bytes(f[10:14], "little")  # time_boot_ms: the index
                seen.add(k)
                delays.append(time.monotonic() - sent_at[k])
        time.sleep(0.001)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        if (got := vehicle.recv_datagram(0.05)) is not None:
            for f in frames_of([got[0]]):
                k = int.from_bytes(f[10:14], "little")
                seen.add(k)
                delays.append(time.monotonic() - sent_at[k])
    # another system on another port: the udpin side forwards only its peer's frames
    intruder = UdpTransport.open(remote=a)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=77)
    for i in range(5):
        intruder.send(other.pack_command(i, (1.0, 1.0, 1.0), 9.8))
    back = frames_of([d for _ in range(50) if (d := ground.recv(0.02))])
    assert child.finish(timeout=10, sig=signal.SIGINT) == 0
    stats = stats_of(child, "[radio] stats ")
    up = stats["uplink"]
    assert up["sent"] == n and up["delivered"] == len(seen)
    assert within_binomial(up["lost"], n, 0.1), up
    assert up["by_kind"]["SET_ATTITUDE_TARGET"]["lost"] == up["lost"]
    # latency measured on arrival: never below the configured 30 ms, and close to it
    assert min(delays) >= 0.03 - 1e-4
    assert sorted(delays)[len(delays) // 2] < 0.03 + 0.05
    assert up["mean_latency_s"] >= 0.03
    down = stats["downlink"]
    assert down["by_kind"]["HEARTBEAT"]["sent"] == vehicle.sent >= 9  # once it had a peer
    assert all(frame_msgid(f) == 0 for f in back) and len(back) == down["delivered"] > 0
    assert json.loads(out.read_text())["uplink"]["lost"] == up["lost"]
    assert stats["a"]["not_from_peer"] == 5 and stats["a"]["refused"] == {"other_system": 5}
    assert any("SET_ATTITUDE_TARGET" in line for line in child.lines)  # the table


def connect(a, vport):
    """The vehicle's TCP server up on ``vport`` and the ground dialled into the radio's
    ``a``; both connected (the radio dials the vehicle on its own)."""
    vehicle = TcpServerTransport.open("127.0.0.1", vport)
    ground = TcpClientTransport(*a)
    for _ in range(100):
        ground.recv(0.05)
        vehicle.recv(0.05)
        if ground.connected and vehicle.connected:
            break
    time.sleep(0.3)
    return ground, vehicle


def test_tcp_peers_that_connect_late_and_reconnect(radios):
    import socket

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    vport = probe.getsockname()[1]
    probe.close()  # the vehicle's server is not up yet: the radio redials
    child, (a, _) = radios(
        "tcpin:127.0.0.1:0", f"tcp:127.0.0.1:{vport}", "--loss", "0", "--latency", "0.01",
        "--corrupt", "0.2", "--duplicate", "0.2", "--seed", "2",
    )  # fmt: skip
    g = LinkEnd.ground(thrust_scale=SCALE)
    received: list[bytes] = []

    def exchange(ground, vehicle, count, start):
        for i in range(start, start + count):
            ground.send(b"garbage" if i == start else b"")  # non-MAVLink bytes: dropped
            ground.send(g.pack_command(i, (0.1, 0.2, 0.3), 9.8))
            time.sleep(0.002)
            if d := vehicle.recv(0.0):
                received.append(d)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            if d := vehicle.recv(0.05):
                received.append(d)

    time.sleep(0.8)  # the radio dials a closed port meanwhile
    ground, vehicle = connect(a, vport)
    exchange(ground, vehicle, 100, 0)
    first = len(frames_of(received))
    # both peers drop and come back: the ground redials the radio, the radio redials
    ground.close()
    vehicle.close()
    ground, vehicle = connect(a, vport)
    exchange(ground, vehicle, 100, 1000)
    assert child.finish(timeout=10, sig=signal.SIGTERM) == 0
    stats = stats_of(child, "[radio] stats ")
    up = stats["uplink"]
    assert up["garbage_bytes"] == 2 * len(b"garbage")
    assert stats["b"]["connects"] >= 2 and stats["a"]["connects"] == 2
    assert first > 50 and len(frames_of(received)) > first + 50
    # duplication and corruption as configured (binomial over the frames offered)
    assert within_binomial(up["duplicated"], up["sent"], 0.2), up
    copies = up["sent"] + up["duplicated"]
    assert within_binomial(up["corrupted"], copies, 0.2), up
    ground.close()
    vehicle.close()


def test_pty_endpoint_outage_and_bursts(radios):
    vehicle = UdpTransport.open()
    child, (path, _) = radios(
        "pty:", f"udpout:127.0.0.1:{vehicle.local_address[1]}", "--latency", "0",
        "--loss", "0.3", "--burst", "4", "--outage", "0:0.6", "--seed", "9",
    )  # fmt: skip
    assert os.path.exists(path)
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    g = LinkEnd.ground(thrust_scale=SCALE)
    v = LinkEnd.vehicle(thrust_scale=SCALE)
    got, back = [], []
    # the shares below need enough frames past the outage (0.6 s from the relay's
    # start, before t0): counted, not timed, so a loaded machine sends as many
    t0 = time.monotonic()
    after = 0
    while after < 800 and time.monotonic() - t0 < 30.0:
        os.write(fd, g.pack_command(1, (0.1, 0.2, 0.3), 9.8))
        after += time.monotonic() - t0 > 0.7
        time.sleep(0.002)
        while (d := vehicle.recv_datagram(0.0)) is not None:
            got.append(d[0])
            vehicle.send(v.pack_heartbeat(2, 12, 0, 0, 4))  # back through the pty
        try:
            back.append(os.read(fd, 4096))
        except BlockingIOError:
            pass
    assert child.finish(timeout=10, sig=signal.SIGINT) == 0
    os.close(fd)
    stats = stats_of(child, "[radio] stats ")
    up, down = stats["uplink"], stats["downlink"]
    assert up["lost_outage"] > 0 and len(got) == up["delivered"] > 0
    rand = up["sent"] - up["lost_outage"]
    assert 0.2 * rand < up["lost_random"] < 0.4 * rand
    assert 2.5 < up["mean_burst_length"] < 6  # Gilbert bursts of mean 4
    heartbeats = [f for f in frames_of(back) if frame_msgid(f) == 0]
    assert 0 < len(heartbeats) <= down["delivered"] and down["sent"] == vehicle.sent


def test_second_signal_ends_at_once(radios):
    vehicle = UdpTransport.open()
    child, (a, _) = radios(
        "udpin:127.0.0.1:0", f"udpout:127.0.0.1:{vehicle.local_address[1]}", "--latency", "5"
    )
    ground = UdpTransport.open(remote=a)
    g = LinkEnd.ground(thrust_scale=SCALE)
    for i in range(20):
        ground.send(g.pack_command(i, (0.0, 0.0, 0.0), 9.8))
    time.sleep(0.3)  # in flight for 5 s: the first SIGINT's flush waits
    child.proc.send_signal(signal.SIGINT)
    time.sleep(0.1)
    assert child.finish(timeout=10, sig=signal.SIGINT) == 128 + signal.SIGINT


@pytest.mark.parametrize(
    "argv, text",
    [
        (["udpin:127.0.0.1", "pty:"], "give udpin:HOST:PORT"),
        (["http://x", "pty:"], "unknown endpoint"),
        (["pty:", "pty:", "--set", "sideways.loss_rate=0.1"], "uplink.KEY=VALUE"),
        (["pty:", "pty:", "--set", "uplink.loss=0.1"], "unknown key 'loss'"),
        (["pty:", "pty:", "--loss", "0.7"], "loss_rate must be in [0, 0.5]"),
        (["pty:", "pty:", "--radio", "sik-99"], "no radio preset"),
        (["pty:", "/nonexistent/ttyUSB7"], "cannot open /nonexistent/ttyUSB7"),
        (["udpin:127.0.0.1:0", "pty:", "--baud", "57600"], "neither endpoint is a serial"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, text, capsys):
    from flypend.harness.cli.main import main

    try:
        rc = main(["radio", *argv])
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    assert rc == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and text in err[0], err
