"""No silent flags: each radio option (``--loss``, ``--latency``, ``--radio``, ``--seed``,
``--set uplink.*/downlink.*``) and each option with no use in flypend control, in each
mode: the co-simulation (``flypend run``), the SITL (``flypend sitl``), ``flypend
control`` against the SITL and against an autopilot URL. Each either changes the link
(measured in its counters) or is refused with one line saying where it acts."""

from __future__ import annotations

import json
import signal

import pytest
from processes import procs, start_flypend, stats_of  # noqa: F401 - procs is a fixture
from scipy.stats import binom

from flypend.harness.cli.control import client_radio_on, client_scenarios, telemetry_nominal_s
from flypend.harness.cli.main import build_parser, main
from flypend.harness.cli.options import scenario_overrides

URLS = {"sitl": "udpout:127.0.0.1:14540", "autopilot": "tcp:127.0.0.1:5760"}


def within(k: int, n: int, p: float) -> bool:
    lo, hi = binom.interval(0.99, n, p)
    return lo <= k <= hi


def plan(url: str, *flags: str) -> bool:
    args = build_parser().parse_args(["control", "--connect", url, *flags])
    return client_radio_on(args, scenario_overrides(args))


APPLIED = [
    ("--loss", "0.1"),
    ("--latency", "0.05"),
    ("--radio", "sik-64"),
    ("--set", "uplink.jitter_s=0.01"),
    ("--set", "downlink.loss_rate=0.2"),
    ("--seed", "3", "--loss", "0.1"),
]
REFUSED = [
    (("--seed", "3"), "it seeds noise and loss where they are emulated"),
    (("--biases",), "give --biases to flypend sitl or flypend run"),
    (("--set", "vehicle.failsafe_timeout_s=1"), "runs in the vehicle"),
    (("--set", "hand.place_at_s=2"), "lives on the vehicle side"),
    (("--set", "mocap.rate_hz=100"), "reads only mocap.link.latency_s"),
    (("--set", "mocap.link.loss_rate=0.1"), "reads only mocap.link.latency_s"),
    (("--set", "plant.g=9.7"), "reads only plant.a_max"),
    (("--loss", "0.1", "--lockstep", "on"), "give them to flypend sitl --lockstep"),
]


@pytest.mark.parametrize("mode", list(URLS))
@pytest.mark.parametrize("flags", APPLIED, ids=" ".join)
def test_radio_options_put_a_radio_on_the_clients_side(mode, flags):
    assert plan(URLS[mode], *flags)


@pytest.mark.parametrize("mode", list(URLS))
@pytest.mark.parametrize(
    "flags, why", REFUSED, ids=lambda v: " ".join(v) if isinstance(v, tuple) else ""
)
def test_options_without_effect_are_refused_in_one_line(mode, flags, why, capsys):
    with pytest.raises(ValueError, match="has no effect|lockstep"):
        plan(URLS[mode], *flags)
    assert main(["control", "--connect", URLS[mode], *flags]) == 2  # before any socket opens
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and why in err[0] and err[0].startswith("flypend control: error:")


@pytest.mark.parametrize("mode", list(URLS))
def test_options_control_reads_open_no_client_radio(mode):
    used = [
        (),
        ("--radius", "0.2"),
        ("--duration", "5"),
        ("--set", "plant.a_max=25"),
        ("--set", "mocap.link.latency_s=0.02"),
        ("--set", "controller.radius=0.3"),
    ]
    for flags in used:
        assert not plan(URLS[mode], *flags), flags


@pytest.mark.parametrize("mode", list(URLS))
def test_latency_means_the_client_radio_and_the_clock_model_is_told(mode):
    """``--latency 0.05`` in flypend control: 50 ms more each way on the client's side;
    the client's own scenario keeps the link beyond (20 ms), and the clock model
    expects the vehicle's telemetry 20 + 50 ms old."""
    args = build_parser().parse_args(["control", "--connect", URLS[mode], "--latency", "0.05"])
    sc, radio = client_scenarios(args, scenario_overrides(args))
    assert sc.downlink.latency_s == 0.020 and sc.uplink.latency_s == 0.020
    assert radio.uplink.latency_s == radio.downlink.latency_s == 0.05
    assert telemetry_nominal_s(sc, radio) == pytest.approx(0.07)
    args = build_parser().parse_args(["control", "--connect", URLS[mode]])
    sc, radio = client_scenarios(args, scenario_overrides(args))
    assert radio is None and telemetry_nominal_s(sc, radio) == 0.020  # as before


# --- the co-simulation: every flag acts on the emulated links ----------------------------


def cosim(tmp_path, *flags):
    out = tmp_path / "run"
    assert main(["run", "hover", "--duration", "6", "--out", str(out), "--no-figures",
                 "--quiet", *flags]) == 0  # fmt: skip
    return json.loads((out / "summary.json").read_text())["link"]


