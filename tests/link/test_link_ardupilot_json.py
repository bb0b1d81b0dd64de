"""ArduPilot's JSON SITL protocol (flypend.link.ardupilot_json), as its readme and
SIM_JSON.cpp give it: servo packet layouts, frame_count rules, the JSON reply."""

from __future__ import annotations

import json
import math
import struct

import pytest

from flypend.link import ardupilot_json as aj
from flypend.link.frames import euler_zyx_to_quat


def _servo(magic: int, rate: int, count: int, n: int) -> bytes:
    # written out from the readme: uint16 magic, uint16 frame_rate, uint32 frame_count,
    # uint16 pwm[n], little-endian, no padding
    pwm = [1000 + 10 * i for i in range(n)]
    return (
        magic.to_bytes(2, "little")
        + rate.to_bytes(2, "little")
        + count.to_bytes(4, "little")
        + b"".join(p.to_bytes(2, "little") for p in pwm)
    )


def test_servo_layouts_are_the_documented_sizes_and_magics():
    assert aj.MAGIC_16 == 18458 and aj.MAGIC_32 == 29569
    assert aj.SERVO_16.size == 40 and aj.SERVO_32.size == 72
    for magic, n in ((18458, 16), (29569, 32)):
        raw = _servo(magic, 1200, 7, n)
        assert aj.pack_servo(1200, 7, [1000 + 10 * i for i in range(n)]) == raw
        f = aj.ServoReceiver().feed(raw)
        assert f is not None and f.kind is aj.FrameKind.FIRST
        assert (f.frame_rate, f.frame_count, len(f.pwm)) == (1200, 7, n)
        assert f.pwm[:3] == (1000, 1010, 1020) and f.dt == pytest.approx(1 / 1200)


def test_frame_count_new_duplicate_lost_reset_and_wrap():
    rx = aj.ServoReceiver()
    pwm = [1500] * 16
    kinds = []
    for count in (5, 6, 6, 9, 10, 0, 1):
        f = rx.feed(aj.pack_servo(400, count, pwm))
        kinds.append((f.kind, f.lost))
    K = aj.FrameKind
    assert kinds == [
        (K.FIRST, 0),
        (K.NEW, 0),
        (K.DUPLICATE, 0),
        (K.NEW, 2),
        (K.NEW, 0),
        (K.RESET, 0),
        (K.NEW, 0),
    ]
    assert rx.counts["lost"] == 2 and rx.counts["reset"] == 1 and rx.counts["duplicate"] == 1
    wrap = aj.ServoReceiver()
    wrap.feed(aj.pack_servo(400, 2**32 - 1, pwm))
    assert wrap.feed(aj.pack_servo(400, 0, pwm)).kind is K.NEW


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "length"),
        (b"\x1a", "length"),
        (_servo(18458, 1200, 1, 16)[:-1], "length"),
        (_servo(18458, 1200, 1, 16) + b"\0", "length"),
        (_servo(18458, 1200, 1, 32), "length"),  # 16-channel magic, 32 channels
        (_servo(29569, 1200, 1, 16), "length"),
        (_servo(12345, 1200, 1, 16), "magic"),
        (_servo(18458, 0, 1, 16), "frame_rate"),
        (b'\n{"timestamp":1}\n', "magic"),
    ],
)
def test_malformed_servo_packets_are_refused_with_a_reason(data, reason):
    rx = aj.ServoReceiver()
    assert rx.feed(data) is None
    assert rx.refused == {reason: 1} and rx.counts["refused"] == 1
    assert rx.last_count is None  # a refused packet moves no frame counter


def test_pack_servo_rejects_other_channel_counts():
    with pytest.raises(ValueError, match="16 or 32"):
        aj.pack_servo(400, 0, [1000] * 8)


def test_pwm_to_unit():
    assert [aj.pwm_to_unit(p) for p in (900, 1000, 1500, 2000, 2100)] == [0, 0, 0.5, 1, 1]


