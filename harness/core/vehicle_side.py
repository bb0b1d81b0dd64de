"""The vehicle side of a flight, once, for every clock: plant, plant driver, motion
capture, hand, telemetry, drop and failsafe, and their event order.

:class:`VehicleSide` owns the FMU plant, the motion-capture sampler and its link end,
the three seeded emulated channels (:func:`~flypend.harness.core.wiring.scenario_channels`)
and the hand. It never reads a clock: a clock's driver calls
:meth:`VehicleSide.advance_to` (every event up to a time, the plant advanced exactly to
each one; the one loop of every clock), with extra event sources expressed through it
(the co-simulation's end and progress bar, the physics' log rows and hand trigger).

How the plant's inputs are set is a :class:`PlantDriver`, chosen at construction (no
mode flags in the event loop):

- :class:`NodeDriver`: flypend's :class:`~flypend.harness.nodes.vehicle.VehicleNode`
  turns the uplink's commands into body rates and collective thrust (the FMU's
  ``rates`` actuation) and sends telemetry and heartbeats; it flies from time 0 (the
  co-simulation);
- :class:`StandNodeDriver`: the same node on a stand, released by arming, put back by
  a disarm or touching the ground (the SITL);
- :class:`MotorDriver`: an external autopilot's four motor commands (the FMU's
  ``motors`` actuation); no vehicle node, the ground's uplink frames go to the autopilot
  (an autopilot's physics).

What leaves the vehicle side (downlink and mocap arrivals) goes to the clock driver's
:class:`Peer`; a peer may add roles, looked up once at construction, and only those are
called: :class:`Ticking` (a periodic step), :class:`HearsHeartbeats`,
:class:`AutopilotUplink` (required by :class:`MotorDriver`).

- co-simulation (:mod:`~flypend.harness.cosim.master`): the peer is the ground node on the
  same virtual clock; it ticks (the controller's command rate) and answers heartbeats;
- SITL (:mod:`~flypend.harness.live.sitl`): the peer queues the bytes for the UDP sockets;
  the clock is the wall clock or the lockstep barrier;
- a real autopilot's physics (:mod:`~flypend.harness.live.physics`): the uplink carries
  the ground's frames to the autopilot (at the uplink arrivals' place in the event
  order), the downlink the autopilot's to the ground; the clock is the autopilot's.

Event order at one time ``t`` (each periodic event at ``k / rate``, never
accumulated): the air (a new wind sample or a push edge, :mod:`~flypend.harness.nodes.wind`,
into the FMU's inputs from ``t`` on); uplink arrivals into the vehicle node (its
answers onto the downlink, then the actuator update); downlink arrivals to the peer;
mocap arrivals to the peer; a motion capture (hand, ground contact, drop, sample,
actuator update); the peer's tick; telemetry; heartbeats. (With a
:class:`MotorDriver`: uplink arrivals to the peer, no actuator updates, telemetry or
heartbeats.)

The air is the scenario's ``[wind]`` and ``[push]``
(:class:`~flypend.harness.nodes.wind.AirSchedule`, on this side's clock, seeded from the
scenario's seed); without either there are no air events and the FMU's air is off (the
paper's plant).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from flypend.fmu import spec
from flypend.harness.core.plant import COMPILED as _PLANT_C
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.wiring import (
    GROUND_SYSTEM,
    MOCAP_COMPONENT,
    MOCAP_SYSTEM,
    mocap_sampler,
    plant_values,
    scenario_channels,
)
from flypend.harness.nodes.recording import NULL_RECORDER, Recorder
from flypend.harness.nodes.sensors import adjacent
from flypend.harness.nodes.vehicle import VehicleMode, VehicleNode
from flypend.harness.nodes.wind import AIR_SPAWN_KEY, PUSH, WIND, AirSchedule
from flypend.harness.scenario import Scenario
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import SigningConfig
from flypend.link.stats import LinkStats

__all__ = [
    "AutopilotUplink",
    "Hand",
    "HandState",
    "HearsHeartbeats",
    "MotorDriver",
    "NodeDriver",
    "Peer",
    "PlantConstants",
    "PlantDriver",
    "StandNodeDriver",
    "Ticking",
    "VehicleSide",
]


@dataclass(frozen=True)
class PlantConstants:
    """The plant values the vehicle and ground sides need, read once from the
    scenario's FMU parameters (defaults: the FMU's, :mod:`flypend.fmu.spec`).

    Attributes
    ----------
    g : float
        Gravity [m/s^2] (the hover thrust per unit mass).
    L : float
        Pendulum length to the marker's centre of mass [m].
    a_max : float
        The largest mass-normalised collective thrust [m/s^2].
    """

    g: float
    L: float
    a_max: float

    @classmethod
    def of(cls, params: dict[str, Any]) -> PlantConstants:
        return cls(*(float(params.get(k, spec.default(k))) for k in ("g", "L", "a_max")))


class Peer(Protocol):
    """What is on the other side of the emulated channels, on the same clock: where the
    downlink's and the motion capture's arrivals go. Every driver's peer is one; the
    optional roles below are what a peer adds (:class:`VehicleSide` looks them up once,
    at its construction, and calls only those)."""

    def radio(self, t: float, data: bytes) -> None:
        """A downlink datagram arrived at ``t`` [s]."""

    def mocap(self, t: float, data: bytes) -> None:
        """A motion-capture datagram arrived at ``t`` [s]."""


@runtime_checkable
class Ticking(Protocol):
    """A peer with a periodic step on the vehicle side's clock (the co-simulation's
    ground node: the controller's command rate)."""

    #: Rate of :meth:`tick` [Hz]; 0: none.
    tick_rate: float

    def tick(self, t: float) -> None:
        """The peer's step at ``t = k / tick_rate`` [s] (after the capture at ``t``)."""


