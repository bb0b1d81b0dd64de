"""The autopilot's status for the pre-flight summary, decoded by the ground's link end:
SYS_STATUS, BATTERY_STATUS, ESTIMATOR_STATUS, GPS_GLOBAL_ORIGIN (pymavlink), and
ArduPilot's EKF_STATUS_REPORT, which flypend's dialect lacks (decoded by hand and
compared with pymavlink's ardupilotmega module); mode names; what the flypend SITL's
vehicle node answers (its simulator parameter, flight termination)."""

from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

from flypend.harness.nodes.vehicle import PARAMETERS, VehicleMode, VehicleNode  # noqa: E402
from flypend.link import vehicle_status as vs  # noqa: E402
from flypend.link.codec import LinkEnd, ThrustScale  # noqa: E402
from flypend.link.messages import (  # noqa: E402
    BatteryStatus,
    EstimatorStatus,
    GpsOrigin,
    ParamValue,
    SysStatus,
)
from flypend.link.signing import SigningConfig  # noqa: E402

SCALE = ThrustScale(20.0)


def _mav(system=1, component=1):
    m = apm.MAVLink(None, srcSystem=system, srcComponent=component)
    m.robust_parsing = True
    return m


def _ground():
    end = LinkEnd.ground(thrust_scale=SCALE)
    end.lock_component(1)
    return end


def test_ekf_status_report_layout_is_pymavlinks():
    cls = apm.MAVLink_ekf_status_report_message
    assert vs.EKF_STATUS_CRC_EXTRA == cls.crc_extra
    assert vs.EKF_STATUS_REPORT_MSGID == apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    mav = _mav()
    ours = vs.pack_ekf_status_frame(1 | 2 | 8 | 32, (0.1, 0.2, 0.3, 0.4, 0.5), seq=7)
    m = mav.decode(bytearray(ours))  # pymavlink reads our frame ...
    assert (m.flags, m.velocity_variance, m.pos_vert_variance) == pytest.approx((43, 0.1, 0.3))
    theirs = bytes(cls(43, 0.1, 0.2, 0.3, 0.4, 0.5, 0.0).pack(_mav()))
    assert vs.decode_ekf_status_frame(theirs) == vs.decode_ekf_status_frame(
        ours
    )  # ... and we theirs


def test_ekf_status_report_through_the_ground_end():
    mav = _mav()
    frame = bytes(mav.ekf_status_report_encode(1 | 2 | 4 | 8 | 32, 0.1, 0.2, 0.3, 0, 0).pack(mav))
    end = _ground()
    (st,) = end.feed(frame, 0.0)
    assert type(st) is EstimatorStatus and st.message == "EKF_STATUS_REPORT" and st.flags == 47
    assert (st.velocity, st.pos_horiz, st.pos_vert) == pytest.approx((0.1, 0.2, 0.3))
    assert (st.source_system, st.source_component) == (1, 1)
    assert vs.has_position(st) and vs.flag_names(st)[:3] == ["attitude", "velocity_horiz",
                                                              "velocity_vert"]  # fmt: skip
    bad = bytearray(frame)
    bad[-1] ^= 0xFF
    assert end.feed(bytes(bad), 0.0) == [] and end.stats.corrupted == 1
    other = _mav(component=2)
    stranger = bytes(other.ekf_status_report_encode(47, 0, 0, 0, 0, 0).pack(other))
    assert end.feed(stranger, 0.0) == []
    assert end.stats.rejected_reasons == {"foreign_component": 1}


def test_ekf_status_report_unsigned_is_refused_with_a_key():
    end = LinkEnd.ground(thrust_scale=SCALE, signing=SigningConfig(bytes(range(32)), 2, 1))
    assert end.feed(vs.pack_ekf_status_frame(1), 0.0) == []
    assert end.stats.rejected_reasons == {"unsigned": 1}


