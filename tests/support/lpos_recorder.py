"""Not a test: records what an autopilot says on a MAVLink link of its own, for
tests/e2e/test_lab_e2e.py: LOCAL_POSITION_NED (asked for at 50 Hz), HEARTBEAT (mode,
armed), STATUSTEXT, the estimator's flags (ESTIMATOR_STATUS, asked for at 2 Hz: PX4
sends it only when asked; EKF_STATUS_REPORT) and SERVO_OUTPUT_RAW (motor 1, if the
autopilot streams it), one JSON object a line in OUT, stamped with the
local monotonic clock. It speaks as system 254 (not the ground station's 255: the
autopilot's GCS failsafe must still see the ground go silent).

    python tests/support/lpos_recorder.py URL OUT SECONDS [SYSTEM]
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, MAV_CMD_SET_MESSAGE_INTERVAL = 32, 36, 511
ESTIMATOR_STATUS = 230


def main(url: str, out_path: str, seconds: float, system: int = 1) -> int:
    m = mavutil.mavlink_connection(url, source_system=254, source_component=191)
    end = time.monotonic() + seconds
    last, px4 = 0.0, False
    with open(out_path, "w") as out:
        while time.monotonic() < end:
            now = time.monotonic()
            if now - last > 1.0:
                last = now
                m.mav.heartbeat_send(18, 8, 0, 0, 4)
                streams = [(LOCAL_POSITION_NED, 20_000)]
                if px4:  # ArduPilot has none ("No ap_message for mavlink id (230)")
                    streams.append((ESTIMATOR_STATUS, 500_000))
                for msgid, us in streams:
                    m.mav.command_long_send(
                        system, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, us, 0, 0, 0, 0, 0
                    )
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != system or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            row = {"t": time.monotonic(), "kind": kind}
            if kind == "LOCAL_POSITION_NED":
                row |= {"t_ms": msg.time_boot_ms, "ned": [msg.x, msg.y, msg.z]}
            elif kind == "HEARTBEAT":
                row |= {"mode": msg.custom_mode, "armed": bool(msg.base_mode & 128)}
                px4 = msg.autopilot == 12  # MAV_AUTOPILOT_PX4
            elif kind == "STATUSTEXT":
                row["text"] = msg.text
            elif kind == "ESTIMATOR_STATUS":
                row |= {"t_ms": msg.time_usec // 1000, "flags": msg.flags}
            elif kind == "EKF_STATUS_REPORT":
                row["flags"] = msg.flags
            elif kind == "SERVO_OUTPUT_RAW":
                row |= {"servo_us": msg.time_usec, "pwm": msg.servo1_raw}
            else:
                continue
            out.write(json.dumps(row) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], a[1], float(a[2]), int(a[3]) if len(a) > 3 else 1))