def test_json_reply_framing_keys_and_ned_frd_values():
    q = euler_zyx_to_quat(0.1, -0.2, 0.3)  # body FLU -> ENU
    raw = aj.pack_state(
        12.5, (0.1, 0.2, 0.3), (0.5, -0.25, 9.8), (1.0, 2.0, 3.0), (0.1, 0.2, -0.3), q
    )
    # ArduPilot reads the text between two newlines, with "key":value and no spaces
    assert raw.startswith(b"\n{") and raw.endswith(b"}\n") and raw.count(b"\n") == 2
    assert b" " not in raw
    d = json.loads(raw)
    assert d["timestamp"] == 12.5
    assert d["imu"]["gyro"] == [0.1, -0.2, -0.3]
    assert d["imu"]["accel_body"] == [0.5, 0.25, -9.8]  # at rest FRD z is -g
    assert d["position"] == [2.0, 1.0, -3.0]
    assert d["velocity"] == [0.2, 0.1, 0.3]
    # level, nose east in ENU -> yaw +90 deg in NED
    d0 = json.loads(aj.pack_state(0.0, (0, 0, 0), (0, 0, 9.8), (0, 0, 0), (0, 0, 0), (1, 0, 0, 0)))
    s = math.sqrt(0.5)
    assert d0["quaternion"] == pytest.approx([s, 0, 0, s])
    assert sum(c * c for c in d["quaternion"]) == pytest.approx(1.0)
    # the keys ArduPilot's SIM_JSON requires
    assert {"timestamp", "imu", "position", "velocity", "quaternion"} <= d.keys()
    assert {"gyro", "accel_body"} == d["imu"].keys()


def test_json_reply_refuses_non_finite_values():
    with pytest.raises(ValueError, match="position"):
        aj.pack_state(0.0, (0, 0, 0), (0, 0, 0), (math.nan, 0, 0), (0, 0, 0), (1, 0, 0, 0))


def test_the_fast_reply_is_the_json_encoders_byte_for_byte():
    """pack_state formats into a template; pack_state_json builds the dict and calls
    json.dumps: the same bytes for any finite values (signed zeros, subnormals, huge,
    ints and numpy floats included)."""
    import numpy as np

    rng = np.random.default_rng(7)
    special = [0.0, -0.0, 5e-324, -1e-310, 1e300, -1e300, 1, -3, np.float64(0.1)]
    for _ in range(3000):
        vals = rng.standard_normal(17) * 10.0 ** rng.integers(-12, 12, 17)
        vals = [special[i % len(special)] if rng.random() < 0.2 else float(v) for i, v in
                enumerate(vals)]  # fmt: skip
        args = (vals[0], vals[1:4], vals[4:7], vals[7:10], vals[10:13], vals[13:17])
        assert aj.pack_state(*args) == aj.pack_state_json(*args)
    big = (1e308, 1e308, 1e308)  # finite, though their sum is not
    args = (1.0, big, big, big, big, (1.0, 0.0, 0.0, 0.0))
    assert aj.pack_state(*args) == aj.pack_state_json(*args)
    json.loads(aj.pack_state(*args))


