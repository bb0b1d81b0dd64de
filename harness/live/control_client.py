"""``flypend control``: the controller, unchanged, against any MAVLink vehicle.

The client runs the SAME :class:`flypend.harness.nodes.ground.GroundNode` and
:class:`flypend.controllers.controller.PendulumController` as the co-simulation,
behind pymavlink connection strings (``udpout:127.0.0.1:14540``, ``udpin:0.0.0.0:14550``,
``tcp:127.0.0.1:5760``, ``/dev/ttyUSB0`` with a baud rate): the flypend SITL, PX4,
ArduPilot or a serial radio. The sequence is PX4's offboard recipe:

1. send a ground-station HEARTBEAT once a second until the vehicle's HEARTBEAT, its
   hover throttle (PARAM_REQUEST_READ) and a steady pose stream arrive (mocap, or the
   autopilot's estimate, asked for with MAV_CMD_SET_MESSAGE_INTERVAL);
2. stream SET_ATTITUDE_TARGET at the controller's rate (50 Hz) from the first tick,
   and request arming (COMMAND_LONG 400) until the vehicle reports armed;
3. once armed and with the stream flowing, request OFFBOARD (COMMAND_LONG 176,
   p1 = 1, p2 = 6; on ArduPilot GUIDED_NOGPS, p2 = 20) until the vehicle reports it;
   refusals are retried while they may pass, up to ``wait_s``;
4. fly the scenario for ``duration_s`` in offboard, then stop sending and run the exit
   steps: LAND, wait for landed, disarm (as the options ask).

The flight ends with a result of :data:`EXIT_CODES` (``vehicle_lost`` when the
heartbeat goes silent, ``refused``, ``no_mocap``, ``dropped``, ``grounded`` when the
vehicle lands or disarms unasked, ``pose_jumps``, ...). The vehicle's state is taken
only from its autopilot component (:class:`~flypend.harness.nodes.ground.GroundNode`).
The ground's HEARTBEAT goes out at least once a second of wall time on every
connection, whatever drives the ticks, so that the ground keeps the ports it is the
peer of (a physics back-end's motion capture) when the ticks stop.

Frames and clocks
-----------------
The controller's frame O is turned about z to the heading held (the vehicle's at the
first pose sample after the pre-flight summary, or ``yaw_deg``):
:class:`~flypend.harness.core.ground_side.Reframe` rotates poses and markers into it.
Ground time is the clock of the pose stamps (see
:class:`~flypend.harness.live.ground_clock.GroundClock`, which also refuses implausible
stamps); in lockstep (module :mod:`flypend.harness.live.sitl`) it is the vehicle's
barrier time and the client ticks once per barrier.

Parts
-----
The ground itself (controller, ground node, recording) is
:class:`~flypend.harness.core.ground_side.GroundSide`, the one :mod:`flypend.harness.cosim
.master` drives on its virtual clock. This module is its driver on real transports: the
clocks, the routing of received bytes, the three flight loops (wall clock, stamps,
lockstep), the checks during the flight and the summary. The steps before the first
tick are :mod:`~flypend.harness.live.client_handshake`, those after the stream
:mod:`~flypend.harness.live.client_exit`; the options, limits and exit codes
:mod:`~flypend.harness.live.client_options`.
"""

from __future__ import annotations

import csv
import json
import math
import queue
import select
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from flypend.controllers.controller import DIAGNOSTIC_KEYS, PendulumController
from flypend.controllers.modes import Mode
from flypend.controllers.observer import marker_position
from flypend.fmu import spec
from flypend.harness.core.flight_log import CONTROL_LOG_COLUMNS
from flypend.harness.core.ground_side import GroundSide, Reframe
from flypend.harness.core.wiring import GROUND_COMPONENT, GROUND_SYSTEM, signing_config
from flypend.harness.live.client_exit import ExitSteps
from flypend.harness.live.client_handshake import Handshake
from flypend.harness.live.client_options import (
    DISCOVERY_HEARTBEAT_PERIOD_S,
    EXIT_CODES,
    EXIT_MEANINGS,
    HEARTBEAT_PERIOD_S,
    HOVER_PARAMS,
    MAX_BARRIER_STEP_S,
    MAX_POSE_REINITS,
    NO_MOCAP_END_S,
    SIMULATOR_PARAMS,
    ClientError,
    ClientOptions,
    Confirmation,
)
from flypend.harness.live.ground_clock import GroundClock
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.nodes.pose_forward import ForwardOptions, Pose, PoseForward
from flypend.harness.nodes.recording import NULL_RECORDER, Recorder
from flypend.harness.nodes.safety import Breach, SafetyMonitor
from flypend.harness.scenario import Scenario
from flypend.link import external_nav as _xn
from flypend.link import frames as _f
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.events import EventMetadata
from flypend.link.framing import (
    MSGID_ATT_POS_MOCAP,
    MSGID_PENDULUM_MARKER,
    MSGID_TIMESYNC,
    FrameSplitter,
    frame_msgid,
    frame_stamp_s,
)
from flypend.link.messages import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MocapPose,
)
from flypend.link.transport import Transport, UdpTransport
from flypend.link.vehicle_status import has_local_position_only

