"""Hostile senders against ``flypend sitl`` across processes.

A real ``flypend sitl`` and ``flypend control`` run as child processes on loopback
ports chosen by the OS, in lockstep (so the flight is the same however the
stranger's datagrams interleave); a third socket in this process plays the
stranger. The assertions are on the stats lines.
"""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest
from test_sitl import HAND, stats_of

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import SigningConfig, timestamp_from_unix

SCALE = ThrustScale(20.0)
JUNK = bytes.fromhex("fd 00 00 00 00 00 00 52 00 00 00 00")  # "msgid 82", bad CRC


class Stranger(threading.Thread):
    """Sends ``frames`` in turn to the SITL at about ``rate_hz`` from its own socket and
    counts what it sent and what came back to it."""

    def __init__(self, port: int, frames: list[bytes], rate_hz: float = 400.0) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.to = ("127.0.0.1", port)
        self.frames = frames
        self.period = 1.0 / rate_hz
        self.sent = 0
        self.received = 0
        self._stop_ev = threading.Event()

    def _drain(self) -> None:
        while True:
            try:
                self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            self.received += 1

    def run(self) -> None:
        k = 0
        while not self._stop_ev.wait(self.period):
            try:
                self.sock.sendto(self.frames[k % len(self.frames)], self.to)
                self.sent += 1
            except OSError:
                pass
            k += 1
            self._drain()

    def stop(self) -> None:
        self._stop_ev.set()
        self.join(timeout=5.0)
        self._drain()
        self.sock.close()


@pytest.fixture
def keyfile(tmp_path):
    key = os.urandom(32)
    path = tmp_path / "key"
    path.write_text(key.hex())
    return key, str(path)


def _balanced(sstats: dict, cstats: dict) -> None:
    assert cstats["result"] == "flight complete"
    assert cstats["balanced"], cstats["modes"]
    assert "NO_MOCAP" not in cstats["modes"] and "DROPPED" not in cstats["modes"]
    assert sstats["pendulum_released"] and not sstats["pendulum_dropped"]
    assert sstats["max_angle_after_release_rad"] < 0.05
    # one step of the vehicle clock per command the controller sent, nothing else
    assert sstats["lockstep_steps"] == cstats["ticks"]
    assert sstats["vehicle_time_s"] == pytest.approx(0.02 * cstats["ticks"], abs=1e-9)


# a long lockstep timeout: the clock never runs free between the flight and SIGTERM
LOCKSTEP = ("--lockstep", "--lockstep-timeout", "30")


def test_a_stranger_without_the_key_cannot_take_over_a_signed_sitl(procs, keyfile):  # noqa: F811
    key, path = keyfile
    sitl, port = procs.sitl(*LOCKSTEP, "--signing-key", path, *HAND)
    # unsigned HEARTBEATs from system 42 at 400 Hz, from before the controller starts
    hb = LinkEnd.ground(thrust_scale=SCALE, system_id=42).pack_heartbeat(6, 8, 0, 0, 4)
    stranger = Stranger(port, [hb])
    stranger.start()
    try:
        ctl = procs.control(port, "--duration", "3", "--signing-key", path)
        ctl.finish(timeout=90, sig=None)
    finally:
        stranger.stop()
    sitl.finish(timeout=10)
    sstats, cstats = stats_of(sitl), stats_of(ctl, "control stats ")
    _balanced(sstats, cstats)
    radio = sstats["udp"]["radio"]
    assert radio["peer_changes"] == 1  # the controller, once; never the stranger
    assert stranger.received == 0  # not one mocap frame or heartbeat went its way
    refused = radio["refused"].get("unsigned", 0)
    assert 0 < refused <= stranger.sent
    assert sstats["vehicle_rx"]["rejected_reasons"]["unsigned"] == refused
    assert cstats["mocap_rx"]["rejected"] == 0


def test_unsigned_sitl_stays_with_its_first_peer_and_other_systems_do_not_step(procs):  # noqa: F811
    sitl, port = procs.sitl(*LOCKSTEP, *HAND)
    ctl = procs.control(port, "--duration", "3")
    sitl.wait_for(r"radio peer 127\.0\.0\.1:\d+", timeout=30)
    other = LinkEnd.ground(thrust_scale=SCALE, system_id=42)
    frames = [
        other.pack_heartbeat(6, 8, 0, 0, 4),
        other.pack_command(0, (3.0, 3.0, 3.0), 20.0),  # a well-formed setpoint: no step
    ]
    stranger = Stranger(port, frames)
    stranger.start()
    try:
        ctl.finish(timeout=90, sig=None)
    finally:
        stranger.stop()
    sitl.finish(timeout=10)
    sstats, cstats = stats_of(sitl), stats_of(ctl, "control stats ")
    _balanced(sstats, cstats)
    radio = sstats["udp"]["radio"]
    assert radio["peer_changes"] == 1 and stranger.received == 0
    assert 0 < radio["refused"]["other_system"] <= stranger.sent
    assert sstats["vehicle_rx"]["rejected_reasons"]["foreign_system"] > 0


