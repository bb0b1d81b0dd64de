"""The ground side of a flight, written once for every clock.

:class:`GroundSide` is the controller (:class:`~flypend.controllers.controller
.PendulumController` with its design cache), the ground node
(:class:`~flypend.harness.nodes.ground.GroundNode`) and its two link ends, the
controller's mode-change events, the recording of each tick and, where the vehicle's
truth is at hand (``flypend run``), the tick's time-series row
(:data:`~flypend.harness.core.flight_log.TIMESERIES_COLUMNS`). It never reads a
clock: its drivers pass the time, ``flypend run`` its virtual clock
(:mod:`flypend.harness.cosim.master`) and ``flypend control`` the ground time of the
wall clock, the pose stamps or the lockstep barriers
(:mod:`flypend.harness.live.control_client`).

:class:`Reframe` puts the controller behind a time origin and a heading (the live
drivers: frame O of the pose source turned about z to the heading held).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from flypend.controllers.controller import DIAGNOSTIC_KEYS, ControllerConfig, PendulumController
from flypend.controllers.interface import Command, Controller, MocapSample
from flypend.controllers.modes import Mode
from flypend.controllers.observer import track_row as _track_row
from flypend.harness import results
from flypend.harness.core.design_cache import DiskDesignCache
from flypend.harness.core.flight_log import PLANT_COLUMNS, TIMESERIES_COLUMNS
from flypend.harness.nodes.ground import GroundNode
from flypend.harness.nodes.recording import (
    GROUND_FIELDS,
    NULL_RECORDER,
    EventFeed,
    Recorder,
    fields_getter,
)
from flypend.harness.nodes.vehicle import VehicleMode
from flypend.link import frames as _f
from flypend.link.codec import LinkEnd

__all__ = ["GroundSide", "Reframe"]

# the row's columns up to the plant outputs' end (t, then the outputs)
_N_TRUTH = 1 + TIMESERIES_COLUMNS.index(PLANT_COLUMNS[-1])
# a row as doubles in native byte order (numpy's), written by track_row
_ROW_BYTES = 8 * len(TIMESERIES_COLUMNS)
# the ``ground`` stream from the time series' row (true errors) or from the controller's
# diagnostics (its estimated errors, ``*_est_err``, in their place)
_row_fields = fields_getter(TIMESERIES_COLUMNS, GROUND_FIELDS)
_diag_fields = fields_getter(
    DIAGNOSTIC_KEYS, [f.replace("_err", "_est_err") for f in GROUND_FIELDS]
)
_D_STAMP_BACK = DIAGNOSTIC_KEYS.index("refused_stamp_back")
# the members the time-series row compares with, looked up once (a lookup through the
# enum class costs about 85 ns on Python 3.11)
_CIRCLING, _FAILSAFE, _LAND = Mode.CIRCLING, VehicleMode.FAILSAFE, VehicleMode.LAND
_BALANCING = Mode.BALANCING
_D_STAMP_AHEAD = DIAGNOSTIC_KEYS.index("refused_stamp_ahead")


class Reframe:
    """The controller behind a time origin and a heading.

    A sample reaches the controller at ``stamp - base`` (``on_sample`` returns the
    base, or None to drop the sample), with its pose and marker turned by
    ``-heading`` about O's z axis: the controller's frame O has its x axis along
    ``heading`` (ENU yaw [rad]), the heading held for the flight. Commands are body
    rates and thrust, which a turn of O leaves unchanged.
    """

    def __init__(
        self,
        inner: Controller,
        on_sample: Callable[[float], float | None],
        heading: float | None,
    ) -> None:
        self.inner = inner
        self._on_sample = on_sample
        self.heading = heading
        self.fixed_heading = heading is not None
        self.last_sample: MocapSample | None = None
        """The latest sample the clock accepted, in the pose source's O (not turned)."""
        self.last_seen: MocapSample | None = None
        """The latest sample, accepted or not (lockstep takes none before its first tick)."""

    def to_source(self, v: tuple[float, float, float]) -> tuple[float, float, float]:
        """A vector of the controller's O in the pose source's O [m] (turned back)."""
        return v if self.heading is None else _f.rotate_z(v, self.heading)

    def reset(self) -> None:
        self.inner.reset()
        if not self.fixed_heading:
            self.heading = None

    def observe(self, sample: MocapSample) -> None:
        self.last_seen = sample
        base = self._on_sample(sample.t)
        if base is None:
            return
        self.last_sample = sample
        if self.heading is None:
            self.heading = _f.yaw_of(sample.quaternion)
        a = -self.heading
        m = sample.marker
        self.inner.observe(
            MocapSample(
                sample.t - base,
                _f.rotate_z(sample.position, a),
                _f.quat_rotate_z(sample.quaternion, a),
                m if m[0] != m[0] else _f.rotate_z(m, a),
            )
        )

    def step(self, t: float) -> Command:
        return self.inner.step(t)

    def diagnostics(self) -> Mapping[str, float]:
        return self.inner.diagnostics()


