"""``flypend control``: the controller against a MAVLink vehicle (see
:mod:`flypend.harness.live.control_client`)."""

from __future__ import annotations

import argparse
import os
import signal

from flypend.harness.cli.options import (
    Number,
    add_mocap_source_options,
    add_radio_option,
    add_scenario_name_option,
    add_scenario_options,
    baud,
    check_url,
    existing_file,
    fence_box,
    key_file,
    mavlink_url,
    out_file,
    rate_hz,
    rigid_body,
    scenario_overrides,
    seconds,
    system_id,
)
from flypend.harness.viz.recorder import add_rerun_option

__all__ = [
    "register",
    "exit_code_table",
    "check_url",
    "client_radio_on",
    "client_scenarios",
    "telemetry_nominal_s",
]

#: Where each scenario table acts when flypend control has no use for it: the one-line
#: refusal of an option that would change nothing here.
_ELSEWHERE = {
    "biases": "sensor biases act where the sensors are simulated: give --biases to flypend "
    "sitl or flypend run",
    "hand": "the hand that places the pendulum lives on the vehicle side: set hand.* on "
    "flypend sitl or flypend run",
    "vehicle": "the vehicle's on-board logic runs in the vehicle: set vehicle.* on flypend sitl "
    "or flypend run (an autopilot has its own parameters)",
    "mocap": "the motion capture is emulated where it is produced (flypend sitl, flypend run); "
    "flypend control reads only mocap.link.latency_s (the nominal age of a pose sample)",
    "plant": "the plant lives in flypend sitl or the autopilot's physics; flypend control reads "
    "only plant.a_max (the default --full-thrust)",
}


def _option(key: str) -> str:
    return {
        "seed": "--seed",
        "biases.enabled": "--biases",
        "uplink.loss_rate": "--loss",
        "uplink.latency_s": "--latency",
    }.get(key, f"--set {key}")


def client_radio_on(args: argparse.Namespace, overrides: list[tuple[str, object]]) -> bool:
    """Whether the options ask for the client-side radio (``--loss``, ``--latency``,
    ``--radio``, ``--set uplink.*/downlink.*``); raise ValueError, in one line saying
    where that setting lives, for every option that would change nothing in flypend
    control."""
    on = any(k.startswith(("uplink.", "downlink.")) for k, _ in overrides)
    for key, _ in overrides:
        head = key.partition(".")[0]
        if head in ("uplink", "downlink", "controller", "name", "duration_s"):
            continue
        if key in ("mocap.link.latency_s", "plant.a_max"):
            continue
        if key == "seed":
            if on:
                continue
            raise ValueError(
                f"{_option(key)} has no effect here: it seeds noise and loss where they are "
                "emulated (flypend sitl, flypend run, flypend radio); flypend control draws "
                "random numbers only for its client-side radio (--loss, --latency, --radio, "
                "--set uplink.*/downlink.*)"
            )
        why = _ELSEWHERE.get(head, "flypend control does not read it")
        raise ValueError(f"{_option(key)} has no effect in flypend control: {why}")
    if on and args.lockstep == "on":
        raise ValueError(
            "--loss/--latency/--radio/--set uplink.*/downlink.* put a wall-clock radio on the "
            "client's side, which a lockstep run cannot have: give them to flypend sitl "
            "--lockstep (its radio runs in virtual time), or use --lockstep off"
        )
    return on


def client_scenarios(args: argparse.Namespace, overrides: list[tuple[str, object]]):  # noqa: ANN201
    """The client's scenario and the client-side radio's (None without one).

    The client's has none of the radio's keys (``uplink.*``, ``downlink.*``), which in
    flypend control describe the client-side radio alone: the link beyond it keeps the
    scenario file's values (its nominal latency).
    """
    from flypend.harness.scenario import load_scenario

    on = client_radio_on(args, overrides)
    keep = [o for o in overrides if not o[0].startswith(("uplink.", "downlink."))]
    scenario = load_scenario(args.scenario, keep)
    return scenario, (load_scenario(args.scenario, overrides) if on else None)


def telemetry_nominal_s(scenario, radio_sc) -> float:  # noqa: ANN001
    """The clock model's nominal age of the vehicle's telemetry on arrival [s]: the link
    beyond (the scenario file's ``downlink.latency_s``) plus the client-side radio's
    downlink latency, if there is one."""
    return scenario.downlink.latency_s + (radio_sc.downlink.latency_s if radio_sc else 0.0)


def _is_mocap(msgid: int) -> bool:
    from flypend.link.framing import MSGID_ATT_POS_MOCAP, MSGID_PENDULUM_MARKER

    return msgid in (MSGID_ATT_POS_MOCAP, MSGID_PENDULUM_MARKER)


