"""The control client's handshake and pre-flight: signing set-up, the wait for the
vehicle (heartbeat, hover throttle, status, a steady pose stream or lockstep
barriers), the pre-flight summary and the operator's confirmation, and the controller
configured for what the vehicle reported.

:class:`Handshake` is a part of :class:`flypend.harness.live.control_client
.ControlClient` (its base class): it works on the client's ground side, transports and
clocks. Times are seconds of the local monotonic clock (``time.monotonic``) unless
said otherwise.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable
from dataclasses import replace

from flypend.harness.core.wiring import signing_config
from flypend.harness.live.client_options import (
    HOVER_PARAMS,
    PARAM_WAIT_S,
    SETUP_SIGNING_LEAD_S,
    SIMULATOR_PARAMS,
    STATUS_STREAMS,
    STEADY_SAMPLES,
    UNSIGNED_WAIT_S,
    ClientError,
)
from flypend.harness.nodes.preflight import PreflightFacts, preflight_lines, preflight_problems
from flypend.link.codec import LinkEnd
from flypend.link.framing import (
    MSGID_ATTITUDE_QUATERNION,
    MSGID_EXTENDED_SYS_STATE,
    MSGID_LOCAL_POSITION_NED,
)
from flypend.link.messages import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_MODE_FLAG_HIL_ENABLED,
    Heartbeat,
)
from flypend.link.signing import timestamp_from_unix
from flypend.link.vehicle_status import (
    OFFBOARD_MODES,
    OffboardMode,
    mode_name,
)

__all__ = ["Handshake"]


class Handshake:
    """The steps before the first tick (:class:`~flypend.harness.live.control_client
    .ControlClient`'s base class)."""

    def _request_streams(self) -> None:
        """Ask for the pose (and landed-state) telemetry with MAV_CMD_SET_MESSAGE_INTERVAL."""
        r = self.ground.radio
        us = 1e6 / self.options.telemetry_rate_hz
        msgs = [(MSGID_EXTENDED_SYS_STATE, 2e5)]
        if self.vehicle_pose:
            msgs += [(MSGID_LOCAL_POSITION_NED, us), (MSGID_ATTITUDE_QUATERNION, us)]
        status = self.ground.status
        if not ("sys_status" in status and "estimator" in status):
            msgs += list(STATUS_STREAMS.get(self.autopilot or "", ()))
        for msgid, interval in msgs:
            self._send_command(r.pack_command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (msgid, interval)))
        params = self.ground.params
        wanted = [HOVER_PARAMS[self.autopilot]] + list(SIMULATOR_PARAMS[self.autopilot])
        if not any(n in params for n in SIMULATOR_PARAMS[self.autopilot]):
            for name in wanted:
                if name not in params:
                    self._send_command(r.pack_param_request_read(name))
        elif wanted[0] not in params:
            self._send_command(r.pack_param_request_read(wanted[0]))

    def _answers_done(self, now: float, end: float) -> bool:
        """The hover throttle, the simulator parameter and the status messages arrived,
        or :data:`PARAM_WAIT_S` passed since the first heartbeat (or ``--wait`` ends)."""
        params, status = self.ground.params, self.ground.status
        sim = any(n in params for n in SIMULATOR_PARAMS[self.autopilot])
        got = HOVER_PARAMS[self.autopilot] in params and sim and "sys_status" in status
        return got or now - self._first_hb_local > PARAM_WAIT_S or now > end - 0.2

    def lockstep_of(self, hb) -> bool:  # noqa: ANN001
        """Whether the vehicle of HEARTBEAT ``hb`` is flown in lockstep: ``--lockstep on``,
        or ``auto`` and the heartbeat announces HIL (flypend's lockstep SITL)."""
        mode = self.options.lockstep
        return mode == "on" or (mode == "auto" and bool(hb.base_mode & MAV_MODE_FLAG_HIL_ENABLED))

    def _wait_for_vehicle(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        end = time.monotonic() + self.options.wait_s
        self._say(
            f"waiting for the vehicle (system {self.options.vehicle_system}) up to "
            f"--wait {self.options.wait_s:g} s"
        )
        next_req = math.inf
        reasons = self.ground.radio.stats.rejected_reasons
        self._unsigned_base = (reasons.get("unsigned", 0), reasons.get("bad_signature", 0))
        while not should_stop():
            now = time.monotonic()
            self._keepalive()
            hb = self.ground.vehicle_heartbeat
            if hb is None and self.options.signing_key is not None:
                self._check_signed(now)
            if hb is not None:
                if self.autopilot is None:
                    self.ground.offboard_mode = self._offboard_mode(hb.autopilot)
                    self._first_hb_local = now
                    next_req = now
                    self._start_forwarding()
                if now >= next_req:  # until the answers come
                    self._request_streams()
                    next_req = now + 1.0
                self._report(self.g)
                self.lockstep = self.lockstep_of(hb)
                params_done = self._answers_done(now, end)
                if self.lockstep and max(self._barriers) > -math.inf:
                    break
                steady = self.clock.ready and self.clock.accepted_run >= STEADY_SAMPLES
                if not self.lockstep and steady and params_done:
                    break
            if now > end:
                if hb is None:
                    foreign = self.ground.radio.stats.rejected_reasons.get("foreign_system", 0)
                    missing = "HEARTBEAT"
                    if foreign:
                        raise ClientError(
                            f"no HEARTBEAT from the vehicle within {self.options.wait_s:g} s "
                            f"(system {self.options.vehicle_system}; {foreign} frames from "
                            "other systems refused: --vehicle-system?)"
                        )
                elif self.lockstep:
                    missing = "lockstep barrier (TIMESYNC)"
                elif self.vehicle_pose:
                    missing = (
                        "pose (LOCAL_POSITION_NED + ATTITUDE_QUATERNION; the autopilot "
                        "has no position estimate yet?)"
                    )
                else:
                    missing = (
                        "motion capture (ATT_POS_MOCAP from system "
                        f"{self.options.mocap_system}; a real vehicle needs --mocap URL "
                        "or --pose-source vehicle)"
                    )
                raise ClientError(f"no {missing} from the vehicle within {self.options.wait_s:g} s")
            self._drain(q, 0.05)
        if should_stop():
            return
        self._handshake_end = time.monotonic() + self.options.wait_s
        self._configure_controller()
        hb = self.ground.vehicle_heartbeat
        if hb is not None:
            self._last_hb_local = time.monotonic()
            mode = self.ground.offboard_mode
            self._say(
                f"vehicle {hb.system_id}/{hb.component_id}: type {hb.mav_type}, autopilot "
                f"{hb.autopilot}, armed {hb.armed}, custom mode 0x{hb.custom_mode:08x}; "
                f"lockstep {'on' if self.lockstep else 'off'}; will request {mode.name}"
            )

    def _pose_source_text(self) -> str:
        if self.vehicle_pose:
            return "the autopilot's estimate (LOCAL_POSITION_NED + ATTITUDE_QUATERNION)"
        tx = self.transports[-1]
        desc = getattr(tx, "description", None)
        return desc or f"motion capture, ATT_POS_MOCAP from system {self.options.mocap_system}"

    def _preflight(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        """Before arming: the summary (battery, estimator, mode, pose, fence, tilt guard,
        forwarding), the problems that stop the flight (the vehicle outside the fence or
        tilted), and the operator's confirmation when the vehicle is not known to be a
        simulator (``confirm``; the links stay alive while it waits)."""
        gn, opt = self.ground, self.options
        hb = gn.vehicle_heartbeat
        sim_names = SIMULATOR_PARAMS.get(self.autopilot or "", ())
        if self.lockstep or any(n in gn.params for n in sim_names):
            self.simulator = True
        sample = self.frame.last_seen if self.lockstep else self.frame.last_sample
        path = [self.frame.to_source(p) for p in self.controller.nominal_path()]
        fw = self.forward
        facts = PreflightFacts(
            vehicle=f"{opt.vehicle_system}/{opt.vehicle_component} {self.autopilot}",
            mode="unknown" if hb is None else mode_name(
                hb.autopilot, hb.custom_mode, hb.base_mode, hb.mav_type
            ),
            armed=bool(hb is not None and hb.armed),
            simulator=self.simulator,
            status=dict(gn.status),
            pose_source=self._pose_source_text(),
            position_o=None if sample is None else sample.position,
            quat_o_flu=None if sample is None else sample.quaternion,
            limits=opt.safety,
            path_o=path,
            forwarding=None
            if fw is None
            else f"{fw.options.message} at up to {fw.options.rate_hz:g} Hz",
        )  # fmt: skip
        self.preflight = preflight_lines(facts)
        for line in self.preflight:
            self._say(f"pre-flight: {line}")
        problems = preflight_problems(facts)
        if problems:
            why = "fence" if "fence" in problems[0] else "tilt"
            raise ClientError("; ".join(problems), why)
        if self._confirm is not None and self.simulator is not True:
            self._confirm.ask(
                "The vehicle is not known to be a simulator. Arm and fly? [y/N] (--yes skips this)"
            )
            while True:
                ans = self._confirm.answer()
                if ans is not None or should_stop():
                    break
                self._drain(q, 0.05)
                self._report(self.g)
                self._check_vehicle()
            if should_stop():
                return
            if not ans:
                raise ClientError("not confirmed: nothing armed", "not_confirmed")
            self._say("confirmed by the operator")
        if not self.frame.fixed_heading:
            # the heading to hold is the vehicle's now, at the stream's start: an
            # autopilot's estimate aligns its yaw only after its first samples (PX4's EKF2
            # to the external vision's); the controller starts again from the next sample
            self.frame.reset()
        self._handshake_end = time.monotonic() + opt.wait_s

    def _check_signed(self, now: float) -> None:
        """With a key: a vehicle heard only unsigned (or signed with another key) for
        :data:`UNSIGNED_WAIT_S` does not have the key, or no signing at all: say so at
        once rather than wait out --wait."""
        reasons = self.ground.radio.stats.rejected_reasons
        unsigned = reasons.get("unsigned", 0) - self._unsigned_base[0]
        forged = reasons.get("bad_signature", 0) - self._unsigned_base[1]
        if unsigned <= 0 and forged <= 0:
            return
        self._unsigned_since = min(self._unsigned_since, now)
        if now - self._unsigned_since < UNSIGNED_WAIT_S:
            return
        span = f"in {now - self._unsigned_since:.1f} s"
        if forged > 0:
            raise ClientError(
                f"the vehicle signs with another key ({forged} frames refused {span}): "
                "check --signing-key"
            )
        raise ClientError(
            f"the vehicle sends unsigned frames only ({unsigned} refused {span}): it has "
            "no signing key. ArduPilot: install it with --setup-signing; PX4 1.17 has no "
            "MAVLink 2 signing: fly it without --signing-key (README, security model)"
        )

    def _setup_signing(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        """Install the key on the vehicle: SETUP_SIGNING once a second (signed with the
        key itself; a vehicle without a key takes it unsigned too) until a HEARTBEAT of
        the vehicle verifies with it, within ``wait_s``. ArduPilot takes it only while
        disarmed and stores it (eeprom); PX4 1.17 ignores it."""
        opt, radio = self.options, self.ground.radio

        def reader(key: bytes | None) -> LinkEnd:  # the flight's counters stay the flight's
            return LinkEnd.ground(
                thrust_scale=radio.thrust_scale,
                signing=signing_config(key, 2),
                vehicle_system=opt.vehicle_system,
                vehicle_component=opt.vehicle_component,
                framing=radio.framing,
            )

        plain, signed_end = reader(None), reader(opt.signing_key)
        target = (opt.vehicle_system, opt.vehicle_component)
        end = time.monotonic() + opt.wait_s
        seen = None
        next_send = 0.0
        while not should_stop():
            now = time.monotonic()
            if now >= next_send:
                self._send_heartbeat()
                ts = timestamp_from_unix(time.time() - SETUP_SIGNING_LEAD_S)
                self._send_command(radio.pack_setup_signing(opt.signing_key, ts, *target))
                next_send = now + 1.0
            try:
                _arrival, idx, data = q.get(timeout=0.1)[:3]
            except queue.Empty:
                data, idx = b"", -1
            if idx == 0:
                for m in plain.feed(data, 0.0):
                    if type(m) is Heartbeat and m.component_id == target[1]:
                        if m.armed:
                            raise ClientError(
                                "--setup-signing: the vehicle is armed; it takes a key only "
                                "disarmed"
                            )
                        if seen is None:
                            seen = m
                            self._say(f"installing the signing key on {target[0]}/{target[1]}")
                signed = [
                    m
                    for m in signed_end.feed(data, 0.0)
                    if type(m) is Heartbeat and m.component_id == target[1]
                ]
                if signed:
                    self._say("the vehicle signs with the key: installed")
                    return
            if time.monotonic() > end:
                px4 = seen is not None and seen.autopilot == MAV_AUTOPILOT_PX4
                raise ClientError(
                    "--setup-signing: no HEARTBEAT signed with the key within "
                    f"--wait {opt.wait_s:g} s"
                    + (
                        " (PX4 1.17 has no MAVLink 2 signing)"
                        if px4
                        else " (is the link one the vehicle takes a key on?)"
                        if seen is not None
                        else f" (nothing heard from system {opt.vehicle_system})"
                    )
                )

    def _configure_controller(self) -> None:
        """Before the first tick: the thrust estimator and the ground state, if they apply.

        A vehicle that answers the hover-throttle parameter is a real autopilot: the
        controller then estimates its thrust gain (seeded from that parameter), and
        starts on the ground if the vehicle reports landed (EXTENDED_SYS_STATE).
        """
        name = HOVER_PARAMS.get(self.autopilot or "")
        value = self.ground.params.get(name) if name else None
        on_ground = self.ground.landed_state == MAV_LANDED_STATE_ON_GROUND
        cfg = self.sc.controller
        estimate = cfg.thrust_estimator or value is not None
        if estimate != cfg.thrust_estimator or on_ground != cfg.start_on_ground:
            self.core.set_controller(
                replace(cfg, thrust_estimator=estimate, start_on_ground=on_ground)
            )
        self._say(
            f"thrust estimator {'on' if estimate else 'off'}; "
            f"{'on the ground' if on_ground else 'in the air'} at the start"
        )
        if value is None:
            return
        if not 0.0 < value < 1.0:
            self._say(f"{name} = {value:g} is no hover throttle; not used")
            return
        a = value * self.full_thrust_mps2
        try:
            self.controller.set_hover_thrust(a)
        except ValueError as exc:
            raise ClientError(
                f"{name} = {value:.3f} at --full-thrust {self.full_thrust_mps2:g} m/s^2: {exc}"
            ) from None
        self.hover_thrust = value
        self._say(f"{name} = {value:.3f}: hover thrust seeded at {a:.2f} m/s^2 of command")

    def _offboard_mode(self, autopilot: int) -> OffboardMode:
        choice = self.options.autopilot
        if choice == "auto":
            if autopilot == MAV_AUTOPILOT_PX4:
                choice = "px4"
            elif autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
                choice = "ardupilot"
            else:
                raise ClientError(
                    f"the vehicle's autopilot is {autopilot}, neither PX4 (12) nor ArduPilot "
                    "(3); pass --autopilot px4 or --autopilot ardupilot"
                )
        self.autopilot = choice
        return OFFBOARD_MODES[choice]
