"""calibrate-threshold (eq. 54): provenance, margins, static bias, leave-one-log-out, ROC, TOML, CLI."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.calibration import (
    SETTLE_TIME_CONSTANTS,
    Run,
    calibrate,
    holdout,
    make_run,
    paired,
    roc,
    thresholds_toml,
)
from collide.cli import app
from collide.detect import detect_events
from collide.errors import ConfigError
from collide.io import read_log
from collide.monitors import MonitorSettings, get_monitor
from collide.scoring import Score
from collide.signals import Contact, GroundTruth
from collide.simulate import PRESETS, ContactSpec, Effects, Scenario, simulate, write_log
from collide.thresholds_file import ThresholdsFile
from conftest import FRANKA_TACTILE, requires_franka_tactile

RATE = 500.0
SPIKE = (400, 410)  # samples of the planted tau_m step in spiked.mcap (joint 3, +3 Nm)
runner = CliRunner()


def load_thresholds(path, monitor, n_columns):
    return ThresholdsFile.load(path).thresholds(monitor, n_columns)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Rigid Panda, 2 s at 500 Hz, 0.3 Nm torque noise: two free moves, one with two hits, one spiked."""
    folder = tmp_path_factory.mktemp("cal")
    traj = PRESETS["free-motion"].trajectory
    hits = (
        ContactSpec(link=4, peak_force_n=30.0, t_start_s=0.8, duration_s=0.2),
        ContactSpec(link=6, peak_force_n=10.0, t_start_s=1.4, duration_s=0.2),
    )
    out = {}
    for name, seed, contacts in (("free1", 1, ()), ("free2", 2, ()), ("hit", 3, hits)):
        scenario = Scenario(duration_s=2.0, rate_hz=RATE, trajectory=traj, effects=Effects(torque_noise_nm=0.3),
                            contacts=contacts)  # fmt: skip
        res = simulate(scenario, seed=seed)
        write_log(res, folder / f"{name}.mcap")
        if name == "free2":  # a hidden 'contact' no label knows of: +3 Nm on joint 3's torque for 20 ms
            tau = res.recording["tau_m"].copy()
            tau[SPIKE[0] : SPIKE[1], 2] += 3.0
            write_log(replace(res, recording=res.recording.with_signals(tau_m=tau)), folder / "spiked.mcap")
        out[name] = folder / f"{name}.mcap"
    out["spiked"] = folder / "spiked.mcap"
    return out


def _run(path, panda, name="momentum"):
    rec = read_log(path, joint_names=panda.joint_names)
    settings = MonitorSettings()
    return make_run(rec, get_monitor(name).run(rec, panda, settings).residual, settings.k_o)


def _synthetic(mu, log="syn", truth=None, dt=0.01, rest=None):
    t = np.arange(mu.shape[0]) * dt
    return Run(log=log, t_s=t, mu=mu, free=t >= 0.1, rest=rest, truth=truth, what="test", settle_s=0.1)


def test_provenance_names_the_log_and_sample_of_a_planted_spike(logs, panda):
    runs = [_run(logs["free1"], panda), _run(logs["spiked"], panda), _run(logs["hit"], panda)]
    cal = calibrate("momentum", "Nm", runs, margin=0.3)
    peak = cal.peaks[2]  # joint 3
    # the observer's first-order response peaks at the end of the 20 ms step: ~3 (1 - e^-1) Nm
    assert peak.log == "spiked.mcap" and SPIKE[0] + 5 <= peak.index <= SPIKE[1] + 2, peak
    assert peak.t_s == pytest.approx(peak.index / RATE, abs=1e-9)
    assert cal.mu_max[2] == pytest.approx(3.0 * (1 - np.exp(-50.0 * 0.02)), rel=0.15)
    assert all(p.log != "spiked.mcap" or j == 2 for j, p in enumerate(cal.peaks) if p.value > 0.5)
    # the hit log calibrates only outside its two contacts (+ 5/k_O decay) and past the start-up
    hit = cal.samples[2]
    assert hit.what == "outside ground-truth contacts"
    assert hit.used == pytest.approx(1001 - 50 - 2 * (100 + 50), abs=4)
    assert max(p.value for p in cal.peaks if p.log == "hit.mcap") < 0.3  # its hits left no trace


