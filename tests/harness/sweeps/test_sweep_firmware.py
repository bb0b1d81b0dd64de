"""Real-firmware sweeps without the real binaries: what a run is given
(:mod:`flypend.harness.sweeps.firmware`), what its files mean (``verdict``), the
launcher's isolation and slots, and flights of the real ``flypend physics`` and
``flypend control`` against a stand-in autopilot (tests/support/fake_autopilot.py) that never
arms, never enters offboard, exits, or hangs and ignores SIGTERM: each is recorded with
its reason, and nothing of a run is left behind, also when its worker is killed."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from locations import SUPPORT

from flypend.harness.cli.main import build_parser
from flypend.harness.scenario import load_scenario, parse_override
from flypend.harness.sweeps import firmware as fwm
from flypend.harness.sweeps import launch
from flypend.harness.sweeps.config import build_config
from flypend.harness.sweeps.firmware import (
    Firmware,
    Ports,
    find_firmware,
    flight_commands,
    flight_for,
    toml_literal,
    verdict,
)
from flypend.harness.sweeps.stats import cell_table
from flypend.harness.sweeps.store import (
    AXES,
    FIRMWARE_RUN_COLUMNS,
    RunStore,
    SweepError,
    read_runs,
)

FAKE = SUPPORT / "fake_autopilot.py"
PARSER = build_parser()


@pytest.fixture
def fake_binary(tmp_path):
    """An 'arducopter' that runs tests/support/fake_autopilot.py, with a copter.parm beside it."""
    d = tmp_path / "bin"
    d.mkdir()
    exe = d / "arducopter"
    exe.write_text(f'#!/bin/sh\nexec {sys.executable} {FAKE} "$@"\n')
    exe.chmod(0o755)
    (d / "copter.parm").write_text("# ArduPilot's defaults would be here\n")
    return exe


@pytest.fixture
def fake(fake_binary):
    return find_firmware("ardupilot", fake_binary)


# --- the firmware and a run's options ---------------------------------------------------


def test_a_missing_binary_is_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.delenv("FLYPEND_ARDUCOPTER", raising=False)
    monkeypatch.delenv("FLYPEND_PX4", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SweepError, match=r"^`arducopter`: no ArduCopter SITL binary: give it, or "):
        find_firmware("ardupilot")
    with pytest.raises(SweepError, match="`px4`: no PX4 SITL"):
        find_firmware("px4")
    monkeypatch.setenv("FLYPEND_ARDUCOPTER", str(tmp_path / "nosuch"))
    with pytest.raises(SweepError, match=r"nosuch \(from FLYPEND_ARDUCOPTER\) is not an exec"):
        find_firmware("ardupilot")


def test_arducopter_needs_its_copter_parm(fake_binary, monkeypatch):
    (fake_binary.parent / "copter.parm").unlink()
    monkeypatch.delenv("FLYPEND_ARDUCOPTER_PARM", raising=False)
    with pytest.raises(SweepError, match="no copter.parm .* FLYPEND_ARDUCOPTER_PARM"):
        find_firmware("ardupilot", fake_binary)


def test_the_firmware_is_checked_by_its_digest(fake, fake_binary):
    fake.check()
    m = fake.manifest()
    assert m["binary_sha256"] == fake.digest and len(fake.digest) == 64
    assert list(m["params"]) == [p.name for p in fake.params]
    assert [p.name for p in fake.params][0] == "copter.parm"
    fake_binary.write_text(fake_binary.read_text() + "# another build\n")
    with pytest.raises(SweepError, match="another build than the sweep's"):
        fake.check()


def test_the_firmware_is_a_real_autopilot_at_a_sane_pace(fake):
    with pytest.raises(SweepError, match="`speedup`"):
        Firmware("ardupilot", fake.binary, 0.0, fake.params, fake.digest)
    with pytest.raises(SweepError, match="not a real autopilot"):
        Firmware("sitl", fake.binary, 1.0, fake.params, fake.digest)


@pytest.mark.parametrize(
    "value",
    [0.1, 1e-17, 3.0, -0.0, True, False, 7, "GUIDED", ((10.0, 11.5),), [(0.5, 1.0), (2.0, 2.25)]],
)
def test_toml_literals_read_back_as_the_value(value):
    key, back = parse_override(f"uplink.x={toml_literal(value)}")
    expect = json.loads(json.dumps(value))
    assert json.loads(json.dumps(back)) == expect
    if isinstance(value, float):
        assert back == value and math.copysign(1, back) == math.copysign(1, value)


def test_a_flight_is_the_scenario_after_a_takeoff(fake):
    """The circle starts as long after the engagement as in the co-simulation, the client
    flies the scenario's time after it plus the take-off allowance; the radio's values
    go to the physics, which carries the command link, the seed too; the client gets
    the controller's keys only."""
    base = load_scenario("circle", [("duration_s", 12.0)])
    over = [
        ("uplink.loss_rate", 0.05),
        ("downlink.loss_rate", 0.05),
        ("uplink.latency_s", 0.03),
        ("controller.timing.command_latency", 0.03),
        ("hand.r0_m", 0.002),
    ]
    f = flight_for(fake, "circle", base, over, 1234)
    engage = base.hand.place_at_s + base.controller.modes.engage_hold_time
    assert dict(f.control_overrides) == {
        "controller.timing.command_latency": 0.03,
        "controller.circle_delay": pytest.approx(base.controller.circle_start - engage),
    }
    assert f.flight_s == pytest.approx(fwm.TAKEOFF_ALLOWANCE_S["ardupilot"] + 12.0 - engage)
    phys = dict(f.physics_overrides)
    assert phys["seed"] == 1234 and phys["hand.r0_m"] == 0.002
    assert fwm.RADIO_ON == "command"  # the physics carries the ground's command link
    assert phys["uplink.loss_rate"] == 0.05 and phys["uplink.latency_s"] == 0.03
    assert not any(k.startswith("mocap.link.") for k in phys)
    assert f.circle and f.timeout_s > f.flight_s
    hover = flight_for(fake, "hover", load_scenario("hover"), [], 1)
    assert not hover.circle and hover.control_overrides == ()


