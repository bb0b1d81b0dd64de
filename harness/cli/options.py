"""What several ``flypend`` commands share: argparse value types and the scenario
options (``--duration``, ``--radius``, ``--loss``, ``--latency``, ``--seed``,
``--biases``, ``--set``) with their translation into scenario overrides.

Every option that takes a value has a ``type`` from here (or ``choices``): it refuses a
bad value while the command line is parsed, before any process, socket, FMU or flight
starts, with one line and exit code 2. Each type carries ``bad_values``, inputs it
refuses, and ``example``, one it takes: ``tests/harness/test_harness_cli_values.py`` walks the
argparse tree and tries every option with each of its type's bad values.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import math
import os
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

__all__ = [
    "Number",
    "TURBULENCE",
    "add_air_options",
    "add_link_options",
    "add_radio_option",
    "add_scenario_options",
    "autopilot_port",
    "baud",
    "bit_rate",
    "burst_length",
    "check_url",
    "dask_address",
    "duration",
    "endpoint",
    "existing_dir",
    "existing_file",
    "geo_origin",
    "fence_box",
    "integer_text",
    "key_file",
    "key_value",
    "latency",
    "listen_host",
    "mavlink_url",
    "mocap_source",
    "nonneg",
    "number_list",
    "out_dir",
    "out_file",
    "out_path",
    "outage",
    "port",
    "positive",
    "probability",
    "option_pair",
    "radio_preset",
    "radio_key_value",
    "radio_override",
    "radius",
    "rate_hz",
    "rigid_body",
    "air_overrides",
    "scenario_name",
    "scenario_overrides",
    "seconds",
    "seed",
    "speed_factor",
    "stop_on_signals",
    "stop_reason",
    "system_id",
    "tty_baud",
    "turbulence_list",
    "wind_vector",
    "workers",
]


def _fail(message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(message)


@dataclass(frozen=True)
class Number:
    """A finite number (or integer) in ``[lo, hi]`` (open at ``lo`` / ``hi`` if asked).

    ``text=True`` returns the text itself once it is checked (for options a library
    parses again with its own messages). ``bad_values`` are the non-numbers, NaN, the
    infinities and values just outside the range.
    """

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    text: bool = False
    note: str = ""  # e.g. "0: any free port"
    describe: str = ""  # instead of the range, e.g. "an integer (the library checks its range)"

    @property
    def __name__(self) -> str:  # argparse names a type by it
        return "integer" if self.integer else "number"

    def range_text(self) -> str:
        if self.describe:
            return self.describe
        unit = f" {self.unit}" if self.unit else ""
        note = f" ({self.note})" if self.note else ""
        if self.integer:
            return f"an integer {int(self.lo)}..{int(self.hi)}{unit}{note}"
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"in {left}{self.lo:g}, {self.hi:g}{right}{unit}{note}"

    def __call__(self, text: str) -> Any:
        try:
            value: float = int(text, 10) if self.integer else float(text)
        except ValueError:
            raise _fail(f"must be {self.range_text()}, got {text!r}") from None
        inside = math.isfinite(value) and self.lo <= value <= self.hi
        if (self.lo_open and value == self.lo) or (self.hi_open and value == self.hi):
            inside = False
        if not inside:
            raise _fail(f"must be {self.range_text()}, got {text}")
        return text if self.text else value

    @property
    def example(self) -> str:
        mid = self.lo + 1 if math.isinf(self.hi - self.lo) else (self.lo + self.hi) / 2
        return str(int(mid)) if self.integer else repr(float(mid))

    @property
    def bad_values(self) -> tuple[str, ...]:
        if self.integer:
            return ("x", "", "1.5", "nan", str(int(self.lo) - 1), str(int(self.hi) + 1))
        below = self.lo - max(1.0, abs(self.lo))
        if self.lo_open:
            below = self.lo
        elif self.lo > 0:
            below = self.lo * 1e-3  # tiny but positive (a speed of 1e-300)
        above = self.hi if self.hi_open else self.hi + max(1.0, abs(self.hi))
        return ("x", "", "nan", "inf", "-inf", repr(below), repr(above))


#: Any number > 0 (finite, at most 1e12).
positive = Number(0.0, 1e12, lo_open=True)
#: Any number >= 0 (finite, at most 1e12).
nonneg = Number(0.0, 1e12)
#: A probability in [0, 1).
probability = Number(0.0, 1.0, hi_open=True)
#: A port to listen on (0: any free port).
port = Number(0, 65535, integer=True, note="0: any free port")
#: A duration or time-out [s]: > 0, at most 1e6 s (11.6 days; assumed: no flight is longer).
seconds = Number(0.0, 1e6, "s", lo_open=True)
#: A delay or hold [s] that may be zero, at most 1e6 s.
duration = Number(0.0, 1e6, "s")
#: Simulated seconds per wall second: 1e-3 (1000x slower than real time) to 1e6
#: (assumed bounds: slower is a stall, faster than any plant here can run).
speed_factor = Number(1e-2, 1e6, "x real time")  # from harness.live.physics.MIN_MAX_SPEED
#: An integer, returned as text, whose range the library taking it checks.
integer_text = Number(-(2**63), 2**63 - 1, integer=True, text=True, describe="an integer")
#: A MAVLink system id (0 is the broadcast address, not an id).
system_id = Number(1, 255, integer=True)
#: Worker processes: at least one, at most 1024 (assumed: beyond any machine here).
workers = Number(1, 1024, integer=True)
#: A circle radius [m] (the design refuses radii without an equilibrium).
radius = Number(0.0, 1e3, "m", lo_open=True)
#: A one-way radio latency [s], at most a minute (assumed: beyond any radio).
latency = Number(0.0, 60.0, "s")
#: A base seed (numpy's SeedSequence takes any non-negative integer; 64 bits here).
seed = Number(0, 2**64 - 1, integer=True)


def _marked(bad: tuple[str, ...], example: str) -> Callable[[Callable], Callable]:
    """Give an argparse type function its ``bad_values`` and ``example``."""

    def mark(f: Callable) -> Callable:
        f.bad_values, f.example = bad, example
        return f

    return mark


#: Serial baud rates pyserial and the radios take (50 baud to 20 Mbaud).
baud = Number(50, 20_000_000, integer=True, unit="baud")
#: A rate [Hz] > 0, at most 10 kHz (assumed: above any motion-capture frame rate).
rate_hz = Number(0.0, 1e4, "Hz", lo_open=True)
#: A data rate [bit/s]: at least 1 (below any radio's; LoRa's slowest, SF12 on 7.8 kHz,
#: is about 18 bit/s), at most 1 Tbit/s (assumed: beyond any link).
bit_rate = Number(1.0, 1e12, "bit/s")
#: The mean length of a loss burst [frames], >= 1 (RadioConfig; 1: independent loss).
burst_length = Number(1.0, 1e12, "frames")


@_marked(("x", "", "1.5", "0", "-9600", "57601", "250000"), "57600")
def tty_baud(text: str) -> int:
    """A baud rate a serial device opened by flypend can be set to: a standard termios
    rate (:func:`flypend.link.transport.check_tty_baud`)."""
    from flypend.link.transport import check_tty_baud

    try:
        rate = int(text, 10)
    except ValueError:
        raise _fail(f"must be an integer baud rate, got {text!r}") from None
    try:
        check_tty_baud(rate)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return rate


_OUTAGE_BAD = ("", "5", "5:", ":5", "x:5", "5:5", "6:5", "-1:5", "1:inf", "nan:5", "1:2:3")


@_marked(_OUTAGE_BAD, "1:2.5")
def outage(text: str) -> tuple[float, float]:
    """``FROM:TO``, an interval [s] with ``0 <= FROM < TO``, each a :data:`duration`."""
    a, sep, b = text.partition(":")
    try:
        t0, t1 = duration(a), duration(b)
    except argparse.ArgumentTypeError:
        t0 = t1 = math.nan
    if not sep or not t0 < t1:
        raise _fail(f"give FROM:TO seconds with 0 <= FROM < TO <= 1e6, got {text!r}")
    return (t0, t1)


def number_list(*, integer: bool = False) -> Callable[[str], str]:
    """A comma-separated list of finite numbers (``0,0.001,0.01``), returned as text for
    the library that takes it (its ranges are the library's)."""
    kind = "integers" if integer else "numbers"

    @_marked(("x", "", "1,,2", "nan", "1,inf", "0x10"), "1")
    def number_list(text: str) -> str:
        for t in (t.strip() for t in text.split(",")):
            try:
                v = int(t, 10) if integer else float(t)
            except ValueError:
                raise _fail(f"{t!r} is not a number (give comma-separated {kind})") from None
            if not math.isfinite(v):
                raise _fail(f"{t!r} is not a finite number (give comma-separated {kind})")
        return text

    return number_list


# --- paths -------------------------------------------------------------------------


def _path_type(folder: bool | None, exists: bool | None, what: str) -> Callable[[str], str]:
    """``exists=None``: a path to write (:func:`flypend.harness.results.check_writable`);
    True: one that exists and is readable. ``folder=None``: a file or a folder."""
    bad = ("", "/dev/null/x", "/proc/flypend-x") if exists is None else ("", "/nonexistent-flypend")

    example = "." if folder else (os.devnull if exists is None else __file__)  # a regular file

    @_marked(bad, example)
    def check(text: str) -> str:
        if not text:
            raise _fail(f"give {what}")
        if exists is None:
            from flypend.harness.results import check_writable

            try:
                check_writable(Path(text), folder=folder)
            except ValueError as exc:
                raise _fail(str(exc)) from None
        elif folder and not Path(text).is_dir():
            raise _fail(f"no folder {text}")
        elif not folder and not Path(text).is_file():
            raise _fail(f"no file {text}")
        elif not os.access(text, os.R_OK):
            raise _fail(f"{text} is not readable")
        return text

    check.__name__ = what.replace(" ", "_")
    return check


#: A folder to write results in (created if missing): checked to be creatable.
out_dir = _path_type(True, None, "an output folder")
#: A file to write (its folders created if missing): checked to be creatable.
out_file = _path_type(False, None, "an output file")
#: A file to write, or an existing folder to write it in.
out_path = _path_type(None, None, "an output file or folder")
#: An existing, readable folder.
existing_dir = _path_type(True, True, "an existing folder")
#: An existing, readable file.
existing_file = _path_type(False, True, "an existing file")


@_marked(("", "/nonexistent-flypend", "/dev/null", "/dev/zero", "/"), os.devnull)
def key_file(text: str) -> str:
    """A MAVLink 2 signing key file (32 raw bytes, 64 hex digits or base64; see
    :func:`flypend.link.signing.load_key`), read and checked now."""
    from flypend.link.signing import load_key

    try:
        st = os.stat(text)
    except OSError as exc:
        raise _fail(f"cannot read the key file {text!r} ({exc.strerror})") from None
    if not os.path.isfile(text) or st.st_size > 4096:
        raise _fail(f"{text!r} is not a key file (a regular file of at most 4 KiB)")
    try:
        load_key(text)
    except (OSError, ValueError) as exc:
        raise _fail(str(exc)) from None
    return text


key_file.example = None  # a key file has no universal example


_ORIGIN_BAD = (
    "", "x", "1,2", "1,2,3,4", "nan,0,0", "90,0,0", "-90.5,0,0", "0,181,0", "0,-inf,0",
    "0,0,-2001", "0,0,11001", "0,0,1e5",
)  # fmt: skip


@_marked(_ORIGIN_BAD, "47.397742,8.545594,488")
def geo_origin(text: str) -> Any:
    """``LAT,LON,ALT`` [deg, deg, m AMSL] as a
    :class:`~flypend.harness.nodes.air_sensors.GeoOrigin`, which checks the ranges."""
    from flypend.harness.nodes.air_sensors import GeoOrigin

    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise _fail(f"must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
    try:
        return GeoOrigin(lat, lon, alt)
    except ValueError as exc:
        raise _fail(str(exc)) from None


@_marked(("", "nosuch", "/nonexistent-flypend.toml"), "hover")
def scenario_name(text: str) -> str:
    """A built-in scenario's name or a ``.toml`` file (read when the command starts)."""
    from flypend.harness.scenario import builtin_scenarios

    if Path(text).suffix == ".toml":
        if not Path(text).is_file():
            raise _fail(f"no scenario file {text}")
        return text
    if text not in builtin_scenarios():
        names = ", ".join(builtin_scenarios())
        raise _fail(f"no scenario {text!r}; built-in: {names} (or give a .toml path)")
    return text


@_marked(("", "novalue", "=1", "a..b=1"), "seed=1")
def key_value(text: str) -> str:
    """``KEY=VALUE`` with a dotted KEY and a TOML literal VALUE (the key is checked
    against the scenario when it is loaded)."""
    from flypend.harness.scenario import parse_override

    try:
        parse_override(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


# --- addresses ---------------------------------------------------------------------


@_marked(("", "999.1.1.1", "not a host", "example.com"), "127.0.0.1")
def listen_host(text: str) -> str:
    """An address to listen on: an IPv4 or IPv6 literal, or ``localhost``."""
    if text == "localhost":
        return text
    try:
        ipaddress.ip_address(text)
    except ValueError:
        raise _fail(f"give an IP address to listen on (or localhost), got {text!r}") from None
    return text


def check_url(url: str) -> None:
    """Raise ValueError unless a ``udp*:``/``tcp*:`` connection string has a HOST and a
    PORT in range (1..65535 for a peer, 0..65535 to listen on); others pass
    (:func:`flypend.link.transport.check_connection`)."""
    from flypend.link.transport import check_connection

    check_connection(url)


_URL_BAD = (
    "", "udpout:127.0.0.1:99999", "tcp:127.0.0.1:99999", "tcp:127.0.0.1:0", "udpout:127.0.0.1",
    "udpout::14540", "udpin:0.0.0.0:65536",
)  # fmt: skip


@_marked(_URL_BAD, "udpout:127.0.0.1:14540")
def mavlink_url(text: str) -> str:
    """A pymavlink connection string (``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
    ``udpin:HOST:PORT``, a serial device), its port checked (:func:`check_url`)."""
    if not text:
        raise _fail("give a connection string, e.g. udpout:127.0.0.1:14540")
    try:
        check_url(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


@_marked((*_URL_BAD, "/dev/ttyUSB0", "udp:127.0.0.1:14540", "None"), "tcp:127.0.0.1:5760")
def autopilot_port(text: str) -> str:
    """An autopilot's MAVLink port a relay connects to (``tcp:HOST:PORT``,
    ``udpin:HOST:PORT``, ``udpout:HOST:PORT``; :func:`flypend.link.transport.open_autopilot_port`),
    or ``none``."""
    if text == "none":
        return text
    if not text.startswith(("tcp:", "udpin:", "udpout:")):
        raise _fail(f"give tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT or none, got {text!r}")
    try:
        check_url(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


_ENDPOINT_BAD = (
    "", "udpin:127.0.0.1", "udpout:127.0.0.1:0", "tcp:127.0.0.1:99999", "tcpin::5760",
    "udpout: :14550", "udpin:127.0.0.1:\u00b2", "http://x", "serial:", "ttyUSB0",
)  # fmt: skip


@_marked(_ENDPOINT_BAD, "pty:")
def endpoint(text: str) -> str:
    """An endpoint of ``flypend radio`` (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``
    HOST:PORT, ``pty:``, a serial device), checked by the parser that opens it
    (:func:`flypend.link.transport.check_endpoint`)."""
    from flypend.link.transport import check_endpoint

    try:
        check_endpoint(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


_SOURCE_BAD = ("", "nosuch:10.0.0.2", "optitrack", "optitrack::1510", "optitrack:h:0",
               "optitrack:h:99999", "vicon:a:1:2")  # fmt: skip


@_marked(_SOURCE_BAD, "mock")
def mocap_source(text: str) -> str:
    """A libmotioncapture system ``TYPE:HOST[:PORT]``, checked by
    :func:`flypend.link.mocap.parse_source_spec` (its up axis and options when the
    command starts: they come from other options)."""
    from flypend.link.mocap import parse_source_spec

    try:
        parse_source_spec(text, None, "z")
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


@_marked(("", "  ", "quad\tbody", "quad\n"), "quad")
def rigid_body(text: str) -> str:
    """A rigid body's name in a motion-capture system: not blank, no control
    characters (the name is matched exactly)."""
    if not text.strip() or not text.isprintable():
        raise _fail(
            f"give the rigid body's name as the motion-capture system shows it, got {text!r}"
        )
    return text


@_marked(("", "tcp://127.0.0.1:99999", "tcp://:8786", "ftp://x:1", "127.0.0.1:8786"), "local")
def dask_address(text: str) -> str:
    """``local``, or a Dask scheduler's ``tcp://HOST:PORT`` (or ``tls://``)."""
    if text == "local":
        return text
    parts = urlsplit(text)
    try:
        port_ = parts.port
    except ValueError:
        port_ = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or not port_:
        raise _fail(f"give local or tcp://HOST:PORT with a port 1..65535, got {text!r}")
    return text


def add_link_options(p: argparse.ArgumentParser) -> None:
    """``--burst`` and ``--outage``: the radio's loss bursts and outages, both
    directions, on the vehicle's clock (``flypend sitl``, ``flypend physics``)."""
    p.add_argument(
        "--burst",
        type=burst_length,
        metavar="N",
        help="mean radio loss-burst length [frames] (Gilbert model), both directions",
    )
    p.add_argument(
        "--outage",
        type=outage,
        action="append",
        metavar="FROM:TO",
        help="a radio outage [s of the vehicle's clock], both directions (repeatable)",
    )


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds a scenario."""
    p.add_argument("--duration", type=seconds, metavar="S", help="simulated seconds")
    p.add_argument("--radius", type=radius, metavar="R", help="circle radius [m]")
    p.add_argument("--loss", type=probability, metavar="P", help="radio loss, both directions")
    p.add_argument("--latency", type=latency, metavar="S", help="radio latency [s], both ways")
    p.add_argument("--seed", type=seed, metavar="N", help="base seed of all noise and loss")
    p.add_argument("--biases", action="store_true", help="turn on paper-like sensor biases")
    add_set_option(p, "override any scenario key, e.g. --set uplink.jitter_s=0.005 (repeatable)")


def add_scenario_name_option(p: argparse.ArgumentParser, default: str = "hover") -> None:
    """``--scenario NAME``: hover, circle or a scenario .toml."""
    p.add_argument(
        "--scenario",
        type=scenario_name,
        default=default,
        help=f"hover, circle or a scenario .toml (default {default})",
    )


def add_hand_hold_option(p: argparse.ArgumentParser) -> None:
    """``--hand-hold S``: how long the emulated hand holds the placed pendulum
    (``flypend sitl``, ``flypend physics``)."""
    p.add_argument(
        "--hand-hold",
        type=duration,
        metavar="S",
        help="how long the hand holds the placed pendulum (default the controller's "
        "engage_hold_time + the scenario's hand.release_delay_s + 0.1 s)",
    )


def add_set_option(p: argparse.ArgumentParser, help: str) -> None:  # noqa: A002
    """``--set KEY=VALUE`` (repeatable): a scenario key's override."""
    p.add_argument(
        "--set", action="append", default=[], type=key_value, metavar="KEY=VALUE", help=help
    )


def add_mocap_source_options(
    p: argparse.ArgumentParser | argparse._ArgumentGroup,
    *,
    mocap_help: str,
    source_help: str = "a libmotioncapture system",
    up_help: str = "the system's up axis (default: its own)",
) -> None:
    """The motion-capture input: ``--mocap URL`` (flypend's stream), or ``--mocap-source
    TYPE:HOST[:PORT]`` with ``--body NAME``, ``--mocap-option KEY=VALUE`` and ``--up``
    (a real system through libmotioncapture); ``flypend control`` and ``flypend
    forward-pose``; the help of ``--mocap``, ``--mocap-source`` and ``--up`` is the
    command's."""
    p.add_argument("--mocap", type=mavlink_url, metavar="URL", help=mocap_help)
    p.add_argument(
        "--mocap-source", type=mocap_source, metavar="TYPE:HOST[:PORT]", help=source_help
    )
    p.add_argument(
        "--body", type=rigid_body, metavar="NAME", help="the vehicle's rigid body (--mocap-source)"
    )
    p.add_argument(
        "--mocap-option",
        type=option_pair,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a libmotioncapture option, e.g. interface_ip=... (repeatable)",
    )
    p.add_argument("--up", choices=("z", "y"), help=up_help)


@_marked(("", "sik", "sik-999"), "sik-64")
def radio_preset(text: str) -> str:
    """The name of a radio preset (:mod:`flypend.link.presets`)."""
    from flypend.link.presets import PRESETS

    if text not in PRESETS:
        raise _fail(f"no radio preset {text!r}; known: {', '.join(PRESETS)}")
    return text


def radio_override(text: str) -> tuple[str, str, Any]:
    """``uplink.KEY=VALUE`` or ``downlink.KEY=VALUE`` (KEY a
    :class:`~flypend.link.radio.RadioConfig` field, VALUE a TOML literal) as
    ``(direction, key, value)``; ValueError (one line) otherwise. The value is checked
    by RadioConfig with the others of its direction."""
    from dataclasses import fields

    from flypend.harness.scenario import parse_override
    from flypend.link.radio import RadioConfig

    key, value = parse_override(text)
    direction, _, name = key.partition(".")
    if direction not in ("uplink", "downlink") or not name or "." in name:
        raise ValueError(f"give uplink.KEY=VALUE or downlink.KEY=VALUE, got {text!r}")
    known = [f.name for f in fields(RadioConfig)]
    if name not in known:
        raise ValueError(f"unknown key {name!r} in {text!r}; known: {', '.join(known)}")
    return direction, name, value


@_marked(("", "novalue", "loss_rate=0.1", "sideways.loss_rate=0.1", "uplink.loss=0.1",
          "uplink.loss_rate.x=1", "uplink=1"), "uplink.jitter_s=0.005")  # fmt: skip
def radio_key_value(text: str) -> str:
    """``uplink.KEY=VALUE`` or ``downlink.KEY=VALUE`` (:func:`radio_override`)."""
    try:
        radio_override(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
    return text


def add_radio_option(p: argparse.ArgumentParser) -> None:
    """``--radio PRESET``: a real radio's hardware on both directions (before --loss,
    --latency and --set, which apply on top)."""
    p.add_argument(
        "--radio",
        type=radio_preset,
        metavar="PRESET",
        help="radio hardware preset for both directions: paper, sik-64[-ecc], sik-128[-ecc], "
        "sik-250[-ecc], esp8266 (flypend link presets lists them with their sources)",
    )


def scenario_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """Turn the shared options into dotted scenario overrides, ``--radio`` first,
    ``--set`` last."""
    from flypend.harness.scenario import parse_override

    out: list[tuple[str, object]] = []
    if getattr(args, "radio", None):
        from flypend.link.presets import preset

        p = preset(args.radio)
        out += p.overrides("uplink", "uplink") + p.overrides("downlink", "downlink")
    if args.duration is not None:
        out.append(("duration_s", args.duration))
    if args.radius is not None:
        out.append(("controller.radius", args.radius))
    if args.loss is not None:
        out += [("uplink.loss_rate", args.loss), ("downlink.loss_rate", args.loss)]
    if args.latency is not None:
        out += [("uplink.latency_s", args.latency), ("downlink.latency_s", args.latency)]
    if getattr(args, "burst", None) is not None:
        out += [("uplink.burst_length", args.burst), ("downlink.burst_length", args.burst)]
    if getattr(args, "outage", None):
        windows = [list(w) for w in args.outage]
        out += [("uplink.outages", windows), ("downlink.outages", windows)]
    if args.seed is not None:
        out.append(("seed", args.seed))
    if args.biases:
        out.append(("biases.enabled", True))
    out += air_overrides(args)
    out += [parse_override(text) for text in args.set]
    return out


# --- the air -----------------------------------------------------------------------

#: ``--turbulence`` levels (:data:`flypend.harness.nodes.wind.TURBULENCE_LEVELS`).
TURBULENCE = ("off", "light", "moderate", "severe")
#: Largest wind component ``--wind`` takes [m/s] (assumed: beyond a hurricane's).
WIND_MAX = 100.0


@_marked(("", "3,0", "1,2,3,4", "nan,0,0", "x,0,0", "101,0,0"), "3,0,0")
def wind_vector(text: str) -> tuple[float, float, float]:
    """``VX,VY,VZ``: a wind velocity [m/s] in O (z up), three finite numbers of at most
    :data:`WIND_MAX` each."""
    try:
        vec = tuple(float(t) for t in text.split(","))
    except ValueError:
        vec = ()
    if len(vec) != 3 or not all(math.isfinite(v) and abs(v) <= WIND_MAX for v in vec):
        raise _fail(f"expected VX,VY,VZ [m/s in O, each within +-{WIND_MAX:g}], got {text!r}")
    return vec  # type: ignore[return-value]


@_marked(("", "gale", "light,,off", "light,gale"), "off,light")
def turbulence_list(text: str) -> str:
    """A comma-separated list of :data:`TURBULENCE` levels (a sweep's axis), as text."""
    for t in (t.strip() for t in text.split(",")):
        if t not in TURBULENCE:
            raise _fail(f"{t!r} is not a turbulence level ({', '.join(TURBULENCE)})")
    return text


def add_air_options(p: argparse.ArgumentParser) -> None:
    """``--wind`` and ``--turbulence``, for the commands that run the plant."""
    p.add_argument(
        "--wind",
        type=wind_vector,
        metavar="VX,VY,VZ",
        help="steady wind [m/s] in O (z up); turns the FMU's air on (0,0,0: still air, drag on)",
    )
    p.add_argument(
        "--turbulence",
        choices=TURBULENCE,
        help="Dryden turbulence level (MIL-F-8785C low altitude); turns the air on",
    )


def air_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """``--wind`` and ``--turbulence`` as ``[wind]`` overrides (none if not given)."""
    out: list[tuple[str, object]] = []
    if getattr(args, "wind", None) is not None:
        out.append(("wind.velocity_mps", list(args.wind)))
    if getattr(args, "turbulence", None) is not None:
        out.append(("wind.turbulence", args.turbulence))
    return out


@_marked(("", "novalue", "=1"), "interface_ip=127.0.0.1")
def option_pair(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` (a non-empty key, any value text) as a pair (a library's option)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise _fail(f"must be KEY=VALUE, got {text!r}")
    return key.strip(), value


@contextlib.contextmanager
def stop_on_signals() -> Iterator[list[int]]:
    """SIGINT and SIGTERM append their number to the yielded list instead of ending the
    process (a server's loop polls it and ends cleanly, writing its results); the old
    handlers are back on exit."""
    stop: list[int] = []

    def _on_signal(signum: int, frame: object) -> None:
        stop.append(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def stop_reason(stop: list[int]) -> str:
    """Why a server loop ended: the first signal of :func:`stop_on_signals`, or its
    duration."""
    return f"signal {signal.Signals(stop[0]).name}" if stop else "duration reached"


# --- the lab: motion-capture systems and the safety fence (flypend control) ------------

_FENCE_BAD = ("", "x", "0,1,0,1,0", "0,1,0,1,0,1,2", "1,0,0,1,0,1", "0,1,0,1,0,0",
              "0,1,0,1,0,inf", "nan,1,0,1,0,1", "0,,0,1,0,1")  # fmt: skip


@_marked(_FENCE_BAD, "-1,1,-1,1,-0.5,2")
def fence_box(text: str) -> Any:
    """``X0,X1,Y0,Y1,Z0,Z1`` [m, frame O of the pose source], each lower bound below its
    upper one, as a :class:`flypend.harness.nodes.safety.Fence`."""
    from flypend.harness.nodes.safety import Fence

    try:
        return Fence.parse(text)
    except ValueError as exc:
        raise _fail(str(exc)) from None
