"""What real autopilots send, fed to the project's link ends.

Every frame here is packed by pymavlink (or, for EVENT, which pymavlink 2.4.50 lacks, by
the MAVLink definition) with the values ArduCopter 4.7 and PX4 1.17 send.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega, common
from pymavlink.generator import mavcrc

from flypend.harness.nodes.ground import GroundNode
from flypend.link import events as ev
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import (
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    AttitudeQuaternion,
    Event,
    ExtendedSysState,
    ParamValue,
    StatusText,
    result_name,
)
from flypend.link.status import StatusJoiner

SCALE = ThrustScale(20.0)
PX4_EVENTS = Path(
    os.environ.get("FLYPEND_PX4_EVENTS", "/work/shared/autopilots/px4/share/all_events.json.xz")
)


def _mav(dialect, system=1, component=1):
    m = dialect.MAVLink(None, system, component)
    m.robust_parsing = True
    return m


def _default_message(cls):
    args = []
    for name in cls.fieldnames:
        ftype = cls.fieldtypes[cls.fieldnames.index(name)]
        n = (
            cls.array_lengths[cls.ordered_fieldnames.index(name)]
            if name in cls.ordered_fieldnames
            else 0
        )
        if ftype == "char":
            args.append(b"")
        elif n:
            args.append([0] * n)
        else:
            args.append(0)
    return cls(*args)


def _all_frames():
    """One frame of every message pymavlink's common and ardupilotmega dialects build."""
    frames = {}
    for dialect in (common, ardupilotmega):
        mav = _mav(dialect)
        for name in dir(dialect):
            cls = getattr(dialect, name)
            if not (
                isinstance(cls, type) and name.startswith("MAVLink_") and name.endswith("_message")
            ):
                continue
            if cls is dialect.MAVLink_message or not hasattr(cls, "fieldnames"):
                continue
            try:
                frames[cls.msgname] = bytes(_default_message(cls).pack(mav))
            except Exception as exc:  # a message the dialect itself cannot build
                pytest.fail(f"pymavlink could not build {cls.msgname}: {exc}")
    return frames


def test_every_dialect_message_is_counted_and_never_raises():
    frames = _all_frames()
    assert {"STATUSTEXT", "BATTERY_STATUS", "RAW_IMU", "HIGHRES_IMU", "DISTANCE_SENSOR"} <= set(
        frames
    )
    assert len(frames) > 300
    ground = LinkEnd.ground(thrust_scale=SCALE)
    vehicle = LinkEnd.vehicle(thrust_scale=SCALE, ground_system=1, ground_component=1)
    stream = LinkEnd.ground(thrust_scale=SCALE, framing="stream")
    for end in (ground, vehicle, stream):
        for name, frame in frames.items():
            st = end.stats
            before = st.delivered + st.ignored + st.rejected + st.corrupted
            end.feed(frame, 1.0)
            after = st.delivered + st.ignored + st.rejected + st.corrupted
            assert after == before + 1, (name, end.stats)
        assert end.stats.corrupted == 0
    # STATUSTEXT has a field "id" = 0: it is a text, not a heartbeat; an all-zero
    # ATTITUDE_QUATERNION is no rotation (bad_value); the pre-flight status (SYS_STATUS,
    # BATTERY_STATUS, ESTIMATOR_STATUS, EKF_STATUS_REPORT, GPS_GLOBAL_ORIGIN) is delivered
    assert ground.stats.delivered == 12
    assert ground.stats.rejected_reasons == {"bad_value": 1}


def test_statustext_with_severity_and_chunks_joined():
    mav = _mav(ardupilotmega)
    end = LinkEnd.ground(thrust_scale=SCALE)
    (m,) = end.feed(
        bytes(mav.statustext_encode(2, b"Arm: AHRS: EKF3 still initialising").pack(mav)), 0.0
    )
    assert m == StatusText(2, "Arm: AHRS: EKF3 still initialising", 0, 0, 1, 1)
    text = "PreArm: " + "x" * 60 + " end"
    chunks = [text[i : i + 50] for i in range(0, len(text), 50)]
    out = []
    j = StatusJoiner()
    for k, c in enumerate(chunks):
        (m,) = end.feed(bytes(mav.statustext_encode(4, c.encode(), 7, k).pack(mav)), 0.0)
        out += j.add(m)
    assert out == [(4, text)]


