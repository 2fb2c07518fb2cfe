"""Reports of an Analysis: the JSON contract, CSV rows, rich tables, and atomic file writes."""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich import box
from rich.table import Table

from collide.analysis import Analysis, EventReport, MonitorReport
from collide.outfile import atomic_output

if TYPE_CHECKING:
    from collide.isolate import EventEstimate


def write_atomic(path: str | Path, text: str) -> None:
    """Write text (UTF-8) to path through a temporary file in the same folder and a rename.

    Raises:
        ConfigError: the folder does not exist or is not writable, or path is a folder.
    """
    with atomic_output(path) as stream:
        stream.write(text.encode())


def _vec(x: Any) -> list[float] | None:
    if x is None:
        return None
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def contact_fields(est: EventEstimate | None) -> tuple[list[float] | None, list[float] | None, float | None]:
    """(force_world_n, contact_point_world_m, confidence) of an event's settled estimate, or Nones."""
    if est is None:
        return None, None, None
    s = est.settled
    return _vec(s.force_world_n), _vec(s.contact_point_world_m), float(s.confidence)


def event_dict(report: EventReport) -> dict[str, Any]:
    """One event in the analyze --json layout (times in s from the first sample, 1-based indices)."""
    ev = report.event
    force, point, confidence = contact_fields(report.contact)
    return {
        "t_detect_s": ev.t_detect_s,
        "t_end_s": ev.t_end_s,
        "joints": list(ev.joints),
        "link": report.link,
        "link_index": ev.link_index,
        "peak_residual_nm": list(ev.peak_residual),
        "joints_changed": list(ev.joints_changed),
        "isolation_rule": ev.isolation,
        "force_world_n": force,
        "contact_point_world_m": point,
        "confidence": confidence,
        "isolation": report.contact.as_dict() if report.contact is not None else None,
    }


def score_dict(m: MonitorReport) -> dict[str, Any] | None:
    s = m.score
    if s is None:
        return None
    return {
        "detected": s.detected,
        "missed": s.missed,
        "false": s.false,
        "delay_ms_median": s.delay_ms_median,
        "delay_ms_max": s.delay_ms_max,
        "delay_ms_p90": s.delay_ms_p90,
        "detection_rate": s.detection_rate,
        "false_per_min": s.false_per_min,
        "lag_ms_median": s.lag_ms_median,
        "lag_ms_max": s.lag_ms_max,
        "link_correct": s.link_correct,
        "link_total": s.link_total,
        "link_accuracy": s.link_accuracy,
        "contacts": [
            {
                "t_start_s": c.contact.t_start_s,
                "link_index": c.contact.link_index,
                "detected": c.detected,
                "delay_ms": c.delay_s * 1e3 if c.delay_s is not None else None,
                "lag_ms": c.lag_s * 1e3 if c.lag_s is not None else None,
                "above_threshold": c.visible,
                "link_index_found": c.link_index,
                "link_correct": c.link_correct,
            }
            for c in s.contacts
        ],
    }


def analysis_dict(a: Analysis) -> dict[str, Any]:
    """The analyze --json document (a contract: keys keep their meaning; extra keys may be added)."""
    rec = a.recording
    return {
        "log": rec.path,
        "robot": a.robot,
        "n_samples": rec.n_samples,
        "rate_hz": rec.rate_hz,
        "duration_s": rec.duration_s,
        "time_source": rec.time_source,
        "signals": dict(rec.sources),
        "warnings": list(rec.warnings),
        "monitors": [
            {
                "name": m.name,
                "skipped": m.skipped,
                "unit": m.result.unit if m.result else None,
                "thresholds": _vec(m.thresholds.values) if m.thresholds else None,
                "threshold_center": _vec(m.thresholds.center) if m.thresholds else None,
                "threshold_source": m.thresholds.source if m.thresholds else None,
                "compute_s": m.seconds,
                "events": [event_dict(e) for e in m.events],
                "score": score_dict(m),
            }
            for m in a.monitors
        ],
    }


def analyses_json(
    analyses: Iterable[Analysis], failed: Sequence[tuple[str, str]] = (), several: bool | None = None
) -> str:
    """JSON text: the analysis_dict of one log, or {"logs": [analysis_dict, ...]} for several.

    failed: (log, error) of the logs of a batch that could not be analysed; the several-log
    layout lists them as "failed": [{"log", "error"}]. several: force the layout (default: more
    than one log, failed ones included, so a batch keeps its layout when all but one fail).
    """
    docs = [analysis_dict(a) for a in analyses]
    if several is None:
        several = len(docs) + len(failed) != 1
    if not several:
        return json.dumps(docs[0], indent=2) + "\n"
    doc = {"logs": docs, "failed": [{"log": log, "error": error} for log, error in failed]}
    return json.dumps(doc, indent=2) + "\n"


