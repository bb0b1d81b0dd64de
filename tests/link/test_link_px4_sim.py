"""PX4's simulator MAVLink API (flypend.link.px4_sim): HIL_SENSOR, HIL_GPS and
HIL_STATE_QUATERNION packed as common.xml defines them, PX4's stream parsed."""

from __future__ import annotations

import math
import struct

import pytest

from flypend.link import px4_sim as ps


def _payload(frame: bytes) -> tuple[int, bytes]:
    """(message id, payload) of one MAVLink 2 frame (header 10 bytes, CRC 2)."""
    assert frame[0] == 0xFD
    n = frame[1]
    msgid = int.from_bytes(frame[7:10], "little")
    return msgid, frame[10 : 10 + n] + b"\0" * 255  # MAVLink 2 trims trailing zeros


def test_hil_sensor_layout_units_frames_and_fields_updated():
    end = ps.Px4SimEnd()
    f = end.pack_hil_sensor(
        123_456, (0.5, 0.25, 9.8), (0.1, 0.2, 0.3), (0.21, 0.01, -0.43), (954.6, 488.0, 12.0)
    )
    msgid, p = _payload(f)
    assert msgid == 107
    # common.xml order on the wire: uint64 time_usec, 13 floats, uint32 fields_updated, uint8 id
    v = struct.unpack_from("<Q13fIB", p)
    assert v[0] == 123_456
    assert v[1:4] == pytest.approx((0.5, -0.25, -9.8))  # accel FRD
    assert v[4:7] == pytest.approx((0.1, -0.2, -0.3))  # gyro FRD
    assert v[7:10] == pytest.approx((0.21, -0.01, 0.43))  # mag FRD
    assert v[10:14] == pytest.approx((954.6, 0.0, 488.0, 12.0))
    # bits 0-8 accel, gyro, mag; 9 abs pressure, 11 pressure altitude, 12 temperature
    assert v[14] == 0x1FF | (1 << 9) | (1 << 11) | (1 << 12)
    only_imu = struct.unpack_from(
        "<Q13fI", _payload(end.pack_hil_sensor(1, (0, 0, 9.8), (0, 0, 0)))[1]
    )
    assert only_imu[14] == 0x3F
    reset = _payload(end.pack_hil_sensor(1, (0, 0, 9.8), (0, 0, 0), reset=True))[1]
    assert struct.unpack_from("<Q13fI", reset)[14] == 0x3F | (1 << 31)


def test_hil_gps_layout_and_units():
    end = ps.Px4SimEnd()
    msgid, p = _payload(end.pack_hil_gps(9, 47.5, 8.25, 490.5, (1.0, 2.0, 0.5)))
    assert msgid == 113
    # wire order (sorted by size): uint64, int32 lat lon alt, uint16 eph epv vel,
    # int16 vn ve vd, uint16 cog, uint8 fix_type satellites id, uint16 yaw
    t, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix, sats, gid, yaw = struct.unpack_from(
        "<Q3i3H3hH3BH", p
    )
    assert (t, lat, lon, alt) == (9, 475_000_000, 82_500_000, 490_500)
    assert (vn, ve, vd) == (200, 100, -50)  # NED cm/s
    assert vel == round(math.hypot(1, 2) * 100) and fix == 3 and sats == 10
    assert cog == round(math.degrees(math.atan2(1.0, 2.0)) * 100)
    assert (eph, epv) == (30, 40)


def test_hil_state_quaternion_layout_and_saturation():
    end = ps.Px4SimEnd()
    s = math.sqrt(0.5)
    raw = end.pack_hil_state_quaternion(
        5, (1, 0, 0, 0), (0.1, 0.2, 0.3), 47.0, 8.0, 500.0, (0.0, 400.0, 0.0), (0, 0, 9.80665)
    )
    msgid, p = _payload(raw)
    assert msgid == 115
    v = struct.unpack_from("<Q4f3f3i3h2H3h", p)
    assert v[0] == 5
    assert v[1:5] == pytest.approx((s, 0, 0, s))  # nose east = NED yaw 90 deg
    assert v[5:8] == pytest.approx((0.1, -0.2, -0.3))
    assert v[8:11] == (470_000_000, 80_000_000, 500_000)
    assert v[11:14] == (32767, 0, 0)  # 400 m/s north saturates int16 cm/s
    assert v[16:19] == (0, 0, -1000)  # mG, FRD


