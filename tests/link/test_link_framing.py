"""link/framing.py: frame lengths, bounds, ids and time stamps from header bytes."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v10 import common as v1

from flypend.link import framing
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import SigningConfig

SCALE = ThrustScale(20.0)


def test_lengths_ids_and_bounds_of_real_frames():
    g = LinkEnd.ground(thrust_scale=SCALE)
    gs = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(bytes(32), 1, 10**9))
    plain, signed = g.pack_command(5, (0.1, 0.0, 0.0), 9.0), gs.pack_command(5, (0, 0, 0), 9.0)
    assert framing.frame_length(plain) == len(plain) and framing.is_one_frame_v2(plain)
    assert framing.frame_length(signed) == len(signed) == len(plain) + framing.SIGNATURE_LEN
    assert framing.frame_msgid(plain) == framing.MSGID_SET_ATTITUDE_TARGET == 82
    mav1 = v1.MAVLink(None, 1, 1)
    hb1 = bytes(v1.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav1))
    assert framing.frame_length(hb1) == len(hb1) and framing.frame_msgid(hb1) == 0
    assert not framing.is_one_frame_v2(hb1)
    two = plain + signed
    assert framing.frame_bounds(two) == [(0, len(plain)), (len(plain), len(two))]
    assert framing.frame_bounds(two[:-1]) is None and framing.frame_bounds(b"") is None
    assert framing.frame_length(b"\xfd") == -1 and framing.frame_length(b"xyz") == -1


def test_stamps_of_the_stamped_messages():
    tx = LinkEnd.mocap(system_id=1, component_id=197, peer_system=255)
    v = LinkEnd.vehicle(thrust_scale=SCALE)
    q = (1.0, 0.0, 0.0, 0.0)
    assert framing.frame_stamp_s(tx.pack_mocap(2_500_000, (0, 0, 1), q)) == pytest.approx(2.5)
    assert framing.frame_stamp_s(tx.pack_marker(0, (0.0, 0.0, -0.0), 0)) == 0.0  # cut payload
    assert framing.frame_stamp_s(v.pack_attitude(1234, q, (0, 0, 0))) == pytest.approx(1.234)
    assert framing.frame_stamp_s(v.pack_heartbeat(2, 12, 0, 0, 3)) is None


def test_the_splitter_cuts_a_stream_anywhere_and_skips_garbage():
    g = LinkEnd.ground(thrust_scale=SCALE)
    frames = [g.pack_command(k, (0.0, 0.0, 0.0), 9.0) for k in range(5)]
    stream = b"junk" + b"".join(frames)
    sp = framing.FrameSplitter()
    got = []
    for i in range(0, len(stream), 7):
        got += sp.feed(stream[i : i + 7])
    assert got == frames and sp.garbage_bytes == 4
    assert sp.feed(frames[0][:10]) == [] and sp.flush() == 10


def test_command_long_commands_reads_every_command_of_a_datagram():
    from flypend.link import dialect
    from flypend.link.framing import command_long_commands

    mav = dialect.mavlink().MAVLink(None, 255, 190)
    long1 = mav.command_long_encode(1, 1, 31010, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    long2 = mav.command_long_encode(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(mav)
    hb = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    assert command_long_commands(bytes(long1 + hb + long2)) == [31010, 400]
    assert command_long_commands(bytes(hb)) == []
    assert command_long_commands(bytes(long1[:-3])) == []  # not whole frames
    assert command_long_commands(b"") == []


def test_a_datagram_feed_cuts_what_the_splitter_cuts():
    """FrameFeed("datagram"): a datagram of whole MAVLink 2 frames is cut by its
    bounds, anything else by the splitter; both give the splitter's frames, names and
    garbage count (random datagrams of v2 and v1 frames, signed ones, garbage, cuts)."""
    import numpy as np

    from flypend.link.relay import FrameFeed, message_name

    g = LinkEnd.ground(thrust_scale=SCALE)
    gs = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(bytes(32), 1, 10**9))
    mav1 = v1.MAVLink(None, 1, 1)
    pool = [
        g.pack_command(5, (0.1, 0.0, 0.0), 9.0),
        gs.pack_command(6, (0.0, 0.2, 0.0), 9.0),
        g.pack_heartbeat(6, 8, 0, 0, 4),
        bytes(v1.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav1)),
        b"\xfd\x09\x00\x00\x00\x01\x01\x99\x99\x99" + bytes(11),  # an id of no dialect
        b"junk",
        b"\xfd",
    ]
    rng = np.random.default_rng(3)
    feed, sp = FrameFeed("datagram"), framing.FrameSplitter()
    for k in range(2000):
        parts = [pool[int(i)] for i in rng.integers(0, len(pool), int(rng.integers(1, 5)))]
        data = b"".join(parts)
        if k % 5 == 4:
            data = data[: int(rng.integers(1, len(data) + 1))]
        want = [(message_name(framing.frame_msgid(f)), f) for f in sp.feed(data)]
        sp.flush()
        got = feed.feed(data)
        assert got == want and all(type(f) is bytes for _, f in got)
        assert feed.garbage_bytes == sp.garbage_bytes
    assert feed.garbage_bytes > 0