@runtime_checkable
class HearsHeartbeats(Protocol):
    """A peer told when the vehicle's heartbeat went out (the co-simulation's ground
    answers with its own)."""

    def heartbeat(self, t: float) -> None:
        """The vehicle's heartbeat entered the downlink at ``t`` [s]."""


@runtime_checkable
class AutopilotUplink(Protocol):
    """The peer of an external autopilot's vehicle side (:class:`MotorDriver`): the
    ground's frames that crossed the uplink go to the autopilot."""

    def autopilot(self, t: float, data: bytes) -> None:
        """An uplink frame for the autopilot arrived at ``t`` [s]."""


class HandState(enum.Enum):
    """Where the hand is with the pendulum: not armed yet, waiting to place it, holding
    it on the vehicle, or let go."""

    OFF = "off"
    WAITING = "waiting"
    HOLDING = "holding"
    RELEASED = "released"


# the members the per-capture checks compare with, as module globals: CPython 3.11
# reads an enum member through its class about 4 times slower than a global
_WAITING, _HOLDING, _RELEASED = HandState.WAITING, HandState.HOLDING, HandState.RELEASED
_OFFBOARD = VehicleMode.OFFBOARD


class Hand:
    """The hand that places the pendulum on the vehicle, holds it and lets go.

    ``place_at_s`` counts from when the hand is armed (:meth:`arm`). It lets go
    ``hold_s`` after placing it, or, with ``hold_s`` None, ``release_delay_s``
    after the ground's controller first reports balancing (:meth:`at_command`;
    only a driver that shares the ground's clock can tell, the co-simulation).

    Parameters
    ----------
    place_at_s : float
        Delay from :meth:`arm` to placing [s].
    release_delay_s : float
        Hold after the controller engages [s] (``hold_s`` None).
    hold_s : float or None
        Fixed hold after placing [s].
    """

    # state and placed read at every capture (the C loop reads them at their slots)
    __slots__ = (
        "place_at_s", "release_delay_s", "hold_s", "state", "placed", "t_place",
        "t_release", "engaged_at",
    )  # fmt: skip

    def __init__(self, place_at_s: float, release_delay_s: float, hold_s: float | None) -> None:
        self.place_at_s = place_at_s
        self.release_delay_s = release_delay_s
        self.hold_s = hold_s
        self.reset()

    def reset(self) -> None:
        self.state = HandState.OFF
        self.t_place = self.t_release = math.inf
        self.engaged_at: float | None = None

    def arm(self, t: float) -> None:
        """Start waiting to place the pendulum at ``t + place_at_s``."""
        self.state = HandState.WAITING
        self.t_place = t + self.place_at_s

    #: The pendulum is on the vehicle (HOLDING or RELEASED): a plain attribute, kept by
    #: every assignment to :attr:`state` (read at each capture).
    placed: bool

    def __setattr__(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)
        if name == "state":
            placed = value is _HOLDING or value is _RELEASED
            object.__setattr__(self, "placed", placed)


class PlantDriver(Protocol):
    """How the plant's inputs are set: one per actuation, chosen when a
    :class:`VehicleSide` is built (:class:`NodeDriver`, :class:`StandNodeDriver`,
    :class:`MotorDriver`). A driver holds no vehicle side (each call gets it), so one
    driver may serve the sides of several flights."""

    #: The vehicle node's telemetry and heartbeats go out on the downlink.
    node_traffic: bool

    def vehicle_node(self, sc: Scenario, constants: PlantConstants) -> VehicleNode | None:
        """The vehicle node this driver flies with (None: none)."""

    def check_peer(self, peer: Peer) -> None:
        """Refuse (ValueError) a peer that lacks a role this driver calls."""

    def start(self, side: VehicleSide) -> None:
        """The start state at time 0, after the first plant reset: flying or not, the
        plant's first inputs, the hand."""

    def uplink(self, side: VehicleSide, t: float, peer: Peer) -> None:
        """Take the uplink's arrivals due at ``t`` [s]."""

    def actuate(self, side: VehicleSide, t: float) -> None:
        """Set the plant's inputs after a capture or a delivery at ``t`` [s]
        (zero-order hold to the next call)."""

    def mode_changed(self, side: VehicleSide, t: float, prev: VehicleMode) -> None:
        """The vehicle node's mode left ``prev`` at ``t`` [s]."""

    def may_place(self, side: VehicleSide) -> bool:
        """The hand may place the pendulum now (its wait is over)."""

    def in_flight(self, side: VehicleSide, t: float) -> None:
        """At a capture at ``t`` [s] while flying, before the sample: the drop, and
        what this driver's vehicle side follows itself (a touchdown, the largest
        angle after the release: :meth:`VehicleSide.watch_pendulum`)."""


