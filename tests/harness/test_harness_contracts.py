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
    assert hand.state is HandState.OFF and not hand.placed
    for state in (*HandState, HandState.WAITING, HandState.RELEASED, HandState.OFF):
        hand.state = state  # placed (a plain attribute) follows every assignment
        assert hand.placed is (state in (HandState.HOLDING, HandState.RELEASED))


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


# --- the vehicle side: plant drivers by composition, narrow peers, one loop -------------


class _Arrivals:
    """A peer with the one role every peer has: the downlink's and mocap's arrivals."""

    def __init__(self) -> None:
        self.got: list[tuple[str, float, bytes]] = []

    def radio(self, t, data):
        self.got.append(("radio", t, data))

    def mocap(self, t, data):
        self.got.append(("mocap", t, data))


class _Ground(_Arrivals):
    tick_rate = 50.0

    def __init__(self) -> None:
        super().__init__()
        self.ticks: list[float] = []
        self.heartbeats: list[float] = []

    def tick(self, t):
        self.ticks.append(t)

    def heartbeat(self, t):
        self.heartbeats.append(t)


class _Autopilot(_Arrivals):
    def __init__(self) -> None:
        super().__init__()
        self.uplink: list[tuple[float, bytes]] = []

    def autopilot(self, t, data):
        self.uplink.append((t, data))


def test_each_driver_s_peer_implements_only_the_roles_it_uses():
    """No empty peer methods: the co-simulation's ground ticks and hears heartbeats, the
    SITL only takes arrivals, the physics takes arrivals and the autopilot's uplink."""
    from flypend.harness.cosim.master import Simulation
    from flypend.harness.live.physics import PhysicsVehicle
    from flypend.harness.live.sitl import SitlVehicle

    def roles(cls):
        return {n for n in ("tick", "heartbeat", "autopilot") if hasattr(cls, n)}

    assert roles(Simulation) == {"tick", "heartbeat"}
    assert roles(SitlVehicle) == set()
    assert roles(PhysicsVehicle) == {"autopilot"}
    assert all(hasattr(c, n) for c in (SitlVehicle, PhysicsVehicle) for n in ("radio", "mocap"))


def test_a_motor_driver_refuses_a_peer_without_the_autopilot_uplink():
    import pytest

    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.core.vehicle_side import MotorDriver, VehicleSide
    from flypend.harness.scenario import load_scenario

    with FmuPlant() as plant, pytest.raises(ValueError, match="_Arrivals takes no uplink"):
        VehicleSide(plant, load_scenario("hover", []), MotorDriver(), _Arrivals())


def test_the_vehicle_side_calls_only_the_roles_its_peer_has():
    """A peer with arrivals only gets no ticks and no heartbeat calls (and the run does not
    need them); a ticking peer gets ``k / tick_rate`` exactly, and the heartbeat hook
    once per vehicle heartbeat."""
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide
    from flypend.harness.scenario import load_scenario

    sc = load_scenario("hover", [])
    with FmuPlant() as plant:
        bare = _Arrivals()
        side = VehicleSide(plant, sc, NodeDriver(), bare)
        assert side.advance_to(1.0, bare)
        radio = [t for kind, t, _ in bare.got if kind == "radio"]
        assert radio  # the node's telemetry and heartbeats still go out
        ground = _Ground()
        side = VehicleSide(plant, sc, NodeDriver(), ground)
        side.advance_to(1.0, ground)
        assert ground.ticks == [k / 50.0 for k in range(51)]
        hb_rate = sc.vehicle.heartbeat_rate_hz
        assert ground.heartbeats == [k / hb_rate for k in range(int(hb_rate) + 1)]


def test_a_motor_driven_side_has_no_vehicle_node_and_hands_the_uplink_on():
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.core.vehicle_side import MotorDriver, VehicleSide
    from flypend.harness.live.physics import physics_scenario_values
    from flypend.harness.scenario import load_scenario

    sc = load_scenario("hover", [("uplink.loss_rate", 0.0)])
    with FmuPlant() as plant:
        ap = _Autopilot()
        side = VehicleSide(plant, sc, MotorDriver(), ap, plant_extra=physics_scenario_values(sc))
        assert side.vehicle is None and side.flying and side.inputs == (0.0,) * 4
        side.send_uplink(0.1, b"frame")
        side.advance_to(1.0, ap)
        assert [d for _, d in ap.uplink] == [b"frame"] and 0.1 < ap.uplink[0][0] < 1.0
        assert not [g for g in ap.got if g[0] == "radio"]  # no telemetry, no heartbeats
        assert len([g for g in ap.got if g[0] == "mocap"]) > 150


def test_advance_to_in_pieces_is_the_same_run():
    """The one loop may be cut anywhere (the co-simulation's progress bar, the physics'
    log rows): the events, the plant and the arrivals are the same bit for bit, and
    ``after`` sees each event time once, in order."""
    import math

    import numpy as np

    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide
    from flypend.harness.scenario import load_scenario

    sc = load_scenario("hover", [("wind.turbulence", "light")])
    with FmuPlant() as plant:
        whole = _Ground()
        side = VehicleSide(plant, sc, NodeDriver(), whole)
        times: list[float] = []
        side.advance_to(1.5, whole, times.append)
        out = side.out.copy()
        assert times == sorted(set(times)) and len(times) > 300
        cut = _Ground()
        side = VehicleSide(plant, sc, NodeDriver(), cut)
        for t in (0.3, math.nextafter(0.5, 0.0), 0.5, 0.50001, 1.0, 1.5):
            side.advance_to(t, cut)
        assert np.array_equal(side.out, out)
        assert cut.got == whole.got and cut.ticks == whole.ticks
