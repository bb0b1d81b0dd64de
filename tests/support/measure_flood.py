"""Not a test: the README's figures of a junk flood on the JSON port.

``python tests/support/measure_flood.py [N] [SECONDS]`` runs ``flypend physics ardupilot`` three
times: without a flood, flooded with the peer's lane, and flooded without it (the lane
switched off in that process only, to show what it buys). A scripted ArduPilot steps it
(one frame in flight, resent after 1 s without a reply, as ``SIM_JSON`` does), and
another process (``tests/support/flood.py``) sends N junk datagrams over SECONDS (default 100000
over 3 s, the flood that was found to stall it). Per run it prints: the frames stepped
during the flood, ArduPilot's resends (each a 1 s stall), the reply wait (median, 99th
percentile, largest), the junk the physics refused, and the datagrams the kernel dropped
for the server socket and for the lane.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from flood import Autopilot  # noqa: E402

_NO_LANE = "import flypend.link.transport as t; t.UdpTransport._open_lane = lambda s, p: None\n"
_MAIN = "import sys; from flypend.harness.cli.main import main; sys.exit(main(sys.argv[1:]))"


def run(lane: bool, n: int, seconds: float) -> dict:
    out = Path(tempfile.mkdtemp(prefix="flood-"))
    code = ("" if lane else _NO_LANE) + _MAIN
    argv = ["physics", "ardupilot", "--port", "0", "--mocap-port", "0", "--no-figures"]
    argv += ["--autopilot-port", "none"]
    p = subprocess.Popen(
        [sys.executable, "-c", code, *argv, "--out", str(out)], stdout=subprocess.PIPE, text=True
    )
    port = int(p.stdout.readline().split("udp 127.0.0.1:")[1].split(";")[0])
    ap = Autopilot(port)
    for _ in range(1200):
        ap.step()
    ap.waits.clear()
    t0 = time.monotonic()
    if n:
        flood_py = Path(__file__).with_name("flood.py")
        f = subprocess.Popen(
            [sys.executable, str(flood_py), str(port), str(n), str(seconds)],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        while f.poll() is None:
            ap.step()
        sent = int(f.stdout.read().split()[1])
    else:
        while time.monotonic() - t0 < seconds:
            ap.step()
        sent = 0
    took = time.monotonic() - t0
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    ap.close()
    s = json.loads((out / "summary.json").read_text())
    w = np.array(ap.waits) * 1e3
    return {
        "lane": lane,
        "junk_sent": sent,
        "flood_s": round(took, 2),
        "frames": len(w),
        "resends": ap.resends,
        "wait_ms": [
            round(float(np.median(w)), 3),
            round(float(np.percentile(w, 99)), 2),
            round(float(w.max()), 1),
        ],  # fmt: skip
        "refused": sum(s["json"]["refused_by"].values()),
        "kernel_drops": s["udp"]["json"]["kernel_drops"],
    }


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0
    with open("/proc/loadavg") as fh:
        print("load", fh.read().split()[:3])
    for lane, junk in ((True, 0), (True, n), (False, n)):
        print(json.dumps(run(lane, junk, seconds)), flush=True)
