"""``flypend physics ardupilot`` and ``flypend physics px4``: the FMU as the physics of a
real ArduPilot or PX4 SITL (ArduPilot's JSON back-end, PX4's simulator API; see
:mod:`flypend.harness.live.physics`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flypend.harness.cli.options import (
    add_air_options,
    add_hand_hold_option,
    add_link_options,
    add_radio_option,
    add_scenario_name_option,
    add_scenario_options,
    autopilot_port,
    duration,
    key_file,
    listen_host,
    out_dir,
    port,
    speed_factor,
    system_id,
)
from flypend.harness.viz.recorder import add_rerun_option

__all__ = ["register"]


#: The autopilot's MAVLink port by default: ArduCopter SITL's SERIAL0 (it simulates
#: only once something is connected there) and PX4's offboard link (PX4 sends to it).
DEFAULT_AUTOPILOT_PORT = {"ardupilot": "tcp:127.0.0.1:5760", "px4": "udpin:127.0.0.1:14540"}
#: The ground's radio port by default (a ground station's usual UDP port).
DEFAULT_RADIO_PORT = 14550


def _no_radio_refusals(args: argparse.Namespace) -> None:
    """Without an autopilot port there is no radio: its options would do nothing."""
    given = [
        flag
        for flag, value in (
            ("--radio-port", args.radio_port),
            ("--loss", args.loss),
            ("--latency", args.latency),
            ("--burst", args.burst),
            ("--outage", args.outage),
            ("--radio", args.radio),
            ("--system", args.system),
        )
        if value is not None
    ]
    given += [f"--set {text}" for text in args.set if text.startswith(("uplink.", "downlink."))]
    if given:
        raise ValueError(
            f"{given[0]}: no radio with --autopilot-port none (the ground talks to the "
            "autopilot directly); the motion capture's link is --set mocap.link.KEY=VALUE"
        )


def _physics(args: argparse.Namespace) -> int:
    from flypend.fmu import spec
    from flypend.harness.cli.options import scenario_overrides, stop_on_signals, stop_reason
    from flypend.harness.core.flight_log import TIMESERIES_COLUMNS
    from flypend.harness.core.plant import FmuPlant
    from flypend.harness.live.physics import (
        ArduPilotServer,
        AutopilotRelay,
        PhysicsOptions,
        PhysicsVehicle,
        Px4Server,
    )
    from flypend.harness.scenario import load_scenario, refuse_autopilot_owned
    from flypend.harness.viz.rerun_view import close_recorder, open_recorder
    from flypend.link.signing import load_key

    if args.no_gps and args.autopilot == "ardupilot":
        raise ValueError(
            "--no-gps: ArduPilot SITL simulates its GPS itself; set GPS1_TYPE 0 "
            "(docs/autopilots/arducopter-mocap.parm)"
        )
    url = args.autopilot_port or DEFAULT_AUTOPILOT_PORT[args.autopilot]
    if url == "none":
        _no_radio_refusals(args)
    # --loss, --latency, --burst, --outage, --radio and --set uplink.* / downlink.* are
    # the radio's, as in flypend sitl; the motion capture keeps its mocap.link.* keys
    overrides = scenario_overrides(args)
    refuse_autopilot_owned(k for k, _ in overrides)
    scenario = load_scenario(args.scenario, overrides)
    px4 = args.autopilot == "px4"
    if args.max_speed is not None and not px4:
        raise ValueError("--max-speed is for px4 (ArduPilot paces itself: --speedup)")
    if args.hold_for_ground and not px4:
        raise ValueError("--hold-for-ground is for px4 (ArduPilot waits for each reply)")
    if args.hold_for_ground and url == "none":
        raise ValueError("--hold-for-ground needs the radio relay (--autopilot-port)")
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-{args.autopilot}"
    from flypend.harness.results import check_writable

    check_writable(out, folder=True)  # the default too, before the flight
    options = PhysicsOptions(
        steady_s=args.steady,
        hand_hold_s=args.hand_hold,
        signing_key=load_key(args.signing_key) if args.signing_key else None,
        pose_port=args.pose_port,
    )

    def say(text: str) -> None:
        print(f"[physics {vehicle.t:10.3f}] {text}", flush=True)

    with stop_on_signals() as stop:
        plant = FmuPlant()
        server = relay = recorder = None
        try:
            airframe = spec.AIRFRAMES["px4_iris"] if px4 else None
            vehicle = PhysicsVehicle(plant, scenario, options, airframe, TIMESERIES_COLUMNS)
            recorder = vehicle.side.recorder = open_recorder(
                args.rerun, scenario, say=lambda text: print(text, flush=True)
            )
            if url != "none":
                radio_port = DEFAULT_RADIO_PORT if args.radio_port is None else args.radio_port
                system = 1 if args.system is None else args.system
                relay = AutopilotRelay.open(vehicle, url, args.host, radio_port, system)
            if px4:
                port = 4560 if args.port is None else args.port
                speed = args.max_speed if args.max_speed else float("inf")
                server = Px4Server(
                    vehicle,
                    args.host,
                    port,
                    args.mocap_port,
                    gps_rate_hz=0.0 if args.no_gps else 10.0,
                    max_speed=speed,
                    relay=relay,
                    hold_for_ground=args.hold_for_ground,
                )
            else:
                port = 9002 if args.port is None else args.port
                server = ArduPilotServer(vehicle, args.host, port, args.mocap_port, relay=relay)
            relay = None  # the server closes it
            duration = args.duration if args.duration else float("inf")
            end = None
            try:
                end = server.serve(lambda: bool(stop), duration)
            finally:
                if end is None:
                    why = "an error"
                elif end.reason == "stopped":
                    why = stop_reason(stop)
                else:
                    why = end.text
                say(f"stopping ({why})")
                extra = server.stats()
                if end is not None:
                    extra["end"] = {"reason": end.reason, "text": why, "exit_code": end.code}
                summary = vehicle.summary(server.wall_s, extra)
                vehicle.write_results(out, summary, _figures if not args.no_figures else None)
                print(
                    f"balanced: {summary.get('balanced')}; max pendulum angle after release "
                    f"{summary['max_angle_after_release_deg']:.2f} deg; results: {out.resolve()}",
                    flush=True,
                )
        finally:
            if server is not None:
                server.close()
            if relay is not None:
                relay.close()
            plant.close()
            if recorder is not None:
                close_recorder(recorder, lambda text: print(text, flush=True))
    sys.stdout.flush()
    return end.code


def _figures(ts, kind: str, out: Path) -> None:
    from flypend.harness.figures.paper import draw_figures

    draw_figures(ts, kind, out)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "physics",
        help="run the FMU (motors actuation) as the physics of a real autopilot's SITL",
        description="Serve the FMU in motors actuation as the external physics of "
        "ArduPilot SITL (arducopter --model JSON:127.0.0.1): one physics step of "
        "1/frame_rate per servo packet, each answered with the JSON state (lockstep); or of "
        "PX4 SITL (PX4_SYS_AUTOSTART=10016, rate gains from docs/autopilots/px4-iris.params): "
        "HIL_SENSOR and HIL_GPS out, one step per "
        "HIL_ACTUATOR_CONTROLS (lockstep on HIL_SENSOR time). It connects to the "
        "autopilot's MAVLink port (--autopilot-port) and offers the ground a UDP radio port "
        "(--radio-port 14550: flypend control --connect udpout:127.0.0.1:14550): every "
        "MAVLink frame either way crosses the radio model (the scenario's uplink and "
        "downlink; --loss, --latency, --burst, --outage, --radio, --set uplink.KEY=V) on "
        "simulated time, unchanged. The motion capture (ATT_POS_MOCAP + PENDULUM_MARKER, "
        "200 Hz of simulated time, through its own link, --set mocap.link.KEY=V) goes to "
        "the first verified sender to --mocap-port (flypend control --mocap "
        "udpout:127.0.0.1:N; signed with --signing-key). Each port serves one peer: the "
        "JSON port the first sender of a valid servo packet, the PX4 port the first client "
        "that speaks HIL, the radio and mocap ports the first verified sender; others are "
        "refused and counted. The hand places the pendulum after a steady hover at the "
        "scenario's height. Results go to --out when it ends (also on Ctrl-C or SIGTERM). "
        "Exit codes: 0 duration reached or a signal, 3 PX4 closed its connection, 4 the "
        "plant failed, 5 the autopilot port failed, 2 bad arguments.",
    )
    p.add_argument(
        "autopilot",
        choices=("ardupilot", "px4"),
        help="ardupilot: the JSON back-end on UDP; px4: the simulator MAVLink API on TCP "
        "(airframe px4_iris)",
    )
    p.add_argument(
        "--host",
        type=listen_host,
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1)",
    )
    p.add_argument(
        "--port",
        type=port,
        help="UDP port of the servo packets (ardupilot, default 9002) or TCP port PX4 "
        "connects to (px4, default 4560)",
    )
    p.add_argument(
        "--mocap-port",
        type=port,
        default=14660,
        metavar="N",
        help="mocap UDP port (14660)",
    )
    add_scenario_name_option(p)
    p.add_argument(
        "--out", type=out_dir, metavar="DIR", help="run directory (runs/SCENARIO-AUTOPILOT)"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument(
        "--steady",
        type=duration,
        default=2.0,
        metavar="S",
        help="steady hover at the set-point height before the hand places the pendulum (s)",
    )
    add_hand_hold_option(p)
    p.add_argument(
        "--signing-key",
        type=key_file,
        metavar="FILE",
        help="MAVLink 2 signing key file (32 bytes, as flypend sitl's) for the mocap and the "
        "radio ports: what arrives there must be signed with it, and the capture is (the "
        "autopilot's frames pass as it signed them: set ArduPilot up with the same key)",
    )
    p.add_argument(
        "--autopilot-port",
        type=autopilot_port,
        metavar="URL",
        help="the autopilot's MAVLink port, carried to the ground through the radio model "
        "on simulated time; its modes are recorded in the results (default: ardupilot "
        "tcp:127.0.0.1:5760, its SERIAL0; px4 udpin:127.0.0.1:14540, its offboard link "
        "(14540 + instance)); none: no radio, the ground connects to the autopilot itself",
    )
    p.add_argument(
        "--radio-port",
        type=port,
        metavar="N",
        help="UDP port of the ground's radio (default 14550; flypend control --connect "
        "udpout:127.0.0.1:N): locked to the first verified sender, signed with --signing-key",
    )
    p.add_argument(
        "--system",
        type=system_id,
        help="the autopilot's MAVLink system id (default 1; PX4: instance + 1)",
    )
    p.add_argument(
        "--max-speed",
        type=speed_factor,
        metavar="X",
        help="px4: simulated seconds per wall second at most, 0.01 or more (default: as fast "
        "as PX4 goes)",
    )
    p.add_argument(
        "--hold-for-ground",
        action="store_true",
        help="px4: hold the simulated clock for each command of a ground that ticks on the "
        "motion-capture stamps (flypend control --tick-clock stamps), so that its wall-clock "
        "processing takes no simulated time at any pace (waits up to 0.5 s a command)",
    )
    p.add_argument(
        "--no-gps",
        action="store_true",
        help="px4: send no HIL_GPS (a motion-capture room; with flypend forward-pose and "
        "docs/autopilots/px4-mocap.params). ArduPilot: GPS1_TYPE 0 in its parameters",
    )
    p.add_argument(
        "--pose-port",
        type=port,
        metavar="N",
        help="a second UDP port with the same motion capture, its own peer and the mocap "
        "port's rules and key: flypend forward-pose reads it while flypend control reads "
        "--mocap-port (default: none)",
    )
    add_scenario_options(p)
    add_air_options(p)
    add_link_options(p)
    add_radio_option(p)
    add_rerun_option(p)
    p.set_defaults(func=_physics)