@pytest.mark.parametrize(
    "field", ["timestamp", "gyro", "accel_body", "position", "velocity", "quaternion"]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_every_field_that_is_not_finite_is_named(field, bad):
    args = [0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (1, 0, 0, 0)]
    i = ["timestamp", "gyro", "accel_body", "position", "velocity", "quaternion"].index(field)
    if i == 0:
        args[0] = bad
    else:
        v = list(args[i])
        v[-1] = bad
        args[i] = tuple(v)
    with pytest.raises(ValueError, match=field):
        aj.pack_state(*args)


def test_servo_struct_is_packed_little_endian():
    raw = aj.pack_servo(1200, 0x01020304, [0x0A0B] * 16)
    assert raw[:8] == struct.pack("<HHI", 18458, 1200, 0x01020304)
    assert raw[8:10] == b"\x0b\x0a"


def test_frame_rates_outside_ardupilots_are_refused():
    """50 Hz (ArduPilot's slowest loop) to 10 kHz; a 1 Hz packet would be a 1 s step."""
    assert (aj.MIN_FRAME_RATE_HZ, aj.MAX_FRAME_RATE_HZ) == (50, 10_000)
    check = aj.ServoCheck()
    assert not check.authenticates
    for rate, ok in ((1, False), (49, False), (50, True), (1200, True), (10_000, True),
                     (10_001, False), (65535, False)):  # fmt: skip
        raw = aj.pack_servo(rate, 1, [1500] * 16)
        assert check.check(raw).ok is ok, rate
        assert (aj.ServoReceiver().feed(raw) is not None) is ok
    assert check.check(b"\x00" * 40).reason == "magic"
    assert check.check(aj.pack_servo(1200, 1, [1500] * 16)[:-1]).reason == "length"


def test_forget_makes_the_next_packet_first_whatever_its_count():
    rx = aj.ServoReceiver()
    pwm = [1500] * 16
    rx.feed(aj.pack_servo(400, 100, pwm))
    rx.forget()
    assert rx.feed(aj.pack_servo(400, 3, pwm)).kind is aj.FrameKind.FIRST  # not a reset
    assert rx.counts["reset"] == 0 and rx.counts["first"] == 2


def test_the_flat_reply_is_pack_states_byte_for_byte():
    """pack_state_at reads the five vectors from one list of Python floats (a physics
    step's plant outputs) at any places: the same bytes as pack_state of the tuples, for
    signed zeros, subnormals and huge values too, and a sum past 1e308."""
    import numpy as np

    rng = np.random.default_rng(11)
    special = [0.0, -0.0, 5e-324, -1e-310, 1e300, -1e300, 1e308]
    for _ in range(3000):
        v = rng.standard_normal(30) * 10.0 ** rng.integers(-12, 12, 30)
        v = [special[i % len(special)] if rng.random() < 0.2 else float(x) for i, x in
             enumerate(v)]  # fmt: skip
        g, a, p, u, q = (int(k) for k in rng.permutation(26)[:5])
        t = v[29]
        ref = aj.pack_state(t, v[g : g + 3], v[a : a + 3], v[p : p + 3], v[u : u + 3], v[q : q + 4])
        assert aj.pack_state_at(t, v, g, a, p, u, q) == ref


@pytest.mark.parametrize("place", range(17))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_the_flat_reply_names_a_value_that_is_not_finite(place, bad):
    v = [0.0] * 3 + [9.8] + [1.0, 2.0, 3.0] * 3 + [1.0, 0.0, 0.0, 0.0]  # gyro, acc, p, v, q
    t = 1.0
    names = ["timestamp"] + ["gyro"] * 3 + ["accel_body"] * 3 + ["position"] * 3
    names += ["velocity"] * 3 + ["quaternion"] * 4
    if place == 0:
        t = bad
    else:
        v[place - 1] = bad
    with pytest.raises(ValueError, match=names[place]):
        aj.pack_state_at(t, v, 0, 3, 6, 9, 12)


def test_classify_is_feed_without_the_frame_object():
    """classify gives feed's kind, fields and lost frames with the same counters; with
    checked=True (bytes that passed ServoCheck) the same again."""
    pwm = [1000 + i for i in range(16)]
    counts = [0, 0, 1, 1, 5, 3, 2**32 - 1, 0, 0, 7]
    rxs = [aj.ServoReceiver() for _ in range(3)]
    for c in counts:
        raw = aj.pack_servo(800, c, pwm)
        f = rxs[0].feed(raw)
        for rx, checked in ((rxs[1], False), (rxs[2], True)):
            kind, fields, lost = rx.classify(raw, checked=checked)
            assert (kind, fields[1], fields[2], fields[3:], lost) == (
                f.kind, f.frame_rate, f.frame_count, f.pwm, f.lost
            )  # fmt: skip
    assert rxs[0].stats() == rxs[1].stats() == rxs[2].stats()
    assert rxs[1].classify(b"\x00" * 40) is None
    assert rxs[1].refused == {"magic": 1}


_C = getattr(aj._cwire, "pack_json_state", None)


@pytest.mark.skipif(_C is None, reason="the link's C kernel is not built")
def test_the_c_reply_is_the_python_twins_byte_for_byte():
    """_cwire.pack_json_state against pack_state_at: the same bytes for finite floats
    (signed zeros, subnormals, huge, a sum past 1e308), and None, the twin's case, for a
    value that is not finite, not a float, or a place outside the list."""
    import numpy as np

    rng = np.random.default_rng(13)
    special = [0.0, -0.0, 5e-324, -1e-310, 1e300, -1e300, 1e308, 1e16, 1e-5, 0.1]
    for _ in range(5000):
        v = rng.standard_normal(34) * 10.0 ** rng.integers(-15, 17, 34)
        v = [special[i % len(special)] if rng.random() < 0.2 else float(x) for i, x in
             enumerate(v)]  # fmt: skip
        g, a, p, u, q = (int(k) for k in rng.permutation(30)[:5])
        t = v[33]
        assert _C(t, v, g, a, p, u, q) == aj.pack_state_at(t, v, g, a, p, u, q)
    v = [0.5] * 16
    assert _C(1.0, v, 0, 3, 6, 9, 12) == aj.pack_state_at(1.0, v, 0, 3, 6, 9, 12)
    for bad in (math.nan, math.inf, -math.inf, 1, np.float64(0.5), True):
        for k in range(17):
            w = list(v)
            t = 1.0
            if k == 0:
                t = bad
            else:
                w[k - 1] = bad
            assert _C(t, w, 0, 3, 6, 9, 12) is None
    for places in ((0, 3, 6, 9, 13), (-1, 3, 6, 9, 12), (0, 3, 6, 9, 2**70), (0.0, 3, 6, 9, 12)):
        assert _C(1.0, v, *places) is None
    assert _C(1.0, tuple(v), 0, 3, 6, 9, 12) is None  # a list only
    with pytest.raises(TypeError):
        _C(1.0, v, 0, 3, 6, 9)


def test_the_checks_fast_path_is_refusals():
    """ServoCheck.check's valid-packet shortcut against _refusal: the same reason for
    packets of both layouts at rates in and out of range, cut or padded, other magics
    and random bytes."""
    import random

    rng = random.Random(5)
    rates = (1, 49, 50, 800, 1200, 10_000, 10_001, 65535)
    datas = [b"", b"\x1a", b"\x1aH", b"\x1aH\x00", b"\x81s\x00\x00"]
    for _ in range(3000):
        pwm = [rng.getrandbits(16) for _ in range(rng.choice((16, 32)))]
        raw = aj.pack_servo(rng.choice(rates), rng.getrandbits(32), pwm)
        datas += [raw, raw[:-1], raw + b"\x00", raw[: rng.randint(0, len(raw))]]
        datas.append(rng.randbytes(rng.choice((4, 39, 40, 41, 72))))
        datas.append(rng.choice((b"\x1aH", b"\x81s")) + rng.randbytes(rng.choice((38, 70))))
    check = aj.ServoCheck()
    assert sum(check.check(d).ok for d in datas) > 1000
    for d in datas:
        assert check.check(d).reason == aj._refusal(d), d


@pytest.mark.skipif(_C is None, reason="the link's C kernel is not built")
def test_the_c_floats_are_reprs():
    """_cwire.json_repr, each value of the C reply, against repr: random significands at
    every binary exponent in and around its exact range (1e-5 .. 2**54), powers of two
    (the uneven rounding interval) and ten, short decimals and their neighbours,
    integers around 2**53, random bit patterns (the dtoa fallback), signed zeros. (A
    run of 35 million is in the change's note; this is a sample.)"""
    import numpy as np

    jr = aj._cwire.json_repr
    rng = np.random.default_rng(31)
    mant = rng.integers(0, 1 << 52, 100_000, dtype=np.uint64)
    ex = rng.integers(1023 - 20, 1023 + 57, 100_000, dtype=np.uint64)
    xs = (mant | (ex << np.uint64(52))).view(np.float64).tolist()
    xs += rng.integers(0, 1 << 63, 20_000, dtype=np.uint64).view(np.float64).tolist()
    for scale in (1e-4, 1e-2, 1.0, 1e3):
        xs += rng.uniform(-scale, scale, 5_000).tolist()
    d = rng.integers(1, 10 ** rng.integers(1, 16, 20_000), dtype=np.int64)
    dec = (d * np.power(10.0, rng.integers(-8, 12, 20_000).astype(float))).tolist()
    xs += dec + np.nextafter(dec, np.inf).tolist() + np.nextafter(dec, -np.inf).tolist()
    for k in range(-1074, 1024):
        x = math.ldexp(1.0, k)
        xs += [x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf)]
    xs += [float(f"1e{k}") for k in range(-323, 309)]
    xs += [2.0**53 + k for k in range(-200, 200)] + [0.0, 1e16, 1e-4, 1e-5, 9.81]
    xs = [x for x in xs if math.isfinite(x)]
    xs += [-x for x in xs]
    wrong = [x for x in xs if jr(x) != repr(x)]
    assert not wrong, [(repr(x), jr(x)) for x in wrong[:5]]
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            jr(bad)


