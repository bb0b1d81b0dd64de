"""The fast wire path against pymavlink's own packing and decoding.

The product code frames the five high-rate messages once, on the fast path
(:mod:`flypend.link._wire`). Here pymavlink is the reference: every pack method's
bytes must equal pymavlink's own ``MAVLink_<msg>_message(...).pack(mav)`` from the
same state (sequence number, signing time stamp), over random and edge values,
signed and unsigned; and what a link end delivers must equal pymavlink's decode of
the same bytes, turned into the project's frames, on good, damaged and fuzzed frames,
in datagram framing (the fast unframing) and stream framing (pymavlink's parser).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flypend.link import _wire, dialect, frames
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import (
    Attitude,
    AttitudeTargetCmd,
    LocalPosition,
    MarkerSample,
    MocapPose,
)
from flypend.link.signing import SigningConfig

SCALE = ThrustScale(20.0)
KEY = bytes(range(32))
TS0 = 10**9
mod = dialect.mavlink()
F32_MAX = 3.4028234663852886e38
F32_TINY = 1.401298464324817e-45  # the smallest subnormal
EDGE_FLOATS = (0.0, -0.0, 1.0, -1.0, F32_TINY, -F32_TINY, 1e-30, 3e38, -3e38, 123456.789)


def make(kind, signed=False, allow=frozenset(), framing="datagram"):
    sg = SigningConfig(KEY, 3, TS0, allow_unsigned=allow) if signed else None
    if kind == "ground":
        return LinkEnd.ground(thrust_scale=SCALE, signing=sg, framing=framing)
    if kind == "vehicle":
        return LinkEnd.vehicle(thrust_scale=SCALE, signing=sg, framing=framing)
    return LinkEnd(
        system_id=255 if kind == "mocap_rx" else 100,
        component_id=0,
        peer_system=100 if kind == "mocap_rx" else 255,
        peer_component=0,
        accept={"ATT_POS_MOCAP", "PENDULUM_MARKER"},
        thrust_scale=None,
        signing=sg,
        framing=framing,
    )


def reference_mav(end, signed):
    """A stock pymavlink MAVLink in the state of ``end``'s (ids, seq, signing)."""
    mav = mod.MAVLink(None, end.system_id, end.component_id)
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 3
        mav.signing.timestamp = TS0
        mav.signing.sign_outgoing = True
    return mav


def reference_pack(mav, name, args):
    """pymavlink's own bytes for message ``name`` with wire values ``args``; the
    sequence number advances as ``MAVLink.send`` advances it."""
    buf = getattr(mod, f"MAVLink_{name.lower()}_message")(*args).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def unit_quat(rng):
    q = rng.normal(size=4)
    return tuple(float(c) for c in q / np.linalg.norm(q))


def vec(rng, scale=3.0):
    return tuple(float(c) for c in rng.normal(scale=scale, size=3))


def edge_vec(rng):
    return tuple(float(rng.choice(EDGE_FLOATS)) for _ in range(3))