def test_absolute_and_relative_margins_add():
    mu = np.zeros((200, 2))
    mu[50, 0], mu[60, 1] = 1.0, -2.0
    cal = calibrate("m", "Nm", [_synthetic(mu)], margin=0.3, margin_rel=0.1)
    assert np.allclose(cal.mu_max, [1.0, 2.0])
    assert np.allclose(cal.epsilon_safe, [0.4, 0.5]) and np.allclose(cal.threshold, [1.4, 2.5])
    assert np.allclose(calibrate("m", "Nm", [_synthetic(mu)], margin=0.0, margin_rel=0.5).threshold, [1.5, 3.0])
    for bad in ({"margin": -0.1}, {"margin": float("nan")}, {"margin_rel": -1.0}):
        with pytest.raises(ConfigError, match="margin"):
            calibrate("m", "Nm", [_synthetic(mu)], **bad)


def test_bias_centre_round_trips_through_toml_and_changes_detection(tmp_path):
    rng = np.random.default_rng(0)
    free = 0.8 + rng.normal(0.0, 0.02, (500, 1))  # a model-error offset of 0.8 Nm
    cal = calibrate("m", "Nm", [_synthetic(free)], margin=0.1, bias="median")
    plain = calibrate("m", "Nm", [_synthetic(free)], margin=0.1, bias="none")
    assert cal.center[0] == pytest.approx(0.8, abs=0.01) and cal.mu_max[0] < 0.1
    assert plain.center is None and plain.mu_max[0] > 0.85
    path = tmp_path / "th.toml"
    path.write_text(thresholds_toml("panda", [cal]))
    loaded = load_thresholds(path, "m", 1)
    assert np.allclose(loaded.center, cal.center, rtol=1e-5) and np.allclose(loaded.values, cal.threshold, rtol=1e-5)
    assert loaded.settle_s == pytest.approx(0.1)
    # a push against the offset: mu drops from 0.8 to 0.4 Nm. Around the centre it is 0.4 off
    # (> 0.1 + noise); against eq. 54 without a centre, |0.4| stays far below 0.8 + 0.1.
    hit = free.copy()
    hit[300:320] -= 0.4
    hit[:10, 0] = np.linspace(0.0, 0.8, 10)  # the observer's start-up from r(0) = 0 (eq. 46): not tested
    t = np.arange(500) * 0.01
    (event,) = detect_events(t, hit, loaded)
    assert event.i_detect == 300
    assert detect_events(t, hit, plain.thresholds()) == []


def test_bias_rest_takes_the_median_of_the_samples_at_rest():
    mu = np.zeros((400, 1))
    mu[:200] = 0.5  # at rest
    mu[200:] = 2.0  # moving: another offset
    rest = np.arange(400) < 200
    assert calibrate("m", "Nm", [_synthetic(mu, rest=rest)], bias="rest").center[0] == pytest.approx(0.5)
    assert calibrate("m", "Nm", [_synthetic(mu, rest=rest)], bias="median").center[0] == pytest.approx(2.0)
    with pytest.raises(ConfigError, match="needs dq"):
        calibrate("m", "Nm", [_synthetic(mu)], bias="rest")
    with pytest.raises(ConfigError, match="only 0 collision-free samples at rest"):
        calibrate("m", "Nm", [_synthetic(mu, rest=np.zeros(400, dtype=bool))], bias="rest")


