"""``flypend control``: the controller against a MAVLink vehicle (see
:mod:`flypend.harness.control_client`)."""

from __future__ import annotations

import argparse
import signal

from flypend.harness.cmd_run import _positive

__all__ = ["register"]


def _open(url: str, baud: int, key: bytes | None = None):
    from flypend.link.transport import MavutilTransport

    try:
        return MavutilTransport.open(url, baud=baud, signing_key=key)
    except Exception as exc:  # mavutil raises many kinds for a bad string or device
        raise ValueError(f"cannot open {url!r}: {exc}") from None


def _control(args: argparse.Namespace) -> int:
    from flypend.harness.cmd_run import scenario_overrides
    from flypend.harness.control_client import ClientError, ClientOptions, ControlClient
    from flypend.harness.scenario import load_scenario
    from flypend.link.signing import load_key

    overrides = scenario_overrides(args)
    scenario = load_scenario(args.scenario, overrides)
    options = ClientOptions(
        lockstep=args.lockstep,
        autopilot=args.autopilot,
        full_thrust_mps2=args.full_thrust,
        duration_s=args.duration,
        disarm_on_exit=args.disarm_on_exit,
        signing_key=load_key(args.signing_key) if args.signing_key else None,
        vehicle_system=args.vehicle_system,
        mocap_system=args.mocap_system,
        wait_s=args.wait,
        log_path=args.log,
    )
    radio = _open(args.connect, args.baud, options.signing_key)
    mocap = None
    try:
        mocap = _open(args.mocap, args.baud, options.signing_key) if args.mocap else None
        stop = []
        old = {
            s: signal.signal(s, lambda signum, frame: stop.append(signum))
            for s in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            client = ControlClient(scenario, radio, mocap, options)
            try:
                summary = client.run(lambda: bool(stop))
            except ClientError as exc:
                print(f"flypend control: {exc}", flush=True)
                return 1
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    finally:
        radio.close()
        if mocap is not None:
            mocap.close()
    return 0 if summary["result"] in ("flight complete", "interrupted") else 1


def register(sub: argparse._SubParsersAction) -> None:
    from flypend.harness.cmd_run import add_scenario_options

    p = sub.add_parser(
        "control",
        help="fly a scenario with the controller against a MAVLink vehicle (SITL, PX4, radio)",
        description="Wait for the vehicle's heartbeat, arm, stream SET_ATTITUDE_TARGET at the "
        "controller's rate, request PX4 OFFBOARD with the stream flowing, and fly the scenario "
        "with the unchanged controller. Ctrl-C stops the stream (the vehicle's offboard-loss "
        "failsafe takes over); --disarm-on-exit also disarms.",
    )
    p.add_argument(
        "--connect",
        required=True,
        type=_url,
        metavar="URL",
        help="pymavlink connection: udpout:127.0.0.1:14540, udpin:0.0.0.0:14550, "
        "tcp:127.0.0.1:5760, /dev/ttyUSB0",
    )
    p.add_argument("--mocap", type=_url, metavar="URL", help="separate motion-capture connection")
    p.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (32 bytes)")
    p.add_argument(
        "--scenario", default="hover", help="hover, circle or a scenario .toml (default hover)"
    )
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
    p.add_argument("--disarm-on-exit", action="store_true", help="disarm when the flight ends")
    p.add_argument(
        "--full-thrust",
        type=_positive,
        metavar="MPS2",
        help="thrust/mass at wire thrust 1.0 [m/s^2] (default: the scenario's plant a_max)",
    )
    p.add_argument("--vehicle-system", type=int, default=1, help="vehicle MAVLink system id")
    p.add_argument("--mocap-system", type=int, default=1, help="mocap sender MAVLink system id")
    p.add_argument(
        "--wait", type=_positive, default=30.0, metavar="S", help="wait for the vehicle (s)"
    )
    p.add_argument("--log", metavar="CSV", help="write one row per controller tick to CSV")
    add_scenario_options(p)
    p.set_defaults(func=_control)


#: mavutil connection prefixes followed by HOST:PORT; True where HOST:PORT is a peer.
_HOST_PORT = {
    "udpin:": False, "udp:": False, "tcpin:": False,
    "udpout:": True, "udpbcast:": True, "tcp:": True,
}  # fmt: skip


def check_url(url: str) -> None:
    """Raise ValueError unless a ``udp*:``/``tcp*:`` connection string has a HOST and a
    PORT in range (1..65535 for a peer, 0..65535 to listen on); others pass."""
    prefix = next((p for p in _HOST_PORT if url.startswith(p)), None)
    if prefix is None:
        return
    host, sep, port = url[len(prefix) :].rpartition(":")
    low = 1 if _HOST_PORT[prefix] else 0
    if not sep or not port.isdigit() or not low <= int(port) <= 65535:
        raise ValueError(f"give {prefix}HOST:PORT with a port {low}..65535, got {url!r}")
    if _HOST_PORT[prefix] and not host:
        raise ValueError(f"give {prefix}HOST:PORT with a host, got {url!r}")


def _url(text: str) -> str:
    try:
        check_url(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text