def test_feed_parses_actuator_controls_and_interval_requests_across_chunks():
    px4 = ps.Px4SimEnd(system_id=1, component_id=1)
    sim = ps.Px4SimEnd()
    stream = (
        px4.pack_heartbeat()
        + px4.pack_actuator_controls(4000, [0.5, 0.6, 0.7, 0.8], mode=129, flags=1)
        + px4.pack_command_long(511, [115, 5000])
    )
    got = []
    for i in range(0, len(stream), 7):  # TCP may cut frames anywhere
        got += sim.feed(stream[i : i + 7])
    ac, req = got
    assert (ac.time_usec, ac.mode, ac.flags) == (4000, 129, 1)
    assert ac.controls == pytest.approx((0.5, 0.6, 0.7, 0.8) + (0.0,) * 12)  # float32
    assert req == ps.MessageIntervalRequest(115, 5000.0)
    assert sim.stats() == {"frames": 3, "ignored": {"HEARTBEAT": 1}, "refused": {}}


def test_feed_refuses_corrupt_and_non_finite_never_raises():
    px4 = ps.Px4SimEnd(1, 1)
    sim = ps.Px4SimEnd()
    good = px4.pack_actuator_controls(1, [0.5] * 4)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert sim.feed(bytes(bad_crc)) == []
    assert sim.feed(b"\x00garbage") == []
    assert sim.feed(px4.pack_actuator_controls(2, [math.nan, 0.5])) == []
    assert sim.feed(good)[0].time_usec == 1  # still in step after the garbage
    r = sim.stats()["refused"]
    assert r.get("bad_value") == 1 and r.get("corrupted", 0) >= 1


def test_message_interval_requests_must_be_ids_and_microseconds():
    end = ps.Px4SimEnd()
    me = ps.Px4SimEnd(1, 1)
    good = [(115, 5000), (115, 0), (115, -1), (115, ps.MAX_INTERVAL_US), (0, 1)]
    bad = [
        (115, math.inf), (115, -math.inf), (115, math.nan), (115, 1e30),
        (115, ps.MAX_INTERVAL_US * 2), (115, -2), (math.nan, 5000), (115.5, 5000),
        (-1, 5000), (2**24, 5000),
    ]  # fmt: skip
    got = end.feed(b"".join(me.pack_command_long(511, list(r)) for r in good + bad))
    assert [(m.message_id, m.interval_us) for m in got] == [(a, pytest.approx(b)) for a, b in good]
    assert end.refused == {"bad_interval": len(bad)}


def test_simulator_hello_is_a_valid_frame_of_px4s_protocol():
    from flypend.link import dialect

    mod = dialect.mavlink()
    px4 = ps.Px4SimEnd(1, 1)
    heartbeat = mod.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(px4.mav)  # PX4's first
    for hello in (
        heartbeat,
        px4.pack_actuator_controls(4000, [0.0] * 4),
        px4.pack_command_long(511, [115, 5000]),
    ):
        check = ps.SimulatorHello()
        assert not check(hello[:7]) and check(hello[7:])  # split anywhere
    not_px4 = [
        b"",
        b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
        ps.Px4SimEnd().pack_heartbeat(),  # the simulator's own: autopilot invalid (8)
        px4.pack_command_long(400, [1]),  # another command
        heartbeat[:-1] + bytes([heartbeat[-1] ^ 1]),  # bad CRC
    ]
    for data in not_px4:
        assert not ps.SimulatorHello()(data), data


