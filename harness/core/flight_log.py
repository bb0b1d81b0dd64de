"""One flight log: the time-series columns, the summary keys every run path shares and
the run directory, for ``flypend run``, ``flypend physics`` and ``flypend control``.

- :data:`TIMESERIES_COLUMNS`: the ONE column list of ``timeseries.csv``
  (:data:`VEHICLE_COLUMNS` is the part a vehicle side alone can fill, in the same order;
  :data:`CONTROL_LOG_COLUMNS` the ``flypend control --log`` CSV, the ground's view);
- the time series itself is :class:`flypend.harness.results.TimeSeries`, preallocated
  and doubling its rows when full;
- :func:`flight_summary`: the summary keys of ``flypend run`` and ``flypend physics``;
- :func:`write_run_dir`: ``timeseries.csv``, the figures, then ``summary.json`` (last:
  it marks a complete run), each file atomic (:mod:`flypend.harness.results`);
- :func:`pendulum_height`: the pendulum's height over its base, zeta.

Units are SI throughout; positions in frame O (z up).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from flypend.controllers.controller import DIAGNOSTIC_KEYS
from flypend.controllers.layout import STATE_NAMES
from flypend.fmu import spec
from flypend.harness import results
from flypend.harness.scenario import Scenario

__all__ = [
    "CONTROL_LOG_COLUMNS",
    "ERROR_COLUMNS",
    "EST_COLUMNS",
    "PLANT_COLUMNS",
    "TIMESERIES_COLUMNS",
    "VEHICLE_COLUMNS",
    "flight_summary",
    "pendulum_height",
    "write_run_dir",
]

#: The FMU's Real outputs, in the FMU's order (:mod:`flypend.fmu.spec`).
PLANT_COLUMNS: tuple[str, ...] = tuple(v.name for v in spec.OUTPUTS if v.type == "Real")
#: True errors (plant outputs minus the controller's nominal): x..s in O [m], u..q in
#: the rotating frame C [m] (u, v, w position; p, q pendulum).
ERROR_COLUMNS: tuple[str, ...] = (
    "x_err", "y_err", "z_err", "r_err", "s_err",
    "u_err", "v_err", "w_err", "p_err", "q_err",
)  # fmt: skip
#: The controller's state estimate (:data:`flypend.controllers.layout.STATE_NAMES`).
EST_COLUMNS: tuple[str, ...] = tuple(f"est_{n}" for n in STATE_NAMES)
#: Columns of ``timeseries.csv``, in order. Units: SI, frame O; ``*_err`` are the
#: true errors (plant outputs minus the controller's nominal), in O for x..s and in
#: the rotating frame C for u..q (the controller's estimated ones are ``*_est_err``,
#: in the ``flypend control --log`` CSV); ``est_*`` the controller's estimates; ``cmd_*``
#: the command the ground sent at that tick; ``in_*`` what the vehicle applied.
TIMESERIES_COLUMNS: tuple[str, ...] = (
    ("t",)
    + PLANT_COLUMNS
    + ("pendulum_dropped", "zeta", "on_vehicle", "held")
    + ("mode", "balancing", "circling", "vehicle_mode", "failsafe", "eta")
    + ("nom_x", "nom_y", "nom_z", "nom_r", "nom_s")
    + ERROR_COLUMNS
    + EST_COLUMNS
    + ("cmd_omega_x", "cmd_omega_y", "cmd_omega_z", "cmd_a")
    + ("in_omega_x", "in_omega_y", "in_omega_z", "in_a")
)
_VEHICLE = {"t", *PLANT_COLUMNS, "pendulum_dropped", "zeta", "on_vehicle", "held"}
_VEHICLE |= {"balancing", *ERROR_COLUMNS[:5], "in_omega_x", "in_omega_y", "in_omega_z", "in_a"}
#: The columns a vehicle side fills without a controller (``flypend physics``), in the
#: order of :data:`TIMESERIES_COLUMNS`: there ``balancing`` is 1 from the hand's release
#: to a drop, the ``*_err`` are against the scenario's set point and ``in_*`` hold the
#: four motor commands.
VEHICLE_COLUMNS: tuple[str, ...] = tuple(c for c in TIMESERIES_COLUMNS if c in _VEHICLE)
#: Columns of ``flypend control --log``, one row per tick: ground time [s], whether the
#: vehicle reports armed and offboard, then the controller's diagnostics (mode,
#: estimates ``est_*``, estimated errors ``*_est_err`` (estimate minus nominal; the
#: client never sees the truth), nominal, command; SI units, frame O, body FLU).
CONTROL_LOG_COLUMNS: tuple[str, ...] = (
    "t", "vehicle_armed", "vehicle_offboard", *DIAGNOSTIC_KEYS,
)  # fmt: skip


def pendulum_height(L: float, r: float, s: float) -> float:
    """The pendulum's centre of mass over its base, ``zeta = sqrt(L^2 - r^2 - s^2)``
    [m] (Hehn & D'Andrea 2011, Sec. II), 0 where ``(r, s)`` is at or past ``L`` (a
    dropped pendulum); NaN in, NaN out. ``L`` the pendulum's length to its centre of
    mass [m], ``r, s`` its centre of mass relative to the base along O's x and y [m]."""
    return math.sqrt(max(L * L - r * r - s * s, 0.0))


