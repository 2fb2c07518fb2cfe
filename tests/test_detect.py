"""Thresholds (eq. 54), events and isolation (eq. 58), and scoring against ground truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from collide.detect import (
    AUTO_MIN_NM,
    RELEASE_FRACTION,
    Thresholds,
    auto_thresholds,
    auto_thresholds_for,
    detect_events,
    isolate_link,
    score_events,
    startup_s,
)
from collide.signals import Contact, GroundTruth
from collide.thresholds_file import ThresholdsFile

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
    # AUTO_SIGMAS (7) sigma of 0.05 Nm noise plus the 0.5 Nm floor; contacts (10 % of samples) barely move it
    assert np.all(th.values > 0.5 + 6 * 0.05) and np.all(th.values < 0.5 + 8.5 * 0.05)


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


# ---- start-up, per-joint floors, hysteresis, minimum duration, baseline isolation ----


def test_observer_start_up_raises_no_event_with_the_automatic_thresholds():
    """r(0) = 0 (eq. 46) against a band around the log's offset: the first 5/K_O are left out."""
    k_o, rng = 50.0, np.random.default_rng(1)
    t = np.arange(2000) * DT
    offset = np.array([2.0, -1.5, 0.8, 1.0, 0.4, -0.3, 0.2])
    mu = offset * (1.0 - np.exp(-k_o * t))[:, None] + rng.normal(0, 0.02, (2000, 7))
    plain = detect_events(t, mu, auto_thresholds_for(mu, "Nm", 0.5))
    assert plain and plain[0].t_detect_s == 0.0  # what the rule without a start-up reported
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=k_o)
    assert th.settle_s == pytest.approx(5.0 / k_o)
    assert detect_events(t, mu, th, k_o=k_o) == []


def test_start_up_is_at_least_a_few_samples_on_a_slow_log():
    assert startup_s(50.0, 1e-3) == pytest.approx(0.1)
    assert startup_s(50.0, 0.1) == pytest.approx(0.5)  # 10 Hz: five samples, not half of one


def test_a_file_without_start_up_still_leaves_it_out(tmp_path):
    path = tmp_path / "th.toml"
    path.write_text('[monitors."momentum"]\nthreshold = [1, 1, 1, 1, 1, 1, 1]\n')
    t = np.arange(500) * DT
    tfile = ThresholdsFile.load(path)
    th = tfile.thresholds_for("momentum", np.zeros((500, 7)), "Nm", 0.5, t_s=t, k_o=25.0)
    assert th.settle_s == pytest.approx(0.2)


def test_each_joint_gets_its_own_floor_and_a_noise_free_log_does_not_alarm():
    rng = np.random.default_rng(2)
    mu = rng.normal(0, 1.0, (3000, 7)) * np.array([0.5, 0.5, 0.2, 0.2, 0.02, 0.02, 0.0])
    mu[:, 6] = 1e-13 * rng.standard_normal(3000)  # round-off only
    th = auto_thresholds_for(mu, "Nm", 0.5, np.full(7, 87.0))
    assert th.values[6] == pytest.approx(AUTO_MIN_NM, rel=1e-6)  # the absolute minimum
    assert th.values[4] < 0.3 < th.values[0]  # from each joint's spread, not 1.74 Nm on all
    t = np.arange(3000) * DT
    assert detect_events(t, mu, th) == []
    old = auto_thresholds_for(mu, "Nm", 0.5, np.full(7, 87.0), per_joint_floor=False)
    assert np.all(old.values >= 1.74)


def _chattering(n=3000):
    """A push whose residual dips below epsilon = 1 three times for 60 ms, staying above 0.5."""
    t = np.arange(n) * DT
    mu = np.zeros((n, 7))
    push = (t >= 1.0) & (t < 1.8)
    mu[push, 0] = 1.5
    for t0 in (1.15, 1.35, 1.55):
        mu[(t >= t0) & (t < t0 + 0.06), 0] = 0.7
    return t, mu


def test_hysteresis_keeps_a_chattering_push_one_event_from_its_first_crossing():
    t, mu = _chattering()
    th = Thresholds(np.ones(7), "test")
    plain = detect_events(t, mu, th, release_fraction=1.0, hold_s=0.0, min_duration_s=0.0)
    assert len(plain) == 4
    (one,) = detect_events(t, mu, th)
    assert one.t_detect_s == plain[0].t_detect_s == pytest.approx(1.0)
    assert one.t_end_s == pytest.approx(1.799)


def test_release_needs_the_hold_time_below_the_release_level():
    t = np.arange(3000) * DT
    mu = np.zeros((3000, 7))
    mu[(t >= 1.0) & (t < 1.2), 0] = 2.0
    mu[(t >= 1.2) & (t < 1.26), 0] = 0.2  # below release for 60 ms > HOLD_S: released
    mu[(t >= 1.26) & (t < 1.4), 0] = 2.0  # over threshold again (merging off)
    events = detect_events(t, mu, Thresholds(np.ones(7), "test"), merge_gap_s=0.0)
    assert len(events) == 2
    events = detect_events(t, mu, Thresholds(np.ones(7), "test"), merge_gap_s=0.0, hold_s=0.1)
    assert len(events) == 1