@pytest.mark.parametrize("c_frame", [True, False], ids=["c", "python"])
def test_hil_sensor_and_state_frames_are_pymavlinks_byte_for_byte(c_frame, monkeypatch):
    """The per-step frames are packed from the generated payload structs, the frame
    conversions and saturations written out: the same bytes as pymavlink's message
    objects of the converted fields (non-finite and out-of-range values too), each frame
    with the next sequence number; framed in C (``_cwire.frame``) or by
    ``_wire.pack_frame``."""
    import numpy as np

    from flypend.link.frames import enu_to_ned, flu_to_frd, quat_o_flu_to_ned_frd, rates_flu_to_frd

    if c_frame and ps._CFRAME is None:
        pytest.skip("the C kernel is not built or FLYPEND_NO_C_KERNELS is set")
    if not c_frame:
        monkeypatch.setattr(ps, "_CFRAME", None)
    mod = ps._mod
    rng = np.random.default_rng(5)
    odd = [math.inf, -math.inf, math.nan, -0.0, 1e30, -1e30]
    for k in range(400):
        end, ref = ps.Px4SimEnd(), ps.Px4SimEnd()
        v = [float(x) for x in rng.standard_normal(20) * 10.0 ** rng.integers(-3, 6, 20)]
        if k % 7 == 6:  # the state's saturated fields: not finite, out of range, at the edges
            for i, scale in ((0, 100), (1, 100), (2, 100), (15, 1e9), (16, 1e9), (17, 1e7)):
                edges = [e / scale for e in (32767.4, 32767.5, 32767.6, -32768.5, -32768.6)]
                edges += [e / scale for e in (2147483647.4, 2147483647.6, -2147483648.6)]
                pick = odd + edges
                v[i] = pick[int(rng.integers(0, len(pick)))]
            for i in (3, 4, 5):  # the acceleration [mG]
                v[i] = float(rng.choice([32767.4, 32767.6, -32768.6, 1e30, math.nan])) / 101.97
        t = int(rng.integers(0, 2**40))
        mag = tuple(v[6:9]) if k % 3 else None
        baro = (v[9], v[10], v[11]) if k % 2 else None
        got = end.pack_hil_sensor(t, v[0:3], v[3:6], mag, baro, k % 5 == 0)
        a, w = flu_to_frd(v[0:3]), rates_flu_to_frd(v[3:6])
        m = flu_to_frd(mag) if mag else (0.0, 0.0, 0.0)
        p, alt, temp = baro or (0.0, 0.0, 0.0)
        fields = ps.HIL_SENSOR_ACCEL | ps.HIL_SENSOR_GYRO
        fields |= (ps.HIL_SENSOR_MAG if mag else 0) | (ps.HIL_SENSOR_BARO if baro else 0)
        fields |= ps.HIL_SENSOR_RESET if k % 5 == 0 else 0
        msg = mod.MAVLink_hil_sensor_message(t, *a, *w, *m, p, 0.0, alt, temp, fields, 0)
        assert got == msg.pack(ref.mav)
        ref.mav.seq = 1
        q = tuple(rng.standard_normal(4))
        args = (t, q, v[12:15], v[15] * 100, v[16] * 100, v[17] * 1e4, v[0:3], v[3:6])
        got = end.pack_hil_state_quaternion(*args)
        qn, wn = quat_o_flu_to_ned_frd(q), rates_flu_to_frd(v[12:15])
        vel, acc = enu_to_ned(v[0:3]), flu_to_frd(v[3:6])
        mg = 1000.0 / 9.80665
        msg = mod.MAVLink_hil_state_quaternion_message(
            t,
            list(qn),
            *wn,
            ps._sat(args[3] * 1e7, -(2**31), 2**31 - 1),
            ps._sat(args[4] * 1e7, -(2**31), 2**31 - 1),
            ps._sat(args[5] * 1e3, -(2**31), 2**31 - 1),
            *(ps._i16(c * 100) for c in vel),
            0,
            0,
            *(ps._i16(c * mg) for c in acc),
        )
        assert got == msg.pack(ref.mav)
        assert end.mav.seq == 2