def test_ports_in_a_namespace_and_in_a_block():
    n = Ports(3, netns=True)
    assert (n.serial0, n.json, n.mocap, n.arducopter_instance()) == (5760, 9002, 14660, 0)
    assert (n.px4_sim, n.px4_offboard) == (4563, 14543)  # PX4's socket is outside: -i 3
    b = Ports(3, netns=False)
    assert (b.serial0, b.json, b.mocap, b.arducopter_instance()) == (5790, 9032, 24690, 3)
    assert ("tcp", 5790) in b.arducopter_block() and ("udp", 9032) in b.arducopter_block()
    assert ("tcp", 4563) in b.px4_block() and ("udp", 24690) in b.px4_block()
    blocks = [set(Ports(k, False).arducopter_block()) for k in range(launch.MAX_SLOTS)]
    assert all(not (blocks[i] & blocks[j]) for i in range(8) for j in range(i))


def _parses(argv):
    """The programs' own argparse takes the command line (``python -m flypend.harness``)."""
    assert argv[:3] == (sys.executable, "-m", "flypend.harness")
    return PARSER.parse_args(list(argv[3:]))


@pytest.mark.parametrize("netns", [True, False])
def test_the_commands_of_a_flight_are_what_the_programs_take(fake, tmp_path, netns):
    base = load_scenario("circle")
    f = flight_for(fake, "circle", base, [("uplink.loss_rate", 0.01)], 99, signing=True)
    ports = Ports(2, netns)
    (tmp_path / "signing.key").write_bytes(os.urandom(32))  # as the launcher makes it
    physics, autopilot, control = flight_commands(f, ports, tmp_path)
    p = _parses(physics.argv)
    assert p.autopilot == "ardupilot" and p.port == ports.json and p.mocap_port == ports.mocap
    assert "seed=99" in p.set and "uplink.loss_rate=0.01" in p.set
    assert p.signing_key == str(tmp_path / "signing.key")
    # the command link: the client -> the physics' radio -> the autopilot's SERIAL0
    assert p.autopilot_port == f"tcp:127.0.0.1:{ports.serial0}" and p.radio_port == ports.radio
    c = _parses(control.argv)
    assert c.connect == f"udpout:127.0.0.1:{ports.radio}" and c.tick_clock == "stamps"
    assert c.mocap == f"udpout:127.0.0.1:{ports.mocap}" and c.setup_signing
    assert c.duration == pytest.approx(f.flight_s) and c.heartbeat_timeout == 10.0
    assert autopilot.autopilot and autopilot.after == "physics" and control.after == "physics"
    a = list(autopilot.argv)
    assert a[a.index("-I") + 1] == str(ports.arducopter_instance())
    assert a[a.index("--defaults") + 1].split(",") == [str(x) for x in fake.params]


def test_px4_commands(tmp_path):
    """PX4's instance: its ports, the client's system id, the parameters as PX4_PARAM_."""
    root = tmp_path / "px4"
    (root / "bin").mkdir(parents=True)
    (root / "bin" / "px4").write_text("#!/bin/sh\n")
    (root / "bin" / "px4").chmod(0o755)
    (root / "run-px4.sh").write_text("#!/bin/sh\n")
    (root / "run-px4.sh").chmod(0o755)
    fw = find_firmware("px4", root)
    f = flight_for(fw, "hover", load_scenario("hover"), [], 5)
    physics, px4, control = flight_commands(f, Ports(4, True), tmp_path)
    p, c = _parses(physics.argv), _parses(control.argv)
    assert p.autopilot == "px4" and p.port == 4564 and p.max_speed == 1.0
    assert p.autopilot_port == "udpin:127.0.0.1:14544" and p.system == 5
    # not 14550, where PX4's ground-station link sends by itself
    assert c.connect == "udpout:127.0.0.1:14650" and p.radio_port == 14650
    assert c.vehicle_system == 5 and ("udp", 14650) in Ports(4, True).px4_block()
    assert "--hold-for-ground" in physics.argv
    assert px4.argv[-2:] == ("-i", "4") and px4.after is None and control.after == "physics"
    assert px4.env["PX4_SYS_AUTOSTART"] == "10016" and px4.env["PX4_SIMULATOR"] == ""
    assert px4.env["PX4_PARAM_MC_ROLLRATE_P"] == "0.4"
    assert px4.env["PX4_PARAM_SIM_BAT_MIN_PCT"] == "100"
    assert px4.env["PATH"].startswith(str(tmp_path / "px4bin"))


