"""What a Rerun recording costs the closed loop: interleaved runs with and without.

Each round runs the same scenario on one FMU instance three times: without a recorder;
with the recorder's hooks and batching only (a sink that takes every batch and
discards it: what the flight's own process pays); and recording to an .rrd file
through the viewer process (started and ready before the run, so its start-up is not
counted; the time it then takes to write out is reported apart, as ``close_s``). On a
machine with a core to spare the viewer process costs the flight nothing more than
the hooks; on a loaded one it competes for the cores. The figures are ratios of
medians.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from flypend.harness.master import Runner
from flypend.harness.recorder import FlightRecorder, RerunMode, ViewOptions, scene_info
from flypend.harness.scenario import load_scenario

__all__ = ["bench_recording"]


def bench_recording(
    scenario: str = "circle", *, duration_s: float = 20.0, runs: int = 5
) -> dict[str, Any]:
    """Median wall time of the closed loop with and without ``--rerun save:``.

    Returns
    -------
    dict
        ``wall_off_s``, ``wall_hooks_s``, ``wall_on_s`` (per run), ``slowdown``
        (median on / median off - 1), ``slowdown_hooks`` (the same for the hooks
        only), ``rows`` and ``dropped_rows`` per recorded run, ``close_s`` (writing out
        after the run), the view options' rates.
    """
    from flypend.harness.rerun_view import start

    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    sc = load_scenario(scenario, [("duration_s", duration_s)])
    opt = ViewOptions()
    runner = Runner()
    runner.run(sc, figures=False)  # warm-up
    off, on, hooks, close, rows, dropped = [], [], [], [], [], []
    with tempfile.TemporaryDirectory(prefix="flypend-bench-") as d:
        for i in range(runs):
            t0 = time.perf_counter()
            runner.run(sc, figures=False)
            off.append(time.perf_counter() - t0)
            rec = FlightRecorder(lambda batch: True, opt)
            t0 = time.perf_counter()
            runner.run(sc, figures=False, recorder=rec)
            hooks.append(time.perf_counter() - t0)
            proc = start(
                RerunMode("save", str(Path(d) / f"run{i}.rrd")),
                name=sc.name,
                options=opt,
                info=scene_info(sc),
                say=lambda _text: None,
            )
            proc.wait_ready()
            rec = FlightRecorder(proc.put, opt, on_close=proc.close)
            t0 = time.perf_counter()
            runner.run(sc, figures=False, recorder=rec)
            t1 = time.perf_counter()
            counts = rec.close()
            close.append(time.perf_counter() - t1)
            on.append(t1 - t0)
            rows.append(counts["rows"])
            dropped.append(counts["dropped_rows"])
    runner.close()
    return {
        "scenario": sc.name,
        "duration_s": duration_s,
        "runs": runs,
        "wall_off_s": off,
        "wall_on_s": on,
        "real_time_factor_off": duration_s / statistics.median(off),
        "real_time_factor_on": duration_s / statistics.median(on),
        "wall_hooks_s": hooks,
        "slowdown": statistics.median(on) / statistics.median(off) - 1.0,
        "slowdown_hooks": statistics.median(hooks) / statistics.median(off) - 1.0,
        "close_s": close,
        "rows": rows,
        "dropped_rows": dropped,
        "scene_rate_hz": opt.scene_rate_hz,
        "plot_rate_hz": opt.plot_rate_hz,
    }
