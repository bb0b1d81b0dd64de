"""``flypend sitl``: the plant as a MAVLink vehicle on UDP (:mod:`flypend.harness.live.sitl`)."""

from __future__ import annotations

import argparse
import sys

from flypend.harness.cli.options import (
    add_air_options,
    add_hand_hold_option,
    add_link_options,
    add_radio_option,
    add_scenario_name_option,
    add_scenario_options,
    duration,
    key_file,
    listen_host,
    port,
    seconds,
)
from flypend.harness.viz.recorder import add_rerun_option

__all__ = ["register"]


def _sitl(args: argparse.Namespace) -> int:
    from flypend.harness.cli.options import scenario_overrides, stop_on_signals, stop_reason
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.sitl import SitlOptions, SitlServer, SitlVehicle
    from flypend.harness.scenario import load_scenario
    from flypend.harness.viz.rerun_view import close_recorder, open_recorder
    from flypend.link.signing import load_key

    scenario = load_scenario(args.scenario, scenario_overrides(args))
    options = SitlOptions(
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout,
        hand_hold_s=args.hand_hold,
        land_after_s=args.land_after,
        signing_key=load_key(args.signing_key) if args.signing_key else None,
    )
    with stop_on_signals() as stop:
        plant = FmuPlant()
        server = None
        recorder = None
        try:
            vehicle = SitlVehicle(plant, scenario, options)
            recorder = vehicle.side.recorder = open_recorder(
                args.rerun, scenario, say=lambda text: print(text, flush=True)
            )
            server = SitlServer(vehicle, args.host, args.port, args.mocap_port)
            server.serve(lambda: bool(stop), args.duration if args.duration else float("inf"))
            why = stop_reason(stop)
            print(f"[sitl {vehicle.t:10.3f}] stopping ({why})", flush=True)
            print(server.stats_line(), flush=True)
        finally:
            if server is not None:
                server.close()
            plant.close()
            if recorder is not None:
                close_recorder(recorder, lambda text: print(text, flush=True))
    sys.stdout.flush()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run the FMU plant as a MAVLink vehicle on UDP (wall clock or lockstep)",
        description="Run the plant on the wall clock as a PX4-like MAVLink vehicle. It listens "
        "on HOST:PORT and answers one peer: the first sender of a verified MAVLink 2 datagram "
        "(good CRC; valid signature with a key), kept while it is heard; connect with "
        "udpout:HOST:PORT and send a heartbeat first. It sends HEARTBEAT, "
        "ATTITUDE, LOCAL_POSITION_NED and the motion capture (ATT_POS_MOCAP + PENDULUM_MARKER "
        "from component 197), accepts arm (400) and set mode (176, PX4 OFFBOARD) and "
        "SET_ATTITUDE_TARGET body rates + thrust in offboard. Ctrl-C or SIGTERM stops it and "
        "prints one stats line.",
    )
    p.add_argument(
        "--host",
        type=listen_host,
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1)",
    )
    p.add_argument("--port", type=port, default=14540, help="UDP port (default 14540; 0: any)")
    p.add_argument(
        "--mocap-port", type=port, metavar="N", help="send motion capture on its own UDP port"
    )
    p.add_argument(
        "--signing-key", type=key_file, metavar="FILE", help="MAVLink 2 signing key file (32 bytes)"
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="advance the plant one command period per received SET_ATTITUDE_TARGET",
    )
    p.add_argument(
        "--lockstep-timeout",
        type=seconds,
        default=1.0,
        metavar="S",
        help="wall seconds without a command before the lockstep clock runs free (default 1)",
    )
    add_scenario_name_option(p)
    add_hand_hold_option(p)
    p.add_argument(
        "--land-after",
        type=duration,
        default=2.0,
        metavar="S",
        help="seconds of failsafe before LAND (default 2)",
    )
    add_scenario_options(p)
    add_air_options(p)
    add_link_options(p)
    add_radio_option(p)
    add_rerun_option(p)
    p.set_defaults(func=_sitl)