def test_px4_runs_get_flypends_mavlink_start_up_first_on_path(tmp_path, fake):
    """A PX4 run's PATH folder holds flypend's px4-rc.mavlink (only the offboard link:
    PX4's rcS sources it from PATH) beside links to ``bin/px4`` for its modules, and the
    start-up file's digest is part of what a run is (a resumed sweep needs the same)."""
    root = tmp_path / "px4"
    (root / "bin").mkdir(parents=True)
    for name in ("px4", "px4-mavlink", "px4-commander", "px4-alias.sh"):
        (root / "bin" / name).write_text("#!/bin/sh\n")
        (root / "bin" / name).chmod(0o755)
    (root / "run-px4.sh").write_text("#!/bin/sh\n")
    (root / "run-px4.sh").chmod(0o755)
    fw = find_firmware("px4", root)
    assert [p.name for p in fw.scripts] == ["px4-rc.mavlink"]
    assert fw.manifest()["scripts"] == {"px4-rc.mavlink": fwm._sha256(fw.scripts[0])}
    assert fake.scripts == () and "scripts" not in fake.manifest()
    f = flight_for(fw, "hover", load_scenario("hover"), [], 5)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    procs = flight_commands(f, Ports(0, True), run_dir)
    launch._prepare(f, run_dir, procs)
    links = run_dir / "px4bin"
    rc = (links / "px4-rc.mavlink").read_text()
    assert rc == fw.scripts[0].read_text() and not (links / "px4-rc.mavlink").is_symlink()
    starts = [ln for ln in rc.splitlines() if ln.startswith("mavlink start")]
    assert len(starts) == 1 and "-m onboard" in starts[0]
    assert "$udp_offboard_port_local" in starts[0]
    # the slot's ports: that link's pair, not the build's other links'
    block = Ports(3, False).px4_block()
    assert ("udp", 14583) in block and ("udp", 14543) in block
    assert not {("udp", 18573), ("udp", 14283), ("udp", 13033)} & set(block)
    assert (links / "px4-mavlink").resolve() == (root / "bin" / "px4").resolve()
    assert not (links / "px4-alias.sh").exists()


def test_px4_parameter_files_are_checked(tmp_path):
    f = tmp_path / "bad.params"
    f.write_text("# fine\nMC_ROLLRATE_P 0.4\nMC_ROLLRATE_I\n")
    with pytest.raises(SweepError, match=r"bad.params:3"):
        fwm.px4_params(f)


def test_a_sweep_with_firmware_has_its_own_manifest_and_columns(fake):
    cfg = build_config("circle", loss=(0.0, 0.05), seeds=2, duration_s=8.0, firmware=fake)
    m = cfg.manifest()
    assert m["columns"] == list(FIRMWARE_RUN_COLUMNS) and cfg.vehicle == "ardupilot"
    assert m["firmware"]["binary_sha256"] == fake.digest
    assert m["firmware"]["radio_on"] == fwm.RADIO_ON
    plain = build_config("circle", loss=(0.0, 0.05), seeds=2, duration_s=8.0).manifest()
    assert "firmware" not in plain and set(m) - set(plain) == {"firmware"}
    task = cfg.task_for((0.05, 1.0, 0.02, 0.0), 1)
    assert (
        isinstance(task, fwm.Flight)
        and task.seed == cfg.scenario_for((0.05, 1.0, 0.02, 0.0), 1).seed
    )
    with pytest.raises(SweepError, match="run_timeout_s"):
        build_config("circle", run_timeout_s=100.0)


def test_a_flight_the_physics_would_refuse_is_an_error_before_any_run(fake, monkeypatch):
    """Each program's scenario is loaded before any run: a value the physics would
    refuse (here 0.2 s on the motion capture's link, older than the controller's mocap
    timeout, slipped into its overrides) is a one-line SweepError naming the cell."""
    import dataclasses

    import flypend.harness.sweeps.config as cfgm

    def late_mocap(*args, **kwargs):
        f = fwm.flight_for(*args, **kwargs)
        bad = (*f.physics_overrides, ("mocap.link.latency_s", 0.2))
        return dataclasses.replace(f, physics_overrides=bad)

    monkeypatch.setattr(cfgm, "flight_for", late_mocap)
    with pytest.raises(SweepError, match="cell .*the physics's scenario: .*mocap_timeout"):
        build_config("circle", loss=(0.0,), latency=(0.02,), seeds=1, firmware=fake)


@pytest.mark.parametrize("key", ["vehicle.failsafe_timeout_s", "hand.place_at_s"])
def test_keys_a_real_autopilot_cannot_honour_are_refused_before_any_run(fake, key):
    with pytest.raises(SweepError, match=f"{key}: no effect with a real autopilot"):
        build_config("hover", loss=(0.0,), seeds=1, firmware=fake, overrides=[(key, 2.0)])