def test_leave_one_log_out_counts_false_events_per_minute():
    rng = np.random.default_rng(1)
    quiet = [rng.normal(0.0, 0.03, (6000, 2)) for _ in range(2)]  # 60 s at 100 Hz
    bursts = rng.normal(0.0, 0.03, (6000, 2))
    bursts[1000:1010, 0] += 0.6  # two short unlabelled bursts in a 'collision-free' log
    bursts[4000 : 1010 + 3000, 1] -= 0.6
    runs = [_synthetic(quiet[0], "a"), _synthetic(bursts, "b"), _synthetic(quiet[1], "c")]
    held = {h.log: h for h in holdout("m", "Nm", runs, margins=(0.1,))}
    # b held out: thresholds from a and c (~0.12 + 0.1 Nm) -> both bursts are false events
    assert (held["b"].events, held["b"].score.false) == (2, 2)
    assert held["b"].minutes == pytest.approx((59.99 - 0.1) / 60)
    assert held["b"].score.false_per_min == pytest.approx(2 / held["b"].minutes)
    # a held out: b's bursts are in its calibration, so the thresholds sit above 0.6 Nm
    assert held["a"].score.false == 0 and held["c"].score.false == 0
    assert not any(h.in_sample for h in held.values())


def test_leave_one_out_on_a_labelled_log_scores_contacts_and_counts_only_events_outside_them():
    mu = np.zeros((3000, 1))  # 30 s at 100 Hz
    mu[1000:1050] = 2.0  # inside the labelled contact 10.0-10.5 s
    mu[2000:2005] = 2.0  # 20 s: nobody touched
    truth = GroundTruth(contacts=(Contact(10.0, 10.5, "", 0, (0, 0, 0), (0, 0, 0), (0, 0, 0), "label"),))
    labelled = _synthetic(mu, "lab", truth=truth)
    labelled = replace(labelled, free=labelled.free & ~((labelled.t_s >= 10.0) & (labelled.t_s <= 10.6)))
    free = _synthetic(np.random.default_rng(2).normal(0, 0.05, (3000, 1)), "free")
    held = {h.log: h for h in holdout("m", "Nm", [labelled, free], margins=(0.3,))}
    lab = held["lab"]
    assert (lab.score.detected, lab.score.missed, lab.score.false) == (1, 0, 1)
    assert lab.score.delays_s == (0.0,)
    # contact-free time: 29.99 s minus the contact window [9.998, 10.6] minus the 0.1 s start-up
    assert lab.minutes * 60 == pytest.approx(29.99 - 0.61 - 0.1, abs=0.02)
    # free held out, calibrated on lab's label==0 part: the 20 s burst is in it, no false event
    assert held["free"].score.false == 0


def test_roc_detections_and_false_events_fall_with_the_margin_and_delays_grow(logs, panda):
    runs = [_run(logs[k], panda) for k in ("free1", "free2", "hit")]
    margins = (0.0, 0.1, 0.3, 1.0, 3.0, 8.0)
    rows = roc(holdout("momentum", "Nm", runs, margins=margins, phases=False))  # one level (eq. 54 as written)
    assert [r.margin for r in rows] == list(margins)
    assert all(r.score.n_contacts == 2 for r in rows)
    detected = [r.score.detected for r in rows]
    false = [r.score.false for r in rows]
    assert detected == sorted(detected, reverse=True) and false == sorted(false, reverse=True), (detected, false)
    assert detected[0] == 2 and detected[-1] < 2  # the 8 Nm margin loses a hit (its peak tau_ext: 7.3 Nm)
    assert false[0] > 0 and false[-1] == 0  # margin 0: the other logs' noise peaks are exceeded
    full = [r.score.delay_ms_median for r in rows if r.score.detected == 2]
    assert full == sorted(full) and full[-1] > full[0]
    assert rows[2].score.delay_ms_p90 >= rows[2].score.delay_ms_median


