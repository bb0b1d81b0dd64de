"""Not a test: a junk flood on a UDP port, and a scripted ArduPilot that measures its
replies (found: about 100k datagrams in 3 s made the kernel drop ArduPilot's
frames and lockstep stall for 1 s, ArduPilot's resend).

``python tests/support/flood.py PORT [N] [SECONDS]`` sends N datagrams (default 100000) to
127.0.0.1:PORT, evenly over SECONDS (default 3), from one socket, and prints how many
went out. The junk mixes what costs a server most to refuse: servo packets of the right
layout from a stranger, and frames of the wrong magic, length or rate.
"""

from __future__ import annotations

import socket
import sys
import time

from flypend.link import ardupilot_json as aj

IDLE = [1000] * 16


def junk() -> list[bytes]:
    """The flood's datagrams, in turn."""
    return [
        aj.pack_servo(1200, 7, IDLE),  # a valid packet from a stranger
        aj.pack_servo(1, 7, IDLE),  # an implausible frame rate
        b"\x00" * 40,  # no magic
        aj.pack_servo(1200, 7, IDLE)[:-2],  # cut short
        bytes(range(256)) * 4,  # 1 kB of noise
    ]


def flood(port: int, n: int = 100_000, seconds: float = 3.0) -> int:
    """Send ``n`` junk datagrams to 127.0.0.1:``port`` over ``seconds``; how many the
    socket took (a full send buffer drops some)."""
    frames = junk()
    burst = 500
    period = seconds * burst / n
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    to = ("127.0.0.1", port)
    sent = 0
    t0 = time.monotonic()
    for k in range(0, n, burst):
        for j in range(k, min(k + burst, n)):
            try:
                s.sendto(frames[j % len(frames)], to)
                sent += 1
            except (BlockingIOError, ConnectionRefusedError):
                pass
        wait = t0 + (k // burst + 1) * period - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    s.close()
    return sent


class Autopilot:
    """A scripted ArduPilot: sends frame k, waits for the reply as ``SIM_JSON`` does
    (resending the same frame after 1 s without one), then frame k + 1."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.to = ("127.0.0.1", port)
        self.k = 0
        self.resends = 0
        self.waits: list[float] = []
        self.timestamps: list[float] = []

    def step(self, pwm: list[int] = IDLE) -> None:
        import json

        frame = aj.pack_servo(1200, self.k, pwm)
        t0 = time.monotonic()
        self.sock.sendto(frame, self.to)
        while True:
            self.sock.settimeout(1.0)
            try:
                data = self.sock.recv(4096)
                break
            except TimeoutError:
                self.resends += 1
                self.sock.sendto(frame, self.to)
        self.waits.append(time.monotonic() - t0)
        self.timestamps.append(json.loads(data)["timestamp"])
        self.k += 1

    def close(self) -> None:
        self.sock.close()


if __name__ == "__main__":
    argv = sys.argv[1:]
    n_sent = flood(int(argv[0]), int(argv[1]) if len(argv) > 1 else 100_000,
                   float(argv[2]) if len(argv) > 2 else 3.0)  # fmt: skip
    print(f"sent {n_sent}", flush=True)