def test_ground_node_shows_texts_ack_names_and_the_reason():
    mav = _mav(ardupilotmega)
    node = GroundNode(_NullController(), LinkEnd.ground(thrust_scale=SCALE), _mocap_end())
    node.receive_radio(0.1, bytes(mav.heartbeat_encode(2, 3, 0, 0, 3, 3).pack(mav)))  # ArduCopter
    node.receive_radio(
        0.5, bytes(mav.statustext_encode(2, b"Arm: AHRS: EKF3 still initialising").pack(mav))
    )
    node.receive_radio(
        1.0, bytes(mav.command_ack_encode(400, MAV_RESULT_FAILED, 0, 0, 255, 190).pack(mav))
    )
    texts = [t for _, t in node.events]
    assert "STATUSTEXT CRITICAL: Arm: AHRS: EKF3 still initialising" in texts
    assert "arm/disarm ack: FAILED (Arm: AHRS: EKF3 still initialising)" in texts
    assert str(node.refusal) == "arm/disarm FAILED: Arm: AHRS: EKF3 still initialising"
    assert not node.refusal.permanent
    assert result_name(MAV_RESULT_TEMPORARILY_REJECTED) == "TEMPORARILY_REJECTED"
    node.receive_radio(2.0, bytes(mav.command_ack_encode(176, 2, 0, 0, 255, 190).pack(mav)))
    assert node.refusal.permanent and str(node.refusal).startswith("set mode DENIED")
    # a refused message interval is shown, but is no refusal of the flight
    node.receive_radio(3.0, bytes(mav.command_ack_encode(511, 3, 0, 0, 255, 190).pack(mav)))
    assert node.events[-1][1] == "command 511 ack: UNSUPPORTED (shown once)"
    assert node.refusal.command == 176


def test_event_crc_extra_follows_the_mavlink_definition():
    c = mavcrc.x25crc()
    c.accumulate_str("EVENT ")
    for ftype, name, n in (
        ("uint32_t", "id", 0),
        ("uint32_t", "event_time_boot_ms", 0),
        ("uint16_t", "sequence", 0),
        ("uint8_t", "destination_component", 0),
        ("uint8_t", "destination_system", 0),
        ("uint8_t", "log_levels", 0),
        ("uint8_t", "arguments", 40),
    ):
        c.accumulate_str(ftype + " ")
        c.accumulate_str(name + " ")
        if n:
            c.accumulate([n])
    assert (c.crc & 0xFF) ^ (c.crc >> 8) == ev.EVENT_CRC_EXTRA


def _px4_no_offboard_event(seq=5):
    # check_modes_offboard_signal: navigation_mode_group_t modes (uint32), uint8 index
    eid = (1 << 24) | 3087815
    return ev.pack_event_frame(eid, 12345, seq, 0x33, struct.pack("<IB", 1 << 6, 0), seq=seq)


def test_event_frame_decodes_through_the_ground_end():
    end = LinkEnd.ground(thrust_scale=SCALE)
    (m,) = end.feed(_px4_no_offboard_event(), 0.0)
    assert type(m) is Event and m.event_id == (1 << 24) | 3087815 and m.sequence == 5
    assert m.event_time_boot_ms == 12345 and ev.severity_of(m) == "ERROR"
    bad = bytearray(_px4_no_offboard_event())
    bad[-1] ^= 0xFF
    assert end.feed(bytes(bad), 0.0) == [] and end.stats.corrupted == 1
    stream = LinkEnd.ground(thrust_scale=SCALE, framing="stream")
    f = _px4_no_offboard_event()
    assert stream.feed(f[:7], 0.0) == [] and type(stream.feed(f[7:], 0.0)[0]) is Event


