"""``flypend control``: the controller, unchanged, against any MAVLink vehicle.

The client runs the SAME :class:`flypend.harness.ground.GroundNode` and
:class:`flypend.controllers.controller.PendulumController` as the co-simulation,
behind pymavlink connection strings (``udpout:127.0.0.1:14540``, ``udpin:0.0.0.0:14550``,
``tcp:127.0.0.1:5760``, ``/dev/ttyUSB0`` with a baud rate): the flypend SITL, PX4,
ArduPilot or a serial radio. The sequence is PX4's offboard recipe:

1. send a ground-station HEARTBEAT once a second until the vehicle's HEARTBEAT (and,
   on the wall clock, the first motion-capture sample) arrives;
2. stream SET_ATTITUDE_TARGET at the controller's rate (50 Hz) from the first tick,
   and request arming (COMMAND_LONG 400) until the vehicle reports armed;
3. once armed and with the stream flowing, request OFFBOARD (COMMAND_LONG 176,
   p1 = 1, p2 = 6; on ArduPilot GUIDED_NOGPS, p2 = 20) until the vehicle reports it;
4. fly the scenario for ``duration_s`` in offboard, then stop sending (the vehicle
   enters its offboard-loss failsafe) and disarm if asked.

Clocks
------
The controller's ground time is the clock of the motion-capture time stamps: the
assumption of the paper's set-up, where the motion-capture system and the ground
station share a clock. The first stamp the client sees is its time zero (so a
circle starts ``circle_start`` after the client did). On the wall clock the offset
between the stamps and the local monotonic clock is estimated as the largest
``stamp - arrival`` seen so far (the least delayed sample) plus the nominal mocap
latency of the scenario (``mocap.link.latency_s``); ground time never runs back.
In lockstep (module :mod:`flypend.harness.sitl`) the ground time is the vehicle's
barrier time and the client ticks once per barrier.
"""

from __future__ import annotations

import csv
import json
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Literal, TextIO

from flypend.controllers.controller import DIAGNOSTIC_KEYS, PendulumController
from flypend.controllers.interface import Command, Controller, MocapSample
from flypend.controllers.modes import Mode
from flypend.fmu import spec
from flypend.harness.ground import ARDUPILOT_GUIDED_NOGPS, PX4_OFFBOARD, GroundNode, OffboardMode
from flypend.harness.scenario import Scenario
from flypend.harness.wiring import GROUND_COMPONENT, GROUND_SYSTEM, signing_config
from flypend.link import dialect as _dialect
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.signing import timestamp_from_unix
from flypend.link.transport import Transport

__all__ = [
    "ClientOptions",
    "ControlClient",
    "FrameSplitter",
    "GroundClock",
    "ClientError",
    "LOG_COLUMNS",
]

MSGID_ATT_POS_MOCAP = 138
MSGID_PENDULUM_MARKER = 48100
MSGID_TIMESYNC = 111
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
_OFFBOARD_MODES = {"px4": PX4_OFFBOARD, "ardupilot": ARDUPILOT_GUIDED_NOGPS}
_mod = _dialect.mavlink()

#: Columns of the ``--log`` CSV, one row per tick: ground time [s], whether the
#: vehicle reports armed and offboard, then the controller's diagnostics (mode,
#: estimates, errors, nominal, command; SI units, frame O, body FLU).
LOG_COLUMNS: tuple[str, ...] = ("t", "vehicle_armed", "vehicle_offboard", *DIAGNOSTIC_KEYS)


class ClientError(RuntimeError):
    """The vehicle did not do what the flight needs (no heartbeat, no arming, ...)."""


class FrameSplitter:
    """Cuts a byte stream (or datagrams) into MAVLink 1/2 frames, skipping garbage.

    Attributes
    ----------
    garbage_bytes : int
        Bytes skipped while looking for a frame start.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Append ``data``; return the whole frames now available, in order."""
        buf = self._buf
        buf += data
        out = []
        while buf:
            i = 0
            n = len(buf)
            while i < n and buf[i] not in (0xFD, 0xFE):
                i += 1
            if i:
                self.garbage_bytes += i
                del buf[:i]
                n -= i
            if n < 3:
                break
            if buf[0] == 0xFD:
                total = 12 + buf[1] + (13 if buf[2] & 1 else 0)
            else:
                total = 8 + buf[1]
            if n < total:
                break
            out.append(bytes(buf[:total]))
            del buf[:total]
        return out

    def flush(self) -> int:
        """Drop a partial frame (end of a datagram); return the bytes dropped."""
        n = len(self._buf)
        self.garbage_bytes += n
        self._buf.clear()
        return n