class NodeDriver:
    """flypend's vehicle node flies the plant (body rates [rad/s] in the body frame and
    the mass-normalised collective thrust [m/s^2], the FMU's ``rates`` actuation) from
    the uplink's commands: the co-simulation's vehicle. It starts armed (OFFBOARD as
    the scenario says), flies from time 0, and the hand is armed at time 0.

    Parameters
    ----------
    land_after_s : float or None
        Time in FAILSAFE before LAND [s]; None: the vehicle node's default.
    hb_flags : int
        Extra HEARTBEAT ``base_mode`` flags (lockstep announces HIL).
    signing : SigningConfig or None
        Signing of the vehicle's link end.
    """

    node_traffic = True
    _armed = True

    def __init__(
        self,
        *,
        land_after_s: float | None = None,
        hb_flags: int = 0,
        signing: SigningConfig | None = None,
    ) -> None:
        self.land_after_s, self.hb_flags, self.signing = land_after_s, hb_flags, signing

    def vehicle_node(self, sc: Scenario, constants: PlantConstants) -> VehicleNode:
        opts = {} if self.land_after_s is None else {"land_after_s": self.land_after_s}
        return VehicleNode(
            LinkEnd.vehicle(
                thrust_scale=ThrustScale(constants.a_max * sc.vehicle.thrust_gain),
                signing=self.signing,
            ),
            hover_thrust=constants.g,
            failsafe_timeout_s=sc.vehicle.failsafe_timeout_s,
            level_gain_per_s=sc.vehicle.level_gain_per_s,
            armed=self._armed,
            offboard=self._armed and sc.vehicle.start_offboard,
            **opts,
        )

    def check_peer(self, peer: Peer) -> None:
        pass  # the node answers on the downlink, which every peer takes

    def start(self, side: VehicleSide) -> None:
        side.flying = True
        side.inputs = (0.0, 0.0, 0.0, side.constants.g)
        side.plant.set_command(*side.inputs)
        side.hand.arm(0.0)
        if side.sc.hand.place_at_s <= 0.0:
            side.hand.state = HandState.HOLDING

    def uplink(self, side: VehicleSide, t: float, peer: Peer) -> None:
        self.deliver(side, t, side.uplink.pop_due(t))

    def deliver(self, side: VehicleSide, t: float, arrivals: Iterable[tuple[float, bytes]]) -> None:
        """Hand arrivals ``(t [s], bytes)`` to the vehicle node at ``t`` [s] (past the
        emulated uplink for direct deliveries), send its answers and actuate."""
        vehicle = side.vehicle
        for ta, data in arrivals:
            vehicle.receive(ta, data)
        if vehicle.outbox:
            for frame in vehicle.outbox:
                side.downlink.send(t, frame)
            vehicle.outbox.clear()
        if vehicle.events or vehicle.mode is not side._mode:
            side._watch_mode(t)
        self.actuate(side, t)

    def actuate(self, side: VehicleSide, t: float) -> None:
        vehicle = side.vehicle
        inputs = vehicle.command_at(t)  # (VehicleSide.advance_to spells it out)
        if inputs is None:  # the node decides, from the attitude
            iq = side._iq
            inputs = vehicle.control(t, side.out[iq : iq + 4].tolist())
        if vehicle.events or vehicle.mode is not side._mode:
            side._watch_mode(t)
        if inputs is not side.inputs and inputs != side.inputs:
            side.inputs = inputs
            side.plant.set_command(*inputs)

    def mode_changed(self, side: VehicleSide, t: float, prev: VehicleMode) -> None:
        pass  # no stand: a flight never ends early

    def may_place(self, side: VehicleSide) -> bool:
        return True

    def in_flight(self, side: VehicleSide, t: float) -> None:
        # only the drop: the ground on the same clock follows the rest
        # (VehicleSide.advance_to spells it out)
        if side.dropped_at is None and side.hand.placed and side.plant_dropped():
            side._drop(t)


class StandNodeDriver(NodeDriver):
    """:class:`NodeDriver` on a stand (the SITL): the vehicle starts disarmed, clamped at
    the start pose (the plant does not move); arming releases it (a new flight),
    disarming or touching z = 0 of O puts it back (the plant reset). The hand is armed
    on entering OFFBOARD and places the pendulum only in OFFBOARD. Parameters as
    :class:`NodeDriver`'s."""

    _armed = False

    def start(self, side: VehicleSide) -> None:
        pass  # on the stand until armed

    def mode_changed(self, side: VehicleSide, t: float, prev: VehicleMode) -> None:
        mode = side.vehicle.mode
        if prev is VehicleMode.DISARMED:
            side.flights += 1
            side.flying = True
            side._plant_t0 = t
            side.dropped_at = side.released_at = None
            side.max_angle_after_release_rad = 0.0
            side.event(t, f"flight {side.flights}: released from the stand")
        elif mode is VehicleMode.DISARMED:
            side._reset_plant(t)
            side.event(t, "back on the stand")
        if mode is VehicleMode.OFFBOARD and side.hand.state is HandState.OFF:
            side.hand.arm(t)

    def may_place(self, side: VehicleSide) -> bool:
        return side.vehicle.mode is VehicleMode.OFFBOARD

    def in_flight(self, side: VehicleSide, t: float) -> None:
        if side.out[side.ipos + 2] <= 0.0:  # z in O [m]: the ground plane
            side.vehicle.disarm(t, "touched the ground")
            side._watch_mode(t)
        else:
            side.watch_pendulum(t)


