"""The vehicle node's answers to commands and its body-rate limits."""

from __future__ import annotations

import math

import pytest

from flypend.harness.core.plant import FmuPlant
from flypend.harness.live.sitl import SitlOptions, SitlVehicle
from flypend.harness.nodes.vehicle import VehicleLimits, VehicleMode, VehicleNode
from flypend.harness.scenario import load_scenario
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.messages import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
)

SCALE = ThrustScale(20.0)
LEVEL = (1.0, 0.0, 0.0, 0.0)


def _pair(**kw):
    vehicle = VehicleNode(
        LinkEnd.vehicle(thrust_scale=SCALE),
        hover_thrust=9.81,
        failsafe_timeout_s=0.5,
        level_gain_per_s=4.0,
        **kw,
    )
    return vehicle, LinkEnd.ground(thrust_scale=SCALE)


def _ack(vehicle, ground, t, frame):
    vehicle.receive(t, frame)
    (ack,) = ground.feed(vehicle.outbox.pop(), t)
    assert not vehicle.outbox
    return ack


def _offboard(vehicle, ground):
    for k in range(5):
        vehicle.receive(0.02 * k, ground.pack_command(20 * k, (0.0, 0.0, 0.0), 9.81))
    assert _ack(vehicle, ground, 0.1, ground.pack_set_offboard()).result == MAV_RESULT_ACCEPTED
    assert vehicle.mode is VehicleMode.OFFBOARD


def test_unsupported_commands_are_answered_unsupported():
    vehicle, ground = _pair()
    for cmd in (22, 511, 0xFFFF):  # TAKEOFF, SET_MESSAGE_INTERVAL, nothing
        ack = _ack(vehicle, ground, 0.0, ground.pack_command_long(cmd, (1.0,)))
        assert (ack.command, ack.result) == (cmd, MAV_RESULT_UNSUPPORTED)
    assert vehicle.unsupported_commands == 3
    assert vehicle.mode is VehicleMode.HOLD


def test_land_descends_an_armed_vehicle_and_is_denied_a_disarmed_one():
    vehicle, ground = _pair()
    ack = _ack(vehicle, ground, 0.0, ground.pack_command_long(21, ()))  # MAV_CMD_NAV_LAND
    assert (ack.command, ack.result) == (21, 0) and vehicle.mode is VehicleMode.LAND
    vehicle.disarm(1.0, "touched the ground")
    ack = _ack(vehicle, ground, 1.0, ground.pack_command_long(21, ()))
    assert (ack.command, ack.result) == (21, MAV_RESULT_DENIED)


@pytest.mark.parametrize(
    ("p1", "result"),
    [
        (-1.0, MAV_RESULT_DENIED),  # int(-1) & 1 == 1: once taken as a custom mode
        (1.5, MAV_RESULT_DENIED),
        (257.0, MAV_RESULT_DENIED),
        (0.0, MAV_RESULT_UNSUPPORTED),  # a base mode without the custom-mode flag
        (128.0, MAV_RESULT_UNSUPPORTED),
    ],
)
def test_set_mode_is_a_custom_mode_only_with_the_flag(p1, result):
    vehicle, ground = _pair()
    for k in range(5):
        vehicle.receive(0.02 * k, ground.pack_command(20 * k, (0.0, 0.0, 0.0), 9.81))
    ack = _ack(vehicle, ground, 0.1, ground.pack_command_long(176, (p1, 6.0)))
    assert (ack.command, ack.result) == (176, result)
    assert vehicle.mode is VehicleMode.HOLD
    # with the flag (1, or 29 as pymavlink sends it) the same request is taken
    ack = _ack(vehicle, ground, 0.1, ground.pack_command_long(176, (29.0, 6.0)))
    assert ack.result == MAV_RESULT_ACCEPTED and vehicle.mode is VehicleMode.OFFBOARD


def test_body_rates_are_clamped_to_the_vehicle_limits_and_counted():
    lim = VehicleLimits()
    assert lim.max_roll_rate_rad_s == pytest.approx(math.radians(720.0))
    assert lim.max_yaw_rate_rad_s == pytest.approx(math.radians(540.0))
    vehicle, ground = _pair()
    _offboard(vehicle, ground)
    vehicle.receive(0.12, ground.pack_command(120, (3e38, -3e38, 3e38), 12.0))
    wx, wy, wz, a = vehicle.control(0.13, LEVEL)
    assert (wx, wy, wz) == pytest.approx(
        (lim.max_roll_rate_rad_s, -lim.max_pitch_rate_rad_s, lim.max_yaw_rate_rad_s)
    )
    assert a == pytest.approx(12.0, abs=1e-5)
    vehicle.receive(0.14, ground.pack_command(140, (5.0, -0.1, 20.0), 12.0))  # only z
    assert vehicle.control(0.15, LEVEL)[:3] == pytest.approx((5.0, -0.1, lim.max_yaw_rate_rad_s))
    vehicle.receive(0.16, ground.pack_command(160, (5.0, -0.1, 0.2), 12.0))  # inside
    assert vehicle.control(0.17, LEVEL)[:3] == pytest.approx((5.0, -0.1, 0.2))
    assert vehicle.clamped_commands == 2
    with pytest.raises(ValueError, match="max_roll_rate_rad_s"):
        VehicleLimits(max_roll_rate_rad_s=math.inf)


@pytest.fixture(scope="module")
def plant():
    p = FmuPlant()
    yield p
    p.close()


def test_sitl_vehicle_streamed_3e38_rad_s_stays_at_the_limit(plant):
    sc = load_scenario(
        "hover", [("uplink.loss_rate", 0.0), ("downlink.loss_rate", 0.0), ("plant.z", 3.0)]
    )
    v = SitlVehicle(plant, sc, SitlOptions())
    g = LinkEnd.ground(thrust_scale=v.thrust_scale)
    v.receive(g.pack_arm(True))
    k = 0
    while k * 0.02 < 0.9:
        t = k * 0.02
        v.advance_to(t)
        omega = (3e38, 0.0, 0.0) if t >= 0.5 else (0.0, 0.0, 0.0)
        v.receive(g.pack_command(int(t * 1e3), omega, v.g))
        if k == 10:
            v.receive(g.pack_set_offboard())
        k += 1
    assert v.vehicle.mode is VehicleMode.OFFBOARD
    out = plant.read()
    omega_x = out[v.idx["omega_x"]]
    limit = VehicleLimits().max_roll_rate_rad_s
    assert limit * 0.99 < omega_x <= limit * 1.001  # spun up to the limit, no further
    stats = v.stats()
    # every command sent at 0.50..0.86 s (arrived by 0.88 s, 20 ms uplink): clamped
    assert stats["commands_clamped"] == 19