_SERVO_C = getattr(aj._cwire, "servo_motors", None)


def _rx_state(rx: aj.ServoReceiver) -> tuple:
    return list(rx.counts.items()), rx.last_count, dict(rx.refused)


@pytest.mark.skipif(_SERVO_C is None, reason="flypend.link._cwire not built")
def test_servo_motors_in_c_is_its_python_twin():
    """_cwire.servo_motors is ServoReceiver.motors: kind, frame rate, count, motors and
    the counters (their insertion order too) on valid, new, duplicate, lost, reset and
    wrapping packets of both layouts, any PWM values and motor places."""
    import random

    rnd = random.Random(5)
    for n in (16, 32):
        rc, rp = aj.ServoReceiver(), aj.ServoReceiver()
        count = 7
        for i in range(3000):
            step = rnd.choice((0, 1, 1, 1, 2, 9, -1, -5, 2**31, 2**31 + 1, 2**32 - 1))
            count = (count + step) % 2**32 if i else count
            pwm = [rnd.choice((rnd.randrange(0, 65536), rnd.randrange(900, 2100), 1000, 2000))
                   for _ in range(n)]  # fmt: skip
            raw = aj.pack_servo(rnd.randrange(50, 10_001), count, pwm)
            at = tuple(3 + rnd.randrange(n) for _ in range(4))
            if rnd.random() < 0.01:
                rc.forget()
                rp.forget()
            got = _SERVO_C(rc, raw, at, aj.SERVO_KINDS)
            assert got == rp.motors(raw, at)
            assert all(type(u) is float for u in got[3])
            assert _rx_state(rc) == _rx_state(rp)
    rx = aj.ServoReceiver()
    for count, kind in ((5, "FIRST"), (5, "DUPLICATE"), (6, "NEW"), (2, "RESET"), (9, "NEW")):
        raw = aj.pack_servo(800, count, [1000, 1500, 2000, 2500] + [900] * 12)
        got = _SERVO_C(rx, raw, (3, 4, 5, 6), aj.SERVO_KINDS)
        assert got == (aj.FrameKind[kind], 800, count, (0.0, 0.5, 1.0, 1.0))
    assert rx.counts["lost"] == 6 and rx.counts["received"] == 5


