"""Not a test: flypend's motion capture (the FMU's pose and pendulum marker, from ``flypend
sitl --mocap-port`` or ``flypend physics``) re-sent as an OptiTrack Motive stream, for
tests/harness/live/test_control_lab.py: a process of its own (libmotioncapture's OptiTrack client
holds the GIL while it connects, so the server cannot share its process).

    python tests/support/natnet_bridge.py MOCAP_PORT [VERSION]

Each ATT_POS_MOCAP + PENDULUM_MARKER datagram becomes one NatNet frame (VERSION, default
4.1) with two rigid bodies in Motive's Y-up axes: ``quad`` (the vehicle's pose) and
``pole`` (the pendulum marker as the origin of a body on the pole; streamed as not
tracked while the marker is not seen). The first line on stdout is ``command HOST PORT``;
the process ends when stdin closes.
"""

from __future__ import annotations

import os
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from flypend.link import natnet  # noqa: E402
from flypend.link.codec import LinkEnd  # noqa: E402
from flypend.link.messages import MarkerSample, MocapPose  # noqa: E402
from flypend.link.mocap import pose_from_o  # noqa: E402
from flypend.link.transport import NatNetServer, UdpTransport  # noqa: E402

CLOCK_HZ = 10_000_000
BODIES = [(1, "quad"), (2, "pole")]


def _body(k: int, p, q, tracked: bool = True) -> natnet.NatNetBody:
    py, qy = pose_from_o("y", p, q)
    return natnet.NatNetBody(k, py, (qy[1], qy[2], qy[3], qy[0]), tracked)


def main(argv: list[str]) -> int:
    mocap_port = int(argv[0])
    major, minor = (int(v) for v in (argv[1] if len(argv) > 1 else "4.1").split("."))
    udp = UdpTransport.open(remote=("127.0.0.1", mocap_port))
    end = LinkEnd.mocap(system_id=255, component_id=190, peer_system=1)
    server = NatNetServer.open(BODIES, version=(major, minor), clock_hz=CLOCK_HZ)
    host, port = server.command_address
    print(f"command {host} {port}", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    k, next_hello, t0 = 0, 0.0, time.monotonic()
    pose = None
    while not done.is_set():
        now = time.monotonic()
        if now >= next_hello:  # the mocap port answers the peer that speaks to it
            udp.send(end.pack_heartbeat(18, 8, 0, 0, 4))
            next_hello = now + 1.0
        data = udp.recv(0.05)
        for m in end.feed(data, now) if data else ():
            if type(m) is MocapPose:
                pose = m
            elif type(m) is MarkerSample and pose is not None and m.time_usec == pose.time_usec:
                seen = bool(m.quality)
                bodies = [
                    _body(1, pose.position_o, pose.quat_o_flu),
                    _body(2, m.marker_o if seen else (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), seen),
                ]
                ticks = int((now - t0) * CLOCK_HZ)
                server.send_frame(
                    natnet.pack_frame(
                        k, bodies, version=(major, minor), timestamp_s=now - t0,
                        mid_exposure_ticks=ticks, received_ticks=ticks, transmit_ticks=ticks,
                    )
                )  # fmt: skip
                k += 1
                pose = None
    server.close()
    udp.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
