"""Isolation end to end on simulated logs with ground truth: simulator -> MCAP -> reader ->
momentum observer -> detect_events -> estimate_event, compared with the true point and force."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from collide.detect import auto_thresholds, detect_events
from collide.io import read_log
from collide.isolate import estimate_event
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import RobotModel, load_robot
from collide.simulate import ContactSpec, Effects, Scenario, simulate, write_log

K_O = 50.0


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("panda")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _run(robot: RobotModel, link: int, seed: int, effects: Effects, tmp_path: Path | None = None):
    sc = Scenario(
        duration_s=1.0,
        contacts=(ContactSpec(link=link, peak_force_n=30.0, t_start_s=0.4, duration_s=0.3),),
        effects=effects,
    )
    rec = simulate(sc, seed=seed).recording
    if tmp_path is not None:  # through the real writer and reader
        rec = read_log(write_log(simulate(sc, seed=seed), tmp_path / f"l{link}s{seed}.mcap"))
    mu = get_monitor("momentum").run(rec, robot, MonitorSettings(k_o=K_O)).residual
    return rec, mu


def test_ideal_logs_meet_the_accuracy_target(robot: RobotModel, tmp_path: Path) -> None:
    """i_c >= 6, ideal effects: median point error <= 1 cm, median force direction error <= 5 deg."""
    point_err, dir_err = [], []
    for link in (6, 7):
        for seed in range(2):
            rec, mu = _run(robot, link, seed, Effects(), tmp_path if seed == 0 else None)
            gt = rec.ground_truth.contacts[0]
            events = detect_events(rec.t_s, mu, auto_thresholds(mu))
            assert len(events) == 1 and events[0].link_index == link
            e = events[0]
            ev = estimate_event(robot, rec["q"], mu, rec.t_s, e.i_detect, e.i_end, e.link_index, K_O)
            s = ev.settled
            assert s.contact_point_link_m is not None and s.force_world_n is not None
            point_err.append(np.linalg.norm(s.contact_point_link_m - np.asarray(gt.point_link_m)))
            dir_err.append(_angle_deg(s.force_world_n, np.asarray(gt.force_world_n)))
            # a 0.3 s push: the residual reaches the true peak during the hold
            assert ev.peak_force_n == pytest.approx(np.linalg.norm(gt.force_world_n), rel=0.05)
            # the time series covers the event; points where located sit near the true point
            pts = ev.contact_point_world_m
            assert pts.shape == (e.i_end - e.i_detect + 1, 3)
            assert np.all(ev.confidence >= 0) and np.all(ev.confidence <= 1)
    assert np.median(point_err) <= 0.01, point_err
    assert np.median(dir_err) <= 5.0, dir_err


def test_realistic_effects_stay_bounded(robot: RobotModel) -> None:
    """All VII-B effects (noise, friction, ripple, heavier hand, ...): measured in the benchmark
    at 1-3 cm and 3-10 deg; here only that the estimate stays on the right part of the link."""
    realistic = Effects.realistic()
    for link in (6, 7):
        rec, mu = _run(robot, link, 1, realistic)
        gt = rec.ground_truth.contacts[0]
        dt = rec.dt_s
        i0, i1 = int(round(gt.t_start_s / dt)), int(round(gt.t_end_s / dt))
        s = estimate_event(robot, rec["q"], mu, rec.t_s, i0, i1, link, K_O).settled
        assert s.contact_point_link_m is not None
        assert np.linalg.norm(s.contact_point_link_m - np.asarray(gt.point_link_m)) < 0.05
        assert _angle_deg(s.force_world_n, np.asarray(gt.force_world_n)) < 20.0
        # baseline subtraction matters here (heavier hand, friction): without it, worse or equal
        raw = estimate_event(robot, rec["q"], mu, rec.t_s, i0, i1, link, K_O, baseline="none").settled
        if raw.contact_point_link_m is not None:
            assert np.linalg.norm(s.contact_point_link_m - np.asarray(gt.point_link_m)) <= (
                np.linalg.norm(raw.contact_point_link_m - np.asarray(gt.point_link_m)) + 0.005
            )


def test_proximal_link_is_reported_unobservable(robot: RobotModel) -> None:
    rec, mu = _run(robot, 4, 0, Effects())
    events = detect_events(rec.t_s, mu, auto_thresholds(mu))
    assert events and events[0].link_index == 4
    e = events[0]
    s = estimate_event(robot, rec["q"], mu, rec.t_s, e.i_detect, e.i_end, 4, K_O).settled
    assert s.jacobian_rank == 4 and s.unobservable is not None
    assert s.contact_point_world_m is None and s.force_world_n is None and s.confidence == 0.0


def test_analyze_locates_a_push_whose_friction_flip_a_constant_baseline_misses(robot: RobotModel) -> None:
    """The issue's realistic mix (noise, 12 bit, 300 Hz, 1 ms, 20-bit encoders, 0.5 Nm Coulomb
    friction, hand +10 %), all joints moving, a 40 N push on link 6: the push stops joints whose
    friction then flips. analyze's friction baseline keeps the point within 5 mm; the constant
    pre-event baseline on the same event misses by cm."""
    from collide.analysis import run_analysis
    from collide.simulate import Trajectory

    effects = Effects(
        encoder_increments=2**20, gear_ratio=1.0, torque_noise_nm=0.3, torque_bits=12, filter_hz=300.0,
        delay_s=1e-3, link_friction_nm=0.5, ee_mass_factor=1.1,
    )  # fmt: skip
    sc = Scenario(
        duration_s=3.0,
        trajectory=Trajectory(kind="sine", amplitude=(0.3,) * 7, frequency_hz=(0.3, 0.25, 0.35, 0.3, 0.4, 0.35, 0.3)),
        contacts=(ContactSpec(link=6, peak_force_n=40.0, t_start_s=1.3, duration_s=0.4),),
        effects=effects,
    )
    rec = simulate(sc, seed=1, robot=robot).recording
    rep = run_analysis(rec, robot, ["momentum"], MonitorSettings(k_o=K_O)).monitors[0]
    assert rep.score is not None and rep.score.false == 0
    (found,) = [e for e in rep.events if e.event.link_index == 6]
    gt = np.asarray(rec.ground_truth.contacts[0].point_link_m)
    assert found.contact is not None and found.contact.settled.contact_point_link_m is not None
    assert np.linalg.norm(found.contact.settled.contact_point_link_m - gt) < 0.005
    e = found.event
    pre = estimate_event(robot, rec["q"], rep.result.residual, rec.t_s, e.i_detect, e.i_end, 6, K_O).settled
    assert pre.contact_point_link_m is None or np.linalg.norm(pre.contact_point_link_m - gt) > 0.02
