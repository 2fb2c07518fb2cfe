"""`collide info` and inspect_log on real files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from collide.cli import app
from collide.io import inspect_log
from test_io_helpers import uniform_js, write_ros2_mcap


def test_inspect_log_fields(tmp_path: Path) -> None:
    p = write_ros2_mcap(
        tmp_path / "a.mcap",
        {"/joint_states": uniform_js("/joint_states", 1000, 1000.0), "/slow": uniform_js("/slow", 30, 30.0)},
    )
    li = inspect_log(p)
    names = [t.name for t in li.topics]
    assert names == ["/joint_states", "/slow"]
    js = li.topics[0]
    assert js.count == 1000 and js.rate_hz == pytest.approx(1000.0) and js.type == "sensor_msgs/msg/JointState"
    assert li.duration_s == pytest.approx(0.999)
    assert li.read_error is not None and "--signal" in li.read_error  # two JointState topics: no default
    li2 = inspect_log(p, bindings={"q": "/joint_states.position", "tau_J": "/slow.effort"})
    assert li2.read_error is None
    assert {(s.signal, s.how) for s in li2.signals} >= {("q", "--signal"), ("tau_J", "--signal")}
    assert any("/slow is recorded at 30 Hz" in w and "detection delays cannot be judged" in w for w in li2.warnings)
    assert li2.joint_names[0] == "panda_joint1"


def test_info_cli_30hz_franka_like(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "slow.mcap", {"/franka_states": uniform_js("/franka_states", 90, 30.0)})
    r = CliRunner().invoke(app, ["info", str(p)])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())
    assert "/franka_states" in out and "90" in out and "30.0" in out
    assert "auto" in out and "/franka_states.position" in out
    assert "detection delays cannot be judged" in out


def test_info_cli_gaps_and_simulator_metadata(tmp_path: Path) -> None:
    msgs = uniform_js("/joint_states", 400, 1000.0)
    msgs = msgs[:100] + msgs[200:]
    b = {"q": "/joint_states.position", "tau_m": "/joint_states.effort"}
    p = write_ros2_mcap(
        tmp_path / "g.mcap",
        {"/joint_states": msgs},
        metadata={"collide": {"layout": "rigid", "bindings": json.dumps(b), "format_version": "1"}},
    )
    r = CliRunner().invoke(app, ["info", str(p)])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())
    assert "metadata" in out and "gap" in out and "0.101 s" in out
    assert "ground truth" not in out  # no ground-truth channels in this log


def test_info_cli_bad_signal_option(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "a.mcap", {"/js": uniform_js("/js", 10, 100.0)})
    r = CliRunner().invoke(app, ["info", str(p), "--signal", "qq=/js.position"])
    assert r.exit_code == 1 and "unknown signal 'qq'" in r.output


def test_info_cli_franka_tactile() -> None:
    csv = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile" / "touch_a4.csv"
    if not csv.is_file():
        pytest.skip("franka-tactile dataset not present")
    r = CliRunner().invoke(app, ["info", str(csv)])
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())
    assert "ground truth: 15 contacts" in out and "-tau_ext0..tau_ext6" in out and "200.0 Hz" in out