class GroundClock:
    """Ground time from motion-capture stamps on the local monotonic clock.

    Parameters
    ----------
    nominal_latency_s : float
        Assumed age of the least delayed mocap sample on arrival [s].
    """

    def __init__(self, nominal_latency_s: float) -> None:
        self.nominal_latency_s = float(nominal_latency_s)
        self.base: float | None = None
        self.offset = -math.inf
        """Stamp clock minus local clock [s]: max(stamp - arrival) + nominal latency."""

    def observe(self, stamp_s: float, arrival_local_s: float) -> None:
        """One sample stamped ``stamp_s`` [s, mocap clock] arrived at ``arrival_local_s``."""
        if self.base is None:
            self.base = stamp_s
        off = stamp_s - arrival_local_s + self.nominal_latency_s
        if off > self.offset:
            self.offset = off

    @property
    def ready(self) -> bool:
        return self.base is not None

    def ground(self, local_s: float) -> float:
        """Ground time [s] (zero at the first stamp) at local monotonic time ``local_s``."""
        return local_s + self.offset - self.base

    def local(self, ground_s: float) -> float:
        """Local monotonic time [s] at ground time ``ground_s``."""
        return ground_s - self.offset + self.base


class _ShiftedController:
    """The controller behind a time origin: samples reach it at ``stamp - base``."""

    def __init__(self, inner: Controller, on_sample: Callable[[float], float | None]) -> None:
        self.inner = inner
        self._on_sample = on_sample

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, sample: MocapSample) -> None:
        base = self._on_sample(sample.t)
        if base is not None:
            self.inner.observe(replace(sample, t=sample.t - base))

    def step(self, t: float) -> Command:
        return self.inner.step(t)

    def diagnostics(self) -> Mapping[str, float]:
        return self.inner.diagnostics()


@dataclass(frozen=True)
class ClientOptions:
    """How the client flies.

    Attributes
    ----------
    lockstep : {"auto", "on", "off"}
        "auto": lockstep iff the vehicle's HEARTBEAT sets MAV_MODE_FLAG_HIL_ENABLED
        (the flypend SITL with ``--lockstep``; pass "off" for PX4 HITL).
    autopilot : {"auto", "px4", "ardupilot"}
        Which offboard mode to request: PX4 OFFBOARD or ArduCopter GUIDED_NOGPS
        (which needs GUID_OPTIONS bit 3 for thrust to mean thrust). "auto": from the
        HEARTBEAT's autopilot field; any other autopilot is refused.
    full_thrust_mps2 : float or None
        Mass-normalised thrust at wire thrust 1.0 [m/s^2]; None: the scenario's
        plant ``a_max``. On PX4 this is the vehicle's maximum thrust over its mass.
    duration_s : float or None
        Flight time in offboard [s]; None: the scenario's ``duration_s``.
    disarm_on_exit : bool
        Send disarm (COMMAND_LONG 400, p1 = 0) after the stream stops.
    signing_key : bytes or None
        MAVLink 2 signing key for every connection.
    vehicle_system, mocap_system : int
        MAVLink system ids of the vehicle and of the motion-capture sender.
    wait_s : float
        Longest wait for the vehicle's heartbeat (and first mocap sample) [s, wall].
    handshake_s : float
        Longest time to get armed and into offboard [s, ground time].
    log_path : str or None
        Write one CSV row per tick (:data:`LOG_COLUMNS`) to this file.
    """

    lockstep: Literal["auto", "on", "off"] = "auto"
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    full_thrust_mps2: float | None = None
    duration_s: float | None = None
    disarm_on_exit: bool = False
    signing_key: bytes | None = field(default=None, repr=False)
    vehicle_system: int = 1
    mocap_system: int = 1
    wait_s: float = 30.0
    handshake_s: float = 10.0
    log_path: str | None = None

    def __post_init__(self) -> None:
        if self.lockstep not in ("auto", "on", "off"):
            raise ValueError(f"lockstep must be auto, on or off, got {self.lockstep!r}")
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ValueError(f"autopilot must be auto, px4 or ardupilot, got {self.autopilot!r}")
        for name in ("wait_s", "handshake_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")