class MotorDriver:
    """An external autopilot flies the plant: four motor commands in [0, 1] (the FMU's
    ``motors`` actuation and motor order) from :meth:`set_motors`, held until the next
    call. No vehicle node (the autopilot has its own telemetry and heartbeats); the
    ground's frames that cross the uplink go to the peer's
    :meth:`AutopilotUplink.autopilot`. The plant flies from time 0 (its ground plane
    holds it) and the hand waits for :meth:`VehicleSide.arm_hand`."""

    node_traffic = False

    def vehicle_node(self, sc: Scenario, constants: PlantConstants) -> None:
        return None

    def check_peer(self, peer: Peer) -> None:
        if not isinstance(peer, AutopilotUplink):
            raise ValueError(f"{type(peer).__name__} takes no uplink frames for the autopilot")

    def start(self, side: VehicleSide) -> None:
        side.flying = True
        side.inputs = (0.0, 0.0, 0.0, 0.0)
        side.plant.set_motors(*side.inputs)

    def uplink(self, side: VehicleSide, t: float, peer: AutopilotUplink) -> None:
        for ta, data in side.uplink.pop_due(t):
            peer.autopilot(ta, data)

    def actuate(self, side: VehicleSide, t: float) -> None:
        pass  # the autopilot's motors are set at its own steps (set_motors)

    def set_motors(self, side: VehicleSide, motors: tuple[float, float, float, float]) -> None:
        """The autopilot's four motor commands in [0, 1] (the FMU's motor order)."""
        if motors != side.inputs:
            side.inputs = motors
            side.plant.set_motors(*motors)

    def mode_changed(self, side: VehicleSide, t: float, prev: VehicleMode) -> None:
        pass  # no vehicle node

    def may_place(self, side: VehicleSide) -> bool:
        return True

    def in_flight(self, side: VehicleSide, t: float) -> None:
        side.watch_pendulum(t)  # on the ground plane is no touchdown: it starts there


def _no_fast_step(plant: FmuPlant, t: float) -> None:
    """:attr:`FmuPlant.fast_step` without the C helper: nothing called (finish_step)."""
    return None


def _no_capture(end: LinkEnd, sampler: Any, t: float, out: Any, quality: int) -> None:
    """:attr:`LinkEnd.capture_kernel` without the kernel: the sampler's capture."""
    return None


