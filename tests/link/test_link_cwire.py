"""The link's C kernel (link/_cwire.c) against its Python twin, bit for bit.

Two link ends of each kind, one with ``compiled=True`` and one with ``compiled=False``,
get the same calls: every packed frame must be the same bytes, every datagram fed must
deliver the same messages (floats compared by their bits, NaN included) and leave the
same counters, refusal reasons and signing state, on valid, damaged, truncated, fuzzed,
foreign, mis-signed and replayed frames, datagrams of several frames, garbage, and
arguments the C path leaves to Python (lists, ints, numpy floats, out-of-range values).
test_link_wire.py checks the Python path against pymavlink itself.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from flypend.link import _wire, codec, dialect
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import SigningConfig

pytestmark = pytest.mark.skipif(codec._cwire is None, reason="the link's C kernel is not built")

SCALE = ThrustScale(20.0)
KEY = bytes(range(32))
mod = dialect.mavlink()
HOT = _wire.HOT_BY_ID
IDS = {h.name: h.id for h in HOT.values()}


def same(a, b) -> bool:
    """Equal, floats by their bits (NaN payloads and the sign of zero included)."""
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, tuple | list):
        return (
            type(a) is type(b) and len(a) == len(b) and all(map(same, a, b))
        )  # named tuples: the same class
    return type(a) is type(b) and a == b


def pair(kind: str, signing: bool = False, allow=frozenset(), clock=None):
    """(C end, Python end) of one kind, in the same state."""
    ends = []
    for compiled in (True, False):
        sg = SigningConfig(KEY, 7, 10**9, allow_unsigned=allow, clock=clock) if signing else None
        if kind == "ground":
            e = LinkEnd.ground(thrust_scale=SCALE, signing=sg, compiled=compiled)
        elif kind == "vehicle":
            e = LinkEnd.vehicle(thrust_scale=SCALE, signing=sg, compiled=compiled)
        else:
            e = LinkEnd.mocap(
                system_id=255 if kind == "mocap_rx" else 100,
                component_id=190 if kind == "mocap_rx" else 0,
                peer_system=100 if kind == "mocap_rx" else 255,
                signing=sg,
                compiled=compiled,
            )
        ends.append(e)
    assert ends[0].compiled and not ends[1].compiled
    return ends


def state(end: LinkEnd):
    mav = end._mav
    streams = dict(mav.verifier.streams) if mav.verifier is not None else None
    return (end.stats.as_dict(), end.stats.stamp_age_sum_s, mav.seq, streams)


def check_feed(c: LinkEnd, p: LinkEnd, data, t):
    """The C end's and the Python end's feed alike (returned)."""
    got, want = c.feed(data, t), p.feed(data, t)
    assert same(got, want), (data, got, want)
    assert same(state(c), state(p))
    return want


# --- frames to feed ----------------------------------------------------------------------


def _payload(rng, name: str, bad: bool) -> bytes:
    """A random payload of a high-rate message; ``bad``: NaN, inf, huge, off-unit values."""
    h = HOT[IDS[name]]
    special = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-45, 3.4e38, 1.0)

    def f(scale=1.0):
        return float(rng.choice(special)) if bad and rng.random() < 0.4 else rng.normal() * scale

    if name == "SET_ATTITUDE_TARGET":
        th = f(0.5) if bad else rng.uniform(-0.2, 1.2)
        mask = int(rng.choice((0x80, 0x80, 0x07, 0))) if bad else 0x80
        tsys = int(rng.choice((1, 1, 2, 0))) if bad else 1
        tcomp = int(rng.choice((1, 0, 5))) if bad else 1
        v = (int(rng.integers(0, 2**32)), f(), f(), f(), f(), f(3), f(3), f(3), th)
        return h.pack(*v, tsys, tcomp, mask)
    if name == "ATT_POS_MOCAP":
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q) * (rng.choice((1.0, 1.01, 0.9995)) if bad else 1.0)
        q = [float(x) if not (bad and rng.random() < 0.2) else math.nan for x in q]
        return h.pack(int(rng.integers(0, 2**63)), *q, f(2), f(2), f(2), *([0.0] * 21))
    if name == "PENDULUM_MARKER":
        quality = int(rng.choice((0, 255, 1))) if bad else 255
        return h.pack(int(rng.integers(0, 2**64, dtype=np.uint64)), f(), f(), f(), quality)
    return h.pack(int(rng.integers(0, 2**32)), *(f(2) for _ in range(6)))


def _frame(sender_mav, name: str, payload: bytes) -> bytes:
    h = HOT[IDS[name]]
    return _wire.pack_frame(sender_mav, h.id, h.extra, payload)


def _other_frame(sender: LinkEnd, rng) -> bytes:
    """A frame pymavlink decodes (heartbeat, command, text, ...)."""
    k = int(rng.integers(0, 4))
    if k == 0:
        return sender.pack_heartbeat(2, 12, 0, 0, 4)
    if k == 1:
        return sender.pack_arm(bool(rng.integers(0, 2)))
    if k == 2:
        return sender.pack_message(mod.MAVLink_statustext_message(4, b"hello", 0, 0))
    return sender.pack_message(mod.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))


def _damage(rng, frame: bytes) -> bytes:
    b = bytearray(frame)
    how = int(rng.integers(0, 6))
    if how == 0:  # a bit flip anywhere
        i = int(rng.integers(0, len(b)))
        b[i] ^= 1 << int(rng.integers(0, 8))
    elif how == 1:  # cut short
        b = b[: int(rng.integers(0, len(b)))]
    elif how == 2:  # an unknown incompat flag
        b[2] |= 0x02
    elif how == 3:  # the length byte off by a few
        b[1] = (b[1] + int(rng.integers(1, 4))) & 0xFF
    elif how == 4:  # garbage in front
        b = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 5)), dtype=np.uint8)) + b
    else:  # another system id (CRC broken too)
        b[5] = (b[5] + 1) & 0xFF
    return bytes(b)


def _senders(kind: str, signing: bool):
    """Ends that send to the receiver ``kind``: its peer, a stranger system, and the
    peer with another component (and a wrong key, when signing)."""
    sg = SigningConfig(KEY, 9, 10**9) if signing else None
    bad_sg = SigningConfig(bytes(32), 9, 10**9) if signing else None
    if kind == "ground":
        mk = lambda sys_, comp, s: LinkEnd.vehicle(  # noqa: E731
            thrust_scale=SCALE, signing=s, system_id=sys_, component_id=comp
        )
    elif kind == "vehicle":
        mk = lambda sys_, comp, s: LinkEnd.ground(  # noqa: E731
            thrust_scale=SCALE, signing=s, system_id=sys_, component_id=comp
        )
    else:
        mk = lambda sys_, comp, s: LinkEnd.mocap(  # noqa: E731
            system_id=sys_, component_id=comp, peer_system=255, signing=s
        )
    peer = {"ground": 1, "vehicle": 255, "mocap_rx": 100}[kind]
    return [mk(peer, 1, sg), mk(peer % 255 + 1, 1, sg), mk(peer, 2, sg), mk(peer, 1, bad_sg)]


NAMES = {
    "ground": ("ATTITUDE", "LOCAL_POSITION_NED", "ATT_POS_MOCAP"),
    "vehicle": ("SET_ATTITUDE_TARGET", "ATTITUDE"),
    "mocap_rx": ("ATT_POS_MOCAP", "PENDULUM_MARKER", "SET_ATTITUDE_TARGET"),
}


@pytest.mark.parametrize("kind", ["ground", "vehicle", "mocap_rx"])
@pytest.mark.parametrize("signing", [False, True, "allow"])
def test_feed_delivers_and_counts_the_same_as_python(kind, signing):
    rng = np.random.default_rng(hash((kind, str(signing))) & 0xFFFF)
    allow = frozenset({"ATT_POS_MOCAP", "PENDULUM_MARKER", "ATTITUDE"}) if signing else set()
    c, p = pair(kind, bool(signing), allow if signing == "allow" else frozenset())
    # and through the bound kernel (LinkEnd.feed_kernel; None: feed, its Python twin)
    kc, _ = pair(kind, bool(signing), allow if signing == "allow" else frozenset())
    kernel = kc.feed_kernel()
    assert kernel is not None
    if kind == "ground":
        for e in (c, p, kc):
            e.lock_component(1)
    senders = _senders(kind, bool(signing)) + _senders(kind, False)[:1]
    sent: list[bytes] = []
    for k in range(1500):
        s = senders[int(rng.choice(len(senders), p=(0.6, 0.1, 0.1, 0.1, 0.1)))]
        frames = []
        for _ in range(int(rng.choice((1, 1, 2, 3)))):
            if rng.random() < 0.15:
                frames.append(_other_frame(s, rng))
            else:
                name = str(rng.choice(NAMES[kind]))
                frames.append(_frame(s._mav, name, _payload(rng, name, rng.random() < 0.3)))
        if rng.random() < 0.2:
            i = int(rng.integers(0, len(frames)))
            frames[i] = _damage(rng, frames[i])
        data = b"".join(frames)
        r = rng.random()
        if r < 0.05 and sent:  # a replay of an earlier datagram
            data = sent[int(rng.integers(0, len(sent)))]
        elif r < 0.08:
            data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 40)), dtype=np.uint8))
        sent.append(data)
        t = 1000.0 + 0.005 * k
        if k % 7 == 0:
            arg = bytearray(data)
        elif k % 11 == 0:
            arg = memoryview(data)
        else:
            arg = data
        ta = int(t) if k % 13 == 0 else t
        direct = kernel(kc, arg, ta)
        direct = kc.feed(arg, ta) if direct is None else direct
        want = check_feed(c, p, arg, ta)
        assert same(direct, want), (data, direct, want)
        assert same(state(kc), state(p))
    st = p.stats
    assert st.delivered > 300 and st.corrupted > 50 and st.rejected > 20
    if signing:
        assert {"bad_signature", "replay"} <= set(st.rejected_reasons)
        if signing is True:
            assert "unsigned" in st.rejected_reasons
    if kind != "ground":
        assert "foreign_system" in st.rejected_reasons
    else:
        assert "foreign_component" in st.rejected_reasons


def test_feed_of_one_mocap_sample_takes_the_c_path_and_delivers_the_pose_and_marker():
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    c, p = pair("mocap_rx")
    data = tx.pack_mocap(5_000, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    data += tx.pack_marker(5_000, (1.0, 2.0, 3.5))
    probe, _ = pair("mocap_rx")
    assert codec._cwire.feed(probe, data, 0.01) is not None
    got = c.feed(data, 0.01)
    assert same(got, p.feed(data, 0.01))
    pose, marker = got
    assert pose.position_o == (1.0, 2.0, 3.0) and marker.marker_o == (1.0, 2.0, 3.5)
    # not whole frames: the C kernel says so, and the parser takes it
    assert codec._cwire.feed(probe, data[:-1], 0.01) is None
    assert codec._cwire.feed(probe, data, "later") is None
    check_feed(c, p, data[:-1], 0.02)


def test_a_stream_end_and_a_partial_frame_in_the_parser_go_through_python():
    c, p = pair("mocap_rx")
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    frame = tx.pack_mocap(10, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    for e in (c, p):
        e._mav.parse_char(frame[:5])  # a partial frame waits in pymavlink's buffer
    # the bound kernels leave it to Python, nothing done
    before = state(c)
    assert c.feed_kernel()(c, frame[5:], 0.1) is None
    assert c.feed_capture_kernel()(c, frame[5:], 0.1) is None
    assert same(state(c), before) and c._mav.buf_index != len(c._mav.buf)
    check_feed(c, p, frame[5:], 0.1)
    check_feed(c, p, frame, 0.2)
    stream = LinkEnd.mocap(
        system_id=255, component_id=0, peer_system=100, compiled=True, framing="stream"
    )
    py = LinkEnd.mocap(system_id=255, component_id=0, peer_system=100, compiled=False)
    for e in (stream, py):
        assert e.feed_kernel()(e, frame, 0.3) is None and e.stats.delivered == 0
    with pytest.raises(TypeError, match="3 arguments"):
        c.feed_kernel()(c, frame)

    class Logged(LinkEnd):  # an override of feed: no kernel bypasses it
        def feed(self, data, t_arrival):
            return super().feed(data, t_arrival)

    logged = Logged.mocap(system_id=255, component_id=0, peer_system=100)
    assert logged.feed_kernel() is None and logged.feed_capture_kernel() is None


# --- packing -------------------------------------------------------------------------------


def _pack_cases(rng):
    special = (math.nan, math.inf, -math.inf, -0.0, 3.5e38, 3.4028235e38, 1e-46, 1.0)

    def fl():
        return float(rng.choice(special)) if rng.random() < 0.2 else float(rng.normal())

    for k in range(400):
        usec = int(rng.integers(0, 2**62))
        if k % 17 == 0:
            usec = int(rng.choice((-1, 2**64, 2**64 - 1, 0)))
        elif k % 19 == 0:
            usec = float(usec)  # struct refuses a float
        pos = (fl(), fl(), fl())
        q = (fl(), fl(), fl(), fl())
        if k % 5 == 0:
            pos = list(pos)
        elif k % 7 == 0:
            pos = tuple(np.float64(v) for v in pos)
        elif k % 23 == 0:
            q = (1, 0, 0, 0)
        quality = int(rng.choice((0, 255, 1, 256, -1))) if k % 3 == 0 else 255
        yield usec, pos, q, quality


def _call(end: LinkEnd, name: str, *args):
    try:
        return getattr(end, name)(*args)
    except Exception as e:  # the same error, whichever path raised it
        return (type(e), str(e))


@pytest.mark.parametrize("signing", [False, True])
def test_pack_mocap_and_marker_give_the_same_bytes_and_errors(signing):
    c, p = pair("mocap_tx", signing)
    rng = np.random.default_rng(3)
    for usec, pos, q, quality in _pack_cases(rng):
        for name, args in (("pack_mocap", (usec, pos, q)), ("pack_marker", (usec, pos, quality))):
            got, want = _call(c, name, *args), _call(p, name, *args)
            assert got == want, (name, args, got, want)
            assert same(state(c), state(p))
    assert p.stats.sent > 500


def test_c_pack_leaves_a_signing_end_and_out_of_range_values_to_python():
    c, _ = pair("mocap_tx", signing=True)
    mav = c._mav
    assert codec._cwire.pack_mocap(mav, 1, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0)) is None
    u, _ = pair("mocap_tx")
    assert codec._cwire.pack_mocap(u._mav, -1, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0)) is None
    assert codec._cwire.pack_mocap(u._mav, 1, (4e38, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) is None
    assert codec._cwire.pack_marker(u._mav, 1, (0.0,) * 3, 256) is None
    assert codec._cwire.pack_marker(u._mav, 1, [0.0] * 3, 1) is not None  # a list is fine


@pytest.mark.parametrize("kind", ["ground", "vehicle"])
def test_every_other_hot_pack_gives_the_same_bytes(kind):
    c, p = pair(kind)
    rng = np.random.default_rng(5)
    for _ in range(300):
        tb = int(rng.integers(0, 2**32))
        v3 = tuple(float(x) for x in rng.normal(size=3))
        if kind == "ground":
            calls = [("pack_command", (tb, v3, float(rng.uniform(-5, 30))))]
        else:
            q = rng.normal(size=4)
            q = tuple(float(x) for x in q / np.linalg.norm(q))
            calls = [("pack_attitude", (tb, q, v3)), ("pack_local_position", (tb, v3, v3))]
        for name, args in calls:
            assert _call(c, name, *args) == _call(p, name, *args)
            assert same(state(c), state(p))


def test_crc_and_frame_match_the_python_wire_path():
    cw = codec._cwire
    rng = np.random.default_rng(9)
    for _ in range(500):
        buf = bytes(rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8))
        extra = int(rng.integers(0, 256))
        assert cw.crc(buf, extra) == _wire.crc16(buf, bytes((extra,)))
    a = mod.MAVLink(None, 42, 7)
    b = mod.MAVLink(None, 42, 7)
    for k in range(600):
        n = int(rng.integers(1, 256))
        payload = bytes(rng.integers(0, 256, size=n, dtype=np.uint8))
        if k % 4 == 0:
            payload = payload[: n // 2] + bytes(n - n // 2)  # trailing zeros to cut
        if k % 50 == 0:
            payload = bytes(n)
        msg_id = int(rng.choice((0, 30, 138, 48100, 2**24 - 1)))
        extra = int(rng.integers(0, 256))
        got = cw.frame(a, msg_id, extra, payload)
        assert got == _wire.pack_frame(b, msg_id, bytes((extra,)), payload)
        assert a.seq == b.seq
    with pytest.raises(ValueError, match="out of range"):
        cw.frame(a, 2**24, 0, b"\x01")
    with pytest.raises(TypeError, match="1..255 bytes"):
        cw.frame(a, 0, 0, b"")


def test_compiled_true_without_the_kernel_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(codec, "_cwire", None)
    with pytest.raises(ValueError, match="not built"):
        LinkEnd.mocap(system_id=1, component_id=0, peer_system=2, compiled=True)


def _capture_datagram(rng, tx: LinkEnd, k: int) -> bytes:
    """A motion-capture datagram, mostly one good capture (pose then marker, one stamp),
    else the cases feed_capture must leave as messages or refuse as feed does."""
    stamp = 10_000 + 5_000 * k
    pose = _frame(tx._mav, "ATT_POS_MOCAP", _payload(rng, "ATT_POS_MOCAP", rng.random() < 0.2))
    h = HOT[IDS["ATT_POS_MOCAP"]]
    pose_v = list(h.unpack(pose[10:-2] + bytes(h.size - (len(pose) - 12))))
    pose_v[0] = stamp
    pose = _frame(tx._mav, "ATT_POS_MOCAP", h.pack(*pose_v))
    quality = int(rng.choice((255, 255, 0, 1)))
    mstamp = stamp if rng.random() < 0.85 else stamp + int(rng.choice((1, -1, 5_000)))
    mx = float(rng.choice((0.5, math.nan))) if rng.random() < 0.1 else float(rng.normal())
    marker = _frame(
        tx._mav, "PENDULUM_MARKER", HOT[IDS["PENDULUM_MARKER"]].pack(mstamp, mx, 0.2, 1.1, quality)
    )
    how = rng.random()
    if how < 0.6:
        frames = [pose, marker]
    elif how < 0.68:
        frames = [marker, pose]
    elif how < 0.74:
        frames = [pose]
    elif how < 0.8:
        frames = [pose, marker, marker]
    elif how < 0.86:
        frames = [pose, _damage(rng, marker)]
    elif how < 0.92:
        frames = [_damage(rng, pose), marker]
    else:
        frames = [pose, tx.pack_heartbeat(2, 12, 0, 0, 4), marker]
    return b"".join(frames)


@pytest.mark.parametrize("signing", [False, True])
def test_feed_capture_gives_the_same_capture_or_messages_and_counters_as_python(signing):
    """feed_capture in C and in Python: one capture as plain values, anything else as
    feed's messages, bad frames (CRC, lengths, NaN, signatures) refused and counted
    as feed does; and both as feed itself, whose list the capture stands for."""
    rng = np.random.default_rng(23 + signing)
    c, p = pair("mocap_rx", signing)
    ref, _ = pair("mocap_rx", signing)  # feed itself, for the messages
    k_end, _ = pair("mocap_rx", signing)  # through feed_capture_kernel
    kernel = k_end.feed_capture_kernel()
    assert kernel is not None
    sg = SigningConfig(KEY, 9, 10**9) if signing else None
    txs = [
        LinkEnd.mocap(system_id=100, component_id=0, peer_system=255, signing=sg),
        LinkEnd.mocap(system_id=101, component_id=0, peer_system=255, signing=sg),
    ]
    if signing:
        txs.append(
            LinkEnd.mocap(
                system_id=100, component_id=0, peer_system=255,
                signing=SigningConfig(bytes(32), 9, 10**9),
            )
        )  # fmt: skip
    captures = 0
    sent: list[bytes] = []
    for k in range(1500):
        tx = txs[0] if rng.random() < 0.85 else txs[int(rng.integers(1, len(txs)))]
        data = _capture_datagram(rng, tx, k)
        if rng.random() < 0.03 and sent:
            data = sent[int(rng.integers(0, len(sent)))]  # a replay
        elif rng.random() < 0.02:
            data = data[:-1]  # not whole frames: the parser's path
        sent.append(data)
        t = 1000.0 + 0.005 * k
        got, want, msgs = c.feed_capture(data, t), p.feed_capture(data, t), ref.feed(data, t)
        # the kernel alone, as the ground node binds it (None: feed_capture's Python)
        direct = kernel(k_end, data, t)
        direct = k_end.feed_capture(data, t) if direct is None else direct
        assert same(got, want), (data, got, want)
        assert same(direct, want), (data, direct, want)
        assert same(state(c), state(p)) and same(state(c), state(ref))
        assert same(state(k_end), state(p))
        if type(got) is tuple:
            captures += 1
            pose, mark = msgs
            assert same(got, (pose.time_usec, pose.position_o, pose.quat_o_flu)
                        + (mark.marker_o, mark.quality))  # fmt: skip
        else:
            assert same(got, msgs)
    st = p.stats
    assert captures > 400 and st.corrupted > 50 and st.rejected > 20
    assert "foreign_system" in st.rejected_reasons and "bad_value" in st.rejected_reasons
    if signing:
        assert {"bad_signature", "replay"} <= set(st.rejected_reasons)


def test_feed_capture_kernel_leaves_the_python_path_to_python():
    """The bound kernel does nothing and gives None where feed_capture takes its Python
    path: an end without the C feed, stream framing, a partial frame in the parser."""
    tx = LinkEnd.mocap(system_id=100, component_id=0, peer_system=255)
    rng = np.random.default_rng(5)
    data = _capture_datagram(rng, tx, 0)
    py = LinkEnd.mocap(system_id=255, component_id=0, peer_system=100, compiled=False)
    stream = LinkEnd.mocap(
        system_id=255, component_id=0, peer_system=100, compiled=True, framing="stream"
    )
    partial = LinkEnd.mocap(system_id=255, component_id=0, peer_system=100, compiled=True)
    partial._mav.buf = bytearray(b"\xfd\x10")  # (pymavlink's parser mid-frame)
    for end in (py, stream, partial):
        kernel = end.feed_capture_kernel()
        before = state(end)
        assert kernel(end, data, 1.0) is None
        assert same(state(end), before)
    with pytest.raises(TypeError, match="3 arguments"):
        kernel(end, data)


@pytest.mark.parametrize("signing", [False, True])
def test_pack_command_gives_the_same_bytes_counters_and_errors(signing):
    """LinkEnd.pack_command in one C call (_cwire.pack_command) against the Python
    path: rates and thrusts in range, thrusts clipped at 0 and 1 (counted), non-finite
    values, ints and numpy floats, time stamps out of range, a signing end."""
    c, p = pair("ground", signing)
    rng = np.random.default_rng(11)
    special = (math.nan, math.inf, -math.inf, -0.0, 3.5e38, 1e-46, 0.0, 20.0, 20.000001)
    taken = 0
    for k in range(2000):
        tb = int(rng.integers(0, 2**32))
        if k % 37 == 0:
            tb = int(rng.choice((-1, 2**32, 0, 2**32 - 1)))
        w = [float(x) for x in rng.normal(size=3)]
        a = float(rng.uniform(-5.0, 30.0))
        if k % 5 == 0:
            w[int(rng.integers(3))] = float(rng.choice(special))
        if k % 7 == 0:
            a = float(rng.choice(special))
        omega = tuple(w)
        if k % 11 == 0:
            omega = list(w)
        elif k % 13 == 0:
            omega = tuple(np.float64(v) for v in w)
        elif k % 17 == 0:
            a = int(rng.integers(0, 25))
        direct = codec._cwire.pack_command(c._mav, tb, omega, a, c._inv_full, 1, 1)
        if direct is not None:  # (a frame sent outside the end: keep both in step)
            p._mav.seq = c._mav.seq
        taken += direct is not None
        got, want = _call(c, "pack_command", tb, omega, a), _call(p, "pack_command", tb, omega, a)
        assert same(got, want), (tb, omega, a, got, want)
        assert same(state(c), state(p))
    assert (taken > 600) != signing
    assert p.stats.thrust_clipped > 100 and p.stats.sent > 1500
    with pytest.raises(TypeError, match="7 arguments"):
        codec._cwire.pack_command(c._mav, 1)


# --- messages an end has no handler for --------------------------------------------------


@pytest.mark.parametrize("kind", ["ground", "vehicle", "mocap_rx"])
@pytest.mark.parametrize("signing", [False, True])
def test_unheard_messages_count_as_pymavlink_decode_counts_them(kind, signing, monkeypatch):
    """Frames of every dialect message (random payloads, trailing zeros cut, some
    damaged, some of ids the dialect lacks): the C end and the Python end, which skip
    pymavlink's decode for a message they have no handler for, deliver and count what
    an end that decodes every frame with pymavlink does."""
    rng = np.random.default_rng(1000 + 2 * ["ground", "vehicle", "mocap_rx"].index(kind) + signing)
    c, p = pair(kind, signing)
    ref, _ = pair(kind, signing)
    ref.compiled, ref._cfeed, ref._unheard = False, None, {}  # pymavlink for all
    assert bool(c._unheard) is bool(p._unheard) is (not signing)
    decoded = []
    real = LinkEnd._feed_pymavlink

    def spy(self, data, t, out):
        if self is not ref:
            decoded.append((data[7] | data[8] << 8 | data[9] << 16, data[2]))
        return real(self, data, t, out)

    monkeypatch.setattr(LinkEnd, "_feed_pymavlink", spy)
    sender = _senders(kind, signing)[0]
    ids = sorted(mod.mavlink_map)
    for k in range(3000):
        frames = []
        for _ in range(int(rng.choice((1, 1, 2)))):
            mid = int(rng.choice(ids)) if rng.random() < 0.95 else int(rng.integers(60000, 2**24))
            cls = mod.mavlink_map.get(mid)
            size = cls.unpacker.size if cls is not None else int(rng.integers(1, 60))
            payload = bytes(rng.integers(0, 256, size=size, dtype=np.uint8))
            if rng.random() < 0.3:  # zeros at the end, cut by the framing
                payload = payload[: int(rng.integers(1, size + 1))] + bytes(size)
            extra = bytes((cls.crc_extra,)) if cls is not None else b"\x00"
            frames.append(_wire.pack_frame(sender._mav, mid, extra, payload))
        if rng.random() < 0.15:
            i = int(rng.integers(0, len(frames)))
            frames[i] = _damage(rng, frames[i])
        data = b"".join(frames)
        t = 50.0 + 0.01 * k
        want = ref.feed(data, t)
        assert same(check_feed(c, p, data, t), want), data
        assert same(state(p), state(ref)), data
    st = ref.stats
    assert st.ignored_reasons.get("unexpected", 0) > 1500 and st.corrupted > 100
    # pymavlink decoded only what they handle, unknown ids and frames flagged as signed
    skipped = [m for m, flags in decoded if m in c._unheard and not flags & 1]
    assert decoded and not skipped