def test_a_presets_none_is_left_out_where_the_scenario_has_none_too(fake):
    """A radio preset's "no limit" (None) has no TOML form: it is left out where the
    scenario file's value is None as well, and refused over a value the file sets."""
    base = load_scenario("circle")
    assert base.uplink.bandwidth_bps is None and base.uplink.latency_s is not None
    f = flight_for(fake, "circle", base, [("uplink.bandwidth_bps", None)], 1)
    assert not any(k == "uplink.bandwidth_bps" for k, _ in f.physics_overrides)
    with pytest.raises(SweepError, match="uplink.latency_s: None"):
        flight_for(fake, "circle", base, [("uplink.latency_s", None)], 1)


# --- what a run's files mean --------------------------------------------------------------

_PROCS = {
    "physics": {"rc": 0, "ended_by_itself": False, "ended_s": 40.0},
    "arducopter": {"rc": -9, "ended_by_itself": False, "ended_s": 41.0},
    "control": {"rc": 0, "ended_by_itself": True, "ended_s": 38.0},
}


def _stats(result="flight complete", modes=("WAITING", "SETTLING", "BALANCING", "CIRCLING")):
    return {
        "result": result,
        "modes": list(modes),
        "offboard_at_s": 5.5,
        "ground_time_s": 35.0,
        "clock_base_s": 0.16,
    }


def _control(stats=None, error=""):
    lines = ["[control     0.000] waiting for the vehicle"]
    if error:
        lines.append(f"flypend control: {error}")
    if stats is not None:
        lines.append("control stats " + json.dumps(stats))
    return "\n".join(lines) + "\n"


def _physics(released=13.9, dropped=None, steps=42000):
    return {
        "sim_time_s": 36.0,
        "real_time_factor": 0.9,
        "plant_steps": steps,
        "released_at_s": released,
        "dropped_at_s": dropped,
        "link": {"mocap": {"sent": 100, "delivered": 95, "lost": 5, "corrupted": 0,
                           "duplicated": 0, "rejected": 0, "mean_latency_s": 0.01,
                           "max_latency_s": 0.01}},
    }  # fmt: skip


def _ts(angle_deg=4.0, t_end=36.0):
    t = np.arange(0.0, t_end, 0.02)
    L = 0.5
    r = np.where(t > 13.9, L * np.sin(np.radians(angle_deg)) * np.sin(t), 0.0)
    zeta = np.sqrt(L**2 - r**2)
    z = np.zeros_like(t)
    return {"t": t, "r": r, "s": z, "zeta": zeta, "x_err": z, "y_err": z + 0.01, "z_err": z}


def test_a_flown_run_that_balanced_to_the_end():
    row = verdict(_control(_stats()), _physics(), _ts(), _PROCS, circle=True)
    assert row["outcome"] == "flown" and row["balanced"] and row["reason"] == ""
    assert row["engaged_at_s"] == 13.9 and row["dropped_at_s"] is None
    assert row["balanced_s"] == pytest.approx(35.16 - 13.9)
    assert row["max_pendulum_angle_deg"] == pytest.approx(4.0, abs=0.01)
    assert math.isnan(row["rms_position_error_m"])  # the physics knows no circle nominal
    assert row["mocap_lost"] == 5 and row["uplink_sent"] is None
    assert row["client_result"] == "flight complete" and row["offboard_at_s"] == 5.5
    assert not row["failsafe"]
    hover = verdict(_control(_stats(modes=("WAITING", "BALANCING"))), _physics(), _ts(), _PROCS,
                    circle=False)  # fmt: skip
    assert hover["balanced"] and hover["rms_position_error_m"] == pytest.approx(0.01)


def test_a_drop_counts_only_while_the_controller_flew():
    t_end = 35.0 + 0.16
    late = verdict(_control(_stats()), _physics(dropped=t_end + 0.5), _ts(), _PROCS, circle=True)
    assert late["balanced"] and late["dropped_at_s"] is None
    early = verdict(_control(_stats()), _physics(dropped=20.0), _ts(), _PROCS, circle=True)
    assert not early["balanced"] and early["dropped_at_s"] == 20.0
    assert early["balanced_s"] == pytest.approx(20.0 - 13.9)


@pytest.mark.parametrize(
    "stats, error, failsafe, why",
    [
        (_stats("dropped", ("WAITING", "BALANCING", "DROPPED")), "the pendulum dropped", False,
         "the pendulum dropped"),
        (_stats("vehicle_lost"), "no HEARTBEAT from the vehicle for 10.1 s", True,
         "no HEARTBEAT"),
        (_stats(modes=("WAITING", "BALANCING")), "", False, "the circle never started"),
        (_stats(modes=("WAITING",)), "", False, "balancing never engaged"),
    ],
)  # fmt: skip
def test_a_flown_run_that_failed_says_how(stats, error, failsafe, why):
    row = verdict(_control(stats, error), _physics(), _ts(), _PROCS, circle=True)
    assert row["outcome"] == "flown" and not row["balanced"]
    assert row["failsafe"] is failsafe and why in row["reason"]