class VehicleSide:
    """One vehicle's plant, motion capture, hand and channels on a driver's clock,
    its plant flown by a :class:`PlantDriver`.

    Parameters
    ----------
    plant : FmuPlant
        An FMU instance (reset here).
    scenario : Scenario
        Radio, mocap, vehicle, hand, biases and plant settings.
    driver : PlantDriver
        How the plant's inputs are set and what that brings (vehicle node traffic,
        stand, start state): :class:`NodeDriver` (co-simulation),
        :class:`StandNodeDriver` (SITL), :class:`MotorDriver` (an external autopilot).
    peer : Peer
        The kind of peer the clock's driver will pass to :meth:`advance_to` (looked
        at here, not kept): a :class:`Ticking` peer gets its ticks, a
        :class:`HearsHeartbeats` one the vehicle's heartbeats; the driver may require
        a role (:meth:`PlantDriver.check_peer`).
    hand_hold_s : float or None
        See :class:`Hand`.
    terminate_on_drop : bool or None
        Force the FMU's ``terminate_on_drop``; None: the scenario's.
    mocap_capacity : int or None
        Samples per pre-drawn noise block (a new block follows from the next seed);
        None: one block for ``scenario.duration_s``.
    mocap_signing : SigningConfig or None
        Signing of the motion-capture source's link end.
    plant_extra : mapping or None
        FMU parameter and start values on top of the scenario's (by FMU name; e.g.
        the actuation and a start on the ground).
    """

    # every attribute in a slot, no __dict__: the C loop (_cplant.advance) reads and
    # writes its per-event state at the slots' offsets, and CPython 3.11 reads a slot
    # fast (it does not specialise a __dict__ beside __slots__)
    __slots__ = (
        # per event or capture (the C loop's)
        "flying", "_plant_t0", "plant_steps", "held", "dropped_at", "_outv",
        "_samples_left", "inputs", "_mode", "recorder", "_ird",
        # the rest
        "driver", "plant", "sc", "_params", "_starts", "constants", "uplink", "downlink",
        "mocap_ch", "vehicle", "_uplink_rx", "mocap_end", "_ccapture", "idx", "_capacity",
        "_noise_seeds", "sampler", "ipos", "_ivel", "_iq", "_iomega", "ir", "_itip",
        "_records", "hand", "_peer_hears_heartbeats", "_rates", "_k", "_t_ev", "events",
        "flights", "max_angle_after_release_rad", "released_at", "air", "out",
        "__weakref__",
    )  # fmt: skip

    def __init__(
        self,
        plant: FmuPlant,
        scenario: Scenario,
        driver: PlantDriver,
        peer: Peer,
        *,
        hand_hold_s: float | None = None,
        terminate_on_drop: bool | None = None,
        mocap_capacity: int | None = None,
        mocap_signing: SigningConfig | None = None,
        plant_extra: dict[str, Any] | None = None,
    ) -> None:
        driver.check_peer(peer)
        self.driver = driver
        sc = scenario
        self.plant, self.sc = plant, sc
        params, self._starts = plant_values(sc)
        for name, value in (plant_extra or {}).items():
            is_param = spec.BY_NAME[name].causality == "parameter"
            (params if is_param else self._starts)[name] = value
        if terminate_on_drop is not None:
            params["terminate_on_drop"] = terminate_on_drop
        self._params = params
        self.constants = k = PlantConstants.of(params)
        self.uplink, self.downlink, self.mocap_ch, noise_seed = scenario_channels(sc)
        #: The vehicle node (None with a :class:`MotorDriver`).
        self.vehicle = driver.vehicle_node(sc, k)
        self._uplink_rx = self.vehicle.link.stats if self.vehicle is not None else LinkStats()
        self.mocap_end = LinkEnd.mocap(
            system_id=MOCAP_SYSTEM,
            component_id=MOCAP_COMPONENT,
            peer_system=GROUND_SYSTEM,
            signing=mocap_signing,
        )
        #: The mocap end's one C call of sampler and pack (None: the sampler's capture)
        self._ccapture = self.mocap_end.capture_kernel
        idx = {name: i for i, name in enumerate(plant.output_names)}
        self.idx = idx
        if mocap_capacity is None:
            mocap_capacity = int(math.ceil(sc.duration_s * sc.mocap.rate_hz)) + 2
        self._capacity = self._samples_left = mocap_capacity
        self._noise_seeds = np.random.SeedSequence(noise_seed)
        self.sampler = mocap_sampler(sc, idx, noise_seed, mocap_capacity)
        #: Index of x in the plant outputs (y, z follow), and of r (s follows).
        self.ipos = adjacent(idx, ("x", "y", "z"))
        self._ivel = adjacent(idx, ("vx", "vy", "vz"))
        self._iq = adjacent(idx, ("qw", "qx", "qy", "qz"))
        self._iomega = adjacent(idx, ("omega_x", "omega_y", "omega_z"))
        self.ir = adjacent(idx, ("r", "s"))
        self._ird = adjacent(idx, ("r_dot", "s_dot"))
        self._itip = adjacent(idx, ("tip_x", "tip_y", "tip_z"))
        #: Where the vehicle side's truth, events and link counters are recorded
        #: (:mod:`flypend.harness.nodes.recording`); set it before the first event.
        self.recorder: Recorder = NULL_RECORDER
        self._records = 0
        #: Plant steps taken (:meth:`step_plant` calls that moved the FMU).
        self.plant_steps = 0
        self.hand = Hand(sc.hand.place_at_s, sc.hand.release_delay_s, hand_hold_s)
        tick_rate = peer.tick_rate if isinstance(peer, Ticking) else 0.0
        self._peer_hears_heartbeats = isinstance(peer, HearsHeartbeats)
        rates = [sc.mocap.rate_hz, tick_rate, sc.vehicle.telemetry_rate_hz]
        self._rates = rates + [sc.vehicle.heartbeat_rate_hz]
        self._k = [0, 0, 0, 0]
        node = 0.0 if driver.node_traffic else math.inf  # an autopilot has its own
        self._t_ev = [0.0, 0.0 if tick_rate > 0 else math.inf, node, node]
        self.events: list[tuple[float, str]] = []
        self.flights = 0
        self.max_angle_after_release_rad = 0.0
        self._mode = self.vehicle.mode if self.vehicle is not None else None
        self.dropped_at: float | None = None
        self.released_at: float | None = None
        self.air = self._air_schedule(params)
        if self.air is not None and self.air.has_events:
            # one more event source, in a subclass: a run without it pays nothing (and no
            # bound method stored on the instance, a reference cycle)
            self.__class__ = _AirVehicleSide
        self._reset_plant(0.0)
        driver.start(self)

    # --- state -----------------------------------------------------------------------

    def _air_schedule(self, params: dict[str, Any]) -> AirSchedule | None:
        sc = self.sc
        if sc.wind is None and sc.push is None:
            return None
        return AirSchedule(
            sc.wind,
            sc.push,
            seed=np.random.SeedSequence(sc.seed, spawn_key=(AIR_SPAWN_KEY,)),
            height_m=float(sc.controller.setpoint[2]),
            pendulum_length=float(params.get("pendulum_length", spec.default("pendulum_length"))),
        )

    def _apply_air(self, what: int = WIND | PUSH) -> None:
        air = self.air
        if what & WIND:
            self.plant.set_wind(*air.wind)
        if what & PUSH:
            pole, height, vehicle = air.push
            self.plant.set_push(pole, height, vehicle)

    def _reset_plant(self, t: float) -> None:
        self.plant.reset(self._params, self._starts)
        if self.air is not None:
            self._apply_air()
        self.plant.set_held(True)
        self.out = self.plant.read()
        # the plant's one output array (read() returns it on every call, step_read fills
        # it in place): a view of it once, cheap to index and to pass to C
        self._outv = memoryview(self.out)
        self.flying = False
        self.held = True
        self._plant_t0 = t
        self.hand.reset()
        self.inputs = (math.nan,) * 4

    @property
    def on_vehicle(self) -> bool:
        """The pendulum is on the vehicle (placed by the hand)."""
        return self.hand.placed

    @property
    def dropped(self) -> bool:
        return self.dropped_at is not None

    def event(self, t: float, text: str) -> None:
        """Note ``text`` at time ``t`` [s] in :attr:`events` and the recorder."""
        self.events.append((t, text))
        self.recorder.event(t, text)

    def _watch_mode(self, t: float) -> None:
        node_events = self.vehicle.events
        if node_events:
            for te, text in node_events:
                self.event(te, f"vehicle: {text}")
            node_events.clear()
        mode = self.vehicle.mode
        if mode is self._mode:
            return
        prev, self._mode = self._mode, mode
        self.driver.mode_changed(self, t, prev)

    def arm_hand(self, t: float) -> None:
        """Start the hand's wait to place the pendulum (``place_at_s`` from ``t``),
        once; an external autopilot's driver calls it (steady hover, or asked; the
        node drivers arm the hand themselves)."""
        if self.hand.state is HandState.OFF:
            self.hand.arm(t)
            self.event(t, "hand: ready to place the pendulum")

    def _release(self, t: float) -> None:
        self.hand.state = HandState.RELEASED
        self.plant.set_held(False)
        self.held = False
        self.released_at = t
        self.event(t, "hand: released the pendulum")

    def _hand_at_capture(self, t: float) -> None:
        hand = self.hand
        if hand.state is _WAITING and t >= hand.t_place:
            if not self.driver.may_place(self):
                return
            hand.state = HandState.HOLDING
            if hand.hold_s is not None:
                hand.t_release = t + hand.hold_s
                self.event(t, "hand: placed the pendulum")
        elif hand.state is _HOLDING and t >= hand.t_release:
            self._release(t)

    def at_command(self, t: float, balancing: bool) -> None:
        """The ground's controller state at its tick ``t`` (a hand without a fixed hold
        lets go ``release_delay_s`` after it first balances)."""
        hand = self.hand
        if hand.hold_s is None and hand.state is _HOLDING and balancing:
            if hand.engaged_at is None:
                hand.engaged_at = t
            if t - hand.engaged_at >= hand.release_delay_s:
                self._release(t)

    # --- the event loop --------------------------------------------------------------

    def next_time(self) -> float:
        """Time [s] of the next periodic event or link arrival."""
        ev = self._t_ev
        return min(
            ev[0], ev[1], ev[2], ev[3],
            self.uplink.next_t, self.downlink.next_t, self.mocap_ch.next_t,
        )  # fmt: skip

    def step_plant(self, t: float) -> bool:
        """Advance the plant to ``t`` [s]; False if it terminated (pendulum dropped
        with ``terminate_on_drop``), with :attr:`dropped_at` set."""
        if not self.flying:
            return True
        plant = self.plant
        tp = t - self._plant_t0
        fast = plant.fast_step or _no_fast_step  # self.out is the array it reads into
        r = fast(plant, tp)  # False: not after the plant's time; None: not called
        if r is not False and (r is not None or tp > plant.time):
            self.plant_steps += 1
            if r is not True and not plant.finish_step(r, tp):
                self._drop(plant.time + self._plant_t0)
                return False
        return True

    def plant_dropped(self) -> bool:
        """The FMU's latched drop flag, read only when it can be set: the FMU drops only
        a free pendulum (not held) and then freezes it (r_dot = s_dot = 0), so a held or
        a moving one has not dropped, and the FMU need not be asked."""
        if self.held:
            return False
        out, ird = self._outv, self._ird
        return out[ird] == 0.0 and out[ird + 1] == 0.0 and self.plant.dropped

    def watch_pendulum(self, t: float) -> None:
        """At a capture at ``t`` [s] in flight: note a drop once, and without one the
        largest pendulum angle since the release (:attr:`max_angle_after_release_rad`,
        asin of the pendulum's offset (r, s) over L)."""
        if self.dropped_at is None and self.hand.placed:
            if self.plant_dropped():
                self._drop(t)
            elif self.released_at is not None:
                out, ir = self.out, self.ir
                r, s = out[ir], out[ir + 1]
                ang = math.asin(min(1.0, math.hypot(r, s) / self.constants.L))
                if ang > self.max_angle_after_release_rad:
                    self.max_angle_after_release_rad = ang

    def _drop(self, t: float) -> None:
        if self.dropped_at is None:
            self.dropped_at = t
            self.event(t, "plant: pendulum dropped")

    def send_uplink(self, t: float, data: bytes) -> None:
        """Bytes from the ground enter the emulated uplink at ``t`` [s]."""
        self.uplink.send(t, data)

    def advance_to(
        self, t_until: float, peer: Peer, after: Callable[[float], None] | None = None
    ) -> bool:
        """Run every event with time <= ``t_until`` [s] in time order, the plant
        advanced to each event's time first (:meth:`step_plant`, :meth:`events_at`);
        ``after(t)`` after the events at each time ``t``. The one loop of every clock:
        the co-simulation, the SITL and an autopilot's physics.

        The plant is left at the last event's time (the next call or
        :meth:`step_plant` catches up). Returns False if the plant terminated (with
        ``terminate_on_drop``; :attr:`dropped_at` set, the events at that time not
        run), else True.

        Where compiled, the loop runs in C (``_cplant.advance``, the same events, order
        and floats; this loop is its twin and the fallback).
        """
        if _cloop is not None:
            done = _cloop(self, t_until, peer, after)  # None: not taken (nothing run)
            if done is not None:
                return done
        # next_time, step_plant and events_at inline (the same order; state in locals,
        # no frame per event time): _AirVehicleSide, with one more event source, runs
        # them as methods
        ev, k = self._t_ev, self._k
        rate0 = self._rates[0]
        # the next capture, and the next of the tick, telemetry and heartbeat (_periodic)
        e0, ep = ev[0], min(ev[1], ev[2], ev[3])
        up, down, mc = self.uplink, self.downlink, self.mocap_ch
        plant = self.plant
        # C: True when stepped and read, False when not after the plant's time, else
        # what finish_step takes
        fast = plant.fast_step or _no_fast_step
        driver = self.driver
        uplink, radio, mocap = driver.uplink, peer.radio, peer.mocap
        in_flight, actuate, periodic = driver.in_flight, driver.actuate, self._periodic
        hand, sampler, end = self.hand, self.sampler, self.mocap_end
        cap = self._ccapture or _no_capture
        # NodeDriver's own in_flight and actuate run inline (the same steps), a
        # driver's overrides as methods
        drive = type(driver)
        node_drop = drive.in_flight is NodeDriver.in_flight
        node_actuate = drive.actuate is NodeDriver.actuate
        vehicle = self.vehicle
        while True:
            # min(e0, ep, tu, down.next_t, mc.next_t), as min compares (no call)
            tu = up.next_t
            t = ep if ep < e0 else e0
            if tu < t:
                t = tu
            tn = down.next_t
            if tn < t:
                t = tn
            tn = mc.next_t
            if tn < t:
                t = tn
            if t > t_until:
                return True
            if self.flying:
                tp = t - self._plant_t0
                r = fast(plant, tp)  # False: not after the plant's time; None: not called
                if r is not False and (r is not None or tp > plant.time):
                    self.plant_steps += 1
                    if r is not True and not plant.finish_step(r, tp):
                        self._drop(plant.time + self._plant_t0)
                        return False
            if tu <= t:
                uplink(self, t, peer)
            if down.next_t <= t:
                for ta, data in down.pop_due(t):
                    radio(ta, data)
            if mc.next_t <= t:
                for ta, data in mc.pop_due(t):
                    mocap(ta, data)
            if t == e0:  # _capture inline
                state = hand.state
                if state is _WAITING or state is _HOLDING:
                    self._hand_at_capture(t)
                if not self.flying:
                    pass
                elif not node_drop:
                    in_flight(self, t)
                elif not self.held and self.dropped_at is None and hand.placed:
                    # NodeDriver.in_flight spelled out (the test of this loop runs both)
                    out, ird = self._outv, self._ird
                    if out[ird] == 0.0 and out[ird + 1] == 0.0 and plant.dropped:
                        self._drop(t)
                out = self._outv
                if self._samples_left == 0:
                    sampler.reset(self._noise_seeds.spawn(1)[0])
                    self._samples_left = self._capacity
                self._samples_left -= 1
                quality = 255 if self.dropped_at is None and hand.placed else 0
                data = cap(end, sampler, t, out, quality)  # (time_usec round(t * 1e6))
                if data is None:
                    data = sampler.capture(out, end, round(t * 1e6), quality)
                mc.send(t, data, 2)
                if not node_actuate:
                    actuate(self, t)
                else:  # NodeDriver.actuate spelled out (command_at's fresh command)
                    inputs = vehicle.command
                    if (
                        inputs is None
                        or vehicle.mode is not _OFFBOARD
                        or not t - vehicle.last_command_t <= vehicle.failsafe_timeout_s
                    ):
                        iq = self._iq
                        inputs = vehicle.control(t, self.out[iq : iq + 4].tolist())
                    if vehicle.events or vehicle.mode is not self._mode:
                        self._watch_mode(t)
                    if inputs is not self.inputs and inputs != self.inputs:
                        self.inputs = inputs
                        plant.set_command(*inputs)
                if t >= self.recorder.next_vehicle_t:
                    self._record(t)
                k0 = k[0] + 1
                k[0] = k0
                ev[0] = e0 = k0 / rate0
            if t == ep:  # t is at most each of the three: equal to one of them
                periodic(t, peer)
                ep = ev[1]  # min(ev[1], ev[2], ev[3]), as min compares
                if ev[2] < ep:
                    ep = ev[2]
                if ev[3] < ep:
                    ep = ev[3]
            if after is not None:
                after(t)

    # --- what the C loop (_cplant.advance) calls back in Python --------------------------

    def _plant_rest(self, r: tuple[int, int] | None, tp: float) -> bool:
        """The plant step to ``tp`` [s] on the plant's clock after its C step gave
        ``r`` (None: not called; else both FMI statuses): :meth:`step_plant`'s rest
        (False: terminated, :attr:`dropped_at` set)."""
        plant = self.plant
        if r is not None or tp > plant.time:
            self.plant_steps += 1
            if not plant.finish_step(r, tp):
                self._drop(plant.time + self._plant_t0)
                return False
        return True

    def _new_noise_block(self) -> None:
        """The sampler's next block of pre-drawn noise (from the next seed)."""
        self.sampler.reset(self._noise_seeds.spawn(1)[0])
        self._samples_left = self._capacity

    def _node_control(self, t: float) -> tuple[float, float, float, float]:
        """The vehicle node's own inputs at ``t`` [s] from the attitude (no fresh
        command): body rates [rad/s] and collective thrust [m/s^2]."""
        iq = self._iq
        return self.vehicle.control(t, self.out[iq : iq + 4].tolist())

    def _periodic(self, t: float, peer: Peer) -> None:
        """The events at ``t`` [s] after the capture: the tick, telemetry, heartbeats
        (the C loop runs the tick inline, the same steps)."""
        ev, k, rates = self._t_ev, self._k, self._rates
        if t == ev[1]:
            peer.tick(t)  # a Ticking peer (else ev[1] is inf)
            k[1] += 1
            ev[1] = k[1] / rates[1]
        if t == ev[2]:  # telemetry and heartbeats: only with a vehicle node
            self._telemetry(t)
        if t == ev[3]:
            self._heartbeat(t, peer)

    def _telemetry(self, t: float) -> None:
        """The vehicle node's telemetry at ``t`` [s] onto the downlink (from the plant's
        attitude, body rates, position and velocity)."""
        v = self.out.tolist()
        ip, iv, iw, iq = self.ipos, self._ivel, self._iomega, self._iq
        for frame in self.vehicle.telemetry(
            t,
            tuple(v[iq : iq + 4]),
            tuple(v[iw : iw + 3]),
            tuple(v[ip : ip + 3]),
            tuple(v[iv : iv + 3]),
        ):
            self.downlink.send(t, frame)
        k = self._k
        k[2] += 1
        self._t_ev[2] = k[2] / self._rates[2]

    def _heartbeat(self, t: float, peer: Peer) -> None:
        """The vehicle node's heartbeat at ``t`` [s] onto the downlink."""
        self.downlink.send(t, self.vehicle.heartbeat(self.driver.hb_flags))
        if self._peer_hears_heartbeats:
            peer.heartbeat(t)
        k = self._k
        k[3] += 1
        self._t_ev[3] = k[3] / self._rates[3]

    def events_at(self, t: float, peer: Peer) -> None:
        """Run every event due at ``t`` [s] (the plant is at ``t``), in the order of
        the module doc; arrivals for the ground side go to ``peer``."""
        if self.uplink.next_t <= t:
            self.driver.uplink(self, t, peer)
        if self.downlink.next_t <= t:
            for ta, data in self.downlink.pop_due(t):
                peer.radio(ta, data)
        if self.mocap_ch.next_t <= t:
            for ta, data in self.mocap_ch.pop_due(t):
                peer.mocap(ta, data)
        ev, k, rates = self._t_ev, self._k, self._rates
        if t == ev[0]:
            self._capture(t)
            k[0] += 1
            ev[0] = k[0] / rates[0]
        if t == ev[1] or t == ev[2] or t == ev[3]:
            self._periodic(t, peer)

    def _capture(self, t: float) -> None:
        """The motion capture at ``t`` [s] (hand, drop, sample, actuator update);
        :meth:`advance_to` runs it inline (the same steps)."""
        hand = self.hand
        state = hand.state
        if state is _WAITING or state is _HOLDING:
            self._hand_at_capture(t)
        if self.flying:
            self.driver.in_flight(self, t)
        out = self._outv  # self.out's buffer (the C kernel reads a memoryview fastest)
        if self._samples_left == 0:
            self.sampler.reset(self._noise_seeds.spawn(1)[0])
            self._samples_left = self._capacity
        self._samples_left -= 1
        quality = 255 if self.dropped_at is None and hand.placed else 0
        # one datagram per capture, as a mocap system sends a frame: the controller
        # never sees the pose without its marker; in one C call where compiled (its
        # time_usec round(t * 1e6))
        cap = self._ccapture
        data = cap(self.mocap_end, self.sampler, t, out, quality) if cap is not None else None
        if data is None:
            data = self.sampler.capture(out, self.mocap_end, round(t * 1e6), quality)
        self.mocap_ch.send(t, data, 2)  # 2 frames, for the channel's counters
        self.driver.actuate(self, t)
        if t >= self.recorder.next_vehicle_t:
            self._record(t)

    def _record(self, t: float) -> None:
        """The plant's truth, the applied inputs and the link counters to the recorder."""
        v = self.out.tolist()
        ip, iq, ir, it = self.ipos, self._iq, self.ir, self._itip
        r, s = v[ir], v[ir + 1]
        L = self.constants.L
        zeta = math.sqrt(max(L * L - r * r - s * s, 0.0))
        rec = self.recorder
        pose = (*v[ip : ip + 3], *v[iq : iq + 4])
        rec.vehicle(t, (*pose, r, s, zeta, *v[it : it + 3], *self.inputs))
        self._records += 1
        if self._records % rec.link_every:
            return
        rx = self._uplink_rx
        lost = self.uplink.stats.lost
        rec.link(t, "uplink", {"lost": lost, "rejected": rx.rejected + rx.corrupted})
        rec.link(t, "downlink", {"lost": self.downlink.stats.lost})
        rec.link(t, "mocap", {"lost": self.mocap_ch.stats.lost})