def test_event_text_from_synthetic_metadata():
    md = ev.EventMetadata(
        {
            "components": {
                "1": {
                    "enums": {},
                    "event_groups": {
                        "default": {
                            "events": {
                                "77": {
                                    "name": "x",
                                    "message": "CPU load too high: {1:.1}%",
                                    "arguments": [{"type": "float", "name": "a"}],
                                }
                            }
                        }
                    },
                }
            }
        }
    )
    f = ev.pack_event_frame((1 << 24) | 77, 0, 0, 4, struct.pack("<f", 97.25))
    e, _ = ev.decode_event_frame(f)
    assert md.text(e) == "CPU load too high: 97.2%"
    e2, _ = ev.decode_event_frame(ev.pack_event_frame(78, 0, 0, 4, b""))
    assert "unknown id" in md.text(e2)
    with pytest.raises(ValueError, match="nosuch.json"):
        ev.EventMetadata.load("nosuch.json")


@pytest.mark.skipif(not PX4_EVENTS.exists(), reason=f"no PX4 event metadata at {PX4_EVENTS}")
def test_px4_event_shown_with_px4s_metadata():
    md = ev.EventMetadata.load(PX4_EVENTS)
    node = GroundNode(
        _NullController(), LinkEnd.ground(thrust_scale=SCALE), _mocap_end(), event_metadata=md
    )
    mav = _mav(ardupilotmega)
    node.receive_radio(0.0, bytes(mav.heartbeat_encode(2, 12, 0, 0x03040000, 3, 3).pack(mav)))
    node.receive_radio(0.0, _px4_no_offboard_event())
    assert node.events[-1][1] == "EVENT ERROR: No offboard signal"
    assert node.last_reason == "No offboard signal"


def test_px4_and_ardupilot_state_messages():
    mav = _mav(ardupilotmega)
    end = LinkEnd.ground(thrust_scale=SCALE)
    (m,) = end.feed(bytes(mav.extended_sys_state_encode(0, 1).pack(mav)), 0.0)
    assert m == ExtendedSysState(0, 1)
    (m,) = end.feed(
        bytes(mav.param_value_encode(b"MOT_THST_HOVER", 0.39, 9, 1354, 65535).pack(mav)), 0
    )
    assert type(m) is ParamValue and m.name == "MOT_THST_HOVER" and m.value == pytest.approx(0.39)
    # nose north, level: NED yaw 0 -> in O (ENU) a heading of +90 deg
    (m,) = end.feed(
        bytes(mav.attitude_quaternion_encode(2451, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3).pack(mav)),
        3.0,
    )
    assert type(m) is AttitudeQuaternion
    assert m.quat_o_flu == pytest.approx((0.7071068, 0, 0, 0.7071068), abs=1e-6)
    assert m.omega_flu == pytest.approx((0.1, -0.2, -0.3))


def test_stamp_age_uses_the_arrival_clock_not_ground_time():
    """A sample stamped 1970 s on the sender's clock, arriving 10 ms later on that clock."""
    from flypend.harness.live.control_client import GroundClock

    clock = GroundClock(0.010)
    tx = LinkEnd.mocap(system_id=1, component_id=1, peer_system=255)
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    local = 500.0  # local monotonic arrival
    assert clock.observe(1970.0, local)
    rx.feed(tx.pack_mocap(int(1970.0e6), (0, 0, 1), (1, 0, 0, 0)), clock.stamp_clock(local))
    assert rx.stats.mean_stamp_age_s == pytest.approx(0.010)


class _NullController:
    def reset(self):
        pass

    def observe(self, sample):
        self.last = sample

    def step(self, t):
        raise AssertionError("not ticked here")

    def diagnostics(self):
        return {}


def _mocap_end():
    return LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)