class _Reader(threading.Thread):
    def __init__(self, transport: Transport, idx: int, q: queue.Queue) -> None:
        super().__init__(name=f"mavlink-reader-{idx}", daemon=True)
        self.transport, self.idx, self.q = transport, idx, q
        self.stopped = threading.Event()

    def run(self) -> None:
        tx, q, idx = self.transport, self.q, self.idx
        while not self.stopped.is_set():
            try:
                data = tx.recv(0.1)
            except OSError:
                if self.stopped.is_set():
                    return
                time.sleep(0.05)
                continue
            if data:
                q.put((time.monotonic(), idx, data))


class ControlClient:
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
    """

    def __init__(
        self,
        scenario: Scenario,
        radio: Transport,
        mocap: Transport | None = None,
        options: ClientOptions | None = None,
        out: TextIO = sys.stdout,
    ) -> None:
        self.sc = scenario
        self.options = opt = options or ClientOptions()
        self.out = out
        self.transports = [radio] + ([mocap] if mocap is not None else [])
        a_max = scenario.plant.get("a_max")
        full = opt.full_thrust_mps2 or float(a_max if a_max is not None else spec.default("a_max"))
        scale = ThrustScale(full)
        key = opt.signing_key
        self.controller = PendulumController(scenario.controller)
        self.clock = GroundClock(scenario.mocap.link.latency_s)
        self.ground = GroundNode(
            _ShiftedController(self.controller, self._on_stamp),
            LinkEnd.ground(
                thrust_scale=scale,
                signing=signing_config(key, 2),
                vehicle_system=opt.vehicle_system,
            ),
            LinkEnd.mocap(
                system_id=GROUND_SYSTEM,
                component_id=GROUND_COMPONENT,
                peer_system=opt.mocap_system,
                signing=signing_config(key, 3),
            ),
            request_offboard=True,
            request_arm=True,
        )
        self._barrier_mav = _mod.MAVLink(None, GROUND_SYSTEM, GROUND_COMPONENT)
        self._barrier_mav.robust_parsing = True
        if key is not None:
            self._barrier_mav.signing.secret_key = key
            self._barrier_mav.signing.timestamp = timestamp_from_unix(time.time())
        self.period = 1.0 / scenario.controller.timing.command_rate
        self.duration_s = opt.duration_s if opt.duration_s is not None else scenario.duration_s
        self.lockstep = False
        self._splitters = [FrameSplitter() for _ in self.transports]
        self._framing = [t.framing for t in self.transports]
        self._barriers = [-math.inf for _ in self.transports]
        self._lockstep_base: float | None = None
        self._arrival = 0.0
        self.ticks = 0
        self.first_tick_g = math.nan
        self.max_tick_late_s = 0.0
        self.g = 0.0
        self._last_tick_g = -math.inf
        self._modes_seen: list[str] = []
        self._printed_ground = 0
        self.offboard_at: float | None = None
        self.left_offboard = False
        self._log = None

    # --- receiving --------------------------------------------------------------------

    def _on_stamp(self, stamp_s: float) -> float | None:
        if self.lockstep:
            return self._lockstep_base
        self.clock.observe(stamp_s, self._arrival)
        return self.clock.base

    def _say(self, text: str) -> None:
        print(f"[control {self.g:9.3f}] {text}", file=self.out, flush=True)

    def _route(self, arrival: float, idx: int, data: bytes) -> None:
        sp = self._splitters[idx]
        frames = sp.feed(data)
        if self._framing[idx] == "datagram":
            sp.flush()
        self._arrival = arrival
        g = self.g
        for f in frames:
            if f[0] == 0xFD:
                msgid = f[7] | (f[8] << 8) | (f[9] << 16)
            else:
                msgid = f[5]
            if msgid == MSGID_ATT_POS_MOCAP or msgid == MSGID_PENDULUM_MARKER:
                self.ground.receive_mocap(g, f)
            elif msgid == MSGID_TIMESYNC and f[0] == 0xFD:
                self._on_timesync(idx, f)
            else:
                self.ground.receive_radio(g, f)

    def _on_timesync(self, idx: int, frame: bytes) -> None:
        try:
            m = self._barrier_mav.decode(bytearray(frame))
        except Exception:
            return
        h = m.get_header()
        if h.srcSystem != self.options.vehicle_system or m.tc1 != 0:
            return
        t = m.ts1 * 1e-9
        if t > self._barriers[idx]:
            self._barriers[idx] = t

    def _drain(self, q: queue.Queue, timeout: float) -> bool:
        try:
            item = q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return False
        self._route(*item)
        while True:
            try:
                item = q.get_nowait()
            except queue.Empty:
                return True
            self._route(*item)

    # --- ticking ----------------------------------------------------------------------

    def _tick(self, g: float, with_heartbeat: bool) -> None:
        self.g = g
        # one datagram per step, frames in the order they were packed (and signed):
        # the SET_ATTITUDE_TARGET first, then mode/arm requests and the heartbeat
        frames = self.ground.tick(g)
        if with_heartbeat:
            hb = self.ground.heartbeat()
            frames.append(hb)
            for tx in self.transports[1:]:
                tx.send(hb)
        self.transports[0].send(b"".join(frames))
        if self._log is not None:
            gn = self.ground
            d = self.controller.diagnostics()
            self._log.writerow(
                [g, int(gn.vehicle_armed), int(gn.vehicle_offboard)]
                + [d.get(k, math.nan) for k in DIAGNOSTIC_KEYS]
            )
        if not self.ticks:
            self.first_tick_g = g
        self.ticks += 1
        self._last_tick_g = g
        self._report(g)

    def _report(self, g: float) -> None:
        ev = self.ground.events
        for _t, text in ev[self._printed_ground :]:
            self._say(f"vehicle link: {text}")
        self._printed_ground = len(ev)
        mode = self.controller.mode.name
        if not self._modes_seen or self._modes_seen[-1] != mode:
            self._modes_seen.append(mode)
            self._say(f"controller: {mode}")
        g_vehicle = self.ground
        if g_vehicle.vehicle_offboard and g_vehicle.vehicle_armed:
            if self.offboard_at is None:
                self.offboard_at = g
                self._say(f"in offboard; flying {self.sc.name} for {self.duration_s:g} s")
        elif self.offboard_at is not None and not self.left_offboard:
            self.left_offboard = True
            self._say("the vehicle left offboard; stopping")

    def _done(self, g: float) -> str | None:
        if self.left_offboard:
            return "the vehicle left offboard"
        if self.offboard_at is not None and g - self.offboard_at >= self.duration_s:
            return "flight complete"
        if self.offboard_at is None and self.ticks and g >= self.options.handshake_s:
            gn = self.ground
            what = "arm" if not gn.vehicle_armed else "enter offboard"
            raise ClientError(f"the vehicle did not {what} within {self.options.handshake_s:g} s")
        return None

    # --- the flight -------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> dict[str, object]:
        """Fly; return the summary (also printed as one ``control stats`` line)."""
        q: queue.Queue = queue.Queue()
        readers = [_Reader(tx, i, q) for i, tx in enumerate(self.transports)]
        for r in readers:
            r.start()
        why = "stopped"
        log_file = None
        if self.options.log_path is not None:
            log_file = open(self.options.log_path, "w", newline="")  # noqa: SIM115
            self._log = csv.writer(log_file)
            self._log.writerow(LOG_COLUMNS)
        try:
            self._wait_for_vehicle(q, should_stop)
            if self.lockstep:
                why = self._fly_lockstep(q, should_stop)
            else:
                why = self._fly_realtime(q, should_stop)
        finally:
            self._say(f"stopping the setpoint stream ({why})")
            try:
                if self.options.disarm_on_exit:
                    self._disarm(q)
            finally:
                for r in readers:
                    r.stopped.set()
                if log_file is not None:
                    log_file.close()
                    self._log = None
        summary = self.summary(why)
        from flypend.harness.results import jsonable  # strict JSON: NaN and inf as null

        strict = json.dumps(jsonable(summary), sort_keys=True, allow_nan=False, default=float)
        print("control stats " + strict, file=self.out)
        self.out.flush()
        return summary

    def _wait_for_vehicle(self, q: queue.Queue, should_stop: Callable[[], bool]) -> None:
        end = time.monotonic() + self.options.wait_s
        next_hb = 0.0
        hb_frame = None
        while not should_stop():
            now = time.monotonic()
            if now >= next_hb:
                hb_frame = self.ground.heartbeat()
                for tx in self.transports:
                    tx.send(hb_frame)
                next_hb = now + 1.0
            hb = self.ground.vehicle_heartbeat
            if hb is not None:
                mode = self.options.lockstep
                self.lockstep = mode == "on" or (
                    mode == "auto" and bool(hb.base_mode & MAV_MODE_FLAG_HIL_ENABLED)
                )
                if self.lockstep and max(self._barriers) > -math.inf:
                    break
                if not self.lockstep and self.clock.ready:
                    break
            if now > end:
                missing = (
                    "HEARTBEAT"
                    if hb is None
                    else "lockstep barrier (TIMESYNC)"
                    if self.lockstep
                    else "motion capture (ATT_POS_MOCAP from system "
                    f"{self.options.mocap_system}; a real vehicle needs --mocap URL)"
                )
                raise ClientError(f"no {missing} from the vehicle within {self.options.wait_s:g} s")
            self._drain(q, 0.05)
        hb = self.ground.vehicle_heartbeat
        if hb is not None:
            self.ground.offboard_mode = mode = self._offboard_mode(hb.autopilot)
            self._say(
                f"vehicle {hb.system_id}/{hb.component_id}: type {hb.mav_type}, autopilot "
                f"{hb.autopilot}, armed {hb.armed}, custom mode 0x{hb.custom_mode:08x}; "
                f"lockstep {'on' if self.lockstep else 'off'}; will request {mode.name}"
            )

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
        return _OFFBOARD_MODES[choice]

    def _fly_realtime(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        clock, P = self.clock, self.period
        k = math.ceil(clock.ground(time.monotonic()) / P)
        hb_every = max(1, round(1.0 / P))
        while not should_stop():
            t_tick = clock.local(k * P)
            now = time.monotonic()
            if now < t_tick:
                self._drain(q, t_tick - now)
                continue
            late = now - t_tick
            if late > self.max_tick_late_s:
                self.max_tick_late_s = late
            if late > 5 * P:  # the process stalled: skip the missed ticks, keep the grid
                k = math.ceil(clock.ground(now) / P)
            self._tick(k * P, k % hb_every == 0)
            k += 1
            why = self._done(self.g)
            if why:
                return why
        return "interrupted"

    def _fly_lockstep(self, q: queue.Queue, should_stop: Callable[[], bool]) -> str:
        hb_every = max(1, round(1.0 / self.period))
        last_progress = time.monotonic()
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
                raise ClientError("lockstep: no barrier from the vehicle for 5 s")
            self._drain(q, 0.1)
        return "interrupted"

    def _disarm(self, q: queue.Queue) -> None:
        gn = self.ground
        gn.request_arm = False
        radio = self.transports[0]
        wait = 3.0 if self.lockstep else 1.5
        end = time.monotonic() + wait
        next_send = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_send:
                radio.send(gn.radio.pack_arm(False))
                next_send = time.monotonic() + 0.3
            self._drain(q, 0.05)
            hb = gn.vehicle_heartbeat
            acks = [e for _, e in gn.events if e.startswith("arm/disarm ack")]
            if (hb is not None and not hb.armed) or (acks and acks[-1].endswith("result 0")):
                self._report(self.g)
                self._say("disarmed")
                return
        self._say("disarm sent; no confirmation from the vehicle")

    def summary(self, why: str) -> dict[str, object]:
        """Plain-data summary of the flight."""
        modes = self._modes_seen
        final = self.controller.mode
        return {
            "result": why,
            "lockstep": self.lockstep,
            "ticks": self.ticks,
            "ground_time_s": self.g,
            "first_tick_s": self.first_tick_g,
            "offboard_at_s": self.offboard_at,
            "flight_s": None if self.offboard_at is None else self.g - self.offboard_at,
            "modes": modes,
            "final_mode": final.name,
            "balanced": final.balancing and Mode.DROPPED.name not in modes,
            "max_tick_late_s": self.max_tick_late_s,
            "clock_offset_s": self.clock.offset if self.clock.ready else None,
            "radio_rx": self.ground.radio.stats.as_dict(),
            "mocap_rx": self.ground.mocap.stats.as_dict(),
            "garbage_bytes": sum(s.garbage_bytes for s in self._splitters),
            "last_command": list(self.ground.last_command),
            "estimate": {
                k: v for k, v in self.controller.diagnostics().items() if k.startswith("est_")
            },
        }
