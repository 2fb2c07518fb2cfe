"""The operating point: K_O and the margin chosen together by leave-one-log-out (collide.operating)."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.calibration import RocRow
from collide.cli import app
from collide.monitors import MonitorSettings, get_monitor
from collide.operating import choose_operating_point, regain
from collide.scoring import ContactScore, Score
from collide.signals import Contact
from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate, write_log
from collide.thresholds_file import ThresholdsFile

runner = CliRunner()


def _row(margin, contacts, detected, fp, delay=0.02):
    minutes = 1.0
    score = Score(detected=detected, missed=contacts - detected, false=int(round(fp * minutes)),
                  delays_s=(delay,) * detected, free_min=minutes)  # fmt: skip
    return RocRow("m", margin, score, False)


@pytest.fixture(scope="module")
def hit_log():
    sc = Scenario(duration_s=1.0, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=0.8), seed=3,
                  effects=Effects(torque_noise_nm=0.2),
                  contacts=(ContactSpec(link=5, peak_force_n=20.0, t_start_s=0.5, duration_s=0.2),))  # fmt: skip
    return simulate(sc).recording


@pytest.mark.parametrize("monitor", ["momentum", "energy"])
def test_regain_gives_the_observer_run_at_the_other_gain(panda, hit_log, monitor):
    """One dynamics pass serves every K_O: the observer is linear in its drive (eqs. 46-48)."""
    mon = get_monitor(monitor)
    at50 = mon.run(hit_log, panda, MonitorSettings(k_o=50.0)).residual
    for k in (10.0, 150.0):
        direct = mon.run(hit_log, panda, MonitorSettings(k_o=k)).residual
        scale = np.max(np.abs(direct))
        assert np.max(np.abs(regain(at50, hit_log.dt_s, 50.0, k) - direct)) < 1e-9 * scale


def test_regain_restarts_where_the_observer_restarts():
    """With a restart at sample s the regained residual restarts from 0 there too."""
    rng = np.random.default_rng(0)
    drive = rng.normal(size=(200, 2))
    drive[0] = drive[100] = 0.0  # an observer's first drive is 0 (r_0 = 0)
    from collide.monitors.base import first_order_filter

    dt, a, b = 0.002, np.exp(-50 * 0.002), np.exp(-20 * 0.002)
    r50 = np.concatenate([first_order_filter(drive[:100], a), first_order_filter(drive[100:], a)])
    r20 = np.concatenate([first_order_filter(drive[:100], b), first_order_filter(drive[100:], b)])
    assert np.allclose(regain(r50, dt, 50.0, 20.0, restarts=[100]), r20, atol=1e-12)
    assert not np.allclose(regain(r50, dt, 50.0, 20.0), r20, atol=1e-6)


def test_the_gain_that_detects_most_within_the_budget_wins():
    rows = {
        10.0: [_row(0.1, 20, 12, 0.0), _row(0.3, 20, 10, 0.0)],  # slow: misses short impacts
        25.0: [_row(0.1, 20, 20, 0.0), _row(0.3, 20, 19, 0.0)],
        100.0: [_row(0.1, 20, 20, 2.0), _row(0.3, 20, 20, 1.0)],  # fast: noise gives false alarms
    }
    choice = choose_operating_point(rows, 0.3)
    assert (choice.k_o, choice.margin) == (25.0, 0.1) and choice.within_budget
    assert len(choice.points) == 6 and [p.k_o for p in choice.points] == [10, 10, 25, 25, 100, 100]
    # a bigger budget lets the fast gain's 20 at margin 0.3 in: a tie on 20, same delay, fewer false alarms decide
    wider = choose_operating_point(rows, 1.0)
    assert (wider.k_o, wider.margin) == (25.0, 0.1) and not wider.robust  # its neighbour (100, 0.1) breaks 1/min


def test_ties_go_to_the_robust_point_then_the_shorter_delay():
    rows = {
        25.0: [_row(0.1, 10, 10, 0.0, 0.030), _row(0.2, 10, 10, 0.0, 0.030), _row(0.3, 10, 10, 0.0, 0.040)],
        50.0: [_row(0.1, 10, 10, 0.0, 0.010), _row(0.2, 10, 10, 0.0, 0.020), _row(0.3, 10, 10, 0.0, 0.030)],
        75.0: [_row(0.1, 10, 10, 5.0, 0.005), _row(0.2, 10, 10, 0.0, 0.006), _row(0.3, 10, 10, 0.0, 0.007)],
    }
    choice = choose_operating_point(rows, 0.3)
    robust = {(p.k_o, p.margin) for p in choice.points if p.robust}
    # (75, 0.1) breaks the budget: (50, 0.1) and (75, 0.2) are next to it, so not robust
    assert (50.0, 0.1) not in robust and (75.0, 0.2) not in robust and (75.0, 0.3) in robust
    assert (choice.k_o, choice.margin) == (75.0, 0.3) and choice.robust  # robust, and the fastest robust one
    table = choice.record()["operating_point_table"]
    assert isinstance(table, list) and set(table[0]) == {
        "k_o", "margin", "detected", "contacts", "fp_per_min", "median_delay_ms", "robust"
    }  # fmt: skip


def test_a_contact_covered_by_an_event_running_on_raises_no_alarm_of_its_own():
    touch = Contact(1.0, 1.1, "", 0, (0, 0, 0), (0, 0, 0), (0, 0, 0), "label")

    def row(own_delays, covered, missed):
        contacts = [ContactScore(touch, True, d, None, None, own_alarm=True) for d in own_delays]
        contacts += [ContactScore(touch, True, 0.0, None, None, own_alarm=False)] * covered
        contacts += [ContactScore(touch, False, None, None, None)] * missed
        score = Score(detected=len(own_delays) + covered, missed=missed, delays_s=tuple(c.delay_s for c in contacts
                      if c.delay_s is not None), contacts=tuple(contacts), free_min=1.0)  # fmt: skip
        return RocRow("m", 0.3, score, False)

    long_event = row((0.05, 0.06), covered=8, missed=0)  # 10 detected, 2 alarms of their own
    own = row((0.02,) * 9, covered=0, missed=1)
    assert (long_event.score.detected, long_event.score.alarms, own.score.alarms) == (10, 2, 9)
    assert long_event.score.alarm_delay_ms_median == pytest.approx(55.0)
    choice = choose_operating_point({10.0: [long_event], 50.0: [own]}, 0.3)
    assert choice.k_o == 50.0 and choice.chosen.roc.score.alarms == 9


@pytest.fixture(scope="module")
def labelled_logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("op")
    logs = []
    for seed in (1, 2):
        sc = Scenario(duration_s=1.5, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=1.2), seed=seed,
                      effects=Effects(torque_noise_nm=0.2),
                      contacts=(ContactSpec(link=4, peak_force_n=20.0, t_start_s=0.8, duration_s=0.3),))  # fmt: skip
        path = folder / f"log{seed}.mcap"
        write_log(simulate(sc), path)
        logs.append(str(path))
    return logs


def test_calibrate_threshold_chooses_k_o_writes_it_and_its_table_and_analyze_uses_it(labelled_logs, tmp_path, panda):
    out = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *labelled_logs, "-m", "momentum", "--out", str(out),
                            "--roc-margins", "0.1,0.3,1", "--k-o-grid", "15,50,150"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "operating point by leave-one-log-out" in r.output and "K_O and margin chosen" in r.output
    tf = ThresholdsFile.load(out)
    entry = tf.monitors["momentum"].values
    table = entry["operating_point_table"]
    assert [(row["k_o"], row["margin"]) for row in table] == [(k, m) for k in (15, 50, 150) for m in (0.1, 0.3, 1)]
    assert tf.settings["k_o"] == entry["operating_point_k_o"] and entry["margin"] == entry["operating_point_margin"]
    within = [row for row in table if row["fp_per_min"] <= 0.3]
    pick = next(row for row in table if (row["k_o"], row["margin"]) == (tf.settings["k_o"], entry["margin"]))
    assert pick["detected"] == max(row["detected"] for row in within)
    # analyze applies the file's K_O; a contradicting --k-o is refused
    report = tmp_path / "a.json"
    r = runner.invoke(app, ["analyze", labelled_logs[0], "-m", "momentum", "--thresholds", str(out),
                            "--json", str(report)])  # fmt: skip
    assert r.exit_code == 0, r.output
    from collide.cli.options import build_settings

    assert build_settings(panda, None, None, None, None, tf).k_o == tf.settings["k_o"]  # what analyze runs with
    other = 150 if tf.settings["k_o"] != 150 else 15
    r = runner.invoke(app, ["analyze", labelled_logs[0], "-m", "momentum", "--thresholds", str(out),
                            "--k-o", str(other)])  # fmt: skip
    assert r.exit_code != 0 and "contradicts" in r.output


def test_an_explicit_k_o_or_margin_fixes_that_value(labelled_logs, tmp_path):
    out = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *labelled_logs, "-m", "momentum", "--out", str(out),
                            "--k-o", "35", "--roc-margins", "0.1,0.3"])  # fmt: skip
    assert r.exit_code == 0, r.output
    tf = ThresholdsFile.load(out)
    assert tf.settings["k_o"] == 35.0 and "operating_point_table" not in tf.monitors["momentum"].values
    r = runner.invoke(app, ["calibrate-threshold", *labelled_logs, "-m", "momentum", "--out", str(out),
                            "--margin", "0.5", "--k-o-grid", "25,50"])  # fmt: skip
    assert r.exit_code == 0, r.output
    entry = ThresholdsFile.load(out).monitors["momentum"].values
    assert entry["margin"] == 0.5 and {row["margin"] for row in entry["operating_point_table"]} == {0.5}
    assert entry["operating_point_fixed"] == ["margin"]


def test_collision_free_logs_keep_todays_calibration(tmp_path, panda):
    sc = Scenario(duration_s=1.0, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=0.8), seed=4,
                  effects=Effects(torque_noise_nm=0.2))  # fmt: skip
    res = simulate(sc)
    paths = []
    for k in (1, 2):
        path = tmp_path / f"free{k}.mcap"
        write_log(res, path)
        paths.append(str(path))
    out = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *paths, "-m", "momentum", "--out", str(out)])
    assert r.exit_code == 0, r.output
    tf = ThresholdsFile.load(out)
    assert tf.settings["k_o"] == 50.0 and "operating_point_table" not in tf.monitors["momentum"].values


def _synthetic_runs(noise, k_o, seed, n_logs=4, dt=0.001):
    """Runs of a first-order observer (eq. 48) at gain k_o on logs with two 3 Nm, 0.3 s contacts each:
    the drive is tau_ext plus white noise of `noise` Nm, the same drive (seed) at every gain."""
    from collide.calibration import Run
    from collide.monitors.base import first_order_filter
    from collide.signals import GroundTruth

    runs = []
    t = np.arange(0.0, 6.0, dt)
    for log in range(n_logs):
        rng = np.random.default_rng(seed + log)
        starts = (1.5 + 0.5 * rng.random(), 4.0 + 0.5 * rng.random())
        tau = np.zeros((t.size, 2))
        for s in starts:
            tau[(t >= s) & (t < s + 0.3), log % 2] = 3.0
        mu = first_order_filter(tau + rng.normal(0.0, noise, tau.shape), np.exp(-k_o * dt))
        contacts = tuple(Contact(s, s + 0.3, "", 0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3) for s in starts)
        settle = 5.0 / k_o
        free = t >= settle
        for s in starts:
            free &= ~((t >= s) & (t <= s + 0.3 + max(settle, 0.1)))
        truth = GroundTruth(contacts, meta={"source": "label column"})
        runs.append(Run(f"log{log}", t, mu, free, None, truth=truth, settle_s=settle))
    return runs


def test_each_monitor_gets_its_own_k_o_and_a_noisier_one_a_lower_k_o():
    """Two monitors on the same contacts, one with 60 times the other's noise: the quiet one keeps a
    fast observer (short delay), the noisy one needs a slow one to find the contacts within the budget,
    and the quiet one's K_O would lose contacts for it (item 5: the choice is made per monitor)."""
    from collide.operating import HeldOutAt, choose_per_monitor

    gains = (10.0, 25.0, 50.0, 150.0)
    noise = {"quiet": 0.1, "noisy": 6.0}
    runs_at = {k: {name: _synthetic_runs(sigma, k, seed=7) for name, sigma in noise.items()} for k in gains}
    held = HeldOutAt(runs_at.__getitem__, {"quiet": "Nm", "noisy": "Nm"}, bias="median")
    grids = choose_per_monitor(held, ["quiet", "noisy"], gains, (0.1, 0.3, 0.5, 1.0), 0.3)
    quiet, noisy = grids["quiet"], grids["noisy"]
    assert quiet.k_o > noisy.k_o
    assert quiet.within_budget and noisy.within_budget
    assert noisy.chosen.roc.score.alarms == 8  # every held-out contact, with an alarm of its own
    at_quiet_k = [p for p in noisy.points if p.k_o == quiet.k_o and p.fp_per_min <= 0.3]
    assert max((p.roc.score.alarms for p in at_quiet_k), default=0) < noisy.chosen.roc.score.alarms
    assert held("noisy", noisy.k_o, (0.1, 0.3, 0.5, 1.0)) is held("noisy", noisy.k_o, [0.1, 0.3, 0.5, 1.0])


