"""SITL: the FMU plant as a MAVLink vehicle on UDP, on the wall clock or in lockstep.

Two layers, like the co-simulation:

- :class:`SitlVehicle` is clock-agnostic: the SAME vehicle side the co-simulation
  runs (:class:`flypend.harness.core.vehicle_side.VehicleSide`: plant, vehicle node, motion
  capture (:class:`flypend.harness.nodes.sensors.MocapSampler`, sent from its own
  component id 197, pose and marker of one capture in one datagram) and the
  emulated links: one :class:`flypend.link.radio.VirtualChannel` per direction, the
  seeded radio model that co-simulation and
  :class:`flypend.link.transport.WallClockChannel` also run. Here it is driven by
  the server's clock inside the one event loop (no delivery thread), so the wall
  clock and lockstep share one code path and lockstep stays deterministic. Given a
  time it runs every event up to it, each at its exact time ``k / rate``, and
  queues the datagrams to send. It never reads a clock.
- :class:`SitlServer` owns the sockets and the clock. On the wall clock the
  vehicle time is ``time.monotonic() - t0`` (event k at ``t0 + k/rate``, never
  accumulated, so it cannot drift); in lockstep it advances one command period per
  received SET_ATTITUDE_TARGET.

Each UDP port answers one peer, chosen by :class:`flypend.link.peer.PeerGate` (the
project's rule for every UDP server): only a datagram of whole frames with good CRCs
(and valid signatures with a key) moves the reply address, and another system may
not take it while the peer is heard. Refusals are counted per port in the stats.

Vehicle-side rules (the SITL cannot see the controller)
------------------------------------------------------
- **Stand.** Disarmed, the vehicle sits clamped on a stand at the scenario's start
  pose: the plant does not move, motion capture still streams. Arming releases it
  in the air at that pose, with the vehicle node's hold (level, hover thrust).
  Disarming, or touching the ground plane z = 0 of O (e.g. after the failsafe
  LAND), ends the flight: the vehicle is disarmed and put back on the stand.
- **Hand.** ``hand.place_at_s`` after the vehicle first enters OFFBOARD in a flight,
  if it is still in OFFBOARD, a hand places the pendulum at ``(hand.r0_m,
  hand.s0_m)`` (motion capture sees the marker from then on) and holds it for
  ``hand_hold_s``, then lets go. The default hold is the controller's
  ``engage_hold_time`` + ``hand.release_delay_s`` + 0.1 s: long enough for the
  controller to engage balancing (which needs the pendulum upright for
  ``engage_hold_time``), short enough that it does not fight a held pendulum.
- **Drop.** The plant keeps flying after the pendulum falls (``terminate_on_drop``
  is forced off); the drop is reported once.

Lockstep protocol
-----------------
With ``lockstep`` the vehicle clock T moves only in whole command periods
``P = 1 / controller.timing.command_rate`` of the scenario:

1. The SITL announces lockstep with ``MAV_MODE_FLAG_HIL_ENABLED`` (32) in its
   HEARTBEAT ``base_mode``. Before the first command it sends, once a wall second
   and at once when the radio port takes a peer, a *barrier* and then a HEARTBEAT.
2. A barrier is TIMESYNC with ``tc1 = 0`` and ``ts1 = T`` in ns, from the vehicle
   (1/1), sent on every connection after every frame due by T: "my clock is at T
   and you have everything up to T".
3. The controller ticks once per new barrier at ground time T and sends its step as
   one datagram: SET_ATTITUDE_TARGET first, then any COMMAND_LONG and HEARTBEAT, in
   the order they were packed (so signing time stamps stay increasing).
4. Each received datagram from the peer that passes every check of
   :class:`flypend.link.peer.PeerGate` (whole frames, CRCs, signatures when a key
   is set) and whose first frame is a SET_ATTITUDE_TARGET enters the
   emulated uplink at T; the SITL then runs every event in (T, T + P] (plant,
   200 Hz mocap, telemetry, heartbeats, link arrivals at their virtual times, so
   latency and loss apply in virtual time), sends what is due and the barrier for
   T + P, joined into as few datagrams as fit (one per port at 50 Hz; frames whole
   and in order, the barrier last). Other datagrams go to the vehicle node at T,
   past the emulated uplink (so their number, which depends on wall-clock timing,
   cannot change the run).
5. If no command comes for ``lockstep_timeout_s`` of wall time (the controller
   died), the clock runs free on the wall clock, so the offboard-loss failsafe
   fires as on a real vehicle; the next command snaps T up to a multiple of P and
   lockstep resumes. The stats keep the flight as it was after the last step
   (``at_last_step``): the end of the controller's flight, however late the SITL
   is stopped.

A lockstep run from a fresh SITL is deterministic: the same scenario, seed and
controller give the same trajectory, at whatever speed the two processes manage.
"""

