"""Motion-capture axes into frame O (Y-up systems such as OptiTrack's Motive), source
specs, the pendulum marker choice, and the datagrams a real system becomes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flypend.link import frames as f
from flypend.link.codec import LinkEnd
from flypend.link.messages import MarkerSample, MocapPose
from flypend.link.mocap import (
    SYSTEMS,
    MarkerChoice,
    MocapEncoder,
    MocapFrame,
    RigidBodyPose,
    choose_marker,
    nearest_marker,
    parse_source_spec,
    pose_from_o,
    pose_to_o,
)

# Y-up -> O as a matrix: O's axes in Motive's (+90 deg about x)
M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _rand_quat(rng):
    q = rng.normal(size=4)
    return tuple(q / np.linalg.norm(q))


def test_yup_known_axes():
    assert f.yup_to_o((0.0, 1.0, 0.0)) == (0.0, -0.0, 1.0)  # Motive's up is O's up
    assert f.yup_to_o((1.0, 0.0, 0.0)) == (1.0, -0.0, 0.0)  # x stays x
    assert f.yup_to_o((0.0, 0.0, 1.0)) == (0.0, -1.0, 0.0)  # Motive's +z is O's -y
    assert f.o_to_yup((0.0, 0.0, 1.0)) == (0.0, 1.0, -0.0)
    # the frame change is a proper rotation (right-handed to right-handed)
    assert np.linalg.det(M) == pytest.approx(1.0)
    for v in np.eye(3):
        assert f.yup_to_o(tuple(v)) == pytest.approx(tuple(M @ v))


def test_yup_attitudes_known_values():
    # a body level in Motive (its y up) is level in O
    assert f.quat_yup_to_o((1.0, 0.0, 0.0, 0.0)) == (1.0, 0.0, -0.0, 0.0)
    # a turn about Motive's vertical (its y axis) is a turn about O's z: same angle
    a = 0.7
    q_motive = (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)
    assert f.quat_yup_to_o(q_motive) == pytest.approx((math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)))
    assert f.yaw_of(f.quat_yup_to_o(q_motive)) == pytest.approx(a)
    # a turn about Motive's x axis is the same turn about O's x axis
    q_x = (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0)
    assert f.quat_yup_to_o(q_x) == pytest.approx(q_x)


def test_yup_round_trips_and_matrix_consistency():
    rng = np.random.default_rng(11)
    for _ in range(300):
        v = tuple(rng.normal(size=3))
        assert f.o_to_yup(f.yup_to_o(v)) == pytest.approx(v, abs=0)
        q = _rand_quat(rng)
        assert f.quat_o_to_yup(f.quat_yup_to_o(q)) == pytest.approx(q, abs=0)
        # R_O = M R_Y M^T: world and body axes both turned
        r_o = np.asarray(f.quat_to_matrix(f.quat_yup_to_o(q)))
        r_y = np.asarray(f.quat_to_matrix(q))
        assert np.allclose(r_o, M @ r_y @ M.T, atol=1e-12)
        # a body vector mapped through the attitude agrees in both frames
        b = rng.normal(size=3)
        assert np.allclose(r_o @ (M @ b), M @ (r_y @ b), atol=1e-12)


def test_pose_to_o_and_back_per_axis():
    rng = np.random.default_rng(2)
    for up in ("z", "y"):
        for _ in range(50):
            p, q = tuple(rng.normal(size=3)), _rand_quat(rng)
            raw_p, raw_q = pose_from_o(up, p, q)
            back_p, back_q = pose_to_o(up, raw_p, raw_q)
            assert back_p == pytest.approx(p, abs=1e-15)
            assert back_q == pytest.approx(q, abs=1e-15)
    # a vehicle 1 m up in O is streamed at Motive y = 1
    assert pose_from_o("y", (0.5, 2.0, 1.0), (1.0, 0.0, 0.0, 0.0))[0] == (0.5, 1.0, -2.0)


def test_pose_to_o_normalises_and_refuses_no_pose():
    p, q = pose_to_o("z", (0, 0, 1), (2.0, 0.0, 0.0, 0.0))
    assert q == (1.0, 0.0, 0.0, 0.0)
    for bad in ((0, 0, 0, 0), (math.nan, 0, 0, 1)):
        with pytest.raises(ValueError, match="not a pose"):
            pose_to_o("z", (0, 0, 1), bad)
    with pytest.raises(ValueError, match="not a pose"):
        pose_to_o("y", (math.inf, 0, 1), (1, 0, 0, 0))
    with pytest.raises(ValueError, match="up axis"):
        pose_to_o("x", (0, 0, 1), (1, 0, 0, 0))


def test_source_specs():
    s = parse_source_spec("optitrack:192.168.1.10")
    assert (s.system.name, s.up, dict(s.config)) == ("optitrack", "y", {"hostname": "192.168.1.10"})
    s = parse_source_spec("optitrack:127.0.0.1:1600", {"interface_ip": "127.0.0.1"}, up="z")
    assert s.up == "z"
    assert dict(s.config) == {
        "hostname": "127.0.0.1",
        "port_command": "1600",
        "interface_ip": "127.0.0.1",
    }
    assert dict(parse_source_spec("vicon:10.0.0.2:801").config) == {"hostname": "10.0.0.2:801"}
    assert dict(parse_source_spec("qualisys:qtm:22223").config)["port"] == "22223"
    assert parse_source_spec("mock").config == {}
    assert str(parse_source_spec("vrpn:tracker.lab")) == "vrpn:tracker.lab"
    assert parse_source_spec("nokov:1.2.3.4", up="z").up == "z"
    for text, why in [
        ("kinect:1.2.3.4", "unknown motion-capture type"),
        ("vicon", "needs a host"),
        ("vicon:h:0", "bad port"),
        ("vicon:h:70000", "bad port"),
        ("vicon:a:1:2", "TYPE:HOST"),
        ("vicon::801", "needs a host"),
        ("vicon:h:\u00b2", "bad port"),  # a digit to str.isdigit, not to int()
        ("vicon:h:" + "1" * 5000, "bad port"),
        ("nokov:1.2.3.4", "up axis is not known"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_source_spec(text)
    with pytest.raises(ValueError, match="do not repeat"):
        parse_source_spec("optitrack:h:1", {"port_command": "2"})
    with pytest.raises(ValueError, match="z or y"):
        parse_source_spec("vicon:h", up="x")
    # every system the module docstring describes is in the table, with its up axis
    assert {n: s.up for n, s in SYSTEMS.items() if s.in_wheel} == {
        "mock": "z",
        "vicon": "z",
        "qualisys": "z",
        "optitrack": "y",
        "vrpn": "z",
    }


def test_nearest_marker_takes_the_closest_within_the_gate():
    pts = [(0.0, 0.0, 2.0), (0.02, 0.0, 2.15), (math.nan, 0, 0), (0.0, 0.03, 2.15)]
    got = nearest_marker(pts, (0.0, 0.0, 2.15))
    assert got is not None and got[0] == (0.02, 0.0, 2.15)
    assert got[1] == pytest.approx(0.02)
    assert nearest_marker(pts, (1.0, 1.0, 1.0)) is None  # nothing within 5 cm
    assert nearest_marker(pts, (0.0, 0.0, 2.15), max_distance_m=0.01) is None
    assert nearest_marker([], (0, 0, 0)) is None
    assert nearest_marker(pts, (math.nan, 0, 0)) is None


def test_choose_marker_body_or_nearest_point():
    quad = RigidBodyPose("quad", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    pole = RigidBodyPose("pole", (0.01, 0.0, 2.15), (1.0, 0.0, 0.0, 0.0))
    fr = MocapFrame(1.0, {"quad": quad, "pole": pole}, ((0.0, 0.01, 2.14),))
    assert choose_marker(fr, MarkerChoice("pole"), None) == (0.01, 0.0, 2.15)
    assert choose_marker(fr, MarkerChoice("gone"), None) is None
    assert choose_marker(fr, MarkerChoice(), (0.0, 0.0, 2.15)) == (0.0, 0.01, 2.14)
    assert choose_marker(fr, MarkerChoice(), None) is None  # no prediction yet


def test_frame_stamps_prefer_system_time_then_latency():
    assert MocapFrame(10.0, {}).stamp_s == 10.0
    assert MocapFrame(10.0, {}, latency_s=0.004).stamp_s == pytest.approx(9.996)
    assert MocapFrame(10.0, {}, system_time_s=3.5, latency_s=0.004).stamp_s == 3.5


def test_encoder_datagram_decodes_to_the_frame():
    sender = LinkEnd.mocap(system_id=1, component_id=197, peer_system=0)
    ground = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    q = f.euler_zyx_to_quat(0.1, -0.05, 1.2)
    quad = RigidBodyPose("quad", (0.4, -0.3, 1.2), q)
    pole = RigidBodyPose("pole", (0.41, -0.29, 2.35), (1.0, 0.0, 0.0, 0.0))
    enc = MocapEncoder(sender, "quad", MarkerChoice("pole"))
    data = enc.encode(MocapFrame(12.5, {"quad": quad, "pole": pole}))
    pose, marker = ground.feed(data, 12.51)
    assert type(pose) is MocapPose and type(marker) is MarkerSample
    assert pose.time_usec == marker.time_usec == 12_500_000
    assert pose.position_o == pytest.approx(quad.position_o, abs=1e-6)
    assert pose.quat_o_flu == pytest.approx(q, abs=1e-6)
    assert marker.marker_o == pytest.approx(pole.position_o, abs=1e-6) and marker.quality
    # the pole occluded: the marker goes with quality 0; the quad occluded: nothing
    (_, m2) = ground.feed(enc.encode(MocapFrame(12.6, {"quad": quad})), 12.61)
    assert m2.quality == 0
    assert enc.encode(MocapFrame(12.7, {"pole": pole})) is None
    assert (enc.sent, enc.marker_missing, enc.body_missing) == (2, 1, 1)
    with pytest.raises(ValueError, match="stamp"):
        enc.encode(MocapFrame(-1.0, {"quad": quad}))
