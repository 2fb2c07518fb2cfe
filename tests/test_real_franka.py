"""collide on real Franka Panda recordings with glove contact labels (../shared/datasets/franka-tactile)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from collide.cli import app
from conftest import FRANKA_TACTILE, requires_franka_tactile

pytestmark = requires_franka_tactile()


@pytest.mark.slow
def test_link_momentum_sees_the_touches_without_false_alarms(tmp_path):
    """Every file, automatic thresholds: most labelled touches found, none invented, by ours and Franka's own.

    The automatic rule's spread includes the touches (about half of each file is labelled contact),
    so it is loose for both; thresholds calibrated on other files catch every touch (test below).
    """
    totals = {"link-momentum": [0, 0, 0], "tau_ext_ref": [0, 0, 0]}
    for csv in sorted(FRANKA_TACTILE.glob("touch_*.csv")):
        out = tmp_path / f"{csv.stem}.json"
        r = CliRunner().invoke(app, ["analyze", str(csv), "--json", str(out)], catch_exceptions=False)
        assert r.exit_code == 0, r.output
        doc = json.loads(out.read_text())
        assert doc["rate_hz"] == pytest.approx(200.0, rel=0.01)
        by_name = {m["name"]: m for m in doc["monitors"]}
        assert set(by_name) == set(totals)  # the default observer for tau_J, and the robot's own row
        for name, (found, missed, false) in ((n, totals[n]) for n in totals):
            s = by_name[name]["score"]
            totals[name] = [found + s["detected"], missed + s["missed"], false + s["false"]]
        assert by_name["link-momentum"]["score"]["false"] == 0, csv.name
    for name in totals:
        found, missed, false = totals[name]
        assert found / (found + missed) >= 0.7 and false == 0, totals


@pytest.mark.slow
def test_thresholds_calibrated_on_three_recordings_catch_the_light_touches_of_the_fourth(tmp_path):
    """eq. 54 out of sample: mu_max over the label==0 stretches of a4, b9, c3 + 0.3 Nm, applied to f3."""
    th = tmp_path / "th.toml"
    train = [str(FRANKA_TACTILE / f"touch_{k}.csv") for k in ("a4", "b9", "c3")]
    r = CliRunner().invoke(app, ["calibrate-threshold", *train, "--out", str(th), "--margin", "0.3"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "f3.json"
    r = CliRunner().invoke(app, ["analyze", str(FRANKA_TACTILE / "touch_f3.csv"), "--thresholds", str(th),
                                 "--json", str(out)])  # fmt: skip
    assert r.exit_code == 0, r.output
    score = {m["name"]: m["score"] for m in json.loads(out.read_text())["monitors"]}["link-momentum"]
    assert score["detected"] >= 14 and score["false"] == 0, score