def _open(url: str, baud: int, key: bytes | None = None, system: int | None = None):
    from flypend.link.transport import MavutilTransport

    try:
        return MavutilTransport.open(url, baud=baud, signing_key=key, peer_system=system)
    except Exception as exc:  # mavutil raises many kinds for a bad string or device
        raise ValueError(f"cannot open {url!r}: {exc}") from None


def exit_code_table() -> str:
    """The exit codes of ``flypend control``, one per line (for --help)."""
    from flypend.harness.live.control_client import EXIT_CODES, EXIT_MEANINGS

    lines = [
        f"  {code:3d}  {result}: {EXIT_MEANINGS[result]}" for result, code in EXIT_CODES.items()
    ]
    lines.append("    2  usage error (argparse)")
    lines.append("  128+N  a second SIGINT/SIGTERM (signal N) during the exit steps: ended at once")
    return "\n".join(lines)


_EXIT_CODES_EPILOG = "exit codes:"


class _ExitCodesHelp(argparse.RawDescriptionHelpFormatter):
    """The help ends with :func:`exit_code_table`, built only when the help is shown:
    it imports the client, which every other command's start-up would pay for."""

    def add_text(self, text: str | None) -> None:
        if text is _EXIT_CODES_EPILOG:
            text = f"{text}\n{exit_code_table()}"
        super().add_text(text)


#: Forwarded poses per second when ``--forward-pose`` gives no rate [Hz] (the
#: forwarder's default: PX4 asks for 30-50 Hz, ArduPilot for at least 4 Hz).
FORWARD_RATE_HZ = 50.0


def check_lab_options(args: argparse.Namespace) -> None:
    """The motion-capture source, forwarding and safety options together: ValueError,
    one line, for a combination that cannot work or an option that would change nothing."""
    src = args.mocap_source
    if src is not None and args.mocap is not None:
        raise ValueError("give one motion-capture input: --mocap URL or --mocap-source TYPE:HOST")
    if src is not None and args.body is None:
        raise ValueError("--mocap-source needs --body NAME (the vehicle's rigid body)")
    if src is None:
        for flag, value in (
            ("--body", args.body),
            ("--marker-body", args.marker_body),
            ("--mocap-option", args.mocap_option),
            ("--up", args.up),
        ):
            if value:
                raise ValueError(f"{flag} has no effect without --mocap-source TYPE:HOST")
    if src is not None and args.marker_body is not None and args.marker_body == args.body:
        raise ValueError("--marker-body must be another rigid body than --body")
    if args.forward_pose is not None and args.mocap is None and src is None:
        raise ValueError(
            "--forward-pose forwards the motion capture: give --mocap URL or --mocap-source "
            "TYPE:HOST (the autopilot's own estimate is not forwarded to itself)"
        )
    if args.forward_message is not None and args.forward_pose is None:
        raise ValueError("--forward-message has no effect without --forward-pose")
    if args.forward_frame is not None and args.forward_pose is None:
        raise ValueError("--forward-frame has no effect without --forward-pose")
    if args.forward_frame is not None and args.forward_message not in (None, "odometry"):
        raise ValueError(
            f"--forward-frame is ODOMETRY's frame id: no effect on --forward-message "
            f"{args.forward_message}"
        )
    if args.fence_action is not None and args.fence is None and args.max_tilt is None:
        raise ValueError("--fence-action has no effect without --fence or --max-tilt")


def _source_transport(args: argparse.Namespace, options, key: bytes | None):  # noqa: ANN001, ANN202
    """--mocap-source as the client's mocap transport: the system probed and connected,
    the vehicle's rigid body in a frame (one-line MocapSourceError otherwise)."""
    from flypend.harness.core.wiring import MOCAP_COMPONENT, signing_config
    from flypend.harness.live.mocap_source import LibmotioncaptureSource, SourceTransport
    from flypend.link.codec import LinkEnd
    from flypend.link.mocap import MarkerChoice, MocapSourceError, parse_source_spec

    spec = parse_source_spec(args.mocap_source, dict(args.mocap_option) or None, args.up)
    if not spec.system.attitude:
        raise MocapSourceError(f"{spec}: its rigid bodies carry no attitude")
    src = LibmotioncaptureSource.open(
        spec,
        bodies=[args.body],
        connect_timeout_s=min(args.wait, 10.0),
        first_frame_timeout_s=min(args.wait, 10.0),
    )
    end = LinkEnd.mocap(
        system_id=options.mocap_system,
        component_id=MOCAP_COMPONENT,
        peer_system=0,
        signing=signing_config(key, 7),
    )
    print(f"[control] motion capture: {spec} (up axis {spec.up}), vehicle {args.body}", flush=True)
    return SourceTransport.for_body(src, end, args.body, MarkerChoice(args.marker_body))


