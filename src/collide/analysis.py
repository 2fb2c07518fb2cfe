"""The analyze pipeline: monitors -> thresholds -> events -> isolation -> score. No printing."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from collide.detect import (
    Event,
    Score,
    Thresholds,
    auto_thresholds_for,
    detect_events,
    has_thresholds,
    load_thresholds,
    score_events,
)
from collide.monitors import MonitorResult, MonitorSettings, get_monitor
from collide.robot import RobotModel
from collide.signals import Recording


@dataclass(frozen=True)
class EventReport:
    """A detected event with its isolated link name and, when found, contact point and force."""

    event: Event
    link: str
    contact: Any | None = None  # collide.isolate.EventEstimate


@dataclass(frozen=True)
class MonitorReport:
    """What one monitor found in one recording; skipped holds the reason it could not run."""

    name: str
    result: MonitorResult | None
    thresholds: Thresholds | None
    events: tuple[EventReport, ...]
    score: Score | None
    seconds: float
    skipped: str | None = None


@dataclass(frozen=True)
class Analysis:
    """The whole analysis of one recording."""

    recording: Recording
    robot: str
    monitors: tuple[MonitorReport, ...]


def _estimate_contacts(
    robot: RobotModel,
    rec: Recording,
    q: np.ndarray,
    result: MonitorResult,
    events: Sequence[Event],
    settings: MonitorSettings,
    tcp_frame: str | None,
) -> list[Any | None]:
    """Contact point and force for each isolated event (Sections IV-B, IV-C), when available."""
    try:
        from collide.isolate import estimate_event
    except ImportError:  # isolation module not installed in this build
        return [None] * len(events)
    out: list[Any | None] = []
    for ev in events:
        if not (result.per_joint and result.isolates and ev.link_index > 0):
            out.append(None)
            continue
        out.append(
            estimate_event(
                robot,
                q,
                result.residual,
                rec.t_s,
                ev.i_detect,
                ev.i_end,
                ev.link_index,
                settings.k_o,
                tcp_frame=tcp_frame,
            )
        )
    return out


REFERENCE = "tau_ext_ref"  # the robot's own external-torque estimate, read from the log


def run_analysis(
    rec: Recording,
    robot: RobotModel,
    monitor_names: Sequence[str],
    settings: MonitorSettings,
    thresholds_file: str | Path | None = None,
    tcp_frame: str | None = None,
    isolate_contacts: bool = True,
    include_reference: bool = True,
) -> Analysis:
    """Run each named monitor on rec, detect and isolate events, and score them when rec has ground truth.

    With include_reference and a log that carries the robot's own estimate (tau_ext_ref, e.g.
    Franka's tau_ext_hat_filtered), that signal is thresholded and scored the same way, as a
    last report named "tau_ext_ref", so the built-in monitor sits beside ours.
    """
    from collide.monitors.base import link_state

    reports = []
    t_s = rec.t_s
    names = list(monitor_names)
    if include_reference and rec.has(REFERENCE):
        names.append(REFERENCE)
    for name in names:
        start = time.perf_counter()
        if name == REFERENCE:
            result = MonitorResult(REFERENCE, rec[REFERENCE], notes=("the robot's own estimate",))
        else:
            monitor = get_monitor(name)
            reason = monitor.missing(rec, settings)
            if reason is not None:
                reports.append(MonitorReport(name, None, None, (), None, 0.0, skipped=reason))
                continue
            result = monitor.run(rec, robot, settings)
        seconds = time.perf_counter() - start
        mu = result.residual
        if thresholds_file is not None and not (name == REFERENCE and not has_thresholds(thresholds_file, name)):
            thresholds = load_thresholds(thresholds_file, name, mu.shape[1])
        else:
            thresholds = auto_thresholds_for(mu, result.unit, result.threshold_floor, robot.effort_limit)
        events = detect_events(t_s, mu, thresholds, isolates=result.isolates and result.per_joint)
        contacts: list[Any | None] = [None] * len(events)
        if isolate_contacts and events and result.per_joint and result.isolates:
            q, _, _ = link_state(rec, settings)
            contacts = _estimate_contacts(robot, rec, q, result, events, settings, tcp_frame)
        event_reports = tuple(
            EventReport(
                ev,
                robot.link_frames[ev.link_index - 1] if ev.link_index > 0 else "",
                est,
            )
            for ev, est in zip(events, contacts)
        )
        score = (
            score_events(events, rec.ground_truth, t_s=t_s, thresholds=thresholds)
            if rec.ground_truth is not None
            else None
        )
        reports.append(MonitorReport(name, result, thresholds, event_reports, score, seconds))
    return Analysis(recording=rec, robot=robot.name, monitors=tuple(reports))
