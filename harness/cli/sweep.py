"""``flypend sweep``: Monte Carlo robustness sweeps over loss, bursts, latency, outages and
the air (wind, turbulence, pushes)."""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from flypend.harness.cli.options import (
    Number,
    add_radio_option,
    add_set_option,
    dask_address,
    existing_dir,
    existing_file,
    integer_text,
    number_list,
    out_dir,
    radius,
    scenario_name,
    turbulence_list,
)

__all__ = ["parse_list", "register"]


def parse_list(option: str, text: str | None, *, integer: bool = False) -> tuple | None:
    """Parse a comma-separated list of numbers, e.g. ``"0,0.001,0.01"``.

    Raises
    ------
    ValueError
        Naming the option and the bad item.
    """
    if text is None:
        return None
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise ValueError(f"{option}: {text!r} is not a comma-separated list of numbers")
    out = []
    for t in items:
        try:
            v = int(t) if integer else float(t)
        except ValueError:
            raise ValueError(f"{option}: {t!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{option}: {t!r} is not a finite number")
        out.append(v)
    return tuple(out)


def _int(option: str, text: str | None) -> int | None:
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{option}: {text!r} is not an integer") from None


def _float(option: str, text: str | None) -> float | None:
    if text is None:
        return None
    values = parse_list(option, text)
    if len(values) != 1:
        raise ValueError(f"{option} takes one number, got {text!r}")
    return values[0]


def _levels(text: str | None) -> tuple[str, ...] | None:
    """``--turbulence``: its levels (checked by the option's type)."""
    return None if text is None else tuple(t.strip() for t in text.split(","))


#: The sweep library's parameter names (quoted `like_this` in its errors) and the options
#: that set them.
FLAGS = {
    "loss": "--loss",
    "burst": "--burst",
    "latency": "--latency",
    "outage": "--outage",
    "seeds": "--seeds",
    "base_seed": "--seed",
    "duration_s": "--duration",
    "outage_at_s": "--outage-at",
    "outage_link": "--outage-link",
    "wind": "--wind",
    "turbulence": "--turbulence",
    "push": "--push",
    "push_at_s": "--push-at",
    "air_heading_deg": "--air-heading",
    "air_axes": "--wind/--turbulence/--push",
    "workers": "--workers",
    "dask": "--dask",
    "out_dir": "--out",
    "vehicle": "--vehicle",
    "arducopter": "--arducopter",
    "px4": "--px4",
    "speedup": "--speedup",
    "run_timeout_s": "--run-timeout",
    "autopilot_params": "--autopilot-params",
    "signing": "--signing",
}

#: The options of a real-firmware sweep, and the --vehicle each belongs to (None: any).
_FIRMWARE_OPTIONS = {
    "arducopter": ("--arducopter", "ardupilot"),
    "px4": ("--px4", "px4"),
    "speedup": ("--speedup", None),
    "run_timeout": ("--run-timeout", None),
    "autopilot_params": ("--autopilot-params", None),
}


def _firmware(args: argparse.Namespace):  # noqa: ANN202
    """The sweep's Firmware (None for --vehicle sitl); a real-firmware option that
    would do nothing for this --vehicle is refused."""
    for dest, (flag, vehicle) in _FIRMWARE_OPTIONS.items():
        if getattr(args, dest) is None:
            continue
        if args.vehicle == "sitl":
            raise ValueError(f"{flag} is for --vehicle ardupilot or px4 (real firmware)")
        if vehicle is not None and vehicle != args.vehicle:
            raise ValueError(f"{flag} is for --vehicle {vehicle}, not {args.vehicle}")
    if args.vehicle == "sitl":
        return None
    from flypend.harness.sweeps.firmware import find_firmware

    binary = args.arducopter if args.vehicle == "ardupilot" else args.px4
    return find_firmware(
        args.vehicle, binary, speedup=args.speedup, params_dir=args.autopilot_params
    )


def in_flags(message: str) -> str:
    """``message`` with each quoted parameter name (```seeds```) as its option (``--seeds``)."""
    return re.sub(r"`(\w+)`", lambda m: FLAGS.get(m.group(1), m.group(1)), message)


def _sweep(args: argparse.Namespace) -> int:
    from flypend.harness.sweeps.store import SweepError

    try:
        return _sweep_run(args)
    except SweepError as exc:
        raise SweepError(in_flags(str(exc))) from None


