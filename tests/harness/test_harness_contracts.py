"""Small contracts of the harness: names from one place, states as enums, no shared
mutable defaults."""

from __future__ import annotations

import inspect
import types

from flypend.controllers.layout import STATE_NAMES
from flypend.harness.core.vehicle_side import Hand, HandState
from flypend.harness.cosim.master import TIMESERIES_COLUMNS
from flypend.harness.nodes.vehicle import VehicleMode, VehicleNode
from flypend.link.codec import LinkEnd, ThrustScale


def test_the_estimate_columns_follow_the_controllers_state_layout():
    est = [c.removeprefix("est_") for c in TIMESERIES_COLUMNS if c.startswith("est_")]
    assert tuple(est) == STATE_NAMES


def test_the_hand_moves_through_enum_states():
    hand = Hand(place_at_s=1.0, release_delay_s=0.5, hold_s=None)
    assert hand.state is HandState.OFF and not hand.placed
    hand.arm(2.0)
    assert hand.state is HandState.WAITING and hand.t_place == 3.0
    hand.state = HandState.HOLDING
    assert hand.placed
    hand.reset()
    assert hand.state is HandState.OFF


def test_the_vehicle_records_when_it_first_entered_failsafe():
    scale = ThrustScale(20.0)
    v = VehicleNode(
        LinkEnd.vehicle(thrust_scale=scale),
        hover_thrust=9.81,
        failsafe_timeout_s=0.5,
        level_gain_per_s=4.0,
        land_after_s=1.0,
        offboard=True,
    )
    level = (1.0, 0.0, 0.0, 0.0)
    assert v.receive(0.0, LinkEnd.ground(thrust_scale=scale).pack_command(0, (0, 0, 0), 9.81))
    v.control(0.4, level)
    assert v.failsafe_at is None
    v.control(0.6, level)
    assert v.mode is VehicleMode.FAILSAFE and v.failsafe_at == 0.6
    v.control(2.0, level)  # on to LAND: the first entry stays
    assert v.mode is VehicleMode.LAND and v.failsafe_at == 0.6
    v.reset()
    assert v.failsafe_at is None


def test_scenario_tables_have_no_shared_mutable_default():
    from flypend.harness import scenario

    default = inspect.signature(scenario._build).parameters["nested"].default
    assert isinstance(default, types.MappingProxyType) and not default
