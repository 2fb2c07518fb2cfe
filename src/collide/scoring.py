"""The one score type: detection quality against ground truth, its derived metrics defined once.

A Score counts, for one log (detect.score_events) or for many pooled (Score.pooled), the true
contacts detected and missed, the false events (started outside every contact's window), the
per-contact detection delays and lags, the isolated links checked against the truth (eq. 58)
and the contact-free time a false event could start in. Every report derives its rates from
it: analyze's score, compare's rows, the merged results, calibrate-threshold's leave-one-log-out
and ROC tables. Pooling sums the counts and the free time and concatenates the per-contact
values, so a pooled median is over the contacts of every log, not a median of medians.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from collide.signals import Contact


def median_ms(seconds: Sequence[float]) -> float | None:
    """Median of durations in seconds, in ms; None for none."""
    return float(np.median(seconds) * 1e3) if len(seconds) else None


def max_ms(seconds: Sequence[float]) -> float | None:
    """Largest of durations in seconds, in ms; None for none."""
    return float(np.max(seconds) * 1e3) if len(seconds) else None


def p90_ms(seconds: Sequence[float]) -> float | None:
    """90th percentile of durations in seconds (linear interpolation), in ms; None for none."""
    return float(np.percentile(seconds, 90.0) * 1e3) if len(seconds) else None


@dataclass(frozen=True)
class ContactScore:
    """How one true contact was seen: the first matching event, its delay and link."""

    contact: Contact
    detected: bool
    delay_s: float | None
    link_index: int | None
    link_correct: bool | None
    lag_s: float | None = None  # detection minus the first time the true |tau_ext_i| > epsilon_i
    visible: bool | None = None  # whether the true tau_ext ever exceeds the thresholds
    # whether its event started in its own window (False: an event already running for an earlier
    # contact covered it, so it raised no alarm of its own); None when not detected
    own_alarm: bool | None = None


@dataclass(frozen=True)
class Score:
    """Detection quality against ground truth, of one log or pooled over several.

    detected / missed: true contacts found or not; false: events that started outside every
    contact's window. delays_s: one per detected contact that raised its own alarm (event start
    minus onset, 0 for a contact already covered by a running event); lags_s: detection minus
    the first time the true |tau_ext_i| exceeded epsilon_i, where known. link_correct /
    link_total: isolated links (eq. 58) right, of the contacts with a known link. contacts: the
    per-contact detail (one log's, or the logs' in order when pooled; empty when only the
    numbers are known, e.g. read from a result file). free_min: minutes of contact-free time,
    where a false event could start (None: unknown).
    """

    detected: int = 0
    missed: int = 0
    false: int = 0
    delays_s: tuple[float, ...] = ()
    link_correct: int = 0
    link_total: int = 0
    contacts: tuple[ContactScore, ...] = ()
    lags_s: tuple[float, ...] = ()
    free_min: float | None = None

    @classmethod
    def pooled(cls, scores: Iterable[Score]) -> Score:
        """The scores of several logs as one: counts and free time summed, per-contact values joined.

        free_min is None when no score knows it.
        """
        parts = list(scores)
        known = [s.free_min for s in parts if s.free_min is not None]
        return cls(
            detected=sum(s.detected for s in parts),
            missed=sum(s.missed for s in parts),
            false=sum(s.false for s in parts),
            delays_s=tuple(d for s in parts for d in s.delays_s),
            link_correct=sum(s.link_correct for s in parts),
            link_total=sum(s.link_total for s in parts),
            contacts=tuple(c for s in parts for c in s.contacts),
            lags_s=tuple(d for s in parts for d in s.lags_s),
            free_min=sum(known) if known else None,
        )

    @property
    def n_contacts(self) -> int:
        """True contacts scored: detected + missed."""
        return self.detected + self.missed

    @property
    def detection_rate(self) -> float | None:
        """detected / contacts; None without contacts."""
        total = self.n_contacts
        return self.detected / total if total else None

    @property
    def false_per_min(self) -> float | None:
        """False events per minute of contact-free time; None when that time is unknown or 0."""
        return self.false / self.free_min if self.free_min else None

    @property
    def delay_ms_median(self) -> float | None:
        return median_ms(self.delays_s)

    @property
    def delay_ms_p90(self) -> float | None:
        return p90_ms(self.delays_s)

    @property
    def delay_ms_max(self) -> float | None:
        return max_ms(self.delays_s)

    @property
    def lag_ms_median(self) -> float | None:
        return median_ms(self.lags_s)

    @property
    def lag_ms_max(self) -> float | None:
        return max_ms(self.lags_s)

    @property
    def alarms(self) -> int:
        """Contacts that raised an alarm of their own (ContactScore.own_alarm: an event starting in
        their window, not one running on from an earlier contact); every detected one when the
        per-contact detail is not known."""
        if not self.contacts:
            return self.detected
        return sum(1 for c in self.contacts if c.own_alarm)

    @property
    def alarm_delay_ms_median(self) -> float | None:
        """Median delay of the contacts that raised their own alarm (delay_ms_median without the detail)."""
        if not self.contacts:
            return self.delay_ms_median
        return median_ms([c.delay_s for c in self.contacts if c.own_alarm and c.delay_s is not None])

    @property
    def link_accuracy(self) -> float | None:
        """link_correct / link_total (eq. 58 against the truth); None without a link to check."""
        return self.link_correct / self.link_total if self.link_total else None


__all__ = ["ContactScore", "Score", "max_ms", "median_ms", "p90_ms"]
