"""The analyze pipeline: monitors -> thresholds -> events -> isolation -> score. No printing."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from collide.detect import Event, Thresholds, detect_events, event_free_mask, score_events
from collide.errors import MonitorError
from collide.monitors import MonitorResult, MonitorSettings, get_monitor
from collide.monitors.base import CHUNK_SAMPLES, WindowRunner, can_stream, run_monitor
from collide.phases import motion_phases
from collide.robot import RobotModel, threads
from collide.scoring import Score
from collide.signals import Recording
from collide.thresholds_file import ThresholdsFile, load_thresholds_file, thresholds_for

if TYPE_CHECKING:
    from collide.isolate import EventEstimate
    from collide.isolate.contact import IsolationSettings
    from collide.model_error import Payload, StaticOffset


@dataclass(frozen=True)
class EventReport:
    """A detected event with its isolated link name and, when found, contact point and force."""

    event: Event
    link: str
    contact: EventEstimate | None = None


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
    streamed: bool | None = None  # ran in time chunks (True), whole on a log longer than one (False), else None
    k_o: float | None = None  # the observer gain it ran at [1/s] (a thresholds file may give each monitor its own)


@dataclass(frozen=True)
class Analysis:
    """The whole analysis of one recording."""

    recording: Recording
    robot: str
    monitors: tuple[MonitorReport, ...]


REFERENCE = "tau_ext_ref"  # the robot's own external-torque estimate, read from the log


@dataclass(frozen=True)
class MonitorRun:
    """One monitor on one log: its result and the wall-clock seconds of its run, or why it was skipped."""

    name: str
    result: MonitorResult | None
    seconds: float = 0.0
    skipped: str | None = None
    streamed: bool | None = None  # as MonitorReport.streamed
    k_o: float = 50.0  # the observer gain it ran at [1/s] (settings.k_o, or its own: run_monitors' k_o_of)


def run_monitors(
    rec: Recording,
    robot: RobotModel,
    names: Sequence[str],
    settings: MonitorSettings,
    include_reference: bool = True,
    chunk_samples: int | None = CHUNK_SAMPLES,
    windows: WindowRunner | None = None,
    k_o_of: Mapping[str, float] | None = None,
) -> list[MonitorRun]:
    """The one loop that runs monitors on a log, for analyze, compare and calibrate-threshold.

    k_o_of: monitors that run at a K_O of their own (a thresholds file's choice per monitor,
    ThresholdsFile.monitor_gains) instead of settings.k_o; each MonitorRun says its k_o.

    Error policy: a monitor that cannot run on this log is skipped with its one-line reason,
    whether its `missing()` says so before the run or the run raises a MonitorError (a signal
    it cannot use, a model that does not fit the log); the others go on. Errors of the user's
    configuration (ConfigError: unknown monitor, bad option) are raised. With include_reference
    and a log that carries the robot's own estimate tau_ext_ref, it comes last, as a run named
    REFERENCE (seconds 0: nothing was computed). seconds: wall clock of the run alone.
    """
    out: list[MonitorRun] = []
    raw = rec  # the robot's own estimate is read from the log as it is
    robot, rec, settings, note = model_error_compensated(rec, robot, settings)
    common = settings
    for name in names:
        monitor = get_monitor(name)
        own = (k_o_of or {}).get(name)
        settings = replace(common, k_o=own) if own is not None and common.k_o_joints is None else common
        reason = monitor.missing(rec, settings)
        if reason is None:
            start = time.perf_counter()
            try:
                result = run_monitor(monitor, rec, robot, settings, chunk_samples, windows)
            except MonitorError as err:
                reason = str(err)
        if reason is not None:
            out.append(MonitorRun(name, None, 0.0, reason, k_o=settings.k_o))
            continue
        if note:
            result = replace(result, notes=(*result.notes, note))
        streamed = (
            can_stream(monitor, rec, settings) if chunk_samples is not None and rec.n_samples > chunk_samples else None
        )
        out.append(MonitorRun(name, result, time.perf_counter() - start, streamed=streamed, k_o=settings.k_o))
    rec = raw
    if include_reference and rec.has(REFERENCE):
        note = f"from {rec.sources.get(REFERENCE, 'the log')}"
        out.append(MonitorRun(REFERENCE, MonitorResult(REFERENCE, rec[REFERENCE], notes=(note,)), k_o=common.k_o))
    return out


_CORRECTED: list[tuple[RobotModel, Payload, RobotModel]] = []  # the last model a payload was put into


def with_payload(robot: RobotModel, payload: Payload | None) -> RobotModel:
    """robot with the identified last body (model_error.Payload.apply), the copy kept for the next log."""
    if payload is None:
        return robot
    for base, pay, corrected in _CORRECTED:
        if base is robot and pay == payload:
            return corrected
    corrected = payload.apply(robot)
    _CORRECTED[:] = [(robot, payload, corrected)]
    return corrected


def offset_compensated(rec: Recording, robot: RobotModel, offset: StaticOffset | None) -> Recording:
    """rec with tau_off(q) subtracted from the torque signal it was identified on (when rec has it and q)."""
    if offset is None or not rec.has(offset.torque_signal, "q"):
        return rec
    name = offset.torque_signal
    return replace(rec, signals={**rec.signals, name: rec[name] - offset.torque(robot, rec["q"])})


def model_error_compensated(
    rec: Recording, robot: RobotModel, settings: MonitorSettings
) -> tuple[RobotModel, Recording, MonitorSettings, str | None]:
    """The measured model error removed before the monitors run (collide.model_error, collide.payload).

    settings.payload replaces the robot's last body (every monitor's M, C, g, beta carry it);
    settings.static_offset is subtracted from the torque signal of rec and of the reference runs
    (the torque tube compares the two). Returns (robot, rec, settings, note); note None: nothing done.

    Raises:
        ConfigError: a payload or offset identified on another model.
    """
    if settings.payload is None and settings.static_offset is None:
        return robot, rec, settings, None
    robot = with_payload(robot, settings.payload)
    said = []
    if settings.payload is not None:
        said.append(f"payload {settings.payload.describe()}")
    offset = settings.static_offset
    if offset is not None:
        if rec.has(offset.torque_signal, "q"):
            rec = offset_compensated(rec, robot, offset)
            refs = tuple(offset_compensated(r, robot, offset) for r in settings.reference_runs)
            settings = replace(settings, reference_runs=refs)
            said.append(f"static offset ({offset.basis}) subtracted from {offset.torque_signal}")
        else:
            said.append(f"static offset not compensated (no {offset.torque_signal} or q in the log)")
    return robot, rec, settings, "model error compensated (thresholds file): " + "; ".join(said)


def run_analysis(
    rec: Recording,
    robot: RobotModel,
    monitor_names: Sequence[str],
    settings: MonitorSettings,
    thresholds_file: str | Path | ThresholdsFile | None = None,
    tcp_frame: str | None = None,
    isolate_contacts: bool = True,
    include_reference: bool = True,
    chunk_samples: int | None = CHUNK_SAMPLES,
    isolation: IsolationSettings | None = None,
    windows: WindowRunner | None = None,
    motion_levels: bool = True,
) -> Analysis:
    """Run each named monitor on rec, detect and isolate events, and score them when rec has ground truth.

    With include_reference and a log that carries the robot's own estimate (tau_ext_ref, e.g.
    Franka's tau_ext_hat_filtered), that signal is thresholded and scored the same way, as a
    last report named "tau_ext_ref", so the built-in monitor sits beside ours.

    thresholds_file: the file (or its path, read here) whose thresholds every monitor must find
    (the robot's own estimate takes them only where the file gives some); None: the automatic rule.
    chunk_samples: monitors that stream (momentum, link-momentum; monitors.base.ChunkedMonitor)
    run in time chunks of this many samples, their state carried exactly; None: whole log.
    isolation: the tolerances and virtual sensor frame of contact estimation (isolate.contact).
    windows: first-order observers run in windows apart, e.g. on a cluster (monitors.base.run_monitor).
    motion_levels: classify each sample's motion phase (collide.phases) and test it against that
    phase's level (a file's phase_threshold, or the automatic rule per phase); False: one level.
    """
    from collide.monitors.base import link_state

    tfile = load_thresholds_file(thresholds_file)
    reports = []
    t_s = rec.t_s
    gains = tfile.monitor_gains(monitor_names) if tfile is not None else None  # the file's K_O per monitor
    # the motion phases need only the log: classified in a second thread while the monitors run
    # (its numpy calls on 64k-sample blocks release the GIL for nearly all of its time), unless the
    # process keeps to one thread (a batch's worker processes: robot.set_threads(1))
    if motion_levels and threads() > 1:
        with ThreadPoolExecutor(1, thread_name_prefix="collide-phases") as pool:
            pending = pool.submit(motion_phases, rec)
            runs = run_monitors(rec, robot, monitor_names, settings, include_reference, chunk_samples, windows, gains)
            phases = pending.result()
    else:
        runs = run_monitors(rec, robot, monitor_names, settings, include_reference, chunk_samples, windows, gains)
        phases = motion_phases(rec) if motion_levels else None
    for run in runs:
        name, result, seconds, k_o = run.name, run.result, run.seconds, run.k_o
        if result is None:
            reports.append(MonitorReport(name, None, None, (), None, 0.0, skipped=run.skipped))
            continue
        mu = result.residual
        # the robot's own estimate takes the file's thresholds only where the file gives some
        thresholds = thresholds_for(
            tfile, name, mu, result.unit, result.threshold_floor, robot.effort_limit, required=name != REFERENCE,
            t_s=t_s, k_o=k_o, gaps_s=rec.gap_spans_s, phases=phases,
        )  # fmt: skip
        isolates = result.isolates and result.per_joint
        events = detect_events(t_s, mu, thresholds, isolates=isolates, k_o=k_o, phases=phases)
        contacts: list[EventEstimate | None] = [None] * len(events)
        if isolate_contacts and isolates and events:
            # contact point and force of each isolated event (Sections IV-B, IV-C)
            from collide.isolate import estimate_events

            q, dq, _ = link_state(rec, settings)
            # the friction that a contact's push flips is fitted on the samples outside every event
            free = event_free_mask(t_s, events, thresholds, k_o)
            isolated = [k for k, ev in enumerate(events) if ev.link_index > 0]
            spans = [(events[k].i_detect, events[k].i_end, events[k].link_index) for k in isolated]
            found = estimate_events(robot, q, mu, t_s, spans, k_o, tcp_frame=tcp_frame, settings=isolation,
                                    baseline="friction", dq=dq, free=free)  # fmt: skip
            for k, est in zip(isolated, found):
                contacts[k] = est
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
        reports.append(
            MonitorReport(name, result, thresholds, event_reports, score, seconds, streamed=run.streamed, k_o=k_o)
        )
    return Analysis(recording=rec, robot=robot.name, monitors=tuple(reports))


def without_series(a: Analysis) -> Analysis:
    """The analysis without its per-sample arrays: the log's signals, the true tau_ext, each monitor's mu.

    What remains (clock, sources, warnings, contacts, thresholds, events with their contact
    estimates, scores) is what the tables, --json, --csv and --track-csv report, so a batch of
    many long logs holds a few kB per log instead of every signal (about 250 MB for 10 min at
    1 kHz). Plots and MCAP outputs need the arrays: write them before.
    """
    rec = a.recording
    truth = rec.ground_truth
    slim = replace(
        rec,
        signals={},
        ground_truth=replace(truth, tau_ext=None) if truth is not None else None,
    )
    monitors = tuple(
        replace(m, result=replace(m.result, residual=np.empty((0, m.result.residual.shape[1])), extras={}))
        if m.result is not None
        else m
        for m in a.monitors
    )
    return replace(a, recording=slim, monitors=monitors)
