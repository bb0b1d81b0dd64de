"""A stranger on the autopilot's links, for the end-to-end tests.

Run as a script inside the autopilot's network namespace, beside ``flypend control``;
it watches the client's output file and, when the flight reaches a stage, sends real
MAVLink frames (pymavlink) from a socket of its own, then writes what it sent as JSON:

- ``arducopter HOST:PORT OUT REPORT``: one HEARTBEAT and one STATUSTEXT of system 1
  component 2 into ArduCopter's open TCP serial port (5762), 5 s into the offboard
  flight; ArduCopter routes them to the client's link.
- ``px4 PORT SYSTEM OUT REPORT``: PX4 over ``udpin:`` without a key, to
  the client's port PORT with PX4's system id: spoofed COMMAND_ACKs (DENIED) during the
  handshake, then in flight one spoofed HEARTBEAT (AUTO.LOITER, disarmed), a flood of
  2000 heartbeats with the vehicle's ids, 5000 STATUSTEXT frames, and 3 s of poses
  2 m higher than PX4's, stamped 60 ms ahead of its clock (read from PX4's ground
  station stream on UDP 14550).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

PX4_LOITER = 0x03040000
PX4_OFFBOARD = 6 << 16


def _wait_for(path: str, text: str, timeout_s: float = 400.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            with open(path) as f:
                if text in f.read():
                    return True
        except FileNotFoundError:
            pass
        time.sleep(0.1)
    return False


def _pack(mav: apm.MAVLink, msg) -> bytes:
    return bytes(msg.pack(mav))


def arducopter(address: str, out: str) -> dict:
    """System 1 component 2 into ArduCopter's TCP serial port."""
    if not _wait_for(out, "in offboard"):
        return {"sent": 0, "why": "the flight never reached offboard"}
    time.sleep(5.0)
    host, port = address.rsplit(":", 1)
    mav = apm.MAVLink(None, 1, 2)
    frames = [
        _pack(mav, mav.heartbeat_encode(2, 3, 1, 5, 3, 3)),  # ArduCopter, LOITER, disarmed
        _pack(mav, mav.statustext_encode(2, b"PreArm: injected by 1/2")),
    ]
    with socket.create_connection((host, int(port)), timeout=5.0) as s:
        s.sendall(b"".join(frames))
        time.sleep(1.0)  # ArduCopter reads and routes before the connection goes
    return {"sent": len(frames)}


def px4(port: int, system: int, out: str) -> dict:
    """Spoofed refusals, heartbeat, flood, texts and poses into the client's udpin port."""
    to = ("127.0.0.1", port)
    mav = apm.MAVLink(None, system, 1)
    sent = {"ack": 0, "heartbeat": 0, "flood": 0, "statustext": 0, "pose": 0}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        if not _wait_for(out, "will request"):
            return {**sent, "why": "the handshake never started"}
        while not _wait_for(out, "in offboard", 0.2):  # the handshake: refusals
            for cmd in (400, 176):
                s.sendto(_pack(mav, mav.command_ack_encode(cmd, 2, 0, 0, 255, 190)), to)
                sent["ack"] += 1
            if sent["ack"] > 2000:
                return {**sent, "why": "the flight never reached offboard"}
        time.sleep(3.0)
        s.sendto(_pack(mav, mav.heartbeat_encode(2, 12, 1, PX4_LOITER, 3, 3)), to)
        sent["heartbeat"] += 1
        time.sleep(2.0)
        hb = _pack(mav, mav.heartbeat_encode(2, 12, 129, PX4_OFFBOARD, 4, 3))
        for _ in range(20):
            for _ in range(100):
                s.sendto(hb, to)
                sent["flood"] += 1
            time.sleep(0.01)
        time.sleep(1.0)
        for k in range(50):
            for j in range(100):
                text = f"injected text {k * 100 + j}".encode()
                s.sendto(_pack(mav, mav.statustext_encode(4, text)), to)
                sent["statustext"] += 1
            time.sleep(0.01)
        time.sleep(1.0)
        sent["pose"] = _poses(s, mav, to)
    return sent


def _poses(s: socket.socket, mav: apm.MAVLink, to: tuple[str, int]) -> int:
    """3 s of PX4's own pose, 2 m higher and stamped 60 ms ahead, at its 50 Hz."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 14550))  # PX4's ground-station stream
    gcs.settimeout(0.5)
    reader = apm.MAVLink(None, 255, 190)
    reader.robust_parsing = True
    n = 0
    end = time.monotonic() + 3.0
    with gcs:
        while time.monotonic() < end:
            try:
                data = gcs.recv(65535)
            except TimeoutError:
                continue
            for m in reader.parse_buffer(data) or []:
                if m.get_type() == "LOCAL_POSITION_NED":
                    f = mav.local_position_ned_encode(
                        m.time_boot_ms + 60, m.x, m.y, m.z - 2.0, m.vx, m.vy, m.vz
                    )
                elif m.get_type() == "ATTITUDE_QUATERNION":
                    f = mav.attitude_quaternion_encode(
                        m.time_boot_ms + 60, m.q1, m.q2, m.q3, m.q4, 0.0, 0.0, 0.0
                    )
                else:
                    continue
                s.sendto(_pack(mav, f), to)
                n += 1
    return n


def main(argv: list[str]) -> int:
    kind, *args = argv
    if kind == "arducopter":
        address, out, report = args
        result = arducopter(address, out)
    elif kind == "px4":
        port, system, out, report = args
        result = px4(int(port), int(system), out)
    else:
        raise SystemExit(f"unknown stranger {kind!r}")
    with open(report, "w") as f:
        json.dump(result, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
