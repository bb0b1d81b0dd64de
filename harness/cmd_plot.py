"""``flypend plot``: redraw a run's figures, or animate it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register"]


def _plot(args: argparse.Namespace) -> int:
    from flypend.harness.figures import animate, draw_figures
    from flypend.harness.results import read_timeseries

    run = Path(args.run_dir)
    summary_path = run / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"{run} is not a complete run directory (no summary.json)")
    summary = json.loads(summary_path.read_text())
    ts = read_timeseries(run / "timeseries.csv")
    for path in draw_figures(ts, summary["kind"], run):
        print(f"figure: {path.resolve()}")
    if args.animate:
        path = animate(ts, run / "figures" / "animation.gif", fps=args.fps)
        print(f"animation: {path.resolve()}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="redraw the figures of a run directory")
    p.add_argument("run_dir", metavar="DIR", help="a directory written by flypend run")
    p.add_argument("--animate", action="store_true", help="also write a 3-D animation GIF")
    p.add_argument("--fps", type=int, default=20, help="animation frames per second")
    p.set_defaults(func=_plot)