CSV_COLUMNS = (
    "log", "monitor", "event", "t_detect_s", "t_end_s", "joints", "link", "link_index",
    "peak_residual_max_nm", "peak_residual_nm", "force_world_n", "force_norm_n",
    "contact_point_world_m", "confidence",
)  # fmt: skip


def _events(analyses: Iterable[Analysis]) -> Iterator[tuple[Analysis, MonitorReport, int, EventReport]]:
    """Every event of every monitor, numbered from 1 per monitor as in the tables."""
    for a in analyses:
        for m in a.monitors:
            for k, e in enumerate(m.events, start=1):
                yield a, m, k, e


def analyses_csv(analyses: Iterable[Analysis]) -> str:
    """CSV text, one row per event (vectors as space-separated numbers)."""

    def join(x: Iterable[float] | None) -> str:
        return "" if x is None else " ".join(f"{v:.6g}" for v in x)

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_COLUMNS)
    for a, m, k, e in _events(analyses):
        ev = e.event
        force, point, confidence = contact_fields(e.contact)
        w.writerow([
            a.recording.path, m.name, k, f"{ev.t_detect_s:.6f}",
            "" if ev.t_end_s is None else f"{ev.t_end_s:.6f}",
            " ".join(map(str, ev.joints)), e.link, ev.link_index,
            f"{max(ev.peak_residual):.6g}", join(ev.peak_residual), join(force),
            "" if force is None else f"{np.linalg.norm(force):.6g}",
            join(point), "" if confidence is None else f"{confidence:.3f}",
        ])  # fmt: skip
    return buf.getvalue()


def cell(x: float | None, spec: str = ".3f") -> str:
    """A table cell: x formatted, or '–' for an unknown value."""
    return "–" if x is None else format(x, spec)


def events_table(a: Analysis) -> Table:
    """Rich table of the detected events of every monitor on one log."""
    rec = a.recording
    table = Table(
        title=f"{Path(rec.path).name}: {rec.n_samples} samples, {rec.rate_hz:.0f} Hz, "
        f"{rec.duration_s:.2f} s ({rec.time_source} time), robot {a.robot}",
        title_justify="left",
    )
    for col in ("monitor", "#", r"detect \[s]", r"end \[s]", "joints", "link", "peak |μ|"):
        table.add_column(col, justify="left" if col in ("monitor", "joints") else "right", no_wrap=True)
    for m in a.monitors:
        if m.skipped:
            table.add_row(m.name, "", f"[dim]skipped: {m.skipped}[/]")
            continue
        unit = m.result.unit if m.result else ""
        if not m.events:
            table.add_row(m.name, "", "[dim]no event[/]")
        for k, e in enumerate(m.events, start=1):
            table.add_row(
                m.name, str(k), f"{e.event.t_detect_s:.3f}", cell(e.event.t_end_s),
                ",".join(map(str, e.event.joints)),
                f"{e.event.link_index} {e.link}" if e.event.link_index else "–",
                f"{max(e.event.peak_residual):.1f} {unit}",
            )  # fmt: skip
    return table


def _contact_note(est: EventEstimate) -> str:
    """A few words on why a contact estimate is partial (rank, ambiguity, miss), or ''."""
    note = _impact_note(est)
    partial = _partial_note(est)
    return "; ".join(n for n in (partial, note) if n)


def _impact_note(est: EventEstimate) -> str:
    """For a short impact the residual lags the force (eq. 48): give the lag-compensated peak."""
    peak = est.peak_force_lag_compensated_n
    if est.method != "peak" or not np.isfinite(peak):
        return ""
    return f"impact, peak ≈ {peak:.0f} N"


def _partial_note(est: EventEstimate) -> str:
    s = est.settled
    rank = s.jacobian_rank
    if s.contact_point_world_m is None:
        ambiguity, miss = s.ambiguity_m, s.miss_distance_m
        if ambiguity is not None and np.isfinite(ambiguity):
            return f"rank {rank}/6, points {ambiguity * 100:.0f} cm apart"
        if miss is not None and np.isfinite(miss) and miss > 0:
            return f"line misses the mesh by {miss * 100:.0f} cm"
        return f"J rank {rank}/6: wrench partly unobservable" if rank < 6 else ""
    return "" if rank >= 6 else f"J rank {rank}/6"


def _force_cell(est: EventEstimate) -> str:
    s = est.settled
    if s.force_world_n is not None:
        return f"{np.linalg.norm(s.force_world_n):.1f}"
    bounds = s.force_range_n
    if bounds is not None and np.isfinite(bounds[0]):
        return f"≥ {bounds[0]:.0f}"
    return "–"


