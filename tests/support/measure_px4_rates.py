"""PX4's rate loop on the FMU (airframe px4_iris): body-rate command to body rate.

Not a test (pytest does not collect it): a measurement, run with
``FLYPEND_PX4=... python tests/support/measure_px4_rates.py [default|shipped]`` (needs pyulog,
``pip install pyulog``, not a dependency of flypend). One circle flight of
tests/e2e/test_physics_e2e.py at real time, with PX4's default rate gains (``default``) or
with docs/autopilots/px4-iris.params (``shipped``, the default), PX4 logging from boot
with the high-rate and system-identification profiles. From PX4's log, per axis (FRD),
in the hover (20-38 s of PX4 time) and the circle (41-46 s): the first-order lag
``tau`` and dead time ``delay`` that best turn ``vehicle_rates_setpoint`` (the
controller's command as PX4 received it, held) into ``vehicle_angular_velocity``
(the filtered gyro), least squares on a grid; and the fit's residual beside that of
the controller's own model (a 20 ms lag, no dead time). Then the flight's verdict.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import numpy as np  # noqa: E402
from autopilots import (  # noqa: E402
    FLIGHT_S,
    PX4_IRIS_PARAMS,
    flight_results,
    flight_script,
    flypend_argv,
    px4_on_fmu,
    px4_param_env,
    run_in_netns,
)
from measure_autopilots import CONDITIONS, _verdict  # noqa: E402

WINDOWS = {"hover": (20.0, 38.0), "circle": (41.0, 46.0)}  # PX4 time [s]
TAUS = np.arange(0.0, 0.15, 0.005)  # [s]
DELAYS = np.arange(0.0, 0.06, 0.004)  # [s], about one 250 Hz sensor step apart


def _lag(x: np.ndarray, dt: float, tau: float, delay: float) -> np.ndarray:
    """``x`` (sampled every ``dt``) delayed by ``delay`` and through a first-order lag."""
    d = int(round(delay / dt))
    xd = np.r_[np.repeat(x[:1], d), x[: len(x) - d]] if d else x
    a = dt / (tau + dt)
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, len(x)):
        y[k] = y[k - 1] + a * (xd[k] - y[k - 1])
    return y


def fit(ulg: Path) -> list[str]:
    from pyulog import ULog

    log = ULog(str(ulg))
    sp = log.get_dataset("vehicle_rates_setpoint").data
    av = log.get_dataset("vehicle_angular_velocity").data
    ts, ta = sp["timestamp"] * 1e-6, av["timestamp_sample"] * 1e-6
    held = np.clip(np.searchsorted(ts, ta, side="right") - 1, 0, None)
    dt = float(np.median(np.diff(ta)))
    lines = []
    for name, (t0, t1) in WINDOWS.items():
        m = (ta >= t0) & (ta <= t1) & (ta >= ts[0])
        for ax, key in enumerate(("roll", "pitch", "yaw")):
            x, y = sp[key][held][m], av[f"xyz[{ax}]"][m]
            best = min(
                (float(np.sqrt(np.mean((_lag(x, dt, tau, d) - y) ** 2))), tau, d)
                for tau in TAUS
                for d in DELAYS
            )
            model = float(np.sqrt(np.mean((_lag(x, dt, 0.02, 0.0) - y) ** 2)))
            lines.append(
                f"{name} {key}: command rms {np.sqrt(np.mean(x**2)):.3f} rad/s; "
                f"tau {best[1] * 1e3:.0f} ms + delay {best[2] * 1e3:.0f} ms "
                f"(residual {best[0]:.3f}; the 20 ms model's {model:.3f})"
            )
    return lines


def main() -> None:
    which = sys.argv[1] if len(sys.argv) > 1 else "shipped"
    if which not in ("default", "shipped"):
        raise SystemExit(f"measure_px4_rates.py: default or shipped, got {which!r}")
    cond = CONDITIONS["circle"]
    with tempfile.TemporaryDirectory() as d:
        where = Path(d)
        px = px4_on_fmu(where)
        n, wd = px.instance, px.wd
        physics = flypend_argv(
            "physics", "px4", *cond, "--port", str(4560 + n), "--mocap-port", "14660",
            "--out", "run", "--no-figures", "--max-speed", "1",
        )  # fmt: skip
        gains = px4_param_env(PX4_IRIS_PARAMS) if which == "shipped" else ""
        ap = px.start(f"{gains} PX4_PARAM_SDLOG_MODE=2 PX4_PARAM_SDLOG_PROFILE=25")
        full = f"sleep 2\n{px.keep_battery_full()} > p.log\n"
        control = flypend_argv(
            "control", "--autopilot", "px4", "--connect", f"udpin:127.0.0.1:{14540 + n}",
            "--vehicle-system", str(n + 1), "--mocap", "udpout:127.0.0.1:14660",
            "--tick-clock", "stamps", *cond, "--duration", str(FLIGHT_S), "--wait", "90",
        )  # fmt: skip
        # SIGINT first, so that PX4 closes its log
        s = flight_script(physics, ap, control, full).replace(
            "kill -KILL $AP", "kill -INT $AP; sleep 2; kill -KILL $AP"
        )
        r = run_in_netns(s, where, timeout=300)
        _, c, p, ts = flight_results(where, r)
        logs = sorted(wd.glob("log/*/*.ulg"))
        if not logs:
            raise SystemExit("measure_px4_rates.py: PX4 wrote no log")
        for line in fit(logs[-1]):
            print(line, flush=True)
        print(f"{which} gains: {_verdict(c, p, ts, True)}")


if __name__ == "__main__":
    main()