def test_label_zero_stretches_of_a_table_log_calibrate_and_the_bias_is_measured(tmp_path, panda):
    """A CSV with a label column, read by the table reader: the touch shifts tau_J by 3 Nm."""
    n, rate = 800, 200.0
    t = np.arange(n) / rate
    q = np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], (n, 1))
    tau = panda.gravity(q) + np.random.default_rng(4).normal(0.0, 0.02, (n, 7))
    tau[:, 0] += 0.4  # a static bias on joint 1 (model error)
    label = ((t >= 1.5) & (t < 2.0)).astype(int)
    tau[label == 1, 1] -= 3.0  # the touch
    cols = [
        "time",
        *[f"q{i}" for i in range(7)],
        *[f"dq{i}" for i in range(7)],
        *[f"tau_J{i}" for i in range(7)],
        "label",
    ]
    data = np.column_stack([t, q, np.zeros((n, 7)), tau, label])
    path = tmp_path / "touch.csv"
    np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
    run = _run(path, panda, "link-momentum")
    assert run.what == "label==0" and run.truth is not None and len(run.truth.contacts) == 1
    touched = (run.t_s >= 1.5 - 1e-9) & (run.t_s <= 1.995 + SETTLE_TIME_CONSTANTS / 50.0 - 1e-6)
    assert not (run.free & touched).any()  # the label==1 run and its 5 / k_O decay
    assert run.free.sum() == pytest.approx(n - touched.sum() - 20, abs=1)  # and the 0.1 s start-up
    cal = calibrate("link-momentum", "Nm", [run], margin=0.3, bias="median")
    assert abs(cal.center[0]) == pytest.approx(0.4, abs=0.03)  # the offset, with the residual's sign
    assert cal.mu_max[1] < 0.2 and not (1.5 <= cal.peaks[1].t_s <= 2.1)  # the touch left no trace


def test_calibrate_threshold_end_to_end(logs, tmp_path):
    th = tmp_path / "th.toml"
    args = ["calibrate-threshold", str(logs["free1"]), str(logs["spiked"]), str(logs["hit"]), "--out", str(th),
            "--margin", "0.2", "--margin-rel", "0.1", "--roc-margins", "0,0.5", "--k-o", "50"]  # fmt: skip
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    for text in ("mu_max set by", "spiked.mcap", "leave-one-log-out at margin 0.2", "across margins", "0.2*"):
        assert text in r.output, text
    doc = tomllib.loads(th.read_text())
    sec = doc["monitors"]["momentum"]
    assert sec["peak_log"][2] == "spiked.mcap" and SPIKE[0] <= sec["peak_sample"][2] <= SPIKE[1] + 2
    assert np.allclose(sec["threshold"], 1.1 * np.asarray(sec["mu_max"]) + 0.2, rtol=1e-5)
    assert sec["bias"] == "median" and len(sec["center"]) == 7 and doc["k_o"] == 50.0
    assert any("outside ground-truth contacts of hit.mcap" in s for s in sec["samples"])
    loaded = load_thresholds(th, "momentum", 7)
    assert np.allclose(loaded.center, sec["center"]) and loaded.settle_s == pytest.approx(SETTLE_TIME_CONSTANTS / 50)
    r = runner.invoke(app, ["calibrate-threshold", str(logs["free1"]), "--bias", "mean", "--out", str(th)])
    assert r.exit_code == 1 and "--bias 'mean' unknown" in r.output


@requires_franka_tactile()
def test_franka_touches_caught_like_the_robots_own_estimate_no_later(panda):
    """Leave-one-log-out on the four recordings at the default margin, both monitors on the same samples."""
    rows, held = {}, []
    for name in ("link-momentum", "tau_ext_ref"):
        runs = []
        for csv in sorted(FRANKA_TACTILE.glob("touch_*.csv")):
            rec = read_log(csv, joint_names=panda.joint_names)
            mu = (
                rec["tau_ext_ref"]
                if name == "tau_ext_ref"
                else get_monitor(name).run(rec, panda, MonitorSettings()).residual
            )
            runs.append(make_run(rec, mu, 50.0))
        held += holdout(name, "Nm", runs, margins=(0.3,), bias="median")
        (rows[name],) = roc([h for h in held if h.monitor == name])
    ours, franka = rows["link-momentum"], rows["tau_ext_ref"]
    assert ours.score.n_contacts == franka.score.n_contacts == 60
    assert ours.score.detected >= franka.score.detected and ours.score.detected >= 57, (ours, franka)
    assert ours.score.false <= franka.score.false and ours.score.false == 0
    assert ours.score.delay_ms_median <= franka.score.delay_ms_median
    p = paired(held, "link-momentum", "tau_ext_ref", 0.3)
    assert p.only_reference == 0 and p.later < p.earlier, p  # touch by touch: rarely later, mostly earlier