def test_vehicle_pose_source_pairs_position_and_attitude_at_the_attitude_time():
    mav = _mav(ardupilotmega)
    ctl = _NullController()
    node = GroundNode(ctl, LinkEnd.ground(thrust_scale=SCALE), _mocap_end(), pose_source="vehicle")
    node.receive_radio(9.9, bytes(mav.heartbeat_encode(2, 3, 0, 0, 3, 3).pack(mav)))
    # ArduCopter, 1 m up, climbing at 0.5 m/s (NED z = -1, vz = -0.5), nose north
    node.receive_radio(
        10.0, bytes(mav.local_position_ned_encode(41624, 0.2, 0.1, -1.0, 0, 0, -0.5).pack(mav))
    )
    assert not hasattr(ctl, "last")  # no attitude yet
    node.receive_radio(
        10.02, bytes(mav.attitude_quaternion_encode(41644, 1, 0, 0, 0, 0, 0, 0).pack(mav))
    )
    s = ctl.last
    assert s.t == pytest.approx(41.644)
    assert s.position == pytest.approx((0.1, 0.2, 1.0 + 0.5 * 0.020))  # ENU, at 41.644 s
    assert s.quaternion == pytest.approx((0.7071068, 0, 0, 0.7071068), abs=1e-6)
    assert all(m != m for m in s.marker)  # no marker source: NaN


def test_heading_frame_turns_poses_so_the_controller_sees_alpha_zero():
    import math

    from flypend.harness.core.ground_side import Reframe
    from flypend.link import frames as f

    ctl = _NullController()
    heading = math.radians(30.0)  # ENU yaw of the vehicle when the stream starts
    fr = Reframe(ctl, lambda t: 0.0, None)
    q = f.quat_rotate_z((1.0, 0.0, 0.0, 0.0), heading)
    fr.observe(_sample(q, (math.cos(heading), math.sin(heading), 1.0)))
    assert fr.heading == pytest.approx(heading)
    assert f.yaw_of(ctl.last.quaternion) == pytest.approx(0.0, abs=1e-12)
    assert ctl.last.position == pytest.approx((1.0, 0.0, 1.0))  # straight ahead = +x of O
    fixed = Reframe(ctl, lambda t: 0.0, math.radians(90.0 - 45.0))  # --yaw 45 (north-east)
    fixed.observe(_sample((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
    assert f.yaw_of(ctl.last.quaternion) == pytest.approx(-math.radians(45.0))


def test_client_asks_for_the_pose_at_50_hz_and_the_hover_throttle():
    import io

    from flypend.harness.live.control_client import ClientOptions, ControlClient
    from flypend.harness.scenario import load_scenario

    class _Rec:
        framing = "stream"

        def __init__(self):
            self.sent = []

        def send(self, data):
            self.sent.append(data)

        def recv(self, timeout_s):
            return b""

        def close(self):
            pass

    tx = _Rec()
    c = ControlClient(
        load_scenario("hover", {}),
        tx,
        options=ClientOptions(pose_source="vehicle", autopilot="ardupilot"),
        out=io.StringIO(),
    )
    c.autopilot = "ardupilot"
    c._request_streams()
    rx = _mav(ardupilotmega, 255, 190)
    msgs = [m for b in tx.sent for m in rx.parse_buffer(b)]
    intervals = {
        int(m.param1): m.param2 for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 511
    }
    assert intervals[31] <= 20000 and intervals[32] <= 20000  # >= 50 Hz
    assert intervals[245] > 0
    # the hover throttle, and the parameters that say a simulator flies (the pre-flight
    # confirmation is for real vehicles only)
    reads = [m for m in msgs if m.get_type() == "PARAM_REQUEST_READ"]
    assert [p.param_id for p in reads] == ["MOT_THST_HOVER", "SIM_SPEEDUP", "FLYPEND_SITL"]
    assert all(p.param_index == -1 and p.target_system == 1 for p in reads)


def _sample(q, p):
    from flypend.controllers.interface import MocapSample

    return MocapSample(0.0, p, q, (float("nan"),) * 3)


def test_an_unsigned_event_is_refused_on_a_signed_link():
    from flypend.harness.core.wiring import signing_config

    end = LinkEnd.ground(thrust_scale=SCALE, signing=signing_config(bytes(range(32)), 2))
    assert end.feed(_px4_no_offboard_event(), 0.0) == []
    assert end.stats.rejected_reasons == {"unsigned": 1}
