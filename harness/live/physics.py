"""The FMU as the physics of a real autopilot's SITL: ArduPilot's JSON back-end and
PX4's simulator API.

A real ArduCopter (``arducopter --model JSON:127.0.0.1``) or PX4 runs its own
estimator, rate controllers and mixer; the FMU in ``motors`` actuation is its vehicle.
The vehicle side is the project's one core,
:class:`~flypend.harness.core.vehicle_side.VehicleSide` flown by a
:class:`~flypend.harness.core.vehicle_side.MotorDriver` (the autopilot's four motor
commands; motion capture through the seeded radio model, hand, drop); this module adds
what the autopilot needs:

- :class:`PhysicsVehicle` (no sockets, no clock): one physics step per step of the
  autopilot's clock (ArduPilot: per servo frame, ``1 / frame_rate`` s, lockstep by
  construction, ArduPilot waits for each reply; PX4: per HIL_SENSOR step, lockstep on
  its HIL_ACTUATOR_CONTROLS), the IMU and pose for the reply, the hand's steady-hover
  trigger, and a 50 Hz time series with the columns of ``flypend run``; a restarted
  autopilot starts a new flight and the earlier ones are kept.
- :class:`ArduPilotServer`: UDP 127.0.0.1:9002 (servo packets in, JSON out;
  :mod:`flypend.link.ardupilot_json`) and the motion-capture port.
- :class:`Px4Server`: TCP 4560, PX4's ``simulator_mavlink`` (:mod:`flypend.link.px4_sim`),
  and the motion-capture port.
- :class:`AutopilotRelay`: the ground's radio port (UDP 14550) to the autopilot's
  MAVLink port (ArduCopter's SERIAL0 on TCP 5760, PX4's offboard link on UDP 14540),
  every frame through the vehicle side's seeded uplink and downlink on the autopilot's
  clock; either server carries it.

Whom the ports answer (:mod:`flypend.link.peer`, the rule of every server here):

- **JSON port.** Locked to the first sender of a servo packet that passes every
  check (layout, magic, a frame rate of 50 Hz to 10 kHz); anyone else is refused and
  counted by reason, never stepped and never answered, while that sender is heard
  (3 s). A ``frame_count`` that goes back restarts the flight only from it; a new
  sender after its silence is a new flight (a restarted ArduPilot sends from a new
  port). Its datagrams have a socket of their own (the peer's lane,
  :class:`flypend.link.transport.UdpTransport`), so a junk flood on the port neither
  drops nor delays them.
- **PX4 port.** The first TCP client that speaks PX4's simulator protocol is PX4
  (:class:`flypend.link.px4_sim.SimulatorHello`); silent clients wait beside it and
  are closed after 10 s, later ones at once.
- **Radio port.** As the mocap port (below), and never to the autopilot's own system
  (:class:`AutopilotRelay`); the autopilot port is a client connection.
- **Mocap port.** The ground's (``flypend control --mocap udpout:...``): MAVLink 2
  frames with good CRCs, signed with ``signing_key`` when one is set (the key
  semantics of ``flypend sitl --signing-key``; the capture is then signed too),
  locked to the first verified sender while it is heard. Only that sender may ask
  for the pendulum.

Hand: once the vehicle has held the scenario's set-point height within
``steady_tol_m`` at a speed below ``steady_speed_mps`` for ``steady_s``, or when the
ground asks for it (a COMMAND_LONG ``MAV_CMD_USER_1`` = 31010 to the mocap port), the
hand places the pendulum and holds it for ``hand_hold_s``, then lets go.

How a run ends (:class:`ServeEnd`, :data:`EXIT_CODES`): the simulated duration, a stop
request (a signal), the autopilot's connection closed (PX4), the plant failed, the
autopilot's MAVLink port failed.
"""

from __future__ import annotations

import math
import select
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from flypend.harness import results
from flypend.harness.core.flight_log import (
    VEHICLE_COLUMNS,
    flight_summary,
    pendulum_height,
    write_run_dir,
)
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import HandState, MotorDriver, VehicleSide
from flypend.harness.core.wiring import signing_config
from flypend.harness.nodes.sensors import adjacent
from flypend.harness.scenario import Scenario
from flypend.link import ardupilot_json as aj
from flypend.link.framing import (
    MSGID_ATT_POS_MOCAP,
    MSGID_COMMAND_LONG,
    command_long_commands,
    frame_msgid,
    frame_stamp_s,
)
from flypend.link.messages import MAV_CMD_PLACE_PENDULUM
from flypend.link.peer import DEFAULT_PEER_TIMEOUT_S, FrameCheck, PeerGate
from flypend.link.radio import VirtualChannel, channel_record
from flypend.link.relay import FrameFeed
from flypend.link.transport import (
    FDS_CHANGES,
    SERVER_RCVBUF,
    TcpServer,
    Transport,
    UdpPort,
    UdpPorts,
    open_autopilot_port,
)
from flypend.link.vehicle_status import mode_name

__all__ = [
    "AutopilotModes",
    "AutopilotRelay",
    "ArduPilotServer",
    "RelayFailed",
    "EXIT_CODES",
    "GroundTicks",
    "MIN_MAX_SPEED",
    "Px4Server",
    "PhysicsOptions",
    "PhysicsVehicle",
    "ServeEnd",
]

#: Exit code of ``flypend physics`` for each way a run ends (:class:`ServeEnd`).
EXIT_CODES = {
    "duration": 0,  # the simulated --duration
    "stopped": 0,  # SIGINT or SIGTERM
    "autopilot_left": 3,  # PX4 closed or broke its connection
    "plant_failed": 4,  # the FMU failed or its state went non-finite
    "autopilot_port_failed": 5,  # the autopilot's MAVLink port (--autopilot-port) failed
}

#: Smallest ``max_speed`` of :class:`Px4Server` (simulated seconds per wall second).
#: Assumed: at 1/100 of real time a 60 s flight takes 100 minutes.
MIN_MAX_SPEED = 0.01

#: Datagrams handled per port before the loop looks at the others (the peer's first).
_BATCH = 64

#: Normal draws of the PX4 sensor noise taken at once (ten a step).
_NOISE_BLOCK = 2560
#: The file descriptors of a port that has none (never modified).
_NO_FDS: list[int] = []
#: The plant driver of every flight here (it holds no state).
_MOTORS = MotorDriver()
_DUPLICATE, _RESET = aj.FrameKind.DUPLICATE, aj.FrameKind.RESET
_OFF = HandState.OFF
_PACK_C = aj.pack_state_at_c
_SERVO_C, _KINDS = aj.servo_motors_c, aj.SERVO_KINDS
_select = select.select
_U64_AT = struct.Struct("<Q").unpack_from
#: ATT_POS_MOCAP's id in a MAVLink 2 header: three bytes, little endian.
_MOCAP_ID = tuple(MSGID_ATT_POS_MOCAP.to_bytes(3, "little"))


def _pose_stamp_s(d: bytes) -> float | None:
    """``frame_stamp_s(d)`` if ``d`` is an ATT_POS_MOCAP frame (``frame_msgid``), else
    None; a MAVLink 2 frame whose stamp is not cut read here at once (the capture's)."""
    if d[0] == 0xFD and len(d) >= 18 and d[1] >= 8 and (d[7], d[8], d[9]) == _MOCAP_ID:
        return _U64_AT(d, 10)[0] * 1e-6
    return frame_stamp_s(d) if frame_msgid(d) == MSGID_ATT_POS_MOCAP else None


def _fds_timed(port: object) -> bool:
    """``port.fds_timed()`` where it has one (the transports of
    :data:`flypend.link.transport.FDS_CHANGES`), else True: its ``fds()`` is asked
    every time."""
    timed = getattr(port, "fds_timed", None)
    return True if timed is None else timed()


def _hit(fds: Sequence[int], ready: Sequence[int]) -> bool:
    """One of ``fds`` is in ``ready`` (what ``select`` returned)."""
    for fd in fds:
        if fd in ready:
            return True
    return False


@dataclass(frozen=True)
class ServeEnd:
    """How a back-end's ``serve`` ended: ``reason`` (a key of :data:`EXIT_CODES`) and
    a one-line ``text``."""

    reason: str
    text: str

    @property
    def code(self) -> int:
        """The exit code of ``flypend physics``."""
        return EXIT_CODES[self.reason]


@dataclass(frozen=True)
class PhysicsOptions:
    """How the physics back-end behaves beyond the scenario.

    Attributes
    ----------
    steady_s : float
        Time at the set-point height before the hand places the pendulum [s] (assumed).
    steady_tol_m : float
        Largest height error from the set point counted as steady [m] (assumed).
    steady_speed_mps : float
        Largest speed counted as steady [m/s] (assumed).
    hand_hold_s : float or None
        How long the hand holds the placed pendulum [s]; None: the controller's
        ``engage_hold_time`` + ``hand.release_delay_s`` + 0.1 s (as ``flypend sitl``).
    log_rate_hz : float
        Rate of the time-series rows [Hz] of simulated time (the controller's rate).
    block_s : float
        The time series grows by this much simulated time when full [s].
    signing_key : bytes or None
        MAVLink 2 signing key of the mocap port (as ``flypend sitl``'s): what the
        ground sends must be signed with it, and the capture is.
    peer_timeout_s : float
        Wall time after a port's peer was last heard from which another sender may
        take the port [s] (:mod:`flypend.link.peer`).
    pose_port : int or None
        A second port with the same motion capture, its own peer and the mocap port's
        rules and key (``flypend forward-pose`` beside ``flypend control``); None: none.
    """

    steady_s: float = 2.0
    steady_tol_m: float = 0.1
    steady_speed_mps: float = 0.2
    hand_hold_s: float | None = None
    log_rate_hz: float = 50.0
    block_s: float = 60.0
    signing_key: bytes | None = field(default=None, repr=False)
    peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S
    pose_port: int | None = None

    def __post_init__(self) -> None:
        for name in (
            "steady_s", "steady_tol_m", "steady_speed_mps", "log_rate_hz", "peer_timeout_s",
        ):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.hand_hold_s is not None and not self.hand_hold_s >= 0:
            raise ValueError(f"hand_hold_s must be >= 0, got {self.hand_hold_s}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")


