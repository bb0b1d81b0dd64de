"""Codec: round trips in the project's frames, the stock decoder, validation, fuzzing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as common_v1
from pymavlink.dialects.v20 import common as stock

from flypend.link import dialect, frames
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import (
    AttitudeTargetCmd,
    CommandAck,
    CommandLong,
    Heartbeat,
    MarkerSample,
    MocapPose,
)

A_MAX = 20.0
SCALE = ThrustScale(A_MAX)
F32 = 1e-6


def ends():
    return LinkEnd.ground(thrust_scale=SCALE), LinkEnd.vehicle(thrust_scale=SCALE)


def mocap_ends():
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=100)
    return tx, rx


def raw_mav(sysid=255, compid=190):
    mav = dialect.mavlink().MAVLink(None, sysid, compid)
    return mav


def test_command_round_trip_and_thrust_scale():
    g, v = ends()
    out = v.feed(g.pack_command(1234, (0.1, -0.2, 0.3), 9.81), 1.25)
    assert len(out) == 1
    c = out[0]
    assert isinstance(c, AttitudeTargetCmd)
    assert c.time_boot_ms == 1234
    assert c.omega_flu == pytest.approx((0.1, -0.2, 0.3), rel=F32)
    assert c.a_mps2 == pytest.approx(9.81, rel=F32)
    assert c.signed is False
    assert v.stats.delivered == 1 and g.stats.sent == 1
    assert v.stats.mean_stamp_age_s == pytest.approx(1.25 - 1.234)


def test_thrust_is_clipped_and_nan_refused():
    g, v = ends()
    assert v.feed(g.pack_command(0, (0, 0, 0), 2 * A_MAX), 0)[0].a_mps2 == pytest.approx(A_MAX)
    assert v.feed(g.pack_command(1, (0, 0, 0), -3.0), 0)[0].a_mps2 == 0.0
    assert g.stats.thrust_clipped == 2
    for bad in ((math.nan, 0, 0, 1.0), (0, 0, 0, math.nan), (0, math.inf, 0, 1.0)):
        with pytest.raises(ValueError, match="non-finite"):
            g.pack_command(2, bad[:3], bad[3])
    with pytest.raises(ValueError, match="full_scale_mps2"):
        ThrustScale(0.0)
    tx, _ = mocap_ends()
    with pytest.raises(ValueError, match="thrust_scale"):
        tx.pack_command(0, (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="out of range"):
        g.pack_command(2**33, (0, 0, 0), 1.0)


def test_stock_common_decoder_reads_command_as_ned_frd():
    g, _ = ends()
    omega = (0.4, 0.5, -0.6)
    buf = g.pack_command(777, omega, 0.25 * A_MAX)
    m = stock.MAVLink(None)
    msgs = m.parse_buffer(buf)
    assert len(msgs) == 1
    msg = msgs[0]
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert buf[0] == 0xFD  # MAVLink 2
    assert msg.type_mask == 0x80
    assert list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == pytest.approx(
        (0.4, -0.5, 0.6), rel=F32
    )
    assert msg.thrust == pytest.approx(0.25, rel=F32)
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
    assert msg.time_boot_ms == 777


def test_stock_common_decoder_reads_mocap_as_ned_frd():
    tx, _ = mocap_ends()
    q_o = frames.euler_zyx_to_quat(0.1, -0.2, 0.7)
    buf = tx.pack_mocap(123456789, (1.0, 2.0, 3.0), q_o)
    msg = stock.MAVLink(None).parse_buffer(buf)[0]
    assert msg.get_type() == "ATT_POS_MOCAP"
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0, -3.0), rel=F32)
    assert msg.time_usec == 123456789
    q_ned = frames.quat_o_flu_to_ned_frd(q_o)
    assert list(msg.q) == pytest.approx(q_ned, abs=1e-7)
    assert math.isnan(msg.covariance[0])
    # nose-east level vehicle reads as NED yaw +90 deg
    msg = stock.MAVLink(None).parse_buffer(tx.pack_mocap(0, (0, 0, 0), (1, 0, 0, 0)))[0]
    assert frames.quat_to_euler_zyx(tuple(msg.q))[2] == pytest.approx(math.pi / 2, abs=1e-6)


def test_mocap_and_marker_round_trip():
    tx, rx = mocap_ends()
    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.normal(size=4)
        q = tuple(q / np.linalg.norm(q))
        p = tuple(rng.normal(size=3))
        mk = tuple(rng.normal(size=3))
        (pose,) = rx.feed(tx.pack_mocap(10, p, q), 0.0)
        (mark,) = rx.feed(tx.pack_marker(10, mk, 200), 0.0)
        assert isinstance(pose, MocapPose) and isinstance(mark, MarkerSample)
        assert pose.position_o == pytest.approx(p, rel=F32, abs=1e-6)
        assert np.allclose(
            frames.quat_to_matrix(pose.quat_o_flu), frames.quat_to_matrix(q), atol=1e-6
        )
        assert mark.marker_o == pytest.approx(mk, rel=F32, abs=1e-6)
        assert mark.quality == 200


def test_housekeeping_round_trip():
    g, v = ends()
    (hb,) = v.feed(g.pack_heartbeat(6, 8, 0, 0, 4), 0.0)
    assert hb == Heartbeat(255, 190, 6, 8, 0, 0, 4) and not hb.armed
    (arm,) = v.feed(g.pack_arm(True), 0.0)
    assert arm == CommandLong(400, (1.0, 0, 0, 0, 0, 0, 0), 0, 255, 190, False)
    (mode,) = v.feed(g.pack_set_offboard(confirmation=2), 0.0)
    assert mode.command == 176 and mode.params[:2] == (1.0, 6.0) and mode.confirmation == 2
    (ack,) = g.feed(v.pack_command_ack(176, 0, 255, 190), 0.0)
    assert ack == CommandAck(176, 0, 1, 1)
    (hbv,) = g.feed(v.pack_heartbeat(2, 12, 128 | 1, 6 << 16, 4), 0.0)
    assert hbv.armed and hbv.system_id == 1
    q = frames.euler_zyx_to_quat(0.2, 0.1, -1.0)
    (att,) = g.feed(v.pack_attitude(5, q, (0.1, 0.2, 0.3)), 0.01)
    assert np.allclose(frames.quat_to_matrix(att.quat_o_flu), frames.quat_to_matrix(q), atol=1e-6)
    assert att.omega_flu == pytest.approx((0.1, 0.2, 0.3), rel=F32)
    (lp,) = g.feed(v.pack_local_position(5, (1.0, 2.0, 3.0), (-1.0, 0.5, 0.25)), 0.01)
    assert lp.position_o == pytest.approx((1, 2, 3)) and lp.velocity_o == pytest.approx(
        (-1, 0.5, 0.25)
    )
    # ATTITUDE on the wire is NED/FRD
    m = stock.MAVLink(None).parse_buffer(v.pack_attitude(5, (1, 0, 0, 0), (0.1, 0.2, 0.3)))[0]
    assert (m.yaw, m.pitchspeed, m.yawspeed) == pytest.approx((math.pi / 2, -0.2, -0.3), rel=F32)


def _reason(end, data):
    before = {**end.stats.rejected_reasons, **end.stats.ignored_reasons}
    out = end.feed(data, 0.0)
    assert out == []
    after = {**end.stats.rejected_reasons, **end.stats.ignored_reasons}
    return [k for k, v in after.items() if v - before.get(k, 0)]


def test_malformed_or_unexpected_messages_never_become_commands():
    g, v = ends()
    mod = dialect.mavlink()
    mav = raw_mav()

    def sat(**kw):
        args = dict(
            time_boot_ms=1,
            target_system=1,
            target_component=1,
            type_mask=0x80,
            q=(1, 0, 0, 0),
            body_roll_rate=0.0,
            body_pitch_rate=0.0,
            body_yaw_rate=0.0,
            thrust=0.5,
        )
        args.update(kw)
        return mod.MAVLink_set_attitude_target_message(**args).pack(mav)

    assert len(v.feed(sat(), 0.0)) == 1  # the control case is accepted
    assert _reason(v, sat(type_mask=0)) == ["bad_type_mask"]
    assert _reason(v, sat(type_mask=0x87)) == ["bad_type_mask"]
    assert _reason(v, sat(thrust=1.5)) == ["bad_value"]
    assert _reason(v, sat(thrust=math.nan)) == ["bad_value"]
    assert _reason(v, sat(body_pitch_rate=math.inf)) == ["bad_value"]
    assert _reason(v, sat(target_system=2)) == ["not_for_us"]
    assert _reason(v, sat(target_component=5)) == ["not_for_us"]
    # from a system that is not the ground station
    assert _reason(
        v,
        mod.MAVLink_set_attitude_target_message(1, 1, 1, 0x80, (1, 0, 0, 0), 0, 0, 0, 0.5).pack(
            raw_mav(sysid=42)
        ),
    ) == ["foreign_system"]
    # a message type the vehicle does not take
    tx, _ = mocap_ends()
    assert _reason(v, g.pack_local_position(0, (0, 0, 0), (0, 0, 0))) == ["unexpected"]
    # an unsupported command is delivered, for the vehicle to answer UNSUPPORTED
    (land,) = v.feed(g.pack_command_long(21, ()), 0.0)  # LAND
    assert land.command == 21
    # bad arm parameters
    assert _reason(v, g.pack_command_long(400, (0.5,))) == ["bad_value"]
    # MAVLink 1 framing is refused
    m1 = common_v1.MAVLink(None, 255, 190)
    v1 = m1.set_attitude_target_encode(1, 1, 1, 0x80, (1, 0, 0, 0), 0, 0, 0, 0.5).pack(m1)
    assert v1[0] == 0xFE
    assert _reason(v, v1) == ["mavlink1"]
    # a well-formed frame with an id nobody knows
    unknown = bytearray(sat())
    unknown[7] = 0x99
    assert _reason(v, bytes(unknown)) == ["unknown_msgid"]
    assert v.stats.delivered == 2  # the good setpoint and the LAND command
    assert v.stats.rejected == sum(v.stats.rejected_reasons.values())
    assert v.stats.ignored == 2 == sum(v.stats.ignored_reasons.values())


def test_every_single_byte_error_is_caught():
    g, v = ends()
    tx, rx = mocap_ends()
    frames_ = [
        (v, g.pack_command(99, (0.1, 0.2, 0.3), 10.0)),
        (v, g.pack_arm(True)),
        (rx, tx.pack_mocap(5, (1, 2, 3), (1, 0, 0, 0))),
        (rx, tx.pack_marker(5, (1, 2, 3))),
    ]
    rng = np.random.default_rng(0)
    for end, buf in frames_:
        assert len(end.feed(buf, 0.0)) == 1
        for i in range(len(buf)):
            for x in (0x01, 0x80, 0xFF, int(rng.integers(1, 256))):
                bad = bytearray(buf)
                bad[i] ^= x
                st = end.stats
                c0, r0 = st.corrupted, st.rejected + st.ignored
                assert end.feed(bytes(bad), 0.0) == []
                assert st.corrupted + st.rejected + st.ignored > c0 + r0
                assert end.stats.corrupted <= c0 + 1  # one per corrupted datagram
        # the parser is not left in a bad state
        assert len(end.feed(buf, 0.0)) == 1


def test_stream_framing_reassembles_split_frames_and_skips_garbage():
    g = LinkEnd.ground(thrust_scale=SCALE)
    v = LinkEnd.vehicle(thrust_scale=SCALE, framing="stream")
    stream = b"".join(
        [b"\x00garbage\xfd\x01"] + [g.pack_command(i, (0.0, 0.0, 0.1 * i), 5.0) for i in range(20)]
    )
    rng = np.random.default_rng(1)
    cuts = sorted(rng.choice(len(stream), size=60, replace=False))
    got = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += v.feed(stream[prev:c], 0.0)
        prev = c
    # the stray 0xFD 0x01 eats the start of the first frame; all others come through
    assert [c.time_boot_ms for c in got] == list(range(20))[-len(got) :]
    assert len(got) >= 19
    assert v.stats.corrupted >= 1


def test_datagram_framing_drops_a_truncated_frame_only():
    g, v = ends()
    a = g.pack_command(1, (0, 0, 0), 1.0)
    b = g.pack_command(2, (0, 0, 0), 1.0)
    assert v.feed(a[:-3], 0.0) == []
    assert v.stats.corrupted == 1
    assert [c.time_boot_ms for c in v.feed(b, 0.0)] == [2]
    # two frames in one datagram both come through
    assert [c.time_boot_ms for c in v.feed(a + b, 0.0)] == [1, 2]


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="unknown message names"):
        LinkEnd(
            system_id=1,
            component_id=1,
            peer_system=2,
            peer_component=0,
            accept={"GPS_RAW_INT"},
            thrust_scale=None,
        )
    with pytest.raises(ValueError, match="needs a thrust_scale"):
        LinkEnd(
            system_id=1,
            component_id=1,
            peer_system=2,
            peer_component=0,
            accept={"SET_ATTITUDE_TARGET"},
            thrust_scale=None,
        )
    with pytest.raises(ValueError, match="framing"):
        LinkEnd.vehicle(thrust_scale=SCALE, framing="bytes")
    with pytest.raises(ValueError, match="bad MAVLink ids"):
        LinkEnd.vehicle(thrust_scale=SCALE, system_id=0)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=8))
def test_fuzz_random_bytes_never_raise_and_never_deliver(chunks):
    for framing in ("datagram", "stream"):
        v = LinkEnd.vehicle(thrust_scale=SCALE, framing=framing)
        _, rx = mocap_ends()
        for c in chunks:
            assert v.feed(c, 0.0) == []
            assert rx.feed(c, 0.0) == []
        assert v.stats.delivered == 0 and rx.stats.delivered == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=60), st.integers(0, 2**32 - 1))
def test_fuzz_garbage_around_a_frame_never_turns_into_a_command(junk, seed):
    """Junk with a valid-looking start, a real frame after it: only the real one comes out."""
    g, _ = ends()
    v = LinkEnd.vehicle(thrust_scale=SCALE, framing="stream")
    frame = g.pack_command(seed & 0xFFFF, (0.1, 0.2, 0.3), 5.0)
    out = v.feed(b"\xfd" + junk, 0.0) + v.feed(frame * 3, 0.0)
    assert all(c == out[0] for c in out)
    assert all(c.time_boot_ms == seed & 0xFFFF for c in out)


@pytest.mark.parametrize("framing", ["datagram", "stream"])
def test_a_used_link_end_is_freed_by_reference_counting(framing):
    import gc
    import weakref

    g = LinkEnd.ground(thrust_scale=SCALE, framing=framing)
    v = LinkEnd.vehicle(thrust_scale=SCALE, framing=framing)
    assert len(v.feed(g.pack_command(1, (0.1, 0.2, 0.3), 9.81), 0.0)) == 1
    assert len(g.feed(v.pack_attitude(1, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0)) == 1
    refs = [weakref.ref(g), weakref.ref(v)]
    was_enabled = gc.isenabled()
    gc.disable()  # no cyclic collection: only reference counting may free them
    try:
        del g, v
        assert [r() for r in refs] == [None, None]
    finally:
        if was_enabled:
            gc.enable()
