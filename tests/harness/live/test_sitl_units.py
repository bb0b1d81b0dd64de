"""SITL and control-client parts in one process, on virtual time (no sockets, no clock)."""

from __future__ import annotations

import math
import socket

import pytest
from fakes import NullTransport

from flypend.harness.core.plant import FmuPlant
from flypend.harness.live.control_client import ClientOptions, GroundClock
from flypend.harness.live.sitl import (
    SitlOptions,
    SitlServer,
    SitlVehicle,
)
from flypend.harness.nodes.vehicle import VehicleMode
from flypend.harness.scenario import load_scenario
from flypend.link import dialect
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.framing import FrameSplitter, frame_msgid
from flypend.link.messages import MAV_MODE_FLAG_HIL_ENABLED, Heartbeat, MarkerSample, MocapPose
from flypend.link.peer import FrameCheck

_mod = dialect.mavlink()


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


def _ground() -> LinkEnd:
    return LinkEnd.ground(thrust_scale=ThrustScale(20.0))


# --- frames -------------------------------------------------------------------------------


def test_frame_checks_accept_whole_frames_only():
    check = FrameCheck(None).check
    g = _ground()
    frame = g.pack_command(0, (0.1, 0.0, 0.0), 9.8)
    assert frame_msgid(frame) == 82 and check(frame).msgids == (82,)
    hb = g.pack_heartbeat(6, 8, 0, 0, 4)
    assert check(frame + hb).msgids == (82, 0)  # a lockstep step: frames back to back
    assert check(frame + b"trailing").reason == "not_mavlink"  # every byte must be frames
    bad = bytearray(frame)
    bad[12] ^= 0x01
    assert check(bytes(bad)).reason == "bad_crc"
    assert check(frame + bytes(bad)).reason == "bad_crc"  # every frame decides
    assert check(frame[:-1]).reason == "not_mavlink"  # truncated
    assert check(b"\x00" + frame).reason == "not_mavlink"  # no magic first
    v1 = _mod.MAVLink(None, 255, 190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb1 = _mod.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True)
    assert frame_msgid(hb1) == 0 and check(hb1).reason == "not_mavlink"  # MAVLink 1
    unknown = bytearray(frame)
    unknown[7:10] = (12345).to_bytes(3, "little")
    assert check(bytes(unknown)).reason == "unknown_msgid"
    other = LinkEnd.ground(thrust_scale=ThrustScale(20.0), system_id=42)
    assert check(frame + other.pack_heartbeat(6, 8, 0, 0, 4)).reason == "mixed_systems"
    # the 12 bytes: a header that names SET_ATTITUDE_TARGET, and a bad CRC
    junk = bytes.fromhex("fd 00 00 00 00 00 00 52 00 00 00 00")
    assert frame_msgid(junk) == 82 and check(junk).reason == "bad_crc"
    assert frame_msgid(b"xy") == -1


def test_splitter_cuts_streams_at_frame_boundaries_and_skips_garbage():
    g = _ground()
    a = g.pack_command(0, (0.0, 0.0, 0.0), 9.8)
    b = g.pack_heartbeat(6, 8, 0, 0, 4)
    stream = b"junk" + a + b"\x00\x01" + b
    sp = FrameSplitter()
    out = []
    for i in range(0, len(stream), 7):  # a serial port delivers any chunk
        out += sp.feed(stream[i : i + 7])
    assert out == [a, b]
    assert sp.garbage_bytes == 6
    assert sp.feed(a[:20]) == [] and sp.flush() == 20 and sp.feed(a) == [a]


def test_ground_clock_maps_stamps_with_the_least_delayed_sample():
    c = GroundClock(nominal_latency_s=0.010)
    assert not c.ready
    c.observe(100.000, 5.013)  # taken as nominal: 10 ms old on arrival
    assert c.base == 100.000
    assert c.ground(5.013) == pytest.approx(0.010)
    c.observe(100.005, 5.015)  # 3 ms faster than the first: the offset rises by 3 ms
    assert c.ground(5.015) == pytest.approx(0.005 + 0.010)
    c.observe(100.010, 5.030)  # a late sample: the offset is kept
    assert c.ground(5.030) == pytest.approx(0.030)
    assert c.local(c.ground(7.25)) == pytest.approx(7.25)