def cases(kind, rng, n):
    """``(pack method, its arguments, message name, pymavlink's wire arguments)``."""
    out = []
    for k in range(n):
        edge = k % 3 == 0
        if kind == "ground":
            w = edge_vec(rng) if edge else vec(rng, 5.0)
            a = float(rng.choice((-5.0, 0.0, 10.0, 20.0, 25.0))) if edge else rng.uniform(-5, 30)
            tb = (0, 1, 2**32 - 1)[int(rng.integers(0, 3))] if edge else int(rng.integers(0, 2**32))
            th = min(max(a / SCALE.full_scale_mps2, 0.0), 1.0)  # to the vehicle, 1/1
            wire = (tb, 1, 1, 0x80, (1.0, 0.0, 0.0, 0.0), *frames.rates_flu_to_frd(w), th)
            out.append(("pack_command", (tb, w, a), "SET_ATTITUDE_TARGET", wire))
        elif kind == "vehicle":
            q = unit_quat(rng) if not edge else (1.0, 0.0, 0.0, 0.0)
            w = edge_vec(rng) if edge else vec(rng, 5.0)
            p = edge_vec(rng) if edge else vec(rng)
            tb = (0, 2**32 - 1)[int(rng.integers(0, 2))] if edge else int(rng.integers(0, 2**32))
            rpy = frames.quat_to_euler_zyx(frames.quat_o_flu_to_ned_frd(q))
            out.append(
                (
                    "pack_attitude",
                    (tb, q, w),
                    "ATTITUDE",
                    (tb, *rpy, *frames.rates_flu_to_frd(w)),
                )
            )
            out.append(
                (
                    "pack_local_position",
                    (tb, p, w),
                    "LOCAL_POSITION_NED",
                    (tb, *frames.enu_to_ned(p), *frames.enu_to_ned(w)),
                )
            )
        else:
            q = unit_quat(rng)
            p = edge_vec(rng) if edge else vec(rng)
            tu = (0, 2**64 - 1)[int(rng.integers(0, 2))] if edge else int(rng.integers(0, 2**63))
            quality = int(rng.choice((0, 1, 255))) if edge else int(rng.integers(0, 256))
            cov = (math.nan,) + (0.0,) * 20
            qn = frames.quat_o_flu_to_ned_frd(q)
            out.append(
                ("pack_mocap", (tu, p, q), "ATT_POS_MOCAP", (tu, qn, *frames.enu_to_ned(p), cov))
            )
            out.append(
                (
                    "pack_marker",
                    (tu, p, quality),
                    "PENDULUM_MARKER",
                    (tu, *frames.enu_to_ned(p), quality),
                )
            )
    return out


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("kind", ["ground", "vehicle", "mocap_tx"])
def test_every_fast_pack_is_byte_identical_to_pymavlinks_own(kind, signed):
    end = make(kind, signed)
    ref = reference_mav(end, signed)
    for method, args, name, wire in cases(kind, np.random.default_rng(1), 300):
        got = getattr(end, method)(*args)
        want = reference_pack(ref, name, wire)
        assert got == want, (method, args)
    assert end.stats.sent % 256 == ref.seq


def test_zero_payloads_are_cut_as_pymavlink_cuts_them():
    end = make("mocap_tx")
    ref = reference_mav(end, False)
    got = end.pack_marker(0, (0.0, 0.0, -0.0), 0)  # NED (0, 0, 0)
    assert got == reference_pack(ref, "PENDULUM_MARKER", (0, 0.0, 0.0, 0.0, 0))
    assert got[1] == 1  # MAVLink 2 trailing-zero truncation keeps one byte


# --- decoding ---------------------------------------------------------------------------


def expected(m, full=SCALE.full_scale_mps2):
    """What a link end must deliver for pymavlink's decoded message ``m``, or None."""
    name = m.get_type()
    fin = math.isfinite
    if name == "SET_ATTITUDE_TARGET":
        rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        if (m.target_system, m.type_mask) != (1, 0x80) or m.target_component not in (0, 1):
            return None
        if not (all(map(fin, rates)) and 0.0 <= m.thrust <= 1.0):
            return None
        return AttitudeTargetCmd(
            m.time_boot_ms, frames.rates_frd_to_flu(rates), m.thrust * full, m._signed
        )
    if name == "ATT_POS_MOCAP":
        pos = (m.x, m.y, m.z)
        if not (abs(sum(c * c for c in m.q) - 1.0) < 1e-3 and all(map(fin, pos))):
            return None
        return MocapPose(
            m.time_usec, frames.ned_to_enu(pos), frames.quat_ned_frd_to_o_flu(tuple(m.q))
        )
    if name == "PENDULUM_MARKER":
        pos = (m.x, m.y, m.z)
        if m.quality and not all(map(fin, pos)):
            return None
        return MarkerSample(m.time_usec, frames.ned_to_enu(pos), m.quality)
    if name == "ATTITUDE":
        v = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not all(map(fin, v)):
            return None
        q = frames.quat_ned_frd_to_o_flu(frames.euler_zyx_to_quat(*v[:3]))
        return Attitude(m.time_boot_ms, q, frames.rates_frd_to_flu(v[3:]))
    if name == "LOCAL_POSITION_NED":
        v = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not all(map(fin, v)):
            return None
        return LocalPosition(m.time_boot_ms, frames.ned_to_enu(v[:3]), frames.ned_to_enu(v[3:]))
    raise AssertionError(name)


def stock_decode(frame, signed):
    """pymavlink's stock decoder on one frame: its message, or None if it refuses it."""
    mav = mod.MAVLink(None, 0, 0)
    if signed:
        mav.signing.secret_key = KEY
    try:
        return mav.decode(bytearray(frame))
    except Exception:
        return None


