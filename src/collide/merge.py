"""Merge analyze results (the --json files) across many logs into one table per monitor. No printing.

As evo_res does for trajectory results: each file holds what one `collide analyze --json` run
wrote (one log's object, a list of them, or the {"logs": [...]} layout of several logs); the
merge sums the counts over logs and pools the per-contact numbers, per monitor:

- events: detected events over every log (also without ground truth), and per log;
- detected / missed / false: summed over the logs with ground truth (None if none has any);
- delay / lag median and max: over the pooled per-contact delays (score.contacts[].delay_ms of
  every log), not a median of medians;
- link accuracy: summed link_correct / summed link_total (eq. 58 against the ground truth);
- compute: summed compute_s over summed samples (us per sample).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from collide.errors import ConfigError
from collide.infile import read_input_text
from collide.scoring import Score

RESULT_SUFFIX = ".json"
_HOW = "write one with: collide analyze LOG --json OUT.json"


@dataclass(frozen=True)
class LogResult:
    """One monitor on one log, as read from an analyze result.

    score: against the log's ground truth (None without it), its delays and lags one per
    detected contact (the result file's delay_ms / lag_ms, in seconds) and no free time.
    """

    source: str
    log: str
    robot: str
    monitor: str
    n_samples: int
    skipped: str | None = None
    events: int = 0
    compute_s: float = 0.0
    threshold_source: str | None = None
    score: Score | None = None
    isolates: bool = False  # an event named a link (i_c of eq. 58); False also with no event


@dataclass(frozen=True)
class MergedRow:
    """One monitor over every log merged; events_per_log follows MergedResults.logs (None: not run).

    score: the pooled Score of the logs with ground truth (None when none has any).
    """

    monitor: str
    logs_run: int
    logs_skipped: int
    logs_scored: int
    samples: int
    compute_s: float
    events: int
    events_per_log: tuple[int | None, ...]
    score: Score | None
    threshold_sources: tuple[str, ...] = ()
    isolates: bool = True

    @property
    def link_accuracy(self) -> float | None:
        """The score's link accuracy (summed link_correct / link_total); None for a monitor that names no link."""
        return self.score.link_accuracy if (self.isolates and self.score is not None) else None

    @property
    def us_per_sample(self) -> float | None:
        return self.compute_s / self.samples * 1e6 if self.samples else None

    def as_dict(self) -> dict[str, Any]:
        """The row in the merged --json layout."""
        s = self.score
        return {
            "monitor": self.monitor,
            "logs_run": self.logs_run,
            "logs_skipped": self.logs_skipped,
            "logs_scored": self.logs_scored,
            "samples": self.samples,
            "us_per_sample": self.us_per_sample,
            "events": self.events,
            "events_per_log": list(self.events_per_log),
            "detected": s.detected if s else None,
            "missed": s.missed if s else None,
            "false": s.false if s else None,
            "delay_ms_median": s.delay_ms_median if s else None,
            "delay_ms_max": s.delay_ms_max if s else None,
            "lag_ms_median": s.lag_ms_median if s else None,
            "lag_ms_max": s.lag_ms_max if s else None,
            "link_correct": s.link_correct if s else 0,
            "link_total": s.link_total if s else 0,
            "link_accuracy": self.link_accuracy,
            "isolates": self.isolates,
            "threshold_sources": list(self.threshold_sources),
        }


@dataclass(frozen=True)
class MergedResults:
    """Every monitor merged over the logs of the result files (in order of first appearance)."""

    sources: tuple[str, ...]
    logs: tuple[str, ...]
    robots: tuple[str, ...]
    rows: tuple[MergedRow, ...]
    per_log: tuple[LogResult, ...]
    notes: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict[str, Any]:
        """The merged --json document."""
        return {
            "kind": "merged-results",
            "sources": list(self.sources),
            "logs": list(self.logs),
            "robots": list(self.robots),
            "notes": list(self.notes),
            "monitors": [r.as_dict() for r in self.rows],
            "per_log": [
                {
                    "log": p.log,
                    "source": p.source,
                    "monitor": p.monitor,
                    "skipped": p.skipped,
                    "events": p.events,
                    "detected": p.score.detected if p.score else None,
                    "missed": p.score.missed if p.score else None,
                    "false": p.score.false if p.score else None,
                    "delays_ms": [d * 1e3 for d in p.score.delays_s] if p.score else [],
                    "link_correct": p.score.link_correct if p.score else 0,
                    "link_total": p.score.link_total if p.score else 0,
                }
                for p in self.per_log
            ],
        }


# ---- reading ----


def _fail(path: str, what: str) -> ConfigError:
    return ConfigError(f"'{path}' is not an analyze result ({what}); {_HOW}")


def _log_docs(doc: Any, path: str) -> tuple[list[Mapping[str, Any]], list[str]]:
    """The per-log objects of one result document (an object, a list, or {"logs": [...],
    "failed": [...]}) and the logs that failed in that analyze run."""
    failed: list[str] = []
    if isinstance(doc, Mapping) and "logs" in doc and "monitors" not in doc:
        raw_failed = doc.get("failed") or []
        if not isinstance(raw_failed, list):
            raise _fail(path, '"failed" is not a list')
        failed = [str(f.get("log")) if isinstance(f, Mapping) else str(f) for f in raw_failed]
        doc = doc["logs"]
        if not isinstance(doc, list):
            raise _fail(path, '"logs" is not a list')
        if not doc and failed:
            return [], failed
    items = doc if isinstance(doc, list) else [doc]
    if not items:
        raise _fail(path, "no log in it")
    for i, item in enumerate(items):
        where = f"log {i + 1}" if isinstance(doc, list) else "top level"
        if not isinstance(item, Mapping):
            raise _fail(path, f"{where} is a {type(item).__name__}, expected an object")
        if not isinstance(item.get("log"), str) or not isinstance(item.get("monitors"), list):
            raise _fail(path, f'{where} lacks "log" or a "monitors" list')
    return items, failed


MAX_COUNT = 2**53  # a count above this (samples, events) is not one: sums and ratios lose it


def _num(x: Any, path: str, key: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or (isinstance(x, int) and abs(x) > MAX_COUNT):
        raise _fail(path, f'"{key}" is {_short(x)}, expected a number')
    return float(x)


def _count(x: Any, path: str, key: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= MAX_COUNT:
        raise _fail(path, f'"{key}" is {_short(x)}, expected a count')
    return x


def _short(x: Any) -> str:
    text = repr(x) if not isinstance(x, int) or abs(x) < 10**30 else f"an integer of {len(str(abs(x)))} digits"
    return text if len(text) <= 60 else text[:57] + "..."


def _monitor_result(source: str, log: Mapping[str, Any], m: Any) -> LogResult:
    if not isinstance(m, Mapping) or not isinstance(m.get("name"), str):
        raise _fail(source, f"a monitor of {log['log']} has no name")
    name = m["name"]
    events = m.get("events") or []
    if not isinstance(events, list):
        raise _fail(source, f'"events" of {name} is not a list')
    base = LogResult(
        source=source,
        log=str(log["log"]),
        robot=str(log.get("robot", "")),
        monitor=name,
        n_samples=_count(log.get("n_samples", 0), source, "n_samples"),
        skipped=m.get("skipped") if isinstance(m.get("skipped"), str) else None,
        events=len(events),
        compute_s=_num(m.get("compute_s", 0.0) or 0.0, source, "compute_s"),
        threshold_source=m.get("threshold_source") if isinstance(m.get("threshold_source"), str) else None,
        isolates=any(
            isinstance(e, Mapping) and _count(e.get("link_index") or 0, source, "link_index") > 0 for e in events
        ),
    )
    score = m.get("score")
    if score is None:
        return base
    if not isinstance(score, Mapping):
        raise _fail(source, f'"score" of {name} is not an object')
    contacts = score.get("contacts") or []
    if not isinstance(contacts, list) or not all(isinstance(c, Mapping) for c in contacts):
        raise _fail(source, f'"score.contacts" of {name} is not a list of objects')

    def seconds(key: str) -> tuple[float, ...]:
        """Per detected contact, the result file's key in ms, in seconds (ms / 1e3: x / 1e3 * 1e3 == x)."""
        return tuple(_num(c[key], source, key) / 1e3 for c in contacts if c.get("detected") and c.get(key) is not None)

    return replace(
        base,
        score=Score(
            detected=_count(score.get("detected"), source, "detected"),
            missed=_count(score.get("missed"), source, "missed"),
            false=_count(score.get("false"), source, "false"),
            delays_s=seconds("delay_ms"),
            link_correct=_count(score.get("link_correct") or 0, source, "link_correct"),
            link_total=_count(score.get("link_total") or 0, source, "link_total"),
            lags_s=seconds("lag_ms"),
        ),
    )


def read_results(path: str | Path) -> list[LogResult]:
    """Every (log, monitor) of one analyze result file (the logs that failed in analyze are left out).

    Raises:
        ConfigError: the file is missing, not JSON, or not in an analyze --json layout.
    """
    return read_result_doc(_load(path), str(path))[0]


def _load(path: str | Path) -> Any:
    """The parsed JSON of a result file.

    Raises:
        ConfigError: missing, unreadable or not JSON.
    """
    source = str(path)
    text = read_input_text(path, "result file")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"'{source}' is not JSON ({err.msg}, line {err.lineno}); {_HOW}") from None
    except RecursionError:
        raise ConfigError(f"'{source}' is nested too deeply to be an analyze result; {_HOW}") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise ConfigError(f"'{source}' holds a number out of range ({err}); {_HOW}") from None
    return doc


def read_result_doc(doc: Any, source: str) -> tuple[list[LogResult], list[str]]:
    """Every (log, monitor) of one parsed result document, and the logs that failed in it.

    Raises:
        ConfigError: doc is not in an analyze --json layout.
    """
    logs, failed = _log_docs(doc, source)
    return [_monitor_result(source, log, m) for log in logs for m in log["monitors"]], failed


def is_result_file(path: str | Path) -> bool:
    """True for a path that names an analyze result (a .json file); logs are never .json."""
    return Path(path).suffix.lower() == RESULT_SUFFIX


# ---- merging ----


def merge(
    results: Iterable[LogResult], monitors: Sequence[str] | None = None, failed: Sequence[str] = ()
) -> MergedResults:
    """Merge per-log results into one row per monitor (module docstring); monitors filters them.

    failed: logs the result files list as failed in analyze (named in the notes, not merged).
    """
    items = [r for r in results if monitors is None or r.monitor in monitors]
    sources = tuple(dict.fromkeys(r.source for r in items))
    logs = tuple(dict.fromkeys(r.log for r in items))
    robots = tuple(dict.fromkeys(r.robot for r in items if r.robot))
    notes = []
    if len(robots) > 1:
        notes.append(f"results of several robot models merged: {', '.join(robots)}")
    seen: dict[tuple[str, str], int] = {}
    for r in items:
        seen[(r.log, r.monitor)] = seen.get((r.log, r.monitor), 0) + 1
    twice = sorted({log for (log, _), k in seen.items() if k > 1})
    if twice:
        notes.append(
            f"logs given more than once (in one or several result files), counted each time: {', '.join(twice)}"
        )
    if failed:
        notes.append(f"failed in analyze, not merged: {', '.join(failed)}")
    rows = []
    for name in dict.fromkeys(r.monitor for r in items):
        mine = [r for r in items if r.monitor == name]
        ran = [r for r in mine if r.skipped is None]
        scored = [r.score for r in ran if r.score is not None]
        counts: dict[str, int] = {}  # events per log that ran it (summed when a log comes twice)
        for r in ran:
            counts[r.log] = counts.get(r.log, 0) + r.events
        rows.append(
            MergedRow(
                monitor=name,
                logs_run=len(ran),
                logs_skipped=len(mine) - len(ran),
                logs_scored=len(scored),
                samples=sum(r.n_samples for r in ran),
                compute_s=sum(r.compute_s for r in ran),
                events=sum(r.events for r in ran),
                events_per_log=tuple(counts.get(log) for log in logs),
                score=Score.pooled(scored) if scored else None,
                threshold_sources=tuple(dict.fromkeys(r.threshold_source for r in ran if r.threshold_source)),
                isolates=any(r.isolates for r in ran),
            )
        )
    return MergedResults(sources, logs, robots, tuple(rows), tuple(items), tuple(notes))


def merge_files(paths: Sequence[str | Path], monitors: Sequence[str] | None = None) -> MergedResults:
    """read_results on every path, then merge.

    Raises:
        ConfigError: a file that is not an analyze result; a monitor filter that matches nothing.
    """
    results: list[LogResult] = []
    failed: list[str] = []
    for p in paths:
        found, lost = read_result_doc(_load(p), str(p))
        results += found
        failed += lost
    merged = merge(results, monitors, failed)
    if not results:
        raise ConfigError(f"no analysed log in {', '.join(map(str, paths))} (every log failed in analyze)")
    if monitors is not None and not merged.rows:
        known = ", ".join(dict.fromkeys(r.monitor for r in results)) or "none"
        raise ConfigError(f"--monitor {', '.join(monitors)}: not in the result files (monitors: {known})")
    return merged


# ---- tables ----

COLUMNS = (
    "monitor",
    "logs_run",
    "logs_skipped",
    "events",
    "events_per_log",
    "detected",
    "missed",
    "false",
    "delay_ms_median",
    "delay_ms_max",
    "lag_ms_median",
    "link_accuracy",
    "link_correct",
    "link_total",
    "us_per_sample",
)


def _text(x: Any) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, (list, tuple)):
        return " ".join("-" if v is None else str(v) for v in x)
    return str(x)


def table_rows(m: MergedResults) -> list[list[str]]:
    """The merged table as strings, header first (CSV and Markdown); '' for unknown values."""
    out = [list(COLUMNS)]
    for r in m.rows:
        d = r.as_dict()
        out.append([_text(d[c]) for c in COLUMNS])
    return out


def merged_csv(m: MergedResults) -> str:
    """CSV text: one row per monitor; events_per_log space-separated in the order of m.logs."""
    buf = io.StringIO()
    csv.writer(buf).writerows(table_rows(m))
    return buf.getvalue()


def merged_json(m: MergedResults) -> str:
    return json.dumps(m.as_dict(), indent=2) + "\n"


def _md_cell(text: str) -> str:
    for c in "\\|*`":  # a backslash first; '*' would start emphasis (the survey's ***** ratings)
        text = text.replace(c, "\\" + c)
    return text.replace("\n", " ") or "–"


def markdown_table(rows: Sequence[Sequence[str]], numeric_from: int = 1) -> str:
    """A GitHub Markdown table of rows (header first); columns from numeric_from right-aligned."""
    head, body = rows[0], rows[1:]
    align = ["---" if i < numeric_from else "---:" for i in range(len(head))]
    lines = ["| " + " | ".join(_md_cell(h) for h in head) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def merged_markdown(m: MergedResults) -> str:
    """Markdown: the per-monitor table, then the logs in the order of events_per_log."""
    parts = [
        f"## collide results: {len(m.logs)} logs, robot {', '.join(m.robots) or '?'}\n",
        markdown_table(table_rows(m)),
        "\nLogs (order of events_per_log):\n",
    ]
    parts += [f"{i}. `{log}`\n" for i, log in enumerate(m.logs, start=1)]
    if m.notes:
        parts.append("\n" + "".join(f"- {n}\n" for n in m.notes))
    return "".join(parts)


__all__ = [
    "LogResult",
    "MergedResults",
    "MergedRow",
    "is_result_file",
    "markdown_table",
    "merge",
    "merge_files",
    "merged_csv",
    "merged_json",
    "merged_markdown",
    "read_results",
    "table_rows",
]