from __future__ import annotations

import json
import math
import select
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import StandNodeDriver, VehicleSide
from flypend.harness.core.wiring import (
    MOCAP_COMPONENT,
    signing_config,
)
from flypend.harness.scenario import Scenario
from flypend.link.codec import ThrustScale
from flypend.link.framing import MSGID_SET_ATTITUDE_TARGET
from flypend.link.messages import MAV_MODE_FLAG_HIL_ENABLED
from flypend.link.peer import DEFAULT_PEER_TIMEOUT_S
from flypend.link.radio import channel_record
from flypend.link.transport import UdpPort

__all__ = [
    "MOCAP_COMPONENT",
    "SitlOptions",
    "SitlServer",
    "SitlVehicle",
]


@dataclass(frozen=True)
class SitlOptions:
    """How the SITL vehicle behaves beyond the scenario.

    Attributes
    ----------
    lockstep : bool
        Advance the clock one command period per received command (module doc).
    lockstep_timeout_s : float
        Wall time without a command after which the lockstep clock runs free [s].
    hand_hold_s : float or None
        How long the hand holds the placed pendulum [s]; None: the controller's
        ``engage_hold_time`` + ``hand.release_delay_s`` + 0.1 s (assumed).
    land_after_s : float
        Time in FAILSAFE before LAND [s]. Assumed (PX4 lands on offboard loss).
    signing_key : bytes or None
        MAVLink 2 signing key: everything sent is signed, commands must be.
    mocap_capacity : int
        Samples per pre-drawn noise block (a new block follows from the next seed).
    peer_timeout_s : float
        Wall time after the peer's last verified datagram from which another
        system may take a port's reply address [s] (:mod:`flypend.link.peer`).
    """

    lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    hand_hold_s: float | None = None
    land_after_s: float = 2.0
    signing_key: bytes | None = field(default=None, repr=False)
    mocap_capacity: int = 12_000
    peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S

    def __post_init__(self) -> None:
        if not self.peer_timeout_s > 0:
            raise ValueError(f"peer_timeout_s must be > 0, got {self.peer_timeout_s}")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"lockstep_timeout_s must be > 0, got {self.lockstep_timeout_s}")
        if self.hand_hold_s is not None and not self.hand_hold_s >= 0:
            raise ValueError(f"hand_hold_s must be >= 0, got {self.hand_hold_s}")
        if not self.land_after_s >= 0:
            raise ValueError(f"land_after_s must be >= 0, got {self.land_after_s}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")