def _sweep_run(args: argparse.Namespace) -> int:
    import signal
    import sys

    from flypend.harness.cli.options import scenario_overrides
    from flypend.harness.sweeps.config import DEFAULT_LOSS, build_config, check_can_engage
    from flypend.harness.sweeps.sweep import run_sweep

    extra = scenario_overrides(
        argparse.Namespace(
            duration=None,
            radius=args.radius,
            loss=None,
            latency=None,
            seed=None,
            biases=args.biases,
            set=args.set,
        )
    )
    latency = parse_list("--latency", args.latency)
    if args.radio:  # the sweep owns the latency axis: the preset's latency is its default
        from flypend.harness.sweeps.config import preset_overrides
        from flypend.link.presets import preset

        hw, lat = preset_overrides(args.radio)
        extra = hw + extra
        if latency is None:
            if lat is None:
                p = preset(args.radio)
                up, down = (p.fields_for(d)["latency_s"] for d in ("uplink", "downlink"))
                raise ValueError(
                    f"--radio {args.radio} has a latency of {up:g} s up and {down:g} s down, and "
                    "a sweep's --latency is one value for both directions: give --latency"
                )
            latency = (lat,)
    firmware = _firmware(args)
    config = build_config(
        args.scenario,
        loss=parse_list("--loss", args.loss) or DEFAULT_LOSS,
        burst=parse_list("--burst", args.burst),
        latency=latency,
        outage=parse_list("--outage", args.outage),
        wind=parse_list("--wind", args.wind),
        turbulence=_levels(args.turbulence),
        push=parse_list("--push", args.push),
        push_at_s=_float("--push-at", args.push_at),
        air_heading_deg=0.0 if args.air_heading is None else args.air_heading,
        seeds=_int("--seeds", args.seeds),
        base_seed=_int("--seed", args.seed),
        duration_s=_float("--duration", args.duration),
        outage_at_s=_float("--outage-at", args.outage_at),
        overrides=extra,
        compensate_latency=args.compensate_latency,
        outage_link=args.outage_link,
        firmware=firmware,
        run_timeout_s=args.run_timeout,
        signing=args.signing,
    )
    check_can_engage(config)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.scenario).stem}"
    from flypend.harness.results import check_writable

    check_writable(out, folder=True)  # the default too, before any run
    workers = _int("--workers", args.workers)

    from flypend.harness.sweeps.sweep import default_workers

    n = workers or default_workers(config)
    where = f"Dask {args.dask}" if args.dask else f"{n} worker{'s' if n > 1 else ''}"
    what = ""
    if firmware is not None:
        from flypend.harness.sweeps.launch import isolation

        name = {"ardupilot": "ArduCopter", "px4": "PX4"}[firmware.vehicle]
        what = (
            f", each a whole flight of {name} {firmware.binary} at {firmware.speedup:g}x "
            f"({isolation()} isolation)"
        )
    print(
        f"sweep: {config.grid.n_cells} cells x {config.seeds} seeds = {config.n_runs} runs"
        f" of {config.scenario} ({config.duration_s:g} s){what} on {where} -> {out}",
        flush=True,
    )

    def _terminate(signum, frame):  # SIGTERM: stop as cleanly as on Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        res = run_sweep(
            config,
            out,
            workers=workers,
            dask=args.dask,
            progress=None if not args.quiet else False,
            figures=not args.no_figures,
        )
    except KeyboardInterrupt:
        print(
            f"sweep interrupted; finished runs are in {out / 'runs.csv'}: rerun the same "
            "command to resume",
            file=sys.stderr,
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    axes = config.grid.varying() or ("loss",)
    head = "  ".join(f"{a:>10}" for a in axes)
    fw = firmware is not None
    print(f"{head}  runs  success  [Wilson 95 %]" + ("  not flown" if fw else ""))
    for c in res.cells:
        vals = "  ".join(f"{_cell_value(a, c[a]):>10}" for a in axes)
        extra = f"  {c['not_flown']} {c['not_flown_by']}" if fw and c["not_flown"] else ""
        print(
            f"{vals}  {c['runs']:>4}  {c['success_rate']:>7.3f}  "
            f"[{c['success_lo']:.3f}, {c['success_hi']:.3f}]{extra}"
        )
    print(
        f"{res.ran} runs done now, {res.resumed} resumed, in {res.wall_s:.1f} s;"
        f" results: {out.resolve()}"
    )
    for fig in res.figures:
        print(f"figure: {fig.resolve()}")
    return 0


def _cell_value(axis: str, v: float) -> str:
    from flypend.harness.cli.options import TURBULENCE

    return TURBULENCE[int(v)] if axis == "turbulence" else f"{v:g}"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="Monte Carlo robustness sweep over radio loss, bursts, latency, outages and the air",
        description="Run every cell of the grid loss x burst x latency x outage x wind x "
        "turbulence x push --seeds times "
        "(seeds derived from one base seed), in parallel, resumably. Writes runs.csv (a row per "
        "run as it ends), cells.csv (success rate with Wilson 95 % interval, error statistics), "
        "sweep.json and figures/success.png (+ heatmap.png). Rerun the same command to resume.",
    )
    p.add_argument(
        "--scenario",
        type=scenario_name,
        default="circle",
        help="hover, circle or a .toml (default circle)",
    )
    p.add_argument(
        "--loss",
        type=number_list(),
        metavar="LIST",
        help="radio loss rates, both directions (default 0,0.001,0.01,0.05,0.1,0.2)",
    )
    p.add_argument(
        "--burst",
        type=number_list(),
        metavar="LIST",
        help="mean loss-burst lengths [frames], e.g. 1,3,10",
    )
    p.add_argument(
        "--latency",
        type=number_list(),
        metavar="LIST",
        help="one-way radio latency [s], both directions; closed loop = this + mocap 10 ms "
        "(default: the scenario's 0.02)",
    )
    p.add_argument(
        "--compensate-latency",
        action="store_true",
        help="the controller's assumed command latency follows --latency (default: it keeps "
        "the scenario's 20 ms, so --latency tests unmodelled latency)",
    )
    p.add_argument(
        "--outage",
        type=number_list(),
        metavar="DUR",
        help="outage duration(s) [s], e.g. 1.5 or 0,0.5,1,1.5 (0 = none), of the uplink "
        "unless --outage-link says otherwise",
    )
    p.add_argument(
        "--outage-at",
        type=Number(0.0, 1e6, "s", text=True),
        metavar="S",
        help="outage start [s] (default: half the duration)",
    )
    p.add_argument(
        "--outage-link",
        choices=("uplink", "mocap", "radio", "all"),
        default="uplink",
        help="what --outage cuts: the commands (default), the motion-capture feed, both "
        "radio directions, or everything",
    )
    p.add_argument(
        "--wind",
        type=number_list(),
        metavar="LIST",
        help="steady wind speeds along --air-heading (+x of O by default) [m/s], e.g. 0,2,4 "
        "(swept: the FMU's air on in every run; 0 = still air with drag)",
    )
    p.add_argument(
        "--turbulence",
        type=turbulence_list,
        metavar="LEVELS",
        help="Dryden turbulence levels, e.g. off,light,moderate,severe (MIL-F-8785C low altitude)",
    )
    p.add_argument(
        "--push",
        type=number_list(),
        metavar="LIST",
        help="impulses [N s] of a 20 ms push along --air-heading at the top of the tube, e.g. "
        "0,0.02,0.05",
    )
    p.add_argument(
        "--air-heading",
        type=Number(-180.0, 180.0, "deg"),
        metavar="DEG",
        help="direction of the swept --wind and --push in O [deg, from +x toward +y; default 0, "
        "along +x]; refused without --wind or --push",
    )
    p.add_argument(
        "--push-at",
        type=Number(0.0, 1e6, "s", text=True),
        metavar="S",
        help="when the push comes [s] (default: half the run)",
    )
    p.add_argument(
        "--duration",
        type=Number(0.0, 1e6, "s", lo_open=True, text=True),
        metavar="S",
        help="simulated seconds per run",
    )
    p.add_argument("--radius", type=radius, metavar="R", help="circle radius [m]")
    p.add_argument(
        "--seeds", type=integer_text, default="20", metavar="N", help="runs per cell (default 20)"
    )
    p.add_argument(
        "--seed", type=integer_text, default="0", metavar="BASE", help="base seed (default 0)"
    )
    p.add_argument(
        "--out", type=out_dir, metavar="DIR", help="sweep directory (default runs/sweep-<scenario>)"
    )
    p.add_argument(
        "--workers",
        type=integer_text,
        metavar="N",
        help="worker processes (default: all cores; real firmware: flights at once, twice the "
        "cores; 1 = in-process)",
    )
    p.add_argument(
        "--dask",
        type=dask_address,
        metavar="ADDRESS|local",
        help="run on a Dask cluster (tcp://host:8786) or a local one; needs flypend[dask]",
    )
    p.add_argument("--biases", action="store_true", help="turn on paper-like sensor biases")
    add_set_option(p, "override another scenario key (repeatable)")
    add_radio_option(p)
    p.add_argument(
        "--vehicle",
        choices=("sitl", "ardupilot", "px4"),
        default="sitl",
        help="sitl (default): co-simulate flypend's vehicle; ardupilot, px4: each run is a "
        "whole flight of the real autopilot on the FMU (flypend physics, the SITL binary, "
        "flypend control), in a network namespace of its own; runs it never arms or flies "
        "are recorded with their reason and not counted",
    )
    p.add_argument(
        "--arducopter",
        type=existing_file,
        metavar="PATH",
        help="ArduCopter SITL binary (default $FLYPEND_ARDUCOPTER; copter.parm beside it)",
    )
    p.add_argument(
        "--px4", type=existing_file, metavar="PATH", help="PX4's run-px4.sh (default $FLYPEND_PX4)"
    )
    p.add_argument(
        "--speedup",
        type=Number(0.01, 1000.0, "x real time"),
        metavar="X",
        help="real firmware: ArduCopter --speedup (default 8), PX4's pace (default 1)",
    )
    p.add_argument(
        "--run-timeout",
        type=Number(10.0, 1e5, "s"),
        metavar="S",
        help="real firmware: a run's wall-time limit, start-up included (default: 90 s plus "
        "the flight at a quarter of real time)",
    )
    p.add_argument(
        "--autopilot-params",
        type=existing_dir,
        metavar="DIR",
        help="real firmware: flypend's autopilot parameter files (default docs/autopilots "
        "of this checkout)",
    )
    p.add_argument(
        "--signing",
        action="store_true",
        help="MAVLink 2 signing on every link of every run (13 bytes more a frame): a key "
        "drawn from the run's seed in co-simulation, made for the run with real firmware "
        "(ArduCopter: installed with --setup-signing; not PX4 1.17, which has no signing)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_sweep)
