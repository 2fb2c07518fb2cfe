"""`collide compare`: rows built from real monitor runs on simulated logs with ground truth."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.cli import app
from collide.compare import PAPER_TABLE, classify_contact, compare_monitors
from collide.monitors import MONITORS, MonitorSettings
from collide.simulate import Q_READY, ContactSpec, Scenario, Trajectory, simulate, write_log
from conftest import FRANKA_TACTILE, requires_franka_tactile

TURN_J1 = Trajectory(kind="quintic", q0=Q_READY, q1=(0.9,) + tuple(Q_READY[1:]), t0_s=0.1, T_s=1.1)
HOLD = Trajectory(kind="hold", q0=Q_READY)


def _scenario(
    name: str, trajectory: Trajectory, direction=None, contact: bool = True, point=(0.0, -0.08, 0.0)
) -> Scenario:
    contacts = (
        (ContactSpec(link=4, peak_force_n=50.0, t_start_s=0.4, duration_s=0.4, direction_world=direction, point=point),)
        if contact
        else ()
    )
    return Scenario(name=name, duration_s=1.3, trajectory=trajectory, contacts=contacts)


@pytest.fixture(scope="module")
def sims():
    """At rest, orthogonal to the motion (eq. 30), and a contact-free run of the orthogonal motion."""
    return {
        "rest": simulate(_scenario("rest", HOLD, point=(-0.08, 0.0, 0.0))),
        "ortho": simulate(_scenario("ortho", TURN_J1, (0.0, 0.0, -1.0))),
        "free": simulate(_scenario("free", TURN_J1, contact=False)),
    }


def test_contact_classes_from_ground_truth(panda, sims):
    rest, ortho = sims["rest"].recording, sims["ortho"].recording
    c_rest = classify_contact(panda, rest, rest.ground_truth.contacts[0])
    c_ortho = classify_contact(panda, ortho, ortho.ground_truth.contacts[0])
    assert c_rest.at_rest and not c_rest.orthogonal
    assert not c_ortho.at_rest and c_ortho.orthogonal and c_ortho.max_speed_m_s > 0.05
    assert c_ortho.max_abs_cos is not None and c_ortho.max_abs_cos < 1e-6  # vertical force, horizontal V_c


def test_compare_rows(panda, sims):
    recs = [sims["rest"].recording, sims["ortho"].recording]
    settings = MonitorSettings(reference_runs=(sims["free"].recording,))
    c = compare_monitors(recs, panda, sorted(MONITORS), settings)
    rows = {r.name: r for r in c.rows}
    assert set(rows) == set(MONITORS)
    assert c.ground_truth
    # rigid logs: the flexible-only monitors are skipped with their reason
    for name in ("link-momentum", "total-momentum", "motor-friction"):
        assert rows[name].skipped and "needs" in rows[name].skipped
    mom = rows["momentum"]
    assert (mom.score.detected, mom.score.missed, mom.score.false) == (2, 0, 0)
    assert mom.at_rest == (1, 1) and mom.orthogonal == (1, 1)
    assert mom.link_accuracy == 1.0 and mom.us_per_sample is not None and mom.us_per_sample > 0
    assert mom.score.delay_ms_median is not None and 0 <= mom.score.delay_ms_median < 200
    energy = rows["energy"]
    assert energy.orthogonal == (0, 1)  # eq. 30: F_ext orthogonal to V_c is not seen
    assert energy.link_accuracy is None and not energy.isolates
    # the torque tube runs where the reference follows the same trajectory, skips the other log
    tube = rows["torque-tube"]
    assert tube.logs_run == 1 and tube.score.detected == 1
    assert any("another trajectory" in n for n in tube.notes)
    assert rows["momentum"].rated is PAPER_TABLE["momentum"]
    d = c.as_dict()
    for key in (
        "name",
        "needs",
        "us_per_sample",
        "detected",
        "missed",
        "false",
        "delay_ms_median",
        "delay_ms_max",
        "link_accuracy",
    ):
        assert key in d["monitors"][0]
    json.dumps(d)


def test_reference_row_from_tau_ext_ref(panda, sims):
    rec = sims["ortho"].recording
    rec = rec.with_signals(tau_ext_ref=rec.ground_truth.tau_ext)
    c = compare_monitors([rec], panda, ["momentum"], MonitorSettings())
    ref = c.rows[-1]
    assert ref.reference and ref.name == "tau_ext_ref"
    assert ref.score.detected == 1 and ref.us_per_sample is None


def test_without_ground_truth_rows_count_events(panda, sims):
    from dataclasses import replace

    rec = replace(sims["ortho"].recording, ground_truth=None)
    row = compare_monitors([rec], panda, ["momentum"], MonitorSettings()).rows[0]
    assert row.score is None and row.link_accuracy is None and row.at_rest is None
    assert row.events == 1 and row.us_per_sample is not None


def test_thresholds_file_for_listed_monitors_auto_for_others(panda, sims, tmp_path):
    path = tmp_path / "thr.toml"
    path.write_text("[monitors.momentum]\nthreshold = [1e6, 1e6, 1e6, 1e6, 1e6, 1e6, 1e6]\n")
    c = compare_monitors([sims["ortho"].recording], panda, ["momentum", "direct"], MonitorSettings(), path)
    rows = {r.name: r for r in c.rows}
    assert rows["momentum"].score.detected == 0 and "file" in rows["momentum"].thresholds
    assert rows["direct"].score.detected == 1 and "auto" in rows["direct"].thresholds


@pytest.mark.slow
def test_compare_cli_end_to_end(sims, tmp_path):
    logs = []
    for name, res in sims.items():
        logs.append(str(write_log(res, tmp_path / f"{name}.mcap")))
    out_json, out_csv = tmp_path / "cmp.json", tmp_path / "cmp.csv"
    r = CliRunner().invoke(
        app,
        [
            "compare",
            logs[0],
            logs[1],
            "--monitor",
            "all",
            "--reference",
            logs[2],
            "--json",
            str(out_json),
            "--csv",
            str(out_csv),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "momentum" in r.output and "skipped" in r.output
    doc = json.loads(out_json.read_text())
    names = [m["name"] for m in doc["monitors"]]
    assert sorted(names) == sorted(MONITORS)
    mom = next(m for m in doc["monitors"] if m["name"] == "momentum")
    assert mom["detected"] == 2 and mom["missed"] == 0 and mom["link_accuracy"] == 1.0
    rows = list(csv.reader(out_csv.open()))
    assert len(rows) == 1 + len(MONITORS) and rows[0][0] == "name"
    # monitor options reach the monitors: the kinetic-energy form (eq. 28) notes itself
    r2 = CliRunner().invoke(
        app, ["compare", logs[1], "-m", "energy", "--option", "energy_form=kinetic", "--json", str(out_json)]
    )
    assert r2.exit_code == 0, r2.output
    energy = json.loads(out_json.read_text())["monitors"][0]
    assert any("eq. 28" in n for n in energy["notes"])
    # a bad monitor name is one error line, exit 1
    bad = CliRunner().invoke(app, ["compare", logs[0], "--monitor", "nope"])
    assert bad.exit_code == 1 and "unknown monitor" in bad.output
    bad = CliRunner().invoke(app, ["compare", logs[0], "--beta-method", "nope"])
    assert bad.exit_code == 1 and "--beta-method 'nope' unknown" in bad.output
    assert np.isfinite(mom["us_per_sample"])


@requires_franka_tactile()
def test_real_touches_at_rest_energy_blind_link_momentum_sees(panda):
    """Real Panda, held pose, glove-labelled touches: eq. 30 at rest on real data."""
    from collide.io import read_log

    rec = read_log(FRANKA_TACTILE / "touch_a4.csv", joint_names=panda.joint_names)
    c = compare_monitors([rec], panda, ["energy", "link-momentum"], MonitorSettings())
    rows = {r.name: r for r in c.rows}
    n_touch = len(rec.ground_truth.contacts)
    assert n_touch >= 10 and rows["energy"].at_rest == (rows["energy"].score.detected, n_touch)
    assert rows["energy"].score.detected <= 1  # q-dot ~ 0: no power, no residual (eq. 27)
    assert rows["link-momentum"].score.detected >= 0.6 * n_touch and rows["link-momentum"].score.false == 0
    ref = rows["tau_ext_ref"]  # Franka's own estimate, as a reference row
    assert ref.reference and ref.score is not None


def test_compare_with_a_malformed_thresholds_file_is_one_error_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("monitors = 3\n")
    log = Path(__file__).resolve().parents[1] / "sample_logs" / "hit-moving.mcap"
    r = CliRunner().invoke(app, ["compare", str(log), "--thresholds", str(bad), "--monitor", "momentum"])
    assert r.exit_code == 1 and "must be a table" in r.output and "Traceback" not in r.output
