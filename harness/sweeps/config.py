"""A sweep's configuration: the grid (:class:`SweepGrid`), the options and base scenario
(:class:`SweepConfig`, :func:`build_config`), their checks, and each run's seed
(:func:`run_seed`). The axes and their units are described in
:mod:`flypend.harness.sweeps.sweep`."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flypend.harness.results import json_text
from flypend.harness.sweeps.firmware import Firmware, Flight, flight_for
from flypend.harness.sweeps.store import (
    AIR_AXES,
    AXES,
    FIRMWARE_RUN_COLUMNS,
    RUN_COLUMNS,
    SweepError,
)

__all__ = [
    "cell_text",
    "AIR_KEYS",
    "DEFAULT_LOSS",
    "ENGAGE_MARGIN_S",
    "MAX_RUNS",
    "MAX_SEEDS",
    "OUTAGE_LINKS",
    "Cell",
    "Cosim",
    "SweepConfig",
    "SweepGrid",
    "TURBULENCE_LEVELS",
    "build_config",
    "check_can_engage",
    "preset_overrides",
    "run_seed",
]

#: Default loss grid [fraction], both radio directions.
DEFAULT_LOSS: tuple[float, ...] = (0.0, 0.001, 0.01, 0.05, 0.1, 0.2)
#: Balancing engages about 0.5 s after the pendulum is placed; an outage must start later.
ENGAGE_MARGIN_S = 1.0
#: Most runs per cell: beyond this the Wilson interval is narrower than 0.3 %.
MAX_SEEDS = 100_000
#: Most runs in one sweep (a sweep directory keeps one key per run in memory).
MAX_RUNS = 1_000_000
#: Cells whose scenario a :class:`SweepConfig` keeps after loading it once: a later run
#: of such a cell is that scenario with its own seed (no file parsed, nothing checked
#: twice). Beyond this many cells a run's scenario is loaded each time.
SCENARIO_CACHE_CELLS = 4096
#: Which links an ``--outage`` cuts: the scenario keys of their outage windows.
OUTAGE_LINKS: dict[str, tuple[str, ...]] = {
    "uplink": ("uplink.outages",),
    "mocap": ("mocap.link.outages",),
    "radio": ("uplink.outages", "downlink.outages"),
    "all": ("uplink.outages", "downlink.outages", "mocap.link.outages"),
}
#: Scenario keys the sweep sets itself (and the outage keys of its ``outage_link``);
#: ``overrides`` may not touch them.
_SWEPT_KEYS = frozenset(
    {"seed"}
    | {
        f"{d}.{k}"
        for d in ("uplink", "downlink")
        for k in ("loss_rate", "burst_length", "latency_s")
    }
)
#: The scenario keys each air axis sets (``overrides`` may not touch them when swept).
AIR_KEYS: dict[str, tuple[str, ...]] = {
    "wind": ("wind.velocity_mps",),
    "turbulence": ("wind.turbulence",),
    "push": ("push",),
}
_COMPENSATED_KEY = "controller.timing.command_latency"
_MANIFEST_FORMAT = "flypend-sweep/1"

Cell = tuple[float, float, float, float, float, float, float]

#: Turbulence levels by their index on the ``turbulence`` axis.
TURBULENCE_LEVELS: tuple[str, ...] = ("off", "light", "moderate", "severe")
#: The air axes' default values: a cell with these (and ``air_axes`` empty) is the
#: sweep of the radio alone, and its seed is that of its first four values.
_AIR_OFF = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Cosim:
    """A co-simulated run with options beyond its scenario (a worker's task; a run
    without them is its Scenario alone)."""

    scenario: Any  # flypend.harness.scenario.Scenario
    signing: bool = False

    @property
    def seed(self) -> int:
        return self.scenario.seed


# --- configuration ------------------------------------------------------------------------


def _axis(name: str, values: Iterable[float], low: float, high: float, what: str) -> tuple:
    vals = tuple(values)
    if not vals:
        raise SweepError(f"`{name}`: give at least one value")
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SweepError(f"`{name}`: {v!r} is not a finite number")
        if not low <= v <= high:
            raise SweepError(f"`{name}`: {v!r} is out of range; {what}")
        out.append(float(v))
    dup = sorted({v for v in out if out.count(v) > 1})
    if dup:
        raise SweepError(f"`{name}`: repeated value(s) {', '.join(map(repr, dup))}")
    return tuple(out)


@dataclass(frozen=True)
class SweepGrid:
    """The grid of a sweep; every combination of the axes is one cell.

    Attributes
    ----------
    loss : tuple of float
        Radio frame-loss rate, uplink and downlink [fraction, 0..0.5].
    burst : tuple of float
        Mean loss-burst length, uplink and downlink [frames, >= 1].
    latency : tuple of float
        One-way radio latency, uplink and downlink [s, 0..1].
    outage : tuple of float
        Uplink outage duration [s, >= 0; 0 = no outage].
    wind : tuple of float
        Steady wind speed [m/s, 0..50] along the sweep's air heading
        (:attr:`SweepConfig.air_heading_deg`, +x of O by default; swept: the FMU's air on).
    turbulence : tuple of float
        Dryden turbulence level, the index into :data:`TURBULENCE_LEVELS` (0 off,
        1 light, 2 moderate, 3 severe).
    push : tuple of float
        Impulse of a push at the top of the tube along the sweep's air heading [N s,
        0..10; 0 = none].
    """

    loss: tuple[float, ...]
    burst: tuple[float, ...]
    latency: tuple[float, ...]
    outage: tuple[float, ...]
    wind: tuple[float, ...] = (0.0,)
    turbulence: tuple[float, ...] = (0.0,)
    push: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        for name, low, high, what in (
            ("loss", 0.0, 0.5, "a loss rate is in [0, 0.5]"),
            ("burst", 1.0, 1e6, "a mean burst length is >= 1 frame"),
            ("latency", 0.0, 1.0, "a one-way latency is in [0, 1] s"),
            ("outage", 0.0, 1e6, "an outage duration is >= 0 s"),
            ("wind", 0.0, 50.0, "a wind speed is in [0, 50] m/s"),
            ("turbulence", 0.0, 3.0, "a turbulence level is off, light, moderate or severe"),
            ("push", 0.0, 10.0, "a push impulse is in [0, 10] N s"),
        ):
            object.__setattr__(self, name, _axis(name, getattr(self, name), low, high, what))
        bad = [v for v in self.turbulence if v != int(v)]
        if bad:
            raise SweepError(f"`turbulence`: {bad[0]!r} is not a level (0, 1, 2 or 3)")

    def cells(self) -> list[Cell]:
        """Every cell, values in :data:`AXES` order, the last axis fastest."""
        return list(self.iter_cells())

    def iter_cells(self) -> Iterator[Cell]:
        """The cells of :meth:`cells`, one at a time."""
        return itertools.product(*(getattr(self, a) for a in AXES))

    @property
    def n_cells(self) -> int:
        return math.prod(len(getattr(self, a)) for a in AXES)

    def __contains__(self, cell: object) -> bool:
        return (
            isinstance(cell, tuple)
            and len(cell) == len(AXES)
            and all(v in getattr(self, a) for a, v in zip(AXES, cell, strict=True))
        )

    def varying(self) -> tuple[str, ...]:
        """Names of the axes with more than one value, in :data:`AXES` order."""
        return tuple(a for a in AXES if len(getattr(self, a)) > 1)


@dataclass(frozen=True)
class SweepConfig:
    """Everything that determines a sweep's results (the ``sweep.json`` manifest).

    Build it with :func:`build_config`, which fills axes left open from the scenario.

    Attributes
    ----------
    scenario : str
        Built-in scenario name or a scenario ``.toml`` path.
    grid : SweepGrid
        The grid.
    seeds : int
        Runs per cell (replicates), >= 1.
    base_seed : int
        The one seed every run's seed is derived from, >= 0.
    outage_at_s : float
        Start of the uplink outage [s, simulation time].
    overrides : tuple of (str, value)
        Extra dotted scenario overrides (``duration_s`` among them, if given).
    compensate_latency : bool
        True: the controller's assumed command latency
        (``controller.timing.command_latency``) follows each cell's ``latency``.
        False (default): it keeps the scenario's assumption (20 ms), so a latency
        axis measures robustness to latency the controller does not know about.
    outage_link : str
        What an outage cuts (:data:`OUTAGE_LINKS`): ``"uplink"`` (the commands,
        default), ``"mocap"`` (the motion-capture feed), ``"radio"`` (both radio
        directions) or ``"all"``.
    firmware : Firmware or None
        None: every run is a co-simulation of flypend's vehicle. Otherwise each run
        is a whole flight of this real autopilot on the FMU
        (:mod:`flypend.harness.sweeps.firmware`).
    run_timeout_s : float or None
        Real firmware: a run's wall-time limit [s]; None: from its flight
        (:func:`flypend.harness.sweeps.firmware.default_timeout_s`).
    signing : bool
        MAVLink 2 signing on every link of every run: co-simulation, a key drawn from
        the run's seed (:func:`flypend.harness.core.wiring.virtual_signing`); real
        firmware, a key made for the run (ArduCopter: installed with
        ``--setup-signing``; this PX4 build has no signing).
    air_axes : tuple of str
        The air axes swept (of ``wind``, ``turbulence``, ``push``): their values go
        into each run's ``[wind]`` and ``[push]``, which turns the FMU's air on in
        every run (a wind of 0 is still air with drag). The others keep the base
        scenario's air (their columns hold 0).
    push_at_s : float
        When a push starts [s, simulation time] (``push`` swept); it lasts the
        ``[push]`` table's default ``duration_s`` (20 ms).
    air_heading_deg : float
        Horizontal direction of the swept wind and push in frame O [deg, -180..180,
        from +x toward +y; default 0, along +x]. Refused unless ``wind`` or ``push`` is
        swept.
    """

    scenario: str
    grid: SweepGrid
    seeds: int
    base_seed: int
    outage_at_s: float
    overrides: tuple[tuple[str, Any], ...] = ()
    compensate_latency: bool = False
    outage_link: str = "uplink"
    air_axes: tuple[str, ...] = ()
    push_at_s: float = math.nan
    _base: Any = field(default=None, repr=False, compare=False)
    firmware: Firmware | None = None
    run_timeout_s: float | None = None
    signing: bool = False
    air_heading_deg: float = 0.0
    _cell_scenarios: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from flypend.harness.scenario import load_scenario

        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise SweepError(f"`seeds` must be an integer >= 1, got {self.seeds!r}")
        if self.seeds > MAX_SEEDS:
            raise SweepError(f"`seeds` must be at most {MAX_SEEDS:,}, got {self.seeds:,}")
        if self.n_runs > MAX_RUNS:
            raise SweepError(
                f"{self.grid.n_cells:,} cells x {self.seeds:,} seeds = {self.n_runs:,} runs; a "
                f"sweep does at most {MAX_RUNS:,}: split it or give fewer seeds"
            )
        if (
            isinstance(self.base_seed, bool)
            or not isinstance(self.base_seed, int)
            or self.base_seed < 0
        ):
            raise SweepError(f"`base_seed` must be an integer >= 0, got {self.base_seed!r}")
        if not isinstance(self.compensate_latency, bool):
            raise SweepError(
                f"compensate_latency must be True or False, got {self.compensate_latency!r}"
            )
        if self.outage_link not in OUTAGE_LINKS:
            raise SweepError(
                f"`outage_link` must be one of {', '.join(OUTAGE_LINKS)}, got {self.outage_link!r}"
            )
        unknown = [a for a in self.air_axes if a not in AIR_AXES]
        if unknown or len(set(self.air_axes)) != len(self.air_axes):
            raise SweepError(f"`air_axes` must be distinct of {AIR_AXES}, got {self.air_axes}")
        for a in AIR_AXES:
            if a not in self.air_axes and getattr(self.grid, a) != (0.0,):
                raise SweepError(f"`{a}` has values but is not in `air_axes`")
        h = self.air_heading_deg
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not -180 <= h <= 180:
            raise SweepError(f"`air_heading_deg` must be in [-180, 180] deg, got {h!r}")
        if h != 0 and not {"wind", "push"} & set(self.air_axes):
            raise SweepError(
                "`air_heading_deg` turns the swept `wind` or `push`: sweep one of them"
            )
        air_keys = {k for a in self.air_axes for k in AIR_KEYS[a]}
        if self.air_axes:
            air_keys.add("plant.air")
        for key, _ in self.overrides:
            if (
                key in _SWEPT_KEYS
                or key in OUTAGE_LINKS[self.outage_link]
                or (self.compensate_latency and key == _COMPENSATED_KEY)
                or key in air_keys
                or key.split(".")[0] in air_keys
            ):
                raise SweepError(
                    f"override {key} is set by the sweep itself; use `loss`, `burst`, "
                    "`latency`, `outage`, `wind`, `turbulence`, `push` or `base_seed`"
                )
        if self.firmware is not None and not isinstance(self.firmware, Firmware):
            raise SweepError(f"`firmware` must be a Firmware or None, got {self.firmware!r}")
        t = self.run_timeout_s
        if t is not None:
            if self.firmware is None:
                raise SweepError("`run_timeout_s` is for real firmware (`vehicle`)")
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not 10 <= t <= 1e5:
                raise SweepError(f"`run_timeout_s` must be in [10, 1e5] s, got {t!r}")
        if not isinstance(self.signing, bool):
            raise SweepError(f"`signing` must be True or False, got {self.signing!r}")
        if self.signing and self.vehicle == "px4":
            raise SweepError(
                "`signing`: this PX4 build (1.17) has no MAVLink 2 signing (README, security "
                "model); sweep PX4 unsigned"
            )
        base = load_scenario(self.scenario, self.overrides)
        object.__setattr__(self, "_base", base)
        duration = base.duration_s
        if "push" in self.air_axes and base.push is not None:
            raise SweepError(f"{self.scenario} has a [push] of its own; the `push` axis sets it")
        if "push" in self.air_axes and self.grid.push != (0.0,):
            start = self.push_at_s
            _check_engaged(base, start, "push_at_s", "the push", ("comes", "come"))
            strongest = tuple(max(getattr(self.grid, a)) for a in AXES)
            if start + self.scenario_for(strongest, 0).push.duration_s > duration:
                raise SweepError(
                    f"the push at {start:g} s ends after the run ({duration:g} s); set "
                    "`push_at_s` or lengthen `duration_s`"
                )
        if self.grid.outage != (0.0,):
            start = self.outage_at_s
            _check_engaged(base, start, "outage_at_s", "the outage", ("starts", "start"))
            end = start + max(self.grid.outage)
            if end > duration:
                raise SweepError(
                    f"an outage of {max(self.grid.outage):g} s from {start:g} s ends after "
                    f"the run ({duration:g} s); shorten `outage` or lengthen `duration_s`"
                )
        for pick in (min, max):
            cell = tuple(pick(getattr(self.grid, a)) for a in AXES)
            self.scenario_for(cell, 0)  # the scenario validates the radio values
            if self.firmware is not None:
                self._check_flight(cell)

    @property
    def vehicle(self) -> str:
        """``"sitl"`` (co-simulation) or the real autopilot's name."""
        return "sitl" if self.firmware is None else self.firmware.vehicle

    @property
    def columns(self) -> tuple[str, ...]:
        """The ``runs.csv`` layout of this sweep."""
        return RUN_COLUMNS if self.firmware is None else FIRMWARE_RUN_COLUMNS

    def task_for(self, cell: Cell, replicate: int):  # noqa: ANN201
        """What a worker runs for one run: its Scenario (co-simulation) or its
        :class:`~flypend.harness.sweeps.firmware.Flight` (real firmware)."""
        if self.firmware is None:
            sc = self.scenario_for(cell, replicate)
            return Cosim(sc, signing=True) if self.signing else sc
        return self.flight_for(cell, replicate)

    def flight_for(self, cell: Cell, replicate: int) -> Flight:
        """The real-firmware flight of one run (the scenario's overrides, the cell's
        radio and the run's seed)."""
        seed = run_seed(self.base_seed, cell, replicate)
        over = [*self.overrides, *self.cell_overrides(cell)]
        return flight_for(
            self.firmware,
            self.scenario,
            self._base,
            over,
            seed,
            timeout_s=self.run_timeout_s,
            signing=self.signing,
        )

    def _check_flight(self, cell: Cell) -> None:
        """The physics' and the client's scenarios of a flight load (values the
        programs would refuse are a one-line error before any run)."""
        from flypend.harness.scenario import load_scenario, refuse_autopilot_owned

        f = self.flight_for(cell, 0)
        for who, over in (("physics", f.physics_overrides), ("client", f.control_overrides)):
            try:
                if who == "physics":
                    refuse_autopilot_owned(k for k, _ in over)
                load_scenario(self.scenario, over)
            except ValueError as exc:
                raise SweepError(f"cell {cell_text(cell)}, the {who}'s scenario: {exc}") from None

    @property
    def base(self):
        """The base scenario (overrides applied, grid not) [flypend.harness.scenario.Scenario]."""
        return self._base

    @property
    def duration_s(self) -> float:
        return self._base.duration_s

    @property
    def n_runs(self) -> int:
        return self.grid.n_cells * self.seeds

    @property
    def _heading(self) -> tuple[float, float]:
        """cos and sin of :attr:`air_heading_deg` (exactly 1 and 0 at the default)."""
        if self.air_heading_deg == 0:
            return 1.0, 0.0
        h = math.radians(self.air_heading_deg)
        return math.cos(h), math.sin(h)

    def cell_overrides(self, cell: Cell) -> list[tuple[str, Any]]:
        """Scenario overrides of one cell (both radio directions; the outage on the
        links of :attr:`outage_link`)."""
        loss, burst, latency, outage = cell[:4]
        wind, turbulence, push = tuple(cell[4:]) or _AIR_OFF
        out: list[tuple[str, Any]] = []
        for d in ("uplink", "downlink"):
            out += [(f"{d}.loss_rate", loss), (f"{d}.burst_length", burst)]
            out.append((f"{d}.latency_s", latency))
        window = ((self.outage_at_s, self.outage_at_s + outage),) if outage > 0 else ()
        out += [(key, window) for key in OUTAGE_LINKS[self.outage_link]]
        if self.compensate_latency:
            out.append((_COMPENSATED_KEY, latency))
        air = self.air_axes
        if air:  # the FMU's air in every cell (a wind of 0 or no push: still air, drag on)
            out.append(("plant.air", True))
        ch, sh = self._heading
        if "wind" in air:
            out.append(("wind.velocity_mps", [wind * ch, wind * sh, 0.0]))
        if "turbulence" in air:
            out.append(("wind.turbulence", TURBULENCE_LEVELS[int(turbulence)]))
        if "push" in air and push > 0:
            out += [
                ("push.time_s", self.push_at_s),
                ("push.impulse_Ns", [push * ch, push * sh, 0.0]),
            ]
        return out

    def scenario_for(self, cell: Cell, replicate: int):
        """The scenario of one run (validated), with its derived seed."""
        from flypend.harness.scenario import load_scenario

        seed = run_seed(self.base_seed, cell, replicate)
        key = tuple(map(float, cell))
        sc = self._cell_scenarios.get(key)
        if sc is not None:  # the seed is a plain field: nothing in a scenario derives from it
            return dataclasses.replace(sc, seed=seed)
        try:
            sc = load_scenario(
                self.scenario, [*self.overrides, *self.cell_overrides(cell), ("seed", seed)]
            )
        except ValueError as exc:
            raise SweepError(f"cell {cell_text(cell)}: {exc}") from None
        if len(self._cell_scenarios) < SCENARIO_CACHE_CELLS:
            self._cell_scenarios[key] = sc
        return sc

    def manifest(self) -> dict[str, Any]:
        """Plain-data description; two sweeps with equal manifests give equal tables."""
        data = {
            "format": _MANIFEST_FORMAT,
            "scenario": self.scenario,
            "grid": {a: list(getattr(self.grid, a)) for a in AXES},
            "seeds": self.seeds,
            "base_seed": self.base_seed,
            "outage_at_s": self.outage_at_s,
            "compensate_latency": self.compensate_latency,
            **({} if self.outage_link == "uplink" else {"outage_link": self.outage_link}),
            **({"air_axes": list(self.air_axes)} if self.air_axes else {}),
            **({"push_at_s": self.push_at_s} if "push" in self.air_axes else {}),
            **({"air_heading_deg": self.air_heading_deg} if self.air_heading_deg else {}),
            "overrides": [[k, v] for k, v in self.overrides],
            "columns": list(self.columns),
            "scenario_config": self._base.to_dict() | {"seed": None},
        }
        if self.firmware is not None:  # a co-simulation's manifest stays as it was
            data["firmware"] = self.firmware.manifest() | {"run_timeout_s": self.run_timeout_s}
        if self.signing:
            data["signing"] = True
        return json.loads(json_text(data, default=str))


