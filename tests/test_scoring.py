"""collide.scoring.Score: the one score type; its rates are defined once and pool over logs."""

from __future__ import annotations

import numpy as np
import pytest

from collide.scoring import Score


def test_rates_of_one_score():
    s = Score(detected=3, missed=1, false=2, delays_s=(0.010, 0.030, 0.020), link_correct=2, link_total=3,
              lags_s=(0.004, 0.002), free_min=0.5)  # fmt: skip
    assert s.n_contacts == 4 and s.detection_rate == 0.75
    assert s.false_per_min == 4.0  # 2 false events in half a minute of contact-free time
    assert s.link_accuracy == pytest.approx(2 / 3)
    assert s.delay_ms_median == pytest.approx(20.0) and s.delay_ms_max == pytest.approx(30.0)
    assert s.delay_ms_p90 == pytest.approx(float(np.percentile([10.0, 20.0, 30.0], 90)))
    assert s.lag_ms_median == pytest.approx(3.0) and s.lag_ms_max == pytest.approx(4.0)


def test_unknown_rates_are_none_not_zero():
    s = Score()
    assert s.detection_rate is None and s.link_accuracy is None and s.delay_ms_median is None
    assert s.false_per_min is None  # no contact-free time known
    assert Score(false=3, free_min=0.0).false_per_min is None


def test_pooled_sums_counts_and_time_and_takes_the_median_over_every_contact():
    a = Score(detected=1, missed=0, false=1, delays_s=(0.1,), link_correct=1, link_total=1, free_min=1.0)
    b = Score(detected=2, missed=1, false=0, delays_s=(0.2, 0.3), link_correct=1, link_total=2, free_min=3.0)
    free = Score(false=2, free_min=None)  # a log whose contact-free time is unknown
    p = Score.pooled([a, b, free])
    assert (p.detected, p.missed, p.false, p.link_correct, p.link_total) == (3, 1, 3, 2, 3)
    assert p.delays_s == (0.1, 0.2, 0.3) and p.free_min == 4.0
    assert p.delay_ms_median == pytest.approx(200.0)  # over the contacts, not a median of medians (175)
    assert p.false_per_min == pytest.approx(3 / 4.0)
    assert Score.pooled([]) == Score() and Score.pooled([free]).free_min is None
