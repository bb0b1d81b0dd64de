"""The control client's exit steps: LAND, the wait for landed, disarm, or flight
termination, as the options and the end of the flight ask.

:class:`ExitSteps` is a part of :class:`flypend.harness.live.control_client
.ControlClient` (its base class): it sends on the client's radio and drains its
telemetry while it waits. Times are seconds of the local monotonic clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from flypend.harness.live.client_options import (
    TERMINATE_EVERY_S,
    TERMINATE_WAIT_S,
)
from flypend.link.messages import (
    ARM_DISARM_FORCE,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_NAV_LAND,
    MAV_LANDED_STATE_ON_GROUND,
)

__all__ = ["ExitSteps"]


class ExitSteps:
    """The steps after the setpoint stream stopped (:class:`~flypend.harness.live
    .control_client.ControlClient`'s base class)."""

    def _wait(self, q, should_stop, seconds: float, done: Callable[[], bool], every, send) -> bool:
        """Drain telemetry until ``done()``, calling ``send()`` every ``every`` s."""
        end = time.monotonic() + seconds
        next_send = 0.0
        while time.monotonic() < end:
            if done():
                return True
            if self._kill() and not self._terminating:
                return False  # the caller terminates the flight
            if time.monotonic() >= next_send:
                send()
                next_send = time.monotonic() + every
            self._drain(q, 0.05)
            self._report(self.g)
        return done()

    def _land_accepted(self) -> bool:
        return any(text == "land ack: ACCEPTED" for _t, text in self.ground.events)

    def _landed(self) -> bool:
        # armed as the latest heartbeat or ACK says (a lockstep flight of a second may
        # have seen no heartbeat since arming)
        gn = self.ground
        return gn.landed_state == MAV_LANDED_STATE_ON_GROUND or not gn.vehicle_armed

    def _termination_refused(self) -> bool:
        r = self.ground.refusal
        return r is not None and r.command == MAV_CMD_DO_FLIGHTTERMINATION

    def _terminated(self) -> bool:
        """The vehicle accepted the flight termination or reports disarmed."""
        gn = self.ground
        accepted = any(text == "flight termination ack: ACCEPTED" for _t, text in gn.events)
        return accepted or not gn.vehicle_armed

    def _terminate(self, q, should_stop) -> bool:
        """MAV_CMD_DO_FLIGHTTERMINATION (param1 = 1: the motors stop; ArduCopter disarms,
        PX4 forces its failsafe outputs and latches until a reboot), sent every
        :data:`TERMINATE_EVERY_S` until the vehicle accepts it or reports disarmed."""
        gn = self.ground
        self._terminating = True
        self.exit_steps.append("terminate")
        self._say("FLIGHT TERMINATION (MAV_CMD_DO_FLIGHTTERMINATION): the motors stop")
        gn.refusal = None
        ok = self._wait(
            q,
            should_stop,
            TERMINATE_WAIT_S,
            lambda: self._terminated() or (self._termination_refused() and gn.refusal.permanent),
            TERMINATE_EVERY_S,
            lambda: self._send_command(
                gn.radio.pack_command_long(MAV_CMD_DO_FLIGHTTERMINATION, (1.0,))
            ),
        )
        if ok and self._terminated():
            self.terminated = "accepted"
            self._say("flight termination accepted")
        else:
            refused = self._termination_refused()
            self.terminated = "refused" if refused else "unconfirmed"
            why = f": {gn.refusal}" if refused else ""
            self._say(f"flight termination not confirmed by the vehicle{why}")
        return True

    def _exit_steps(self, q, should_stop, why: str) -> bool:
        """LAND, wait for landed, disarm, as the options and the end ask; or flight
        termination (a kill, or the safety rules with action ``terminate``). False if
        the vehicle did not report landed."""
        opt, gn = self.options, self.ground
        gn.request_arm = False
        gn.request_offboard = False
        radio = gn.radio
        action = self.breach.action if self.breach is not None else None
        if why == "killed" or action == "terminate":
            return self._terminate(q, should_stop)
        land = opt.land_on_exit or action == "land"
        if land and not self._landed():
            self._say("commanding LAND (MAV_CMD_NAV_LAND)")
            self.exit_steps.append("land")
            gn.refusal = None
            ok = self._wait(
                q,
                should_stop,
                max(opt.wait_s, 30.0),
                self._landed,
                1.0,
                lambda: (
                    None
                    if self._land_accepted()
                    else self._send_command(radio.pack_command_long(MAV_CMD_NAV_LAND, ()))
                ),
            )
            if self._kill():
                return self._terminate(q, should_stop)
            if not ok:
                self._say("the vehicle did not report landed")
                return False
            self._say("landed")
            self.exit_steps.append("landed")
            self.controller.set_on_ground(True)
        if not (opt.disarm_on_exit or land or opt.force_disarm):
            return True
        if not gn.vehicle_armed:
            self._say("disarmed")
            self.exit_steps.append("disarmed")
            return True
        force = False
        if gn.landed_state != MAV_LANDED_STATE_ON_GROUND:
            if not opt.force_disarm:
                self._say(
                    "not disarming: the vehicle does not report landed "
                    "(--land-on-exit lands first; --force-disarm disarms in the air)"
                )
                return not land
            force = True
        self.exit_steps.append("force disarm" if force else "disarm")
        p = (0.0, ARM_DISARM_FORCE) if force else (0.0,)
        disarmed = self._wait(
            q,
            should_stop,
            3.0 if self.lockstep else 2.0,
            lambda: gn.vehicle_heartbeat is not None and not gn.vehicle_heartbeat.armed,
            0.3,
            lambda: self._send_command(radio.pack_command_long(MAV_CMD_COMPONENT_ARM_DISARM, p)),
        )
        if self._kill() and not disarmed:
            return self._terminate(q, should_stop)
        if disarmed:
            self._say("disarmed")
            self.exit_steps.append("disarmed")
        else:
            self._say("disarm sent; no confirmation from the vehicle")
        return True