def test_runs_not_flown_are_recorded_with_their_reason():
    refused = {**_stats("refused"), "offboard_at_s": None}
    arm = "the vehicle did not arm within --wait 60 s: Arm: AHRS: EKF3 still initialising"
    row = verdict(_control(refused, arm), _physics(released=None), None, _PROCS, circle=True)
    assert (row["outcome"], row["reason"]) == ("not_armed", arm)
    assert not row["balanced"] and math.isnan(row["balanced_s"])
    mode = "the vehicle did not enter offboard: set mode DENIED: need alt estimate"
    row = verdict(_control(refused, mode), _physics(released=None), None, _PROCS, circle=True)
    assert row["outcome"] == "no_offboard" and "need alt estimate" in row["reason"]
    lost = {**_stats("error"), "offboard_at_s": None}
    row = verdict(_control(lost, "no HEARTBEAT from the vehicle within 60 s"), _physics(), None,
                  _PROCS, circle=True)  # fmt: skip
    assert row["outcome"] == "no_vehicle"
    row = verdict(_control(refused, arm), _physics(steps=0), None, _PROCS, circle=True)
    assert row["outcome"] == "no_physics"
    gone = {**_PROCS, "arducopter": {"rc": -11, "ended_by_itself": True, "ended_s": 20.0,
                                     "last_line": "Segmentation fault"}}  # fmt: skip
    row = verdict(_control(_stats("vehicle_lost")), _physics(), _ts(), gone, circle=True)
    assert row["outcome"] == "autopilot_exited" and "Segmentation fault" in row["reason"]
    crashed = {**_PROCS, "control": {"rc": 1, "ended_by_itself": True, "ended_s": 3.0,
                                     "last_line": "ZeroDivisionError: x"}}  # fmt: skip
    row = verdict("Traceback ...\n", _physics(), None, crashed, circle=True)
    assert row["outcome"] == "error" and "ZeroDivisionError" in row["reason"]
    row = verdict(_control(_stats()), _physics(), _ts(), _PROCS, circle=True, timed_out=True)
    assert row["outcome"] == "timeout" and not row["balanced"]


def test_the_cell_table_counts_runs_not_flown_apart():
    def row(outcome, balanced):
        r = dict(zip(AXES, (0.05, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0), strict=True))
        nan = math.nan
        return r | {"balanced": balanced, "dropped_at_s": None, "outcome": outcome,
                    "max_pendulum_angle_deg": 4.0, "rms_position_error_m": nan,
                    "steady_position_error_m": nan, "rms_pendulum_error_m": nan}  # fmt: skip

    rows = [row("flown", True), row("flown", False), row("not_armed", False)]
    rows += [row("timeout", False), row("not_armed", False)]
    (c,) = cell_table(rows, AXES, [(0.05, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0)], outcomes=True)
    assert (c["runs"], c["balanced"], c["success_rate"]) == (2, 1, 0.5)
    assert c["not_flown"] == 3 and c["not_flown_by"] == "not_armed=2 timeout=1"
    (plain,) = cell_table(rows[:2], AXES, [(0.05, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0)])
    assert "not_flown" not in plain


