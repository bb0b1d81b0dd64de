"""Not a test: a NatNet (OptiTrack Motive) stand-in as its own process, for the tests of
libmotioncapture's OptiTrack backend (whose ``connect`` holds the GIL while it waits for
the server, so the server cannot share its process).

    python tests/support/natnet_stream.py VERSION NAME=x,y,z,qw,qx,qy,qz [NAME=hidden ...]

Each body's pose is given in frame O (z up, quaternion body FLU -> O) and streamed in
Motive's Y-up axes at 200 Hz to every client that connected, with NatNet VERSION
(``4.1``, ``3.1``, ...); a body given as ``hidden`` is streamed as not tracked. The
first line on stdout is ``command HOST PORT``; the process ends when stdin closes.
"""

from __future__ import annotations

import sys
import threading
import time

from flypend.link import natnet
from flypend.link.mocap import pose_from_o
from flypend.link.transport import NatNetServer

#: Server clock [ticks/s] and the camera and Motive latencies the frames report [ticks].
CLOCK_HZ = 10_000_000
CAMERA_TICKS, MOTIVE_TICKS = 40_000, 15_000  # 4 ms, 1.5 ms


def main(argv: list[str]) -> int:
    major, minor = (int(v) for v in argv[0].split("."))
    bodies: list[natnet.NatNetBody] = []
    names = []
    for i, item in enumerate(argv[1:], start=1):
        name, _, value = item.partition("=")
        names.append((i, name))
        if value == "hidden":
            bodies.append(natnet.NatNetBody(i, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), False))
            continue
        v = [float(c) for c in value.split(",")]
        p, q = pose_from_o("y", v[:3], v[3:])
        bodies.append(natnet.NatNetBody(i, p, (q[1], q[2], q[3], q[0])))
    server = NatNetServer.open(names, version=(major, minor), clock_hz=CLOCK_HZ)
    host, port = server.command_address
    print(f"command {host} {port}", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    k = 0
    t0 = time.monotonic()
    while not done.is_set():
        ticks = k * CLOCK_HZ // 200
        server.send_frame(
            natnet.pack_frame(
                k,
                bodies,
                version=(major, minor),
                timestamp_s=k / 200.0,
                mid_exposure_ticks=ticks,
                received_ticks=ticks + CAMERA_TICKS,
                transmit_ticks=ticks + CAMERA_TICKS + MOTIVE_TICKS,
            )
        )
        k += 1
        time.sleep(max(0.0, t0 + k / 200.0 - time.monotonic()))
    server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