def physics_scenario_values(sc: Scenario) -> dict[str, Any]:
    """FMU values an external autopilot's plant needs on top of the scenario: motor
    actuation, starting at rest on the ground plane below the set point."""
    x, y, _ = sc.controller.setpoint
    ground = float(sc.plant.get("ground_z", 0.0))
    return {"actuation": "motors", "x": float(x), "y": float(y), "z": ground}


class PhysicsVehicle:
    """The plant flown by an external autopilot, on the autopilot's clock.

    Parameters
    ----------
    plant : FmuPlant
        An FMU instance (reset here), ``motors`` actuation.
    scenario : Scenario
        Mocap, radio, hand and plant settings (its ``plant`` table may choose the
        airframe's parameters).
    options : PhysicsOptions
    airframe : mapping or None
        FMU parameters of the airframe under the scenario's (e.g.
        ``flypend.fmu.spec.AIRFRAMES["px4_iris"]``); None: the FMU's defaults.
    columns : sequence of str or None
        Time-series columns, a superset of the ones filled here (those of ``flypend
        run``, for its figures; the others stay NaN); None: only those filled.
    """

    def __init__(
        self,
        plant: FmuPlant,
        scenario: Scenario,
        options: PhysicsOptions,
        airframe: dict[str, Any] | None = None,
        columns: Sequence[str] | None = None,
    ) -> None:
        self.plant, self.sc, self.options = plant, scenario, options
        cols = tuple(columns) if columns is not None else VEHICLE_COLUMNS
        missing = [c for c in VEHICLE_COLUMNS if c not in cols]
        if missing:
            raise ValueError(f"the time series needs the columns {missing}")
        self.columns = cols
        self.airframe = dict(airframe or {})
        hold = options.hand_hold_s
        if hold is None:
            hold = scenario.controller.modes.engage_hold_time + scenario.hand.release_delay_s + 0.1
        self.hand_hold_s = float(hold)
        self._rows = int(math.ceil(options.block_s * options.log_rate_hz))
        self.mocap_out: list[bytes] = []
        self._for_autopilot: list[tuple[float, bytes]] = []  # uplink arrivals, not yet sent
        self._for_ground: list[tuple[float, bytes]] = []  # downlink arrivals, not yet sent
        self.restarts = 0
        self.earlier: list[_Flight] = []
        """The flights before the last restart, oldest first."""
        self._new_side()

    def _new_side(self) -> None:
        sc = self.sc
        self.side = side = VehicleSide(
            self.plant,
            sc,
            _MOTORS,
            self,
            hand_hold_s=self.hand_hold_s,
            terminate_on_drop=False,
            mocap_capacity=12_000,
            plant_extra={**self.airframe, **physics_scenario_values(sc)},
            mocap_signing=signing_config(self.options.signing_key, 1),
        )
        side.hand.place_at_s = 0.0
        self.t = 0.0
        self.idx = idx = side.idx
        #: Where :meth:`imu_and_pose`'s vectors start in the plant outputs (gyro,
        #: accelerometer, position, velocity, attitude), for
        #: :func:`flypend.link.ardupilot_json.pack_state_at`.
        self.pose_at = (
            adjacent(idx, ("gyro_x", "gyro_y", "gyro_z")),
            adjacent(idx, ("accel_x", "accel_y", "accel_z")),
            adjacent(idx, ("x", "y", "z")),
            adjacent(idx, ("vx", "vy", "vz")),
            adjacent(idx, ("qw", "qx", "qy", "qz")),
        )
        self._steady_since: float | None = None
        self._k_log = 0
        self._t_log = 0.0  # the next row's time, _k_log / log_rate_hz [s]
        self.ts = results.TimeSeries.empty(self.columns, self._rows)
        self._col = {c: i for i, c in enumerate(self.columns)}
        self._plant_cols = [self._col[n] for n in self.plant.output_names]
        self.z_set = float(sc.controller.setpoint[2])
        self.steps = 0
        self.handover = {"uplink": Handover(), "downlink": Handover()}
        self._for_autopilot.clear()  # what was in flight to an earlier flight is lost
        self._for_ground.clear()

    def restart(self) -> None:
        """The autopilot restarted: a new flight from the ground. The flight so far is
        kept in :attr:`earlier` (its results are written beside the last one's)."""
        self.earlier.append(_Flight(self.side, self.ts, self.steps, self.handover))
        self.restarts += 1
        self._new_side()

    # --- the peer of the vehicle side ------------------------------------------------

    def radio(self, t: float, data: bytes) -> None:
        self._for_ground.append((t, data))  # the autopilot's frame crossed the downlink

    def autopilot(self, t: float, data: bytes) -> None:
        self._for_autopilot.append((t, data))  # the ground's frame crossed the uplink

    def mocap(self, t: float, data: bytes) -> None:
        self.mocap_out.append(data)

    # --- the radio between the ground and the autopilot -------------------------------

    def from_ground(self, frames: Sequence[tuple[str, bytes]]) -> None:
        """Whole MAVLink frames from the ground, ``(message name, frame)``, enter the
        uplink now (:attr:`t`)."""
        up, t = self.side.uplink, self.t
        for kind, frame in frames:
            up.send(t, frame, 1, kind)

    def from_autopilot(self, frames: Sequence[tuple[str, bytes]]) -> None:
        """Whole MAVLink frames from the autopilot enter the downlink now (:attr:`t`)."""
        down, t = self.side.downlink, self.t
        for kind, frame in frames:
            down.send(t, frame, 1, kind)

    def for_autopilot(self) -> list[bytes]:
        """The uplink's arrivals up to now, in arrival order, to send to the autopilot
        now; each one's wait from its arrival to now (the autopilot's next step) is
        counted in :attr:`handover`."""
        return self._take(self._for_autopilot, self.handover["uplink"])

    def for_ground(self) -> list[bytes]:
        """The downlink's arrivals up to now, to send to the ground now (as
        :meth:`for_autopilot`)."""
        return self._take(self._for_ground, self.handover["downlink"])

    def _take(self, queue: list[tuple[float, bytes]], handover: Handover) -> list[bytes]:
        if not queue:
            return []
        t = self.t
        out = []
        # Handover.note of each wait, inline (the same sum in the same order)
        frames, sum_s, max_s = handover.frames, handover.sum_s, handover.max_s
        for ta, data in queue:
            wait_s = t - ta
            frames += 1
            sum_s += wait_s
            if wait_s > max_s:
                max_s = wait_s
            out.append(data)
        handover.frames, handover.sum_s, handover.max_s = frames, sum_s, max_s
        queue.clear()
        return out

    # --- stepping ----------------------------------------------------------------------

    def step(self, t_next: float, motors: tuple[float, float, float, float]) -> None:
        """Apply ``motors`` (FMU order, [0, 1]) and run the plant and every event to
        ``t_next`` [s] (:meth:`VehicleSide.advance_to`): a time-series row at each
        ``k / log_rate_hz`` before the events at that time, the hand's steady-hover
        trigger after the events at each time."""
        side = self.side
        if motors != side.inputs:  # MotorDriver.set_motors, without its call when unchanged
            _MOTORS.set_motors(side, motors)
        after = self._hand_trigger if side.hand.state is _OFF else None
        tl = self._t_log
        if tl <= t_next:
            rate = self.options.log_rate_hz
            while tl <= t_next:
                side.advance_to(math.nextafter(tl, -math.inf), self, after)  # before the row
                side.step_plant(tl)
                self._log(tl)
                self._k_log += 1
                tl = self._t_log = self._k_log / rate
                if after is not None and side.hand.state is not _OFF:
                    after = None
        side.advance_to(t_next, self, after)
        side.step_plant(t_next)
        self.t = t_next
        self.steps += 1

    def _hand_trigger(self, t: float) -> None:
        side = self.side
        if side.hand.state is not HandState.OFF:
            return
        out, i, o = side.out, self.idx, self.options
        speed = math.sqrt(out[i["vx"]] ** 2 + out[i["vy"]] ** 2 + out[i["vz"]] ** 2)
        if abs(out[i["z"]] - self.z_set) < o.steady_tol_m and speed < o.steady_speed_mps:
            if self._steady_since is None:
                self._steady_since = t
            elif t - self._steady_since >= o.steady_s:
                side.arm_hand(t)
                side.event(t, f"hand: steady hover for {o.steady_s:g} s")
        else:
            self._steady_since = None

    def place_now(self) -> None:
        """The ground asked for the pendulum."""
        if self.side.hand.state is HandState.OFF:
            self.side.arm_hand(self.t)
            self.side.event(self.t, "hand: the ground asked for the pendulum")

    def imu_and_pose(self) -> tuple[tuple, tuple, tuple, tuple, tuple]:
        """``(gyro_flu, accel_flu, pos_o, vel_o, quat_o_flu)`` now (SI, O and FLU): the
        FMU's gyro (rate plus bias) and accelerometer (specific force) outputs."""
        v = self.side.out.tolist()
        g, a, p, u, q = self.pose_at
        return (
            (v[g], v[g + 1], v[g + 2]),
            (v[a], v[a + 1], v[a + 2]),
            (v[p], v[p + 1], v[p + 2]),
            (v[u], v[u + 1], v[u + 2]),
            (v[q], v[q + 1], v[q + 2], v[q + 3]),
        )

    # --- results -----------------------------------------------------------------------

    def _log(self, t: float) -> None:
        """One row of :data:`~flypend.harness.core.flight_log.VEHICLE_COLUMNS` at ``t``
        [s] (the others of :attr:`columns` stay NaN)."""
        side = self.side
        row = self.ts.row()
        out = side.out
        c = self._col
        row[c["t"]] = t
        row[self._plant_cols] = out
        i = self.idx
        r, s = out[i["r"]], out[i["s"]]
        row[c["pendulum_dropped"]] = side.dropped
        row[c["zeta"]] = pendulum_height(side.constants.L, r, s)
        row[c["on_vehicle"]] = side.on_vehicle
        row[c["held"]] = side.held
        # what the vehicle side can tell: balancing once the hand let go, until a drop
        row[c["balancing"]] = side.released_at is not None and not side.dropped
        sx, sy, sz = self.sc.controller.setpoint
        row[c["x_err"]] = out[i["x"]] - sx
        row[c["y_err"]] = out[i["y"]] - sy
        row[c["z_err"]] = out[i["z"]] - sz
        row[c["r_err"]] = r if side.on_vehicle else math.nan
        row[c["s_err"]] = s if side.on_vehicle else math.nan
        row[c["in_omega_x"] : c["in_omega_x"] + 4] = side.inputs

    def summary(self, wall_s: float, extra: dict[str, Any]) -> dict[str, Any]:
        """The last flight's summary (the keys of ``flypend run``, the back-end's
        ``extra``); ``earlier_flights`` names the directories of the ones before."""
        out = _Flight(self.side, self.ts, self.steps, self.handover).summary(self.sc, wall_s)
        out["restarts"] = self.restarts
        out["earlier_flights"] = [f"flight-{k}" for k in range(1, len(self.earlier) + 1)]
        out.update(extra)
        out["config"] = self.sc.to_dict()
        return out

    def write_results(
        self,
        out_dir: Path,
        summary: dict[str, Any],
        figures: Callable[[results.TimeSeries, str, Path], object] | None = None,
    ) -> None:
        """timeseries.csv, ``figures(ts, kind, out_dir)``, then summary.json (last: it
        marks a complete run); each earlier flight the same in ``flight-N/``."""
        out_dir = Path(out_dir)
        for k, flight in enumerate(self.earlier, 1):
            s = flight.summary(self.sc, math.nan)  # no wall time of its own
            s["ended_by"] = "the autopilot restarted"
            s["config"] = self.sc.to_dict()
            write_run_dir(out_dir / f"flight-{k}", flight.ts, s, _tolerant(figures, s))
        write_run_dir(out_dir, self.ts, summary, _tolerant(figures, summary))


