"""Two levels (contact, collision) and levels per motion phase (rest, moving, accelerating): issue 13 item 7."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.calibration import Run, calibrate, thresholds_file
from collide.cli import app
from collide.detect import COLLISION_FACTOR, MIN_PHASE_SAMPLES, Thresholds, detect_events
from collide.phases import ACCELERATING, MOVING, PHASES, REST, classify
from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate, write_log
from collide.thresholds_file import ThresholdsFile

DT = 0.001
runner = CliRunner()


def test_each_sample_gets_its_phase_from_the_velocity_and_its_rate():
    t = np.arange(0.0, 3.0, DT)
    v = np.where(t < 1.0, 0.0, np.where(t < 1.5, 0.6 * (t - 1.0) / 0.5, 0.6))  # rest, ramp at 1.2 rad/s^2, cruise
    dq = np.column_stack([v, np.zeros_like(v)])
    phase = classify(dq, DT)
    assert np.all(phase[(t > 0.1) & (t < 0.99)] == REST)
    assert np.all(phase[(t > 1.2) & (t < 1.5)] == ACCELERATING)
    assert np.all(phase[t > 2.0] == MOVING)
    assert classify(-dq, DT).tolist() == phase.tolist()  # the sign of the motion does not matter


def test_the_velocity_low_pass_is_the_causal_first_order_recursion_and_needs_no_scipy():
    """y_0 = x_0, y_k = a y_{k-1} + (1 - a) x_k (scipy's lfilter with that initial state), block by block
    from collide.recursion: the phases of a log are computed without importing scipy.signal (~0.5 s)."""
    import subprocess
    import sys

    from scipy.signal import lfilter

    from collide import phases

    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=(5000, 3)), axis=0) * 1e-3
    a = np.exp(-2 * np.pi * phases.PHASE_FILTER_HZ * DT)
    want = lfilter([1 - a], [1, -a], x, axis=0, zi=(a * x[0])[None, :])[0]
    np.testing.assert_allclose(phases._settled(x, a, x[0]), want, rtol=0, atol=1e-12)  # classify's recursion
    code = (
        "import sys, numpy as np; from collide.analysis import run_analysis; from collide.phases import classify; "
        "classify(np.ones((10, 7)), 1e-3); print('scipy.signal' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr


def _th(**kw):
    return Thresholds(values=np.array([1.0, 1.0]), source="test", **kw)


def test_one_event_per_contact_with_the_level_it_reached():
    t = np.arange(0.0, 2.0, DT)
    mu = np.zeros((t.size, 2))
    mu[(t >= 0.5) & (t < 0.6), 0] = 1.5  # over the contact level only
    mu[(t >= 1.2) & (t < 1.25), 1] = 1.5
    mu[(t >= 1.25) & (t < 1.3), 1] = 3.0  # the same contact grows past the collision level (2 x 1.0)
    events = detect_events(t, mu, _th(), isolates=False)
    assert [e.level for e in events] == ["contact", "collision"]
    assert [round(e.t_detect_s, 3) for e in events] == [0.5, 1.2]  # the alarm is the contact level's crossing
    own = detect_events(t, mu, _th(collision_values=np.array([5.0, 5.0])), isolates=False)
    assert [e.level for e in own] == ["contact", "contact"]


def test_a_phase_level_keeps_an_offset_of_that_phase_quiet_and_the_event_says_its_phase():
    t = np.arange(0.0, 2.0, DT)
    phase = np.where(t < 1.0, REST, MOVING)
    mu = np.zeros((t.size, 2))
    mu[t < 1.0, 0] = 1.3  # static friction at rest: an offset only there
    mu[(t >= 1.5) & (t < 1.6), 1] = 1.5  # a contact while moving
    one = detect_events(t, mu, _th(settle_s=0.01), isolates=False, phases=phase)
    assert [round(e.t_detect_s, 3) for e in one] == [0.01, 1.5]  # one level: the offset at rest alarms
    per_phase = _th(
        settle_s=0.01,
        phase_values=np.ones((3, 2)),
        phase_center=np.array([[1.3, 0.0], [0.0, 0.0], [0.0, 0.0]]),
    )
    events = detect_events(t, mu, per_phase, isolates=False, phases=phase)
    assert [round(e.t_detect_s, 3) for e in events] == [1.5] and events[0].phase == "moving"


def _run(log, mu, phase, free=None):
    t = np.arange(mu.shape[0]) * DT
    return Run(log, t, mu, np.ones(mu.shape[0], bool) if free is None else free, None, phase=phase)


def test_calibration_per_phase_falls_back_to_the_whole_log_where_a_phase_has_too_few_samples():
    rng = np.random.default_rng(0)
    n = 2000
    phase = np.full(n, MOVING)
    phase[:1000] = REST
    phase[1000 : 1000 + MIN_PHASE_SAMPLES - 1] = ACCELERATING  # one sample short
    mu = rng.normal(0.0, 0.1, (n, 2))
    mu[phase == REST, 0] += 1.0  # an offset at rest
    cal = calibrate("m", "Nm", [_run("a", mu, phase)], margin=0.2, bias="median", phases=True)
    assert cal.phase_fallback == ("accelerating",)
    assert cal.phase_samples == (1000, n - 1000 - MIN_PHASE_SAMPLES + 1, MIN_PHASE_SAMPLES - 1)
    assert cal.phase_center is not None and cal.phase_center[REST, 0] == pytest.approx(1.0, abs=0.05)
    assert cal.phase_center[MOVING, 0] == pytest.approx(0.0, abs=0.05)
    levels = cal.phase_threshold
    assert levels is not None
    # each phase's own spread: far below the whole log's, which the offset at rest widens
    assert levels[REST, 0] < 0.7 and levels[MOVING, 0] < 0.7 and cal.threshold[0] > 0.9
    assert np.allclose(levels[ACCELERATING], cal.threshold) and np.allclose(cal.phase_center[ACCELERATING], cal.center)
    th = cal.thresholds()
    assert th.phase_collision is not None and np.allclose(th.phase_collision, COLLISION_FACTOR * levels)
    flat = calibrate("m", "Nm", [_run("a", mu, phase)], margin=0.2, bias="median", phases=False)
    assert flat.phase_threshold is None and flat.thresholds().phase_values is None


def test_the_levels_round_trip_through_the_file_and_an_old_file_has_one_level(tmp_path):
    rng = np.random.default_rng(1)
    phase = np.repeat([REST, MOVING, ACCELERATING], 400)
    cal = calibrate(
        "m", "Nm", [_run("a", rng.normal(0, 0.1, (1200, 2)), phase)], margin=0.2, bias="median", phases=True
    )
    path = tmp_path / "th.toml"
    path.write_text(thresholds_file("panda", [cal]).dumps())
    th = ThresholdsFile.load(path).thresholds("m", 2)
    assert th.phase_values is not None and np.allclose(th.phase_values, cal.phase_threshold, rtol=1e-5)
    assert th.collision_values is not None and np.allclose(th.collision_values, 2 * cal.threshold, rtol=1e-5)
    assert ThresholdsFile.load(path).monitors["m"].values["phases"] == list(PHASES)
    old = tmp_path / "old.toml"
    old.write_text('[monitors."m"]\nthreshold = [1.0, 2.0]\n')
    th = ThresholdsFile.load(old).thresholds("m", 2)
    assert th.phase_values is None and th.collision_values is None
    eps, _, coll = th.levels(np.array([REST, MOVING]))
    assert np.allclose(eps, [1.0, 2.0]) and np.allclose(coll, [2.0, 4.0])  # collision = COLLISION_FACTOR x contact
    bad = tmp_path / "bad.toml"
    bad.write_text('[monitors."m"]\nthreshold = [1.0, 2.0]\nphase_threshold = [[1.0, 2.0]]\n')
    from collide.errors import ConfigError

    with pytest.raises(ConfigError, match="phase_threshold must be 3 rows"):
        ThresholdsFile.load(bad).thresholds("m", 2)


def test_analyze_json_events_carry_their_level_and_phase(tmp_path):
    sc = Scenario(duration_s=1.2, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=1.0), seed=2,
                  effects=Effects(torque_noise_nm=0.1),
                  contacts=(ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.7, duration_s=0.2),))  # fmt: skip
    log = tmp_path / "hit.mcap"
    write_log(simulate(sc), log)
    out = tmp_path / "a.json"
    r = runner.invoke(app, ["analyze", str(log), "-m", "momentum", "--json", str(out)])
    assert r.exit_code == 0, r.output
    (event,) = json.loads(out.read_text())["monitors"][0]["events"]
    assert event["level"] in ("contact", "collision") and event["phase"] in PHASES
    assert event["level"] == "collision"  # 40 N on link 4 is far over twice the contact level


def test_the_automatic_rule_gives_the_samples_at_rest_their_own_centre_and_nothing_else():
    from collide.detect import auto_thresholds

    rng = np.random.default_rng(2)
    t = np.arange(0.0, 3.0, DT)
    phase = np.where(t < 1.0, REST, np.where((t >= 1.5) & (t < 1.8), ACCELERATING, MOVING))
    mu = rng.normal(0.0, 0.02, (t.size, 2))
    mu[t < 1.0, 0] += 0.8  # static friction at rest
    mu[phase == ACCELERATING, 1] += 3.0  # a push, which also makes the robot accelerate
    th = auto_thresholds(mu, floor=0.05, t_s=t, phases=phase)
    assert th.phase_center is not None and th.center is not None
    assert th.phase_center[REST, 0] == pytest.approx(0.8, abs=0.02)
    assert np.allclose(th.phase_center[[MOVING, ACCELERATING]], th.center)  # the push does not move a centre
    events = detect_events(t, mu, th, isolates=False, phases=phase)
    assert [round(e.t_detect_s, 2) for e in events] == [1.5] and events[0].phase == "accelerating"
    # one level: the offset at rest is an event of its own
    assert len(detect_events(t, mu, auto_thresholds(mu, floor=0.05, t_s=t), isolates=False)) == 2


def test_phases_classified_beside_the_monitors_are_the_ones_after_them(panda, monkeypatch):
    """run_analysis classifies the phases in a second thread (robot.threads() > 1) or in its own
    (one thread, as a batch worker): the same thresholds and events, which take the phases."""
    from collide import analysis, robot
    from collide.monitors import MonitorSettings

    sc = Scenario(duration_s=1.2, rate_hz=500.0, trajectory=Trajectory(t0_s=0.1, T_s=1.0), seed=2,
                  effects=Effects(torque_noise_nm=0.1),
                  contacts=(ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.7, duration_s=0.2),))  # fmt: skip
    rec = simulate(sc).recording

    def run(n_threads: int) -> analysis.MonitorReport:
        monkeypatch.setattr(robot, "_THREADS", n_threads)
        return analysis.run_analysis(rec, panda, ["momentum"], MonitorSettings(), isolate_contacts=False).monitors[0]

    beside, after = run(2), run(1)
    assert beside.events and [e.event for e in beside.events] == [e.event for e in after.events]
    assert np.array_equal(beside.thresholds.phase_center, after.thresholds.phase_center)
    assert beside.events[0].event.phase in PHASES
