"""NatNet packets (link/natnet.py) and the NatNet server stand-in (link/transport.py):
layouts field by field, per NatNet version, and the command port on loopback."""

from __future__ import annotations

import struct

import pytest

from flypend.link import natnet as nn
from flypend.link.transport import NatNetServer, probe_udp


def test_header_round_trip_and_refusals():
    pkt = nn.pack_packet(7, b"abc")
    assert pkt == struct.pack("<HH", 7, 3) + b"abc"
    assert nn.read_header(pkt) == (7, b"abc")
    assert nn.read_header(b"\x07") is None
    assert nn.read_header(struct.pack("<HH", 7, 10) + b"abc") is None  # size beyond the bytes
    with pytest.raises(ValueError, match="over"):
        nn.pack_packet(7, bytes(70000))


def test_server_info_layout():
    pkt = nn.pack_server_info(version=(4, 1), data_port=40123, clock_hz=10_000_000)
    mid, payload = nn.read_header(pkt)
    assert mid == nn.NAT_SERVERINFO and len(payload) == 279
    info = nn.unpack_server_info(payload)
    assert info["app_name"] == "flypend"
    assert info["natnet_version"] == (4, 1, 0, 0)
    assert (info["clock_hz"], info["data_port"], info["multicast"]) == (10_000_000, 40123, False)
    # the fixed offsets a NatNet client reads: version at 260, clock at 264, port at 272
    assert payload[260:262] == bytes((4, 1))
    assert struct.unpack_from("<Q", payload, 264)[0] == 10_000_000
    assert struct.unpack_from("<H", payload, 272)[0] == 40123
    with pytest.raises(ValueError, match="longer"):
        nn.pack_server_info(version=(4, 1), data_port=1, clock_hz=1, app_name="x" * 300)


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1)])
def test_model_def_layout(version):
    mid, p = nn.read_header(nn.pack_model_def([(1, "quad"), (7, "pole")], version))
    assert mid == nn.NAT_MODELDEF
    (count,) = struct.unpack_from("<i", p)
    assert count == 2
    off = 4
    for body_id, name in [(1, "quad"), (7, "pole")]:
        (kind,) = struct.unpack_from("<i", p, off)
        off += 4
        assert kind == 1  # rigid body
        if version >= (4, 1):
            (size,) = struct.unpack_from("<i", p, off)
            off += 4
            assert size == len(name) + 1 + 20 + 4
        end = p.index(b"\0", off)
        assert p[off:end].decode() == name
        off = end + 1
        bid, parent, *offsets = struct.unpack_from("<ii3f", p, off)
        assert (bid, parent, offsets) == (body_id, -1, [0.0, 0.0, 0.0])
        off += 20
        (markers,) = struct.unpack_from("<i", p, off)
        off += 4
        assert markers == 0
    assert off == len(p)


def _read_list(p: bytes, off: int, version, item: int) -> tuple[int, int]:
    (n,) = struct.unpack_from("<i", p, off)
    off += 4
    if version >= (4, 1):
        (size,) = struct.unpack_from("<i", p, off)
        off += 4
        assert size == n * item
    return n, off


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1)])
def test_frame_layout(version):
    bodies = [
        nn.NatNetBody(3, (0.1, 1.2, -0.3), (0.0, 0.38268343, 0.0, 0.92387953)),
        nn.NatNetBody(4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), tracked=False),
    ]
    markers = [nn.NatNetMarker(77, (0.1, 2.3, -0.3))]
    pkt = nn.pack_frame(
        42, bodies, version=version, timestamp_s=1.25, mid_exposure_ticks=1000,
        received_ticks=1400, transmit_ticks=1550, markers=markers,
    )  # fmt: skip
    mid, p = nn.read_header(pkt)
    assert mid == nn.NAT_FRAMEOFDATA
    assert struct.unpack_from("<i", p)[0] == 42
    off = 4
    for _ in range(2):  # marker sets, legacy unlabelled markers: empty
        n, off = _read_list(p, off, version, 0)
        assert n == 0
    n, off = _read_list(p, off, version, 38)
    assert n == 2
    for b in bodies:
        got = struct.unpack_from("<i3f4ffh", p, off)
        off += 38
        assert got[0] == b.id
        assert got[1:4] == pytest.approx(b.position, abs=1e-7)
        assert got[4:8] == pytest.approx(b.quaternion_xyzw, abs=1e-7)
        assert got[9] & 1 == int(b.tracked)
    n, off = _read_list(p, off, version, 0)  # skeletons
    if version >= (4, 1):
        n, off = _read_list(p, off, version, 0)  # assets
    n, off = _read_list(p, off, version, 26)
    assert n == 1
    mid_, x, y, z, size, flags, residual = struct.unpack_from("<i3ffhf", p, off)
    off += 26
    assert (mid_, flags) == (77, 0x10) and (x, y, z) == pytest.approx(markers[0].position)
    for _ in range(2):  # force plates, devices
        n, off = _read_list(p, off, version, 0)
    timecode, sub, stamp = struct.unpack_from("<IId", p, off)
    off += 16
    assert stamp == 1.25
    assert struct.unpack_from("<QQQ", p, off) == (1000, 1400, 1550)
    off += 24
    if version >= (4, 1):
        off += 8  # precision time stamp
    assert struct.unpack_from("<hi", p, off) == (0, 0)
    assert off + 6 == len(p)
    with pytest.raises(ValueError, match="3.0 and later"):
        nn.pack_frame(1, bodies, version=(2, 9), timestamp_s=0, mid_exposure_ticks=0,
                      received_ticks=0, transmit_ticks=0)  # fmt: skip


def test_server_answers_the_command_port_on_loopback():
    with NatNetServer.open([(1, "quad")], version=(3, 1)) as srv:
        addr = srv.command_address
        assert addr[0] == "127.0.0.1"
        reply = probe_udp(addr, nn.pack_packet(nn.NAT_CONNECT, b""), 2.0)
        mid, payload = nn.read_header(reply)
        assert mid == nn.NAT_SERVERINFO
        info = nn.unpack_server_info(payload)
        assert info["natnet_version"][:2] == (3, 1) and info["data_port"] == srv.data_port
        mid, p = nn.read_header(probe_udp(addr, nn.pack_packet(nn.NAT_REQUEST_MODELDEF, b""), 2))
        assert mid == nn.NAT_MODELDEF and b"quad\0" in p
        mid, _ = nn.read_header(probe_udp(addr, nn.pack_packet(nn.NAT_REQUEST, b"x"), 2.0))
        assert mid == nn.NAT_UNRECOGNIZED_REQUEST
        assert probe_udp(addr, b"\x01", 0.2) is None  # not a packet: no answer, counted
        assert srv.malformed == 1
        assert len(srv.clients) == 1 and srv.requests[nn.NAT_CONNECT] == 1
        assert srv.send_frame(b"frame") == 1
