"""`collide simulate`: presets list, one log written and readable, errors as one line and exit 1."""

from __future__ import annotations

import json

import numpy as np
from mcap.reader import make_reader
from typer.testing import CliRunner

from collide.cli import app
from collide.simulate import PRESETS

runner = CliRunner()


def test_list_shows_every_preset():
    r = runner.invoke(app, ["simulate", "--list"])
    assert r.exit_code == 0, r.output
    for name in PRESETS:
        assert name in r.output


def test_writes_a_log_with_the_options(tmp_path):
    out = tmp_path / "hit.mcap"
    r = runner.invoke(
        app, ["simulate", "link4-impact", "--out", str(out), "--duration", "1.5", "--rate", "500", "--seed", "3"]
    )
    assert r.exit_code == 0, r.output
    assert "wrote" in r.output and "link 4" in r.output
    with open(out, "rb") as f:
        reader = make_reader(f)
        counts = reader.get_summary().statistics.channel_message_counts
        channels = {c.id: c.topic for c in reader.get_summary().channels.values()}
        ((_, _, msg),) = reader.iter_messages(topics=["/collide/ground_truth/contacts"])
    per_topic = {channels[k]: v for k, v in counts.items()}
    assert per_topic["/joint_states"] == 751  # 1.5 s at 500 Hz, both ends
    doc = json.loads(msg.data)
    assert doc["seed"] == 3 and doc["scenario"] == "link4-impact"
    assert abs(np.linalg.norm(doc["contacts"][0]["force_world_n"]) - 40.0) < 1e-9


def test_errors_are_one_line_and_exit_1(tmp_path):
    for args, text in (
        (["simulate", "no-such-preset"], "unknown preset"),
        (["simulate", "free-motion", "--rate", "-5", "--out", str(tmp_path / "x.mcap")], "log rate"),
        (["simulate", "free-motion", "--effects", "sparkles"], "--effects"),
        (["simulate", "hit-at-rest", "--duration", "1.5", "--out", str(tmp_path / "x.mcap")], "outside the log"),
    ):
        r = runner.invoke(app, args)
        assert r.exit_code == 1, r.output
        assert text in r.output
    assert not list(tmp_path.iterdir())


def test_list_for_another_robot_names_what_it_cannot_run():
    r = runner.invoke(app, ["simulate", "--list", "--robot", "ur5"])
    assert r.exit_code == 0, r.output
    assert "presets for ur5" in r.output and "link6-impact" in r.output
    assert "not for ur5: link7-impact" in r.output and "6 links" in r.output
    r = runner.invoke(app, ["simulate", "free-motion", "--robot", "kuka"])
    assert r.exit_code == 1 and "unknown robot 'kuka'" in r.output