__all__ = [
    "ClientOptions",
    "ControlClient",
    "GroundClock",
    "ClientError",
    "LOG_COLUMNS",
    "EXIT_CODES",
    "EXIT_MEANINGS",
    "HOVER_PARAMS",
    "SIMULATOR_PARAMS",
    "Confirmation",
]

#: Columns of the ``--log`` CSV (:data:`flypend.harness.core.flight_log.CONTROL_LOG_COLUMNS`).
LOG_COLUMNS = CONTROL_LOG_COLUMNS
_D_REINITS = DIAGNOSTIC_KEYS.index("gate_reinits")
_D_POSE = [DIAGNOSTIC_KEYS.index(f"est_{n}") for n in ("x", "y", "z", "alpha", "beta", "gamma")]


class _Reader(threading.Thread):
    """A connection's reader: each datagram (or chunk of a stream) into the queue with
    its arrival time. :meth:`pause` parks it (:attr:`parked` is set once everything
    it read is in the queue), so that the flight loop can read the connection itself;
    :meth:`resume` hands the connection back."""

    def __init__(self, transport: Transport, idx: int, q: queue.Queue) -> None:
        super().__init__(name=f"mavlink-reader-{idx}", daemon=True)
        self.transport, self.idx, self.q = transport, idx, q
        self.stopped = threading.Event()
        self.error: BaseException | None = None
        """The latest error of the transport (a motion-capture source that stopped)."""
        self.reported = ""
        self._go = threading.Event()
        self._go.set()
        self.parked = threading.Event()

    def pause(self) -> None:
        self._go.clear()

    def resume(self) -> None:
        self.parked.clear()
        self._go.set()

    def run(self) -> None:
        tx, q, idx = self.transport, self.q, self.idx
        # a motion-capture source gives each datagram with its frame's arrival time and
        # the latency the system reported (mocap_source.SourceTransport)
        stamped = getattr(tx, "recv_stamped", None)
        while not self.stopped.is_set():
            if not self._go.is_set():
                self.parked.set()
                self._go.wait(0.1)
                continue
            try:
                if stamped is not None:
                    got = stamped(0.1)
                    if got is not None:
                        data, arrival, age = got
                        q.put((arrival, idx, data, age))
                    continue
                data = tx.recv(0.1)
            except (OSError, ValueError) as exc:  # ValueError: closed under us
                if self.stopped.is_set():
                    return
                self.error = exc
                time.sleep(0.05)
                continue
            if data:
                q.put((time.monotonic(), idx, data))