def test_firmware_rows_round_trip_through_runs_csv(tmp_path):
    """Text (with commas, quotes and a newline), empty link counters, NaN and None
    read back as written; a torn last line is cut off and that run redone."""
    flown = verdict(_control(_stats()), _physics(), _ts(), _PROCS, circle=True)
    refused = {**_stats("refused"), "offboard_at_s": None}
    why = 'the vehicle did not arm: arm/disarm DENIED: Arm: "x", y'
    lost = verdict(_control(refused, why), _physics(released=None), None, _PROCS, circle=True)
    assert lost["reason"] == why
    lost["reason"] += "\nz"  # a text on two lines is written on one
    rows = []
    for rep, r in enumerate((flown, lost)):
        rows.append(dict(zip(AXES, (0.05, 1.0, 0.02, 0.0, 0.0, 0.0, 0.0), strict=True)) | r | {
            "replicate": rep, "seed": 10 + rep, "wall_time_s": 40.0})  # fmt: skip
    path = tmp_path / "runs.csv"
    store = RunStore(path, FIRMWARE_RUN_COLUMNS)
    for r in rows:
        store.append(r)
    assert (store.failed, store.not_flown) == (0, 1)
    store.close()
    back = read_runs(path)
    for r, b in zip(rows, back, strict=True):
        for c in FIRMWARE_RUN_COLUMNS:
            w = " ".join(r[c].split()) if isinstance(r[c], str) else r[c]
            assert b[c] == w or (isinstance(w, float) and math.isnan(w) and math.isnan(b[c])), c
    assert back[1]["reason"] == why + " z"
    with path.open("a") as fh:
        fh.write("0.05,1.0,0.02,0.0,2,12,tru")
    assert len(read_runs(path)) == 2
    again = RunStore(path, FIRMWARE_RUN_COLUMNS)
    assert len(again.keys) == 2 and again.not_flown == 1
    again.close()
    with pytest.raises(SweepError, match="columns of this version and sweep"):
        read_runs(path, columns=FIRMWARE_RUN_COLUMNS[:-1])


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_a_real_firmware_sweep_resumes_where_it_stopped(fake, tmp_path, monkeypatch):
    """A sweep with firmware rows killed after two runs, resumed: only the missing runs
    are flown, and its table equals an uninterrupted one's (the flights are stood in
    for, in-process, by a function of the run's seed)."""
    from flypend.harness.sweeps import sweep

    flown = []

    def fly(flight, runner=None):  # noqa: ANN001
        flown.append(flight.seed)
        rng = np.random.default_rng(flight.seed)
        ok = bool(rng.random() < 0.6)
        out = verdict(_control(_stats() if ok else _stats("dropped")), _physics(), _ts(), _PROCS,
                      circle=True)  # fmt: skip
        if rng.random() < 0.3:
            refused = {**_stats("refused"), "offboard_at_s": None}
            out = verdict(_control(refused, "the vehicle did not arm: Arm: busy"), _physics(),
                          None, _PROCS, circle=True)  # fmt: skip
        return out | {"wall_time_s": 1.0}

    monkeypatch.setattr(sweep, "_run_task", fly)
    cfg = build_config("circle", loss=(0.0, 0.05), seeds=3, duration_s=8.0, firmware=fake)
    ref = sweep.run_sweep(cfg, tmp_path / "ref", workers=1, progress=False, figures=False)
    assert len(flown) == 6

    class Stop(Exception):
        pass

    def stop_after_two(row):  # noqa: ANN001
        if len(flown) == 8:
            raise Stop

    with pytest.raises(Stop):
        sweep.run_sweep(cfg, tmp_path / "b", workers=1, progress=False, on_row=stop_after_two)
    flown.clear()
    res = sweep.run_sweep(cfg, tmp_path / "b", workers=1, progress=False, figures=True)
    assert res.resumed == 2 and res.ran == 4 and len(flown) == 4
    assert _same(res.cells, ref.cells)
    assert sum(c["not_flown"] for c in res.cells) == sum(
        r["outcome"] != "flown" for r in read_runs(tmp_path / "b" / "runs.csv")
    )
    assert (tmp_path / "b" / "figures" / "success.png").is_file()


# --- the launcher -------------------------------------------------------------------------


def test_isolation_is_a_namespace_where_unshare_works_and_can_be_forced(monkeypatch):
    monkeypatch.setenv(launch.ISOLATION_ENV, "ports")
    assert launch.isolation() == "ports"
    monkeypatch.setenv(launch.ISOLATION_ENV, "bad")
    with pytest.raises(RuntimeError, match="netns or ports"):
        launch.isolation()
    monkeypatch.delenv(launch.ISOLATION_ENV)
    prefix = launch.unshare_prefix()
    assert launch.isolation() == ("netns" if prefix else "ports")
    if prefix:
        assert prefix[:1] == ["unshare"] and {"-n", "-p", "-f", "--kill-child"} <= set(prefix)
        assert ("-r" in prefix) == (os.geteuid() != 0)
    monkeypatch.setattr(launch, "_UNSHARE", None)  # a machine without namespaces
    assert launch.isolation() == "ports"
    monkeypatch.setenv(launch.ISOLATION_ENV, "netns")
    with pytest.raises(RuntimeError, match="cannot make a network namespace"):
        launch.isolation()