def reference_decode(frame, rx_kind, signed):
    """pymavlink's stock decoder on one frame: the expected delivery list."""
    m = stock_decode(frame, signed)
    if m is None:
        return []
    peer = {"vehicle": 255, "ground": 1, "mocap_rx": 100}[rx_kind]
    if m.get_srcSystem() != peer:
        return []
    e = expected(m)
    return [] if e is None else [e]


def same_everywhere(rx, stream_rx, frame, rx_kind, signed, check_reference=True):
    got = rx.feed(frame, 1.0)
    if stream_rx is not None:  # pymavlink's parser, the same validators
        assert stream_rx.feed(frame, 1.0) == got
    if check_reference:
        assert got == reference_decode(frame, rx_kind, signed)
    return got


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize(
    ("tx_kind", "rx_kind"), [("ground", "vehicle"), ("vehicle", "ground"), ("mocap_tx", "mocap_rx")]
)
def test_decode_agrees_with_pymavlink_on_good_and_damaged_frames(tx_kind, rx_kind, signed):
    rng = np.random.default_rng(2)
    tx = make(tx_kind, signed)
    rx, srx = make(rx_kind, signed), make(rx_kind, signed, framing="stream")
    sent = [getattr(tx, m)(*a) for m, a, _, _ in cases(tx_kind, rng, 60)]
    delivered = 0
    for fr in sent:
        for _ in range(6):
            bad = bytearray(fr)
            for i in rng.choice(len(bad), size=int(rng.integers(1, 4)), replace=False):
                bad[int(i)] ^= int(rng.integers(1, 256))
            # a damaged frame is never delivered (its CRC or HMAC fails); not in
            # stream framing, where a damaged length may hold back the next frame
            assert same_everywhere(rx, None, bytes(bad), rx_kind, signed, False) == []
        got = same_everywhere(rx, srx, fr, rx_kind, signed)
        delivered += len(got)
        if signed:  # the same bytes again: a replay
            assert same_everywhere(rx, srx, fr, rx_kind, signed, False) == []
    # edge values that the validators refuse (non-finite after f32, thrust) are fine too;
    # everything a stock decoder takes as valid is delivered
    assert delivered == sum(len(reference_decode(fr, rx_kind, signed)) for fr in sent)
    assert delivered > len(sent) // 2
    other = make(tx_kind, signed=False)  # unsigned frames to a signed end
    for m, a, _, _ in cases(tx_kind, rng, 5):
        fr = getattr(other, m)(*a)
        same_everywhere(rx, srx, fr, rx_kind, signed, not signed)
    if signed:
        assert rx.stats.rejected_reasons.get("unsigned", 0) >= 5


def test_decode_agrees_on_whitelist_and_bad_values():
    rx = make("ground", True, allow=frozenset({"ATTITUDE"}))
    srx = make("ground", True, allow=frozenset({"ATTITUDE"}), framing="stream")
    v_plain = make("vehicle")
    assert (
        len(
            same_everywhere(
                rx, srx, v_plain.pack_attitude(1, (1, 0, 0, 0), (0, 0, 0)), "ground", False
            )
        )
        == 1
    )
    assert (
        same_everywhere(
            rx, srx, v_plain.pack_local_position(1, (0, 0, 0), (0, 0, 0)), "ground", False, False
        )
        == []
    )
    assert (
        same_everywhere(
            rx,
            srx,
            v_plain.pack_attitude(2, (1, 0, 0, 0), (math.nan, 0, 0)),
            "ground",
            False,
            False,
        )
        == []
    )
    assert rx.stats.rejected_reasons == {"unsigned": 1, "bad_value": 1}


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3),
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6, width=32),
)
def test_any_command_packs_as_pymavlink_and_decodes_as_it(tb, omega, a):
    g, v = make("ground"), make("vehicle")
    if not all(map(math.isfinite, omega)):
        with pytest.raises(ValueError):
            g.pack_command(tb, omega, a)
        return
    fr = g.pack_command(tb, omega, a)
    th = min(max(a / SCALE.full_scale_mps2, 0.0), 1.0)
    wire = (tb, 1, 1, 0x80, (1.0, 0.0, 0.0, 0.0), *frames.rates_flu_to_frd(omega), th)
    assert fr == reference_pack(reference_mav(g, False), "SET_ATTITUDE_TARGET", wire)
    got = v.feed(fr, 0.0)
    assert got == reference_decode(fr, "vehicle", False) and len(got) == 1