class ControlClient(Handshake, ExitSteps):
    """The ground station of one flight over real transports.

    Parameters
    ----------
    scenario : Scenario
        Controller configuration, flight duration, nominal mocap latency.
    radio : Transport
        The vehicle's MAVLink connection (commands, telemetry, and mocap unless
        ``mocap`` is given).
    mocap : Transport or None
        A separate motion-capture connection.
    options : ClientOptions
    out : text stream
        Where event lines go.
    recorder : Recorder
        Where the flight is recorded (``--rerun``).
    confirm : Confirmation or None
        Asks the operator to confirm the pre-flight summary before arming, when the
        vehicle is not known to be a simulator; None: never asked.
    kill : callable or None
        True once the operator asks to kill the flight (the kill key, SIGUSR1): flight
        termination at once.
    """

    def __init__(
        self,
        scenario: Scenario,
        radio: Transport,
        mocap: Transport | None = None,
        options: ClientOptions | None = None,
        out: TextIO = sys.stdout,
        *,
        recorder: Recorder = NULL_RECORDER,
        confirm: Confirmation | None = None,
        kill: Callable[[], bool] | None = None,
    ) -> None:
        self.sc = scenario
        self.recorder = recorder
        self.options = opt = options or ClientOptions()
        self.out = out
        self.transports = [radio] + ([mocap] if mocap is not None else [])
        a_max = scenario.plant.get("a_max")
        full = opt.full_thrust_mps2 or float(a_max if a_max is not None else spec.default("a_max"))
        self.full_thrust_mps2 = full
        scale = ThrustScale(full)
        key = opt.signing_key
        self.vehicle_pose = opt.pose_source == "vehicle"
        self.mocap_clock = GroundClock(scenario.mocap.link.latency_s)
        lat = opt.telemetry_latency_s
        self.vehicle_clock = GroundClock(scenario.downlink.latency_s if lat is None else lat)
        # the clock of the pose samples is the ground clock
        self.clock = self.vehicle_clock if self.vehicle_pose else self.mocap_clock
        metadata = EventMetadata.load(opt.px4_events) if opt.px4_events else None
        heading = None if opt.yaw_deg is None else math.radians(90.0 - opt.yaw_deg)
        self.core = GroundSide(
            scenario.controller,
            LinkEnd.ground(
                thrust_scale=scale,
                signing=signing_config(key, 2),
                vehicle_system=opt.vehicle_system,
                vehicle_component=opt.vehicle_component,
                framing=radio.framing,
            ),
            LinkEnd.mocap(
                system_id=GROUND_SYSTEM,
                component_id=GROUND_COMPONENT,
                peer_system=opt.mocap_system,
                signing=signing_config(key, 3),
            ),
            recorder=recorder,
            feed=False,  # the client records the events as it says them
            reframe=self._on_stamp,
            heading=heading,
            request_offboard=True,
            request_arm=True,
            pose_source=opt.pose_source,
            event_metadata=metadata,
            vehicle_component=opt.vehicle_component,
        )
        self.frame: Reframe = self.core.frame
        self.ground = self.core.node
        self.period = 1.0 / scenario.controller.timing.command_rate
        self.duration_s = opt.duration_s if opt.duration_s is not None else scenario.duration_s
        self.lockstep = False
        self._splitters = [FrameSplitter() for _ in self.transports]
        self._framing = [t.framing for t in self.transports]
        self._barriers = [-math.inf for _ in self.transports]
        self._barrier_wall = [-math.inf for _ in self.transports]  # when each was taken
        self.barriers_refused = 0
        self._lockstep_base: float | None = None
        self._arrival = 0.0
        self._age: float | None = None
        self._last_hb_local = -math.inf
        self._last_hb_seen = -math.inf
        self._handshake_end = math.inf
        self._first_hb_local = math.inf
        self._mode_since = 0.0
        self.ticks = 0
        self.ticks_skipped = 0  # wall clock: grid ticks skipped after a stall
        self.first_tick_g = math.nan
        self.max_tick_late_s = 0.0
        self.g = 0.0
        self._last_tick_g = -math.inf
        self._modes_seen: list[str] = []
        self._vehicle_modes: list[dict[str, object]] = []
        self._printed_ground = 0
        self.offboard_at: float | None = None
        self._ended: str | None = None  # a result the vehicle or the feed forced
        self._airborne = False  # EXTENDED_SYS_STATE IN_AIR seen in offboard
        self._reinits_at_offboard = 0.0
        self._interleaved_at_offboard = 0
        self._hb_sent = -math.inf
        self._unsigned_since = math.inf
        self._unsigned_base = (0, 0)
        self.autopilot: str | None = None
        self.hover_thrust: float | None = None
        self.exit_steps: list[str] = []
        self._log = None
        self._confirm = confirm
        self._kill = kill or (lambda: False)
        self.safety = SafetyMonitor(opt.safety)
        self.breach: Breach | None = None
        """Why the safety rules ended the flight (fence, tilt, drop), None if they did not."""
        self.simulator: bool | None = None
        self.preflight: list[str] = []
        self.terminated: str | None = None
        """The flight termination's outcome, None if none was sent."""
        self._readers: list[_Reader] = []
        # the pose to the autopilot's estimator: the core is built once the autopilot
        # is known (its messages and the EKF origin depend on it)
        self.forward: PoseForward | None = None
        self._forward_end = None
        if opt.forward_rate_hz is not None:
            self._forward_end = LinkEnd.mocap(
                system_id=opt.vehicle_system,
                component_id=_xn.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                peer_system=opt.vehicle_system,
                signing=signing_config(key, 6),
                framing=radio.framing,
            )
            self.ground.pose_listener = self._on_mocap_pose
        self._tip: tuple[float, float, float] | None = None
        self._tip_asked = False
        self._terminating = False
        self._heading_said = False

    @property
    def controller(self) -> PendulumController:
        """The ground side's controller (:class:`GroundSide`; replaced before the first
        tick when the vehicle calls for its thrust estimator or ground state)."""
        return self.core.controller

    # --- receiving --------------------------------------------------------------------

    def _on_stamp(self, stamp_s: float) -> float | None:
        if self.lockstep:
            return self._lockstep_base
        if not self.clock.observe(stamp_s, self._arrival, self._age):
            return None
        return self.clock.base

    def _say(self, text: str) -> None:
        print(f"[control {self.g:9.3f}] {text}", file=self.out, flush=True)
        self.recorder.event(self.g, text)

    def _sender_time(self, clock: GroundClock, local: float, frame: bytes) -> float:
        """Arrival time on the sender's clock (for the link's stamp-age statistics)."""
        if self.lockstep:
            b = max(self._barriers)
            return b if b > -math.inf else 0.0
        if clock.ready:
            return clock.stamp_clock(local)
        return math.nan

    def _route(self, arrival: float, idx: int, data: bytes, age: float | None = None) -> None:
        """Bytes of connection ``idx`` that arrived at ``arrival`` [s, local]; ``age`` the
        age on arrival a motion-capture source reported [s], None if not."""
        sp = self._splitters[idx]
        frames = sp.feed(data)
        if self._framing[idx] == "datagram":
            sp.flush()
        self._arrival = arrival
        self._age = age
        gn = self.ground
        for f in frames:
            msgid = frame_msgid(f)
            if msgid == MSGID_ATT_POS_MOCAP or msgid == MSGID_PENDULUM_MARKER:
                t = self._sender_time(self.mocap_clock, arrival, f)
                if t != t:  # the first sample: its age is the nominal latency
                    t = frame_stamp_s(f) + self.mocap_clock.nominal_latency_s
                gn.receive_mocap(t, f, local_s=arrival)
            elif msgid == MSGID_TIMESYNC:
                self._on_timesync(idx, f)
            else:
                t = self._sender_time(self.vehicle_clock, arrival, f)
                if t != t:
                    t = (frame_stamp_s(f) or 0.0) + self.vehicle_clock.nominal_latency_s
                gn.receive_radio(t, f, local_s=arrival)
                if gn.last_heartbeat_t != self._last_hb_seen:
                    self._last_hb_seen = gn.last_heartbeat_t
                    self._last_hb_local = arrival

    # --- the pose to the autopilot's estimator (--forward-pose) --------------------------

    def _start_forwarding(self) -> None:
        """Build the forwarder once the autopilot is known."""
        opt = self.options
        if self._forward_end is None or self.forward is not None:
            return
        try:
            fo = ForwardOptions(
                autopilot=self.autopilot,
                rate_hz=opt.forward_rate_hz,
                message=opt.forward_message,
                frame=opt.forward_frame,
                system_id=opt.vehicle_system,
            )
        except ValueError as exc:
            raise ClientError(f"--forward-pose: {exc}") from None
        self.forward = PoseForward(self._forward_end, fo)
        self._say(
            f"forwarding the motion-capture pose to the {self.autopilot} estimator as "
            f"{fo.message} at up to {fo.rate_hz:g} Hz"
        )

    def _on_mocap_pose(self, msg: MocapPose, local: float) -> None:
        fw = self.forward
        if fw is None:
            return
        fw.offer(Pose(msg.time_usec * 1e-6, msg.position_o, msg.quat_o_flu, local))
        self._forward_send(local)

    def _forward_send(self, now: float) -> None:
        fw = self.forward
        if fw is None:
            return
        if "origin" in self.ground.status:
            fw.origin_reported()
        data = fw.housekeeping(now, heartbeat=False) + fw.due(now)
        if data:
            self.transports[0].send(data)
        for text in fw.events:
            self._say(f"forward-pose: {text}")
        fw.events.clear()

    # --- the pendulum's predicted tip (a motion-capture source without a marker body) -----

    def _publish_tip(self) -> None:
        """After a tick: where the controller expects the pendulum's marker [m, O of the
        pose source], from its projected estimate; None without a pendulum estimate."""
        d = self.controller.diagnostics()
        state = [d.get(f"est_{n}", math.nan) for n in ("x", "y", "z", "alpha", "beta", "gamma")]
        r, s_ = d.get("est_r", math.nan), d.get("est_s", math.nan)
        if not all(map(math.isfinite, (*state, r, s_))):
            self._tip = None
            return
        x, y, z, a, b, c = state
        q = _f.euler_zyx_to_quat(c, b, a)
        m = marker_position((x, y, z), q, r, s_, self.controller.config.plant)
        self._tip = self.frame.to_source(m) if all(map(math.isfinite, m)) else None

    def predicted_tip(self) -> tuple[float, float, float] | None:
        """The pendulum marker the controller expects [m, O of the pose source], or None;
        safe to call from a reader thread (it reads one tuple). The estimate is the one
        the last tick projected over the command latency, so it is at most a command
        period old for the frames that arrive before the next tick."""
        self._tip_asked = True
        return self._tip

    def _on_timesync(self, idx: int, frame: bytes) -> None:
        # each connection's barriers through the link end that reads its signing streams
        end = self.ground.radio if idx == 0 else self.ground.mocap
        t = end.read_barrier(frame, self.options.vehicle_system)
        if t is None:
            return
        hb = self.ground.vehicle_heartbeat
        if hb is not None and not self.lockstep_of(hb):
            return  # a time-sync request of an autopilot (ArduPilot sends them), no barrier
        last, now = self._barriers[idx], time.monotonic()
        if last > -math.inf and not (
            t <= last + MAX_BARRIER_STEP_S + (now - self._barrier_wall[idx])
        ):
            self.barriers_refused += 1  # e.g. ts1 = 2**63-1: refused, counted
            return
        if t > last:
            self._barriers[idx], self._barrier_wall[idx] = t, now

    def _send_heartbeat(self) -> None:
        hb = self.ground.heartbeat()
        for tx in self.transports:
            tx.send(hb)
        self._hb_sent = time.monotonic()

    def _keepalive(self) -> None:
        """A ground HEARTBEAT on every connection if none went out for
        :data:`HEARTBEAT_PERIOD_S` of wall time (:data:`DISCOVERY_HEARTBEAT_PERIOD_S`
        until the vehicle is heard): the ground stays the peer of the ports it talks to
        whether or not anything ticks (lockstep barriers, pose stamps)."""
        now = time.monotonic()
        heard = self.ground.vehicle_heartbeat is not None
        if now - self._hb_sent >= (HEARTBEAT_PERIOD_S if heard else DISCOVERY_HEARTBEAT_PERIOD_S):
            self._send_heartbeat()
        self._forward_send(now)

    def _drain(self, q: queue.Queue, timeout: float) -> bool:
        self._keepalive()
        try:
            item = q.get(timeout=max(min(timeout, 0.1), 0.0))
        except queue.Empty:
            return False
        self._route(*item)
        deadline = time.monotonic() + 0.05  # back to the caller's stop check soon
        while time.monotonic() < deadline:
            try:
                item = q.get_nowait()
            except queue.Empty:
                return True
            self._route(*item)
        return True

    # --- ticking ----------------------------------------------------------------------

    def _arm_order(self) -> None:
        """PX4 arms in the mode it is in, LOITER on the ground, which needs a global
        position: while its estimator has a local position only (ESTIMATOR_STATUS with
        pos_horiz_rel, without pos_horiz_abs: a motion-capture room), request OFFBOARD
        first and arm in it. With no position yet (a GPS fix to come) the usual order
        waits for it: armed in OFFBOARD then, PX4 SIH's estimate jumped by up to 1 m
        when its GPS was fused. ArduPilot arms in its current mode and then takes
        GUIDED_NOGPS, with or without a position."""
        gn = self.ground
        est = gn.status.get("estimator")
        first = self.autopilot == "px4" and est is not None and has_local_position_only(est)
        if first != gn.offboard_first:
            gn.offboard_first = first
            self._say(
                "PX4 has no global position: requesting OFFBOARD first, then arming in it"
                if first
                else f"arming first, then {gn.offboard_mode.name}"
            )

    def _tick(self, g: float, with_heartbeat: bool) -> None:
        self.g = g
        if not self.ground.vehicle_armed:
            self._arm_order()
        # one datagram per step, frames in the order they were packed (and signed):
        # the SET_ATTITUDE_TARGET first, then mode/arm requests and the heartbeat
        frames = self.core.tick(g)
        if with_heartbeat:
            hb = self.ground.heartbeat()
            frames.append(hb)
            for tx in self.transports[1:]:
                tx.send(hb)
            self._hb_sent = time.monotonic()
        self.transports[0].send(b"".join(frames))
        if self._tip_asked:
            self._publish_tip()
        if g >= self.recorder.next_ground_t:
            self.core.record(g)
        if self._log is not None:
            gn = self.ground
            d = self.controller.diagnostics()
            self._log.writerow(
                [g, int(gn.vehicle_armed), int(gn.vehicle_offboard)]
                + [d.get(k, math.nan) for k in DIAGNOSTIC_KEYS]
            )
        hb = self.ground.vehicle_heartbeat
        if hb is not None:
            vm = self._vehicle_modes
            if not vm or (vm[-1]["custom_mode"], vm[-1]["armed"]) != (hb.custom_mode, hb.armed):
                vm.append({"t": g, "custom_mode": hb.custom_mode, "armed": bool(hb.armed)})
        if not self.ticks:
            self.first_tick_g = g
        self.ticks += 1
        self._last_tick_g = g
        self._report(g)

    def _report(self, g: float) -> None:
        for r in self._readers:
            err, r.error = r.error, None
            if err is not None and str(err) != r.reported:
                r.reported = str(err)
                self._say(f"connection {r.idx}: {err}")
        ev = self.ground.events
        for _t, text in ev[self._printed_ground :]:
            self._say(f"vehicle link: {text}")
        self._printed_ground = len(ev)
        for text in self.clock.events:
            self._say(f"clock: {text}")
        self.clock.events.clear()
        cev = getattr(self.controller, "events", None)
        while cev:
            _t, text = cev.popleft()
            self._say(f"controller: {text}")
        if self.frame.heading is not None and not self._heading_said and self.ticks:
            self._heading_said = True
            self._say(
                f"heading held: {90.0 - math.degrees(self.frame.heading):.1f} deg (compass); "
                "frame O's x axis points there"
            )
        mode = self.controller.mode.name
        if not self._modes_seen or self._modes_seen[-1] != mode:
            self._modes_seen.append(mode)
            self._mode_since = g
            self._say(f"controller: {mode}")
        gn = self.ground
        if self.offboard_at is None:
            if gn.vehicle_offboard and gn.vehicle_armed:
                self.offboard_at = g
                self._reinits_at_offboard = self.controller.diagnostic_values()[_D_REINITS]
                self._interleaved_at_offboard = self.clock.interleaved
                if self.controller.on_ground:  # rest height from here: EKF drift before
                    self.controller.set_on_ground(True)  # arming is no climb
                self._say(f"in offboard; flying {self.sc.name} for {self.duration_s:g} s")
        elif self._ended is None and not self.exit_steps:
            self._check_flight(gn)

    def _check_flight(self, gn: GroundNode) -> None:
        """During the flight: end it if the vehicle landed, disarmed or left offboard
        unasked, if the pose feed jumped more than :data:`MAX_POSE_REINITS` times, or if
        two pose feeds interleave (:class:`GroundClock`)."""
        if gn.landed_state == MAV_LANDED_STATE_IN_AIR:
            self._airborne = True
        why = None
        breach = None if not gn.vehicle_armed else self._safety_breach()
        if not gn.vehicle_armed:
            why, text = "grounded", "the vehicle disarmed during the flight; stopping"
        elif breach is not None:
            self.breach = breach
            why, text = breach.reason, f"{breach.text}; stopping ({breach.action})"
        elif self._airborne and gn.landed_state == MAV_LANDED_STATE_ON_GROUND:
            why, text = "grounded", "the vehicle reports on the ground after lift-off; stopping"
        elif not gn.vehicle_offboard:
            why, text = "left_offboard", "the vehicle left offboard; stopping"
        else:
            n = self.controller.diagnostic_values()[_D_REINITS] - self._reinits_at_offboard
            if n > MAX_POSE_REINITS:
                why = "pose_jumps"
                text = f"the pose feed jumped: estimate re-initialised {n:g} times; stopping"
            elif self.clock.interleaved > self._interleaved_at_offboard:
                why = "pose_jumps"
                text = "two pose feeds interleave (stamps refused as out of order); stopping"
        if why is not None:
            self._ended = why
            self._say(text)

    def _safety_breach(self) -> Breach | None:
        """The safety rules on the tick's projected estimate, turned back into the pose
        source's O (fence, tilt), and the controller's mode (a drop: hold, then land)."""
        lim = self.safety.limits
        if lim.fence is None and lim.max_tilt_deg is None:  # no pose rule: nothing to check
            return self.safety.check_drop(self.g, self.controller.mode is Mode.DROPPED)
        d = self.controller.diagnostic_values()
        est = [d[i] for i in _D_POSE]
        if all(map(math.isfinite, est)):
            x, y, z, a, b, c = est
            breach = self.safety.check_pose(
                self.frame.to_source((x, y, z)), _f.euler_zyx_to_quat(c, b, a)
            )
            if breach is not None:
                return breach
        return self.safety.check_drop(self.g, self.controller.mode is Mode.DROPPED)

    def _check_vehicle(self) -> None:
        """Raise ClientError(vehicle_lost) if the vehicle's heartbeat went silent."""
        silent = time.monotonic() - self._last_hb_local
        if silent > self.options.heartbeat_timeout_s:
            raise ClientError(
                f"no HEARTBEAT from the vehicle for {silent:.1f} s "
                f"(--heartbeat-timeout {self.options.heartbeat_timeout_s:g} s)",
                "vehicle_lost",
            )

    def _done(self, g: float) -> str | None:
        self._check_vehicle()
        if self._ended is not None:
            return self._ended
        if self.offboard_at is not None and g - self.offboard_at >= self.duration_s:
            mode = self.controller.mode
            if mode is Mode.NO_MOCAP:
                if g - self._mode_since < NO_MOCAP_END_S:
                    return None  # a gap at the very end: give the samples a chance
                return "no_mocap"
            if Mode.DROPPED.name in self._modes_seen:
                if self.breach is None:  # the drop came within drop_hold_s of the end
                    self.breach = Breach("dropped", "land", "the pendulum dropped; landing")
                return "dropped"
            if self.ground.landed_state == MAV_LANDED_STATE_ON_GROUND:
                self._say("the vehicle reports on the ground at the end: it never took off")
                return "grounded"
            return "flight complete"
        if self.offboard_at is None and self.ticks:
            gn = self.ground
            what = "arm" if not gn.vehicle_armed else "enter offboard"
            r = gn.final_refusal
            if r is not None:
                raise ClientError(f"the vehicle did not {what}: {r}", "refused")
            r = gn.refusal
            if time.monotonic() > self._handshake_end:
                why = f": {r}" if r is not None else ""
                if not why and gn.last_reason:
                    why = f" (last text: {gn.last_reason})"
                raise ClientError(
                    f"the vehicle did not {what} within --wait {self.options.wait_s:g} s{why}",
                    "refused",
                )
        return None

    # --- the flight -------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> dict[str, object]:
        """Fly; return the summary (also printed as one ``control stats`` line).

        Raises
        ------
        ClientError
            The flight could not start or ended abnormally; ``result`` says how (the
            summary is printed first, with that result).
        """
        q: queue.Queue = queue.Queue()
        readers = [_Reader(tx, i, q) for i, tx in enumerate(self.transports)]
        self._readers = readers
        for r in readers:
            r.start()
        asked_to_stop = should_stop

        def should_stop() -> bool:  # a kill stops whatever runs, then terminates
            return asked_to_stop() or self._kill()

        why = "error"
        error: ClientError | None = None
        log_file = None
        if self.options.log_path is not None:  # whole at its name once the client ends
            from flypend.harness.results import PendingFile

            log_file = PendingFile(self.options.log_path)
            self._log = csv.writer(log_file.file)
            self._log.writerow(LOG_COLUMNS)
        try:
            try:
                if self.options.setup_signing:
                    self._setup_signing(q, should_stop)
                self._wait_for_vehicle(q, should_stop)
                if not should_stop():
                    self._preflight(q, should_stop)
                if should_stop():  # before the stream: nothing flew
                    why = "interrupted"
                elif self.lockstep:
                    why = self._fly_lockstep(q, should_stop)
                elif self.options.tick_clock == "stamps":
                    why = self._fly_stamps(q, should_stop)
                else:
                    why = self._fly_realtime(q, should_stop)
            except ClientError as exc:
                error, why = exc, exc.result
                self._say(f"error: {exc}")
            if self._kill() and why in ("interrupted", "flight complete"):
                why = "killed"
                self._say("kill: flight termination")
            if why in ("fence", "tilt", "killed"):
                error = ClientError(self.breach.text if self.breach else "killed", why)
            if self.ticks:
                self._say(f"stopping the setpoint stream ({why})")
            else:
                self._say(f"stopping before the setpoint stream started ({why})")
            if (self.ticks or why == "killed") and why != "vehicle_lost":
                try:
                    ok = self._exit_steps(q, should_stop, why)
                except ClientError as exc:
                    ok = True
                    self._say(f"error: {exc}")
                    if error is None:
                        error, why = exc, exc.result
                if not ok and why in ("flight complete", "interrupted"):
                    why = "not_landed"
                    error = ClientError("the vehicle did not report landed; not disarmed", why)
        finally:
            for r in readers:
                r.stopped.set()
            for r in readers:
                r.join(timeout=1.0)
            if log_file is not None:
                self._log = None
                log_file.commit()
        summary = self.summary(why)
        from flypend.harness.results import jsonable  # strict JSON: NaN and inf as null

        strict = json.dumps(jsonable(summary), sort_keys=True, allow_nan=False, default=float)
        print("control stats " + strict, file=self.out)
        self.out.flush()
        if error is not None:
            raise error
        return summary

    def _send_command(self, frame: bytes) -> None:
        self.transports[0].send(frame)

    def _fly_realtime(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        clock, P = self.clock, self.period
        k = math.ceil(clock.ground(time.monotonic()) / P)
        hb_every = max(1, round(1.0 / P))
        caught_up = False
        while not should_stop():
            t_tick = clock.local(k * P)
            now = time.monotonic()
            if now < t_tick:
                self._drain(q, t_tick - now)
                continue
            late = now - t_tick
            if late > 5 * P and not caught_up:
                # the process stalled: first what arrived meanwhile (the newest pose is
                # in the backlog), once, then the tick
                caught_up = True
                self._drain(q, P)
                continue
            caught_up = False
            if late > self.max_tick_late_s:
                self.max_tick_late_s = late
            if late > 5 * P:  # the process stalled: skip the missed ticks, keep the grid
                k_now = math.ceil(clock.ground(now) / P)
                self.ticks_skipped += max(0, k_now - k)
                k = max(k, k_now)
            self._tick(k * P, k % hb_every == 0)
            k += 1
            why = self._done(self.g)
            if why:
                return why
        return "interrupted"

    def _stamp_ground(self) -> float:
        clock = self.clock
        return clock.last_stamp - clock.base if clock.ready else -math.inf

    def _fly_stamps(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        """Tick at every ``k P`` of ground time the accepted pose stamps reach.

        Items are routed one at a time and the due ticks run before the next one, so
        the controller sees the same samples before each tick whatever the wall-clock
        pacing (a burst of queued samples is not read ahead of its ticks). On UDP the
        loop reads the sockets itself once the readers have parked, as in lockstep
        (what they read before is routed first, in order): no hand-over between threads
        for each of the 200 captures and the telemetry datagrams a second.
        """
        P = self.period
        k = max(0, math.floor(self._stamp_ground() / P + 1e-9))
        hb_every = max(1, round(1.0 / P))
        last_tick = time.monotonic()
        readers = self._readers
        own = False  # the readers parked: this loop reads the connections
        direct = self._park_readers()
        try:
            while not should_stop():
                while k * P <= self._stamp_ground() + 1e-9:
                    self._tick(k * P, k % hb_every == 0)
                    k += 1
                    last_tick = time.monotonic()
                    why = self._done(self.g)
                    if why:
                        return why
                self._keepalive()  # no stamp, no tick: the heartbeat goes on
                if not own and direct and all(r.parked.is_set() for r in readers):
                    try:  # what the readers read before they parked, one at a time
                        item = q.get_nowait()
                    except queue.Empty:
                        own = True
                    else:
                        self._route(*item)
                        continue
                if own:
                    got = self._read_ready(0.1, each=False)
                else:
                    try:
                        item = q.get(timeout=0.1)
                        got = True
                    except queue.Empty:
                        got = False
                    if got:
                        self._route(*item)
                if not got:
                    self._check_vehicle()
                    silent = time.monotonic() - last_tick
                    if silent > self.options.heartbeat_timeout_s:
                        raise ClientError(
                            f"no motion-capture stamp for {silent:.1f} s (--tick-clock stamps)",
                            "no_mocap",
                        ) from None
        finally:
            if direct:
                for r in readers:
                    r.resume()
        return "interrupted"

    def _park_readers(self) -> bool:
        """Ask the reader threads to park once they have queued what they read, where
        every connection is UDP (the flight loop then reads the sockets itself,
        :meth:`_read_ready`); whether it asked. The loop resumes them at its end."""
        direct = bool(self._readers) and all(type(tx) is UdpTransport for tx in self.transports)
        if direct:
            for r in self._readers:
                r.pause()
        return direct

    def _read_ready(self, timeout: float, *, each: bool) -> bool:
        """The readers parked: wait up to ``timeout`` [s] for a datagram on the UDP
        connections and route one from the first ready connection (``each`` False,
        the stamp clock) or one from each ready connection (``each`` True, lockstep);
        False if none came."""
        txs = self.transports
        fds = [tx.fds() for tx in txs]
        ready, _, _ = select.select([fd for f in fds for fd in f], [], [], timeout)
        if not ready:
            return False
        got = False
        for idx, tx in enumerate(txs):
            if len(txs) > 1 and not any(fd in ready for fd in fds[idx]):
                continue
            try:
                data = tx.recv(0.0)
            except (OSError, ValueError) as exc:  # as a reader would: kept, reported
                self._readers[idx].error = exc
                time.sleep(0.05)
                continue
            if data:
                self._route(time.monotonic(), idx, data)
                if not each:
                    return True
                got = True
        return got

    def _fly_lockstep(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        """Tick once per new barrier. On UDP the loop reads the sockets itself once the
        readers have parked (what they read before is routed first, in order): a step's
        round trip is then one select, one recvfrom and one sendto, with no hand-over
        between threads. The readers take over again for the exit steps."""
        hb_every = max(1, round(1.0 / self.period))
        last_progress = time.monotonic()
        readers = self._readers
        own = False  # the readers parked: this loop reads the connections
        direct = self._park_readers()
        try:
            while not should_stop():
                b = min(self._barriers)
                if self._lockstep_base is None and b > -math.inf:
                    self._lockstep_base = b
                if b > -math.inf and b - self._lockstep_base > self._last_tick_g + 1e-9:
                    g = b - self._lockstep_base
                    self._tick(g, self.ticks % hb_every == 0)
                    last_progress = time.monotonic()
                    why = self._done(g)
                    if why:
                        return why
                    continue
                if time.monotonic() - last_progress > 5.0:
                    raise ClientError(
                        "lockstep: no barrier from the vehicle for 5 s", "vehicle_lost"
                    )
                if own:
                    self._keepalive()
                    self._read_ready(0.1, each=True)
                    continue
                self._drain(q, 0.1)
                if direct and all(r.parked.is_set() for r in readers):
                    while True:  # what the readers read before they parked, in order
                        try:
                            item = q.get_nowait()
                        except queue.Empty:
                            break
                        self._route(*item)
                    own = True
        finally:
            if direct:
                for r in readers:
                    r.resume()
        return "interrupted"

    def summary(self, why: str) -> dict[str, object]:
        """Plain-data summary of the flight."""
        modes = self._modes_seen
        final = self.controller.mode
        return {
            "result": why,
            "exit_code": EXIT_CODES.get(why, 1),
            "lockstep": self.lockstep,
            "pose_source": self.options.pose_source,
            "ticks": self.ticks,
            "ticks_skipped": self.ticks_skipped,
            "ground_time_s": self.g,
            "first_tick_s": self.first_tick_g,
            "offboard_at_s": self.offboard_at,
            "flight_s": None if self.offboard_at is None else self.g - self.offboard_at,
            "modes": modes,
            "final_mode": final.name,
            "balanced": final.balancing and Mode.DROPPED.name not in modes,
            "max_tick_late_s": self.max_tick_late_s,
            "clock_offset_s": self.clock.offset if self.clock.ready else None,
            "clock_base_s": self.clock.base,
            "vehicle_modes": list(self._vehicle_modes),
            "clock_refused": dict(self.clock.refused),
            "clock_resyncs": self.clock.resyncs,
            "clock_interleaved_s": self.clock.interleaved,
            "barriers_refused": self.barriers_refused,
            "heading_deg": None
            if self.frame.heading is None
            else 90.0 - math.degrees(self.frame.heading),
            "hover_throttle": self.hover_thrust,
            "landed_state": self.ground.landed_state,
            "autopilot_component": self.ground.vehicle_component,
            "other_components": dict(self.ground.ignored),
            "pose_reinits": self.controller.diagnostic_values()[_D_REINITS],
            "exit_steps": list(self.exit_steps),
            "breach": None
            if self.breach is None
            else {
                "reason": self.breach.reason,
                "action": self.breach.action,
                "text": self.breach.text,
            },
            "terminated": self.terminated,
            "simulator": self.simulator,
            "safety": {
                "fence": None
                if self.options.safety.fence is None
                else str(self.options.safety.fence),
                "max_tilt_deg": self.options.safety.max_tilt_deg,
                "action": self.options.safety.action,
            },
            "forward": None if self.forward is None else self.forward.summary(),
            "radio_rx": self.ground.radio.stats.as_dict(),
            "mocap_rx": self.ground.mocap.stats.as_dict(),
            "garbage_bytes": sum(s.garbage_bytes for s in self._splitters),
            "transports": [
                t.stats() if callable(getattr(t, "stats", None)) else {} for t in self.transports
            ],
            "last_command": list(self.ground.last_command),
            "estimate": {
                k: v for k, v in self.controller.diagnostics().items() if k.startswith("est_")
            },
        }
