"""Not a test: the ground station of tests/e2e/test_mocap_e2e.py on ArduCopter SITL's serial 0
(tcp:127.0.0.1:5760). It waits until the EKF uses external navigation, then asks for
GUIDED, arms, takes off to 1 m, and records LOCAL_POSITION_NED and SERVO_OUTPUT_RAW
(``lpos.jsonl``) and the STATUSTEXTs (stdout) until RECORD_S seconds after the take-off
was accepted; ``RESULT done`` (exit 0) or ``RESULT timeout in STATE`` (exit 1).

    python tests/support/ap_mocap_pilot.py RECORD_S
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

GUIDED, MAV_CMD_TAKEOFF, MAV_CMD_ARM, MAV_CMD_SET_MODE, MAV_CMD_INTERVAL = 4, 22, 400, 176, 511
LOCAL_POSITION_NED, SERVO_OUTPUT_RAW = 32, 36
TIMEOUT_S = 120.0


def main(record_s: float) -> int:
    m = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255)
    m.wait_heartbeat(timeout=60)
    t0 = time.time()
    state, t_state, last = "wait_extnav", t0, 0.0
    with open("lpos.jsonl", "w") as out:
        while True:
            now = time.time()
            if now - last > 1.0:
                last = now
                m.mav.heartbeat_send(6, 8, 0, 0, 4)
                for msgid, us in ((LOCAL_POSITION_NED, 50_000), (SERVO_OUTPUT_RAW, 5_000)):
                    m.mav.command_long_send(1, 1, MAV_CMD_INTERVAL, 0, msgid, us, 0, 0, 0, 0, 0)
                if state == "guided":
                    m.mav.command_long_send(1, 1, MAV_CMD_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
                elif state == "arm":
                    m.mav.command_long_send(1, 1, MAV_CMD_ARM, 0, 1, 0, 0, 0, 0, 0, 0)
                elif state == "takeoff":
                    m.mav.command_long_send(1, 1, MAV_CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.0)
            if state == "record" and now - t_state > record_s:
                print("RESULT done", flush=True)
                return 0
            if now - t0 > TIMEOUT_S:
                print("RESULT timeout in", state, flush=True)
                return 1
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                print("TEXT", round(now - t0, 1), msg.text, flush=True)
                if state == "wait_extnav" and "is using external nav data" in msg.text:
                    state = "guided"
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                if state == "guided" and msg.custom_mode == GUIDED:
                    state = "arm"
                elif state == "arm" and msg.base_mode & 128:
                    state = "takeoff"
            elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_TAKEOFF:
                if state == "takeoff" and msg.result == 0:
                    state, t_state = "record", now
                    print("TAKEOFF", flush=True)
            elif kind == "SERVO_OUTPUT_RAW":
                out.write(json.dumps({"servo_us": msg.time_usec, "pwm": msg.servo1_raw}) + "\n")
            elif kind == "LOCAL_POSITION_NED":
                row = {"t_ms": msg.time_boot_ms, "ned": [msg.x, msg.y, msg.z], "state": state}
                out.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    sys.exit(main(float(sys.argv[1])))