@dataclass
class Handover:
    """How long a direction's arrivals waited for the autopilot's clock: from a frame's
    arrival time on its channel to the step at which it was sent on (the autopilot's
    next servo frame or sensor step) [s of simulated time]. A frame's latency as its
    receiver sees it is its channel latency plus this wait."""

    frames: int = 0
    sum_s: float = 0.0
    max_s: float = 0.0

    def note(self, wait_s: float) -> None:
        self.frames += 1
        self.sum_s += wait_s
        if wait_s > self.max_s:
            self.max_s = wait_s

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames": self.frames,
            "mean_wait_s": self.sum_s / self.frames if self.frames else math.nan,
            "max_wait_s": self.max_s,
        }


def _direction_record(ch: VirtualChannel, handover: Handover) -> dict[str, Any]:
    """A radio direction of the physics in summary.json: the keys of ``flypend run``
    and ``flypend sitl`` (:func:`channel_record`, ``in_flight``), the loss by cause,
    ``by_kind`` (per MAVLink message) and the ``handover`` wait (:class:`Handover`)."""
    st = ch.stats
    full = st.as_dict()
    rec: dict[str, Any] = channel_record(st) | {"in_flight": ch.in_flight()}
    for k in ("lost_random", "lost_outage", "lost_queue", "loss_bursts", "bytes_sent"):
        rec[k] = full[k]
    rec["by_kind"] = full.get("by_kind", {})
    rec["handover"] = handover.as_dict()
    return rec


@dataclass
class _Flight:
    """One flight of a :class:`PhysicsVehicle`: its vehicle side, time series, steps
    and the radio's handover waits."""

    side: VehicleSide
    ts: results.TimeSeries
    steps: int
    handover: dict[str, Handover]

    def summary(self, sc: Scenario, wall_s: float) -> dict[str, Any]:
        """The flight's summary (:func:`~flypend.harness.core.flight_log.flight_summary`,
        the largest pendulum angle after the release, the radio's handover waits)."""
        side = self.side
        return flight_summary(
            sc,
            self.ts,
            wall_s=wall_s,
            plant_steps=self.steps,
            released_at_s=side.released_at,
            vehicle={"max_angle_after_release_deg": math.degrees(side.max_angle_after_release_rad)},
            link={
                "uplink": _direction_record(side.uplink, self.handover["uplink"]),
                "downlink": _direction_record(side.downlink, self.handover["downlink"]),
                "mocap": channel_record(side.mocap_ch.stats),
            },
            events=side.events,
        )


def _tolerant(
    figures: Callable[[results.TimeSeries, str, Path], object] | None, summary: dict[str, Any]
) -> Callable[[results.TimeSeries, str, Path], object] | None:
    """``figures`` for a physics flight: none for a flight of one row or none, and an
    error from the columns only a co-simulation fills noted in ``summary`` as
    ``figures_error``."""
    if figures is None:
        return None

    def draw(ts: results.TimeSeries, kind: str, out_dir: Path) -> object:
        if ts.n <= 1:
            return None
        try:
            return figures(ts, kind, out_dir)
        except (KeyError, ValueError) as exc:
            summary["figures_error"] = str(exc)
            return None

    return draw