def contacts_table(a: Analysis) -> Table | None:
    """Rich table of contact point and force per isolated event (Sections IV-B, IV-C), or None."""
    rows = []
    for _, m, k, e in _events([a]):
        if e.contact is None:
            continue
        force, point, confidence = contact_fields(e.contact)
        rows.append((
            f"{m.name} #{k}", f"{e.event.link_index}", _force_cell(e.contact),
            "–" if force is None else " ".join(f"{v:+.0f}" for v in force),
            "–" if point is None else " ".join(f"{v:+.3f}" for v in point),
            cell(confidence, ".2f"), _contact_note(e.contact),
        ))  # fmt: skip
    if not rows:
        return None
    table = Table(title="where and how hard (Sections IV-B, IV-C)", title_justify="left")
    for col in ("event", "link", r"|F| \[N]", r"F world \[N]", r"point world \[m]", "conf.", "note"):
        table.add_column(col, justify="left" if col in ("event", "note") else "right",
                         no_wrap=col != "note")  # fmt: skip
    for row in rows:
        table.add_row(*row)
    return table


TRACK_COLUMNS = ("log", "monitor", "event", "t_s", "fx_n", "fy_n", "fz_n", "x_m", "y_m", "z_m",
                 "confidence", "mu_norm_nm")  # fmt: skip


def tracks_csv(analyses: Iterable[Analysis]) -> str:
    """CSV of the contact estimate over each event, one row per sample (empty cells: unknown)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(TRACK_COLUMNS)
    for a, m, k, e in _events(analyses):
        if e.contact is None:
            continue
        for row in e.contact.rows():
            w.writerow([a.recording.path, m.name, k] + [
                "" if row[c] is None else f"{row[c]:.6g}" for c in TRACK_COLUMNS[3:]
            ])  # fmt: skip
    return buf.getvalue()


def score_table(a: Analysis) -> Table | None:
    """Rich table of detection quality against the log's ground truth, or None without it."""
    if a.recording.ground_truth is None:
        return None
    table = Table(title="against ground truth", title_justify="left")
    for col in ("monitor", "found", "false (/min)", r"delay med/p90/max \[ms]", r"lag \[ms]", "link ok"):
        table.add_column(col, justify="left" if col == "monitor" else "right", no_wrap=True)
    for m in a.monitors:
        s = m.score
        if s is None:
            continue
        table.add_row(
            m.name, f"{s.detected}/{len(s.contacts)}",
            f"{s.false} ({cell(s.false_per_min, '.1f')})",
            " / ".join(cell(d, ".1f") for d in (s.delay_ms_median, s.delay_ms_p90, s.delay_ms_max)),
            cell(s.lag_ms_median, ".1f"),
            f"{s.link_correct}/{s.link_total}" if s.link_total else "–",
        )  # fmt: skip
    return table


def short_names(paths: Sequence[str]) -> list[str]:
    """Log paths relative to the folder they share (their file names when they share one folder)."""
    if not paths:
        return []
    parents = [os.path.dirname(os.path.abspath(p)) for p in paths]
    try:
        root = os.path.commonpath(parents)
    except ValueError:  # different drives
        return list(paths)
    return [os.path.relpath(os.path.abspath(p), root) for p in paths]


def summary_table(analyses: Sequence[Analysis], failed: Sequence[tuple[str, str]] = ()) -> Table:
    """Rich table of a batch: one row per log and monitor (events, first detection, links, score).

    The detected / missed / false columns appear when some log carries ground truth; failed
    (log, error) pairs come last, one row each.
    """
    scored = any(a.recording.ground_truth is not None for a in analyses)
    names = short_names([a.recording.path for a in analyses] + [log for log, _ in failed])
    n_events = sum(len(m.events) for a in analyses for m in a.monitors)
    table = Table(
        title=f"{len(analyses) + len(failed)} logs: {n_events} events" + (f", {len(failed)} failed" if failed else ""),
        title_justify="left",
        caption="d/m/f: contacts detected / missed, false events" if scored else None,
        caption_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        collapse_padding=True,
        show_edge=False,
    )
    columns = ["log", r"dur \[s]", "monitor", "events", r"first \[s]", "links"]
    if scored:
        columns.append("d/m/f")
    for col in columns:
        table.add_column(col, justify="left" if col in ("log", "monitor", "links") else "right",
                         no_wrap=col != "log", overflow="fold")  # fmt: skip
    for a, name in zip(analyses, names):
        rec = a.recording
        for k, m in enumerate(a.monitors):
            head = [name if k == 0 else "", f"{rec.duration_s:.2f}" if k == 0 else ""]
            if m.skipped:
                table.add_row(*head, m.name, "[dim]skipped[/]")
                continue
            links = sorted({e.event.link_index for e in m.events if e.event.link_index > 0})
            row = [
                m.name, str(len(m.events)), cell(m.events[0].event.t_detect_s if m.events else None),
                ",".join(map(str, links)) or "–",
            ]  # fmt: skip
            if scored:
                s = m.score
                row.append("–" if s is None else f"{s.detected}/{s.missed}/{s.false}")
            table.add_row(*head, *row)
    for name in names[len(analyses) :]:
        table.add_row(name, "", "", "[red]failed[/]")
    return table