def test_battery_and_system_status_in_si_units():
    mav = _mav()
    end = _ground()
    sys_frame = mav.sys_status_encode(1, 1, 1, 0, 12600, 250, 87, 0, 0, 0, 0, 0, 0)
    (s,) = end.feed(bytes(sys_frame.pack(mav)), 0.0)
    assert s == SysStatus(pytest.approx(12.6), pytest.approx(2.5), 87, 1, 1)
    unknown = mav.sys_status_encode(0, 0, 0, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0)
    (s,) = end.feed(bytes(unknown.pack(mav)), 0.0)
    assert math.isnan(s.voltage_v) and math.isnan(s.current_a) and s.remaining_pct == -1
    cells = [4150, 4150, 4150, 4150] + [0xFFFF] * 6
    bat = mav.battery_status_encode(0, 0, 0, 32767, cells, -1, 0, 0, 64)
    (b,) = end.feed(bytes(bat.pack(mav)), 0.0)
    assert b.battery_id == 0 and b.voltage_v == pytest.approx(16.6) and b.remaining_pct == 64
    assert math.isnan(b.current_a) and type(b) is BatteryStatus


def test_estimator_status_and_origin():
    mav = _mav()
    end = _ground()
    est = mav.estimator_status_encode(5, 1 | 2 | 128, 0.1, 0.2, 0.3, 0, 0, 0, 1.0, 2.0)
    (e,) = end.feed(bytes(est.pack(mav)), 0.0)
    assert e.message == "ESTIMATOR_STATUS" and e.flags == 131
    assert not vs.has_position(e)  # constant-position mode has no real position
    assert vs.flag_names(e) == ["attitude", "velocity_horiz", "const_pos_mode"]
    (o,) = end.feed(bytes(mav.gps_global_origin_encode(473977420, 85455940, 488000).pack(mav)), 0)
    assert o == GpsOrigin(pytest.approx(47.397742), pytest.approx(8.545594), pytest.approx(488.0))


@pytest.mark.parametrize(
    ("autopilot", "custom", "name"),
    [(3, 20, "GUIDED_NOGPS"), (3, 9, "LAND"), (12, 6 << 16, "OFFBOARD"),
     (12, 0x03040000, "LOITER"), (12, (4 << 16) | (6 << 24), "LAND"), (8, 5, "5")],
)  # fmt: skip
def test_mode_names(autopilot, custom, name):
    assert vs.mode_name(autopilot, custom) == name


def _vehicle() -> tuple[VehicleNode, apm.MAVLink]:
    end = LinkEnd.vehicle(thrust_scale=SCALE)
    node = VehicleNode(end, hover_thrust=9.81, failsafe_timeout_s=0.5, level_gain_per_s=5.0,
                       armed=True)  # fmt: skip
    return node, _mav(255, 190)


def test_the_sitl_says_it_is_a_simulator():
    node, gcs = _vehicle()
    node.receive(0.0, bytes(gcs.param_request_read_encode(1, 1, b"FLYPEND_SITL", -1).pack(gcs)))
    node.receive(0.0, bytes(gcs.param_request_read_encode(1, 1, b"SIM_SPEEDUP", -1).pack(gcs)))
    (reply,) = node.outbox  # the unknown name is not answered (as PX4)
    (pv,) = LinkEnd.ground(thrust_scale=SCALE).feed(reply, 0.0)
    assert pv == ParamValue("FLYPEND_SITL", 1.0, 9) and PARAMETERS == {"FLYPEND_SITL": 1.0}


def test_flight_termination_disarms_and_is_denied_when_disarmed():
    node, gcs = _vehicle()
    ground = LinkEnd.ground(thrust_scale=SCALE)
    cmd = bytes(gcs.command_long_encode(1, 1, 185, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs))
    node.receive(1.0, cmd)
    assert node.mode is VehicleMode.DISARMED
    assert node.control(1.0, (1.0, 0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0, 0.0)  # motors off
    node.receive(1.1, cmd)
    acks = [m for f in node.outbox for m in ground.feed(f, 0.0)]
    assert [(a.command, a.result) for a in acks] == [(185, 0), (185, 2)]
    assert any("flight termination" in text for _t, text in node.events)