def build_config(
    scenario: str = "circle",
    *,
    loss: Sequence[float] | None = DEFAULT_LOSS,
    burst: Sequence[float] | None = None,
    latency: Sequence[float] | None = None,
    outage: Sequence[float] | None = None,
    wind: Sequence[float] | None = None,
    turbulence: Sequence[str | float] | None = None,
    push: Sequence[float] | None = None,
    push_at_s: float | None = None,
    air_heading_deg: float = 0.0,
    seeds: int = 20,
    base_seed: int = 0,
    duration_s: float | None = None,
    outage_at_s: float | None = None,
    overrides: Sequence[tuple[str, Any]] = (),
    compensate_latency: bool = False,
    outage_link: str = "uplink",
    firmware: Firmware | None = None,
    run_timeout_s: float | None = None,
    signing: bool = False,
) -> SweepConfig:
    """Make a :class:`SweepConfig`; an axis given as None takes the scenario's value.

    Parameters
    ----------
    scenario : str
        ``"hover"``, ``"circle"`` or a scenario ``.toml`` path.
    loss, burst, latency, outage : sequence of float or None
        Axis values (see :class:`SweepGrid`); None fixes the axis at the base
        scenario's uplink value (outage: 0, none).
    wind, turbulence, push : sequence or None
        The air's axes (see :class:`SweepGrid`; turbulence by level name or index);
        None: not swept, the base scenario's air.
    push_at_s : float, optional
        When the swept push comes [s]; default half the duration.
    air_heading_deg : float
        Direction of the swept wind and push (see :class:`SweepConfig`) [deg, O].
    seeds : int
        Runs per cell.
    base_seed : int
        Base of every run's seed.
    duration_s : float, optional
        Simulated time per run [s]; default the scenario's.
    outage_at_s : float, optional
        Start of the outage [s]; default half the duration.
    overrides : sequence of (str, value)
        Extra dotted scenario overrides (``--set``).
    compensate_latency : bool
        Let the controller's assumed command latency follow the cell's latency
        (see :class:`SweepConfig`).
    outage_link : str
        What an outage cuts (see :class:`SweepConfig`).
    firmware : Firmware, optional
        Fly each run with this real autopilot
        (:func:`flypend.harness.sweeps.firmware.find_firmware`).
    run_timeout_s : float, optional
        Real firmware: a run's wall-time limit [s].
    signing : bool
        MAVLink 2 signing on every link (see :class:`SweepConfig`).
    """
    from flypend.harness.scenario import load_scenario

    ov = list(overrides)
    if duration_s is not None:
        if isinstance(duration_s, bool) or not (
            isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0
        ):
            raise SweepError(f"`duration_s` must be > 0 s, got {duration_s!r}")
        ov.append(("duration_s", float(duration_s)))
    for key, _ in ov:
        if key in _SWEPT_KEYS or key in OUTAGE_LINKS.get(outage_link, ()):
            raise SweepError(
                f"override {key} is set by the sweep itself; use `loss`, `burst`, "
                "`latency`, `outage` or `base_seed`"
            )
    base = load_scenario(scenario, ov)
    levels = None
    if turbulence is not None:
        levels = []
        for v in turbulence:
            if isinstance(v, str):
                if v not in TURBULENCE_LEVELS:
                    raise SweepError(
                        f"`turbulence`: {v!r} is not one of {', '.join(TURBULENCE_LEVELS)}"
                    )
                v = TURBULENCE_LEVELS.index(v)
            levels.append(v)
    air = tuple(a for a, v in zip(AIR_AXES, (wind, levels, push), strict=True) if v is not None)
    grid = SweepGrid(
        loss=(base.uplink.loss_rate,) if loss is None else tuple(loss),
        burst=(base.uplink.burst_length,) if burst is None else tuple(burst),
        latency=(base.uplink.latency_s,) if latency is None else tuple(latency),
        outage=(0.0,) if outage is None else tuple(outage),
        wind=(0.0,) if wind is None else tuple(wind),
        turbulence=(0.0,) if levels is None else tuple(levels),
        push=(0.0,) if push is None else tuple(push),
    )
    start = base.duration_s / 2 if outage_at_s is None else float(outage_at_s)
    push_start = base.duration_s / 2 if push_at_s is None else float(push_at_s)
    return SweepConfig(
        str(scenario),
        grid,
        seeds,
        base_seed,
        start,
        tuple(ov),
        compensate_latency,
        outage_link,
        air,
        push_start if push is not None else math.nan,
        firmware=firmware,
        run_timeout_s=run_timeout_s,
        signing=signing,
        air_heading_deg=air_heading_deg,
    )