def test_friction_is_identified_first_stored_with_the_thresholds_and_read_back(tmp_path, panda):
    """Simulated link Coulomb friction 0.5 Nm: --friction finds it, the compensated thresholds drop, the file keeps it."""
    from collide.cli.options import build_settings

    traj = PRESETS["free-motion"].trajectory
    logs = []
    for seed in (1, 2):
        scenario = Scenario(duration_s=2.0, rate_hz=RATE, trajectory=traj,
                            effects=Effects(torque_noise_nm=0.05, link_friction_nm=0.5))  # fmt: skip
        logs.append(write_log(simulate(scenario, seed=seed), tmp_path / f"fric{seed}.mcap"))
    th = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *map(str, logs), "--friction", "-m", "direct", "--out", str(th),
                            "--no-validate"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "thresholds without -> with friction compensation" in r.output
    doc = tomllib.loads(th.read_text())
    from collide.friction import identify_friction

    fm = identify_friction([read_log(p, joint_names=panda.joint_names) for p in logs], panda, MonitorSettings())
    assert np.allclose(doc["friction"]["coulomb"], fm.coulomb, rtol=1e-5, atol=1e-9)  # the model of the logs
    assert np.allclose(doc["friction"]["viscous"], fm.viscous, rtol=1e-5, atol=1e-9)
    assert all(0.3 < c < 0.7 for c in doc["friction"]["coulomb"]), doc["friction"]  # the simulated 0.5 Nm
    settings = build_settings(panda, 50.0, "rnea", "raw", None, thresholds=th)
    assert settings.friction is not None and np.allclose(settings.friction.coulomb, doc["friction"]["coulomb"])
    assert build_settings(panda, 50.0, "rnea", "raw", None).friction is None
    # the compensated direct residual (eq. 31 with tau - tau_F_hat) is what the file's thresholds bound
    plain = tmp_path / "plain.toml"
    r = runner.invoke(
        app, ["calibrate-threshold", *map(str, logs), "-m", "direct", "--out", str(plain), "--no-validate"]
    )
    assert r.exit_code == 0, r.output
    with_f = np.asarray(doc["monitors"]["direct"]["mu_max"])
    without = np.asarray(tomllib.loads(plain.read_text())["monitors"]["direct"]["mu_max"])
    assert np.all(without > 0.45) and np.all(with_f < 0.5 * without), (without, with_f)


def test_paired_comparison_says_which_monitor_raised_the_alarm_first():
    truth = GroundTruth(contacts=tuple(Contact(t, t + 0.5, "", 0, (0, 0, 0), (0, 0, 0), (0, 0, 0), "label")
                                       for t in (5.0, 15.0)))  # fmt: skip
    free = np.random.default_rng(5).normal(0.0, 0.05, (3000, 1))
    fast, slow = np.zeros((3000, 1)), np.zeros((3000, 1))
    fast[500:550], slow[503:550] = 2.0, 2.0  # first contact: fast 30 ms earlier
    fast[1500:1550], slow[1500:1550] = 2.0, 2.0  # second: the same sample
    held = []
    for name, mu in (("fast", fast), ("slow", slow)):
        held += holdout(name, "Nm", [_synthetic(mu, "lab", truth=truth), _synthetic(free, "free")], margins=(0.3,))
    p = paired(held, "fast", "slow", 0.3)
    assert (p.both, p.earlier, p.same, p.later, p.only_monitor, p.only_reference) == (2, 1, 1, 0, 0, 0)
    assert sorted(p.differences_s) == pytest.approx([-0.03, 0.0])


def test_a_malformed_friction_table_names_its_thresholds_file(panda, tmp_path):
    from collide.cli.options import build_settings
    from collide.errors import ConfigError

    path = tmp_path / "th.toml"
    path.write_text("threshold = 1.0\n[friction]\nviscous = [0.1, 0.2]\ncoulomb = [0.1]\n")
    with pytest.raises(ConfigError, match=r"^thresholds file '.*th\.toml': friction\.viscous: expected 7"):
        build_settings(panda, 50.0, "rnea", "raw", None, path)


