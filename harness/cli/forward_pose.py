"""``flypend forward-pose``: the motion-capture pose into the autopilot's estimator, as a
process of its own (see :mod:`flypend.harness.live.forward_pose`)."""

from __future__ import annotations

import argparse
import sys

from flypend.harness.cli.options import (
    add_mocap_source_options,
    baud,
    geo_origin,
    key_file,
    mavlink_url,
    rate_hz,
    seconds,
    system_id,
)

__all__ = ["register"]


def _forward(args: argparse.Namespace) -> int:
    from flypend.harness.cli.options import stop_on_signals
    from flypend.harness.core.wiring import signing_config
    from flypend.harness.live.forward_pose import (
        FORWARD_EXIT_CODES,
        ForwardError,
        ForwardOptions,
        PoseForwarder,
        open_input,
    )
    from flypend.link import external_nav as xn
    from flypend.link.codec import LinkEnd
    from flypend.link.mocap import MocapSourceError
    from flypend.link.signing import load_key
    from flypend.link.transport import MavutilTransport

    kw = {} if args.origin is None else {"origin": args.origin}
    options = ForwardOptions(
        autopilot=args.autopilot,
        rate_hz=args.rate,
        message=args.message,
        frame=args.frame,
        max_age_s=args.max_age,
        system_id=args.system,
        **kw,
    )
    key = load_key(args.signing_key) if args.signing_key else None
    name = "flypend forward-pose"
    try:
        poses = open_input(
            mocap_url=args.mocap,
            source=args.mocap_source,
            body=args.body,
            mocap_system=args.mocap_system,
            system_id=args.system,
            signing_key=key,
            source_options=dict(args.mocap_option) or None,
            up=args.up,
            connect_timeout_s=min(args.wait, 10.0),
        )
    except MocapSourceError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return FORWARD_EXIT_CODES["error"]
    try:
        try:
            tx = MavutilTransport.open(args.connect, baud=args.baud, signing_key=key)
        except Exception as exc:  # mavutil raises many kinds for a bad string or device
            raise ValueError(f"cannot open {args.connect!r}: {exc}") from None
        end = LinkEnd.mocap(
            system_id=args.system,
            component_id=xn.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
            peer_system=args.system,
            signing=signing_config(key, 5),
            framing=tx.framing,
        )
        fwd = PoseForwarder(poses, tx, end, options)
        try:
            with stop_on_signals() as stop:
                fwd.run(lambda: bool(stop), args.wait, args.duration or float("inf"))
        except (ForwardError, MocapSourceError) as exc:
            result = getattr(exc, "result", "error")
            print(f"{name}: error: {exc}", file=sys.stderr)
            return FORWARD_EXIT_CODES[result]
        finally:
            tx.close()
    finally:
        poses.close()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "forward-pose",
        help="forward the motion-capture pose to the autopilot's estimator",
        description="Read vehicle poses (flypend's motion-capture stream from --mocap URL, "
        "or a real system with --mocap-source TYPE:HOST --body NAME) and send the newest to "
        "the autopilot at --rate, as ODOMETRY (frame LOCAL_FRD, velocity in body FRD), "
        "VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE, or ATT_POS_MOCAP; for ArduPilot "
        "also its EKF origin. A process of its own, so that the pose keeps flowing when the "
        "controller stops. Parameters: docs/autopilots/arducopter-mocap.parm, px4-mocap.params.",
        epilog="exit codes: 0 stopped (SIGINT, SIGTERM, --duration); 1 error (source "
        "unreachable, autopilot link failed); 2 usage or bad value; 5 no pose within --wait",
    )
    p.add_argument(
        "--connect",
        required=True,
        type=mavlink_url,
        metavar="URL",
        help="the autopilot's connection",
    )
    p.add_argument("--autopilot", required=True, choices=("ardupilot", "px4"))
    p.add_argument("--baud", type=baud, default=57600, help="serial baud rate (57600)")
    add_mocap_source_options(p, mocap_help="flypend's mocap stream (ATT_POS_MOCAP)")
    p.add_argument("--rate", type=rate_hz, default=50.0, metavar="HZ", help="poses/s (50)")
    p.add_argument("--message", choices=("odometry", "vision", "mocap"), default="odometry")
    p.add_argument("--frame", choices=("frd", "ned"), default="frd", help="ODOMETRY frame id")
    p.add_argument(
        "--max-age", type=seconds, default=0.1, metavar="S", help="oldest pose sent (0.1 s)"
    )
    p.add_argument("--origin", type=geo_origin, metavar="LAT,LON,ALT", help="ArduPilot EKF origin")
    p.add_argument("--system", type=system_id, default=1, help="the vehicle's system id (1)")
    p.add_argument(
        "--mocap-system", type=system_id, default=1, help="the mocap stream's system (1)"
    )
    p.add_argument("--signing-key", type=key_file, metavar="FILE", help="MAVLink 2 signing key")
    p.add_argument("--wait", type=seconds, default=30.0, metavar="S", help="first pose wait")
    p.add_argument("--duration", type=seconds, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_forward)