@pytest.mark.parametrize("c_frame", [True, False], ids=["c", "python"])
def test_hil_gps_frames_are_pymavlinks_byte_for_byte(c_frame, monkeypatch):
    """HIL_GPS packed from its payload struct: the same bytes as pymavlink's message
    object of the same fields (saturated, not finite, no course), with the next
    sequence number; framed in C or by ``_wire.pack_frame``."""
    import numpy as np

    from flypend.link.frames import enu_to_ned

    if c_frame and ps._CFRAME is None:
        pytest.skip("the C kernel is not built or FLYPEND_NO_C_KERNELS is set")
    if not c_frame:
        monkeypatch.setattr(ps, "_CFRAME", None)
    mod = ps._mod
    rng = np.random.default_rng(7)
    odd = [math.inf, -math.inf, math.nan, -0.0, 0.0, 1e30, -1e30, 327.675, -327.685]
    end, ref = ps.Px4SimEnd(), ps.Px4SimEnd()
    for k in range(300):
        v = [float(x) for x in rng.standard_normal(8) * 10.0 ** rng.integers(-3, 4, 8)]
        if k % 4 == 3:
            v[int(rng.integers(0, 8))] = odd[int(rng.integers(0, len(odd)))]
        lat, lon, alt = 47.0 + v[0], 8.0 + v[1], 400.0 + v[2] * 100
        if k % 9 == 8:
            lat, lon, alt = 250.0, -250.0, 3e6  # past int32 [degE7], [mm]
        vel = (v[3], v[4], v[5]) if k % 5 else (0.001, -0.002, v[5])  # no course
        t = int(rng.integers(0, 2**40))
        got = end.pack_hil_gps(t, lat, lon, alt, vel, abs(v[6]), abs(v[7]), k % 20)
        vn, ve, vd = enu_to_ned(vel)
        ground = math.hypot(vn, ve)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0 if ground > 0.01 else None
        msg = mod.MAVLink_hil_gps_message(
            t, 3,
            ps._sat(lat * 1e7, -(2**31), 2**31 - 1), ps._sat(lon * 1e7, -(2**31), 2**31 - 1),
            ps._sat(alt * 1e3, -(2**31), 2**31 - 1),
            ps._u16(abs(v[6]) * 100), ps._u16(abs(v[7]) * 100), ps._u16(ground * 100),
            ps._i16(vn * 100), ps._i16(ve * 100), ps._i16(vd * 100),
            65535 if cog is None else ps._sat(cog * 100, 0, 35999), k % 20, 0, 0,
        )  # fmt: skip
        assert got == msg.pack(ref.mav), k
        ref.mav.seq = (ref.mav.seq + 1) & 0xFF
        assert end.mav.seq == ref.mav.seq


class _PymavlinkOnly(ps.Px4SimEnd):
    """Px4SimEnd with every byte through pymavlink's parser (no fast path)."""

    def _controls_first(self, data, out):
        return data


def test_the_controls_fast_path_reads_what_pymavlink_reads():
    """Random streams of PX4's messages, damaged frames and garbage, cut anywhere:
    the same messages, counts and refusals as pymavlink's parser alone."""
    import numpy as np

    rng = np.random.default_rng(11)
    px4 = ps.Px4SimEnd(1, 1)
    for trial in range(60):
        parts = []
        for _ in range(int(rng.integers(1, 30))):
            kind = rng.integers(0, 10)
            if kind < 5:
                c = [float(x) for x in rng.random(int(rng.integers(0, 17)))]
                if rng.random() < 0.1:
                    c[:1] = [math.nan]
                elif c and rng.random() < 0.15:  # not finite, or float32's largest
                    big = [math.inf, -math.inf, 3.4028234e38, -3.4028234e38]
                    c[int(rng.integers(0, len(c)))] = big[int(rng.integers(0, 4))]
                f = px4.pack_actuator_controls(int(rng.integers(0, 2**50)), c, 129, 1)
            elif kind == 5:
                f = px4.pack_heartbeat()
            elif kind == 6:
                f = px4.pack_command_long(511, [115, float(rng.integers(-1, 9000))])
            elif kind == 7:
                f = bytearray(px4.pack_actuator_controls(7, [0.5] * 4))
                f[int(rng.integers(0, len(f)))] ^= 1 << int(rng.integers(0, 8))
                f = bytes(f)
            elif kind == 8:
                f = rng.bytes(int(rng.integers(1, 40)))
            else:
                f = px4.pack_actuator_controls(3, [0.25] * 4)[: int(rng.integers(1, 20))]
            parts.append(f)
        stream = b"".join(parts)
        fast, ref = ps.Px4SimEnd(), _PymavlinkOnly()
        chunk = int(rng.integers(1, 200)) if trial % 3 else len(stream)
        got_fast, got_ref = [], []
        for i in range(0, len(stream), chunk):
            got_fast += fast.feed(stream[i : i + chunk])
            got_ref += ref.feed(stream[i : i + chunk])
        assert repr(got_fast) == repr(got_ref)  # NaN-safe, types included
        assert fast.stats() == ref.stats()


def test_the_simulator_numbers_its_frames_as_mavlink_send_does():
    """Every frame to PX4 carries the next sequence number, wrapping at 256: PX4 counts
    a gap as lost frames."""
    end = ps.Px4SimEnd()
    frames = []
    for k in range(300):
        frames.append(end.pack_hil_sensor(k, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0)))
        frames.append(end.pack_heartbeat())
    assert [f[4] for f in frames] == [k % 256 for k in range(600)]
