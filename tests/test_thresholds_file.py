"""The thresholds file: read once, written once, its recorded settings applied or contradicted loudly."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.calibration import Peak, SampleSet, calibrate, thresholds_file, thresholds_toml
from collide.calibration import Run as CalRun
from collide.cli import app
from collide.cli.options import build_settings, robot_name
from collide.detect import calibrate_thresholds
from collide.errors import ConfigError
from collide.thresholds_file import RECORDED, MonitorEntry, ThresholdsFile

DATA = Path(__file__).resolve().parent / "data"
SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
K25 = DATA / "thresholds-k_o-25.toml"  # written by calibrate-threshold --k-o 25 before issue 12
V0 = DATA / "thresholds-format-v0.toml"  # written by the old detect.format_thresholds_toml
runner = CliRunner()


def load_thresholds(path, monitor, n_columns):
    return ThresholdsFile.load(path).thresholds(monitor, n_columns)


def test_files_written_before_issue_12_still_load():
    old = ThresholdsFile.load(V0)
    th = old.thresholds("momentum", 7)
    assert np.allclose(th.values, np.linspace(1.0, 2.0, 7), rtol=1e-5) and th.center is None and th.settle_s == 0.0
    assert old.robot == "panda" and dict(old.settings) == {}  # no recorded settings: the defaults apply
    assert [old.resolve(r.key, None) for r in RECORDED] == [50.0, "rnea", "raw"]
    cal = ThresholdsFile.load(K25)
    assert dict(cal.settings) == {"k_o": 25.0, "beta_method": "rnea", "variant": "raw"}
    mom = cal.thresholds("momentum", 7)
    assert mom.values[0] == pytest.approx(0.300007) and mom.center is not None and mom.settle_s == pytest.approx(0.2)
    assert cal.thresholds("energy", 1).values.shape == (1,)
    with pytest.raises(ConfigError, match="no threshold for monitor 'direct'"):
        cal.thresholds("direct", 7)


def test_a_file_dumps_what_it_loads():
    for path in (K25, V0):
        first = ThresholdsFile.load(path)
        again = ThresholdsFile.from_dict(tomllib.loads(first.dumps()), path)
        assert again.robot == first.robot and dict(again.settings) == dict(first.settings)
        assert {k: dict(v.values) for k, v in again.monitors.items()} == {
            k: dict(v.values) for k, v in first.monitors.items()
        }


def test_the_calibration_writes_through_the_file_type_with_its_settings():
    rng = np.random.default_rng(0)
    t = np.arange(500) * 1e-3
    mu = 0.8 + rng.normal(0.0, 0.02, (500, 2))
    run = CalRun("a.mcap", t, mu, np.ones(500, dtype=bool), None)
    cal = calibrate("momentum", "Nm", [run], margin=0.1, bias="median")
    tf = thresholds_file("panda", [cal], {"k_o": 25.0, "beta_method": "rnea", "variant": "highpass"})
    assert thresholds_toml("panda", [cal], {"k_o": 25.0, "beta_method": "rnea", "variant": "highpass"}) == tf.dumps()
    back = ThresholdsFile.from_dict(tomllib.loads(tf.dumps()))
    assert dict(back.settings) == {"k_o": 25.0, "beta_method": "rnea", "variant": "highpass"}
    th = back.thresholds("momentum", 2)
    assert np.allclose(th.values, cal.threshold, rtol=1e-5) and np.allclose(th.center, cal.center, rtol=1e-5)
    assert isinstance(cal.peaks[0], Peak) and isinstance(cal.samples[0], SampleSet)


def test_recorded_settings_apply_when_no_option_is_given_and_a_contradiction_is_one_error(panda):
    tf = ThresholdsFile.load(K25)
    settings = build_settings(panda, None, None, None, None, tf)
    assert (settings.k_o, settings.beta_method, settings.variant) == (25.0, "rnea", "raw")
    assert build_settings(panda, 25, None, None, None, tf).k_o == 25.0  # the same value: fine
    with pytest.raises(ConfigError) as err:
        build_settings(panda, 50.0, None, None, None, tf)
    text = str(err.value)
    assert "\n" not in text and "--k-o 50" in text and "k_o = 25" in text and "drop --k-o" in text, text
    with pytest.raises(ConfigError, match="--variant highpass contradicts .* variant = raw"):
        build_settings(panda, None, None, "highpass", None, tf)
    assert build_settings(panda, None, None, None, None).k_o == 50.0  # no file: the defaults


def test_the_robot_of_the_file_is_applied_or_checked(panda, tmp_path):
    ur5 = tmp_path / "ur5.toml"
    ur5.write_text('robot = "ur5"\nk_o = 50.0\n[monitors.momentum]\nthreshold = 1.0\n')
    tf = ThresholdsFile.load(ur5)
    assert robot_name(None, None, tf) == "ur5" and robot_name("panda", None, tf) == "panda"
    assert robot_name(None, None, ThresholdsFile.load(V0)) == "panda" and robot_name(None, None, None) == "panda"
    with pytest.raises(ConfigError, match="calibrated on robot 'ur5', the model is 'panda'"):
        build_settings(panda, None, None, None, None, tf)


def _analyze_json(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    r = runner.invoke(app, ["analyze", str(SAMPLES / "hit-link6.mcap"), "-m", "momentum", "--json", str(out), *args])
    assert r.exit_code == 0, r.output
    m = json.loads(out.read_text())["monitors"][0]
    return [e["t_detect_s"] for e in m["events"]]


def test_a_k_o_25_file_used_alone_runs_at_25(tmp_path):
    """Measured before: the file was applied at K_O = 50, another detection time on hit-link6."""
    alone = _analyze_json(tmp_path, "alone", "--thresholds", str(K25))
    at_25 = _analyze_json(tmp_path, "at25", "--thresholds", str(K25), "--k-o", "25")
    plain = tmp_path / "plain.toml"  # the same thresholds without the recorded K_O: runs at 50
    plain.write_text("\n".join(line for line in K25.read_text().splitlines() if not line.startswith("k_o")))
    at_50 = _analyze_json(tmp_path, "at50", "--thresholds", str(plain))
    assert alone == at_25 and len(alone) == 1
    assert at_50 != alone  # K_O changes the detection time: the test can tell the two apart


def test_a_k_o_50_file_at_k_o_150_is_a_one_line_error(tmp_path):
    """Measured before: 3 false events on a collision-free log and the real hit missed, without a word."""
    k50 = tmp_path / "k50.toml"
    k50.write_text(K25.read_text().replace("k_o = 25.0", "k_o = 50.0"))
    for command in ("analyze", "compare"):
        r = runner.invoke(app, [command, str(SAMPLES / "free-motion.mcap"), "-m", "momentum",
                                "--thresholds", str(k50), "--k-o", "150"])  # fmt: skip
        assert r.exit_code == 1, r.output
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), r.output
        assert "--k-o 150" in lines[0] and "k_o = 50" in lines[0] and "k50.toml" in lines[0], lines[0]


def test_compare_applies_the_files_settings(tmp_path):
    outs = []
    for name, extra in (("alone", []), ("explicit", ["--k-o", "25"])):
        out = tmp_path / f"{name}.json"
        r = runner.invoke(app, ["compare", str(SAMPLES / "hit-link6.mcap"), "-m", "momentum", "--thresholds",
                                str(K25), "--json", str(out), *extra])  # fmt: skip
        assert r.exit_code == 0, r.output
        rows = json.loads(out.read_text())["monitors"]
        outs.append([(r["name"], r["detected"], r["delay_ms_median"]) for r in rows])
    assert outs[0] == outs[1]


# ---- reading: the checks (moved from test_detect.py) ----


def test_calibrated_thresholds_round_trip_through_toml(tmp_path):
    rng = np.random.default_rng(3)
    runs = [rng.normal(0, 0.1, (500, 7)), rng.normal(0, 0.2, (500, 7))]
    mu_max, eps = calibrate_thresholds(runs, epsilon_safe=0.5)
    assert np.allclose(eps, mu_max + 0.5) and np.all(mu_max >= np.abs(runs[1]).max(axis=0))
    path = tmp_path / "th.toml"
    entry = MonitorEntry({"threshold": eps.tolist(), "mu_max": mu_max.tolist(), "epsilon_safe": 0.5, "unit": "Nm"})
    path.write_text(ThresholdsFile(robot="panda", monitors={"link-momentum": entry}).dumps())
    loaded = load_thresholds(path, "link-momentum", 7)
    assert np.allclose(loaded.values, eps, rtol=1e-5)
    with pytest.raises(ConfigError, match="no threshold for monitor 'momentum'"):
        load_thresholds(path, "momentum", 7)


def test_bad_threshold_files_are_config_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("threshold = [1, 2")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_thresholds(bad, "momentum", 7)
    short = tmp_path / "short.toml"
    short.write_text("threshold = [1, 2, 3]")
    with pytest.raises(ConfigError, match="expected 7 positive values"):
        load_thresholds(short, "momentum", 7)
    one = tmp_path / "one.toml"
    one.write_text("threshold = 2.5")
    assert np.allclose(load_thresholds(one, "momentum", 7).values, 2.5)
    with pytest.raises(ConfigError, match="not found"):
        load_thresholds(tmp_path / "missing.toml", "momentum", 7)
    bad.write_text("[monitors.m]\nthreshold = [1, 1]\ncenter = [0.1, 0.2, 0.3]\n")
    with pytest.raises(ConfigError, match="center must be 2 finite values"):
        load_thresholds(bad, "m", 2)
    bad.write_text("[monitors.m]\nthreshold = [1, 1]\nsettle_s = -1\n")
    with pytest.raises(ConfigError, match="settle_s"):
        load_thresholds(bad, "m", 2)
    bad.write_text('k_o = "fast"\nthreshold = 1.0\n')
    with pytest.raises(ConfigError, match="k_o must be a number"):
        ThresholdsFile.load(bad)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('threshold = "abc"', r"expected 7 positive values, got 'abc'"),
        ("threshold = [[1, 2], [3]]", "expected 7 positive values"),
        ("threshold = [1, 2]", r"expected 7 positive values, got \[1.0, 2.0\]"),
        ("[monitors]\nmomentum = 5", "'monitors.momentum' is not a table"),
        ("monitors = 3", "'monitors' must be a table"),
    ],
)
def test_malformed_threshold_values_are_config_errors(tmp_path, text, pattern):
    path = tmp_path / "th.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=pattern):
        load_thresholds(path, "momentum", 7)


def test_threshold_path_that_is_a_folder_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_thresholds(tmp_path, "momentum", 7)
