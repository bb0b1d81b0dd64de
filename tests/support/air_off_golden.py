"""Trajectories with the air off: what ``tests/support/data/fmu_air_off_golden.csv`` holds.

The CSV was written (:func:`write_golden`) by the FMU built from the sources before the
air existed (commit 879e2a3): the rates-mode schedule of :mod:`rates_golden` and a
motors-mode flight (off the ground, unequal motors, the pendulum held then released),
through fmpy's ``simulate_fmu`` in Co-Simulation, every output every 50 ms.
``test_fmu_air.py`` runs them on today's FMU and asks for the same floats.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import simulate_fmu

GOLDEN = Path(__file__).resolve().parent / "data" / "fmu_air_off_golden.csv"

#: The Real outputs the FMU had before the air, in its order.
OUTPUTS = (
    "x y z vx vy vz qw qx qy qz omega_x omega_y omega_z a r s r_dot s_dot rotor_speed_1 "
    "rotor_speed_2 rotor_speed_3 rotor_speed_4 alpha beta gamma tip_x tip_y tip_z accel_x "
    "accel_y accel_z gyro_x gyro_y gyro_z"
).split()


def _steps(names, rows):
    kinds = [(n, type(v)) for n, v in zip(names, rows[0][1:], strict=True)]
    return np.array(rows, dtype=[("time", float), *kinds])


def cases() -> dict[str, dict]:
    """name -> ``simulate_fmu`` keyword arguments (start values, inputs)."""
    rates_in = _steps(
        ("omega_x_cmd", "omega_y_cmd", "omega_z_cmd", "a_cmd", "pendulum_held"),
        [(0.0, 0.2, -0.1, 0.5, 10.2, True), (0.3, -0.3, 0.2, 0.5, 9.5, False),
         (0.7, 0.1, 0.3, -0.5, 25.0, False), (1.1, 0.4, -0.2, 0.0, 0.5, False),
         (1.5, -0.2, 0.1, 0.2, 9.81, False)],
    )  # fmt: skip
    motors_in = _steps(
        ("motor_1", "motor_2", "motor_3", "motor_4", "pendulum_held"),
        [(0.0, 0.0, 0.0, 0.0, 0.0, True), (0.2, 0.65, 0.65, 0.65, 0.65, True),
         (0.8, 0.62, 0.6, 0.59, 0.63, False), (1.2, 0.58, 0.61, 0.6, 0.59, False)],
    )  # fmt: skip
    return {
        "rates": {
            "start_values": {
                "mount_offset": 0.05,
                "drag": 0.1,
                "gyro_bias_x": 0.01,
                "tau_rate": 0.025,
                "r": 0.02,
                "s": -0.01,
                "z": 1.5,
                "terminate_on_drop": False,
            },  # fmt: skip
            "input": rates_in,
        },
        "motors": {
            "start_values": {
                "actuation": "motors",
                "z": 0.0,
                "mount_offset": 0.05,
                "drag": 0.05,
                "r": 0.01,
                "terminate_on_drop": False,
            },  # fmt: skip
            "input": motors_in,
        },
    }


def trajectory(fmu_path: Path, name: str) -> np.ndarray:
    """Case ``name`` on the FMU at ``fmu_path``: time and :data:`OUTPUTS` every 50 ms."""
    res = simulate_fmu(
        fmu_path, fmi_type="CoSimulation", stop_time=2.0, step_size=0.005,
        output_interval=0.05, output=list(OUTPUTS), **cases()[name],
    )  # fmt: skip
    return np.column_stack([res["time"]] + [res[n] for n in OUTPUTS])


def write_golden(fmu_path: Path, path: Path = GOLDEN) -> None:
    """Record every case as hexadecimal floats (exact): ``case,time,outputs...``."""
    lines = [",".join(["case", "time", *OUTPUTS])]
    for name in cases():
        for row in trajectory(fmu_path, name):
            lines.append(",".join([name, *(float(x).hex() for x in row)]))
    path.write_text("\n".join(lines) + "\n")


def read_golden(path: Path = GOLDEN) -> dict[str, np.ndarray]:
    """What :func:`write_golden` wrote, per case."""
    head, *body = path.read_text().splitlines()
    out: dict[str, list] = {}
    for line in body:
        name, *vals = line.split(",")
        out.setdefault(name, []).append([float.fromhex(v) for v in vals])
    return {k: np.array(v) for k, v in out.items()}