@pytest.mark.skipif(_SERVO_C is None, reason="flypend.link._cwire not built")
def test_servo_motors_in_c_leaves_the_rest_to_python_untouched():
    """None, with the receiver untouched, for short, wrong-magic and wrong-length
    packets (which the gate's ServoCheck refuses before), places outside the channels,
    and state it does not read exactly; the Python twin answers or raises there."""
    good = aj.pack_servo(800, 3, [1500] * 16)
    bad = [
        b"",
        good[:1],
        good[:8],
        good[:-1],
        good + b"\x00",
        b"\x00\x00" + good[2:],
        aj.MAGIC_32.to_bytes(2, "little") + good[2:],  # a 32-channel magic on 40 bytes
        aj.MAGIC_16.to_bytes(2, "little") + aj.pack_servo(800, 3, [1500] * 32)[2:],
        bytearray(good),
    ]
    for raw in bad:
        rx = aj.ServoReceiver()
        rx.motors(good, (3, 4, 5, 6))
        before = _rx_state(rx)
        assert _SERVO_C(rx, raw, (3, 4, 5, 6), aj.SERVO_KINDS) is None
        assert _rx_state(rx) == before
        if type(raw) is bytes:
            with pytest.raises((KeyError, struct.error)):
                rx.motors(raw, (3, 4, 5, 6))
    places = [(2, 4, 5, 6), (3, 4, 5, 19), (3, 4, 5, -1), (3, 4, 5), (3, 4, 5, 2**70)]
    for at in (*places, [3, 4, 5, 6], (3, 4, 5, 6.0)):
        rx = aj.ServoReceiver()
        assert _SERVO_C(rx, good, at, aj.SERVO_KINDS) is None
        assert _rx_state(rx) == ([], None, {})
    for last in (-1, 2**32, 2**80, 3.0, True):
        rx = aj.ServoReceiver(last_count=last)
        assert _SERVO_C(rx, good, (3, 4, 5, 6), aj.SERVO_KINDS) is None
        assert rx.last_count is last and not rx.counts
    rx = aj.ServoReceiver()
    rx.counts["received"] = 1.5
    assert _SERVO_C(rx, good, (3, 4, 5, 6), aj.SERVO_KINDS) is None
    assert rx.counts == {"received": 1.5} and rx.last_count is None
    assert _SERVO_C(aj.ServoReceiver(), good, (3, 4, 5, 6), aj.SERVO_KINDS[:3]) is None
    with pytest.raises(TypeError):
        _SERVO_C(aj.ServoReceiver(), good, (3, 4, 5, 6))


