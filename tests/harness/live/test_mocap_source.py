"""Real motion-capture systems through libmotioncapture's own parsers: its ``mock``
backend, and its OptiTrack backend reading a NatNet stream sent on loopback in Motive's
Y-up frame (tests/support/natnet_stream.py). The poses the source yields, in frame O, equal the
truth that was sent; missing and unreachable systems are one-line errors."""

from __future__ import annotations

import builtins
import math
import subprocess
import sys

import pytest
from locations import SUPPORT

from flypend.harness.live import mocap_source as ms
from flypend.link import frames as f
from flypend.link.codec import LinkEnd
from flypend.link.messages import MarkerSample, MocapPose
from flypend.link.mocap import MarkerChoice, MocapSource, MocapSourceError, parse_source_spec

pytest.importorskip("motioncapture", reason="needs the [mocap] extra (libmotioncapture)")

STREAM = SUPPORT / "natnet_stream.py"
# libmotioncapture hands positions and quaternions over as float32
F32 = 1e-6


def _fmt(p, q) -> str:
    return ",".join(repr(float(v)) for v in (*p, *q))


def test_mock_backend_poses_in_o():
    q = f.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)
    spec = parse_source_spec(
        "mock", {"rigid_bodies": f"quad({_fmt((1, 2, 3), q)});pole(1,2,4.15,1,0,0,0)"}
    )
    src = ms.LibmotioncaptureSource.open(spec, bodies=["quad", "pole"])
    try:
        assert isinstance(src, MocapSource)
        fr = src.next_frame(2.0)
        assert set(fr.bodies) == {"quad", "pole"}
        quad = fr.bodies["quad"]
        assert quad.position_o == pytest.approx((1.0, 2.0, 3.0), abs=F32)
        assert quad.quat_o_flu == pytest.approx(q, abs=F32)
        assert f.yaw_of(quad.quat_o_flu) == pytest.approx(math.pi / 2, abs=1e-6)
        # the PyPI binding reports no frame time or latency: stamps are arrivals
        assert fr.system_time_s is None and fr.latency_s is None and fr.stamp_s == fr.arrival_s
        second = src.next_frame(2.0)
        assert second.number > fr.number and second.arrival_s > fr.arrival_s
    finally:
        src.close()
    assert src.next_frame(0.1) is None


def test_mock_backend_through_the_ground_link():
    """The source as the client's mocap transport: ATT_POS_MOCAP + PENDULUM_MARKER
    datagrams that the ground's mocap end decodes to the truth."""
    spec = parse_source_spec(
        "mock", {"rigid_bodies": "quad(0.5,-0.5,1,1,0,0,0);pole(0.5,-0.5,2.15,1,0,0,0)"}
    )
    src = ms.LibmotioncaptureSource.open(spec, bodies=["quad"])
    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=0)
    tx = ms.SourceTransport.for_body(src, sender, "quad", MarkerChoice("pole"))
    ground = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    try:
        data = tx.recv(2.0)
        pose, marker = ground.feed(data, 0.0)
        assert type(pose) is MocapPose and type(marker) is MarkerSample
        assert pose.position_o == pytest.approx((0.5, -0.5, 1.0), abs=F32)
        assert marker.marker_o == pytest.approx((0.5, -0.5, 2.15), abs=F32) and marker.quality
        tx.send(b"heartbeat")  # towards the mocap system: dropped
        assert tx.unsent == 1 and tx.framing == "datagram"
    finally:
        tx.close()


@pytest.fixture
def natnet_stream():
    procs = []

    def start(version: str, *bodies: str):
        pr = subprocess.Popen(
            [sys.executable, str(STREAM), version, *bodies],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        procs.append(pr)
        word, host, port = pr.stdout.readline().split()
        assert word == "command"
        return host, int(port)

    yield start
    for pr in procs:
        pr.stdin.close()
        try:
            pr.wait(5)
        except subprocess.TimeoutExpired:
            pr.kill()
            pr.wait()


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1"])
def test_optitrack_backend_reads_natnet_in_motive_yup(natnet_stream, version):
    p = (0.3, -1.2, 1.05)
    q = f.euler_zyx_to_quat(0.1, -0.2, 0.7)
    host, port = natnet_stream(version, f"quad={_fmt(p, q)}", "pole=hidden")
    spec = parse_source_spec(f"optitrack:{host}:{port}")
    assert spec.up == "y"
    src = ms.LibmotioncaptureSource.open(spec, bodies=["quad"])
    try:
        fr = src.next_frame(2.0)
        assert set(fr.bodies) == {"quad"}  # the untracked body is left out
        quad = fr.bodies["quad"]
        assert quad.position_o == pytest.approx(p, abs=F32)
        assert quad.quat_o_flu == pytest.approx(q, abs=F32)
    finally:
        src.close()


def test_optitrack_read_as_zup_is_wrong(natnet_stream):
    """The axis convention matters: the same stream taken as Z-up puts the vehicle at
    Motive's (x, y, z), 1 m up becoming 1 m north."""
    p = (0.0, 0.0, 1.0)
    host, port = natnet_stream("4.1", f"quad={_fmt(p, (1, 0, 0, 0))}")
    src = ms.LibmotioncaptureSource.open(
        parse_source_spec(f"optitrack:{host}:{port}", up="z"), bodies=["quad"]
    )
    try:
        assert src.next_frame(2.0).bodies["quad"].position_o == pytest.approx((0, 1, 0), abs=F32)
    finally:
        src.close()


def test_a_body_not_streamed_is_a_one_line_error(natnet_stream):
    host, port = natnet_stream("4.1", f"quad={_fmt((0, 0, 1), (1, 0, 0, 0))}", "pole=hidden")
    with pytest.raises(
        MocapSourceError, match=r"no rigid body cf7 within .* \(bodies seen: quad\)"
    ):
        ms.LibmotioncaptureSource.open(
            parse_source_spec(f"optitrack:{host}:{port}"), bodies=["cf7"], first_frame_timeout_s=0.5
        )


@pytest.mark.parametrize(
    "text,why",
    [
        ("optitrack:127.0.0.1:{port}", "no answer on NatNet's command port"),
        ("qualisys:127.0.0.1:{port}", "cannot reach tcp 127.0.0.1"),
        ("vicon:127.0.0.1:{port}", "cannot reach tcp 127.0.0.1"),
    ],
)
def test_unreachable_systems_are_one_line_errors(text, why, free_udp_port):
    spec = parse_source_spec(text.format(port=free_udp_port))
    with pytest.raises(MocapSourceError, match=why) as e:
        ms.LibmotioncaptureSource.open(spec, connect_timeout_s=0.3)
    assert "\n" not in str(e.value)


def test_a_backend_not_in_the_wheel_is_a_one_line_error():
    with pytest.raises(MocapSourceError, match="has no nokov backend"):
        ms.LibmotioncaptureSource.open(parse_source_spec("nokov:127.0.0.1", up="z"))


def test_the_missing_extra_is_a_one_line_error(monkeypatch):
    real = builtins.__import__

    def no_motioncapture(name, *a, **k):
        if name == "motioncapture":
            raise ImportError("No module named 'motioncapture'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_motioncapture)
    with pytest.raises(MocapSourceError, match=r"pip install 'flypend\[mocap\]'"):
        ms.LibmotioncaptureSource.open(parse_source_spec("mock"))


@pytest.fixture
def free_udp_port():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
