"""Start-up benchmark: wall time from launching ``python`` to the first plant step.

Each timed run is a fresh interpreter (``python -m flypend.harness.startup_child``)
that does what ``flypend run SCENARIO`` does before its first step: the command line
(:func:`~flypend.harness.cli.main.parse_command_line`, as ``flypend`` parses: every
command's parser, the BLAS thread limit, the collector frozen after it), the
scenario, the FMU instance and the run (controller designs included), then prints the
Unix time and its CPU time so far; the parent subtracts the time it launched the
child. The CPU time (user + system, which a busy machine inflates less than wall
time) is the child's up to its first step, the goal's measure; its whole CPU time, to
its exit (the interpreter's teardown, 25-40 ms here), is reported beside it. The
median of ``runs`` is reported: with the designs' disk cache
(:mod:`flypend.harness.core.design_cache`) warm and the modules' bytecode there, as
in an installed flypend (``warm``; the bytecode in a private folder of this
benchmark's, ``PYTHONPYCACHEPREFIX``); warm but every module compiled at import, as in
a source tree with ``PYTHONDONTWRITEBYTECODE=1`` (``no_bytecode``); and with the
design cache empty (``empty_design_cache``: the designs solved again, python-control
imported).
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from flypend.harness.core.processes import bytecode_env

__all__ = ["bench_startup"]


def _once(scenario: str, design_dir: str | None, pycache: str | None) -> dict[str, float]:
    """One child: with its bytecode in ``pycache`` (written there if missing), or with
    none (every module compiled at import) if None."""
    import resource
    import subprocess

    cmd = [sys.executable, "-m", "flypend.harness.startup_child", scenario]
    if design_dir is not None:
        cmd.append(design_dir)
    env = bytecode_env(pycache)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    launched = time.time()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = json.loads(out.strip().splitlines()[-1])
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "to_first_step_s": t["ready"] - launched,
        "process_cpu_s": t["cpu_s"],
        "process_cpu_to_exit_s": cpu,
        "interpreter_s": t["start"] - launched,
        "imports_s": t["imported"] - t["start"],
        "setup_s": t["ready"] - t["imported"],
    }


def _median(samples: list[dict[str, float]]) -> dict[str, float]:
    import statistics

    return {k: statistics.median(s[k] for s in samples) for k in samples[0]}


def bench_startup(scenario: str = "circle", runs: int = 5) -> dict[str, Any]:
    """Median start-up times [s] of ``runs`` fresh processes each: warm (designs and
    bytecode), without bytecode, and with an empty design cache (with bytecode).

    Returns ``{"scenario", "runs", "warm": {...}, "no_bytecode": {...},
    "empty_design_cache": {...}}``, each
    with ``to_first_step_s`` (launch to first step), ``process_cpu_s`` (the child's CPU
    time up to its first step, its own children's included), ``process_cpu_to_exit_s``
    (the same to its exit right after: the interpreter's teardown added, which is not
    start-up), ``interpreter_s``, ``imports_s`` and ``setup_s`` (scenario, FMU
    instance, designs).
    """
    if runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="flypend-bytecode-") as pycache:
        _once(scenario, None, pycache)  # the FMU build, the dialect, designs, bytecode
        with tempfile.TemporaryDirectory(prefix="flypend-designs-") as empty:
            _once(scenario, empty, pycache)  # the bytecode of python-control and scipy
        warm, bare, cold = [], [], []
        for _ in range(runs):  # interleaved, so that load drifts move all three alike
            warm.append(_once(scenario, None, pycache))
            bare.append(_once(scenario, None, None))
            with tempfile.TemporaryDirectory(prefix="flypend-designs-") as empty:
                cold.append(_once(scenario, empty, pycache))
    return {
        "scenario": scenario,
        "runs": runs,
        "warm": _median(warm),
        "no_bytecode": _median(bare),
        "empty_design_cache": _median(cold),
    }
