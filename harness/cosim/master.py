"""The co-simulation master: FMU, link and controller on one virtual clock.

Events, each at its exact time (no arrival is rounded onto a grid):

- motion-capture samples at ``mocap.rate_hz`` (200 Hz): the plant is sampled, the
  sample is framed (ATT_POS_MOCAP + PENDULUM_MARKER, one datagram) and sent over
  the mocap channel; the vehicle's on-board loop runs (failsafe levelling);
- controller ticks at the controller's command rate (50 Hz): the ground node's
  controller computes a command that is framed (SET_ATTITUDE_TARGET) and sent over
  the radio uplink; a time-series row is logged;
- telemetry (ATTITUDE + LOCAL_POSITION_NED) and heartbeats over the downlink,
  heartbeats over the uplink;
- every arrival of a frame on any channel, at its emulated arrival time.

The vehicle side (plant, vehicle node, mocap, hand, telemetry, event order) is
:class:`flypend.harness.core.vehicle_side.VehicleSide`, the same one the SITL drives;
the ground side (controller, ground node, recording, the time-series row) is
:class:`flypend.harness.core.ground_side.GroundSide`, the same one ``flypend control``
drives; here it is the vehicle side's peer on the same virtual clock, and this module
is that clock and the wiring. The run directory is written by
:func:`flypend.harness.core.flight_log.write_run_dir`.

The FMU (through :class:`flypend.harness.core.plant.FmuPlant`, fmpy's FMU2Slave with
variable communication steps) is advanced exactly to each event time. The
controller sees only what the link delivers; the vehicle node sets the FMU inputs
(zero-order hold). Periodic event times are ``k / rate``, never accumulated.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flypend.controllers.modes import Mode
from flypend.harness import results
from flypend.harness.core.flight_log import TIMESERIES_COLUMNS, flight_summary, write_run_dir
from flypend.harness.core.ground_side import GroundSide
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide
from flypend.harness.core.wiring import (
    GROUND_COMPONENT,
    GROUND_SYSTEM,
    MOCAP_SYSTEM,
    virtual_signing,
)
from flypend.harness.nodes.recording import NULL_RECORDER, Recorder
from flypend.harness.scenario import Scenario
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.radio import channel_record

__all__ = ["RunResult", "Runner", "Simulation", "TIMESERIES_COLUMNS"]

_BALANCING, _CIRCLING = Mode.BALANCING, Mode.CIRCLING


@dataclass
class RunResult:
    """What one run produced.

    Attributes
    ----------
    summary : dict
        The ``summary.json`` content. ``wall_time_s`` is the wall time of the
        co-simulation loop and ``real_time_factor = sim_time_s / wall_time_s``;
        ``setup_time_s`` is the time spent before it (FMU reset, controller design,
        nodes and channels).
    timeseries : results.TimeSeries
        The logged rows (``TIMESERIES_COLUMNS``).
    events : list of (float, str)
        Mode changes and failsafe events of the vehicle, the ground station and the
        controller (at its command ticks), the hand's release and a drop, in time order.
    out_dir : Path or None
        Where the files went, if anywhere.
    figures : list of Path
        The figures drawn.
    """

    summary: dict[str, Any]
    timeseries: results.TimeSeries
    events: list[tuple[float, str]]
    out_dir: Path | None = None
    figures: list[Path] = field(default_factory=list)


class Runner:
    """Runs scenarios on one FMU instance, reset between runs.

    Parameters
    ----------
    plant : FmuPlant, optional
        An existing plant; by default one is built and instantiated on first use.
    """

    def __init__(self, plant: FmuPlant | None = None) -> None:
        self._plant = plant

    @property
    def plant(self) -> FmuPlant:
        if self._plant is None:
            self._plant = FmuPlant()
        return self._plant

    def close(self) -> None:
        if self._plant is not None:
            self._plant.close()
            self._plant = None

    def run(
        self,
        scenario: Scenario,
        out_dir: Path | None = None,
        *,
        progress: bool = False,
        figures: bool = True,
        recorder: Recorder = NULL_RECORDER,
        signing: bool = False,
        summary_config: bool = True,
    ) -> RunResult:
        """Co-simulate ``scenario``; write results into ``out_dir`` if given.

        Parameters
        ----------
        scenario : Scenario
            The validated set-up (``load_scenario``).
        out_dir : Path, optional
            Run directory: ``timeseries.csv``, ``summary.json``, ``figures/*.png``.
            The summary and figures of an earlier run there are removed first.
        progress : bool
            Show a progress bar (for interactive terminals).
        figures : bool
            Draw the paper's figures into ``out_dir/figures``.
        recorder : Recorder
            Where the run is recorded as it runs (:mod:`flypend.harness.viz.recorder`; the
            caller closes it).
        signing : bool
            MAVLink 2 signing on every link end (radio both ways, motion capture), with
            a key drawn from the scenario's seed
            (:func:`~flypend.harness.core.wiring.virtual_signing`).
        summary_config : bool
            The scenario as plain data in the summary's ``config`` (False: no such key,
            for a caller that keeps only the figures, e.g. a sweep's worker).
        """
        wall0 = time.perf_counter()
        sim = Simulation(self.plant, scenario, recorder, signing)
        wall1 = time.perf_counter()
        ts = sim.run(progress)
        sim.feed.poll()
        wall2 = time.perf_counter()
        summary = sim.summary(ts, wall2 - wall1, wall1 - wall0, config=summary_config)
        res = RunResult(summary, ts, sim.events())
        if out_dir is not None:
            out_dir = Path(out_dir)
            draw = None
            if figures:
                from flypend.harness.figures.paper import draw_figures as draw
            res.figures = write_run_dir(out_dir, ts, summary, draw)
            res.out_dir = out_dir
        return res


class Simulation:
    """One run: the vehicle side (:class:`VehicleSide`) and the ground side
    (:class:`GroundSide`) on one virtual clock; the ground is the vehicle side's peer
    and ticks at the controller's command rate. Times are seconds of simulated time."""

    def __init__(
        self,
        plant: FmuPlant,
        sc: Scenario,
        recorder: Recorder = NULL_RECORDER,
        signing: bool = False,
    ) -> None:
        self.plant = plant
        self.sc = sc
        self.signing = signing
        self.tick_rate = sc.controller.timing.command_rate
        sig = virtual_signing(sc.seed) if signing else None
        side = VehicleSide(
            plant,
            sc,
            NodeDriver(signing=sig and sig.vehicle),
            self,
            mocap_signing=sig and sig.mocap,
        )
        self.side = side
        self.vehicle = side.vehicle
        self.gs = gs = GroundSide(
            sc.controller,
            LinkEnd.ground(
                thrust_scale=ThrustScale(side.constants.a_max), signing=sig and sig.ground
            ),
            LinkEnd.mocap(
                system_id=GROUND_SYSTEM,
                component_id=GROUND_COMPONENT,
                peer_system=MOCAP_SYSTEM,
                signing=sig and sig.ground_mocap,
            ),
            recorder=recorder,
            request_offboard=not sc.vehicle.start_offboard,
        )
        self.controller, self.ground = gs.controller, gs.node
        # the peer's arrivals go straight to the ground node (no call in between)
        self.radio = self.ground.receive_radio
        self.mocap = self.ground.receive_mocap
        n_rows = int(math.ceil(sc.duration_s * self.tick_rate)) + 3
        self.ts = gs.log_truth(side, n_rows)
        # the ground side's and the vehicle side's per-tick calls, bound once (and
        # called from locals: CPython 3.11 looks a method up generically through an
        # instance attribute, or on an instance of more than 30 attributes)
        self._ground_tick, self._log, self._record = gs.tick, gs.log, gs.record
        self._send_uplink, self._at_command = side.send_uplink, side.at_command
        self.recorder = side.recorder = recorder
        self.feed = gs.feed

    # --- the peer of the vehicle side: the ground side (radio and mocap: __init__) ------

    def tick(self, t: float) -> None:
        side = self.side
        ground_tick, send, at_command, log = (
            self._ground_tick,
            self._send_uplink,
            self._at_command,
            self._log,
        )
        for frame in ground_tick(t):
            send(t, frame)
        mode = self.controller.mode
        at_command(t, mode is _BALANCING or mode is _CIRCLING)  # (Mode.balancing)
        log(t, side.out)
        if t >= self.recorder.next_ground_t:
            self._record(t)

    def heartbeat(self, t: float) -> None:
        self.side.send_uplink(t, self.ground.heartbeat())

    # --- the event loop --------------------------------------------------------------

    def run(self, progress: bool) -> results.TimeSeries:
        """Every event before ``duration_s`` (:meth:`VehicleSide.advance_to`), then the
        plant to ``duration_s`` and the last row (at the drop time if the plant
        terminated); with ``progress``, in whole simulated seconds between bar updates."""
        side, t_end = self.side, self.sc.duration_s
        before_end = math.nextafter(t_end, -math.inf)  # the events at t_end are not run
        bar = _progress(progress, t_end, self.sc.name)
        if bar is None:
            flying = side.advance_to(before_end, self)
        else:
            flying, k = True, 1
            while flying and k < t_end:
                flying = side.advance_to(float(k), self)
                bar.update(k - bar.n)
                k += 1
            flying = flying and side.advance_to(before_end, self)
            bar.update(bar.total - bar.n)
            bar.close()
        if flying and side.step_plant(t_end):
            self._log(t_end, side.out)
        else:
            self._log(self.plant.time, side.out)
        self.plant_steps = side.plant_steps
        return self.ts

    # --- results -----------------------------------------------------------------------

    def events(self) -> list[tuple[float, str]]:
        return sorted(self.side.events + self.gs.events())

    def summary(
        self, ts: results.TimeSeries, wall_s: float, setup_s: float, *, config: bool = True
    ) -> dict[str, Any]:
        """The run's ``summary.json`` (:func:`~flypend.harness.core.flight_log
        .flight_summary`, ``failsafe``, the link per channel, the scenario in ``config``
        unless ``config`` is False); ``wall_s`` the loop's and ``setup_s`` the set-up's
        wall time [s]."""
        sc, side = self.sc, self.side
        vehicle_rx = self.vehicle.link.stats
        ground_rx = self.ground.radio.stats
        mocap_rx = self.ground.mocap.stats
        out = flight_summary(
            sc,
            ts,
            wall_s=wall_s,
            setup_s=setup_s,
            plant_steps=self.plant_steps,
            signing=self.signing,
            released_at_s=side.released_at,
            vehicle={"failsafe": self.vehicle.failsafe_at is not None},
            link={
                name: channel_record(ch.stats, rx) | {"in_flight": ch.in_flight()}
                for name, ch, rx in (
                    ("uplink", side.uplink, vehicle_rx),
                    ("downlink", side.downlink, ground_rx),
                    ("mocap", side.mocap_ch, mocap_rx),
                )
            },
            events=self.events(),
        )
        if config:
            out["config"] = sc.to_dict()
        return out


def _progress(enabled: bool, total: float, name: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=int(math.ceil(total)), desc=name, unit="sim s", leave=False)