def test_client_options_reject_bad_values():
    with pytest.raises(ValueError, match="lockstep must be auto, on or off"):
        ClientOptions(lockstep="yes")
    with pytest.raises(ValueError, match="wait_s must be > 0"):
        ClientOptions(wait_s=0)
    with pytest.raises(ValueError, match="lockstep_timeout_s must be > 0"):
        SitlOptions(lockstep_timeout_s=0)
    with pytest.raises(ValueError, match="signing_key must be 32 bytes"):
        SitlOptions(signing_key=b"short")


# --- the simulated vehicle on virtual time ---------------------------------------------------


def _vehicle(plant, *overrides, **options) -> SitlVehicle:
    sc = load_scenario(
        "hover", [("uplink.loss_rate", 0.0), ("downlink.loss_rate", 0.0), *overrides]
    )
    return SitlVehicle(plant, sc, SitlOptions(**options))


def _mocap(v: SitlVehicle) -> list:
    rx = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    msgs = []
    for d in v.mocap_out:
        msgs += rx.feed(d, v.t)
    v.mocap_out.clear()
    return msgs


def test_disarmed_vehicle_sits_on_the_stand_and_mocap_streams(plant):
    v = _vehicle(plant)
    v.advance_to(1.0)
    assert v.vehicle.mode is VehicleMode.DISARMED and not v.flying
    assert plant.time == 0.0  # the plant did not move
    msgs = _mocap(v)
    poses = [m for m in msgs if type(m) is MocapPose]
    markers = [m for m in msgs if type(m) is MarkerSample]
    assert len(poses) == len(markers) == 199  # 200 Hz, 10 ms latency: 0 .. 0.99 s arrived
    assert all(m.quality == 0 for m in markers)  # no pendulum on the vehicle yet
    assert poses[0].position_o[2] == pytest.approx(1.0, abs=1e-3)
    hbs = [m for d in v.radio_out for m in _ground().feed(d, v.t) if type(m) is Heartbeat]
    assert len(hbs) == 1 and not hbs[0].armed


def test_lockstep_announced_in_heartbeat_and_barrier_carries_vehicle_time(plant):
    v = _vehicle(plant, lockstep=True)
    v.advance_to(0.34)
    hb = _mod.MAVLink(None, 255, 190).decode(bytearray(v.heartbeat_now()))
    assert hb.base_mode & MAV_MODE_FLAG_HIL_ENABLED
    ts = _mod.MAVLink(None, 255, 190).decode(bytearray(v.barrier()))
    assert (ts.tc1, ts.ts1) == (0, 340_000_000)
    assert ts.get_srcSystem() == 1 and ts.get_srcComponent() == 1


def _fly(v: SitlVehicle, g: LinkEnd, t_end: float, stream: bool) -> None:
    """Arm, stream hover commands at 50 Hz until ``t_end`` if ``stream``, offboard at 0.2 s."""
    v.receive(g.pack_arm(True))
    k = 0
    while k * 0.02 < t_end:
        t = k * 0.02
        v.advance_to(t)
        if stream:
            v.receive(g.pack_command(int(t * 1e3), (0.0, 0.0, 0.0), v.g))
        if k == 10:
            v.receive(g.pack_set_offboard())
        k += 1
    v.radio_out.clear()
    v.mocap_out.clear()


def test_failsafe_levels_then_lands_and_touchdown_returns_to_the_stand(plant):
    v = _vehicle(plant, ("plant.z", 0.3), land_after_s=0.2)
    g = _ground()
    _fly(v, g, 1.0, stream=True)
    assert v.vehicle.mode is VehicleMode.OFFBOARD and v.flying
    assert v.state()["z"] == pytest.approx(0.3, abs=0.01)
    v.advance_to(3.0)  # the stream stopped at 1.0 s
    text = [e for _, e in v.events]
    fs = next(t for t, e in v.events if "OFFBOARD -> FAILSAFE" in e)
    land = next(t for t, e in v.events if "FAILSAFE -> LAND" in e)
    down = next(t for t, e in v.events if "touched the ground" in e)
    assert fs == pytest.approx(1.0 - 0.02 + 0.02 + 0.5, abs=0.006)  # last cmd + latency + 0.5 s
    assert land - fs == pytest.approx(0.2, abs=0.006)
    # LAND descends at 1 m/s^2 below hover: 0.3 m takes about sqrt(2 * 0.3 / 1) = 0.77 s
    assert down - land == pytest.approx(math.sqrt(0.6), abs=0.1)
    assert "back on the stand" in text[-1]
    assert v.vehicle.mode is VehicleMode.DISARMED and not v.flying
    assert v.state()["z"] == pytest.approx(0.3)  # back at the start pose