def test_events_shorter_than_the_minimum_duration_are_dropped():
    t = np.arange(1000) * DT
    mu = np.zeros((1000, 7))
    mu[500:503, 2] = 5.0  # 3 ms spike
    th = Thresholds(np.ones(7), "test")
    assert detect_events(t, mu, th) == []
    (spike,) = detect_events(t, mu, th, min_duration_s=0.0)
    assert spike.t_detect_s == pytest.approx(0.5)
    mu[600:610, 2] = 5.0  # 10 ms: kept
    assert [e.i_detect for e in detect_events(t, mu, th)] == [600]


def _model_error_and_a_distal_push(n=3000, seed=3):
    """A slowly varying model error of +-3 Nm on joints 1-4 (thresholds must cover it), noise
    0.02 Nm, and a push on link 7 at 1.5 s changing joints 1-4 by 4 Nm and joints 5-7 by 0.6 Nm."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    mu = rng.normal(0, 0.02, (n, 7))
    mu[:, :4] += 3.0 * np.sin(2 * np.pi * 0.3 * t)[:, None]
    mu[:, 4:] += 0.4 * np.sin(2 * np.pi * 0.2 * t)[:, None]  # friction-like: with the push still under 1.2 Nm
    rise = np.clip((t - 1.5) / 0.05, 0, 1) * (t < 1.9)
    mu += rise[:, None] * np.array([4.0, -4.0, 4.0, 4.0, 0.6, -0.6, 0.6])
    return t, mu


def test_isolation_from_the_change_finds_a_distal_link_that_the_thresholds_miss():
    t, mu = _model_error_and_a_distal_push()
    th = Thresholds(np.array([4.0, 4.0, 4.0, 4.0, 1.2, 1.2, 1.2]), "test")
    (by_threshold,) = detect_events(t, mu, th, isolation="threshold")
    assert by_threshold.link_index == 4 and by_threshold.isolation == "threshold"  # eq. 58 on the raw mu
    (ev,) = detect_events(t, mu, th)
    assert ev.link_index == 7 and ev.isolation == "baseline" and ev.joints_changed == (1, 2, 3, 4, 5, 6, 7)
    assert ev.t_detect_s == by_threshold.t_detect_s  # isolation does not move the detection


def test_joints_above_the_contact_stay_unchanged_eq57():
    t, mu = _model_error_and_a_distal_push()
    mu[:, 4:] -= np.clip((t - 1.5) / 0.05, 0, 1)[:, None] * (t < 1.9)[:, None] * np.array([0.6, -0.6, 0.6])
    changed = isolate_link(t, mu, 1520, 1850, 50.0)
    assert changed == (1, 2, 3, 4)


def test_isolation_without_a_baseline_falls_back_to_the_thresholds():
    t = np.arange(1000) * DT
    assert isolate_link(t, np.zeros((1000, 7)), 40, 200, 50.0) is None  # 3/K_O = 60 samples before it


def _friction_log(n=4000, seed=3, sigma=0.1, amp=0.4, k_o=50.0):
    """A collision-free residual as Coulomb friction leaves it: +-amp flipping with a 0.5 Hz
    velocity's sign, smoothed by the observer (eq. 47, 1/K_O), plus noise sigma."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    step = amp * np.sign(np.sin(2 * np.pi * 0.5 * t + 0.3))[:, None] * np.ones((1, 3))
    a = k_o * DT  # the observer's first-order filter, exactly discretised enough at 1 kHz
    slow = np.empty_like(step)
    slow[0] = step[0]
    for k in range(1, n):
        slow[k] = slow[k - 1] + a * (step[k] - slow[k - 1])
    return t, slow + rng.normal(0, sigma, (n, 3))


def test_second_pass_is_the_free_max_plus_a_noise_margin():
    """Friction's +-0.4 Nm offset: its MAD is ~0.4, so 7 x 1.4826 MAD is ~4.4 Nm; the second pass
    takes the largest excursion about the middle of the range (0.4 + ~3.7 sigma of the 0.1 Nm
    noise over 4000 samples) plus 3 sigma of the high-passed residual: ~0.4 + 7 x 0.1."""
    t, mu = _friction_log()
    first = auto_thresholds_for(mu, "Nm", 0.5)  # no clock: the robust first pass alone
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=50.0)
    assert np.all(first.values > 3.5)
    assert np.all(th.values > 0.4 + 0.05 + 5 * 0.1) and np.all(th.values < 0.4 + 0.05 + 9 * 0.1)
    assert np.all(np.abs(th.center) < 0.1)  # the middle of the +-0.4 swing, not one of its levels
    assert detect_events(t, mu, th, k_o=50.0) == []  # still no false event on the free log


