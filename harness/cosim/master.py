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
here the ground node is its peer on the same virtual clock.

The FMU (through :class:`flypend.harness.core.plant.FmuPlant`, fmpy's FMU2Slave with
variable communication steps) is advanced exactly to each event time. The
controller sees only what the link delivers; the vehicle node sets the FMU inputs
(zero-order hold). Periodic event times are ``k / rate``, never accumulated.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flypend.controllers.controller import DIAGNOSTIC_KEYS, PendulumController
from flypend.controllers.layout import STATE_NAMES
from flypend.controllers.modes import Mode
from flypend.fmu import spec
from flypend.harness import results
from flypend.harness.core.design_cache import DiskDesignCache
from flypend.harness.core.plant import FmuPlant
from flypend.harness.core.vehicle_side import NodeDriver, VehicleSide
from flypend.harness.core.wiring import (
    GROUND_COMPONENT,
    GROUND_SYSTEM,
    MOCAP_SYSTEM,
    virtual_signing,
)
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.nodes.recording import (
    GROUND_FIELDS,
    NULL_RECORDER,
    EventFeed,
    Recorder,
    fields_getter,
)
from flypend.harness.nodes.vehicle import VehicleMode
from flypend.harness.scenario import Scenario
from flypend.link.codec import LinkEnd, ThrustScale
from flypend.link.radio import channel_record

__all__ = ["RunResult", "Runner", "Simulation", "TIMESERIES_COLUMNS"]

_PLANT_COLUMNS = tuple(v.name for v in spec.OUTPUTS if v.type == "Real")
_ERROR_COLUMNS = (
    "x_err", "y_err", "z_err", "r_err", "s_err",
    "u_err", "v_err", "w_err", "p_err", "q_err",
)  # fmt: skip
_EST_COLUMNS = tuple(f"est_{n}" for n in STATE_NAMES)
_est_values = operator.itemgetter(*(DIAGNOSTIC_KEYS.index(k) for k in _EST_COLUMNS))
#: Columns of ``timeseries.csv``, in order. Units: SI, frame O; ``*_err`` are the
#: true errors (plant outputs minus the controller's nominal), in O for x..s and in
#: the rotating frame C for u..q (the controller's estimated ones are ``*_est_err``,
#: in the ``flypend control --log`` CSV); ``est_*`` the controller's estimates; ``cmd_*``
#: the command the ground sent at that tick; ``in_*`` what the vehicle applied.
TIMESERIES_COLUMNS: tuple[str, ...] = (
    ("t",)
    + _PLANT_COLUMNS
    + ("pendulum_dropped", "zeta", "on_vehicle", "held")
    + ("mode", "balancing", "circling", "vehicle_mode", "failsafe", "eta")
    + ("nom_x", "nom_y", "nom_z", "nom_r", "nom_s")
    + _ERROR_COLUMNS
    + _EST_COLUMNS
    + ("cmd_omega_x", "cmd_omega_y", "cmd_omega_z", "cmd_a")
    + ("in_omega_x", "in_omega_y", "in_omega_z", "in_a")
)


