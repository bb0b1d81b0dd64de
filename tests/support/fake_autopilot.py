"""A stand-in for ArduCopter SITL in the sweep's launcher tests (not collected by pytest).

It takes the command line of ``arducopter --model JSON:127.0.0.1 ... -I N`` and does, as
``FLYPEND_FAKE_AUTOPILOT`` says:

``never_arms``
    ArduCopter's network side: SERIAL0 on TCP 5760 + 10 N (127.0.0.1 only), a HEARTBEAT
    a second (quad, ArduPilot), MOT_THST_HOVER on request, ACKs to message intervals;
    once a client is connected, JSON servo frames (400 Hz, motors off) to the physics'
    UDP 9002 + 10 N in lockstep, so the physics steps and sends the motion capture.
    An arming request gets STATUSTEXT "Arm: fake autopilot never arms" and ACK DENIED.
``no_offboard``
    The same, but it arms; a mode change gets "Mode change to GUIDED_NOGPS failed:
    fake autopilot" and ACK DENIED.
``hang``
    Accepts the TCP connection and says nothing; ignores SIGTERM (as ArduCopter can).
``exit``
    Exits with status 3 after 0.5 s.

With ``FLYPEND_FAKE_PID_DIR`` it writes its process id as the host sees it (from
``/proc/self``, outside any PID namespace) to ``DIR/fake.pid``.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

MAGIC_16 = 18458
FRAME_RATE = 400


def _instance(argv: list[str]) -> int:
    for i, a in enumerate(argv):
        if a == "-I" and i + 1 < len(argv):
            return int(argv[i + 1])
        if a.startswith("-I") and len(a) > 2:
            return int(a[2:])
    return 0


def main() -> int:
    mode = os.environ.get("FLYPEND_FAKE_AUTOPILOT", "never_arms")
    pid_dir = os.environ.get("FLYPEND_FAKE_PID_DIR")
    if pid_dir:
        with open(os.path.join(pid_dir, "fake.pid"), "w") as fh:
            fh.write(os.readlink("/proc/self"))
    n = _instance(sys.argv[1:])
    if mode == "exit":
        time.sleep(0.5)
        print("fake autopilot: exiting with 3", flush=True)
        return 3
    if mode == "hang":
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    server = socket.create_server(("127.0.0.1", 5760 + 10 * n))
    print(f"SERIAL0 on TCP port {5760 + 10 * n}", flush=True)
    conn, _ = server.accept()
    if mode == "hang":
        while True:
            time.sleep(1.0)
    conn.setblocking(False)
    mav = apm.MAVLink(None, 1, 1)
    mav.robust_parsing = True
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    physics = ("127.0.0.1", 9002 + 10 * n)
    armed = False
    frame = 0
    next_hb = 0.0
    last_frame = 0.0

    def send(msg) -> None:  # noqa: ANN001
        try:
            conn.sendall(msg.pack(mav))
        except BlockingIOError:
            pass

    def servo() -> None:
        nonlocal frame, last_frame
        frame += 1
        pwm = [1000] * 16
        udp.sendto(struct.pack("<HHI16H", MAGIC_16, FRAME_RATE, frame, *pwm), physics)
        last_frame = time.monotonic()

    servo()
    while True:
        now = time.monotonic()
        if now >= next_hb:
            base = 1 | (128 if armed else 0)  # custom mode on, armed
            send(apm.MAVLink_heartbeat_message(2, 3, base, 0, 3, 3))
            next_hb = now + 1.0
        r, _, _ = select.select([conn, udp], [], [], 0.01)
        if udp in r:
            udp.recvfrom(65536)  # the physics' JSON reply: the next step
            servo()
        elif time.monotonic() - last_frame > 0.5:
            servo()  # no reply: send a new frame (the physics may have just come up)
        if conn not in r:
            continue
        try:
            data = conn.recv(65536)
        except BlockingIOError:
            continue
        if not data:  # the client left: ArduCopter runs on (until it is stopped)
            while True:
                time.sleep(1.0)
        for m in mav.parse_buffer(data) or []:
            kind = m.get_type()
            if kind == "PARAM_REQUEST_READ":
                send(apm.MAVLink_param_value_message(b"MOT_THST_HOVER", 0.39, 9, 1, 0))
            elif kind == "COMMAND_LONG":
                refuse = ""
                if m.command == 400 and m.param1 == 1:
                    if mode == "never_arms":
                        refuse = "Arm: fake autopilot never arms"
                    else:
                        armed = True
                elif m.command == 176:
                    refuse = "Mode change to GUIDED_NOGPS failed: fake autopilot"
                if refuse:
                    send(apm.MAVLink_statustext_message(2, refuse.encode()))
                    send(apm.MAVLink_command_ack_message(m.command, 2))  # DENIED
                else:
                    send(apm.MAVLink_command_ack_message(m.command, 0))


if __name__ == "__main__":
    sys.exit(main())
