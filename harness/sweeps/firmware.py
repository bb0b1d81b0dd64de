"""Sweeps with real firmware: each run is one whole flight of ArduCopter or PX4 SITL on the
FMU (``flypend sweep --vehicle ardupilot|px4``).

A run is three programs, as a user would start them by hand (README, "Real autopilots
in the loop"): ``flypend physics`` (the FMU as the autopilot's physics), the autopilot
binary, and ``flypend control`` (the paper's controller, flying it from motion
capture). :mod:`flypend.harness.sweeps.launch` starts them in a private network
namespace (or on a port block of their own) and supervises them; this module says what
to start (:func:`flight_commands`), with which options (:class:`Firmware`,
:class:`Flight`), and what the run's files mean (:func:`verdict`).

What a run is
-------------
The sweep's scenario is flown after a take-off. The autopilot boots, its estimator
settles, the client arms it and enters GUIDED_NOGPS (ArduCopter) or OFFBOARD (PX4),
takes off to the set point, and after a steady hover the physics' hand places the
pendulum. From the engagement on, the flight is the co-simulation's: the circle starts
as long after the engagement as in the scenario (``controller.circle_delay``), and the
client flies on for the scenario's time after the engagement. Its ``--duration`` counts
from the mode change, so it is that time plus :data:`TAKEOFF_ALLOWANCE_S` (take-off,
steady hover, hand), measured here.

Outcomes (the ``outcome`` column, :data:`OUTCOMES`)
---------------------------------------------------
Only a ``flown`` run counts towards the success rate: the autopilot was in offboard and
the controller flew. The others are recorded with their ``reason`` (the autopilot's
refusal text, the error line) and counted per cell, and never count as a controller
failure: the autopilot never armed, never took the offboard mode, the physics never
heard it, it exited by itself, the run timed out, or a flypend program failed.

A flown run succeeded (``balanced``) if the client flew its whole ``--duration``
("flight complete"), balancing engaged (and the circle started, on a circle), the
controller never saw a drop, and the FMU's pendulum never dropped up to the
client's last tick (its simulated time: ground time + the first pose stamp).

Units: seconds of simulated time unless a name says ``wall``; angles in degrees.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from flypend.harness.sweeps.store import FIRMWARE_COLUMNS, SweepError

__all__ = [
    "AUTOPILOT_PARAMS_DIR",
    "BINARY_ENV",
    "DEFAULT_SPEEDUP",
    "FIRMWARE_COLUMNS",
    "FIRMWARE_VEHICLES",
    "OUTCOMES",
    "TAKEOFF_ALLOWANCE_S",
    "VEHICLES",
    "Firmware",
    "Flight",
    "Ports",
    "Proc",
    "find_firmware",
    "flight_commands",
    "flight_for",
    "toml_literal",
    "verdict",
]

#: What ``--vehicle`` takes: flypend's own co-simulated vehicle, or a real autopilot.
VEHICLES = ("sitl", "ardupilot", "px4")
FIRMWARE_VEHICLES = ("ardupilot", "px4")
#: Where each binary is found when no path is given.
BINARY_ENV = {"ardupilot": "FLYPEND_ARDUCOPTER", "px4": "FLYPEND_PX4"}
#: ArduCopter's ``--speedup`` (ArduPilot paces itself) and PX4's pace (``flypend physics
#: --max-speed``) by default. ArduCopter: the JSON back-end's lockstep holds the flight
#: at any speed-up, and the exchange of one frame per physics step, not the speed-up,
#: bounds the pace on two loaded cores (1.3-1.6x real time at --speedup 8 and 16 with
#: 1200 Hz frames, 1.9-2.0x with the sweep's 800 Hz, docs/autopilots/arducopter-sweep.parm);
#: 8 is the largest that balanced in every flight of the README's measurements, and
#: measured ArduCopter held up to 16. PX4: real time, as its e2e test and the README's
#: measurements fly it (unpaced it runs at 2-4x here and its estimator's clock falls
#: behind in spells).
DEFAULT_SPEEDUP = {"ardupilot": 8.0, "px4": 1.0}
#: Simulated time from the offboard mode change to the engagement that a run allows
#: for [s]: take-off to the set point, the physics' 2 s steady hover, the hand's hold.
#: Measured here: ArduCopter 8.3-8.5 s (12 flights, --speedup 8 and 16, one to four at
#: once), PX4 4.7 s. The client's --duration is this plus the scenario's time after
#: the engagement; a later engagement shortens the flight after it (``balanced_s``).
TAKEOFF_ALLOWANCE_S = {"ardupilot": 9.0, "px4": 5.5}
#: The client's ``--wait`` [s, wall]: for the vehicle's heartbeat and pose, then for
#: arming and the mode change while they are refused. Assumed: ArduCopter's estimator
#: settles in about 5 s of simulated time, PX4's GPS in about 10 s.
WAIT_S = 60.0
#: The client's ``--heartbeat-timeout`` [s, wall]. The autopilot sends its HEARTBEAT
#: once a second of simulated time, and the client times it on the wall clock: on a
#: loaded machine the simulation ran at 0.3x real time in spells (measured here, four
#: flights at once at load 15), which makes the default 3 s end flights that were
#: fine. 10 s of wall time is 3 s of simulated time at 0.3x.
HEARTBEAT_TIMEOUT_S = 10.0
#: Version of what a run is (the programs, their options, the verdict): in the manifest,
#: so that a sweep is resumed only with runs of the same kind. 2: the command link
#: crosses the physics' radio (1: the radio axes acted on the motion capture).
FLIGHT_PROTOCOL = 2
#: The link the sweep's radio axes act on: the ground's command link, which ``flypend
#: physics`` carries to the autopilot's MAVLink port through its radio model on
#: simulated time (``uplink.*``, ``downlink.*``); the motion capture keeps its own
#: ``mocap.link.*``.
RADIO_ON = "command"
#: The folder of flypend's parameter files for the autopilots.
#: A source checkout's docs/autopilots, or the copy an installed package carries
#: (``flypend/autopilots``, pyproject.toml's package data).
_ROOT = Path(__file__).resolve().parents[2]
AUTOPILOT_PARAMS_DIR = next(
    (d for d in (_ROOT / "docs" / "autopilots", _ROOT / "autopilots") if d.is_dir()),
    _ROOT / "docs" / "autopilots",
)
_ARDUCOPTER_PARAMS = ("arducopter-flypend.parm", "arducopter-json.parm", "arducopter-sweep.parm")
_PX4_PARAMS = ("px4-iris.params", "px4-sweep.params")
#: flypend's PX4 start-up files, put on PX4's PATH ahead of the build's own (its rcS
#: sources ``px4-rc.mavlink`` from PATH): only the offboard link is started.
_PX4_SCRIPTS = ("px4-rc.mavlink",)

#: Run outcomes: only ``flown`` runs count towards the success rate.
OUTCOMES: dict[str, str] = {
    "flown": "the autopilot was in offboard and the controller flew",
    "no_physics": "the physics never heard the autopilot (no servo frame, no HIL connection)",
    "no_vehicle": "the client heard no heartbeat or pose of the vehicle within --wait",
    "not_armed": "the autopilot did not arm within --wait (its refusal is the reason)",
    "no_offboard": "armed, but GUIDED_NOGPS / OFFBOARD was not entered within --wait",
    "autopilot_exited": "the autopilot process ended by itself during the run",
    "timeout": "the run did not end within its time-out (the processes were killed)",
    "error": "a flypend program failed (its last line is the reason)",
}
#: Client results that mean the vehicle's own logic ended the flight.
_FAILSAFE_RESULTS = frozenset({"left_offboard", "vehicle_lost", "grounded"})
_REASON_CHARS = 300


# --- the firmware ----------------------------------------------------------------------


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Firmware:
    """An autopilot build and how the sweep runs it.

    Attributes
    ----------
    vehicle : {"ardupilot", "px4"}
    binary : Path
        ArduCopter's SITL binary, or PX4's ``run-px4.sh`` (its ``bin/px4`` beside it).
    speedup : float
        ArduCopter ``--speedup``; PX4: the physics' ``--max-speed`` [x real time].
    params : tuple of Path
        Parameter files in load order: ArduCopter ``--defaults`` (ArduPilot's
        ``copter.parm`` first); PX4 ``NAME VALUE`` files set as ``PX4_PARAM_*``.
    digest : str
        SHA-256 of the binary (PX4: of ``bin/px4``): a worker checks it runs the same.
    scripts : tuple of Path
        PX4: start-up files a run puts on PX4's PATH ahead of the build's
        ``etc/init.d-posix`` (:data:`_PX4_SCRIPTS`); ArduCopter: none.
    """

    vehicle: str
    binary: Path
    speedup: float
    params: tuple[Path, ...]
    digest: str
    scripts: tuple[Path, ...] = ()

    def __post_init__(self) -> None:
        if self.vehicle not in FIRMWARE_VEHICLES:
            raise SweepError(f"`vehicle` {self.vehicle!r} is not a real autopilot")
        s = self.speedup
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.01 <= s <= 1000:
            raise SweepError(f"`speedup` must be in [0.01, 1000], got {s!r}")

    @property
    def executable(self) -> Path:
        """The file whose digest is :attr:`digest` (PX4: ``bin/px4``)."""
        return self.binary.parent / "bin" / "px4" if self.vehicle == "px4" else self.binary

    def manifest(self) -> dict[str, Any]:
        """What of the firmware and of a run's protocol decides the results (paths do
        not: a Dask worker may hold the same build elsewhere)."""
        out = {
            "vehicle": self.vehicle,
            "speedup": float(self.speedup),
            "binary_sha256": self.digest,
            "params": {p.name: _sha256(p) for p in self.params},
            "protocol": FLIGHT_PROTOCOL,
            "radio_on": RADIO_ON,
            "takeoff_allowance_s": TAKEOFF_ALLOWANCE_S[self.vehicle],
            "wait_s": WAIT_S,
            "heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S,
        }
        if self.scripts:  # (an ArduCopter sweep's manifest as before)
            out["scripts"] = {p.name: _sha256(p) for p in self.scripts}
        return out

    def check(self) -> None:
        """Raise :class:`SweepError` unless the binary is here and the one of the manifest."""
        exe = self.executable
        if not exe.is_file() or not os.access(exe, os.X_OK):
            raise SweepError(f"`{_FLAG[self.vehicle]}`: no executable {exe} on this machine")
        if _sha256(exe) != self.digest:
            raise SweepError(
                f"`{_FLAG[self.vehicle]}`: {exe} is another build than the sweep's "
                f"(SHA-256 {self.digest[:12]}...)"
            )
        for p in self.params:
            if not p.is_file():
                raise SweepError(f"no parameter file {p} on this machine")
        for p in self.scripts:
            if not p.is_file():
                raise SweepError(f"no start-up file {p} on this machine")


#: The library's parameter names for the binaries (the CLI maps them to its options).
_FLAG = {"ardupilot": "arducopter", "px4": "px4"}


def find_firmware(
    vehicle: str,
    binary: str | os.PathLike | None = None,
    *,
    speedup: float | None = None,
    params_dir: str | os.PathLike | None = None,
) -> Firmware:
    """The :class:`Firmware` of ``vehicle`` from a path, its environment variable
    (:data:`BINARY_ENV`) or PATH.

    Parameters
    ----------
    vehicle : {"ardupilot", "px4"}
    binary : path, optional
        ArduCopter's SITL binary, or PX4's ``run-px4.sh`` (or the folder holding it).
    speedup : float, optional
        Default :data:`DEFAULT_SPEEDUP`.
    params_dir : path, optional
        flypend's autopilot parameter files (default :data:`AUTOPILOT_PARAMS_DIR`).
        ArduCopter's own ``copter.parm`` is beside the binary, or at
        ``FLYPEND_ARDUCOPTER_PARM``.

    Raises
    ------
    SweepError
        One line naming what is missing and where it was looked for.
    """
    if vehicle not in FIRMWARE_VEHICLES:
        raise SweepError(f"`vehicle` must be one of {', '.join(VEHICLES)}, got {vehicle!r}")
    flag, env = _FLAG[vehicle], BINARY_ENV[vehicle]
    name = "ArduCopter SITL binary" if vehicle == "ardupilot" else "PX4 SITL (run-px4.sh)"
    text = str(binary) if binary is not None else os.environ.get(env)
    found = text or shutil.which("arducopter" if vehicle == "ardupilot" else "run-px4.sh")
    if not found:
        raise SweepError(f"`{flag}`: no {name}: give it, or set {env}")
    path = Path(found)
    if vehicle == "px4" and path.is_dir():
        cands = (path / "run-px4.sh", path.parent / "run-px4.sh")
        path = next((c for c in cands if c.is_file()), path)
    if not path.is_file() or not os.access(path, os.X_OK):
        where = "given" if binary is not None else (f"from {env}" if text else "on PATH")
        raise SweepError(f"`{flag}`: {path} ({where}) is not an executable {name}")
    path = path.resolve()
    pdir = Path(params_dir) if params_dir is not None else AUTOPILOT_PARAMS_DIR
    own = _ARDUCOPTER_PARAMS if vehicle == "ardupilot" else _PX4_PARAMS
    params = [pdir / n for n in own]
    scripts = [pdir / n for n in _PX4_SCRIPTS] if vehicle == "px4" else []
    if vehicle == "ardupilot":
        copter = Path(os.environ.get("FLYPEND_ARDUCOPTER_PARM") or path.with_name("copter.parm"))
        if not copter.is_file():
            raise SweepError(
                f"`{flag}`: no copter.parm (ArduPilot's default SITL parameters) beside "
                f"{path}: set FLYPEND_ARDUCOPTER_PARM"
            )
        params.insert(0, copter.resolve())
    missing = [p for p in (*params, *scripts) if not p.is_file()]
    if missing:
        raise SweepError(
            f"`autopilot_params`: no {missing[0].name} in {missing[0].parent} (flypend's "
            "docs/autopilots: a source checkout's, or flypend/autopilots when installed)"
        )
    fw = Firmware(
        vehicle,
        path,
        DEFAULT_SPEEDUP[vehicle] if speedup is None else speedup,
        tuple(p.resolve() for p in params),
        "",
        tuple(p.resolve() for p in scripts),
    )
    exe = fw.executable
    if not exe.is_file():
        raise SweepError(f"`{flag}`: no {exe} beside {path}")
    return replace(fw, digest=_sha256(exe))


# --- one run ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Flight:
    """One real-firmware run: what the three programs are given.

    Attributes
    ----------
    firmware : Firmware
    scenario : str
        Built-in scenario name or ``.toml`` path.
    physics_overrides : tuple of (str, value)
        Scenario overrides for ``flypend physics`` (the cell's radio, the seed).
    control_overrides : tuple of (str, value)
        Scenario overrides for ``flypend control`` (the controller's keys only).
    seed : int
        The run's seed (:func:`flypend.harness.sweeps.config.run_seed`).
    flight_s : float
        The client's ``--duration``: from the mode change to the end [s].
    timeout_s : float
        Wall time after which the run is killed and recorded as ``timeout`` [s].
    circle : bool
        The scenario moves (circle or trajectory): success needs its switch.
    signing : bool
        Sign every MAVLink frame of the ground's links with a key made for the run
        (ArduCopter: installed with ``--setup-signing``).
    wait_s : float
        The client's ``--wait`` [s, wall] (:data:`WAIT_S`).
    """

    firmware: Firmware
    scenario: str
    physics_overrides: tuple[tuple[str, Any], ...]
    control_overrides: tuple[tuple[str, Any], ...]
    seed: int
    flight_s: float
    timeout_s: float
    circle: bool = False
    signing: bool = False
    wait_s: float = WAIT_S


#: Scenario tables ``flypend control`` reads; every other key is the physics' alone.
_CONTROL_KEYS = ("controller.", "name", "duration_s", "plant.a_max")


def flight_for(
    firmware: Firmware,
    scenario: str,
    base,  # noqa: ANN001  (flypend.harness.scenario.Scenario, the sweep's base)
    overrides: Sequence[tuple[str, Any]],
    seed: int,
    *,
    timeout_s: float | None = None,
    signing: bool = False,
    wait_s: float = WAIT_S,
) -> Flight:
    """The :class:`Flight` of one run: the base scenario ``base`` with the run's
    ``overrides`` (the sweep's and the cell's; see the module doc for the timeline).

    The radio keys (``uplink.*``, ``downlink.*``) go to the physics, which carries the
    command link; the client gets the controller's keys only (with any other key it
    would put a radio of its own on its side).
    """
    sc = base.controller
    moving = sc.scenario in ("circle", "trajectory")
    engage = base.earliest_engage_s
    extra: list[tuple[str, Any]] = []
    if moving:
        extra.append(("controller.circle_delay", max(sc.circle_start - engage, 0.0)))
    after = max(base.duration_s - engage, 0.0)
    flight_s = TAKEOFF_ALLOWANCE_S[firmware.vehicle] + after
    overrides = _writable(scenario, overrides)
    # all of them: the radio's uplink.* and downlink.* act on the command link it carries
    phys = tuple(overrides) + (("seed", int(seed)),)
    ctrl = tuple(o for o in overrides if o[0].startswith(_CONTROL_KEYS)) + tuple(extra)
    if timeout_s is None:
        timeout_s = default_timeout_s(firmware, flight_s)
    return Flight(
        firmware, scenario, phys, ctrl, int(seed), flight_s, timeout_s, moving, signing, wait_s
    )


def default_timeout_s(firmware: Firmware, flight_s: float) -> float:
    """A run's wall-time limit [s]: 90 s for start-up, boot and the waits, plus the
    simulated flight (the boot's ~15 s included) at a quarter of real time or the
    pace asked, whichever is slower (assumed: a loaded machine)."""
    pace = min(0.25, firmware.speedup)
    return 90.0 + (flight_s + 15.0) / pace


def _writable(scenario: str, overrides: Sequence[tuple[str, Any]]) -> list[tuple[str, Any]]:
    """``overrides`` as ``--set`` can carry them. TOML has no null: a None (a radio
    preset's "no limit", e.g. ``uplink.bandwidth_bps``) is left out where the scenario
    file's own value is None too (the same run).

    Raises
    ------
    SweepError
        For a None over a value the scenario file sets (no ``--set`` turns it off).
    """
    from flypend.harness.scenario import load_scenario

    plain = None
    out = []
    for key, value in overrides:
        if value is not None:
            out.append((key, value))
            continue
        if plain is None:
            plain = load_scenario(scenario)
        here: Any = plain
        for part in key.split("."):
            here = getattr(here, part, None)
        if here is not None:
            raise SweepError(
                f"{key}: None (off) over the scenario's {here!r}: a real-firmware run's "
                "programs take overrides as --set KEY=TOML, which has no null"
            )
    return out


def toml_literal(value: Any) -> str:
    """``value`` as the TOML literal ``--set KEY=VALUE`` takes (floats exactly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    raise SweepError(f"cannot pass {value!r} to --set")


# --- the programs ----------------------------------------------------------------------


@dataclass(frozen=True)
class Ports:
    """The ports and autopilot instance of one run.

    In a private network namespace (``netns``) every run has the autopilots' usual
    ports and ArduCopter instance 0; PX4 still takes an instance of its own
    (``slot``): its socket ``/tmp/px4-sock-N`` is outside any network namespace.
    Without one, slot N is a block: ArduCopter ``-I N`` (its ports + 10 N), PX4
    ``-i N`` (+ N), flypend's own ports at 24660 + 10 N.
    """

    slot: int
    netns: bool

    @property
    def instance(self) -> int:
        """ArduCopter ``-I``, PX4 ``-i``."""
        return self.slot

    def arducopter_instance(self) -> int:
        return 0 if self.netns else self.slot

    @property
    def serial0(self) -> int:
        return 5760 + 10 * self.arducopter_instance()

    @property
    def json(self) -> int:
        return 9002 + 10 * self.arducopter_instance()

    @property
    def mocap(self) -> int:
        return 14660 if self.netns else 24660 + 10 * self.slot

    @property
    def radio(self) -> int:
        """The physics' radio port, where the client's command link enters."""
        return 14550 if self.netns else 24661 + 10 * self.slot

    @property
    def px4_radio(self) -> int:
        """The radio port of a PX4 run: in a network namespace not 14550, where the
        build's own ground-station link sends its whole stream by itself (about 360
        datagrams a simulated second); a sweep's PX4 starts without that link
        (:data:`_PX4_SCRIPTS`), and the port stays clear of it either way."""
        return 14650 if self.netns else self.radio

    @property
    def px4_sim(self) -> int:
        return 4560 + self.slot

    @property
    def px4_offboard(self) -> int:
        return 14540 + self.slot

    def arducopter_block(self) -> tuple[tuple[str, int], ...]:
        """Every port an ArduCopter instance and the run's flypend programs bind
        (``(proto, port)``): serial 0-3, the RC input and the JSON pair, the mocap."""
        i = 10 * self.arducopter_instance()
        tcp = [("tcp", 5760 + i + k) for k in range(4)]
        udp = [("udp", p + i) for p in (5501, 5502, 5503, 9002, 9003)]
        return (*tcp, *udp, ("udp", self.mocap), ("udp", self.radio))

    def px4_block(self) -> tuple[tuple[str, int], ...]:
        """The ports of PX4 instance :attr:`slot` and of the run's flypend programs: the
        simulator's TCP port, the offboard link's pair (the only MAVLink link a sweep's
        PX4 starts, :data:`_PX4_SCRIPTS`), the mocap and the radio."""
        n = self.slot
        udp = [("udp", p + n) for p in (14540, 14580)]
        return (("tcp", 4560 + n), *udp, ("udp", self.mocap), ("udp", self.px4_radio))


@dataclass(frozen=True)
class Proc:
    """One program of a run: its name, argv, extra environment, log file, and when it
    starts (``after``: a program whose first output line it waits for)."""

    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)
    after: str | None = None
    delay_s: float = 0.0
    autopilot: bool = False

    @property
    def log(self) -> str:
        return f"{self.name}.log"


def _flypend(*args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", "flypend.harness", *args)


def _sets(overrides: Sequence[tuple[str, Any]]) -> list[str]:
    out: list[str] = []
    for key, value in overrides:
        out += ["--set", f"{key}={toml_literal(value)}"]
    return out


def flight_commands(flight: Flight, ports: Ports, run_dir: Path) -> list[Proc]:
    """The programs of ``flight`` on ``ports``, run in ``run_dir`` (absolute paths).

    PX4 starts with the physics (it retries its connection to the physics' port);
    ArduCopter waits for the physics to listen (it resends an unanswered servo frame
    only after a while). The physics dials the autopilot's MAVLink port
    (``--autopilot-port``) and offers the client its radio port (``--radio-port``), so
    the client waits for it too and flies through the radio model.
    """
    fw = flight.firmware
    run_dir = Path(run_dir)
    px4 = fw.vehicle == "px4"
    key = ["--signing-key", str(run_dir / "signing.key")] if flight.signing else []
    radio = ports.px4_radio if px4 else ports.radio
    physics = [
        "physics", fw.vehicle, "--scenario", flight.scenario, *_sets(flight.physics_overrides),
        "--mocap-port", str(ports.mocap), "--radio-port", str(radio),
        "--out", str(run_dir / "physics"), "--no-figures", *key,
    ]  # fmt: skip
    control = [
        "control", "--autopilot", fw.vehicle, "--scenario", flight.scenario,
        *_sets(flight.control_overrides), "--connect", f"udpout:127.0.0.1:{radio}",
        "--mocap", f"udpout:127.0.0.1:{ports.mocap}",
        "--tick-clock", "stamps", "--duration", repr(float(flight.flight_s)),
        "--wait", repr(float(flight.wait_s)),
        "--heartbeat-timeout", repr(HEARTBEAT_TIMEOUT_S), *key,
    ]  # fmt: skip
    if px4:
        physics += [
            "--port", str(ports.px4_sim), "--max-speed", repr(float(fw.speedup)),
            "--autopilot-port", f"udpin:127.0.0.1:{ports.px4_offboard}",
            "--system", str(ports.instance + 1), "--hold-for-ground",
        ]  # fmt: skip
        control += ["--vehicle-system", str(ports.instance + 1)]
        events = fw.binary.parent / "share" / "all_events.json.xz"
        if events.is_file():
            control += ["--px4-events", str(events)]
        wd = run_dir / "px4wd"
        env = {
            "PATH": f"{run_dir / 'px4bin'}{os.pathsep}{os.environ.get('PATH', '')}",
            "PX4_SYS_AUTOSTART": "10016",
            "PX4_SIMULATOR": "",
            "PX4_WD": str(wd),
            **px4_param_env(fw.params),
        }
        argv = (str(fw.binary), "-i", str(ports.instance))
        autopilot = Proc("px4", argv, env, autopilot=True)
    else:
        physics += [
            "--port", str(ports.json), "--autopilot-port", f"tcp:127.0.0.1:{ports.serial0}",
        ]  # fmt: skip
        if flight.signing:
            control.append("--setup-signing")
        argv = (
            str(fw.binary), "--model", "JSON:127.0.0.1", "--speedup", f"{fw.speedup:g}",
            "--defaults", ",".join(str(p) for p in fw.params),
            "-I", str(ports.arducopter_instance()),
        )  # fmt: skip
        autopilot = Proc("arducopter", argv, {}, "physics", autopilot=True)
    return [
        Proc("physics", _flypend(*physics)),
        autopilot,
        Proc("control", _flypend(*control), {}, "physics"),
    ]


def px4_params(path: Path) -> dict[str, str]:
    """The ``NAME VALUE`` lines of a PX4 parameter file (``#`` comments).

    Raises
    ------
    SweepError
        For a line that is not an upper-case name and one finite number.
    """
    import re

    out: dict[str, str] = {}
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        ok = len(parts) == 2 and re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", parts[0]) is not None
        try:
            ok = ok and math.isfinite(float(parts[1]))
        except ValueError:
            ok = False
        if not ok:
            raise SweepError(f"{path}:{n}: not 'NAME VALUE': {line!r}")
        out[parts[0]] = parts[1]
    return out


def px4_param_env(files: Sequence[Path]) -> dict[str, str]:
    """``PX4_PARAM_NAME=VALUE`` for each parameter of ``files`` (later files win):
    PX4's rcS sets them after the airframe's defaults."""
    out: dict[str, str] = {}
    for f in files:
        out |= {f"PX4_PARAM_{k}": v for k, v in px4_params(f).items()}
    return out


def shell_line(proc: Proc) -> str:
    """``proc`` as one shell command line (for logs and the README)."""
    env = " ".join(f"{k}={shlex.quote(v)}" for k, v in proc.env.items() if k != "PATH")
    return (env + " " if env else "") + " ".join(shlex.quote(a) for a in proc.argv)


# --- what a run's files mean -------------------------------------------------------------


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1][:_REASON_CHARS] if lines else ""


def control_report(text: str) -> tuple[dict[str, Any] | None, str]:
    """The client's ``control stats`` summary (None if it printed none) and the
    message of its error line (``flypend control: ...``), from its output."""
    stats = None
    message = ""
    for line in text.splitlines():
        if line.startswith("control stats "):
            try:
                stats = json.loads(line[len("control stats ") :])
            except ValueError:
                stats = None
        elif line.startswith("flypend control: "):
            message = line[len("flypend control: ") :].strip()
    return stats, message[:_REASON_CHARS]


def verdict(
    control_out: str,
    physics: Mapping[str, Any] | None,
    timeseries: Mapping[str, np.ndarray] | None,
    processes: Mapping[str, Mapping[str, Any]],
    *,
    circle: bool,
    timed_out: bool = False,
) -> dict[str, Any]:
    """The ``runs.csv`` fields of one real-firmware run from what its programs left.

    Parameters
    ----------
    control_out : str
        ``flypend control``'s output.
    physics : mapping or None
        The physics' ``summary.json`` (None if it wrote none).
    timeseries : mapping of arrays or None
        The physics' time series (columns ``t``, ``r``, ``s``, ``zeta``, ``x_err``,
        ``y_err``, ``z_err``).
    processes : mapping
        Per program (``physics``, the autopilot, ``control``): ``rc`` (exit status,
        negative for a signal), ``ended_by_itself`` (before the supervisor stopped it),
        ``last_line`` (of its log).
    circle : bool
        The scenario moves: success needs the switch to CIRCLING.
    timed_out : bool
        The run was killed at its time-out.

    Returns
    -------
    dict
        The co-simulation's run fields (``balanced``, ``engaged_at_s``, ...; link
        counters of the channels the physics reported, None for the others) and
        :data:`FIRMWARE_COLUMNS`.
    """
    from flypend.harness.sweeps.stats import ERROR_FIGURES
    from flypend.harness.sweeps.store import LINK_CHANNELS, LINK_FIELDS

    stats, message = control_report(control_out)
    nan = math.nan
    row: dict[str, Any] = {
        "balanced": False, "engaged_at_s": None, "dropped_at_s": None, "failsafe": False,
        **{f: nan for f in ERROR_FIGURES},
        "sim_time_s": nan,
        **{f"{ch}_{f}": None for ch in LINK_CHANNELS for f in LINK_FIELDS},
        "outcome": "error", "reason": "", "client_result": "", "offboard_at_s": None,
        "balanced_s": nan, "real_time_factor": nan,
    }  # fmt: skip
    if physics is not None:
        row["sim_time_s"] = _number(physics.get("sim_time_s"))
        row["real_time_factor"] = _number(physics.get("real_time_factor"))
        for ch, rec in (physics.get("link") or {}).items():
            if ch in LINK_CHANNELS:
                row |= {f"{ch}_{f}": rec.get(f) for f in LINK_FIELDS}
    if stats is not None:
        row["client_result"] = str(stats.get("result", ""))
        row["offboard_at_s"] = stats.get("offboard_at_s")
    autopilot = next((p for n, p in processes.items() if n not in ("physics", "control")), {})
    outcome, reason = _outcome(stats, message, physics, processes, autopilot, timed_out)
    row["outcome"], row["reason"] = outcome, reason
    if outcome != "flown":
        return row
    result = row["client_result"]
    row["failsafe"] = result in _FAILSAFE_RESULTS
    modes = list(stats.get("modes") or [])
    base = float(stats.get("clock_base_s") or 0.0)
    t_end = float(stats.get("ground_time_s") or 0.0) + base
    released = physics.get("released_at_s") if physics else None
    dropped = physics.get("dropped_at_s") if physics else None
    if dropped is not None and dropped > t_end:
        dropped = None  # after the controller stopped: not this flight's
    row["engaged_at_s"] = released
    row["dropped_at_s"] = dropped
    if released is not None and released <= t_end:
        stop = dropped if dropped is not None else t_end
        row["balanced_s"] = max(stop - released, 0.0)
        if timeseries is not None:
            row |= _flight_figures(timeseries, released, stop, circle)
    engaged = "BALANCING" in modes
    row["balanced"] = bool(
        result == "flight complete"
        and engaged
        and "DROPPED" not in modes
        and (not circle or "CIRCLING" in modes)
        and released is not None
        and released <= t_end
        and dropped is None
    )
    row["reason"] = "" if row["balanced"] else _why_not(result, message, modes, circle, released)
    return row


def _number(value: Any) -> float:
    """A JSON number as a float; NaN for null (JSON's NaN and inf) or anything else."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def _outcome(
    stats: Mapping[str, Any] | None,
    message: str,
    physics: Mapping[str, Any] | None,
    processes: Mapping[str, Mapping[str, Any]],
    autopilot: Mapping[str, Any],
    timed_out: bool,
) -> tuple[str, str]:
    if timed_out:
        return "timeout", "the run did not end within its time-out"
    if _exited_first(autopilot, processes.get("control", {})):
        return "autopilot_exited", _exited(autopilot)
    if physics is not None and not physics.get("plant_steps"):
        return "no_physics", "the physics never heard the autopilot (no physics step)"
    if stats is None:
        bad = next(
            (n for n in ("control", "physics") if processes.get(n, {}).get("rc") not in (0, None)),
            "control",
        )
        line = processes.get(bad, {}).get("last_line", "")
        return "error", f"flypend {bad} failed: {line}" if line else f"flypend {bad} failed"
    result = str(stats.get("result", ""))
    if stats.get("offboard_at_s") is None:
        if result == "refused":
            if "did not arm" in message:
                return "not_armed", message
            return "no_offboard", message
        if result == "error" and message.startswith("no "):
            return "no_vehicle", message
        return "error", message or f"the client ended with {result!r} before offboard"
    if physics is None:
        line = processes.get("physics", {}).get("last_line", "")
        return "error", f"flypend physics wrote no results: {line}"
    return "flown", ""


def _exited_first(autopilot: Mapping[str, Any], control: Mapping[str, Any]) -> bool:
    """The autopilot ended by itself before the client did (or the client never did)."""
    if not autopilot.get("ended_by_itself"):
        return False
    end, client_end = autopilot.get("ended_s"), control.get("ended_s")
    return client_end is None or end is None or end <= client_end


def _exited(autopilot: Mapping[str, Any]) -> str:
    line = autopilot.get("last_line", "")
    return f"the autopilot exited with {autopilot.get('rc')} during the run" + (
        f": {line}" if line else ""
    )


def _why_not(result: str, message: str, modes: list, circle: bool, released) -> str:  # noqa: ANN001
    if result != "flight complete":
        return message or result
    if released is None:
        return "the hand never placed the pendulum (no steady hover)"
    if "BALANCING" not in modes:
        return "balancing never engaged"
    if "DROPPED" in modes:
        return "the controller saw the pendulum drop"
    if circle and "CIRCLING" not in modes:
        return "the circle never started"
    return "the pendulum dropped"


def _flight_figures(
    ts: Mapping[str, np.ndarray], t0: float, t1: float, circle: bool
) -> dict[str, float]:
    """The largest pendulum angle from the vertical [deg] in ``[t0, t1]``; on a hover
    also the RMS and steady (last 3 s) position errors against the set point and the
    RMS pendulum offset [m]. On a circle the physics knows no nominal: those are NaN."""
    t = np.asarray(ts["t"])
    sel = (t >= t0) & (t <= t1)
    out = {
        "max_pendulum_angle_deg": math.nan,
        "rms_position_error_m": math.nan,
        "steady_position_error_m": math.nan,
        "rms_pendulum_error_m": math.nan,
    }
    if not sel.any():
        return out
    r, s, zeta = (np.asarray(ts[k])[sel] for k in ("r", "s", "zeta"))
    out["max_pendulum_angle_deg"] = float(np.degrees(np.arctan2(np.hypot(r, s), zeta)).max())
    if not circle:
        err = np.stack([np.asarray(ts[k])[sel] for k in ("x_err", "y_err", "z_err")], axis=1)
        norm = np.linalg.norm(err, axis=1)
        out["rms_position_error_m"] = float(np.sqrt(np.mean(norm**2)))
        steady = t[sel] >= t[sel][-1] - 3.0
        out["steady_position_error_m"] = float(np.linalg.norm(err[steady].mean(axis=0)))
        out["rms_pendulum_error_m"] = float(np.sqrt(np.mean(r**2 + s**2)))
    return out