HOT_IDS = {
    "SET_ATTITUDE_TARGET": 82,
    "ATT_POS_MOCAP": 138,
    "PENDULUM_MARKER": 48100,
    "ATTITUDE": 30,
    "LOCAL_POSITION_NED": 32,
}


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from(sorted(HOT_IDS)),
    st.binary(min_size=1, max_size=120),
    st.integers(0, 255),
    st.booleans(),
)
def test_structured_fuzz_any_payload_with_a_valid_crc(name, payload, src, good_crc):
    """Well-framed hot frames with arbitrary payloads: as pymavlink decodes them, never raise."""
    cls = _wire.HOT[name]
    msg_id = HOT_IDS[name]
    assert cls.id == msg_id
    head = bytes(
        [0xFD, len(payload), 0, 0, 7, src, 0, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16]
    )
    crc = mod.x25crc(head[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    c = crc.crc if good_crc else crc.crc ^ 0x5A5A
    frame = head + payload + bytes([c & 0xFF, c >> 8])
    for rx_kind in ("vehicle", "ground", "mocap_rx"):
        rx, srx = make(rx_kind), make(rx_kind, framing="stream")
        same_everywhere(rx, srx, frame, rx_kind, False, name in _accepts(rx))
        if not good_crc:
            assert rx.stats.delivered == 0 and rx.stats.corrupted == 1


def _accepts(end):
    return end.accept


# --- the lockstep barrier (TIMESYNC past the emulated link) -----------------------------


def barrier_times(rng, n):
    edge = [0.0, 1e-9, 0.02, 1.0, 1e6, 9.2e9, -0.02]
    return edge + [float(rng.uniform(0.0, 1e5)) for _ in range(n)]


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("signed", [False, True])
def test_a_barrier_is_pymavlinks_timesync_byte_for_byte(signed, compiled):
    from flypend.link.signing import direct_link_id

    if compiled and not LinkEnd.vehicle(thrust_scale=SCALE).compiled:
        pytest.skip("the C link kernel is not built")
    end = make("vehicle", signed)
    end.compiled = compiled
    ref = reference_mav(end, signed)
    ref.signing.link_id = direct_link_id(3)
    for t in barrier_times(np.random.default_rng(5), 300):
        assert end.pack_barrier(t) == reference_pack(ref, "TIMESYNC", (0, round(t * 1e9))), t
    with pytest.raises(ValueError, match="TIMESYNC: field out of range"):
        end.pack_barrier(1e10)  # 1e19 ns: past int64
    assert end.stats.sent == 0  # past the link: not the link's


def reference_barrier(frame, want, signed):
    """pymavlink's stock decoder on one frame: the barrier time [s] or None."""
    m = stock_decode(frame, signed)
    if m is None or m.get_type() != "TIMESYNC" or m.get_srcSystem() != want or m.tc1 != 0:
        return None
    return m.ts1 * 1e-9


def test_an_unsigned_barrier_reads_as_pymavlink_decodes_it_good_damaged_or_not_one():
    rng = np.random.default_rng(6)
    v, other = make("vehicle"), LinkEnd.vehicle(thrust_scale=SCALE, system_id=9)
    g = make("ground")
    mav = mod.MAVLink(None, 1, 1)
    frames_ = []
    for t in barrier_times(rng, 100):
        frames_ += [v.pack_barrier(t), other.pack_barrier(t)]
    frames_ += [
        bytes(mod.MAVLink_timesync_message(tc1, ts1).pack(mav))
        for tc1, ts1 in ((5, 10**9), (-1, 0), (0, 0), (0, -(2**63)), (0, 2**63 - 1))
    ]
    frames_.append(v.pack_heartbeat(2, 12, 1, 0, 3))
    damaged = []
    for f in frames_:
        for _ in range(3):
            b = bytearray(f)
            b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(0, 8))
            damaged.append(bytes(b))
        damaged += [f[:-1], f + b"\x00", f[:10]]
    for f in frames_ + damaged:
        for want in (1, 9):
            assert g.read_barrier(f, want) == reference_barrier(f, want, False), f.hex()
    assert g.stats.rejected == g.stats.corrupted == 0
