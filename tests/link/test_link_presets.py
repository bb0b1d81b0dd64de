"""Radio presets: SiK's TDM timings as its firmware computes them, every field with a
source, and ``--radio`` on the commands that build a scenario."""

from __future__ import annotations

import pytest

from flypend.harness.cli.main import build_parser
from flypend.harness.cli.options import scenario_overrides
from flypend.harness.scenario import load_scenario
from flypend.link.presets import HARDWARE_FIELDS, PRESETS, preset, sik_timing


def test_sik_timing_is_tdm_init_of_the_firmware():
    # tdm.c tdm_init() by hand, 64 kbit/s, no ECC:
    # ticks_per_byte = (8 + 8e6/64000)/16 + 1 = 133//16 + 1 = 9
    # packet_latency = (8 + 5)*9 + 13 = 130; silence = 260
    # window = 3*(130 + 250*9) = 7140 (< MAX_WINDOW 131 ms = 8122 ticks)
    # packet_latency += (16 - 10)/2 * 9 -> 157
    t = sik_timing(64, False)
    assert (t.ticks_per_byte, t.packet_latency, t.silence_period) == (9, 157, 260)
    assert (t.tx_window_width, t.max_data_packet_length) == (7140, 250)
    assert t.round_s == pytest.approx(2 * (7140 + 260) * 16e-6)
    # with ECC: ticks 18, latency 130 + 4*18 = 202, payload 252/2 - 8 = 118,
    # window 3*(202 + 118*18) = 6978, silence 404, latency + 3*18 = 256
    e = sik_timing(64, True)
    assert (e.ticks_per_byte, e.packet_latency, e.silence_period) == (18, 256, 404)
    assert (e.tx_window_width, e.max_data_packet_length) == (6978, 118)
    assert e.payload_bps == 32000.0  # Golay 24/12: half the air rate
    # 250 kbit/s: ticks (8 + 32)//16 + 1 = 3, latency 52, window 3*(52 + 750) = 2406
    f = sik_timing(250, False)
    assert (f.ticks_per_byte, f.tx_window_width, f.packet_latency) == (3, 2406, 61)
    # a slow rate hits MAX_WINDOW: 16 kbit/s wants 25287 ticks, gets 131 * 62 = 8122
    assert sik_timing(16, False).tx_window_width == 131 * 62
    with pytest.raises(ValueError, match="air rates"):
        sik_timing(100, False)


def test_every_preset_field_has_a_source_and_builds_a_valid_radio():
    assert {"paper", "esp8266"} <= set(PRESETS)
    assert {f"sik-{r}{e}" for r in (64, 128, 250) for e in ("", "-ecc")} <= set(PRESETS)
    for p in PRESETS.values():
        assert set(p.uplink) | set(p.downlink) <= set(p.sources), p.name
        for d in ("uplink", "downlink"):
            cfg = p.config(d)
            assert cfg.loss_rate == 0.001  # channel conditions are not the preset's
            assert set(p.fields_for(d)) == set(HARDWARE_FIELDS)
    sik = preset("sik-64")
    up, down = sik.config("uplink"), sik.config("downlink")
    assert down.tdm_offset_s == pytest.approx(up.tdm_round_s / 2)  # windows alternate
    assert (up.serial_bps, up.packet_bytes, up.queue_limit_bytes) == (57600.0, 250, 1850)
    assert up.overhead_bytes == 8 + 2 + 2 + 1 + 2 + 2  # preamble, sync, header, len, CRC, trailer
    assert preset("paper").config("uplink").latency_s == 0.020
    with pytest.raises(ValueError, match="no radio preset 'sik-65'; known: paper"):
        preset("sik-65")


def scenario_of(*argv):
    args = build_parser().parse_args(list(argv))
    return load_scenario(getattr(args, "scenario", None) or "hover", scenario_overrides(args))


@pytest.mark.parametrize(
    "command", [["run", "hover"], ["sitl"], ["control", "--connect", "udpout:127.0.0.1:1"]]
)
def test_radio_option_puts_the_preset_under_the_flags(command):
    sc = scenario_of(*command, "--radio", "sik-128-ecc", "--loss", "0.05")
    p = preset("sik-128-ecc")
    assert sc.uplink.tdm_window_s == p.config("uplink").tdm_window_s
    assert sc.downlink.tdm_offset_s == p.config("downlink").tdm_offset_s
    assert sc.uplink.loss_rate == 0.05 and sc.uplink.latency_s == 0.0
    sc = scenario_of(*command, "--radio", "sik-64", "--set", "uplink.serial_bps=115200")
    assert sc.uplink.serial_bps == 115200 and sc.downlink.serial_bps == 57600  # --set last
    # the mocap feed is not the radio
    assert sc.mocap.link.bandwidth_bps is None and sc.mocap.link.latency_s == 0.010


def test_sweep_takes_the_radio_preset_with_its_latency_as_the_axis(tmp_path, monkeypatch):
    from flypend.harness.cli import sweep as sweep_cli

    seen = {}

    def fake_build_config(scenario, **kw):
        seen.update(kw)
        raise SystemExit(0)  # stop before any run

    monkeypatch.setattr("flypend.harness.sweeps.config.build_config", fake_build_config)
    args = build_parser().parse_args(["sweep", "--radio", "sik-64", "--loss", "0,0.1"])
    with pytest.raises(SystemExit):
        sweep_cli._sweep_run(args)
    ov = dict(seen["overrides"])
    assert seen["latency"] == (0.0,) and "uplink.latency_s" not in ov
    assert ov["uplink.tdm_round_s"] == preset("sik-64").config("uplink").tdm_round_s
    # one latency for both directions: a preset whose directions differ needs --latency
    args = build_parser().parse_args(["sweep", "--radio", "esp8266"])
    with pytest.raises(ValueError, match="give --latency"):
        sweep_cli._sweep_run(args)


def test_unknown_preset_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["run", "hover", "--radio", "wifi"])
    assert e.value.code == 2
    assert "no radio preset 'wifi'" in capsys.readouterr().err