def test_a_user_without_root_gets_a_namespace_with_unshare_r():
    """``unshare -rn``: the probe as an unprivileged user (run as root, dropping to
    nobody with setpriv) finds the -r prefix and a namespace it can use."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv to run the probe as another user")
    code = (
        "from flypend.harness.sweeps import launch; import json; "
        "print(json.dumps(launch.unshare_prefix()))"
    )
    r = subprocess.run(
        ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
         sys.executable, "-c", code],
        capture_output=True, text=True, timeout=60, cwd="/",
        env={k: v for k, v in os.environ.items() if k not in ("HOME",)} | {"HOME": "/tmp"},
    )  # fmt: skip
    if r.returncode != 0 and "Permission denied" in r.stderr:
        pytest.skip(f"the interpreter is not readable by nobody: {r.stderr.strip()[-200:]}")
    assert r.returncode == 0, r.stderr
    prefix = json.loads(r.stdout)
    if prefix is None:
        pytest.skip("this kernel gives unprivileged users no user namespaces")
    assert prefix[:2] == ["unshare", "-r"] and "-n" in prefix


def test_slots_are_exclusive_and_skip_busy_ports_and_live_px4_sockets(tmp_path, monkeypatch):
    monkeypatch.setattr(launch.tempfile, "gettempdir", lambda: str(tmp_path))
    with launch.claim_slot() as a, launch.claim_slot() as b:
        assert (a, b) == (0, 1)
    with launch.claim_slot() as a:
        assert a == 0  # released
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        with launch.claim_slot(lambda n: (("udp", port),) if n == 0 else ()) as a:
            assert a == 1  # slot 0's port is taken
    finally:
        busy.close()
    monkeypatch.setattr(launch, "PX4_SOCKET", str(tmp_path / "px4-sock-{}"))
    live = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    live.bind(str(tmp_path / "px4-sock-1"))
    live.listen()
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(tmp_path / "px4-sock-2"))
    stale.close()  # a killed PX4's leftover
    try:
        with launch.claim_slot(px4=True, first=1) as a:
            assert a == 2 and not (tmp_path / "px4-sock-2").exists()
    finally:
        live.close()


#: What the processes of a flight run: the supervisor, physics and client (and the
#: process running the flight in the killed-worker test), the stand-in, unshare. A
#: sweep's pool or Dask workers carry the mark too, but end on their own schedule.
_FLIGHT_PROGRAMS = (b"flypend.harness", b"fake_autopilot", b"unshare")


def _marked_processes(mark: str) -> list[int]:
    """Live processes of a flight whose environment holds ``FLYPEND_TEST_MARK=mark``."""
    found = []
    needle = f"FLYPEND_TEST_MARK={mark}".encode()
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if needle not in env.read_bytes().split(b"\0"):
                continue
            cmd = (env.parent / "cmdline").read_bytes()
            state = (env.parent / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and any(p in cmd for p in _FLIGHT_PROGRAMS):
            found.append(int(env.parent.name))
    return found


def _gone(mark: str, within_s: float = 10.0) -> list[int]:
    end = time.monotonic() + within_s
    while (left := _marked_processes(mark)) and time.monotonic() < end:
        time.sleep(0.1)
    return left


@pytest.fixture(params=["netns", "ports"])
def isolation(request, monkeypatch):
    if request.param == "netns" and launch.unshare_prefix() is None:
        pytest.skip("no network namespace on this machine")
    monkeypatch.setenv(launch.ISOLATION_ENV, request.param)
    return request.param


def _fly(fake, monkeypatch, mode: str, tmp_path, **kw):
    mark = uuid.uuid4().hex
    monkeypatch.setenv("FLYPEND_FAKE_AUTOPILOT", mode)
    monkeypatch.setenv("FLYPEND_TEST_MARK", mark)
    monkeypatch.setenv("FLYPEND_FAKE_PID_DIR", str(tmp_path))
    f = flight_for(fake, "hover", load_scenario("hover"), [], 1, **kw)
    row = launch.run_flight(f)
    return row, mark


def test_an_autopilot_that_never_arms_is_recorded_with_its_reason(fake, isolation, monkeypatch,
                                                                  tmp_path):  # fmt: skip
    """The real physics and client against the stand-in: the client's handshake ends at
    its DENIED, and the run is ``not_armed`` with the autopilot's own text; the programs'
    logs come with it; nothing is left running."""
    row, mark = _fly(fake, monkeypatch, "never_arms", tmp_path, wait_s=20.0)
    assert row["outcome"] == "not_armed", row
    assert "Arm: fake autopilot never arms" in row["reason"]
    assert row["client_result"] == "refused" and not row["balanced"]
    assert row["timings"]["isolation"] == isolation
    assert "autopilot at 127.0.0.1" in row["logs"]["physics"]  # the physics heard it
    assert row["mocap_sent"] > 0 and row["sim_time_s"] > 0  # and wrote its results
    assert "SERIAL0 on TCP port" in row["logs"]["arducopter"]
    assert _gone(mark) == []


def test_an_autopilot_that_never_enters_offboard(fake, monkeypatch, tmp_path):
    row, mark = _fly(fake, monkeypatch, "no_offboard", tmp_path, wait_s=20.0)
    assert row["outcome"] == "no_offboard" and "GUIDED_NOGPS failed: fake" in row["reason"]
    assert _gone(mark) == []


def test_an_autopilot_that_hangs_and_ignores_sigterm_is_killed_at_the_timeout(
    fake, isolation, monkeypatch, tmp_path
):
    """It accepts the client and says nothing; the run's time-out stops everything: the
    autopilot, deaf to SIGTERM, by SIGKILL (by its PID, which the test checks)."""
    t0 = time.monotonic()
    row, mark = _fly(fake, monkeypatch, "hang", tmp_path, wait_s=60.0, timeout_s=12.0)
    assert row["outcome"] == "timeout", row
    assert time.monotonic() - t0 < 12.0 + 15.0
    pid = int((tmp_path / "fake.pid").read_text())
    assert _gone(mark) == []
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_an_autopilot_that_exits_is_not_a_controller_failure(fake, monkeypatch, tmp_path):
    row, mark = _fly(fake, monkeypatch, "exit", tmp_path, wait_s=20.0)
    assert row["outcome"] == "autopilot_exited" and "exited with 3" in row["reason"], row
    assert _gone(mark) == []


def test_a_killed_worker_leaves_nothing_behind(fake_binary, isolation, tmp_path):
    """The process that runs the flight is SIGKILLed mid-run: the supervisor sees its
    lifeline close and kills the programs (in a namespace, the kernel kills what is
    left with the namespace's first process)."""
    mark = uuid.uuid4().hex
    code = (
        "import sys; from flypend.harness.scenario import load_scenario; "
        "from flypend.harness.sweeps.firmware import find_firmware, flight_for; "
        "from flypend.harness.sweeps.launch import run_flight; "
        f"fw = find_firmware('ardupilot', {str(fake_binary)!r}); "
        "run_flight(flight_for(fw, 'hover', load_scenario('hover'), [], 1, wait_s=60.0))"
    )
    env = os.environ | {
        "FLYPEND_FAKE_AUTOPILOT": "hang",
        "FLYPEND_FAKE_PID_DIR": str(tmp_path),
        "FLYPEND_TEST_MARK": mark,
    }
    worker = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        end = time.monotonic() + 60
        while not (tmp_path / "fake.pid").exists():
            assert time.monotonic() < end and worker.poll() is None
            time.sleep(0.1)
        time.sleep(1.0)  # the client is connected to it, the physics runs
        assert len(_marked_processes(mark)) >= 4  # worker, supervisor, physics, client, fake
        worker.send_signal(signal.SIGKILL)
        worker.wait()
        assert _gone(mark) == []
    finally:
        if worker.poll() is None:
            worker.kill()
            worker.wait()


# --- the command line ----------------------------------------------------------------------


def _one_error(capsys, argv, command="sweep"):
    from flypend.harness.cli.main import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"flypend {command}: error: "), err
    return err[0]