def test_cosimulation_applies_each_radio_option(tmp_path):
    from flypend.harness.scenario import load_scenario
    from flypend.link.budget import budget, flight_streams

    base = cosim(tmp_path)
    s = cosim(tmp_path, "--loss", "0.3", "--seed", "4")
    up = s["uplink"]
    assert within(up["lost"], up["sent"], 0.3), up
    assert cosim(tmp_path, "--loss", "0.3", "--seed", "5")["uplink"]["lost"] != up["lost"]
    s = cosim(tmp_path, "--latency", "0.05")
    assert s["uplink"]["mean_latency_s"] == pytest.approx(0.05)
    assert s["downlink"]["mean_latency_s"] == pytest.approx(0.05)
    s = cosim(tmp_path, "--set", "uplink.jitter_s=0.01")
    assert s["uplink"]["max_latency_s"] > 0.025 > base["uplink"]["max_latency_s"]
    # a SiK radio: the commands' mean delay is the link budget's (its own test's 12 %)
    s = cosim(tmp_path, "--radio", "sik-250", "--set", "uplink.loss_rate=0")
    sc = load_scenario("hover", [("uplink.loss_rate", 0)] + _preset("sik-250"))
    streams = flight_streams(
        command_rate_hz=sc.controller.timing.command_rate,
        telemetry_rate_hz=sc.vehicle.telemetry_rate_hz,
        heartbeat_rate_hz=sc.vehicle.heartbeat_rate_hz,
        mocap_rate_hz=sc.mocap.rate_hz,
    )
    predicted = budget(streams, sc.uplink, sc.downlink)["uplink"].mean_delay_s
    assert s["uplink"]["mean_latency_s"] == pytest.approx(predicted, rel=0.15)


def _preset(name):
    from flypend.link.presets import preset

    p = preset(name)
    return p.overrides("uplink", "uplink") + p.overrides("downlink", "downlink")


# --- the SITL: its own emulated radio ----------------------------------------------------


def test_sitl_applies_each_radio_option():
    child = start_flypend(
        "sitl", "--port", "0", "--duration", "3", "--loss", "0.3", "--latency", "0.05",
        "--seed", "2", "--set", "downlink.jitter_s=0.004",
    )  # fmt: skip
    assert child.finish(timeout=60, sig=None) == 0
    down = stats_of(child)["links"]["downlink"]
    assert within(down["lost"], down["sent"], 0.3), down
    # 50 ms plus U(0, 4 ms): the mean near 52 ms, the largest of some 40 near 54 ms
    assert 0.051 < down["mean_latency_s"] < 0.053 < down["max_latency_s"] <= 0.054 + 1e-9
    child = start_flypend("sitl", "--port", "0", "--duration", "2", "--radio", "sik-64")
    assert child.finish(timeout=60, sig=None) == 0
    down = stats_of(child)["links"]["downlink"]
    assert down["mean_latency_s"] > 0.02 and down["max_latency_s"] > 0.05  # TDM waits


# --- flypend control: the client-side radio in wall time --------------------------------


def _client_radio(child):
    return stats_of(child, "control radio ")


def test_control_against_the_sitl_applies_loss_and_latency_on_its_side(procs):  # noqa: F811
    sitl, port = procs.sitl("--set", "uplink.loss_rate=0", "--set", "downlink.loss_rate=0")
    # seed 4: its loss draws stay inside the interval for any number of frames from 50
    # to 1500 (the count depends on the flight's timing); seed 7's path dips out of it at
    # 250-300 uplink frames (38 lost of 284)
    ctl = procs.control(
        port, "--loss", "0.2", "--latency", "0.03", "--seed", "4", "--duration", "3",
        "--lockstep", "auto",
    )  # fmt: skip
    ctl.wait_for(r"client-side radio on udpout", timeout=30)
    rc = ctl.finish(timeout=90, sig=None)
    radio = _client_radio(ctl)
    up, down = radio["uplink"], radio["downlink"]
    assert within(up["lost"], up["sent"], 0.2) and up["sent"] > 100, up
    assert within(down["lost"], down["sent"], 0.2) and down["sent"] > 10, down
    assert up["mean_latency_s"] >= 0.03 and down["mean_latency_s"] >= 0.03
    assert up["by_kind"]["SET_ATTITUDE_TARGET"]["sent"] > 100
    # the SITL's motion capture shares the port but is not the radio's: it bypasses it
    assert radio["bypassed"] > 500 and "ATT_POS_MOCAP" not in down["by_kind"]
    ctl_stats = stats_of(ctl, "control stats ")
    assert ctl_stats["lockstep"] is False and rc == ctl_stats["exit_code"]
    sitl.finish(timeout=30)
    assert stats_of(sitl)["links"]["uplink"]["lost"] == 0  # the SITL's own radio: lossless


def test_control_against_a_tcp_autopilot_url_applies_its_radio(procs):  # noqa: F811
    sitl, port = procs.sitl()
    bridge = start_flypend(
        "radio", "tcpin:127.0.0.1:0", f"udpout:127.0.0.1:{port}", "--latency", "0", "--loss", "0"
    )
    procs.children.append(bridge)
    m = bridge.wait_for(r"A \(ground\): \S+ -> \('127\.0\.0\.1', (\d+)\)", timeout=30)
    ctl = start_flypend(
        "control", "--connect", f"tcp:127.0.0.1:{m.group(1)}", "--radio", "esp8266",
        "--loss", "0.1", "--duration", "2",
    )  # fmt: skip
    procs.children.append(ctl)
    ctl.finish(timeout=90, sig=None)
    up = _client_radio(ctl)["uplink"]
    assert within(up["lost"], up["sent"], 0.1) and up["sent"] > 50, up
    assert up["mean_latency_s"] >= 0.002  # the WiFi's 2 ms, plus the 921600 baud UART
    assert bridge.finish(timeout=10, sig=signal.SIGINT) == 0
    bridged = stats_of(bridge, "[radio] stats ")["uplink"]
    assert bridged["sent"] == up["delivered"]  # what the client's radio let through
