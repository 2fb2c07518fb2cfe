"""Every rich table collide prints, in the CLI layer: the core returns data, this draws it.

Units in headers are escaped (rich reads `[s]` as markup), and so is every text from a file
(log, link and frame names, skip reasons), so that rich prints it as written.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich import box
from rich.markup import escape
from rich.table import Table

from collide.analysis import Analysis
from collide.report import cell, contact_fields, each_event, short_names

if TYPE_CHECKING:
    from collide.calibration import Calibration
    from collide.isolate import EventEstimate
    from collide.operating import GridChoice


def events_table(a: Analysis) -> Table:
    """Rich table of the detected events of every monitor on one log."""
    rec = a.recording
    table = Table(
        title=escape(
            f"{Path(rec.path).name}: {rec.n_samples} samples, {rec.rate_hz:.0f} Hz, "
            f"{rec.duration_s:.2f} s ({rec.time_source} time), robot {a.robot}"
        ),
        title_justify="left",
    )
    for col in ("monitor", "#", r"detect \[s]", r"end \[s]", "joints", "link", "peak |μ|"):
        table.add_column(col, justify="left" if col in ("monitor", "joints") else "right", overflow="fold")
    for m in a.monitors:
        if m.skipped:
            table.add_row(m.name, "", f"[dim]skipped: {escape(str(m.skipped))}[/]")
            continue
        unit = m.result.unit if m.result else ""
        if not m.events:
            table.add_row(m.name, "", "[dim]no event[/]")
        for k, e in enumerate(m.events, start=1):
            table.add_row(
                m.name, str(k), f"{e.event.t_detect_s:.3f}", cell(e.event.t_end_s),
                ",".join(map(str, e.event.joints)),
                escape(f"{e.event.link_index} {e.link}") if e.event.link_index else "–",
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
    for _, m, k, e in each_event([a]):
        if e.contact is None:
            continue
        force, point, confidence = contact_fields(e.contact)
        rows.append((
            f"{m.name} #{k}", f"{e.event.link_index}", _force_cell(e.contact),
            "–" if force is None else " ".join(f"{v:+.0f}" for v in force),
            "–" if point is None else " ".join(f"{v:+.3f}" for v in point),
            cell(confidence, ".2f"), escape(_contact_note(e.contact)),
        ))  # fmt: skip
    if not rows:
        return None
    # the notes (lag-compensated peak, unobservable directions) go below the table, one line each:
    # as a column, a narrow terminal squeezed them to nothing
    notes = [f"{row[0]}: {row[-1]}" for row in rows if row[-1]]
    table = Table(
        title="where and how hard (Sections IV-B, IV-C)",
        title_justify="left",
        caption="\n".join(notes) or None,
        caption_justify="left",
    )
    for col in ("event", "link", r"|F| \[N]", r"F world \[N]", r"point world \[m]", "conf."):
        table.add_column(col, justify="left" if col == "event" else "right", overflow="fold")
    for row in rows:
        table.add_row(*row[:-1])
    return table


def score_table(a: Analysis) -> Table | None:
    """Rich table of detection quality against the log's ground truth, or None without it."""
    if a.recording.ground_truth is None:
        return None
    table = Table(title="against ground truth", title_justify="left")
    for col in ("monitor", "found", "false (/min)", r"delay med/p90/max \[ms]", r"lag \[ms]", "link ok"):
        table.add_column(col, justify="left" if col == "monitor" else "right", overflow="fold")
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
                         overflow="fold")  # fmt: skip
    for a, name in zip(analyses, names):
        rec = a.recording
        for k, m in enumerate(a.monitors):
            head = [escape(name) if k == 0 else "", f"{rec.duration_s:.2f}" if k == 0 else ""]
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
        table.add_row(escape(name), "", "", "[red]failed[/]")
    return table


def operating_point_table(choice: GridChoice) -> Table:
    """Rich table of the (K_O, margin) grid scored by leave-one-log-out; * the chosen point."""
    fixed = f" ({', '.join(choice.fixed)} fixed)" if choice.fixed else ""
    table = Table(
        title=escape(
            f"{choice.monitor}: operating point by leave-one-log-out{fixed}, budget "
            f"{choice.budget_per_min:g} false/min; found: contacts with an alarm of their own; * chosen, r robust"
        ),
        title_justify="left",
    )
    for col in (r"K_O \[1/s]", "margin", "found", "false/min", r"delay med \[ms]", "robust"):
        table.add_column(col, justify="right", overflow="fold")
    for p in choice.points:
        mark = "*" if (p.k_o, p.margin) == (choice.k_o, choice.margin) else ""
        table.add_row(
            f"{p.k_o:g}{mark}", f"{p.margin:g}{mark}",
            f"{p.roc.score.alarms}/{p.roc.score.n_contacts}" if p.roc.score.n_contacts else "–",
            cell(p.roc.score.false_per_min, ".2f"), cell(p.roc.score.alarm_delay_ms_median, ".0f"), "r" if p.robust else "",
        )  # fmt: skip
    return table


def phase_levels_table(cals: Sequence[Calibration]) -> Table | None:
    """Rich table of the contact / collision levels per motion phase and joint, or None without phases."""
    from collide.phases import PHASES

    rows = [c for c in cals if c.phase_threshold is not None]
    if not rows:
        return None
    table = Table(
        title="levels per motion phase: contact (reported) / collision (reflex), per joint",
        title_justify="left",
        caption="phases (collide.phases): accelerating when some |ddq_i| is large, else at rest when every "
        "|dq_i| is small, else moving; * whole-log level (too few samples)",
        caption_justify="left",
    )
    for col in ("monitor", "phase", "samples", "contact", "collision"):
        table.add_column(col, justify="left" if col in ("monitor", "phase") else "right", overflow="fold")
    for cal in rows:
        levels = cal.phase_threshold
        assert levels is not None
        for p, name in enumerate(PHASES):
            fallback = name in cal.phase_fallback
            table.add_row(
                cal.monitor if p == 0 else "", name + ("*" if fallback else ""),
                str(cal.phase_samples[p]) if cal.phase_samples else "",
                " ".join(f"{v:.2f}" for v in levels[p]),
                " ".join(f"{v:.2f}" for v in cal.collision_factor * levels[p]) + f" {cal.unit}",
            )  # fmt: skip
    return table