def _control(args: argparse.Namespace) -> int:
    import sys

    from flypend.harness.live.control_client import (
        EXIT_CODES,
        ClientError,
        ClientOptions,
        ControlClient,
    )
    from flypend.harness.nodes.safety import SafetyLimits
    from flypend.harness.viz.rerun_view import close_recorder, open_recorder
    from flypend.link.mocap import MocapSourceError
    from flypend.link.signing import load_key

    if args.setup_signing and not args.signing_key:
        raise ValueError("--setup-signing needs --signing-key FILE (the key to install)")
    check_lab_options(args)
    overrides = scenario_overrides(args)
    scenario, radio_sc = client_scenarios(args, overrides)
    radio_on = radio_sc is not None
    events = args.px4_events or os.environ.get("FLYPEND_PX4_EVENTS") or None
    options = ClientOptions(
        lockstep="off" if radio_on and args.lockstep == "auto" else args.lockstep,
        telemetry_latency_s=telemetry_nominal_s(scenario, radio_sc),
        autopilot=args.autopilot,
        full_thrust_mps2=args.full_thrust,
        duration_s=args.duration,
        disarm_on_exit=args.disarm_on_exit,
        land_on_exit=args.land_on_exit,
        force_disarm=args.force_disarm,
        pose_source=args.pose_source,
        yaw_deg=args.yaw,
        heartbeat_timeout_s=args.heartbeat_timeout,
        px4_events=events,
        signing_key=load_key(args.signing_key) if args.signing_key else None,
        setup_signing=args.setup_signing,
        vehicle_system=args.vehicle_system,
        mocap_system=args.mocap_system,
        vehicle_component=args.vehicle_component,
        wait_s=args.wait,
        log_path=args.log,
        tick_clock=args.tick_clock,
        safety=SafetyLimits(
            fence=args.fence, max_tilt_deg=args.max_tilt, action=args.fence_action or "land"
        ),
        forward_rate_hz=args.forward_pose,
        forward_message=args.forward_message or "odometry",
        forward_frame=args.forward_frame or "frd",
    )
    radio = _open(args.connect, args.baud, options.signing_key, options.vehicle_system)
    if radio_on:
        from flypend.link.transport import RadioTransport

        up, down = radio_sc.uplink, radio_sc.downlink
        radio = RadioTransport(radio, up, down, radio_sc.seed, bypass=_is_mocap)
        print(
            f"[control] client-side radio on {args.connect}, wall clock, seed {radio_sc.seed}: "
            f"uplink {up.latency_s * 1e3:g} ms, {up.loss_rate:g} loss; downlink "
            f"{down.latency_s * 1e3:g} ms, {down.loss_rate:g} loss (motion capture bypasses it); "
            "lockstep off",
            flush=True,
        )
    mocap = None
    recorder = None
    operator = None
    try:
        if args.mocap_source:
            try:
                mocap = _source_transport(args, options, options.signing_key)
            except MocapSourceError as exc:
                print(f"flypend control: {exc}", flush=True)
                return EXIT_CODES["error"]
        elif args.mocap:
            mocap = _open(args.mocap, args.baud, options.signing_key, options.mocap_system)
        stop: list[int] = []
        kill: list[int] = []

        def on_signal(signum, frame):
            if stop:  # a second signal: end now, whatever the exit steps are doing
                raise SystemExit(128 + signum)
            stop.append(signum)

        def on_kill(signum, frame):
            kill.append(signum)

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, on_kill)
        try:
            if sys.stdin is not None and sys.stdin.isatty():
                from flypend.harness.live.operator import TerminalOperator

                operator = TerminalOperator(sys.stdin).start()
            recorder = open_recorder(args.rerun, scenario, say=lambda t: print(t, flush=True))
            client = ControlClient(
                scenario,
                radio,
                mocap,
                options,
                recorder=recorder,
                confirm=None if args.yes or operator is None else operator,
                kill=lambda: bool(kill) or (operator is not None and operator.kill_requested()),
            )
            if mocap is not None and hasattr(mocap, "predict_tip") and args.marker_body is None:
                mocap.predict_tip = client.predicted_tip
            try:
                summary = client.run(lambda: bool(stop))
            except ClientError as exc:
                print(f"flypend control: {exc}", flush=True)
                return EXIT_CODES.get(exc.result, 1)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            if operator is not None:
                operator.close()
    finally:
        radio.close()
        if radio_on:
            from flypend.harness.results import json_text

            print(f"control radio {json_text(radio.stats())}", flush=True)
        if mocap is not None:
            mocap.close()
        if recorder is not None:
            close_recorder(recorder, lambda text: print(text, flush=True))
    return EXIT_CODES.get(str(summary["result"]), 1)