def test_second_pass_detects_an_impact_sooner_than_the_robust_rule():
    t, mu = _friction_log()
    hit = (t >= 2.2) & (t < 2.25)
    mu[hit, :] += 8.0 * np.sin(np.pi * (t[hit] - 2.2) / 0.05)[:, None] * (1.0 - np.exp(-50.0 * (t[hit] - 2.2)))[:, None]
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=50.0)
    (ev,) = detect_events(t, mu, th, k_o=50.0)
    first = auto_thresholds_for(mu, "Nm", 0.5)
    (late,) = detect_events(t, mu, replace(first, settle_s=th.settle_s), k_o=50.0)
    assert ev.t_detect_s >= 2.2
    assert late.t_detect_s > ev.t_detect_s + 0.005


def test_second_pass_leaves_out_the_contacts_and_keeps_the_minimum_on_a_noise_free_log():
    t = np.arange(5000) * DT
    mu = np.zeros((5000, 2))
    mu[:, 1] = 1e-13 * np.random.default_rng(4).standard_normal(5000)  # round-off only
    mu[(t >= 1.0) & (t < 3.0), 0] = 5.0  # a push over 40 % of the log
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=50.0)
    assert th.values == pytest.approx([AUTO_MIN_NM, AUTO_MIN_NM], rel=1e-6)
    (ev,) = detect_events(t, mu, th, k_o=50.0)
    assert ev.t_detect_s == pytest.approx(1.0)


def test_second_pass_never_raises_the_robust_level():
    """A contact the first pass missed stays in the 'free' part: the level cannot exceed the first pass."""
    rng = np.random.default_rng(5)
    t = np.arange(3000) * DT
    mu = rng.normal(0, 0.05, (3000, 1))
    mu[(t >= 1.0) & (t < 1.3), 0] += 0.45  # under the first pass's 7 sigma + 0.05
    first = auto_thresholds_for(mu, "Nm", 0.5)
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=50.0)
    assert np.all(th.values <= first.values + 1e-12)


def test_an_event_ends_although_half_the_noise_model_level_lies_inside_the_free_band():
    """The release level covers the free band (friction's swing): a push ends its event soon after it ends."""
    t, mu = _friction_log(sigma=0.02)  # as on the Panda's distal joints: friction's swing >> the noise
    push = (t >= 1.2) & (t < 1.5)
    mu[push, :] += 10.0  # the first pass (4-8 Nm: MAD of a two-level offset) sees it, so it is left out
    th = auto_thresholds_for(mu, "Nm", 0.5, t_s=t, k_o=50.0)
    free = (t > 0.1) & ((t < 0.9) | (t > 1.6))
    # half epsilon lies inside the band the collision-free residual covers (friction's swing + noise)
    assert np.all(RELEASE_FRACTION * th.values < np.abs(mu[free] - th.center).max(axis=0))
    (ev,) = detect_events(t, mu, th, k_o=50.0)
    assert ev.t_detect_s == pytest.approx(1.2, abs=0.005)
    assert ev.t_end_s is not None and ev.t_end_s < 1.5 + 5.0 / 50.0
    # with half epsilon alone the event runs on until friction's next reversal (1.9 s) crosses the centre
    (late,) = detect_events(t, mu, replace(th, release_band=None), k_o=50.0)
    assert late.t_end_s is None or late.t_end_s > 1.8


def test_event_free_mask_is_the_samples_outside_every_window_and_tested():
    """event_free_mask: False exactly where some event's [t_detect - NOISE_PRE_EVENT_S, t_end + tail]
    holds the sample (overlapping and nested windows, an event running at the log's end) or it is
    not tested (the start-up, a restart window), checked sample by sample."""
    from collide.detect import LATE_TOLERANCE_S, NOISE_POST_TIME_CONSTANTS, NOISE_PRE_EVENT_S, Event, event_free_mask

    t = np.arange(5000) * DT
    spans = [(300, 400), (420, 900), (450, 500), (2000, 2001), (4990, 4999)]
    events = [Event(float(t[s]), float(t[e]) if e < 4999 else None, s, e, (1,), 1, (1.0,)) for s, e in spans]
    th = Thresholds(np.ones(7), "test", settle_s=0.1, untested_s=((3.0, 3.2),))
    k_o = 50.0
    tail = max(NOISE_POST_TIME_CONSTANTS / k_o, LATE_TOLERANCE_S)
    want = ~th.untested(t)
    for ev in events:
        end = t[ev.i_end] if ev.t_end_s is not None else t[-1]
        want &= ~((t >= t[ev.i_detect] - NOISE_PRE_EVENT_S) & (t <= end + tail))
    assert np.array_equal(event_free_mask(t, events, th, k_o), want)
    assert np.array_equal(event_free_mask(t, [], th, k_o), ~th.untested(t))