def preset_overrides(name: str) -> tuple[list[tuple[str, Any]], float | None]:
    """A radio preset (:mod:`flypend.link.presets`) as a sweep takes it: the scenario
    overrides of its hardware on both directions, without the latency (the sweep's
    latency axis), and that latency [s], the axis's default (None if the preset's
    directions differ: then the sweep must be given its latency).
    """
    from flypend.link.presets import preset

    p = preset(name)
    lat = {d: p.fields_for(d)["latency_s"] for d in ("uplink", "downlink")}
    hw = [o for d in ("uplink", "downlink") for o in p.overrides(d, d) if o[0] != f"{d}.latency_s"]
    return hw, (lat["uplink"] if lat["uplink"] == lat["downlink"] else None)


def check_can_engage(config: SweepConfig) -> None:
    """Raise :class:`SweepError` if every run of ``config`` ends before balancing can
    engage (a sweep of such runs can only report 0 % success)."""
    base = config.base
    if base.duration_s <= base.earliest_engage_s:
        raise SweepError(
            f"every run ends at {base.duration_s:g} s, before balancing can engage (the "
            f"pendulum is placed at {base.hand.place_at_s:g} s, and the controller engages "
            f"{base.controller.modes.engage_hold_time:g} s later at the earliest): "
            f"lengthen `duration_s` beyond {base.earliest_engage_s:g} s"
        )