def test_analyze_and_compare_run_each_monitor_at_the_k_o_the_file_chose_for_it(panda, hit_log, tmp_path):
    from collide.analysis import run_analysis
    from collide.calibration import calibrate, make_run, thresholds_file
    from collide.compare import compare_monitors

    own = {"momentum": 25.0, "energy": 75.0}  # as calibrate-threshold writes them: k_o in each section
    cals, expected = [], {}
    for name, k in own.items():
        result = get_monitor(name).run(hit_log, panda, MonitorSettings(k_o=k))
        expected[name] = result.residual
        cals.append(calibrate(name, result.unit, [make_run(hit_log, result.residual, k)], margin=0.3))
    path = tmp_path / "th.toml"
    path.write_text(
        thresholds_file(panda.name, cals, {"k_o": 50.0}, extra={n: {"k_o": k} for n, k in own.items()}).dumps()
    )
    tf = ThresholdsFile.load(path)
    assert tf.monitor_gains(["momentum", "energy", "direct"]) == own
    a = run_analysis(hit_log, panda, list(own), MonitorSettings(k_o=50.0), tf, isolate_contacts=False,
                     include_reference=False)  # fmt: skip
    c = compare_monitors([hit_log], panda, list(own), MonitorSettings(k_o=50.0), tf, keep_analyses=True)
    for rep in (*a.monitors, *c.analyses[0].monitors):
        assert rep.result is not None and rep.thresholds is not None
        assert np.allclose(rep.result.residual, expected[rep.name], rtol=1e-9, atol=1e-12), rep.name
        assert rep.thresholds.settle_s >= 5.0 / own[rep.name] - 1e-12
    log = tmp_path / "hit.mcap"
    write_log(simulate(Scenario(duration_s=1.0, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=0.8), seed=3,
                                effects=Effects(torque_noise_nm=0.2))), log)  # fmt: skip
    report = tmp_path / "a.json"
    r = runner.invoke(app, ["analyze", str(log), "-m", "momentum", "--thresholds", str(path), "--json", str(report)])
    assert r.exit_code == 0, r.output
    import json

    doc = json.loads(report.read_text())["monitors"][0]
    assert doc["k_o"] == 25.0  # analyze --json says the gain each monitor ran at
    file_level = tf.monitors["momentum"].values["collision_threshold"]
    assert np.allclose(doc["collision_thresholds"], file_level, rtol=1e-5)
    r = runner.invoke(app, ["analyze", str(log), "-m", "momentum", "--thresholds", str(path), "--k-o", "50"])
    assert r.exit_code != 0 and "monitor 'momentum' calibrated at k_o = 25" in r.output


def test_calibrate_threshold_chooses_k_o_per_monitor_and_writes_each_choice_with_its_table(labelled_logs, tmp_path):
    out = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *labelled_logs, "-m", "momentum", "-m", "energy", "--out", str(out),
                            "--roc-margins", "0.1,0.3,1", "--k-o-grid", "15,50,150"])  # fmt: skip
    assert r.exit_code == 0, r.output
    tf = ThresholdsFile.load(out)
    for name in ("momentum", "energy"):
        entry = tf.monitors[name].values
        table = entry["operating_point_table"]
        assert entry["k_o"] == entry["operating_point_k_o"] and tf.k_o_of(name) == entry["k_o"]
        within = [row for row in table if row["fp_per_min"] <= 0.3]
        pick = next(row for row in table if (row["k_o"], row["margin"]) == (entry["k_o"], entry["margin"]))
        assert pick["detected"] == max(row["detected"] for row in within), name
        assert f"{name}: K_O {entry['k_o']:g} 1/s" in r.output
    assert tf.settings["k_o"] == tf.k_o_of("momentum")  # the top-level k_o: the first monitor's
