"""The fast framing path is byte-identical to pymavlink and decodes exactly like it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import SigningConfig

SCALE = ThrustScale(20.0)
KEY = bytes(range(32))


def make(kind, fast, signed=False, allow=frozenset()):
    sg = SigningConfig(KEY, 3, 10**9, allow_unsigned=allow) if signed else None
    if kind == "ground":
        return LinkEnd.ground(thrust_scale=SCALE, signing=sg, fast_path=fast)
    if kind == "vehicle":
        return LinkEnd.vehicle(thrust_scale=SCALE, signing=sg, fast_path=fast)
    return LinkEnd(
        system_id=255 if kind == "mocap_rx" else 100,
        component_id=0,
        peer_system=100 if kind == "mocap_rx" else 255,
        peer_component=0,
        accept={"ATT_POS_MOCAP", "PENDULUM_MARKER"},
        thrust_scale=None,
        signing=sg,
        fast_path=fast,
    )


def traffic(end, rng, n):
    """n random hot frames from end (a ground, vehicle or mocap sender)."""
    out = []
    for k in range(n):
        q = rng.normal(size=4)
        q = tuple(float(c) for c in q / np.linalg.norm(q))
        v3 = tuple(float(c) for c in rng.normal(scale=3, size=3))
        w3 = tuple(float(c) for c in rng.normal(scale=5, size=3))
        if end.accept & {"ATTITUDE"}:  # ground: sends commands
            a = float(rng.uniform(-5, 30))
            out.append(end.pack_command(k * 20, w3, a))
        elif end.accept & {"SET_ATTITUDE_TARGET"}:  # vehicle: sends telemetry
            out.append(end.pack_attitude(k, q, w3))
            out.append(end.pack_local_position(k, v3, w3))
        else:
            out.append(end.pack_mocap(k * 5000, v3, q))
            out.append(end.pack_marker(k * 5000, v3, int(rng.integers(0, 256))))
    return out


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("kind", ["ground", "vehicle", "mocap_tx"])
def test_fast_pack_is_byte_identical_to_pymavlink(kind, signed):
    a, b = make(kind, True, signed), make(kind, False, signed)
    fa = traffic(a, np.random.default_rng(1), 300)
    fb = traffic(b, np.random.default_rng(1), 300)
    assert fa == fb
    assert a.stats.as_dict() == b.stats.as_dict()
    # zero payloads are cut the same way (MAVLink 2 trailing-zero truncation)
    assert a.pack_marker(0, (0.0, 0.0, 0.0), 0) == b.pack_marker(0, (0.0, 0.0, 0.0), 0)


def _both(rx_kind, signed, allow=frozenset()):
    return make(rx_kind, True, signed, allow), make(rx_kind, False, signed, allow)


def _same(fast, slow, data):
    a = fast.feed(data, 1.0)
    b = slow.feed(data, 1.0)
    assert a == b
    assert fast.stats.as_dict() == slow.stats.as_dict()
    return a


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize(
    ("tx_kind", "rx_kind"), [("ground", "vehicle"), ("vehicle", "ground"), ("mocap_tx", "mocap_rx")]
)
def test_fast_decode_agrees_with_pymavlink_on_good_and_damaged_frames(tx_kind, rx_kind, signed):
    rng = np.random.default_rng(2)
    tx = make(tx_kind, True, signed)
    fast, slow = _both(rx_kind, signed)
    frames = traffic(tx, rng, 60)
    delivered = 0
    for fr in frames:
        for _ in range(6):
            bad = bytearray(fr)
            for i in rng.choice(len(bad), size=int(rng.integers(1, 4)), replace=False):
                bad[int(i)] ^= int(rng.integers(1, 256))
            assert _same(fast, slow, bytes(bad)) == []
        delivered += len(_same(fast, slow, fr))
        assert _same(fast, slow, fr) == [] or not signed  # a replay when signed
    assert delivered == len(frames)
    # frames from a stranger, unsigned, or wrongly signed
    other = make(tx_kind, False, signed=False)
    for fr in traffic(other, rng, 5):
        _same(fast, slow, fr)
    if signed:
        assert fast.stats.rejected_reasons.get("unsigned", 0) >= 5


def test_fast_decode_agrees_on_whitelist_and_bad_values():
    fast, slow = _both("ground", True, allow=frozenset({"ATTITUDE"}))
    v_plain = make("vehicle", True)
    assert len(_same(fast, slow, v_plain.pack_attitude(1, (1, 0, 0, 0), (0, 0, 0)))) == 1
    assert _same(fast, slow, v_plain.pack_local_position(1, (0, 0, 0), (0, 0, 0))) == []
    assert _same(fast, slow, v_plain.pack_attitude(2, (1, 0, 0, 0), (math.nan, 0, 0))) == []
    assert fast.stats.rejected_reasons == {"unsigned": 1, "bad_value": 1}


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3),
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6, width=32),
)
def test_fast_and_reference_paths_agree_for_any_command(tb, omega, a):
    g_fast, g_slow = make("ground", True), make("ground", False)
    v_fast, v_slow = make("vehicle", True), make("vehicle", False)
    if not all(map(math.isfinite, omega)):
        with pytest.raises(ValueError):
            g_fast.pack_command(tb, omega, a)
        with pytest.raises(ValueError):
            g_slow.pack_command(tb, omega, a)
        return
    fa, fb = g_fast.pack_command(tb, omega, a), g_slow.pack_command(tb, omega, a)
    assert fa == fb
    ra, rb = v_fast.feed(fa, 0.0), v_slow.feed(fa, 0.0)
    assert ra == rb and len(ra) == 1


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
    """Well-framed hot frames with arbitrary payloads: both paths agree and never raise."""
    from flypend.link import _wire, dialect

    mod = dialect.mavlink()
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
        fast, slow = _both(rx_kind, False)
        _same(fast, slow, frame)
        if not good_crc:
            assert fast.stats.delivered == 0 and fast.stats.corrupted == 1