def _check_engaged(base, start: float, param: str, what: str, verb: tuple[str, str]) -> None:
    """Raise :class:`SweepError` unless ``start`` [s] is a finite time after balancing can
    have engaged in ``base`` (the pendulum placed, plus :data:`ENGAGE_MARGIN_S`)."""
    if not math.isfinite(start):
        raise SweepError(f"`{param}` must be a finite time, got {start!r}")
    earliest = base.hand.place_at_s + ENGAGE_MARGIN_S
    if start < earliest:
        raise SweepError(
            f"{what} {verb[0]} at {start:g} s, before balancing has engaged (the "
            f"pendulum is placed at {base.hand.place_at_s:g} s); it must {verb[1]} at "
            f">= {earliest:g} s: lengthen `duration_s` or set `{param}`"
        )


def cell_text(cell: Cell) -> str:
    """A cell for messages: ``axis=value`` for each axis."""
    return ", ".join(f"{a}={v:g}" for a, v in zip(AXES, cell, strict=True))


def run_seed(base_seed: int, cell: Sequence[float], replicate: int) -> int:
    """Seed of one run, from the base seed, the cell's values and the replicate index.

    The cell enters through the SHA-256 of its values' IEEE-754 bytes, so the seed
    depends on what the cell is, not on where it sits in a grid. With the air axes at
    0 only the first four values enter (the seeds of sweeps from before the air).

    Returns
    -------
    int
        A seed in [0, 2**63).
    """
    cell = tuple(map(float, cell))
    if len(cell) == len(AXES) and cell[4:] == _AIR_OFF:
        cell = cell[:4]  # a sweep of the radio alone keeps the seeds it had before the air
    digest = hashlib.sha256(struct.pack(f"<{len(cell)}d", *cell)).digest()
    words = struct.unpack("<4I", digest[:16])
    ss = np.random.SeedSequence([int(base_seed), *words, int(replicate)])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