def test_junk_never_moves_the_lockstep_clock_of_a_signed_sitl(procs, keyfile):  # noqa: F811
    key, path = keyfile
    sitl, port = procs.sitl(*LOCKSTEP, "--signing-key", path, *HAND)
    unsigned = LinkEnd.ground(thrust_scale=SCALE)
    forger = LinkEnd.ground(
        thrust_scale=SCALE,
        signing=SigningConfig(bytes(32), 2, timestamp_from_unix(time.time()), clock=time.time),
    )
    frames = [
        JUNK,
        unsigned.pack_command(0, (3.0, 3.0, 3.0), 20.0),  # from 255/190, unsigned
        forger.pack_command(0, (3.0, 3.0, 3.0), 20.0),  # signed with the wrong key
        forger.pack_command(1, (3.0, 3.0, 3.0), 20.0) + b"tail",  # a frame, then junk
    ]
    # before any controller: 1,500 datagrams of the junk must not move the clock
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(1500):
            s.sendto(JUNK, ("127.0.0.1", port))
    stranger = Stranger(port, frames, rate_hz=500.0)
    stranger.start()
    try:
        ctl = procs.control(port, "--duration", "3", "--signing-key", path)
        ctl.finish(timeout=90, sig=None)
    finally:
        stranger.stop()
    sitl.finish(timeout=10)
    sstats, cstats = stats_of(sitl), stats_of(ctl, "control stats ")
    _balanced(sstats, cstats)
    assert not any("FAILSAFE" in line for line in sitl.lines)
    refused = sstats["udp"]["radio"]["refused"]
    assert refused["bad_crc"] > 0 and refused["unsigned"] > 0 and refused["bad_signature"] > 0
    assert refused.get("not_mavlink", 0) > 0  # the frame followed by junk
    assert sstats["udp"]["radio"]["peer_changes"] == 1 and stranger.received == 0


def _send(sock: socket.socket, data: bytes, port: int) -> None:
    sock.sendto(data, ("127.0.0.1", port))


def test_signing_refuses_a_replay_across_a_restart_and_a_frame_from_the_future(procs, keyfile):  # noqa: F811
    key, path = keyfile

    def gcs(link_id: int, component: int = 190, ts: int | None = None) -> LinkEnd:
        now = timestamp_from_unix(time.time()) if ts is None else ts
        clock = time.time if ts is None else None
        cfg = SigningConfig(key, link_id, now, clock=clock)
        return LinkEnd.ground(thrust_scale=SCALE, signing=cfg, component_id=component)

    first, port1 = procs.sitl("--signing-key", path)
    g = gcs(2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
        _send(a, g.pack_heartbeat(6, 8, 0, 0, 4), port1)
        captured = g.pack_arm(True)
        _send(a, captured, port1)
        first.wait_for(r"DISARMED -> HOLD: armed", timeout=10)
    first.finish(timeout=10)
    # the SITL restarts; the captured arm comes back from another socket
    second, port2 = procs.sitl("--signing-key", path)
    year_ahead = timestamp_from_unix(time.time() + 365 * 86400)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        _send(b, captured, port2)
        _send(b, gcs(5, ts=year_ahead).pack_arm(True), port2)  # correctly signed, a year on
        second.wait_for(r"refused so far: 2 rejected \(future_timestamp 1, replay 1\)", timeout=10)
    assert not any("armed" in line for line in second.lines)
    # later legitimate commands, from a new link id and a new component, are taken
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        g2 = gcs(7, component=191)
        _send(c, g2.pack_heartbeat(6, 8, 0, 0, 4), port2)
        _send(c, g2.pack_arm(True), port2)
        second.wait_for(r"DISARMED -> HOLD: armed", timeout=10)
        _send(c, gcs(8, component=192).pack_arm(False), port2)
        second.wait_for(r"HOLD -> DISARMED: disarmed", timeout=10)
    second.finish(timeout=10)
    st = stats_of(second)
    assert st["vehicle_rx"]["rejected_reasons"] == {"future_timestamp": 1, "replay": 1}
    assert st["udp"]["radio"]["refused"] == {"future_timestamp": 1, "replay": 1}
    assert st["udp"]["radio"]["peer_changes"] == 1