class SitlVehicle:
    """The simulated vehicle, clock-agnostic: a :class:`VehicleSide` on a stand,
    whose downlink and mocap arrivals queue for the sockets.

    Call :meth:`advance_to` with non-decreasing times and :meth:`receive` with the
    bytes that arrived at the current time; read :attr:`radio_out`,
    :attr:`mocap_out` and :attr:`events` (and clear them) after each call.

    Parameters
    ----------
    plant : FmuPlant
        An FMU instance (reset here).
    scenario : Scenario
        Radio, mocap, vehicle, hand, biases and plant settings; its controller
        table gives the lockstep period and the default hand hold.
    options : SitlOptions
        SITL behaviour (signing, hand hold, lockstep).
    """

    def __init__(self, plant: FmuPlant, scenario: Scenario, options: SitlOptions) -> None:
        sc = scenario
        self.plant = plant
        self.sc = sc
        self.options = options
        key = options.signing_key
        hold = options.hand_hold_s
        if hold is None:
            hold = sc.controller.modes.engage_hold_time + sc.hand.release_delay_s + 0.1
        self.hand_hold_s = float(hold)
        self.hb_flags = MAV_MODE_FLAG_HIL_ENABLED if options.lockstep else 0
        self.radio_out: list[bytes] = []
        self.mocap_out: list[bytes] = []
        self.driver = StandNodeDriver(
            land_after_s=options.land_after_s,
            hb_flags=self.hb_flags,
            signing=signing_config(key, 0),
        )
        self.side = side = VehicleSide(
            plant,
            sc,
            self.driver,
            self,
            hand_hold_s=self.hand_hold_s,
            terminate_on_drop=False,
            mocap_capacity=options.mocap_capacity,
            mocap_signing=signing_config(key, 1),
        )
        self.vehicle, self.mocap_end, self.idx = side.vehicle, side.mocap_end, side.idx
        self.uplink, self.downlink, self.mocap_ch = side.uplink, side.downlink, side.mocap_ch
        self.g, self.L = side.constants.g, side.constants.L
        self.thrust_scale = ThrustScale(side.constants.a_max)
        self.period = 1.0 / sc.controller.timing.command_rate
        self.t = 0.0

    # --- the peer of the vehicle side: queues for the sockets ------------------------

    def radio(self, t: float, data: bytes) -> None:
        self.radio_out.append(data)

    def mocap(self, t: float, data: bytes) -> None:
        self.mocap_out.append(data)

    # --- the vehicle side's state ------------------------------------------------------

    @property
    def events(self) -> list[tuple[float, str]]:
        """Events since the server last cleared this list: ``(t [s], text)``."""
        return self.side.events

    @property
    def flying(self) -> bool:
        return self.side.flying

    @property
    def flights(self) -> int:
        return self.side.flights

    @property
    def on_vehicle(self) -> bool:
        return self.side.on_vehicle

    @property
    def dropped(self) -> bool:
        return self.side.dropped

    @property
    def released(self) -> bool:
        return self.side.released_at is not None

    @property
    def max_angle_after_release_rad(self) -> float:
        return self.side.max_angle_after_release_rad

    @property
    def sampler(self):  # noqa: ANN201
        return self.side.sampler

    # --- the event loop --------------------------------------------------------------

    def next_event_time(self) -> float:
        """Time [s] of the next periodic event or link arrival."""
        return self.side.next_time()

    def receive(self, data: bytes) -> None:
        """Bytes from the ground arrived at the current time: into the emulated uplink."""
        self.side.send_uplink(self.t, data)

    def receive_direct(self, data: bytes) -> None:
        """Bytes handed to the vehicle node now, past the emulated uplink (lockstep)."""
        self.driver.deliver(self.side, self.t, [(self.t, data)])

    def advance_to(self, t_until: float) -> None:
        """Run every event with time <= ``t_until`` [s], in time order
        (:meth:`VehicleSide.advance_to`; the plant catches up at the next event)."""
        self.side.advance_to(t_until, self)
        if t_until > self.t:
            self.t = t_until

    # --- lockstep and signing ------------------------------------------------------------

    def barrier(self) -> bytes:
        """The lockstep barrier: TIMESYNC(tc1 = 0, ts1 = T [ns]) from the vehicle."""
        return self.vehicle.link.pack_barrier(self.t)

    def heartbeat_now(self) -> bytes:
        """A HEARTBEAT outside the emulated radio (lockstep discovery), signed on the
        direct link id like the barrier: its time stamps never interleave with those
        of frames still in the emulated downlink."""
        return self.vehicle.heartbeat(self.hb_flags, direct=True)

    def update_signing_clock(self, unix_s: float) -> None:
        """Keep outgoing signing time stamps at least at the wall clock."""
        if self.options.signing_key is not None:
            self.vehicle.link.update_signing_clock(unix_s)
            self.mocap_end.update_signing_clock(unix_s)

    def state(self) -> dict[str, float]:
        """Plant truth for status lines: position [m] in O, pendulum angle [rad] and
        pendulum position ``r``, ``s`` [m] relative to the vehicle in O."""
        out = self.plant.read()
        i = self.idx
        r, s = out[i["r"]], out[i["s"]]
        return {
            "x": float(out[i["x"]]),
            "y": float(out[i["y"]]),
            "z": float(out[i["z"]]),
            "pendulum_angle_rad": math.asin(min(1.0, math.hypot(r, s) / self.L)),
            "r": float(r),
            "s": float(s),
        }

    def flight_record(self) -> dict[str, object]:
        """The flight now (plain data): vehicle time [s], mode, flights, pendulum
        released and dropped, the largest pendulum angle since the release [rad] and
        :meth:`state`."""
        return {
            "vehicle_time_s": self.t,
            "mode": self.vehicle.mode.name,
            "flights": self.flights,
            "pendulum_released": self.released,
            "pendulum_dropped": self.dropped,
            "max_angle_after_release_rad": self.max_angle_after_release_rad,
            "state": self.state(),
        }

    def stats(self) -> dict[str, object]:
        """:meth:`flight_record` and the counters of the links (plain data)."""
        return {
            **self.flight_record(),
            "vehicle_rx": self.vehicle.link.stats.as_dict(),
            "commands_clamped": self.vehicle.clamped_commands,
            "unsupported_commands": self.vehicle.unsupported_commands,
            "links": {
                name: channel_record(ch.stats)
                for name, ch in (
                    ("uplink", self.uplink),
                    ("downlink", self.downlink),
                    ("mocap", self.mocap_ch),
                )
            },
        }