class GroundSide:
    """The ground of one flight: controller, ground node, mode events, recording.

    Parameters
    ----------
    config : ControllerConfig
        The controller's configuration (its designs through
        :class:`~flypend.harness.core.design_cache.DiskDesignCache`).
    radio, mocap : LinkEnd
        The ground node's radio and motion-capture link ends.
    recorder : Recorder
        Where the flight is recorded (``--rerun``; the caller closes it).
    feed : bool
        True: the ground node's events, the controller's mode changes and its events go
        to the recorder with each recorded tick (an :class:`EventFeed`, :attr:`feed`).
        False: the driver reports them itself (``flypend control`` records them as it
        prints them).
    reframe : callable or None
        With a callable, the controller sits behind a :class:`Reframe` (:attr:`frame`)
        with this ``on_sample`` and ``heading``; None: the ground node talks to the
        controller directly (``flypend run``: the virtual clock is the ground's).
    heading : float or None
        The heading held [rad, ENU yaw] (with ``reframe``); None: the first sample's.
    **node_options
        The ground node's options (:class:`GroundNode`: ``request_offboard``, ...).

    Attributes
    ----------
    mode_events : list of (float, str)
        ``(t, "controller: A -> B")`` at each tick whose mode differs from the last.
    ts : TimeSeries or None
        The flight's time series once :meth:`log_truth` set it up.
    """

    def __init__(
        self,
        config: ControllerConfig,
        radio: LinkEnd,
        mocap: LinkEnd,
        *,
        recorder: Recorder = NULL_RECORDER,
        feed: bool = True,
        reframe: Callable[[float], float | None] | None = None,
        heading: float | None = None,
        **node_options: Any,
    ) -> None:
        self.controller = PendulumController(config, design_cache=DiskDesignCache())
        self._bind_controller()
        self.frame = None if reframe is None else Reframe(self.controller, reframe, heading)
        self.node = GroundNode(self.frame or self.controller, radio, mocap, **node_options)
        self._node_tick = self.node.tick
        self.recorder = self.node.recorder = recorder
        self._records = 0
        self._mode = self.controller.mode
        self.mode_events: list[tuple[float, str]] = []
        self.feed: EventFeed | None = None
        if feed:
            self.feed = EventFeed(recorder, self._feed_sources())
        self.ts: results.TimeSeries | None = None
        self._side: Any = None

    def _bind_controller(self) -> None:
        # the controller's calls of each time-series row, bound once (CPython 3.11 looks
        # a method of an instance of more than 30 attributes up generically)
        self._nominal_at = self.controller.nominal_at
        self._estimate_values = self.controller.estimate_values

    def _feed_sources(self) -> list[tuple[str, Any]]:
        return [
            ("ground: ", self.node.events),
            ("", self.mode_events),
            ("controller: ", self.controller.events),
        ]

    def set_controller(self, config: ControllerConfig) -> None:
        """A new controller for ``config`` before the first tick (``flypend control``:
        the thrust estimator and the ground state the vehicle calls for)."""
        self.controller = PendulumController(config, design_cache=DiskDesignCache())
        self._bind_controller()
        self._mode = self.controller.mode
        if self.frame is not None:
            self.frame.inner = self.controller
        else:
            self.node.controller = self.controller
        if self.feed is not None:
            self.feed.sources[2] = ("controller: ", self.controller.events)

    # --- one tick ----------------------------------------------------------------------

    def tick(self, t: float) -> list[bytes]:
        """The controller's tick at ``t`` [s, ground time]: the frames to send on the
        radio (SET_ATTITUDE_TARGET first, then mode/arm requests), in order; a mode
        change of the controller is noted in :attr:`mode_events`."""
        node_tick = self._node_tick  # (an attribute: called from a local)
        frames = node_tick(t)
        mode = self.controller.mode
        if mode is not self._mode:
            self.mode_events.append((t, f"controller: {self._mode.name} -> {mode.name}"))
            self._mode = mode
        return frames

    def record(self, t: float) -> None:
        """The tick at ``t`` [s] to the recorder (call it from ``recorder.next_ground_t``
        on): the time series' last row where there is one (true errors), else the
        controller's estimated errors; the events (with :attr:`feed`); the ground-side
        link counters every ``recorder.link_every``-th record."""
        rec = self.recorder
        ts = self.ts
        if ts is not None:
            rec.ground(t, _row_fields(ts.data[ts.n - 1].tolist()))
        else:
            rec.ground(t, _diag_fields(self.controller.diagnostic_values()))
        if self.feed is not None:
            self.feed.poll()
        self._records += 1
        if self._records % rec.link_every:
            return
        g = self.node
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

    # --- the time series (where the vehicle's truth is at hand) --------------------------

    def log_truth(self, side: Any, rows: int) -> results.TimeSeries:
        """Log :data:`TIMESERIES_COLUMNS` rows (:meth:`log`) against ``side``, a
        :class:`~flypend.harness.core.vehicle_side.VehicleSide` on the same clock, in a
        time series preallocated for ``rows`` rows; returns it (:attr:`ts`)."""
        n_out = len(side.out)
        if n_out != _N_TRUTH - 1:
            raise ValueError(f"the plant gives {n_out} outputs, the time series has {_N_TRUTH - 1}")
        self._side = side
        self._plant_dropped = side.plant_dropped  # (bound once, as _bind_controller's)
        self._L = side.constants.L
        self._ipos, self._ir = side.ipos, side.ir
        self.ts = results.TimeSeries.empty(TIMESERIES_COLUMNS, rows)
        self._bind_rows()
        self._out_src: Any = None  # the outputs array last bound (_bind_out)
        return self.ts

    def _bind_rows(self) -> None:
        """Bind :attr:`ts`'s array as bytes for :meth:`log` (again after it grew)."""
        data = self.ts.data
        if data.dtype != np.float64 or not data.flags.c_contiguous:
            raise ValueError("the time series must be a C-contiguous float64 array")
        self._rows_data, self._rows_cap = data, data.shape[0]
        self._rows_mv = memoryview(data).cast("B")

    def _bind_out(self, out: Any) -> None:
        """Bind the plant outputs ``out`` as float64 items for :meth:`log` (kept while
        :meth:`log` gets that very array; a converted copy only for this row: its values
        as ``tolist`` gives them, written as doubles)."""
        a = np.ascontiguousarray(out, dtype=np.float64)
        if a.shape != (_N_TRUTH - 1,):
            n = _N_TRUTH - 1
            raise ValueError(f"the plant gives {a.size} outputs, the time series has {n}")
        self._out_src = out if a is out else None
        self._out_d = memoryview(a)

    def log(self, t: float, out: np.ndarray) -> None:
        """Append one time-series row at time ``t`` [s] from the plant outputs ``out``
        (the FMU's Real outputs, SI, frame O): the vehicle's truth, the controller's
        mode, nominal, true errors (x..s in O, u..q in the rotating frame C) and
        estimates, the command sent at the last tick and the inputs the vehicle
        applies."""
        ts = self.ts
        n = ts.n
        if n >= self._rows_cap or ts.data is not self._rows_data:
            if n >= ts.data.shape[0]:  # full: TimeSeries.row doubles it
                ts.row()
                ts.n = n
            self._bind_rows()
        ts.n = n + 1  # (TimeSeries.row: the row committed at once)
        if out is not self._out_src:
            self._bind_out(out)
        side = self._side
        mode = self.controller.mode
        vmode = side.vehicle.mode
        circling = mode is _CIRCLING
        # (bound methods from attributes: called from locals)
        nominal_at, estimate_values, plant_dropped = (
            self._nominal_at,
            self._estimate_values,
            self._plant_dropped,
        )
        # the row written as C doubles into the array's bytes (the same floats as row
        # assignments, without numpy's per-call cost), in one call
        _track_row(
            self._rows_mv,
            n * _ROW_BYTES,
            t,
            self._out_d,
            self._ipos,
            self._ir,
            self._L,
            nominal_at(t),
            side.dropped_at is not None or plant_dropped(),
            side.on_vehicle,
            side.held,
            mode,
            circling or mode is _BALANCING,
            circling,
            vmode,
            vmode is _FAILSAFE or vmode is _LAND,
            estimate_values(),
            self.node.last_command,
            side.inputs,
        )

    # --- results -----------------------------------------------------------------------

    def events(self) -> list[tuple[float, str]]:
        """The ground node's events, the mode changes and the controller's events, each
        list in time order (prefixed ``ground:`` and ``controller:``)."""
        ev = [(t, f"ground: {m}") for t, m in self.node.events]
        ev += self.mode_events
        ev += [(t, f"controller: {m}") for t, m in self.controller.events]
        return ev