class _AirVehicleSide(VehicleSide):
    """A :class:`VehicleSide` whose air changes the FMU's inputs over time (turbulence,
    gusts, a push): its events come first at their time (module doc)."""

    __slots__ = ()  # (VehicleSide's layout: the class is assigned in its __init__)
    air: AirSchedule

    def next_time(self) -> float:
        return min(VehicleSide.next_time(self), self.air.next_time())

    def advance_to(
        self, t_until: float, peer: Peer, after: Callable[[float], None] | None = None
    ) -> bool:
        while True:
            t = self.next_time()
            if t > t_until:
                return True
            if not self.step_plant(t):
                return False
            self.events_at(t, peer)
            if after is not None:
                after(t)

    def events_at(self, t: float, peer: Peer) -> None:
        if self.air.next_time() <= t:
            what = self.air.advance(t)
            if what:
                self._apply_air(what)
                self.out = self.plant.read()  # the outputs (accelerometer) with the new inputs
        VehicleSide.events_at(self, t, peer)


#: The C event loop (``_cplant.advance``; None: the Python loop), off with the plant's C
#: step (``FLYPEND_NO_C_KERNELS``)
_cloop = None
if _PLANT_C:
    from flypend.harness.core import _cplant

    _cloop = _cplant.advance
    _cplant.bind_loop(_WAITING, _HOLDING, _OFFBOARD, NodeDriver, VehicleSide, FmuPlant)
