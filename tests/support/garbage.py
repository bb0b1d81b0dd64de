"""Cyclic garbage of one run, counted in a fresh process: another test's threads (a Dask
cluster, a client's reader) cannot add theirs while the collector is off."""

from __future__ import annotations

import json

from processes import run_script

_SCRIPT = r"""
import gc, json, sys
from flypend.harness.cosim.master import Runner
from flypend.harness.scenario import load_scenario
name, overrides = sys.argv[1], [tuple(kv) for kv in json.loads(sys.argv[2])]
sc = load_scenario(name, overrides)
runner = Runner()
runner.run(sc, figures=False)
gc.collect()
gc.disable()
gc.set_debug(gc.DEBUG_SAVEALL)
runner.run(sc, figures=False)
n = gc.collect()
kinds = sorted({type(o).__qualname__ for o in gc.garbage})[:20]
print(json.dumps({"garbage": n, "kinds": kinds}))
"""


def cyclic_garbage_of_a_run(scenario: str, overrides: list[tuple[str, object]]) -> dict:
    """``{"garbage": objects the collector found after a second run, "kinds": their
    types}`` for ``scenario`` with ``overrides``, the first run warming the caches."""
    return run_script(_SCRIPT, scenario, json.dumps(overrides), timeout=120)
