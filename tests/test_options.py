"""Typed monitor options: declared per monitor, checked once, reached from every command."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from collide.cli import app
from collide.cli.options import build_settings
from collide.errors import CollideError, ConfigError, MonitorError
from collide.monitors import MONITORS, MonitorSettings
from collide.monitors.direct import DirectOptions
from collide.monitors.energy import EnergyOptions
from collide.monitors.optiontypes import OPTION_TYPES, FrictionOptions, known_keys

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
runner = CliRunner()


def _one_error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), output
    return lines[0]


def test_every_monitor_declares_its_options():
    assert set(MONITORS) <= set(OPTION_TYPES) and OPTION_TYPES["friction"] is FrictionOptions
    assert OPTION_TYPES["abs-torque"].names() == ("torque",) and "energy_form" in OPTION_TYPES["energy"].names()
    for key in ("energy_form", "ddq", "direct_filter", "torque_change_cutoff_hz", "torque", "tube_signal",
                "friction_highpass_hz", "friction_velocity"):  # fmt: skip
        assert key in known_keys(), key


def test_unknown_keys_are_one_line_errors_that_list_the_known_ones():
    with pytest.raises(ConfigError) as err:
        MonitorSettings(options={"energy_fom": "kinetic"})
    text = str(err.value)
    assert "\n" not in text and "'energy_fom'" in text and "energy_form" in text and "ddq" in text, text
    with pytest.raises(
        ConfigError, match=r"'energy' has no option 'ddq' \(its options: bandpass_hz, torque, energy_form\)"
    ):
        MonitorSettings(options={"energy.ddq": "backward"})
    with pytest.raises(ConfigError, match="no monitor 'nope'"):
        MonitorSettings(options={"nope.ddq": "backward"})
    with pytest.raises(ConfigError, match="'momentum' has no option 'torque' \\(its options: bandpass_hz\\)"):
        MonitorSettings(options={"momentum.torque": "tau_m"})


def test_values_are_checked_and_typed_once():
    with pytest.raises(MonitorError, match="energy_form='potential' must be one of total, kinetic"):
        MonitorSettings(options={"energy_form": "potential"})
    with pytest.raises(CollideError, match="torque='tau_x' must be one of tau_J, tau_m"):
        MonitorSettings(options={"torque": "tau_x"})
    with pytest.raises(ConfigError, match="friction_velocity"):  # the identification's own error class
        MonitorSettings(options={"friction_velocity": "-1"})
    s = MonitorSettings(options={"torque_change_cutoff_hz": "0", "energy_form": "kinetic"})
    assert s.option("torque-change", "torque_change_cutoff_hz") == 0.0
    assert s.options_of(EnergyOptions, "energy").energy_form == "kinetic"
    assert s.options_of(DirectOptions, "direct") == DirectOptions()  # nothing set: the defaults


def test_a_plain_key_sets_every_monitor_that_has_it_and_name_key_one():
    s = MonitorSettings(options={"torque": "tau_m", "direct.torque": "tau_J"})
    assert s.option("energy", "torque") == "tau_m" and s.option("friction", "torque") == "tau_m"
    assert s.option("direct", "torque") == "tau_J"
    s = MonitorSettings(options={"direct.ddq": "backward"})
    assert s.options_of(DirectOptions, "direct").ddq == "backward" and s.option(None, "ddq") == "backward"


def _analyze(tmp_path, log, *args):
    out = tmp_path / "a.json"
    r = runner.invoke(app, ["analyze", str(SAMPLES / log), "--json", str(out), "-q", *args])
    assert r.exit_code == 0, r.output
    return {m["name"]: m for m in json.loads(out.read_text())["monitors"]}


def test_analyze_reaches_the_options(tmp_path):
    plain = _analyze(tmp_path, "hit-link6.mcap", "-m", "direct")["direct"]
    raw = _analyze(tmp_path, "hit-link6.mcap", "-m", "direct", "--option", "direct.direct_filter=none")["direct"]
    assert plain["thresholds"] != raw["thresholds"]  # eq. 31 unfiltered: other noise, other thresholds
    r = runner.invoke(app, ["analyze", str(SAMPLES / "hit-link6.mcap"), "--option", "direct.filter=none"])
    assert r.exit_code == 1 and "'direct' has no option 'filter'" in _one_error_line(r.output)


def test_analyze_runs_the_torque_tube_with_a_reference(tmp_path):
    """It was skipped, with a hint to a --reference that analyze did not have."""
    skipped = _analyze(tmp_path, "hit-moving.mcap", "-m", "torque-tube", "-m", "momentum")["torque-tube"]
    assert "--reference LOG" in skipped["skipped"]
    ran = _analyze(tmp_path, "hit-moving.mcap", "-m", "torque-tube", "--reference", str(SAMPLES / "free-motion.mcap"))
    assert ran["torque-tube"]["skipped"] is None and ran["torque-tube"]["score"]["detected"] == 1


def test_the_virtual_sensor_frame_is_an_option(tmp_path):
    def frames(*args):
        m = _analyze(tmp_path, "hit-link6.mcap", "-m", "momentum", *args)["momentum"]
        settled = [e["isolation"]["settled"] for e in m["events"]]
        return [s["virtual_sensor_frame"] for s in settled]

    # the frame reaches eq. 66 (its wrench is reported for contacts on the last link only)
    assert frames() == ["panda_link7"] and frames("--sensor-frame", "panda_hand") == ["panda_hand"]
    r = runner.invoke(app, ["analyze", str(SAMPLES / "hit-link6.mcap"), "--sensor-frame", "wrist"])
    assert r.exit_code == 1 and "--sensor-frame 'wrist': no such frame" in _one_error_line(r.output)


def test_motor_inertia_is_an_option(panda, tmp_path):
    s = build_settings(panda, None, None, None, None, motor_inertia="0.5")
    assert s.motor_inertia == (0.5,) * 7
    assert build_settings(panda, None, None, None, None, motor_inertia="1,2,3,4,5,6,7").motor_inertia[6] == 7.0
    log = str(SAMPLES / "flexible-free.mcap")
    base = _analyze(tmp_path, "flexible-free.mcap", "-m", "total-momentum")["total-momentum"]
    heavy = _analyze(tmp_path, "flexible-free.mcap", "-m", "total-momentum", "--motor-inertia", "5")["total-momentum"]
    assert base["skipped"] is None and heavy["skipped"] is None and base["thresholds"] != heavy["thresholds"]
    r = runner.invoke(app, ["compare", log, "-m", "total-momentum", "--motor-inertia", "1,2"])
    assert r.exit_code == 1 and "--motor-inertia: expected 1 or 7 values, got 2" in _one_error_line(r.output)


def test_calibrate_threshold_reaches_the_friction_options(tmp_path):
    out = tmp_path / "f.toml"
    args = ["calibrate-threshold", str(SAMPLES / "free-motion.mcap"), "--friction", "-m", "momentum",
            "--no-validate", "-o", str(out), "-q", "--option", "friction_velocity=0.05"]  # fmt: skip
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert tomllib.loads(out.read_text())["friction"]["velocity"] == [0.05] * 7
    r = runner.invoke(app, [*args[:-1], "friction_velocity=fast"])
    assert r.exit_code == 1 and "friction_velocity='fast'" in _one_error_line(r.output)


def test_compare_keeps_its_option_syntax(tmp_path):
    out = tmp_path / "c.json"
    r = runner.invoke(app, ["compare", str(SAMPLES / "hit-link6.mcap"), "-m", "energy", "-q", "--json", str(out),
                            "--option", "energy_form=kinetic"])  # fmt: skip
    assert r.exit_code == 0, r.output
    notes = json.loads(out.read_text())["monitors"][0]["notes"]
    assert any("eq. 28" in n for n in notes), notes
