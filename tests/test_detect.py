"""Thresholds (eq. 54), events and isolation (eq. 58), and scoring against ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from collide.detect import (
    Thresholds,
    auto_thresholds,
    detect_events,
    score_events,
)
from collide.signals import Contact, GroundTruth

DT = 1e-3


def _contact(t0, t1, link):
    return Contact(t0, t1, f"panda_link{link}", link, (0, 0, 0), (0, 0, 0), (0, 0, 1))


def _residual(n=3000, seed=0):
    """Noise of 0.05 Nm on 7 joints, a link-4 contact at 1.0-1.2 s and a link-6 one at 2.0-2.1 s."""
    rng = np.random.default_rng(seed)
    mu = rng.normal(0, 0.05, (n, 7))
    t = np.arange(n) * DT
    mu[(t >= 1.0) & (t < 1.2), :4] += [3.0, -5.0, 2.0, 4.0]
    mu[(t >= 2.0) & (t < 2.1), :6] += [1.0, 2.0, -1.0, 2.0, 1.5, 1.0]
    return t, mu


def test_auto_thresholds_ignore_contacts_and_sit_above_noise():
    _, mu = _residual()
    th = auto_thresholds(mu, floor=0.5)
    # 6 sigma of 0.05 Nm noise plus the 0.5 Nm floor; contacts (10 % of samples) barely move it
    assert np.all(th.values > 0.5 + 5 * 0.05) and np.all(th.values < 0.5 + 7.5 * 0.05)


def test_events_isolate_the_colliding_link_eq58():
    t, mu = _residual()
    events = detect_events(t, mu, auto_thresholds(mu))
    assert len(events) == 2
    first, second = events
    assert first.t_detect_s == pytest.approx(1.0, abs=DT) and first.t_end_s == pytest.approx(1.199, abs=2 * DT)
    assert first.joints == (1, 2, 3, 4) and first.link_index == 4
    assert second.link_index == 6
    assert first.peak_residual[1] == pytest.approx(5.0, abs=0.3)


def test_events_closer_than_merge_gap_are_one():
    t = np.arange(1000) * DT
    mu = np.zeros((1000, 2))
    mu[100:120, 0] = 2.0
    mu[140:160, 0] = 2.0  # 20 ms later: same event
    mu[400:420, 1] = 2.0  # far: a second event
    events = detect_events(t, mu, Thresholds(np.array([1.0, 1.0]), "test"))
    assert [(e.i_detect, e.i_end, e.link_index) for e in events] == [(100, 159, 1), (400, 419, 2)]


def test_event_running_at_the_end_has_no_end_time():
    t = np.arange(100) * DT
    mu = np.zeros((100, 1))
    mu[90:] = 5.0
    (event,) = detect_events(t, mu, Thresholds(np.array([1.0]), "test"))
    assert event.t_end_s is None


def test_score_counts_delays_misses_false_and_links():
    t, mu = _residual()
    events = detect_events(t, mu, auto_thresholds(mu))
    truth = GroundTruth(contacts=(_contact(0.998, 1.2, 4), _contact(2.0, 2.1, 5), _contact(2.5, 2.6, 3)))
    score = score_events(events, truth)
    assert (score.detected, score.missed, score.false) == (2, 1, 0)
    assert score.delay_ms_max == pytest.approx(2.0, abs=1.1)
    assert (score.link_correct, score.link_total) == (1, 2)  # link 6 found for a link-5 contact


def test_event_far_from_any_contact_is_false():
    t, mu = _residual()
    events = detect_events(t, mu, auto_thresholds(mu))
    score = score_events(events, GroundTruth(contacts=(_contact(1.0, 1.2, 4),)))
    assert (score.detected, score.false) == (1, 1)


def test_overlapping_contacts_share_one_event_and_the_highest_link():
    """A second contact starting during a running event is detected (delay 0); link = max (eq. 58)."""
    t = np.arange(3000) * DT
    mu = np.zeros((3000, 7))
    mu[(t >= 0.8) & (t < 1.6), :4] = 3.0  # link-4 contact
    mu[(t >= 1.2) & (t < 2.0), :6] += 2.0  # link-6 contact overlapping it
    events = detect_events(t, mu, Thresholds(np.full(7, 1.0), "test"))
    assert len(events) == 1 and events[0].link_index == 6
    score = score_events(events, GroundTruth(contacts=(_contact(0.8, 1.6, 4), _contact(1.2, 2.0, 6))))
    assert (score.detected, score.missed, score.false) == (2, 0, 0)
    assert score.delays_s == (0.0, 0.0) and (score.link_correct, score.link_total) == (2, 2)


def test_event_that_starts_before_a_contact_is_false_and_does_not_detect_it():
    t = np.arange(2000) * DT
    mu = np.zeros((2000, 2))
    mu[(t >= 0.5) & (t < 1.5), 0] = 3.0  # starts 0.5 s before the contact
    events = detect_events(t, mu, Thresholds(np.full(2, 1.0), "test"))
    score = score_events(events, GroundTruth(contacts=(_contact(1.0, 1.2, 1),)))
    assert (score.detected, score.missed, score.false) == (0, 1, 1)


def test_lag_counts_from_when_the_true_torque_exceeds_the_threshold():
    """A ramp: the delay includes the rise time, the lag only what the monitor adds."""
    t = np.arange(2000) * DT
    tau = np.zeros((2000, 1))
    tau[:, 0] = np.clip((t - 1.0) / 0.2, 0, 1) * 5.0 * (t < 1.5)  # 0 -> 5 Nm over 0.2 s
    mu = np.zeros_like(tau)
    mu[1010:] = tau[1000:-10]  # the "monitor" is 10 ms late
    th = Thresholds(np.array([1.0]), "test")
    events = detect_events(t, mu, th)
    truth = GroundTruth(contacts=(_contact(1.0, 1.5, 1),), tau_ext=tau)
    score = score_events(events, truth, t_s=t, thresholds=th)
    assert score.delay_ms_median == pytest.approx(50.0, abs=1.5)  # 1 Nm of 5 reached at 40 ms, +10
    assert score.lag_ms_median == pytest.approx(10.0, abs=1.5)
    assert score.contacts[0].visible is True