@pytest.mark.skipif(_SERVO_C is None, reason="flypend.link._cwire not built")
def test_servo_ok_in_c_is_servo_checks_pass():
    """_cwire.servo_ok(data) is True exactly where ServoCheck's Python verdict passes:
    valid packets of both layouts at every frame-rate boundary, short, wrong-magic,
    wrong-length and random datagrams."""
    import random

    ok_c = aj._cwire.servo_ok
    rnd = random.Random(9)
    samples: list = [b"", b"\x1a", b"\x1aH", b"\x1aH\x20\x03", bytearray(40), None, 40]
    for n in (16, 32):
        for rate in (0, 1, 49, 50, 51, 800, 9999, 10_000, 10_001, 65535):
            raw = aj.pack_servo(rate, rnd.randrange(2**32), [rnd.randrange(65536)] * n)
            samples += [raw, raw[:-1], raw + b"\x00", raw[:4], b"\x00\x00" + raw[2:]]
            samples.append(bytes([raw[0] ^ 0x80]) + raw[1:])
    samples += [rnd.randbytes(rnd.choice((40, 72, rnd.randrange(80)))) for _ in range(2000)]
    samples += [aj.MAGIC_16.to_bytes(2, "little") + rnd.randbytes(38) for _ in range(500)]
    python = aj.ServoCheck()
    for raw in samples:
        if type(raw) is not bytes:
            assert ok_c(raw) is False
            continue
        saved, aj._SERVO_OK_C = aj._SERVO_OK_C, None
        try:
            want = python.check(raw)
        finally:
            aj._SERVO_OK_C = saved
        assert ok_c(raw) is want.ok, raw
        assert python.check(raw) == want
