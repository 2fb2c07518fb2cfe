"""Reports of an Analysis: the JSON contract, CSV rows, and atomic file writes (its tables are
collide.cli.render's)."""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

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
        "level": ev.level,
        "phase": ev.phase or None,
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
                "collision_thresholds": _vec(m.thresholds.levels(None)[2]) if m.thresholds else None,
                "k_o": m.k_o,
                "compute_s": m.seconds,
                "events": [event_dict(e) for e in m.events],
                "score": score_dict(m),
            }
            for m in a.monitors
        ],
    }


_INDENT = "  "


def _float(x: float) -> str:
    if x != x:
        return "NaN"
    if x in (float("inf"), float("-inf")):
        return "Infinity" if x > 0 else "-Infinity"
    return float.__repr__(x)


def _string(text: str) -> str:
    out: str = json.encoder.encode_basestring_ascii(text)
    return out


def _key(k: object) -> str:
    if isinstance(k, str):
        return _string(k)
    if isinstance(k, bool) or k is None:
        return json.dumps(k).join('""')
    if isinstance(k, float):
        return _float(k).join('""')
    if isinstance(k, int):
        return int.__repr__(k).join('""')
    raise TypeError(f"keys must be str, int, float, bool or None, not {type(k).__name__}")


def _scalar(o: object) -> str | None:
    """The JSON text of a str, None, bool, int or float (as json writes it), else None."""
    if isinstance(o, float):
        return float.__repr__(o) if o == o and o not in _INFINITIES else _float(o)
    if isinstance(o, str):
        return _string(o)
    if o is None:
        return "null"
    if isinstance(o, bool):
        return "true" if o else "false"
    if isinstance(o, int):
        return int.__repr__(o)
    return None


_INFINITIES = (float("inf"), float("-inf"))


class _Pieces(Protocol):
    def append(self, text: str, /) -> None: ...


class _Sink:
    """Pieces of text written to a binary stream every PIECES pieces (UTF-8), not kept."""

    PIECES = 1 << 14

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.pieces: list[str] = []

    def append(self, text: str, /) -> None:
        self.pieces.append(text)
        if len(self.pieces) >= self.PIECES:
            self.flush()

    def flush(self) -> None:
        self.stream.write("".join(self.pieces).encode())
        self.pieces.clear()


def _encode(o: object, depth: int, out: _Pieces) -> None:
    """Append o's JSON text as json.dumps(o, indent=2) writes it (its C encoder does not indent)."""
    text = _scalar(o)
    if text is not None:
        out.append(text)
        return
    if isinstance(o, dict):
        if not o:
            out.append("{}")
            return
        inner = "\n" + _INDENT * (depth + 1)
        sep = "," + inner
        out.append("{" + inner)
        first = True
        for k, v in o.items():
            if not first:
                out.append(sep)
            first = False
            text = _scalar(v)
            if text is not None:
                out.append(_key(k) + ": " + text)
            else:
                out.append(_key(k) + ": ")
                _encode(v, depth + 1, out)
        out.append("\n" + _INDENT * depth + "}")
    elif isinstance(o, (list, tuple)):
        if not o:
            out.append("[]")
            return
        inner = "\n" + _INDENT * (depth + 1)
        sep = "," + inner
        out.append("[" + inner)
        first = True
        for v in o:
            if not first:
                out.append(sep)
            first = False
            text = _scalar(v)
            if text is not None:
                out.append(text)
            else:
                _encode(v, depth + 1, out)
        out.append("\n" + _INDENT * depth + "]")
    else:
        out.append(json.dumps(o))  # raises TypeError for what JSON cannot hold, as json.dumps would


def dumps_indented(obj: object) -> str:
    """json.dumps(obj, indent=2), byte for byte, ~3x faster (json's indented encoder is pure Python)."""
    out: list[str] = []
    _encode(obj, 0, out)
    return "".join(out)


def analyses_json(
    analyses: Iterable[Analysis], failed: Sequence[tuple[str, str]] = (), several: bool | None = None
) -> str:
    """JSON text: the analysis_dict of one log, or {"logs": [analysis_dict, ...]} for several.

    failed: (log, error) of the logs of a batch that could not be analysed; the several-log
    layout lists them as "failed": [{"log", "error"}]. several: force the layout (default: more
    than one log, failed ones included, so a batch keeps its layout when all but one fail).
    """
    return dumps_indented(_analyses_doc(analyses, failed, several)) + "\n"


def write_analyses_json(
    path: str | Path, analyses: Iterable[Analysis], failed: Sequence[tuple[str, str]] = (), several: bool | None = None
) -> None:
    """analyses_json's text written to path (atomically) as it is encoded, the same bytes: a long
    log's JSON (~70 kB per event with isolation, 260 MB for 3600 events) is not also held as text."""
    doc = _analyses_doc(analyses, failed, several)
    with atomic_output(path) as stream:
        sink = _Sink(stream)
        _encode(doc, 0, sink)
        sink.append("\n")
        sink.flush()


def _analyses_doc(analyses: Iterable[Analysis], failed: Sequence[tuple[str, str]], several: bool | None) -> object:
    docs = [analysis_dict(a) for a in analyses]
    if several is None:
        several = len(docs) + len(failed) != 1
    if not several:
        return docs[0]
    return {"logs": docs, "failed": [{"log": log, "error": error} for log, error in failed]}


CSV_COLUMNS = (
    "log", "monitor", "event", "t_detect_s", "t_end_s", "joints", "link", "link_index",
    "peak_residual_max_nm", "peak_residual_nm", "force_world_n", "force_norm_n",
    "contact_point_world_m", "confidence",
)  # fmt: skip


def each_event(analyses: Iterable[Analysis]) -> Iterator[tuple[Analysis, MonitorReport, int, EventReport]]:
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
    for a, m, k, e in each_event(analyses):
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


TRACK_COLUMNS = ("log", "monitor", "event", "t_s", "fx_n", "fy_n", "fz_n", "x_m", "y_m", "z_m",
                 "confidence", "mu_norm_nm")  # fmt: skip


def tracks_csv(analyses: Iterable[Analysis]) -> str:
    """CSV of the contact estimate over each event, one row per sample (empty cells: unknown)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(TRACK_COLUMNS)
    for a, m, k, e in each_event(analyses):
        if e.contact is None:
            continue
        for row in e.contact.rows():
            w.writerow([a.recording.path, m.name, k] + [
                "" if row[c] is None else f"{row[c]:.6g}" for c in TRACK_COLUMNS[3:]
            ])  # fmt: skip
    return buf.getvalue()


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
