"""The rates-mode reference trajectory: what ``tests/support/data/fmu_rates_golden.csv`` holds.

The CSV was written (:func:`write_golden`) by the FMU built from the sources before the
``motors`` actuation existed. ``test_fmu_motors.py`` runs the same trajectory on today's
FMU and asks for the same floats, bit for bit. Only variables that FMU had are used.
"""

from __future__ import annotations

from pathlib import Path

import fmpy
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

GOLDEN = Path(__file__).resolve().parent / "data" / "fmu_rates_golden.csv"

#: The Real outputs of the FMU before the motors mode, in its order.
OUTPUTS = (
    "x y z vx vy vz qw qx qy qz omega_x omega_y omega_z a r s r_dot s_dot "
    "alpha beta gamma tip_x tip_y tip_z"
).split()

PARAMETERS = {"mount_offset": 0.05, "drag": 0.1, "gyro_bias_x": 0.01, "tau_rate": 0.025}
STARTS = {"r": 0.02, "s": -0.01, "z": 1.5}
STEP = 0.005
#: (time from which it holds [s], omega_x_cmd, omega_y_cmd, omega_z_cmd, a_cmd, held)
SCHEDULE = (
    (0.0, 0.2, -0.1, 0.5, 10.2, True),
    (0.3, -0.3, 0.2, 0.5, 9.5, False),
    (0.7, 0.1, 0.3, -0.5, 25.0, False),
    (1.1, 0.4, -0.2, 0.0, 0.5, False),
    (1.5, -0.2, 0.1, 0.2, 9.81, False),
)
N_STEPS = 400
EVERY = 10


def trajectory(fmu_path: Path, extra: dict | None = None) -> tuple[list[list[float]], list[str]]:
    """Run the schedule in Co-Simulation; return the outputs every ``EVERY`` steps.

    ``extra`` are further start values set by name (a String value with fmi2SetString),
    e.g. ``{"actuation": "rates"}`` on an FMU that has it.
    """
    import tempfile

    tmp = tempfile.mkdtemp(prefix="flypend-golden-")
    try:
        extract(str(fmu_path), tmp)
        md = read_model_description(tmp)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda *a: None)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        s = FMU2Slave(
            guid=md.guid,
            unzipDirectory=tmp,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="golden",
        )
        s.instantiate(callbacks=cb)
        reals = {**PARAMETERS, **STARTS}
        s.setReal([vr[k] for k in reals], list(reals.values()))
        s.setBoolean([vr["terminate_on_drop"]], [False])
        for k, v in (extra or {}).items():
            if isinstance(v, str):
                s.setString([vr[k]], [v])
            else:
                s.setReal([vr[k]], [float(v)])
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        out_vr = [vr[n] for n in OUTPUTS]
        rows = [s.getReal(out_vr)]
        cmd_vr = [vr[n] for n in ("omega_x_cmd", "omega_y_cmd", "omega_z_cmd", "a_cmd")]
        for k in range(N_STEPS):
            t = k * STEP
            row = [r for r in SCHEDULE if r[0] <= t + 1e-12][-1]
            s.setReal(cmd_vr, list(row[1:5]))
            s.setBoolean([vr["pendulum_held"]], [row[5]])
            s.doStep(t, STEP)
            if (k + 1) % EVERY == 0:
                rows.append(s.getReal(out_vr))
        s.terminate()
        s.freeInstance()
        return rows, list(OUTPUTS)
    finally:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)


def write_golden(path: Path, names: list[str], rows: list[list[float]]) -> None:
    """Write the rows as hexadecimal floats (exact), one header line of names."""
    lines = [",".join(names)] + [",".join(float(x).hex() for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def read_golden(path: Path = GOLDEN) -> tuple[list[list[float]], list[str]]:
    """Read what :func:`write_golden` wrote."""
    head, *body = path.read_text().splitlines()
    return [[float.fromhex(x) for x in line.split(",")] for line in body], head.split(",")