_ground_fields = fields_getter(TIMESERIES_COLUMNS, GROUND_FIELDS)
_D_STAMP_BACK = DIAGNOSTIC_KEYS.index("refused_stamp_back")
_D_STAMP_AHEAD = DIAGNOSTIC_KEYS.index("refused_stamp_ahead")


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
        """
        wall0 = time.perf_counter()
        sim = Simulation(self.plant, scenario, recorder, signing)
        wall1 = time.perf_counter()
        ts = sim.run(progress)
        sim.feed.poll()
        wall2 = time.perf_counter()
        summary = sim.summary(ts, wall2 - wall1, wall1 - wall0)
        res = RunResult(summary, ts, sim.events())
        if out_dir is not None:
            out_dir = Path(out_dir)
            # summary.json, written last, marks a complete run: an earlier run's must
            # not vouch for this one if it stops half way
            (out_dir / "summary.json").unlink(missing_ok=True)
            old = out_dir / "figures"
            if old.is_dir():  # an earlier run's figure here would pass for this run's
                for path in (*old.glob("fig[0-9]*.png"), old / "animation.gif"):
                    path.unlink(missing_ok=True)
            ts.write(out_dir / "timeseries.csv")
            if figures:
                from flypend.harness.figures.paper import draw_figures

                res.figures = draw_figures(ts, summary["kind"], out_dir)
            results.write_json(out_dir / "summary.json", summary)
            res.out_dir = out_dir
        return res


class Simulation:
    """One run: the vehicle side (:class:`VehicleSide`) and the ground node on one
    virtual clock; the ground is the vehicle side's peer and ticks at the
    controller's command rate."""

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
        self.controller = PendulumController(sc.controller, design_cache=DiskDesignCache())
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
        self.L = side.constants.L
        self.vehicle = side.vehicle
        self.ground = GroundNode(
            self.controller,
            LinkEnd.ground(
                thrust_scale=ThrustScale(side.constants.a_max), signing=sig and sig.ground
            ),
            LinkEnd.mocap(
                system_id=GROUND_SYSTEM,
                component_id=GROUND_COMPONENT,
                peer_system=MOCAP_SYSTEM,
                signing=sig and sig.ground_mocap,
            ),
            request_offboard=not sc.vehicle.start_offboard,
        )
        self._ipos, self._ir = side.ipos, side.ir
        # the peer's arrivals go straight to the ground node (no call in between)
        self.radio = self.ground.receive_radio
        self.mocap = self.ground.receive_mocap
        n_rows = int(math.ceil(sc.duration_s * self.tick_rate)) + 3
        self.ts = results.TimeSeries.empty(TIMESERIES_COLUMNS, n_rows)
        self._mode = self.controller.mode
        self._mode_events: list[tuple[float, str]] = []
        self.recorder = side.recorder = self.ground.recorder = recorder
        self._records = 0
        self.feed = EventFeed(
            recorder,
            [
                ("ground: ", self.ground.events),
                ("", self._mode_events),
                ("controller: ", self.controller.events),
            ],
        )

    # --- the peer of the vehicle side: the ground node (radio and mocap: __init__) ---

    def tick(self, t: float) -> None:
        side = self.side
        for frame in self.ground.tick(t):
            side.send_uplink(t, frame)
        mode = self.controller.mode
        if mode is not self._mode:
            self._mode_events.append((t, f"controller: {self._mode.name} -> {mode.name}"))
            self._mode = mode
        side.at_command(t, mode.balancing)
        self._log(t, side.out)
        if t >= self.recorder.next_ground_t:
            self._record(t)

    def _record(self, t: float) -> None:
        """The tick's row (true errors), events and ground-side link counters."""
        rec = self.recorder
        rec.ground(t, _ground_fields(self.ts.data[self.ts.n - 1].tolist()))
        self.feed.poll()
        self._records += 1
        if self._records % rec.link_every:
            return
        g = self.ground
        d = self.controller.diagnostic_values()
        rec.link(t, "downlink", {"rejected": g.radio.stats.rejected + g.radio.stats.corrupted})
        rec.link(
            t,
            "mocap",
            {
                "rejected": g.mocap.stats.rejected + g.mocap.stats.corrupted,
                "late": d[_D_STAMP_BACK] + d[_D_STAMP_AHEAD],
            },
        )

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

    # --- logging -----------------------------------------------------------------------

    def _log(self, t: float, out: np.ndarray) -> None:
        """Append one time-series row at time ``t`` from the plant outputs ``out``."""
        if self.ts.n >= self.ts.data.shape[0]:
            return
        v = out.tolist()
        ip, iq = self._ipos, self._ir
        x, y, z = v[ip : ip + 3]
        r, s = v[iq : iq + 2]
        est = _est_values(self.controller.diagnostic_values())
        mode = self.controller.mode
        circling = mode is Mode.CIRCLING
        nx, ny, nz, nr, ns, eta = self.controller.nominal_at(t)
        ex, ey, ez = x - nx, y - ny, z - nz
        side = self.side
        er, es = (r - nr, s - ns) if side.on_vehicle else (math.nan, math.nan)
        ce, se = math.cos(eta), math.sin(eta)
        vmode = self.vehicle.mode
        v.insert(0, t)
        v += (
            side.dropped_at is not None or side.plant_dropped(),
            math.sqrt(max(self.L * self.L - r * r - s * s, 0.0)),
            side.on_vehicle,
            side.held,
            int(mode),
            mode.balancing,
            circling,
            int(vmode),
            vmode is VehicleMode.FAILSAFE or vmode is VehicleMode.LAND,
            eta,
            nx, ny, nz, nr, ns,
            ex, ey, ez, er, es,
            ce * ex + se * ey, -se * ex + ce * ey, ez,
            ce * er + se * es, -se * er + ce * es,
        )  # fmt: skip
        v += est
        v += self.ground.last_command
        v += side.inputs
        self.ts.row()[:] = v

    # --- results -----------------------------------------------------------------------

    def events(self) -> list[tuple[float, str]]:
        ev = self.side.events + [(t, f"ground: {m}") for t, m in self.ground.events]
        ev += self._mode_events
        ev += [(t, f"controller: {m}") for t, m in self.controller.events]
        return sorted(ev)

    def summary(self, ts: results.TimeSeries, wall_s: float, setup_s: float) -> dict[str, Any]:
        sc, side = self.sc, self.side
        sim_time = float(ts["t"][-1]) if ts.n else 0.0
        metrics = results.summary_metrics(ts)
        vehicle_rx = self.vehicle.link.stats
        ground_rx = self.ground.radio.stats
        mocap_rx = self.ground.mocap.stats
        return {
            "scenario": sc.name,
            "kind": sc.controller.scenario,
            "seed": sc.seed,
            "sim_time_s": sim_time,
            "wall_time_s": wall_s,
            "setup_time_s": setup_s,
            "real_time_factor": sim_time / wall_s if wall_s > 0 else math.inf,
            "plant_steps": self.plant_steps,
            **({"signing": True} if self.signing else {}),
            **metrics,
            "released_at_s": side.released_at,
            "failsafe": self.vehicle.failsafe_at is not None,
            "link": {
                name: channel_record(ch.stats, rx) | {"in_flight": ch.in_flight()}
                for name, ch, rx in (
                    ("uplink", side.uplink, vehicle_rx),
                    ("downlink", side.downlink, ground_rx),
                    ("mocap", side.mocap_ch, mocap_rx),
                )
            },
            "events": [{"t": t, "event": m} for t, m in self.events()],
            "config": sc.to_dict(),
        }


def _progress(enabled: bool, total: float, name: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=int(math.ceil(total)), desc=name, unit="sim s", leave=False)
