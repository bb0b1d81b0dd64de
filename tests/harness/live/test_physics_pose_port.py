"""``flypend physics --pose-port``: a second port with the same motion capture, so that
``flypend forward-pose`` (the pose for the autopilot's estimator) and ``flypend control``
(the controller's) both read it. Each port answers its own peer by the mocap port's
rules: the first verified sender, no stranger while it is heard, the key on both."""

from __future__ import annotations

import socket
import time

import pytest
from test_physics_ardupilot import Served, plant  # noqa: F401

from flypend.harness.core.wiring import (
    GROUND_COMPONENT,
    GROUND_SYSTEM,
    MOCAP_SYSTEM,
    signing_config,
)
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import MocapPose

KEY = bytes(range(32))


def _socket() -> socket.socket:
    g = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    g.bind(("127.0.0.1", 0))
    g.settimeout(0.3)
    return g


def _drain(g: socket.socket) -> list[bytes]:
    out = []
    try:
        while True:
            out.append(g.recv(4096))
    except TimeoutError:
        return out


def _hello(key: bytes | None = None) -> bytes:
    return LinkEnd.ground(
        thrust_scale=ThrustScale(20.0), signing=signing_config(key, 3)
    ).pack_heartbeat(6, 8, 0, 0, 4)


@pytest.mark.parametrize("key", [None, KEY])
def test_both_ports_carry_the_capture_each_to_its_own_peer(plant, key):  # noqa: F811
    # the receiver before the physics: a signed stream older than its start is a replay
    rx = LinkEnd.mocap(
        system_id=GROUND_SYSTEM, component_id=GROUND_COMPONENT, peer_system=MOCAP_SYSTEM,
        signing=signing_config(key, 9),
    )  # fmt: skip
    s = Served(plant, pose_port=0, signing_key=key)
    mocap, pose = s.server.mocap.ports
    ground, forwarder, stranger = _socket(), _socket(), _socket()
    try:
        assert "pose port: udp" in s.log.getvalue()
        ground.sendto(_hello(key), mocap.address)
        forwarder.sendto(_hello(key), pose.address)
        k = 0
        deadline = time.monotonic() + 5
        while (mocap.peer is None or pose.peer is None) and time.monotonic() < deadline:
            s.frame(k)
            k += 1
        assert mocap.peer == ground.getsockname() and pose.peer == forwarder.getsockname()
        stranger.sendto(_hello(), pose.address)  # unsigned, from another address
        for j in range(k, k + 600):
            s.frame(j)
        a, b = _drain(ground), _drain(forwarder)
        assert len(a) >= 40 and a[-20:] == b[-20:]  # the same datagrams on both
        assert not _drain(stranger) and pose.peer == forwarder.getsockname()
        stats = s.server.stats()["udp"]["mocap"]
        assert stats["peer_changes"] == 1 and stats["pose"]["peer_changes"] == 1
        refused = stats["pose"]["refused"]
        assert refused == ({"unsigned": 1} if key else {"other_address": 1}), refused
        if key is not None:  # the capture is signed with the key on both ports
            got = rx.feed(b[-1], 0.0)
            assert got and type(got[0]) is MocapPose, rx.stats.rejected_reasons
            assert b[-1][2] & 1  # the signed flag
    finally:
        for g in (ground, forwarder, stranger):
            g.close()
        s.close()


def test_the_pose_port_must_differ_from_the_mocap_port(plant):  # noqa: F811
    from flypend.harness.live.physics import ArduPilotServer, PhysicsOptions, PhysicsVehicle
    from flypend.harness.scenario import load_scenario

    v = PhysicsVehicle(plant, load_scenario("hover", []), PhysicsOptions(pose_port=14999))
    with pytest.raises(ValueError, match="must differ from the mocap port"):
        ArduPilotServer(v, "127.0.0.1", 0, 14999)