def flight_summary(
    sc: Scenario,
    ts: results.TimeSeries,
    *,
    wall_s: float,
    plant_steps: int,
    released_at_s: float | None,
    link: Mapping[str, Any],
    events: Iterable[tuple[float, str]],
    setup_s: float | None = None,
    signing: bool = False,
    vehicle: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The summary keys of a flight's ``summary.json``, in file order.

    Parameters
    ----------
    sc : Scenario
        The flight's scenario (``scenario``, ``kind``, ``seed``).
    ts : TimeSeries
        Its time series (``sim_time_s`` is the last row's ``t`` [s]; the figures of
        :func:`flypend.harness.results.summary_metrics`).
    wall_s : float
        Wall time of the flight [s] (NaN: none of its own); ``real_time_factor`` is
        ``sim_time_s / wall_s`` (inf without a wall time).
    plant_steps : int
        FMU communication steps.
    released_at_s : float or None
        When the hand let go [s], None if it did not.
    link : mapping
        Per channel (``uplink``, ``downlink``, ``mocap``), its statistics.
    events : iterable of (float, str)
        The flight's events, in time order.
    setup_s : float or None
        Time before the loop [s], ``setup_time_s``; None: no such key.
    signing : bool
        Adds ``"signing": true`` (MAVLink 2 signing on every link end).
    vehicle : mapping or None
        Keys after ``released_at_s`` (``failsafe``, ``max_angle_after_release_deg``).
    """
    sim = float(ts["t"][-1]) if ts.n else 0.0
    out: dict[str, Any] = {
        "scenario": sc.name,
        "kind": sc.controller.scenario,
        "seed": sc.seed,
        "sim_time_s": sim,
        "wall_time_s": wall_s,
    }
    if setup_s is not None:
        out["setup_time_s"] = setup_s
    out["real_time_factor"] = sim / wall_s if wall_s > 0 else math.inf
    out["plant_steps"] = plant_steps
    if signing:
        out["signing"] = True
    if ts.n:
        out.update(results.summary_metrics(ts))
    out["released_at_s"] = released_at_s
    if vehicle:
        out.update(vehicle)
    out["link"] = dict(link)
    out["events"] = [{"t": t, "event": m} for t, m in events]
    return out


#: Draws a run's figures: ``figures(ts, kind, out_dir)``, the paths drawn (or None).
Figures = Callable[[results.TimeSeries, str, Path], Any]


def write_run_dir(
    out_dir: Path,
    ts: results.TimeSeries,
    summary: Mapping[str, Any],
    figures: Figures | None = None,
) -> list[Path]:
    """Write one run directory: ``timeseries.csv``, ``figures(ts, summary["kind"],
    out_dir)``, then ``summary.json``.

    ``summary.json`` marks a complete run: an earlier run's is removed first, so that
    it cannot vouch for this one if the writing stops half way, and so are an earlier
    run's figures (``figures/fig*.png``, ``figures/animation.gif``), which would pass for
    this run's. Each file is written atomically (:mod:`flypend.harness.results`). The
    summary is written as it is after the figures (a drawer may add to it).

    Returns
    -------
    list of Path
        What ``figures`` returned (the figures drawn), empty without.
    """
    out_dir = Path(out_dir)
    (out_dir / "summary.json").unlink(missing_ok=True)
    old = out_dir / "figures"
    if old.is_dir():
        for path in (*old.glob("fig[0-9]*.png"), old / "animation.gif"):
            path.unlink(missing_ok=True)
    ts.write(out_dir / "timeseries.csv")
    drawn = figures(ts, summary["kind"], out_dir) if figures is not None else None
    results.write_json(out_dir / "summary.json", summary)
    return list(drawn) if drawn else []