# ---- the operating point: the margin chosen by leave-one-log-out (issue 13 item 5) ----


def _row(margin, detected, false, minutes=1.0, delay=0.03, contacts=10):
    from collide.calibration import RocRow

    score = Score(detected=detected, missed=contacts - detected, false=false, delays_s=(delay,) * detected,
                  free_min=minutes)  # fmt: skip
    return RocRow("m", margin, score, False)


def test_the_margin_detects_the_most_within_the_budget_and_prefers_the_robust_one():
    from collide.calibration import choose_margin

    rows = [_row(0.0, 10, 9), _row(0.1, 10, 0, delay=0.01), _row(0.2, 10, 0, delay=0.02), _row(0.3, 10, 0, delay=0.03),
            _row(0.5, 8, 0)]  # fmt: skip
    op = choose_margin(rows, max_fp_per_min=0.3)
    # 0.1-0.3 tie on detections; 0.1 is not robust (its neighbour 0.0 breaks the budget); 0.2 is, and faster than 0.3
    assert op.margin == 0.2 and op.robust and op.within_budget
    assert [r.margin for r in op.rows] == [0.0, 0.1, 0.2, 0.3, 0.5]


def test_more_detections_beat_robustness_and_a_bigger_budget_allows_a_lower_margin():
    from collide.calibration import choose_margin

    rows = [_row(0.0, 10, 2), _row(0.1, 9, 0), _row(0.2, 8, 0)]
    assert choose_margin(rows, 0.3).margin == 0.1  # 9 within budget, though its neighbour 0.0 is not
    assert choose_margin(rows, 3.0).margin == 0.0  # 2 false/min allowed: all 10


def test_no_margin_within_the_budget_gives_the_fewest_false_alarms():
    from collide.calibration import choose_margin

    op = choose_margin([_row(0.0, 10, 5), _row(0.1, 9, 3), _row(0.2, 9, 3)], 0.3)
    assert op.margin == 0.2 and not op.within_budget and not op.robust


def test_calibrate_threshold_chooses_the_margin_on_labelled_logs_and_writes_its_table(tmp_path):
    """Two simulated logs with contacts: the margin comes from the grid; an explicit --margin fixes it."""
    from typer.testing import CliRunner

    from collide.cli import app
    from collide.simulate import ContactSpec, Scenario, Trajectory, simulate, write_log
    from collide.thresholds_file import ThresholdsFile

    logs = []
    for seed in (1, 2):
        sc = Scenario(duration_s=1.5, trajectory=Trajectory(t0_s=0.1, T_s=1.2), seed=seed,
                      contacts=(ContactSpec(link=4, peak_force_n=20.0, t_start_s=0.8, duration_s=0.3),))  # fmt: skip
        path = tmp_path / f"log{seed}.mcap"
        write_log(simulate(sc), path)
        logs.append(str(path))
    out = tmp_path / "th.toml"
    r = CliRunner().invoke(app, ["calibrate-threshold", *logs, "-m", "momentum", "--out", str(out),
                                 "--roc-margins", "0,0.3,1,3"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "chosen by leave-one-log-out" in r.output
    entry = ThresholdsFile.load(out).monitors["momentum"].values
    assert entry["roc_margin"] == [0.0, 0.3, 1.0, 3.0] and entry["operating_point_budget_per_min"] == 0.3
    best = max(entry["roc_detected"][k] for k in range(4) if entry["roc_false_per_min"][k] <= 0.3)
    k = entry["roc_margin"].index(entry["margin"])
    assert entry["roc_detected"][k] == best and entry["roc_false_per_min"][k] <= 0.3
    r = CliRunner().invoke(app, ["calibrate-threshold", *logs, "-m", "momentum", "--out", str(out), "--margin", "1"])
    assert r.exit_code == 0, r.output
    entry = ThresholdsFile.load(out).monitors["momentum"].values
    assert entry["margin"] == 1.0 and "roc_margin" not in entry