@pytest.mark.parametrize(
    "argv, why",
    [
        (["--arducopter", "FILE"], "--arducopter is for --vehicle ardupilot or px4"),
        (["--speedup", "4"], "--speedup is for --vehicle ardupilot or px4"),
        (["--run-timeout", "100"], "--run-timeout is for --vehicle ardupilot or px4"),
        (["--vehicle", "px4", "--arducopter", "FILE"], "--arducopter is for --vehicle "
         "ardupilot, not px4"),
    ],
)  # fmt: skip
def test_sweep_refuses_real_firmware_options_that_would_do_nothing(capsys, tmp_path, argv, why):
    f = tmp_path / "file"
    f.write_text("")
    argv = [str(f) if a == "FILE" else a for a in argv]
    line = _one_error(capsys, ["sweep", "--out", str(tmp_path / "s"), *argv])
    assert why in line
    assert not (tmp_path / "s").exists()


def test_sweep_with_a_missing_autopilot_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv("FLYPEND_PX4", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    line = _one_error(capsys, ["sweep", "--vehicle", "px4", "--out", str(tmp_path / "s")])
    assert "--px4: no PX4 SITL (run-px4.sh): give it, or set FLYPEND_PX4" in line


def test_sweep_refuses_signing_with_px4(capsys, tmp_path):
    root = tmp_path / "px4"
    (root / "bin").mkdir(parents=True)
    for f in (root / "bin" / "px4", root / "run-px4.sh"):
        f.write_text("#!/bin/sh\n")
        f.chmod(0o755)
    argv = ["sweep", "--vehicle", "px4", "--px4", str(root / "run-px4.sh"), "--signing"]
    line = _one_error(capsys, [*argv, "--out", str(tmp_path / "s")])
    assert "--signing: this PX4 build (1.17) has no MAVLink 2 signing" in line


@pytest.mark.parametrize("flag", ["--out", "--vehicles", "--arducopter", "--px4"])
def test_experiment_takes_the_radios_options_for_radios_only(capsys, tmp_path, flag):
    (tmp_path / "file").write_text("")
    value = {"--out": str(tmp_path / "x"), "--vehicles": "sitl"}.get(flag, str(tmp_path / "file"))
    line = _one_error(capsys, ["experiment", "integral", flag, value], "experiment")
    assert f"{flag} is for flypend experiment radios" in line


@pytest.mark.parametrize("where", ["pool", "dask"])
def test_a_firmware_sweep_on_the_pool_and_on_dask(fake, monkeypatch, tmp_path, where):
    """The same real-firmware sweep on two pool workers and on a local Dask cluster: the
    stand-in never arms, so every run is recorded ``not_armed`` with its reason, counted
    apart in ``cells.csv``, and its programs' logs kept in ``flights/``."""
    from flypend.harness.sweeps.sweep import run_sweep

    if where == "dask":
        pytest.importorskip("distributed")
    mark = uuid.uuid4().hex
    monkeypatch.setenv("FLYPEND_FAKE_AUTOPILOT", "never_arms")
    monkeypatch.setenv("FLYPEND_TEST_MARK", mark)
    cfg = build_config("hover", loss=(0.0,), seeds=2, duration_s=6.0, firmware=fake)
    out = tmp_path / "sweep"
    res = run_sweep(cfg, out, workers=2, dask="local" if where == "dask" else None, progress=False)
    rows = read_runs(out / "runs.csv")
    assert [r["outcome"] for r in rows] == ["not_armed", "not_armed"]
    assert all("fake autopilot never arms" in r["reason"] for r in rows)
    (c,) = res.cells
    assert (c["runs"], c["not_flown"], c["not_flown_by"]) == (0, 2, "not_armed=2")
    assert math.isnan(c["success_rate"])
    logs = sorted((out / "flights").glob("*/control.log"))
    assert len(logs) == 2 and "did not arm" in logs[0].read_text()
    assert _gone(mark) == []