def test_hand_places_after_offboard_and_releases_after_the_hold(plant):
    v = _vehicle(plant, ("hand.place_at_s", 0.5), hand_hold_s=0.3)
    g = _ground()
    _fly(v, g, 1.5, stream=True)
    t_off = next(t for t, e in v.events if "HOLD -> OFFBOARD" in e)
    placed = next(t for t, e in v.events if "placed" in e)
    released = next(t for t, e in v.events if "hand: released" in e)
    assert placed - t_off == pytest.approx(0.5, abs=0.005)  # at the next mocap sample
    assert released - placed == pytest.approx(0.3, abs=0.005)
    assert v.released and v.on_vehicle


def test_default_hand_hold_covers_the_controller_engage_time(plant):
    v = _vehicle(plant)
    modes = v.sc.controller.modes
    assert v.hand_hold_s == pytest.approx(modes.engage_hold_time + v.sc.hand.release_delay_s + 0.1)


# --- the client's choice of offboard mode ------------------------------------------------------


def test_client_picks_the_offboard_mode_from_the_autopilot_and_refuses_others():
    from flypend.harness.live.control_client import ClientError, ControlClient
    from flypend.link.vehicle_status import ARDUPILOT_GUIDED_NOGPS, PX4_OFFBOARD

    sc = load_scenario("hover")
    client = ControlClient(sc, NullTransport())
    assert client._offboard_mode(12) is PX4_OFFBOARD
    assert client._offboard_mode(3) is ARDUPILOT_GUIDED_NOGPS
    with pytest.raises(ClientError, match="autopilot is 8, neither PX4"):
        client._offboard_mode(8)
    forced = ControlClient(sc, NullTransport(), options=ClientOptions(autopilot="px4"))
    assert forced._offboard_mode(8) is PX4_OFFBOARD


def test_ground_node_requests_and_recognises_ardupilot_guided_nogps():
    from flypend.controllers.controller import PendulumController
    from flypend.harness.nodes.ground import GroundNode
    from flypend.link.vehicle_status import ARDUPILOT_GUIDED_NOGPS

    scale = ThrustScale(20.0)
    ground = GroundNode(
        PendulumController(),
        LinkEnd.ground(thrust_scale=scale),
        LinkEnd.mocap(system_id=255, component_id=190, peer_system=1),
        request_arm=True,
        offboard_mode=ARDUPILOT_GUIDED_NOGPS,
    )
    copter = LinkEnd.vehicle(thrust_scale=scale)  # parses what the ground sends
    # ArduCopter heartbeat: autopilot 3, armed, custom_mode = mode number (0 = STABILIZE)
    ground.receive_radio(0.0, copter.pack_heartbeat(2, 3, 1 | 128, 0, 4))
    assert ground.vehicle_armed and not ground.vehicle_offboard
    requests = []
    for k in range(10):
        for frame in ground.tick(0.02 * k):
            requests += [m for m in copter.feed(frame, 0.02 * k) if hasattr(m, "params")]
    (req,) = requests  # one DO_SET_MODE after 0.1 s of streaming
    assert req.command == 176 and req.params[:2] == (1.0, 20.0)
    ground.receive_radio(0.2, copter.pack_heartbeat(2, 3, 1 | 128, 20, 4))
    assert ground.vehicle_offboard
    ground.receive_radio(0.3, copter.pack_heartbeat(2, 3, 1 | 128, 6 << 16, 4))
    assert not ground.vehicle_offboard  # PX4's OFFBOARD encoding means nothing here


def test_server_names_the_address_it_cannot_listen_on(plant):
    vehicle = SitlVehicle(plant, load_scenario("hover"), SitlOptions())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=rf"cannot listen on udp 127\.0\.0\.1:{port} \(radio\)"):
            SitlServer(vehicle, "127.0.0.1", port)
        with pytest.raises(OSError, match=rf"cannot listen on udp 127\.0\.0\.1:{port} \(mocap\)"):
            SitlServer(vehicle, "127.0.0.1", 0, mocap_port=port)
