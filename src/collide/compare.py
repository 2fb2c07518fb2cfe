"""Compare monitors on the same logs: measured cost and detection quality beside the survey's
rated columns (Tables I and II). Builds rows only; the CLI prints them.

Measured per monitor (over every log given): the compute cost of `run` in microseconds per
sample (wall clock, this run); with ground truth, detected / missed / false events, detection
delay (median, max), isolated-link accuracy (eq. 58) and whether contacts at rest and forces
orthogonal to the contact velocity were detected (the energy observer's blind spots, eq. 30).

Contact classes come from the ground truth kinematics: the velocity of the contact point
V_c = J_c(q) dq (eq. 3) of the motion the robot was commanded (q_d, dq_d when the log has them,
otherwise the measured q, dq) over the contact interval. At rest: max |V_c| < REST_SPEED_M_S.
Orthogonal: moving, and |F . V_c| <= ORTHOGONAL_COS |F| |V_c| at every sample where it moves.
Labelled contacts without a link or force (e.g. a tactile glove) are at rest when every
commanded joint speed is below REST_JOINT_SPEED_RAD_S, and never classed orthogonal.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from collide.analysis import Analysis, EventReport, MonitorReport, run_monitors
from collide.detect import Event, Thresholds, detect_events, score_events
from collide.errors import ConfigError, MonitorError
from collide.monitors import MonitorResult, MonitorSettings, get_monitor
from collide.phases import IntArray, motion_phases
from collide.robot import RobotModel
from collide.scoring import Score
from collide.signals import Contact, Recording
from collide.thresholds_file import ThresholdsFile, load_thresholds_file, thresholds_for

REST_SPEED_M_S = 0.01
REST_JOINT_SPEED_RAD_S = 1e-3  # labels without a link: at rest if every commanded joint is slower
ORTHOGONAL_COS = 0.1  # |cos(F, V_c)| at most this (angle >= 84 deg) wherever the point moves
REFERENCE_ROW = "tau_ext_ref"


@dataclass(frozen=True)
class Rated:
    """The survey's rated columns for one method (Table I; Table II lists measurements only).

    Ratings from * (very low) to ***** (very high), as printed in the survey's Table I.
    """

    method: str
    complexity: str | None
    memory: str | None
    dual_use: str | None
    overall: str | None
    measurements_rigid: str | None  # Table I
    measurements_flexible: str | None  # Table II

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


_QH = "q or q_hat = theta - K_J^-1 tau_J"
_DQH = "dq or dq_hat = dtheta - K_J^-1 dtau_J"
_TJ = "tau_J or K_J (theta - q)"

# Table I (rigid: complexity, memory, dual use, overall, measurements) and Table II (flexible:
# measurements), as printed in the survey (the ratings are the survey's, not collide's).
PAPER_TABLE: dict[str, Rated] = {
    "abs-torque": Rated("absolute motor/joint torque", "*", "*", "no", "*", "tau_m = K_i i_m", _TJ),
    "torque-change": Rated(
        "motor/joint torque change", "*", "*", "no", "*", "tau_m, dtau_m = K_i di_m", f"{_TJ}, dtau_J"
    ),
    "torque-tube": Rated("motor/joint torque tube", "*", "****", "no", "*", "tau_m = K_i i_m", _TJ),
    "energy": Rated("energy observer", "**", "**", "partly", "**", "tau_m, q, dq", f"{_QH}, {_TJ}, {_DQH}"),
    "direct": Rated("direct estimation", "*****", "*", "yes", "***", "tau_m, q, dq, ddq", f"{_QH}, {_DQH}, ddq, {_TJ}"),
    "inverse-dynamics": Rated("inverse dynamics", "*****", "**", "no", "*****", "tau_m", _TJ),
    "velocity": Rated("velocity observer", "*****", "*", "partly", "*", "tau_m, q, dq", f"{_QH}, {_TJ}, {_DQH}"),
    "momentum": Rated("momentum observer", "*****", "*", "partly", "****", "tau_m, q, dq", None),
    "link-momentum": Rated("link momentum observer", None, None, None, None, None, f"{_QH}, {_TJ}, {_DQH}"),
    "total-momentum": Rated("total momentum observer", None, None, None, None, None, f"theta, dtheta, {_QH}, {_DQH}"),
    "motor-friction": Rated(
        "motor-side residual (Section VI, not in the tables)",
        None,
        None,
        None,
        None,
        None,
        "tau_m, tau_J, theta, dtheta",
    ),
}


@dataclass(frozen=True)
class ContactClass:
    """How one ground-truth contact relates to the motion: at rest, orthogonal, or neither."""

    at_rest: bool
    orthogonal: bool
    max_speed_m_s: float
    max_abs_cos: float | None


@dataclass(frozen=True)
class CompareRow:
    """One monitor (or the robot's own estimate) over every log compared.

    us_per_sample: wall-clock cost of the monitor's run over all samples of all logs it ran on.
    events: how many events the thresholds gave, over all logs (with or without ground truth).
    score: the pooled Score of the logs with ground truth (None without any); link_accuracy is
    None for monitors that do not isolate. at_rest / orthogonal: (detected, total) over contacts
    of that class.
    """

    name: str
    needs: tuple[str, ...]
    summary: str
    skipped: str | None = None
    reference: bool = False
    logs_run: int = 0
    samples: int = 0
    us_per_sample: float | None = None
    unit: str = ""
    isolates: bool = False
    thresholds: str = ""
    score: Score | None = None
    events: int | None = None
    at_rest: tuple[int, int] | None = None
    orthogonal: tuple[int, int] | None = None
    notes: tuple[str, ...] = ()
    rated: Rated | None = None

    @property
    def link_accuracy(self) -> float | None:
        """The score's link accuracy, for a monitor that isolates (eq. 58)."""
        return self.score.link_accuracy if (self.isolates and self.score is not None) else None

    def as_dict(self) -> dict[str, Any]:
        """The row in the compare --json layout."""
        s = self.score
        return {
            "name": self.name,
            "needs": list(self.needs),
            "summary": self.summary,
            "skipped": self.skipped,
            "reference": self.reference,
            "logs_run": self.logs_run,
            "samples": self.samples,
            "us_per_sample": self.us_per_sample,
            "unit": self.unit,
            "isolates": self.isolates,
            "thresholds": self.thresholds,
            "detected": s.detected if s else None,
            "missed": s.missed if s else None,
            "false": s.false if s else None,
            "events": self.events,
            "delay_ms_median": s.delay_ms_median if s else None,
            "delay_ms_max": s.delay_ms_max if s else None,
            "lag_ms_median": s.lag_ms_median if s else None,
            "link_correct": (s.link_correct if s else 0) if self.isolates else None,
            "link_total": (s.link_total if s else 0) if self.isolates else None,
            "link_accuracy": self.link_accuracy,
            "at_rest_detected": self.at_rest[0] if self.at_rest else None,
            "at_rest_total": self.at_rest[1] if self.at_rest else None,
            "orthogonal_detected": self.orthogonal[0] if self.orthogonal else None,
            "orthogonal_total": self.orthogonal[1] if self.orthogonal else None,
            "notes": list(self.notes),
            "paper": self.rated.as_dict() if self.rated else None,
        }


@dataclass(frozen=True)
class Comparison:
    """Rows of every monitor compared on the same logs."""

    logs: tuple[str, ...]
    robot: str
    rows: tuple[CompareRow, ...]
    ground_truth: bool
    contact_classes: str
    notes: tuple[str, ...] = field(default=())
    # per log, every monitor's residual, thresholds, events and score (compare_monitors(keep_analyses=True),
    # for plots); events carry the isolated link but no contact estimate. Not in as_dict.
    analyses: tuple[Analysis, ...] = field(default=(), repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The compare --json document: {"logs", "robot", ..., "monitors": [row, ...]}."""
        return {
            "logs": list(self.logs),
            "robot": self.robot,
            "ground_truth": self.ground_truth,
            "contact_classes": self.contact_classes,
            "notes": list(self.notes),
            "monitors": [r.as_dict() for r in self.rows],
        }


# ---- contact classes ----


def _point_velocity(
    robot: RobotModel, frame: int, point_local: np.ndarray, q: np.ndarray, dq: np.ndarray
) -> np.ndarray:
    """World velocity of a point fixed in a frame, for each sample: (K, 3)."""
    model, data = robot.model, robot.data
    out = np.empty((q.shape[0], 3))
    for k in range(q.shape[0]):
        pin.forwardKinematics(model, data, q[k], dq[k])
        pin.updateFramePlacements(model, data)
        v = pin.getFrameVelocity(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = data.oMf[frame].rotation @ point_local
        out[k] = v.linear + np.cross(v.angular, r)
    return out


def classify_contact(robot: RobotModel, rec: Recording, contact: Contact) -> ContactClass:
    """At rest / orthogonal for one contact, from the commanded (or measured) motion."""
    t = rec.t_s
    idx = np.flatnonzero((t >= contact.t_start_s) & (t <= contact.t_end_s))
    if idx.size == 0:
        return ContactClass(False, False, 0.0, None)
    idx = idx[:: max(1, idx.size // 200)]  # <= ~200 samples per contact: enough for a class
    if rec.has("q_d", "dq_d"):
        q, dq = rec["q_d"][idx], rec["dq_d"][idx]
    elif rec.has("q", "dq"):
        q, dq = rec["q"][idx], rec["dq"][idx]
    else:
        return ContactClass(False, False, 0.0, None)
    if contact.link and robot.model.existFrame(contact.link):
        frame = int(robot.model.getFrameId(contact.link))
    elif 1 <= contact.link_index <= robot.n:
        frame = robot.link_frame_id(contact.link_index)
    else:
        # a label without a link (e.g. a tactile glove): only "the whole arm is at rest" is known
        joint_speed = float(np.abs(dq).max())
        return ContactClass(joint_speed < REST_JOINT_SPEED_RAD_S, False, 0.0, None)
    v = _point_velocity(robot, frame, np.asarray(contact.point_link_m, dtype=np.float64), q, dq)
    speed = np.linalg.norm(v, axis=1)
    vmax = float(speed.max())
    if vmax < REST_SPEED_M_S:
        return ContactClass(True, False, vmax, None)
    f = np.asarray(contact.force_world_n, dtype=np.float64)
    fn = float(np.linalg.norm(f))
    moving = speed >= REST_SPEED_M_S
    if fn == 0.0:
        return ContactClass(False, False, vmax, None)
    cos = np.abs(v[moving] @ f) / (speed[moving] * fn)
    max_cos = float(cos.max())
    return ContactClass(False, max_cos <= ORTHOGONAL_COS, vmax, max_cos)


# ---- running ----


@dataclass
class _Acc:
    """Accumulates one monitor's results over logs."""

    seconds: float = 0.0
    samples: int = 0
    logs: int = 0
    unit: str = ""
    isolates: bool = False
    thresholds: set[str] = field(default_factory=set)
    events: int = 0
    scores: list[Score] = field(default_factory=list)
    at_rest: list[int] = field(default_factory=lambda: [0, 0])
    orthogonal: list[int] = field(default_factory=lambda: [0, 0])
    skipped: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def add_result(self, rec: Recording, result: MonitorResult, thr: Thresholds, classes: Sequence[ContactClass],
                   k_o: float = 50.0, phases: IntArray | None = None) -> tuple[list[Event], Score | None]:  # fmt: skip
        """Count one log's run: its samples, thresholds, events, and their score against ground truth.

        phases: the log's motion phases (phases.motion_phases, classified once per log).
        Returns the events and the score (None without ground truth)."""
        self.logs += 1
        self.samples += rec.n_samples
        self.unit = result.unit
        self.isolates = result.isolates and result.per_joint
        self.notes.extend(result.notes)
        self.thresholds.add(thr.source)
        events = detect_events(rec.t_s, result.residual, thr, isolates=self.isolates, k_o=k_o, phases=phases)
        self.events += len(events)
        score = None
        if rec.ground_truth is not None:
            score = score_events(events, rec.ground_truth, t_s=rec.t_s, thresholds=thr)
            self.add_score(score, classes)
        return events, score

    def add_score(self, score: Score, classes: Sequence[ContactClass]) -> None:
        self.scores.append(score)
        for cs, cls in zip(score.contacts, classes):
            if cls.at_rest:
                self.at_rest[0] += int(cs.detected)
                self.at_rest[1] += 1
            if cls.orthogonal:
                self.orthogonal[0] += int(cs.detected)
                self.orthogonal[1] += 1


def _row(name: str, needs: tuple[str, ...], summary: str, acc: _Acc, ground_truth: bool,
         reference: bool = False) -> CompareRow:  # fmt: skip
    rated = PAPER_TABLE.get(name)
    if acc.logs == 0:
        return CompareRow(name, needs, summary, skipped="; ".join(dict.fromkeys(acc.skipped)) or "not run",
                          reference=reference, rated=rated)  # fmt: skip
    notes = list(dict.fromkeys(acc.notes))
    if acc.skipped:
        notes.append("skipped on some logs: " + "; ".join(dict.fromkeys(acc.skipped)))
    scored = bool(acc.scores)
    return CompareRow(
        name=name,
        needs=needs,
        summary=summary,
        reference=reference,
        logs_run=acc.logs,
        samples=acc.samples,
        us_per_sample=(acc.seconds / acc.samples * 1e6) if (acc.samples and not reference) else None,
        unit=acc.unit,
        isolates=acc.isolates,
        thresholds="; ".join(sorted(acc.thresholds)),
        score=Score.pooled(acc.scores) if scored else None,
        events=acc.events,
        at_rest=(acc.at_rest[0], acc.at_rest[1]) if (scored and acc.at_rest[1]) else None,
        orthogonal=(acc.orthogonal[0], acc.orthogonal[1]) if (scored and acc.orthogonal[1]) else None,
        notes=tuple(notes),
        rated=rated,
    )


def _check_settings(settings: MonitorSettings) -> None:
    """Reject an unknown beta method or variant up front (a typo, not a reason to skip)."""
    from collide.monitors.common import VARIANTS
    from collide.monitors.momentum import BETA_METHODS

    if settings.beta_method not in BETA_METHODS:
        raise ConfigError(f"--beta-method '{settings.beta_method}' unknown (known: {', '.join(BETA_METHODS)})")
    if settings.variant not in VARIANTS:
        raise ConfigError(f"--variant '{settings.variant}' unknown (known: {', '.join(VARIANTS)})")


def _warm_up(recordings: Sequence[Recording], robot: RobotModel, monitors: Sequence[Any],
             settings: MonitorSettings) -> None:  # fmt: skip
    """Run each monitor once on a short slice, so first-call costs (Pinocchio's thread pools,
    lazy imports, caches) are not charged to whichever monitor happens to run first."""
    if not recordings or recordings[0].n_samples < 4:
        return
    rec = recordings[0]
    k = min(rec.n_samples, 64)
    head = replace(rec, t_ns=rec.t_ns[:k], signals={n: v[:k] for n, v in rec.signals.items()}, ground_truth=None)
    for monitor in monitors:
        if monitor.missing(head, settings) is None:
            with contextlib.suppress(MonitorError):  # reported by the real run
                monitor.run(head, robot, settings)


def compare_monitors(
    recordings: Sequence[Recording],
    robot: RobotModel,
    names: Sequence[str],
    settings: MonitorSettings,
    thresholds_file: str | Path | ThresholdsFile | None = None,
    keep_analyses: bool = False,
) -> Comparison:
    """Run each named monitor on every recording and build one comparison row per monitor.

    A monitor that cannot run on a log (its `missing()`) is skipped there with the reason; a
    row whose monitor ran on no log carries only the reason. The robot's own estimate
    tau_ext_ref becomes a reference row where a log has it. Thresholds come from
    thresholds_file for the monitors it lists, otherwise detect.auto_thresholds_for.
    keep_analyses: also keep each log's per-monitor results in Comparison.analyses (plots).

    Raises:
        MonitorError: an unknown monitor name.
        ConfigError: an unknown beta method or variant, or a malformed thresholds file.
    """
    _check_settings(settings)
    tfile = load_thresholds_file(thresholds_file)
    monitors = [get_monitor(n) for n in names]
    accs = {m.name: _Acc() for m in monitors}
    ref_acc = _Acc()
    ground_truth = any(r.ground_truth is not None for r in recordings)
    _warm_up(recordings, robot, monitors, settings)
    sources: set[str] = set()
    analyses: list[Analysis] = []
    gains = tfile.monitor_gains(names) if tfile is not None else None  # the file's K_O per monitor
    for rec in recordings:
        reports: list[MonitorReport] = []
        classes: list[ContactClass] = []
        if rec.ground_truth is not None:
            classes = [classify_contact(robot, rec, c) for c in rec.ground_truth.contacts]
            sources.add("q_d, dq_d" if rec.has("q_d", "dq_d") else "q, dq")
        phases = motion_phases(rec)  # once per log: every monitor's levels per motion phase
        for run in run_monitors(rec, robot, [m.name for m in monitors], settings, k_o_of=gains):
            acc = ref_acc if run.name == REFERENCE_ROW else accs[run.name]
            result = run.result
            if result is None:
                acc.skipped.append(run.skipped or "")
                reports.append(MonitorReport(run.name, None, None, (), None, 0.0, skipped=run.skipped))
                continue
            acc.seconds += run.seconds
            # the file's thresholds for the monitors it lists, else the automatic rule
            thr = thresholds_for(
                tfile, run.name, result.residual, result.unit, result.threshold_floor, robot.effort_limit,
                required=False, t_s=rec.t_s, k_o=run.k_o, gaps_s=rec.gap_spans_s, phases=phases,
            )  # fmt: skip
            events, score = acc.add_result(rec, result, thr, classes, run.k_o, phases)
            reports.append(replace(_report(run.name, result, thr, events, score, run.seconds, robot), k_o=run.k_o))
        if keep_analyses:
            analyses.append(Analysis(recording=rec, robot=robot.name, monitors=tuple(reports)))
    rows = [_row(m.name, tuple(m.needs), m.summary, accs[m.name], ground_truth) for m in monitors]
    if ref_acc.logs:
        rows.append(_row(REFERENCE_ROW, (REFERENCE_ROW,), "the robot's built-in tau_ext estimate",
                         ref_acc, ground_truth, reference=True))  # fmt: skip
    how = (
        f"from ground truth: contact-point velocity J_c(q) dq of the commanded motion "
        f"({', '.join(sorted(sources))}); at rest if max |V_c| < {REST_SPEED_M_S} m/s, orthogonal if "
        f"|cos(F, V_c)| <= {ORTHOGONAL_COS} while moving (eq. 30); labels without a link: at rest "
        f"if every joint speed < {REST_JOINT_SPEED_RAD_S} rad/s"
        if sources
        else "no ground truth"
    )
    scenarios = sorted({str(r.meta["scenario"]) for r in recordings if r.meta.get("scenario")})
    notes = (f"scenarios: {', '.join(scenarios)}",) if scenarios else ()
    return Comparison(
        logs=tuple(r.path for r in recordings),
        robot=robot.name,
        rows=tuple(rows),
        ground_truth=ground_truth,
        contact_classes=how,
        notes=notes,
        analyses=tuple(analyses),
    )


def _report(name: str, result: MonitorResult, thr: Thresholds, events: Sequence[Event],
            score: Score | None, seconds: float, robot: RobotModel) -> MonitorReport:  # fmt: skip
    """One monitor's run on one log as analysis.MonitorReport (isolated link, no contact estimate)."""
    reports = tuple(EventReport(ev, robot.link_frames[ev.link_index - 1] if ev.link_index > 0 else "") for ev in events)
    return MonitorReport(name, result, thr, reports, score, seconds)


CSV_COLUMNS = (
    "name", "needs", "skipped", "reference", "us_per_sample", "events", "detected", "missed", "false",
    "delay_ms_median", "delay_ms_max", "link_accuracy", "at_rest_detected", "at_rest_total",
    "orthogonal_detected", "orthogonal_total", "isolates", "unit", "thresholds",
    "paper_complexity", "paper_memory", "paper_dual_use", "paper_overall",
    "paper_measurements_rigid", "paper_measurements_flexible",
)  # fmt: skip


def comparison_csv_rows(c: Comparison) -> list[list[str]]:
    """Rows of the compare --csv table (header first), strings, empty for missing values."""

    def s(x: Any) -> str:
        if x is None:
            return ""
        if isinstance(x, float):
            return f"{x:.6g}"
        if isinstance(x, (list, tuple)):
            return " ".join(map(str, x))
        return str(x)

    out = [list(CSV_COLUMNS)]
    for r in c.rows:
        d = r.as_dict()
        p = d["paper"] or {}
        d.update({f"paper_{k}": v for k, v in p.items()})
        out.append([s(d.get(col)) for col in CSV_COLUMNS])
    return out


__all__ = [
    "PAPER_TABLE",
    "CompareRow",
    "Comparison",
    "ContactClass",
    "Rated",
    "classify_contact",
    "compare_monitors",
    "comparison_csv_rows",
]
