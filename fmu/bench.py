"""Benchmark the plant FMU: one doStep through fmpy and raw ctypes, one read, the bare C step.

Run ``python -m flypend.fmu.bench`` (options: ``--steps``, ``--step``); :func:`run` returns
the figures as a dict. The plant hovers at rest with the pendulum free and upright, so
every substep evaluates the full model (rate loop, thrust, attitude, translation and the
pendulum equations). Figures are per call, best of ``repeats`` runs.

Keys of the result (microseconds per call unless named otherwise):

- ``fmpy_do_step_us``: ``FMU2Slave.doStep`` (fmpy's checked wrapper)
- ``fmpy_get_real_us``: ``FMU2Slave.getReal`` of every Real output (builds arrays per call)
- ``raw_do_step_us``: raw ``fmi2DoStep`` through ctypes (as ``FmuPlant.step_to`` calls it)
- ``raw_read_us``: raw ``fmi2GetReal`` of every Real output into a preallocated array
  (as ``FmuPlant.read``)
- ``raw_set_command_us``: raw ``fmi2SetReal`` of the four commands (as
  ``FmuPlant.set_command``)
- ``c_do_step_us``: ``model_do_step`` timed in C (a small driver compiled from the FMU's
  own ``sources/``), without any FMI or Python layer
- ``substeps_per_step``: RK4 substeps in one doStep
- ``realtime_factor_raw``: step / (raw step + read + set_command), the plant's share of
  the master's budget at this step
"""

from __future__ import annotations

import argparse
import ctypes
import json
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

from flypend.fmu import spec

__all__ = ["run", "main"]

_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "model.h"