class _MocapServer:
    """What both back-ends share: the vehicle, the event lines and the ground's
    motion-capture port (module doc: verified, signed with the options' key, locked to
    the first verified sender; only it may ask for the pendulum)."""

    def __init__(
        self,
        vehicle: PhysicsVehicle,
        host: str,
        mocap_port: int,
        out: TextIO,
        relay: AutopilotRelay | None = None,
    ) -> None:
        self.v = vehicle
        self.out = out
        self.relay = relay
        self._printed = 0
        opt = vehicle.options
        if opt.pose_port and opt.pose_port == mocap_port:
            raise ValueError(f"the pose port must differ from the mocap port ({mocap_port})")
        ports = [
            UdpPort.ground(
                host, p, name, opt.signing_key, opt.peer_timeout_s, lane=True, rcvbuf=SERVER_RCVBUF
            )
            for p, name in ((mocap_port, "mocap"), (opt.pose_port, "pose"))
            if p is not None
        ]
        self.mocap = ports[0] if len(ports) == 1 else UdpPorts(ports)
        if len(ports) > 1:
            self._say(f"pose port: udp {ports[1].address[1]} (the same motion capture)")
        self.place_requests = {"accepted": 0, "refused": 0}

    def _say(self, text: str) -> None:
        print(f"[physics {self.v.t:10.3f}] {text}", file=self.out, flush=True)

    def _mocap_in(self, limit: int = _BATCH // 4, ready: Sequence[int] | None = None) -> None:
        """The ground's datagrams on the mocap port (call it when ``select`` found
        one of its ``fds()`` readable; ``ready``: what it found, only those sockets
        are read; None: all)."""
        for data, offer in self.mocap.drain(limit, ready):
            if offer.changed:
                peer = self.mocap.peer
                self._say(f"mocap peer {peer[0]}:{peer[1]}")
            if offer.verdict.ok and MSGID_COMMAND_LONG in offer.verdict.msgids:
                if not _asks_for_pendulum(data):
                    continue
                if not offer.from_peer:  # a well-formed request from someone else
                    self.place_requests["refused"] += 1
                    continue
                self.place_requests["accepted"] += 1
                self.v.place_now()
                self._flush()

    def _relay_in(self, ready: Sequence[int] | None = None) -> None:
        """What waits on the relay's ports (``ready``: the file descriptors ``select``
        found readable; the relay reads only those, and redials a closed port)."""
        relay = self.relay
        if relay is not None:
            relay.receive(ready=ready)
            if relay.said:
                for text in relay.said:
                    self._say(text)
                relay.said.clear()

    def _relay_fds(self) -> list[int]:
        return self.relay.fds() if self.relay is not None else []

    def _radio_part(self) -> str:
        return f"; {self.relay.line()}" if self.relay is not None else ""

    def _flush(self) -> None:
        """What the step made: to the ground, then the uplink's arrivals to the
        autopilot."""
        self._flush_ground()
        self._flush_autopilot()

    def _flush_autopilot(self) -> None:
        """The uplink's arrivals up to now, to the autopilot: before the step's reply
        (ArduPilot's JSON state, PX4's next HIL_SENSOR), so that it reads them at this
        step."""
        relay = self.relay
        if relay is not None and relay.v._for_autopilot:  # else it would send nothing
            relay.send_to_autopilot()

    def _flush_ground(self) -> None:
        """The motion capture, the event lines and the downlink's arrivals up to now:
        the ground runs on the time stamps, not in lockstep, so in a step this goes
        after the reply (the autopilot is woken first)."""
        v = self.v
        out = v.mocap_out
        if out:
            for d in out:
                self.mocap.send(d)
            out.clear()
        ev = v.side.events
        if len(ev) > self._printed:
            for t, text in ev[self._printed :]:
                print(f"[physics {t:10.3f}] {text}", file=self.out, flush=True)
            self._printed = len(ev)
        relay = self.relay
        if relay is not None and relay.v._for_ground:  # else it would send nothing
            relay.send_to_ground()

    def _flush_safely(self) -> None:
        """:meth:`_flush` at an end: a failing autopilot port loses only its frames."""
        try:
            self._flush()
        except RelayFailed:
            pass

    def _new_flight(self) -> None:
        self._flush()
        self.v.restart()
        self._printed = 0

    def _mocap_stats(self) -> dict[str, Any]:
        return {**self.mocap.stats(), "place_requests": dict(self.place_requests)}

    def _radio_stats(self, d: dict[str, Any]) -> dict[str, Any]:
        relay = self.relay
        if relay is not None:
            d["udp"]["radio"] = relay.radio.stats()
            d["autopilot_port"] = relay.stats()
            d["autopilot_modes"] = relay.modes.changes
        return d

    def _close_relay(self) -> None:
        if self.relay is not None:
            self.relay.close()


class ArduPilotServer(_MocapServer):
    """ArduPilot's JSON physics back-end on UDP, with the mocap port.

    The JSON port is locked to the autopilot (module doc): the first sender of a
    servo packet that passes :class:`flypend.link.ardupilot_json.ServoCheck`, until
    it is silent for the options' ``peer_timeout_s``; its packets have a socket of
    their own (the peer's lane).

    Parameters
    ----------
    vehicle : PhysicsVehicle
    host, port : str, int
        Where servo packets arrive (ArduPilot's default 9002).
    mocap_port : int
        UDP port of the motion capture (0: any free port).
    motor_channels : tuple of int
        Servo channel (0-based) of FMU motors 1..4; ArduCopter's quad X outputs
        motors 1..4 on channels 1..4, in the FMU's order.
    out : text stream
        Event lines.
    """

    def __init__(
        self,
        vehicle: PhysicsVehicle,
        host: str = "127.0.0.1",
        port: int = aj.DEFAULT_PORT,
        mocap_port: int = 14660,
        motor_channels: tuple[int, int, int, int] = (0, 1, 2, 3),
        out: TextIO = sys.stdout,
        relay: AutopilotRelay | None = None,
    ) -> None:
        self.motor_channels = motor_channels
        # the channels' places in the unpacked packet (magic, frame_rate, frame_count, *pwm)
        self._motor_fields = tuple(3 + ch for ch in motor_channels)
        self.rx = aj.ServoReceiver()
        gate = PeerGate(aj.ServoCheck(), vehicle.options.peer_timeout_s)
        self.json = UdpPort(host, port, "json", gate, lane=True, rcvbuf=SERVER_RCVBUF)
        try:
            super().__init__(vehicle, host, mocap_port, out, relay)
        except OSError:
            self.json.close()
            raise
        self._last_reply: bytes | None = None
        self._n = 0  # physics steps at the current frame rate
        self._t_base = 0.0
        self._rate = 0
        self.replies = 0
        self.wall_s = 0.0
        """Wall time [s] from the first servo packet to the end (the real-time factor's)."""
        self._wall_first: float | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self.json.address

    @property
    def autopilot(self) -> tuple[str, int] | None:
        """The autopilot's address (the JSON port's peer)."""
        return self.json.peer

    def listening_line(self) -> str:
        h, p = self.address
        signing = "on" if self.v.options.signing_key is not None else "off"
        return (
            f"ardupilot json on udp {h}:{p}; mocap: udp {self.mocap.address[1]}"
            f"{self._radio_part()}; signing {signing}; scenario {self.v.sc.name}"
        )

    def serve(self, should_stop: Callable[[], bool], duration_s: float = math.inf) -> ServeEnd:
        """Answer servo packets until ``should_stop()``, the simulated ``duration_s``
        or a failure of the plant; how it ended."""
        self._say(self.listening_line())
        relay = self.relay
        v, sel, mocap = self.v, select.select, self.mocap
        json_udp = self.json.udp
        json_fds_of = json_udp.fds
        mocap_fds_of = mocap.udp.fds if type(mocap) is UdpPort else mocap.fds  # UdpPort.fds
        mocap_timed = mocap.fds_timed
        relay_fds = _NO_FDS
        # the select list, rebuilt when a part is another list (the ports keep theirs
        # while their sockets stay: UdpTransport.fds), and the part of each of its file
        # descriptors (0 JSON, 1 mocap, 2 relay): one ready, the usual (the autopilot's
        # next frame), needs no _hit. The parts are asked again only after a bump of
        # FDS_CHANGES, or at every pass while one of them may change with the clock
        parts: tuple[list[int], ...] = ()
        fds: list[int] = []
        part_of: dict[int, int] = {}
        changes, seen, timed = FDS_CHANGES, -1, True
        try:
            while not should_stop():
                if v.t >= duration_s:
                    return ServeEnd("duration", "duration reached")
                if timed or changes[0] != seen:
                    seen = changes[0]
                    json_fds, mocap_fds = json_fds_of(), mocap_fds_of()
                    if relay is not None:
                        relay_fds = relay.fds()
                    if (
                        not parts
                        or json_fds is not parts[0]
                        or mocap_fds is not parts[1]
                        or relay_fds is not parts[2]
                    ):
                        parts = (json_fds, mocap_fds, relay_fds)
                        fds = json_fds + mocap_fds + relay_fds
                        part_of = {fd: k for k, p in enumerate(parts) for fd in p}
                    timed = (
                        json_udp.fds_timed()
                        or mocap_timed()
                        or (relay is not None and relay.fds_timed())
                    )
                r = sel(fds, [], [], 0.2)[0]
                if len(r) == 1:
                    part = part_of[r[0]]
                    json_hit, mocap_hit, relay_hit = part == 0, part == 1, part == 2
                else:
                    json_hit, mocap_hit = _hit(json_fds, r), _hit(mocap_fds, r)
                    relay_hit = _hit(relay_fds, r)
                try:
                    # relay.due(r, relay_fds), from what its fds() saw
                    if relay is not None and (relay_hit or relay.tx_idle):
                        self._relay_in(r)
                    end = self._servo_in() if json_hit else None
                except RelayFailed as exc:
                    self._flush_safely()
                    return ServeEnd("autopilot_port_failed", str(exc))
                if end is not None:
                    return end
                if mocap_hit:
                    self._mocap_in()
            return ServeEnd("stopped", "stopped")
        finally:
            if self._wall_first is not None:
                self.wall_s = time.monotonic() - self._wall_first

    def _servo_in(self) -> ServeEnd | None:
        """The autopilot's waiting servo packets up to the first new step, which is
        stepped and answered (the autopilot sends its next one only after the reply:
        the serve loop's ``select`` waits for it, and reads the radio before it)."""
        udp = self.json.udp
        recv = udp.recv_datagram  # UdpPort.drain, without its generator
        rx, at = self.rx, self._motor_fields
        for _ in range(_BATCH):
            got = recv(0.0)
            if got is None:
                return None
            data, offer = got
            if not offer.from_peer:
                continue  # refused and counted by the gate: not stepped, not answered
            # from the peer: the gate's ServoCheck passed these bytes
            if offer.changed:
                kind, rate, count, motors = self._frame(data, True)
            else:  # _frame's usual case: rx.motors, in C where built
                got = _SERVO_C(rx, data, at, _KINDS) if _SERVO_C is not None else None
                kind, rate, count, motors = got if got is not None else rx.motors(data, at)
            if kind is _DUPLICATE:
                if self._last_reply is not None:
                    udp.send(self._last_reply)
                continue
            if kind is _RESET:
                self._say(
                    f"frame_count went back ({count}): the autopilot restarted, "
                    f"a new flight (flight {self.v.restarts + 1} kept)"
                )
                self._restart()
            if rate != self._rate:
                self._t_base = self.v.t
                self._n = 0
                self._rate = rate
            self._n += 1
            v = self.v
            try:
                v.step(self._t_base + self._n / rate, motors)
                out = v.side.out.tolist()
                reply = _PACK_C(v.t, out, *v.pose_at) if _PACK_C is not None else None
                if reply is None:  # no C, or a value it leaves to the Python twin
                    reply = aj.pack_state_at(v.t, out, *v.pose_at)
            except ValueError as exc:  # the FMU failed, or its state is not finite
                self._flush_safely()
                return ServeEnd("plant_failed", f"the plant failed: {exc}")
            relay = self.relay
            if relay is not None and relay.v._for_autopilot:  # _flush_autopilot, inline
                relay.send_to_autopilot()  # the radio's arrivals first: read at this step
            udp.send(reply)  # UdpPort.send
            self._last_reply = reply
            self.replies += 1
            # _flush_ground when it has something to do (mocap, events, the downlink)
            if (
                v.mocap_out
                or len(v.side.events) > self._printed
                or (relay is not None and relay.v._for_ground)
            ):
                self._flush_ground()
            return None
        return None

    def _frame(
        self, data: bytes, new_peer: bool
    ) -> tuple[aj.FrameKind, int, int, tuple[float, float, float, float]]:
        """A packet of the autopilot (it passed the gate's check), classified with its
        motors (:meth:`flypend.link.ardupilot_json.ServoReceiver.motors`); a new
        autopilot's first starts a new flight when there was one before."""
        at = self._motor_fields
        if new_peer:
            addr = self.json.peer
            first = self._wall_first is None
            self.rx.forget()
            got = self.rx.motors(data, at)
            if first:
                self._wall_first = time.monotonic()
                self._say(f"autopilot at {addr[0]}:{addr[1]} ({got[1]} Hz frames)")
            else:
                self._say(
                    f"autopilot at {addr[0]}:{addr[1]}, after {self.v.options.peer_timeout_s:g} s "
                    f"of silence of the last: a new flight (flight {self.v.restarts + 1} kept)"
                )
                self._restart()
            return got
        return self.rx.motors(data, at)

    def _restart(self) -> None:
        self._new_flight()
        self._n, self._t_base, self._rate = 0, 0.0, 0
        self._last_reply = None

    def stats(self) -> dict[str, Any]:
        return self._radio_stats(
            {
                "autopilot": "ardupilot",
                "json": {
                    "replies": self.replies,
                    **{k: int(v) for k, v in self.rx.counts.items()},
                    "refused_by": dict(self.json.gate.refused),
                },
                "udp": {"json": self.json.stats(), "mocap": self._mocap_stats()},
            }
        )

    def close(self) -> None:
        self.json.close()
        self.mocap.close()
        self._close_relay()


class AutopilotModes:
    """The autopilot's modes, read from the HEARTBEATs it sends on its MAVLink port
    (the frames the relay carries, before the downlink's loss: the autopilot's truth),
    stamped with the physics' simulated time when they change.

    Parameters
    ----------
    system_id : int
        The autopilot's MAVLink system id (component 1, its autopilot).

    Attributes
    ----------
    changes : list of dict
        ``{"t", "mode", "armed"}`` at each change (``t`` [s] of simulated time).
    """

    def __init__(self, system_id: int = 1) -> None:
        from flypend.link.codec import LinkEnd, ThrustScale

        self.end = LinkEnd.ground(thrust_scale=ThrustScale(1.0), vehicle_system=system_id)
        self.changes: list[dict[str, Any]] = []
        mode_name(0, 0)  # loads pymavlink's mode tables now, not at the first step's HEARTBEAT

    def see(self, t: float, frame: bytes) -> None:
        """One whole HEARTBEAT frame from the autopilot's port at simulated time ``t`` [s]
        (others of its system's components and other systems are not its modes)."""
        from flypend.link.messages import Heartbeat

        for m in self.end.feed(frame, 0.0):
            if type(m) is not Heartbeat:
                continue
            key = (mode_name(m.autopilot, m.custom_mode, m.base_mode, m.mav_type), m.armed)
            last = self.changes[-1] if self.changes else None
            if last is None or (last["mode"], last["armed"]) != key:
                self.changes.append({"t": t, "mode": key[0], "armed": key[1]})


class RelayFailed(Exception):
    """The autopilot's MAVLink port failed (an OSError on it); the run ends."""


class AutopilotRelay:
    """The ground's radio to a real autopilot's MAVLink port, on the physics' clock.

    Every whole MAVLink frame (:class:`flypend.link.relay.FrameFeed`: CRCs, signatures
    and dialect untouched) that the ground sends to the radio port enters the vehicle
    side's seeded uplink at the physics' simulated time and goes to the autopilot when
    it arrives; every frame the autopilot sends enters the downlink and goes to the
    ground. Simulated time is the autopilot's (ArduPilot's servo frames, PX4's
    HIL_SENSOR steps): a frame arrives at its channel's emulated time and is sent on at
    the first step at or after it (the wait is counted, :class:`Handover`), before the
    step's reply, so the autopilot reads it at that step.

    The radio port is a ground-facing port (``UdpPort.ground``: verified MAVLink 2,
    signed with the options' key, locked to the first verified sender, the peer's
    lane) that never takes the autopilot's own system as its peer (PX4 sends its
    ground-station link to UDP 14550 by itself). Without a key it forwards what the
    peer's address sends (frames of another dialect too); with a key only datagrams
    that verify (ArduPilot's SERIAL0 takes unsigned frames, so the port must refuse
    them). The autopilot port is a client connection
    (:func:`flypend.link.transport.open_autopilot_port`).

    Parameters
    ----------
    vehicle : PhysicsVehicle
    autopilot : Transport
        The connection to the autopilot's MAVLink port.
    url : str
        Its connection string (for messages and stats).
    radio : UdpPort
        The ground's radio port.
    system_id : int
        The autopilot's MAVLink system id.
    """

    def __init__(
        self,
        vehicle: PhysicsVehicle,
        autopilot: Transport,
        url: str,
        radio: UdpPort,
        system_id: int = 1,
    ) -> None:
        self.v, self.tx, self.url, self.radio = vehicle, autopilot, url, radio
        self.modes = AutopilotModes(system_id)
        self._from_ap = FrameFeed(autopilot.framing)
        self._from_ground = FrameFeed("datagram")
        self.strict = radio.gate.check.authenticates
        self.unverified = 0  # datagrams of the ground's address not forwarded (with a key)
        self.said: list[str] = []  # what the server should print
        self._connects = self._disconnects = 0
        self._ap_peer: tuple[str, int] | None = None
        self.on_command: Callable[[float], None] | None = None
        """Called with the stamp [s] of each SET_ATTITUDE_TARGET the ground's datagrams
        bring (PX4's :class:`GroundTicks`); None: not watched."""
        self.join_ground = False
        """Send the frames of one flush to the ground in as few datagrams as fit."""
        self._tx_fds = getattr(autopilot, "fds", None)
        udp = getattr(radio, "udp", None)
        self._radio_fds = udp.fds if type(radio) is UdpPort else radio.fds  # UdpPort.fds
        self._fds_parts: tuple[list[int], list[int]] = ([], [])
        self._fds: list[int] = []
        # _watch_autopilot has something to see after a read: always for a stream
        # (it redials), else only once the port's gate has another peer
        self._tx_stream = hasattr(autopilot, "connects") or hasattr(autopilot, "disconnects")
        self._tx_gate = getattr(autopilot, "gate", None)
        self.tx_idle = True
        """At the last :meth:`fds`: the autopilot port has no file descriptor (no
        connection: :meth:`due` then, so that it redials)."""

    @classmethod
    def open(
        cls,
        vehicle: PhysicsVehicle,
        url: str,
        host: str = "127.0.0.1",
        radio_port: int = 14550,
        system_id: int = 1,
    ) -> AutopilotRelay:
        """Bind the radio port on ``host`` and open the autopilot port ``url``."""
        opt = vehicle.options
        gate = PeerGate(
            FrameCheck.for_key(opt.signing_key), opt.peer_timeout_s, exclude_system=system_id
        )
        radio = UdpPort(host, radio_port, "radio", gate, lane=True, rcvbuf=SERVER_RCVBUF)
        try:
            tx = open_autopilot_port(url, system_id)
        except OSError as exc:
            radio.close()
            why = exc.strerror or str(exc)
            raise OSError(exc.errno, f"cannot open the autopilot port {url}: {why}") from exc
        except ValueError:
            radio.close()
            raise
        return cls(vehicle, tx, url, radio, system_id)

    def line(self) -> str:
        """The listening line's part: ``radio: udp PORT <-> URL``."""
        return f"radio: udp {self.radio.address[1]} <-> autopilot {self.url}"

    def fds(self) -> list[int]:
        """The radio port's file descriptors, then the autopilot port's; the same list
        object while both parts stay (do not modify it). Sets :attr:`tx_idle`."""
        tx_fds = self._tx_fds() if self._tx_fds is not None else _NO_FDS
        radio_fds = self._radio_fds()
        if radio_fds is not self._fds_parts[0] or tx_fds is not self._fds_parts[1]:
            self._fds_parts, self._fds = (radio_fds, tx_fds), radio_fds + tx_fds
            self.tx_idle = not tx_fds  # (a connected port keeps its list: TcpClientTransport)
        return self._fds

    def fds_timed(self) -> bool:
        """:meth:`fds` may change with the clock alone, not only with a bump of
        :data:`flypend.link.transport.FDS_CHANGES` (``fds_timed`` of its ports; a
        port of another kind: True)."""
        if _fds_timed(self.radio):
            return True
        return self._tx_fds is not None and _fds_timed(self.tx)

    def due(self, ready: Sequence[int], fds: Sequence[int]) -> bool:
        """:meth:`receive` would read a port: one of ``fds`` (:meth:`fds` as passed to
        ``select``) is in ``ready``, or the autopilot port has no connection (it
        redials)."""
        if _hit(fds, ready):
            return True
        tx_fds = self._tx_fds
        return tx_fds is None or not tx_fds()

    def receive(self, limit: int = _BATCH, ready: Sequence[int] | None = None) -> None:
        """What waits on both ports, into the channels at the simulated time now: the
        autopilot's first (sent before its next servo frame), then the ground's.

        ``ready``: the file descriptors a ``select`` on the last :meth:`fds` found
        readable; a port with none of them is not read (the autopilot port without a
        connection is, so that it redials), nor a socket of the radio port without
        its own. None: read both."""
        tx_due = ground_due = True
        if ready is not None:
            radio_fds, tx_fds = self._fds_parts  # the last fds()'s, what select saw
            tx_due = not tx_fds or _hit(tx_fds, ready)
            ground_due = _hit(radio_fds, ready)
        if tx_due:
            self._receive_autopilot(limit)
        if ground_due:
            self._receive_ground(limit, ready)

    def _receive_autopilot(self, limit: int) -> None:
        v, tx = self.v, self.tx
        recv = tx.recv_from_peer if hasattr(tx, "recv_from_peer") else tx.recv
        stream, gate = self._tx_stream, self._tx_gate
        try:
            for _ in range(limit):
                data = recv(0.0)
                if stream or (gate is not None and gate.peer != self._ap_peer):
                    self._watch_autopilot()  # a new connection starts a new stream
                if not data:
                    break
                frames = self._from_ap.feed(data)
                for kind, frame in frames:
                    if kind == "HEARTBEAT":
                        self.modes.see(v.t, frame)
                v.from_autopilot(frames)
        except OSError as exc:
            raise RelayFailed(f"the autopilot port {self.url} failed: {exc}") from exc

    def _receive_ground(self, limit: int, ready: Sequence[int] | None = None) -> None:
        v, radio, strict = self.v, self.radio, self.strict
        for data, offer in radio.drain(limit, ready):
            if offer.changed:
                self.said.append(f"radio peer {radio.peer[0]}:{radio.peer[1]}")
            if not offer.from_peer:
                if strict or radio.peer is None or radio.udp.last_addr != radio.peer:
                    if radio.udp.last_addr == radio.peer:
                        self.unverified += 1
                    continue
            frames = self._from_ground.feed(data)
            on_command = self.on_command
            if on_command is not None:
                for kind, frame in frames:
                    if kind == "SET_ATTITUDE_TARGET":
                        on_command(frame_stamp_s(frame))
            v.from_ground(frames)

    def _watch_autopilot(self) -> None:
        tx = self.tx
        lost = getattr(tx, "disconnects", 0)
        if lost != self._disconnects:
            self._disconnects = lost
            self.said.append(f"autopilot port: {self.url} closed; dialling again")
        n = getattr(tx, "connects", 0)
        if n != self._connects:
            self._connects = n
            self.said.append(f"autopilot port: connected to {self.url}")
            self._from_ap.flush()  # a frame the last connection cut short is not continued
        gate = getattr(tx, "gate", None)
        peer = gate.peer if gate is not None else None
        if peer is not None and peer != self._ap_peer:
            self._ap_peer = peer
            self.said.append(f"autopilot port: the autopilot at {peer[0]}:{peer[1]}")

    def send_to_autopilot(self) -> None:
        """The uplink's arrivals up to now, to the autopilot."""
        frames = self.v.for_autopilot()
        if frames:
            try:
                for frame in frames:
                    self.tx.send(frame)
            except OSError as exc:
                raise RelayFailed(f"the autopilot port {self.url} failed: {exc}") from exc

    def send_to_ground(self) -> None:
        """The downlink's arrivals up to now, to the ground: one frame a datagram, or
        with :attr:`join_ground` in as few datagrams as fit (frames whole, in order)."""
        if self.join_ground:
            frames = self.v.for_ground()
            if frames:
                self.radio.send_frames(frames)
            return
        for frame in self.v.for_ground():
            self.radio.send(frame)

    def stats(self) -> dict[str, Any]:
        """The autopilot port's counters (``url``, the transport's), the bytes that were
        no MAVLink frame on either side (``garbage_bytes``) and the ground's datagrams
        not forwarded for want of a signature (``unverified``)."""
        tx = self.tx
        counters = getattr(tx, "counters", None)
        if counters is not None:
            port: dict[str, Any] = counters()
        else:
            port = tx.stats() if hasattr(tx, "stats") else {}
        return {
            "url": self.url,
            **port,
            "garbage_bytes": {
                "autopilot": self._from_ap.garbage_bytes,
                "ground": self._from_ground.garbage_bytes,
            },
            "unverified": self.unverified,
        }

    def close(self) -> None:
        self.tx.close()
        self.radio.close()


def _asks_for_pendulum(data: bytes) -> bool:
    return MAV_CMD_PLACE_PENDULUM in command_long_commands(data)


class GroundTicks:
    """When the ground's next command is due, on the physics' clock (no sockets, no clock).

    ``flypend control --tick-clock stamps`` ticks at every ``k P`` of ground time that its
    motion-capture stamps reach (ground time: a stamp minus the ground's first one) and
    stamps its SET_ATTITUDE_TARGET with that time (``time_boot_ms``, whole ms, cut). From
    the stamps of the captures sent to it and of its commands, this learns the ground's
    grid: its period (the most frequent step between two commands, in whole ms: the cut
    makes single steps 1 ms short or long) and its base (the smallest ``latest capture
    stamp sent - command time`` at a command's arrival). Once the capture
    that brings the next tick (stamp at least ``base + last command + period -
    tolerance_s``) went out, :attr:`pending` is set until a newer command arrives: the
    physics then holds its clock for it, so that the ground's processing, however
    long in wall time, takes no simulated time (a 20x flight sees the ground of a 1x
    one). The base comes from above, so a late estimate only makes the hold come a
    capture later; one capture early would wait for a command that does not come.
    :meth:`timed_out` drops the hold until the next command
    (a ground that stopped ticking is not waited for again); a command stamped before
    the last one (a new client) starts the grid again.

    Parameters
    ----------
    tolerance_s : float
        Margin for ``time_boot_ms``'s cut to whole ms [s]: the next tick's stamp is
        known within +-1 ms, and the captures 5 ms apart at 200 Hz (assumed: midway).
    """

    def __init__(self, tolerance_s: float = 0.0015) -> None:
        self.tolerance_s = tolerance_s
        self.base = math.inf
        self.period = math.inf
        self._steps: Counter[int] = Counter()  # steps between commands [ms]
        self.last_g = -math.inf
        self.latest_stamp = -math.inf
        self.next_stamp = math.inf
        """The capture stamp that brings the ground's next tick [s] (inf: not known)."""
        self.pending = False
        """A capture that brings a tick went out, and its command has not arrived."""
        self.holds = 0
        self.timeouts = 0
        self.restarts = 0

    def sent(self, stamp_s: float) -> None:
        """A capture stamped ``stamp_s`` [s, physics clock] went to the ground."""
        if stamp_s > self.latest_stamp:
            self.latest_stamp = stamp_s
            if stamp_s >= self.next_stamp and not self.pending:
                self.pending = True
                self.holds += 1

    def command(self, g_s: float) -> None:
        """A command of the ground stamped ``g_s`` [s, ground time] arrived."""
        if not math.isfinite(g_s):
            return
        last = self.last_g
        if g_s < last - self.tolerance_s:  # the ground started again
            self.base = self.period = math.inf
            self._steps.clear()
            last = self.last_g = -math.inf
            self.restarts += 1
        if g_s <= last:
            return
        if last > -math.inf:
            steps = self._steps
            steps[round((g_s - last) * 1e3)] += 1
            self.period = steps.most_common(1)[0][0] * 1e-3
        self.base = min(self.base, self.latest_stamp - g_s)
        self.last_g = g_s
        self.pending = False
        self.next_stamp = self.base + g_s + self.period - self.tolerance_s

    def timed_out(self) -> None:
        """The held command did not come: no hold until the next command."""
        self.pending = False
        self.timeouts += 1
        self.next_stamp = math.inf

    def stats(self) -> dict[str, Any]:
        return {
            "holds": self.holds,
            "timeouts": self.timeouts,
            "restarts": self.restarts,
            "period_s": self.period if math.isfinite(self.period) else None,
            "base_s": self.base if math.isfinite(self.base) else None,
        }


class Px4Server(_MocapServer):
    """PX4 SITL's simulator: a TCP server PX4's ``simulator_mavlink`` connects to.

    The first client that speaks PX4's simulator protocol is PX4
    (:class:`flypend.link.px4_sim.SimulatorHello`, module doc); others wait, are
    closed when idle (``idle_timeout_s``) and are refused once PX4 is served.

    Lockstep on HIL_SENSOR time: the server sends HIL_SENSOR for time ``k h``
    (``h = 1 / sensor_rate_hz``; accelerometer, gyro and magnetometer every step,
    barometer at ``baro_rate_hz``), HIL_GPS at ``gps_rate_hz`` (0: none, a room without
    GPS) and, once PX4 asks
    (COMMAND_LONG 511), HIL_STATE_QUATERNION; then waits for PX4's
    HIL_ACTUATOR_CONTROLS (motors 1..4 in ``controls[0:4]``) and steps the plant to
    ``(k + 1) h`` with them. Without an answer within ``answer_timeout_s`` of wall
    time it steps with the last controls (counted). PX4 answers nothing until its
    mixer is up, and its clock moves only with the steps: PX4's boot. Until the ground
    has attached to the mocap port, a boot step waits the whole ``answer_timeout_s``
    (the clock is held for the ground: a client that attached after 6-7 s of PX4's
    lockstep dropped the pendulum in 4 of 7 flights); from then until PX4's first
    HIL_ACTUATOR_CONTROLS a step waits only ``boot_wait_s`` (8 steps of 0.5 s, 4 s,
    were half of a 3.8x flight's wall time), as PX4's Gazebo bridge waits for
    HIL_ACTUATOR_CONTROLS only once it received the first
    (PX4/PX4-SITL_gazebo-classic, src/mavlink_interface.cpp,
    ``pollForMAVLinkMessages``) while its world runs at real time.

    Parameters
    ----------
    vehicle : PhysicsVehicle
    host, port : str, int
        TCP address to listen on (PX4's default 4560 + instance).
    mocap_port : int
        UDP port of the motion capture.
    origin : GeoOrigin, field : MagneticField
        Where O is on Earth, and the Earth's field there (assumed: PX4's home).
    noise : SensorNoise
        White noise on accelerometer, gyro, magnetometer and barometer (seeded from
        the scenario's seed).
    max_speed : float
        Largest ratio of simulated to wall time (PX4's lockstep otherwise runs as
        fast as the processes go), at least :data:`MIN_MAX_SPEED`; inf: no limit.
    idle_timeout_s : float
        How long a TCP client may stay connected without speaking PX4's protocol [s].
    boot_wait_s : float or None
        How long a step waits for PX4's answer before its first HIL_ACTUATOR_CONTROLS
        once the mocap port has a peer [s of wall time]; None: one sensor step,
        ``1 / sensor_rate_hz`` (the steps of PX4's boot at real time, as the Gazebo
        bridge's world).
    hold_for_ground : bool
        Hold the clock for the ground's commands (:class:`GroundTicks`; needs the relay
        and a ground that ticks on the motion-capture stamps, ``flypend control
        --tick-clock stamps``): the step whose capture brings the ground's next tick
        waits, besides PX4's answer, for that tick's command, so that the command enters
        the uplink at the capture's time whatever the wall-clock pace.
    ground_wait_s : float
        How long such a step waits for the ground's command [s of wall time] before it
        goes on without (and holds no more until the next command).

    The relay's frames to the ground go in as few datagrams as fit per step (they are
    due at the same simulated time), not one a frame.
    """

    def __init__(
        self,
        vehicle: PhysicsVehicle,
        host: str = "127.0.0.1",
        port: int = 4560,
        mocap_port: int = 14660,
        sensor_rate_hz: float = 250.0,
        baro_rate_hz: float = 50.0,
        gps_rate_hz: float = 10.0,
        answer_timeout_s: float = 0.5,
        origin: Any = None,
        field: Any = None,
        noise: Any = None,
        max_speed: float = math.inf,
        out: TextIO = sys.stdout,
        idle_timeout_s: float = 10.0,
        relay: AutopilotRelay | None = None,
        boot_wait_s: float | None = None,
        hold_for_ground: bool = False,
        ground_wait_s: float = 0.5,
    ) -> None:
        from flypend.harness.nodes.air_sensors import (
            GeoOrigin,
            MagneticField,
            SensorNoise,
            isa,
            pressure_altitude,
        )
        from flypend.link.px4_sim import (
            MSGID_HIL_STATE_QUATERNION,
            ActuatorControls,
            Px4SimEnd,
            SimulatorHello,
        )

        if not (max_speed >= MIN_MAX_SPEED):  # NaN too
            raise ValueError(
                f"max_speed must be >= {MIN_MAX_SPEED} (simulated s per wall s) or inf, "
                f"got {max_speed}"
            )
        self.end = Px4SimEnd()
        self._px4_msgs = (ActuatorControls, MSGID_HIL_STATE_QUATERNION)  # for _handle
        self.origin = origin or GeoOrigin()
        self._isa, self._pressure_altitude = isa, pressure_altitude
        self.field = field or MagneticField()
        self.noise = noise or SensorNoise()
        seed = np.random.SeedSequence(vehicle.sc.seed).spawn(2)[1]  # not the mocap's
        self._rng = np.random.default_rng(seed)
        self._noise: list[float] = []  # the block of the sensor noise's draws
        self._noise_at = _NOISE_BLOCK  # the next step's in it
        self.h = 1.0 / sensor_rate_hz
        self._heartbeat_every = round(1.0 / self.h)  # 1 Hz
        self._baro_every = max(1, round(sensor_rate_hz / baro_rate_hz))
        if not gps_rate_hz >= 0:
            raise ValueError(f"gps_rate_hz must be >= 0, got {gps_rate_hz}")
        # 0: no HIL_GPS (a motion-capture room: the position comes from the pose forwarded)
        self._gps_every = max(1, round(sensor_rate_hz / gps_rate_hz)) if gps_rate_hz else 0
        self.answer_timeout_s = answer_timeout_s
        self.boot_wait_s = self.h if boot_wait_s is None else float(boot_wait_s)
        if not self.boot_wait_s > 0:
            raise ValueError(f"boot_wait_s must be > 0, got {boot_wait_s}")
        self.max_speed = max_speed
        if not ground_wait_s > 0:
            raise ValueError(f"ground_wait_s must be > 0, got {ground_wait_s}")
        self.ground_wait_s = float(ground_wait_s)
        self.ground_ticks: GroundTicks | None = None
        if hold_for_ground and relay is None:
            raise ValueError(
                "hold_for_ground needs the relay: the ground's commands come through it"
            )
        if hold_for_ground:
            self.ground_ticks = GroundTicks()
            relay.on_command = self.ground_ticks.command
        if relay is not None:
            relay.join_ground = True
        try:
            self.tcp = TcpServer.open((host, port), SimulatorHello, idle_timeout_s=idle_timeout_s)
        except OSError as exc:
            why = exc.strerror or str(exc)
            raise OSError(exc.errno, f"cannot listen on tcp {host}:{port} (px4): {why}") from exc
        try:
            super().__init__(vehicle, host, mocap_port, out, relay)
        except OSError:
            self.tcp.close()
            raise
        self.conn = None
        self.k = 0
        self.controls = (0.0, 0.0, 0.0, 0.0)
        self.state_every: int | None = None
        self.answered = 0
        self.unanswered = 0
        self.intervals_ignored = 0
        self.wall_s = 0.0

    @property
    def address(self) -> tuple[str, int]:
        return self.tcp.local_address

    def listening_line(self) -> str:
        h, p = self.address
        signing = "on" if self.v.options.signing_key is not None else "off"
        mocap = self.mocap.address[1]
        return (
            f"px4 simulator on tcp {h}:{p}; mocap: udp {mocap}{self._radio_part()}; "
            f"signing {signing}"
        )

    def serve(self, should_stop: Callable[[], bool], duration_s: float = math.inf) -> ServeEnd:
        """Serve PX4 (the first client that speaks its protocol) and run lockstep steps
        until ``should_stop()``, ``duration_s``, PX4 leaving or a plant failure."""
        self._say(self.listening_line())
        self._wall0: float | None = None
        try:
            return self._serve(should_stop, duration_s)
        except RelayFailed as exc:
            self._flush_safely()
            return ServeEnd("autopilot_port_failed", str(exc))
        finally:
            if self._wall0 is not None:
                self.wall_s = time.monotonic() - self._wall0

    def _serve(self, should_stop: Callable[[], bool], duration_s: float) -> ServeEnd:
        while self.conn is None:
            if should_stop():
                return ServeEnd("stopped", "stopped")
            fds = self.tcp.fds() + self.mocap.fds() + self._relay_fds()
            r, _, _ = select.select(fds, [], [], 0.2)
            client = self.tcp.service(r)
            self._mocap_in()
            self._relay_in()
            if client is not None:
                self.conn = client
                a = client.address
                self._say(f"PX4 connected from {a[0]}:{a[1]} (it speaks HIL)")
                self._handle(self.end.feed(client.greeting))
                self._wall0 = time.monotonic()
        wall0 = self._wall0
        v, h, max_speed, monotonic = self.v, self.h, self.max_speed, time.monotonic
        send_sensors, flush_ground = self._send_sensors, self._flush_ground
        await_controls = self._await_controls
        relay = self.relay
        self._cfd = self.conn.fileno()
        self._wait_parts: tuple[Any, ...] = ()  # _await_controls' select lists, parts
        while True:
            if should_stop() or v.t >= duration_s:
                flush_ground()  # the last step's
                if should_stop():
                    return ServeEnd("stopped", "stopped")
                return ServeEnd("duration", "duration reached")
            if max_speed < math.inf:  # (should_stop() was just asked)
                ahead = v.t / max_speed - (monotonic() - wall0)
                while ahead > 0 and not should_stop():
                    time.sleep(min(ahead, 0.2))
                    ahead = v.t / max_speed - (monotonic() - wall0)
            end = send_sensors()
            if end is None:
                flush_ground()  # the last step's, while PX4 computes this one
                end = await_controls(should_stop)
            if end is not None:
                return end
            c1, c2, c3, c4 = self.controls  # each min(max(c, 0.0), 1.0), NaN kept
            motors = (
                0.0 if c1 < 0.0 else 1.0 if c1 > 1.0 else c1,
                0.0 if c2 < 0.0 else 1.0 if c2 > 1.0 else c2,
                0.0 if c3 < 0.0 else 1.0 if c3 > 1.0 else c3,
                0.0 if c4 < 0.0 else 1.0 if c4 > 1.0 else c4,
            )
            # (what PX4 sent on its MAVLink port before its controls was read with them)
            self.k = k = self.k + 1
            try:
                v.step(k * h, motors)
            except ValueError as exc:  # the FMU failed, or its state is not finite
                self._flush_safely()
                return ServeEnd("plant_failed", f"the plant failed: {exc}")
            if relay is not None and relay.v._for_autopilot:
                relay.send_to_autopilot()  # the radio's arrivals go before the next HIL_SENSOR

    def _flush_ground(self) -> None:
        """:meth:`_MocapServer._flush_ground`; the captures' stamps to :attr:`ground_ticks`.
        Nothing to send (most steps without a capture): no call."""
        v = self.v
        out = v.mocap_out
        if out:
            ticks = self.ground_ticks
            if ticks is not None:
                for d in out:
                    stamp = _pose_stamp_s(d)
                    if stamp is not None:
                        ticks.sent(stamp)
        elif len(v.side.events) <= self._printed:
            relay = self.relay
            if relay is None or not relay.v._for_ground:
                return  # _MocapServer._flush_ground would send and print nothing
        super()._flush_ground()

    def _left(self, why: str) -> ServeEnd:
        self._say(why)
        self.conn.close()
        self.tcp.client = self.conn = None
        return ServeEnd("autopilot_left", why)

    def _send_sensors(self) -> ServeEnd | None:
        v, k, end, nz = self.v, self.k, self.end, self.noise
        # PhysicsVehicle.imu_and_pose written out (the same floats)
        o = v.side.out.tolist()
        g, a, p, u, q = v.pose_at
        usec = round((k + 1) * self.h * 1e6)  # PX4's clock must not start at 0 (an int)
        px, py, pz = o[p : p + 3]
        try:
            lat, lon, alt = self.origin.geodetic((px, py, pz))
        except ValueError as exc:
            return ServeEnd("plant_failed", f"the plant failed: {exc}")
        # ten normal doubles a step, as Python floats: the generator's stream drawn in
        # blocks (a block is the same doubles as its draws of ten, in order)
        i = self._noise_at
        if i >= _NOISE_BLOCK:
            self._noise = self._rng.standard_normal(_NOISE_BLOCK).tolist()
            i = 0
        self._noise_at = i + 10
        w0, w1, w2, w3, w4, w5, w6, w7, w8, w9 = self._noise[i : i + 10]
        sa, sg, sm = nz.accel_mps2, nz.gyro_rad_s, nz.mag_gauss
        gx, gy, gz = o[g : g + 3]
        ax, ay, az = o[a : a + 3]
        quat = tuple(o[q : q + 4])
        acc_n = (ax + sa * w0, ay + sa * w1, az + sa * w2)
        gyro_n = (gx + sg * w3, gy + sg * w4, gz + sg * w5)
        mag = self.field.body(quat)
        mag_n = (mag[0] + sm * w6, mag[1] + sm * w7, mag[2] + sm * w8)
        baro = None
        if k % self._baro_every == 0:
            p_pa, temp_k = self._isa(alt)
            p_pa += nz.baro_pa * w9
            baro = (p_pa / 100.0, self._pressure_altitude(p_pa), temp_k - 273.15)
        data = end.pack_hil_sensor(usec, acc_n, gyro_n, mag_n, baro, k == 0)
        if self._gps_every and k % self._gps_every == 0:
            vel = (o[u], o[u + 1], o[u + 2])
            data += end.pack_hil_gps(usec, lat, lon, alt, vel)
        if self.state_every and k % self.state_every == 0:
            vel = (o[u], o[u + 1], o[u + 2])
            data += end.pack_hil_state_quaternion(
                usec, quat, (gx, gy, gz), lat, lon, alt, vel, (ax, ay, az)
            )
        if k % self._heartbeat_every == 0:
            data += end.pack_heartbeat()
        try:
            self.conn.send(data)  # the step's frames in one write
        except OSError as exc:
            return self._left(f"PX4's connection broke: {exc.strerror or exc}")
        return None

    def _handle(self, msgs: list) -> bool:
        """PX4's messages; True if they held its controls for the step."""
        controls_type, state_id = self._px4_msgs
        got = False
        for m in msgs:
            if type(m) is controls_type:
                self.controls = m.controls[:4]
                got = True
            elif m.message_id != state_id:
                self.intervals_ignored += 1
            elif m.interval_us < 0:
                self.state_every = None  # -1: stop
            else:  # 0: the default, every sensor step
                self.state_every = max(1, round(m.interval_us * 1e-6 / self.h))
        return got

    def _await_controls(self, should_stop: Callable[[], bool]) -> ServeEnd | None:
        """Wait for PX4's HIL_ACTUATOR_CONTROLS of this step, reading the other ports
        that ``select`` finds readable meanwhile (a boot step's wait is shortened
        as soon as the ground attaches). What PX4 sent on its MAVLink port before
        its controls is read in the ``select`` that finds them, before the step."""
        monotonic = time.monotonic
        start = monotonic()
        conn, tcp, relay, ticks = self.conn, self.tcp, self.relay, self.ground_ticks
        mocap = self.mocap
        mocap_fds_of = mocap.udp.fds if type(mocap) is UdpPort else mocap.fds  # UdpPort.fds
        cfd = self._cfd
        relay_fds = _NO_FDS
        answered = False  # PX4's controls came; waiting for the ground's command
        while not should_stop():
            if answered:
                if not ticks.pending:
                    return None
                wait = start + self.ground_wait_s - monotonic()
                if wait <= 0:
                    ticks.timed_out()
                    return None
            else:
                booting = not self.answered and mocap.peer is not None
                wait = start + (self.boot_wait_s if booting else self.answer_timeout_s)
                wait -= monotonic()
                if wait <= 0:
                    self.unanswered += 1
                    return None
            tcp_fds, mocap_fds = tcp.fds(), mocap_fds_of()
            if relay is not None:
                relay_fds = relay.fds()
            # the select lists (with PX4's connection, without), rebuilt when a part
            # is another list (the ports keep theirs while their sockets stay)
            parts = self._wait_parts
            if (
                not parts
                or tcp_fds is not parts[0]
                or mocap_fds is not parts[1]
                or relay_fds is not parts[2]
            ):
                rest = tcp_fds + mocap_fds + relay_fds
                # each file descriptor's part: 1 TCP port, 2 mocap, 4 relay, 8 PX4
                bit = {fd: b for b, p in ((1, tcp_fds), (2, mocap_fds), (4, relay_fds)) for fd in p}
                bit[cfd] = 8
                self._wait_parts = parts = (tcp_fds, mocap_fds, relay_fds, rest + [cfd], rest, bit)
            # once PX4 answered, its next bytes wait for the next step
            fds = parts[4] if answered else parts[3]
            r = _select(fds, [], [], wait if wait < 0.2 else 0.2)[0]  # min(wait, 0.2)
            if r == [cfd]:  # PX4's answer alone (most steps): no other port is read
                if tcp.waiting:
                    tcp.service(r)
                if relay is not None and relay.tx_idle:  # relay.due(r, relay_fds): it redials
                    self._relay_in(r)
            else:
                bit, hits = parts[5], 0
                for fd in r:
                    hits |= bit[fd]
                if tcp.waiting or hits & 1:
                    tcp.service(r)  # a second client is refused, a silent one timed out
                if hits & 2:
                    self._mocap_in(ready=r)
                # relay.due(r, relay_fds), from what its fds() saw
                if relay is not None and (hits & 4 or relay.tx_idle):
                    self._relay_in(r)
                if answered or not hits & 8:
                    continue
            try:
                data = conn.recv()
            except OSError as exc:
                return self._left(f"PX4's connection broke: {exc.strerror or exc}")
            if not data:
                return self._left("PX4 closed the connection")
            if self._handle(self.end.feed(data)):
                self.answered += 1
                if ticks is None or not ticks.pending:
                    return None
                answered = True  # the ground's command of this capture is still to come
        return ServeEnd("stopped", "stopped")

    def stats(self) -> dict[str, Any]:
        return self._radio_stats(
            {
                "autopilot": "px4",
                "steps": {"answered": self.answered, "unanswered": self.unanswered},
                "px4_rx": {**self.end.stats(), "intervals_ignored": self.intervals_ignored},
                "ground_ticks": None if self.ground_ticks is None else self.ground_ticks.stats(),
                "tcp": self.tcp.stats(),
                "udp": {"mocap": self._mocap_stats()},
            }
        )

    def close(self) -> None:
        self.tcp.close()
        self.mocap.close()
        self._close_relay()
