"""The ground node: the controller behind its two MAVLink ends.

It receives motion capture (ATT_POS_MOCAP + PENDULUM_MARKER) and the vehicle's
telemetry, drives a :class:`flypend.controllers.interface.Controller`, and sends
its commands (SET_ATTITUDE_TARGET) with heartbeats and the PX4 offboard handshake:
the setpoint stream flows first, then DO_SET_MODE(OFFBOARD) is requested and
re-requested while the vehicle's heartbeat or ACK says it is not in offboard.
With ``request_arm`` (a vehicle that starts disarmed, as in SITL or on a real
vehicle) it also requests arming (COMMAND_LONG 400) until the vehicle's heartbeat
or ACK says it is armed, and asks for offboard only once it is.

The vehicle's state (heartbeat, armed, mode, landed state, ACKs, parameters,
telemetry) comes only from its autopilot component: component 1 by MAVLink convention
(MAV_COMP_ID_AUTOPILOT1), or the one given, sending a HEARTBEAT with an autopilot type
(MAV_AUTOPILOT not INVALID). Other components' heartbeats and ACKs are logged and
counted, not obeyed, whatever autopilot type they claim and whenever they come (a
stranger's heartbeat that arrives first names no autopilot); texts say whose they are.

Like the vehicle node it is clock-agnostic: each call carries the time [s] of the
clock that runs it. Frames: O (z up), body FLU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from flypend.controllers.controller import PendulumController
from flypend.controllers.interface import Controller, MocapSample
from flypend.harness.nodes.recording import NULL_RECORDER, Recorder
from flypend.link.codec import LinkEnd
from flypend.link.events import EventMetadata
from flypend.link.messages import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_LANDED_STATE_NAMES,
    MAV_LANDED_STATE_UNDEFINED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_DEBUG,
    MAV_SEVERITY_WARNING,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    Attitude,
    AttitudeQuaternion,
    BatteryStatus,
    CommandAck,
    EstimatorStatus,
    Event,
    ExtendedSysState,
    GpsOrigin,
    Heartbeat,
    LocalPosition,
    MarkerSample,
    MocapPose,
    ParamValue,
    StatusText,
    SysStatus,
    result_name,
)
from flypend.link.status import StatusJoiner, severity_name
from flypend.link.vehicle_status import PX4_OFFBOARD, OffboardMode

__all__ = [
    "GroundNode",
    "Refusal",
    "PERMANENT_RESULTS",
]

#: ACK results that end the handshake at once; any other refusal is retried.
PERMANENT_RESULTS = frozenset({MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED})
#: A reason text counts for an ACK if it arrived at most this long before it [s].
REASON_WINDOW_S = 2.0
#: A vehicle pose pairs each ATTITUDE_QUATERNION with the latest LOCAL_POSITION_NED if
#: that is at most this far from it in time [s] (assumed); the position is moved to the
#: attitude's time with its velocity.
PAIR_WINDOW_S = 0.1
#: A marker from the mocap link joins a vehicle pose if it arrived this recently [s].
MARKER_WINDOW_S = 0.050
#: Lines logged per sender and message kind of a component that is not the
#: autopilot; further frames are only counted (:attr:`GroundNode.ignored`).
FOREIGN_LINES = 5
_COMMAND_NAMES = {
    MAV_CMD_COMPONENT_ARM_DISARM: "arm/disarm",
    MAV_CMD_DO_SET_MODE: "set mode",
    MAV_CMD_NAV_LAND: "land",
    MAV_CMD_DO_FLIGHTTERMINATION: "flight termination",
}
#: The autopilot's own status messages kept by kind (:attr:`GroundNode.status`).
_STATUS_KINDS = {
    SysStatus: "sys_status",
    BatteryStatus: "battery",
    EstimatorStatus: "estimator",
    GpsOrigin: "origin",
}


@dataclass(frozen=True, slots=True)
class Refusal:
    """A COMMAND_ACK that was not ACCEPTED.

    Attributes
    ----------
    command : int
        MAV_CMD id.
    result : int
        MAV_RESULT.
    reason : str
        The autopilot's latest warning (or worse) text before the ACK, "" if none.
    t : float
        Arrival time [s].
    """

    command: int
    result: int
    reason: str
    t: float

    @property
    def permanent(self) -> bool:
        """True if retrying makes no sense (DENIED, UNSUPPORTED)."""
        return self.result in PERMANENT_RESULTS

    def __str__(self) -> str:
        what = _COMMAND_NAMES.get(self.command, f"command {self.command}")
        tail = f": {self.reason}" if self.reason else ""
        return f"{what} {result_name(self.result)}{tail}"


_NAN3 = (math.nan, math.nan, math.nan)


def _takes_plain(node: GroundNode, listener: object, source: str) -> bool:
    """receive_mocap's usual datagram as one capture of plain values, to
    :meth:`GroundNode._take` itself: no pose listener, the pose from the mocap, a class
    that does not override ``_take``."""
    return listener is None and source == "mocap" and type(node)._take is _take


def _observe_sample(
    controller: Controller,
    t: float,
    p: tuple[float, float, float],
    q: tuple[float, float, float, float],
    marker: tuple[float, float, float],
) -> None:
    """``controller.observe`` of the sample of these values (a controller whose observe
    is not PendulumController's)."""
    controller.observe(MocapSample(t, p, q, marker))


class GroundNode:
    """Controller + radio end + mocap end.

    Parameters
    ----------
    controller : Controller
        Any implementation of the controller protocol.
    radio : LinkEnd
        The ground's radio end (``LinkEnd.ground(...)``).
    mocap : LinkEnd
        The ground's motion-capture receiver (``LinkEnd.mocap(...)``).
    request_offboard : bool
        Run the offboard handshake (False if the vehicle starts in offboard).
    stream_before_request_s : float
        Setpoint streaming time before the first mode request [s].
    retry_s : float
        Period of mode requests while the vehicle is not in offboard [s].
    request_arm : bool
        Request arming until the vehicle reports armed; offboard is requested only
        once it is (False: the vehicle starts armed, as in co-simulation).
    offboard_mode : OffboardMode
        The mode to request and recognise (attribute of the same name; may be set
        before the first tick, e.g. once the vehicle's autopilot is known).
    vehicle_component : int
        The autopilot's MAVLink component id (attribute of the same name): the vehicle's
        state is taken from it only (the radio end: ``LinkEnd.lock_component``).
    offboard_first : bool
        With ``request_arm``: request the offboard mode first and arm in it (attribute of
        the same name; PX4 arms in its current mode, and on the ground that is LOITER,
        which needs a global position a motion-capture room does not have).

    Attributes
    ----------
    ignored : dict of str to int
        Frames of other components of the vehicle's system that were logged, not
        obeyed, by ``"SYSTEM/COMPONENT MESSAGE"``.
    status : dict of str to message
        The autopilot's latest SYS_STATUS (``"sys_status"``), BATTERY_STATUS
        (``"battery"``), ESTIMATOR_STATUS or EKF_STATUS_REPORT (``"estimator"``) and
        GPS_GLOBAL_ORIGIN (``"origin"``), for the pre-flight summary.
    pose_listener : callable or None
        Called with each motion-capture pose (:class:`flypend.link.messages.MocapPose`,
        the source's frame O and clock) and its arrival time [s, the receiver's clock],
        whatever the pose source (the pose forwarded to the autopilot's estimator).
    """

    def __init__(
        self,
        controller: Controller,
        radio: LinkEnd,
        mocap: LinkEnd,
        *,
        request_offboard: bool = True,
        stream_before_request_s: float = 0.1,
        retry_s: float = 0.5,
        request_arm: bool = False,
        offboard_mode: OffboardMode = PX4_OFFBOARD,
        pose_source: str = "mocap",
        event_metadata: EventMetadata | None = None,
        vehicle_component: int = MAV_COMP_ID_AUTOPILOT1,
        offboard_first: bool = False,
    ) -> None:
        if not 1 <= vehicle_component <= 255:
            raise ValueError(f"vehicle_component must be 1..255, got {vehicle_component}")
        self.vehicle_component = vehicle_component
        self.pose_source = pose_source  # (checked by its setter)
        self.event_metadata = event_metadata
        self.controller = controller
        self.radio = radio
        self.mocap = mocap
        self.request_offboard = request_offboard
        self.stream_before_request_s = stream_before_request_s
        self.retry_s = retry_s
        self.request_arm = request_arm
        self.offboard_first = offboard_first
        # the vehicle's armed state follows its heartbeats once arming is the ground's
        # business, also after the ground stops requesting it (the exit steps)
        self._track_armed = request_arm
        self.offboard_mode = offboard_mode
        #: Where the samples the ground receives are recorded, at their arrival time
        #: on the sender's clock (:mod:`flypend.harness.nodes.recording`).
        self.recorder: Recorder = NULL_RECORDER
        self._pose_t = 0.0
        self.pose_listener = None
        # the radio end's feed and the mocap end's feed_capture in one C call (None:
        # not compiled)
        self._feed_c = radio.feed_kernel()
        self._feed_capture_c = mocap.feed_capture_kernel()
        self.reset()

    def reset(self) -> None:
        """Forget everything: controller, link ends, handshake state."""
        self.controller.reset()
        self.radio.reset()
        self.mocap.reset()
        self._pose: MocapPose | None = None
        self.vehicle_offboard = not self.request_offboard
        self.vehicle_heartbeat: Heartbeat | None = None
        self.vehicle_armed = not self.request_arm
        self._last_arm_request = -math.inf
        self._first_tick = math.nan
        self._last_request = -math.inf
        self.last_command = (math.nan, math.nan, math.nan, math.nan)
        self.events: list[tuple[float, str]] = []
        self.landed_state = MAV_LANDED_STATE_UNDEFINED
        self.params: dict[str, float] = {}
        self.refusal: Refusal | None = None
        self._mode_denied_unconfirmed = False
        self.last_heartbeat_t = -math.inf
        self._statustext = StatusJoiner()
        self._reason = ("", -math.inf)
        self._vpos: LocalPosition | None = None
        self._vatt: AttitudeQuaternion | Attitude | None = None
        self._attq_seen = False
        self._marker: tuple[float, tuple[float, float, float]] | None = None
        self.radio.lock_component(self.vehicle_component)
        self._autopilot_heard = False
        self.ignored: dict[str, int] = {}
        self.status: dict[str, object] = {}
        self._acks_said: set[tuple[int, int]] = set()

    @property
    def pose_listener(self) -> Callable[[MocapPose, float], None] | None:
        """Called with each motion-capture pose and its arrival time (class doc)."""
        return self._pose_listener

    @pose_listener.setter
    def pose_listener(self, listener: Callable[[MocapPose, float], None] | None) -> None:
        self._pose_listener = listener
        self._plain_mocap = _takes_plain(self, listener, self.pose_source)

    @property
    def pose_source(self) -> str:
        """Where the controller's pose comes from: ``"mocap"`` or ``"vehicle"``."""
        return self._pose_source

    @pose_source.setter
    def pose_source(self, source: str) -> None:
        if source not in ("mocap", "vehicle"):
            raise ValueError(f"pose_source must be mocap or vehicle, got {source!r}")
        self._pose_source = source
        self._plain_mocap = _takes_plain(self, getattr(self, "_pose_listener", None), source)

    @property
    def controller(self) -> Controller:
        """The controller the samples go to and the ticks step (may be replaced)."""
        return self._controller

    @controller.setter
    def controller(self, controller: Controller) -> None:
        self._controller = controller
        # a PendulumController's observe without building the MocapSample (the same
        # call): its compiled kernel first (None: not compiled), then its Python for the
        # samples the kernel leaves; unless a subclass changed what observe does
        cls = type(controller)
        self._observe_c: Callable[..., bool | None] | None = None
        self._capture_c: Callable[..., bool | None] | None = None  # (of a whole capture)
        if getattr(cls, "observe", None) is not PendulumController.observe:
            self._observe_values = partial(_observe_sample, controller)
        elif getattr(cls, "observe_values", None) is PendulumController.observe_values:
            self._observe_c, self._observe_values = controller.observe_parts()
            self._capture_c = controller.capture_kernel()
        else:
            self._observe_values = controller.observe_values
        # and its step as a tuple, without building the Command, unless a subclass
        # changed what step does
        self._step_values = (
            controller.step_values
            if getattr(type(controller), "step", None) is PendulumController.step
            else None
        )

    def _flush_pose(self, marker: tuple[float, float, float]) -> None:
        pose = self._pose
        if pose is not None:
            self._pose = None
            self._take(self._pose_t, pose.time_usec, pose.position_o, pose.quat_o_flu, marker)

    def _take(
        self,
        t: float,
        usec: int,
        p: tuple[float, float, float],
        q: tuple[float, float, float, float],
        marker: tuple[float, float, float],
    ) -> None:
        """One capture, received at ``t`` [s], to the controller and the recorder:
        capture time ``usec`` [us], position [m, O], quaternion body to O, marker [m, O]."""
        ts = usec * 1e-6
        fast = self._observe_c
        if fast is None or not fast(self._controller, ts, p, q, marker):
            self._observe_values(ts, p, q, marker)
        if t >= self.recorder.next_mocap_t:
            self.recorder.mocap(t, (*p, *q, *marker))

    def receive_mocap(self, t: float, data: bytes, *, local_s: float | None = None) -> None:
        """Handle mocap bytes arriving at ``t`` [s]: pose and marker make one sample.

        With ``pose_source="vehicle"`` only the marker is taken from here (the pose
        comes from the vehicle's telemetry) and paired by arrival time ``local_s``
        [s, the receiver's clock; default ``t``].
        """
        if self._plain_mocap:
            # the usual datagram, one capture, as plain values (a pose left unpaired
            # goes first): in C where compiled (None: feed_capture's Python path)
            fc = self._feed_capture_c
            out = None if fc is None else fc(self.mocap, data, t)
            if out is None:
                out = self.mocap.feed_capture(data, t)
            if type(out) is tuple:
                if self._pose is not None:
                    self._flush_pose(_NAN3)
                # the capture to the controller's kernel as it is (no unpacking, no
                # frame), recorded if due; else GroundNode._take from a global
                # (_takes_plain: not overridden; a method of an instance of more than
                # 30 attributes is looked up generically)
                fast = self._capture_c
                if fast is not None and fast(self._controller, out):
                    if t >= self.recorder.next_mocap_t:
                        _, p, q, marker, quality = out
                        self.recorder.mocap(t, (*p, *q, *(marker if quality else _NAN3)))
                    return
                usec, p, q, marker, quality = out
                _take(self, t, usec, p, q, marker if quality else _NAN3)
                return
        else:
            out = self.mocap.feed(data, t)
        listen = self._pose_listener
        from_vehicle = self._pose_source == "vehicle"
        local = t if local_s is None else local_s
        for msg in out:
            kind = type(msg)
            if listen is not None and kind is MocapPose:
                listen(msg, local)
            if from_vehicle:
                if kind is MarkerSample:
                    self._marker = (local, msg.marker_o if msg.quality else _NAN3)
            elif kind is MocapPose:
                self._flush_pose(_NAN3)
                self._pose = msg
                self._pose_t = t
            elif kind is MarkerSample:
                pose = self._pose
                if pose is not None and pose.time_usec == msg.time_usec:
                    self._flush_pose(msg.marker_o if msg.quality else _NAN3)

    def _foreign(self, t: float, system: int, component: int, what: str, text: str) -> None:
        """A frame of a component that is not the autopilot: counted, and logged
        :data:`FOREIGN_LINES` times per sender and kind, never obeyed."""
        key = f"{system}/{component} {what}"
        n = self.ignored.get(key, 0) + 1
        self.ignored[key] = n
        if n <= FOREIGN_LINES:
            more = "; more are counted, not shown" if n == FOREIGN_LINES else ""
            self.events.append(
                (t, f"{what} from {system}/{component}, not the autopilot: {text} (ignored{more})")
            )

    def _text(self, t: float, severity: int, kind: str, text: str, system: int, comp: int) -> None:
        """A text (STATUSTEXT, EVENT): the autopilot's own, or shown as whose it is."""
        if comp != self.vehicle_component:
            self._foreign(t, system, comp, kind, f"{severity_name(severity)}: {text}")
            return
        self.events.append((t, f"{kind} {severity_name(severity)}: {text}"))
        if severity <= MAV_SEVERITY_WARNING:
            self._reason = (text, t)

    def _ack(self, t: float, msg: CommandAck) -> None:
        text, t_text = self._reason
        reason = text if t - t_text <= REASON_WINDOW_S else ""
        what = _COMMAND_NAMES.get(msg.command, f"command {msg.command}")
        line = f"{what} ack: {result_name(msg.result)}"
        if msg.command not in _COMMAND_NAMES:  # e.g. SET_MESSAGE_INTERVAL: once per result
            key = (msg.command, msg.result)
            if msg.result == MAV_RESULT_ACCEPTED or key in self._acks_said:
                return
            self._acks_said.add(key)
            line += " (shown once)"
        elif msg.result != MAV_RESULT_ACCEPTED:  # the handshake's and exit's commands
            self.refusal = Refusal(msg.command, msg.result, reason, t)
            # OFFBOARD needs an armed vehicle: DENIED may only mean that it disarmed
            # (e.g. touched down) after the heartbeat the request went on
            self._mode_denied_unconfirmed = (
                self.request_arm
                and not self.offboard_first
                and msg.command == MAV_CMD_DO_SET_MODE
                and msg.result == MAV_RESULT_DENIED
            )
            if reason:
                line += f" ({reason})"
        self.events.append((t, line))

    @property
    def final_refusal(self) -> Refusal | None:
        """The refusal that ends the handshake, None if none (yet).

        A permanent :attr:`refusal` (DENIED, UNSUPPORTED); a set mode DENIED while
        the ground requests arming only once a later HEARTBEAT shows the vehicle
        armed. If that HEARTBEAT shows it disarmed, the vehicle had disarmed before
        it got the request: the refusal is dropped and arming is requested again.
        """
        r = self.refusal
        if r is None or not r.permanent or self._mode_denied_unconfirmed:
            return None
        return r

    @property
    def last_reason(self) -> str:
        """The autopilot's latest warning (or worse) text, "" if none yet."""
        return self._reason[0]

    def _vehicle_pose(self, t: float) -> None:
        pos, att = self._vpos, self._vatt
        if pos is None or att is None:
            return
        dt = (att.time_boot_ms - pos.time_boot_ms) * 1e-3
        if abs(dt) > PAIR_WINDOW_S:
            return
        self._vatt = None  # one sample per attitude; a position serves until the next
        marker = _NAN3
        mk = self._marker
        if mk is not None and t - mk[0] <= MARKER_WINDOW_S:
            marker = mk[1]
        (x, y, z), (vx, vy, vz) = pos.position_o, pos.velocity_o
        p = (x + vx * dt, y + vy * dt, z + vz * dt)  # the position at the attitude's time
        self._controller.observe(MocapSample(att.time_boot_ms * 1e-3, p, att.quat_o_flu, marker))
        ta = att.time_boot_ms * 1e-3  # the recording's clock is the vehicle's
        if ta >= self.recorder.next_mocap_t:
            self.recorder.mocap(ta, (*p, *att.quat_o_flu, *marker))

    def receive_radio(self, t: float, data: bytes, *, local_s: float | None = None) -> None:
        """Handle telemetry bytes arriving at ``t`` [s]: heartbeats, ACKs, texts, state.

        With ``pose_source="vehicle"``, each ATTITUDE_QUATERNION (ATTITUDE from a
        vehicle that sends no ATTITUDE_QUATERNION) with the latest
        LOCAL_POSITION_NED (within :data:`PAIR_WINDOW_S`, moved to the attitude's time
        with its velocity) becomes a controller sample stamped with the attitude's
        ``time_boot_ms`` [s, vehicle clock]. ``t`` is
        the arrival time on the vehicle's clock (the link's age statistics); ``local_s``
        the arrival on the receiver's clock (pairing with markers; default ``t``).
        Heartbeats of components that are no autopilot (MAV_AUTOPILOT_INVALID) are
        not the vehicle's state; heartbeats, ACKs and texts of other components than
        the autopilot's are logged (:meth:`_foreign`), and the radio end takes the
        vehicle's telemetry, landed state and parameters from the autopilot's
        component only (:meth:`flypend.link.codec.LinkEnd.lock_component`).
        """
        local = t if local_s is None else local_s
        fk = self._feed_c  # LinkEnd.feed in one C call where compiled (None: its Python)
        msgs = None if fk is None else fk(self.radio, data, t)
        if msgs is None:
            msgs = self.radio.feed(data, t)
        for msg in msgs:
            kind = type(msg)
            if kind is StatusText:
                for sev, text in self._statustext.add(msg):
                    self._text(t, sev, "STATUSTEXT", text, msg.source_system, msg.source_component)
                continue
            if kind is Event:
                md = self.event_metadata
                text = md.text(msg) if md is not None else f"event id {msg.event_id}"
                sev = msg.log_levels & 0x0F
                if sev <= MAV_SEVERITY_DEBUG:  # 8 and above: protocol events, not for the user
                    self._text(t, sev, "EVENT", text, msg.source_system, msg.source_component)
                continue
            if kind is Heartbeat or kind is CommandAck:
                self._from_component(t, msg, local)
                continue
            if kind is ExtendedSysState:
                if msg.landed_state != self.landed_state:
                    name = MAV_LANDED_STATE_NAMES.get(msg.landed_state, str(msg.landed_state))
                    self.events.append((t, f"vehicle landed state: {name}"))
                    self.landed_state = msg.landed_state
                continue
            if kind is ParamValue:
                self.params[msg.name] = msg.value
                continue
            key = _STATUS_KINDS.get(kind)
            if key is not None:
                if kind is not EstimatorStatus or msg.source_component == self.vehicle_component:
                    self.status[key] = msg
                continue
            if kind is LocalPosition or kind is AttitudeQuaternion or kind is Attitude:
                if self._pose_source == "vehicle":
                    if kind is LocalPosition:
                        self._vpos = msg
                    elif kind is AttitudeQuaternion:
                        self._attq_seen = True
                        self._vatt = msg
                    elif not self._attq_seen:  # ATTITUDE only from a vehicle without
                        self._vatt = msg  # ATTITUDE_QUATERNION (the flypend SITL)
                    self._vehicle_pose(local)
                continue

    def _from_component(self, t: float, msg: Heartbeat | CommandAck, local: float) -> None:
        """A HEARTBEAT or COMMAND_ACK: the vehicle's state if its autopilot sent it."""
        if type(msg) is Heartbeat:
            if msg.autopilot == MAV_AUTOPILOT_INVALID:
                return  # a ground station, camera, ...: no autopilot
            sysid, comp = msg.system_id, msg.component_id
            if comp != self.vehicle_component:
                self._foreign(
                    t, sysid, comp, "HEARTBEAT",
                    f"autopilot {msg.autopilot}, custom mode 0x{msg.custom_mode:08x}, "
                    f"armed {msg.armed}; the autopilot is component {self.vehicle_component} "
                    "(--vehicle-component)",
                )  # fmt: skip
                return
            if not self._autopilot_heard:
                self._autopilot_heard = True
                self.events.append(
                    (t, f"autopilot: component {sysid}/{comp} (MAV_AUTOPILOT {msg.autopilot})")
                )
            self._heartbeat(t, msg, local)
            return
        what = _COMMAND_NAMES.get(msg.command, f"command {msg.command}")
        if msg.source_component != self.vehicle_component:
            self._foreign(
                t, msg.source_system, msg.source_component, "COMMAND_ACK",
                f"{what} {result_name(msg.result)}",
            )  # fmt: skip
            return
        self._ack(t, msg)
        if msg.result != MAV_RESULT_ACCEPTED:
            return
        if msg.command == MAV_CMD_COMPONENT_ARM_DISARM and self.request_arm:
            self.vehicle_armed = True
        elif msg.command == MAV_CMD_DO_SET_MODE and not self.vehicle_offboard:
            self.vehicle_offboard = True
            self.events.append((t, "offboard accepted"))

    def _heartbeat(self, t: float, msg: Heartbeat, local: float) -> None:
        self.last_heartbeat_t = local
        self.vehicle_heartbeat = msg
        offboard = self.offboard_mode.matches(msg.custom_mode)
        if offboard != self.vehicle_offboard:
            self.events.append((t, f"vehicle offboard: {offboard}"))
        self.vehicle_offboard = offboard
        if self._track_armed and msg.armed != self.vehicle_armed:
            self.events.append((t, f"vehicle armed: {msg.armed}"))
            self.vehicle_armed = msg.armed
        if self._mode_denied_unconfirmed:
            self._mode_denied_unconfirmed = False
            if not msg.armed:
                self.events.append((t, f"{self.refusal} while disarmed; arming again"))
                self.refusal = None

    def tick(self, t: float) -> list[bytes]:
        """One command period at ground time ``t`` [s]: the frames to send now."""
        if self._pose is not None:
            self._flush_pose(_NAN3)
        fast = self._step_values
        if fast is not None:  # (the tuple (wx, wy, wz, a) itself)
            self.last_command = cmd = fast(t)
            wx, wy, wz, a = cmd
        else:
            cmd = self._controller.step(t)
            wx, wy, wz, a = cmd.omega_x, cmd.omega_y, cmd.omega_z, cmd.a
            self.last_command = (wx, wy, wz, a)
        frames = [self.radio.pack_command(int(t * 1000.0) & 0xFFFFFFFF, (wx, wy, wz), a)]
        if self._first_tick != self._first_tick:
            self._first_tick = t
        first = self.offboard_first
        if (
            self.request_arm
            and not self.vehicle_armed
            and (not first or self.vehicle_offboard or not self.request_offboard)
            and t - self._last_arm_request >= self.retry_s
        ):
            self._last_arm_request = t
            frames.append(self.radio.pack_arm(True))
        if (
            self.request_offboard
            and (self.vehicle_armed or first)
            and not self.vehicle_offboard
            and t - self._first_tick >= self.stream_before_request_s
            and t - self._last_request >= self.retry_s
        ):
            self._last_request = t
            m = self.offboard_mode
            frames.append(self.radio.pack_set_mode(m.custom_main, m.custom_sub))
        return frames

    def heartbeat(self) -> bytes:
        """A ground-station HEARTBEAT frame."""
        return self.radio.pack_heartbeat(
            MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
        )


#: receive_mocap's call of it (see _takes_plain)
_take = GroundNode._take
