"""The child of the start-up benchmark (:mod:`flypend.harness.cosim.startup`): what
``flypend run SCENARIO`` does before its first step, then the Unix times (launch of
this module's code, imports done, ready) and the CPU time used up to ready (user and
system, this process's threads and its waited-for children: ``ldconfig``, the
compiler's ``--version``) as one JSON line.

``python -m flypend.harness.startup_child SCENARIO [DESIGN_DIR]``: DESIGN_DIR is
the designs' disk cache to use (default: the user's).
"""

from __future__ import annotations

import json
import resource
import sys
import time

__all__ = ["main"]


def main(scenario: str, design_dir: str | None) -> None:
    # imports only what flypend run does (this module's own are the stdlib's lightest)
    t_start = time.time()
    from flypend.harness.cli.main import parse_command_line

    args = parse_command_line(["run", scenario, "--no-figures", "--quiet"])
    from flypend.harness.cli.options import scenario_overrides
    from flypend.harness.core import design_cache
    from flypend.harness.cosim.master import Runner, Simulation
    from flypend.harness.scenario import load_scenario

    t_imported = time.time()
    if design_dir is not None:
        design_cache.default_dir = lambda: design_cache.Path(design_dir)
    sc = load_scenario(args.scenario, scenario_overrides(args))
    Simulation(Runner().plant, sc)
    ready = time.time()
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    print(json.dumps({"start": t_start, "imported": t_imported, "ready": ready, "cpu_s": cpu_s}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)