def register(sub: argparse._SubParsersAction) -> None:

    p = sub.add_parser(
        "control",
        help="fly a scenario with the controller against a MAVLink vehicle (SITL, PX4, radio)",
        description="Wait for the vehicle's heartbeat, arm, stream SET_ATTITUDE_TARGET at the "
        "controller's rate, request PX4 OFFBOARD (ArduCopter GUIDED_NOGPS) with the stream "
        "flowing, and fly the scenario with the unchanged controller. The heading the vehicle "
        "has when the stream starts (or --yaw) is held; the controller's frame O has its x "
        "axis along it. Refusals are retried while the autopilot says they are temporary, up "
        "to --wait. Ctrl-C or SIGTERM stops the stream within 0.5 s and runs the exit steps "
        "(--land-on-exit, --disarm-on-exit); a second one ends at once. Before arming it shows "
        "a pre-flight summary (battery, estimator, mode, pose, fence) and, on a terminal with a "
        "vehicle not known to be a simulator, asks to confirm (--yes skips it). The kill key "
        "(k or space, on a terminal) and SIGUSR1 terminate the flight (the motors stop). A "
        "pendulum drop: the vehicle holds its position, then lands.",
        epilog=_EXIT_CODES_EPILOG,
        formatter_class=_ExitCodesHelp,
    )
    p.add_argument(
        "--connect",
        required=True,
        type=mavlink_url,
        metavar="URL",
        help="pymavlink connection: udpout:127.0.0.1:14540, udpin:0.0.0.0:14550, "
        "tcp:127.0.0.1:5760, /dev/ttyUSB0",
    )
    p.add_argument("--baud", type=baud, default=57600, help="serial baud rate (default 57600)")
    p.add_argument(
        "--signing-key", type=key_file, metavar="FILE", help="MAVLink 2 signing key file (32 bytes)"
    )
    p.add_argument(
        "--setup-signing",
        action="store_true",
        help="first install --signing-key on the vehicle (SETUP_SIGNING; ArduPilot, disarmed, "
        "over a link it trusts such as SERIAL0/USB: the key travels in the clear), then fly "
        "signed",
    )
    add_scenario_name_option(p)
    p.add_argument(
        "--lockstep",
        choices=("auto", "on", "off"),
        default="auto",
        help="tick on the vehicle's lockstep barriers; auto: if its heartbeat sets "
        "MAV_MODE_FLAG_HIL_ENABLED (use off for PX4 HITL)",
    )
    p.add_argument(
        "--autopilot",
        choices=("auto", "px4", "ardupilot"),
        default="auto",
        help="offboard mode to request: PX4 OFFBOARD or ArduCopter GUIDED_NOGPS (set "
        "GUID_OPTIONS bit 3 for real thrust); auto: from the vehicle's heartbeat",
    )
    p.add_argument(
        "--pose-source",
        choices=("mocap", "vehicle"),
        default="mocap",
        help="vehicle pose from motion capture (ATT_POS_MOCAP) or from the autopilot's own "
        "estimate (LOCAL_POSITION_NED + ATTITUDE_QUATERNION, asked for at 50 Hz); a pendulum "
        "marker still needs --mocap",
    )
    p.add_argument(
        "--yaw",
        type=Number(-360.0, 360.0, "deg"),
        metavar="DEG",
        help="heading to hold [deg, compass, clockwise from north] (default: the heading when "
        "the stream starts)",
    )
    p.add_argument(
        "--land-on-exit",
        action="store_true",
        help="at the end: command LAND, wait for landed, then disarm",
    )
    p.add_argument(
        "--disarm-on-exit",
        action="store_true",
        help="disarm when the flight ends, once the vehicle reports landed",
    )
    p.add_argument(
        "--force-disarm",
        action="store_true",
        help="allow a disarm while the vehicle is not known to be on the ground (param2 21196)",
    )
    p.add_argument(
        "--full-thrust",
        type=Number(0.0, 1e3, "m/s^2", lo_open=True),
        metavar="MPS2",
        help="thrust/mass at wire thrust 1.0 [m/s^2] (default: the scenario's plant a_max)",
    )
    p.add_argument(
        "--px4-events",
        type=existing_file,
        metavar="FILE",
        help="PX4 event metadata (all_events.json[.xz] of the PX4 build) to show EVENT texts "
        "(default: $FLYPEND_PX4_EVENTS)",
    )
    p.add_argument("--vehicle-system", type=system_id, default=1, help="vehicle MAVLink system id")
    p.add_argument(
        "--mocap-system", type=system_id, default=1, help="mocap sender MAVLink system id"
    )
    p.add_argument(
        "--vehicle-component",
        type=system_id,
        default=1,
        metavar="N",
        help="the autopilot's MAVLink component id (default 1, MAVLink's autopilot): the "
        "vehicle's state only from it; other components are logged, not obeyed",
    )
    p.add_argument(
        "--wait",
        type=seconds,
        default=30.0,
        metavar="S",
        help="wait for the vehicle, and for arming and offboard while refused (s, default 30)",
    )
    p.add_argument(
        "--heartbeat-timeout",
        type=seconds,
        default=3.0,
        metavar="S",
        help="a vehicle silent this long ends the flight as vehicle_lost (s, default 3)",
    )
    p.add_argument(
        "--log",
        type=out_file,
        metavar="CSV",
        help="write one row per controller tick to CSV (whole at its name once the client "
        "ends; until then a hidden .CSV.*.tmp beside it)",
    )
    p.add_argument(
        "--tick-clock",
        choices=("wall", "stamps"),
        default="wall",
        help="tick on the local clock (wall) or once per command period of the motion-capture "
        "stamps (stamps: the simulated time of a physics back-end at any speed-up; "
        "needs --pose-source mocap)",
    )
    lab = p.add_argument_group(
        "the lab: motion-capture systems, the pose in the autopilot's estimator, safety"
    )
    add_mocap_source_options(
        lab,
        mocap_help="flypend's motion-capture stream on a connection of its own (ATT_POS_MOCAP)",
        source_help="a motion-capture system through libmotioncapture (vicon, optitrack, "
        "qualisys, vrpn, mock; pip install 'flypend[mocap]') instead of --mocap",
        up_help="the system's up axis (default: its own; OptiTrack Motive streams y)",
    )
    lab.add_argument(
        "--marker-body",
        type=rigid_body,
        metavar="NAME",
        help="the pendulum's marker as a rigid body on the pole (default: the unlabelled marker "
        "nearest the tip the controller predicts, where the system reports markers)",
    )
    lab.add_argument(
        "--forward-pose",
        type=rate_hz,
        nargs="?",
        const=FORWARD_RATE_HZ,
        metavar="RATE",
        help="send the motion-capture pose to the autopilot's estimator on --connect, at most "
        f"RATE per second (default {FORWARD_RATE_HZ:g} Hz): ODOMETRY in frame LOCAL_FRD "
        "(docs/autopilots/arducopter-mocap.parm, px4-mocap.params)",
    )
    lab.add_argument(
        "--forward-message",
        choices=("odometry", "vision", "mocap"),
        help="the message --forward-pose sends (odometry; vision: VISION_POSITION_ESTIMATE + "
        "VISION_SPEED_ESTIMATE; mocap: ATT_POS_MOCAP, ArduPilot only)",
    )
    lab.add_argument(
        "--forward-frame",
        choices=("frd", "ned"),
        help="ODOMETRY's frame id for --forward-pose (frd: LOCAL_FRD, the default; ned: "
        "LOCAL_NED, PX4 only: for a PX4 without a magnetometer, px4-mocap.params)",
    )
    lab.add_argument(
        "--fence",
        type=fence_box,
        metavar="X0,X1,Y0,Y1,Z0,Z1",
        help="a box in frame O of the pose source [m] (Z0 below the floor): leaving it ends "
        "the flight with LAND (or --fence-action terminate); a vehicle outside it does not arm",
    )
    lab.add_argument(
        "--fence-action",
        choices=("land", "terminate"),
        help="what leaving --fence or passing --max-tilt does: land (MAV_CMD_NAV_LAND, "
        "default) or terminate (MAV_CMD_DO_FLIGHTTERMINATION: the motors stop)",
    )
    lab.add_argument(
        "--max-tilt",
        type=Number(0.0, 180.0, "deg", lo_open=True),
        metavar="DEG",
        help="largest tilt of the vehicle [deg]; beyond it the flight ends as --fence-action",
    )
    lab.add_argument(
        "--yes",
        action="store_true",
        help="no confirmation before arming a vehicle that is not known to be a simulator",
    )
    add_scenario_options(p)
    add_radio_option(p)
    add_rerun_option(p)
    p.set_defaults(func=_control)