class SitlServer:
    """Sockets and clock around a :class:`SitlVehicle`.

    Parameters
    ----------
    vehicle : SitlVehicle
        The simulated vehicle.
    host, port : str, int
        UDP address to listen on (port 0: any free port).
    mocap_port : int or None
        Separate UDP port for the motion-capture stream; None: the radio port.
    out : text stream
        Where event lines go (one per event, flushed).
    """

    def __init__(
        self,
        vehicle: SitlVehicle,
        host: str = "127.0.0.1",
        port: int = 14540,
        mocap_port: int | None = None,
        out: TextIO = sys.stdout,
    ) -> None:
        self.v = vehicle
        self.out = out
        opt = vehicle.options

        key, timeout = opt.signing_key, opt.peer_timeout_s
        self.radio = UdpPort.ground(host, port, "radio", key, timeout)
        try:
            self.mocap = (
                UdpPort.ground(host, mocap_port, "mocap", key, timeout)
                if mocap_port is not None
                else None
            )
        except OSError:
            self.radio.close()
            raise
        self.lockstep = vehicle.options.lockstep
        self._free_since: tuple[float, float] | None = None
        self._at_last_step: dict[str, object] | None = None
        self.steps = 0
        self.max_late_s = 0.0
        self._wall0: float | None = None  # when serve() started
        self._rejected: tuple = (0, 0, 0, 0)[: 3 if mocap_port is None else 4]
        self._last_report = -math.inf
        self._new_peer = False  # the radio port took a peer: discovery at once (lockstep)

    def _say(self, text: str) -> None:
        print(f"[sitl {self.v.t:10.3f}] {text}", file=self.out, flush=True)

    def _ports(self) -> list[UdpPort]:
        return [self.radio] + ([self.mocap] if self.mocap is not None else [])

    def _flush(self) -> None:
        v = self.v
        for frame in v.radio_out:
            self.radio.send(frame)
        v.radio_out.clear()
        mocap = self.mocap or self.radio
        for frame in v.mocap_out:
            mocap.send(frame)
        v.mocap_out.clear()
        for t, text in v.events:
            print(f"[sitl {t:10.3f}] {text}", file=self.out, flush=True)
        v.events.clear()
        self._report_rejections()

    def _flush_step(self) -> None:
        """Lockstep: a step's frames and its barrier, joined into as few datagrams as
        fit (:meth:`UdpPort.send_frames`; one for a step at 50 Hz), the barrier last
        on each port: the client splits them into the same frames in the same order."""
        v = self.v
        barrier = v.barrier()
        if self.mocap is None:
            self.radio.send_frames([*v.radio_out, *v.mocap_out, barrier])
        else:
            self.radio.send_frames([*v.radio_out, barrier])
            self.mocap.send_frames([*v.mocap_out, barrier])
        v.radio_out.clear()
        v.mocap_out.clear()
        for t, text in v.events:
            print(f"[sitl {t:10.3f}] {text}", file=self.out, flush=True)
        v.events.clear()
        self._report_rejections()

    def _report_rejections(self) -> None:
        st = self.v.vehicle.link.stats
        ports = self._ports()
        now = time.monotonic()
        key = (st.rejected, st.corrupted, *(sum(p.gate.refused.values()) for p in ports))
        if key != self._rejected and now - self._last_report >= 1.0:
            self._rejected = key
            self._last_report = now
            reasons = ", ".join(f"{k} {n}" for k, n in sorted(st.rejected_reasons.items()))
            kept = "; ".join(
                f"{p.name} port kept its peer against "
                + ", ".join(f"{k} {n}" for k, n in sorted(p.gate.refused.items()))
                for p in ports
                if p.gate.refused
            )
            self._say(
                f"refused so far: {st.rejected} rejected ({reasons or 'none'}), "
                f"{st.corrupted} corrupted" + (f"; {kept}" if kept else "")
            )

    def _barrier(self) -> None:
        frame = self.v.barrier()
        for p in self._ports():
            p.send(frame)

    def listening_line(self) -> str:
        host, port = self.radio.address
        mocap = f"udp {self.mocap.address[1]}" if self.mocap else "same port, component 197"
        signing = "on" if self.v.options.signing_key is not None else "off"
        return (
            f"listening on udp {host}:{port}; mocap: {mocap}; "
            f"lockstep {'on' if self.lockstep else 'off'}; signing {signing}; "
            f"scenario {self.v.sc.name}"
        )

    def serve(self, should_stop: Callable[[], bool], duration_s: float = math.inf) -> None:
        """Run until ``should_stop()`` or the vehicle clock reaches ``duration_s`` [s]."""
        self._say(self.listening_line())
        self._wall0 = time.monotonic()
        if self.lockstep:
            self._serve_lockstep(should_stop, duration_s)
        else:
            self._serve_realtime(should_stop, duration_s)

    def _receive_all(self, t_of: Callable[[], float]) -> int:
        """Drain the sockets into the vehicle at ``t_of()``, up to a setpoint step
        (then 1: the drain stops there, the next select sees what else came), else 0."""
        for p in self._ports():
            for data, offer in p.drain():
                if offer.changed:
                    self._say(f"{p.name} peer {p.peer[0]}:{p.peer[1]}")
                    self._new_peer = self._new_peer or p is self.radio
                if p is not self.radio:
                    continue  # the mocap port only learns its peer
                # a step: whole frames from the peer, CRC (and signature) good, a
                # setpoint first; anything else never moves the clock
                if (
                    self.lockstep
                    and offer.from_peer
                    and offer.verdict.msgids[0] == MSGID_SET_ATTITUDE_TARGET
                ):
                    self._command_step(data)
                    return 1  # the client waits for this barrier: no empty read
                elif self.lockstep and self._free_since is None:
                    # not a step: handed over at T, outside the emulated uplink, so
                    # stray datagrams (e.g. heartbeats before the first step) neither
                    # move the clock nor shift the radio's random draws
                    self.v.receive_direct(data)
                else:
                    self.v.advance_to(max(self.v.t, t_of()))
                    self.v.receive(data)
        return 0

    def _serve_realtime(self, should_stop: Callable[[], bool], duration_s: float) -> None:
        v = self.v
        wall0 = self._wall0
        socks = [p.udp for p in self._ports()]
        next_sign = 0.0
        while not should_stop() and v.t < duration_s:
            now = time.monotonic() - wall0
            t_next = v.next_event_time()
            if t_next <= now:
                late = now - t_next
                if late > self.max_late_s:
                    self.max_late_s = late
            v.advance_to(min(now, duration_s))
            self._flush()
            if now >= next_sign:
                v.update_signing_clock(time.time())
                next_sign = now + 1.0
            wait = min(v.next_event_time() - (time.monotonic() - wall0), 0.2)
            r, _, _ = select.select(socks, [], [], max(wait, 0.0))
            if r:
                self._receive_all(lambda: time.monotonic() - wall0)

    def _command_step(self, data: bytes) -> None:
        """Lockstep: a setpoint at T, then every event in (T, T + P], then the barrier."""
        v = self.v
        P = v.period
        if self._free_since is not None:
            k = math.ceil(v.t / P - 1e-9)
            v.advance_to(k * P)
            self._free_since = None
            self._say("lockstep: commands again, stepping")
        v.receive(data)
        self.steps += 1
        v.advance_to(round(v.t / P + 1.0) * P)
        self._flush_step()
        self._last_cmd_wall = time.monotonic()

    def _lockstep_now(self) -> float:
        free = self._free_since
        return free[1] + time.monotonic() - free[0] if free is not None else self.v.t

    def _serve_lockstep(self, should_stop: Callable[[], bool], duration_s: float) -> None:
        v = self.v
        socks = [p.udp for p in self._ports()]
        timeout = v.options.lockstep_timeout_s
        self._free_since = None
        self._last_cmd_wall = -math.inf
        stepping = False
        next_discovery = 0.0
        next_sign = 0.0
        while not should_stop() and v.t < duration_s:
            wall = time.monotonic()
            if wall >= next_sign:
                v.update_signing_clock(time.time())
                next_sign = wall + 1.0
            if stepping and self._free_since is None and wall - self._last_cmd_wall > timeout:
                self._at_last_step = v.flight_record()  # the clock has not moved since
                self._free_since = (wall, v.t)
                self._say(f"lockstep: no command for {timeout:g} s, the clock runs free")
            if self._free_since is not None:
                w0, t0 = self._free_since
                v.advance_to(min(t0 + wall - w0, duration_s))
                self._flush()
            discover = wall >= next_discovery or self._new_peer
            if (not stepping or self._free_since is not None) and discover:
                self._barrier()  # first: a client that learns lockstep from the
                if not stepping:  # HEARTBEAT has its barrier by then
                    self.radio.send(v.heartbeat_now())
                next_discovery = wall + 1.0
            self._new_peer = False
            if self._free_since is not None:
                wait = min(v.next_event_time() - (v.t), 0.2)
            else:
                wait = 0.2
            r, _, _ = select.select(socks, [], [], max(wait, 0.0))
            if r:
                if self._receive_all(self._lockstep_now):
                    stepping = True

    def stats(self) -> dict[str, object]:
        """Vehicle and socket counters, lockstep steps, wall-clock lateness, and
        ``at_last_step``: :meth:`SitlVehicle.flight_record` after the latest lockstep
        step (None before the first, and on the wall clock)."""
        d = self.v.stats()
        d["wall_s"] = 0.0 if self._wall0 is None else time.monotonic() - self._wall0
        d["lockstep_steps"] = self.steps
        if not self.lockstep or not self.steps:
            d["at_last_step"] = None
        elif self._free_since is not None:
            d["at_last_step"] = self._at_last_step
        else:
            d["at_last_step"] = self.v.flight_record()
        d["max_late_s"] = self.max_late_s
        d["udp"] = {p.name: p.stats() for p in self._ports()}
        return d

    def stats_line(self) -> str:
        """One line: ``stats {json}``."""
        from flypend.harness.results import jsonable  # strict JSON: NaN and inf as null

        strict = json.dumps(jsonable(self.stats()), sort_keys=True, allow_nan=False, default=float)
        return "stats " + strict

    def close(self) -> None:
        for p in self._ports():
            p.close()