int main(int argc, char **argv)
{
    const long n = argc > 1 ? atol(argv[1]) : 100000;
    const double h = argc > 2 ? atof(argv[2]) : 0.005;
    const int repeats = argc > 3 ? atoi(argv[3]) : 3;
    static ModelData m;
    char msg[256];
    double best = 1e300;
    for (int rep = 0; rep < repeats; rep++) {
        model_defaults(&m);
        m.boolean[VRB_terminate_on_drop] = 0;
        if (model_validate(&m, msg, sizeof msg)) { fprintf(stderr, "%s\n", msg); return 1; }
        model_initialize(&m);
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (long k = 0; k < n; k++) {
            m.time = (double)k * h;
            if (model_do_step(&m, h, msg, sizeof msg)) { fprintf(stderr, "%s\n", msg); return 1; }
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        const double us = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 1e3 / n;
        if (us < best) best = us;
    }
    printf("%.6f %.17g\n", best, m.real[VR_z]);
    return 0;
}
"""


def _best(fn, n: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn(n)
        best = min(best, (time.perf_counter_ns() - t0) / 1e3 / n)
    return best


def _c_step(fmu: Path, n: int, step: float, repeats: int) -> float:
    from flypend.fmu.build import CFLAGS, LDLIBS, find_compiler

    cc = find_compiler()
    with tempfile.TemporaryDirectory(prefix="flypend-bench-") as tmp:
        d = Path(tmp)
        with zipfile.ZipFile(fmu) as z:
            for name in z.namelist():
                if name.startswith("sources/") and not name.endswith("/"):
                    (d / Path(name).name).write_bytes(z.read(name))
        (d / "driver.c").write_text(_DRIVER)
        flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC")]
        exe = d / "driver"
        subprocess.run(
            [
                cc,
                *flags,
                f"-I{d}",
                str(d / "driver.c"),
                str(d / "model.c"),
                "-o",
                str(exe),
                *LDLIBS,
            ],
            check=True,
            capture_output=True,
        )
        out = subprocess.run(
            [str(exe), str(n), repr(step), str(repeats)], check=True, capture_output=True, text=True
        )
        return float(out.stdout.split()[0])


def run(
    steps: int = 20000, step: float = 0.005, repeats: int = 3, fmu_path: Path | None = None
) -> dict[str, float]:
    """Time the plant FMU's calls.

    Parameters
    ----------
    steps : int
        Calls per timing run.
    step : float
        Communication step [s] (the master uses about 1/300 s to 5 ms).
    repeats : int
        Timing runs; the best is reported.
    fmu_path : Path, optional
        The FMU; ``None`` builds it (cached).

    Returns
    -------
    dict
        See the module docstring for the keys.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from flypend.fmu.build import build_fmu

    fmu = Path(fmu_path) if fmu_path is not None else build_fmu()
    res: dict[str, float] = {"step_s": step, "steps": float(steps)}
    hmax = float(spec.default("max_solver_step"))
    res["substeps_per_step"] = float(max(1, -(-round(step * 1e12) // round(hmax * 1e12))))

    with tempfile.TemporaryDirectory(prefix="flypend-bench-") as tmp:
        extract(str(fmu), tmp)
        md = read_model_description(tmp)
        s = FMU2Slave(
            guid=md.guid,
            unzipDirectory=tmp,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="bench",
        )
        s.instantiate()
        s.setBoolean([spec.BY_NAME["terminate_on_drop"].vr], [False])
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        tf = [0.0]

        def steps_fmpy(n: int) -> None:
            t0 = tf[0]
            for k in range(n):
                s.doStep(t0 + k * step, step)
            tf[0] = t0 + n * step

        res["fmpy_do_step_us"] = _best(steps_fmpy, steps, repeats)
        vrs = [v.vr for v in spec.OUTPUTS if v.type == "Real"]
        res["fmpy_get_real_us"] = _best(
            lambda n: [s.getReal(vrs) for _ in range(n)], steps, repeats
        )

        # the same library through raw ctypes calls on preallocated arrays (what the
        # co-simulation master's FmuPlant does)
        c = ctypes.c_void_p(s.component)
        do_step = s.dll.fmi2DoStep
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        do_step.restype = ctypes.c_int
        get_real = s.dll.fmi2GetReal
        set_real = s.dll.fmi2SetReal
        for f in (get_real, set_real):
            f.argtypes = [
                ctypes.c_void_p,
                ctypes.POINTER(ctypes.c_uint),
                ctypes.c_size_t,
                ctypes.POINTER(ctypes.c_double),
            ]
            f.restype = ctypes.c_int
        out_vr = (ctypes.c_uint * len(vrs))(*vrs)
        out = (ctypes.c_double * len(vrs))()
        cmd_names = ("omega_x_cmd", "omega_y_cmd", "omega_z_cmd", "a_cmd")
        cmd_vr = (ctypes.c_uint * 4)(*(spec.BY_NAME[n].vr for n in cmd_names))
        cmd = (ctypes.c_double * 4)(0.0, 0.0, 0.0, float(spec.default("a_cmd")))

        def steps_raw(n: int) -> None:
            t0 = tf[0]
            for k in range(n):
                if do_step(c, t0 + k * step, step, 1) != 0:
                    raise RuntimeError("fmi2DoStep failed")
            tf[0] = t0 + n * step

        def reads_raw(n: int) -> None:
            nv = len(vrs)
            for _ in range(n):
                get_real(c, out_vr, nv, out)

        def commands_raw(n: int) -> None:
            for _ in range(n):
                cmd[3] = 9.81
                set_real(c, cmd_vr, 4, cmd)

        res["raw_do_step_us"] = _best(steps_raw, steps, repeats)
        res["raw_read_us"] = _best(reads_raw, steps, repeats)
        res["raw_set_command_us"] = _best(commands_raw, steps, repeats)
        s.terminate()
        s.freeInstance()

    res["c_do_step_us"] = _c_step(fmu, max(steps * 5, 100000), step, repeats)
    per = res["raw_do_step_us"] + res["raw_read_us"] + res["raw_set_command_us"]
    res["realtime_factor_raw"] = step * 1e6 / per
    return res


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark figures, as a table or ``--json``."""
    ap = argparse.ArgumentParser(prog="python -m flypend.fmu.bench", description=__doc__)
    ap.add_argument("--steps", type=int, default=20000, help="calls per timing run")
    ap.add_argument("--step", type=float, default=0.005, help="communication step [s]")
    ap.add_argument("--repeats", type=int, default=3, help="timing runs (best is kept)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeats < 1 or not args.step > 0:
        ap.error("--steps and --repeats must be >= 1, --step > 0")
    res = run(steps=args.steps, step=args.step, repeats=args.repeats)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:22s} {v:12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
