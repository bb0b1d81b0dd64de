"""``flypend run``: one closed-loop co-simulation of a scenario, with its results."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "scenario_overrides"]


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return value


def _nonneg(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds a scenario."""
    p.add_argument("--duration", type=_positive, metavar="S", help="simulated seconds")
    p.add_argument("--radius", type=_positive, metavar="R", help="circle radius [m]")
    p.add_argument("--loss", type=_probability, metavar="P", help="radio loss, both directions")
    p.add_argument("--latency", type=_nonneg, metavar="S", help="radio latency [s], both ways")
    p.add_argument("--seed", type=int, metavar="N", help="base seed of all noise and loss")
    p.add_argument("--biases", action="store_true", help="turn on paper-like sensor biases")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any scenario key, e.g. --set uplink.jitter_s=0.005 (repeatable)",
    )


def scenario_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """Turn the shared options into dotted scenario overrides, ``--set`` last."""
    from flypend.harness.scenario import parse_override

    out: list[tuple[str, object]] = []
    if args.duration is not None:
        out.append(("duration_s", args.duration))
    if args.radius is not None:
        out.append(("controller.radius", args.radius))
    if args.loss is not None:
        out += [("uplink.loss_rate", args.loss), ("downlink.loss_rate", args.loss)]
    if args.latency is not None:
        out += [("uplink.latency_s", args.latency), ("downlink.latency_s", args.latency)]
    if args.seed is not None:
        out.append(("seed", args.seed))
    if args.biases:
        out.append(("biases.enabled", True))
    out += [parse_override(text) for text in args.set]
    return out


def _run(args: argparse.Namespace) -> int:
    from flypend.harness.recorder import close_recorder, open_recorder
    from flypend.harness.scenario import load_scenario

    scenario = load_scenario(args.scenario, scenario_overrides(args))
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    progress = sys.stderr.isatty() and not args.quiet
    recorder = open_recorder(args.rerun, scenario)
    try:
        _fly(args, scenario, out, progress, recorder)
    finally:
        close_recorder(recorder)
    return 0


def _fly(args, scenario, out, progress, recorder) -> None:  # noqa: ANN001
    """Run, then the verdict lines (before the recorder's last line)."""
    from flypend.harness.master import Runner

    result = Runner().run(
        scenario, out_dir=out, progress=progress, figures=not args.no_figures, recorder=recorder
    )
    s = result.summary
    if s["balanced"]:
        verdict = "balanced"
    elif s["dropped_at_s"] is not None:
        verdict = f"NOT balanced (dropped at {s['dropped_at_s']:.2f} s)"
    else:
        verdict = "NOT balanced (balancing never engaged)"
    errors = ""
    if s["engaged_at_s"] is not None:
        errors = (
            f"; steady position error {s['steady_position_error_m']:.4f} m,"
            f" rms pendulum error {s['rms_pendulum_error_m']:.4f} m"
        )
    print(f"{scenario.name}: {verdict}{errors}, {s['real_time_factor']:.0f}x real time")
    print(f"results: {out.resolve()}")
    for fig in result.figures:
        print(f"figure: {fig.resolve()}")
    if scenario.duration_s <= scenario.earliest_engage_s:
        print(
            f"flypend run: warning: the run ends at {scenario.duration_s:g} s, before balancing "
            f"can engage (the pendulum is placed at {scenario.hand.place_at_s:g} s, balancing "
            f"engages {scenario.controller.modes.engage_hold_time:g} s later at the earliest): "
            f"it cannot balance; give --duration beyond {scenario.earliest_engage_s:g} s",
            file=sys.stderr,
            flush=True,
        )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="co-simulate one scenario (FMU + MAVLink link + controller)",
        description="Co-simulate one scenario and write timeseries.csv, summary.json and the "
        "paper's figures into the run directory.",
    )
    p.add_argument("scenario", help="hover, circle, or a path to a scenario .toml")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>)")
    add_scenario_options(p)
    p.add_argument("--no-figures", action="store_true", help="skip drawing figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from flypend.harness.recorder import add_rerun_option

    add_rerun_option(p)
    p.set_defaults(func=_run)
