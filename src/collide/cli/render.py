"""Every rich table collide prints, in the CLI layer: the core returns data, this draws it.

The commands (analyze, compare and its merge, calibrate-threshold, info, simulate --list) build
no table themselves: each calls a function here with the data the core returned.

Units in headers are escaped (rich reads `[s]` as markup), and so is every text from a file
(log, link and frame names, skip reasons), so that rich prints it as written.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich import box
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from collide.analysis import REFERENCE, Analysis
from collide.cli.base import plain
from collide.report import cell, contact_fields, each_event, short_names

if TYPE_CHECKING:
    from collide.calibration import Calibration, HeldOut, Paired, RocRow
    from collide.compare import CompareRow, Comparison
    from collide.friction_model import FrictionModel
    from collide.io import LogInfo
    from collide.isolate import EventEstimate
    from collide.merge import MergedResults
    from collide.monitors import MonitorSettings
    from collide.operating import GridChoice
    from collide.sim.scenario import Scenario


# ---- analyze ----


def _add_row(table: Table, *cells: str) -> None:
    """table.add_row of markup strings, each read into its Text once here: rich reads a string cell
    again in each of its passes (measuring, rendering); Text.from_markup makes the same Text as the
    console does of it (markup and emoji codes, no highlighting in tables)."""
    table.add_row(*map(Text.from_markup, cells))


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
            _add_row(table, m.name, "", f"[dim]skipped: {escape(str(m.skipped))}[/]")
            continue
        unit = m.result.unit if m.result else ""
        if not m.events:
            _add_row(table, m.name, "", "[dim]no event[/]")
        for k, e in enumerate(m.events, start=1):
            _add_row(
                table, m.name, str(k), f"{e.event.t_detect_s:.3f}", cell(e.event.t_end_s),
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
        _add_row(table, *row[:-1])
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
        _add_row(
            table, m.name, f"{s.detected}/{len(s.contacts)}",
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


# ---- compare ----

WIDE = 150  # terminal columns from which the comparison table also lists each monitor's needs


def _frac(x: tuple[int, int] | None) -> str:
    return "–" if x is None else f"{x[0]}/{x[1]}"


def _stars(x: str | None) -> str:
    """'*****' -> '5' (the survey's rating, * = very low .. ***** = very high); words pass."""
    if x is None:
        return "–"
    return str(len(x)) if set(x) == {"*"} else x


def comparison_table(c: Comparison, width: int = 80) -> Table:
    """Rich table: one row per monitor, measured columns, then the survey's rated ones.

    Skipped monitors show "skipped" and their reasons go in the caption; from WIDE columns on,
    the signals each monitor needs get a column of their own.
    """
    wide = width >= WIDE
    logs = ", ".join(Path(p).name for p in c.logs)
    table = Table(title=escape(f"compare on {logs} (robot {c.robot})"), title_justify="left", box=box.SIMPLE_HEAD)
    name_width = max(len(r.name) + (8 if r.reference else 0) for r in c.rows) if c.rows else 8
    table.add_column("monitor", no_wrap=True, min_width=name_width)
    if wide:
        table.add_column("needs")
    for col, w in ((r"µs/ smp", 5), ("det/ miss/ false", 5), ("delay ms med/ max", 7), ("link", 4),
                   ("rest", 4), ("orth.", 5)):  # fmt: skip
        table.add_column(col, justify="right", min_width=w)
    table.add_column("paper", no_wrap=True)
    skipped = []
    for r in c.rows:
        cells = _cells(r, wide)
        if wide:
            cells.insert(1, ", ".join(r.needs))
        table.add_row(*cells)
        if r.skipped is not None:
            skipped.append(escape(f"{r.name}: {r.skipped.split(' (log has ')[0]}"))  # full reason in --json
    caption = []
    if skipped:
        caption.append("skipped: " + "; ".join(skipped))
    if c.ground_truth:
        caption.append(
            "rest / orth.: contacts detected / total at rest, and with F orthogonal to V_c (eq. 30), "
            "classed from the ground truth" + (f": {c.contact_classes}" if wide else " (--json: contact_classes)")
        )
    if not c.ground_truth:
        caption.append("no ground truth: det/miss/false shows the number of events found (ev.)")
    caption.append(
        "paper: Table I complexity/memory/dual use"
        + ("" if wide else " (y, p = partly, n)")
        + "/overall, 1 = very low .. 5 = very high"
    )
    table.caption = "\n".join(caption)
    table.caption_justify = "left"
    return table


def _cells(r: CompareRow, wide: bool = False) -> list[str]:
    p = r.rated
    paper = "–"
    if p and p.complexity:
        dual = p.dual_use if wide else {"no": "n", "yes": "y", "partly": "p"}.get(p.dual_use or "", "–")
        paper = "/".join(_stars(x) for x in (p.complexity, p.memory, dual, p.overall))
    name = f"{r.name} (robot)" if r.reference else r.name
    if r.skipped is not None:
        return [name, "[dim]skip[/]", "", "", "", "", "", paper]
    s = r.score
    link = ("none" if not r.isolates else cell(r.link_accuracy, ".0%")) if s is not None else "–"
    counts = f"{s.detected}/{s.missed}/{s.false}" if s is not None else f"{r.events} ev."
    delays = f"{cell(s.delay_ms_median, '.0f')}/{cell(s.delay_ms_max, '.0f')}" if s is not None and s.delays_s else "–"
    return [
        name, cell(r.us_per_sample, ".2f"), counts, delays, link,
        _frac(r.at_rest), _frac(r.orthogonal), paper,
    ]  # fmt: skip


def merged_table(m: MergedResults) -> Table:
    """Rich table of merged results: one row per monitor; events per log in the order of the caption."""
    table = Table(title=escape(f"{len(m.logs)} logs merged from {len(m.sources)} result files "
                               f"(robot {', '.join(map(str, m.robots)) or '?'})"),
                  title_justify="left", box=box.SIMPLE_HEAD)  # fmt: skip
    table.add_column("monitor", no_wrap=True)
    for col in ("logs", "events", "det/ miss/ false", "delay ms med/ max", "lag ms med", "link", "per log"):
        table.add_column(col, justify="right")
    for r in m.rows:
        s = r.score
        counts = f"{s.detected}/{s.missed}/{s.false}" if s is not None else "–"
        delays = (
            f"{cell(s.delay_ms_median, '.0f')}/{cell(s.delay_ms_max, '.0f')}" if s is not None and s.delays_s else "–"
        )
        logs = f"{r.logs_run}" + (f" (+{r.logs_skipped} skip)" if r.logs_skipped else "")
        per_log = " ".join("–" if e is None else str(e) for e in r.events_per_log)
        table.add_row(escape(str(r.monitor)), logs, str(r.events), counts, delays,
                      cell(s.lag_ms_median if s is not None else None, ".0f"),
                      cell(r.link_accuracy, ".0%"), per_log)  # fmt: skip
    caption = ["per log: events of each log, in order: " + ", ".join(Path(str(p)).name for p in m.logs)]
    caption += list(m.notes)
    caption = [escape(c) for c in caption]
    table.caption = "\n".join(caption)
    table.caption_justify = "left"
    return table


# ---- calibrate-threshold ----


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
        levels, collision = cal.phase_threshold, cal.phase_collision_threshold
        assert levels is not None and collision is not None
        for p, name in enumerate(PHASES):
            fallback = name in cal.phase_fallback
            table.add_row(
                cal.monitor if p == 0 else "", name + ("*" if fallback else ""),
                str(cal.phase_samples[p]) if cal.phase_samples else "",
                " ".join(f"{v:.2f}" for v in levels[p]),
                " ".join(f"{v:.2f}" for v in collision[p]) + f" {cal.unit}",
            )  # fmt: skip
    return table


def thresholds_table(cals: Sequence[Calibration]) -> Table:
    first = cals[0]
    rel = f" + {first.margin_rel:g} mu_max" if first.margin_rel else ""
    table = Table(
        title=f"thresholds (eq. 54): |mu - centre| > mu_max + epsilon_safe, epsilon_safe = {first.margin:g}{rel}, "
        f"bias {first.bias}",
        title_justify="left",
    )
    for col in ("monitor", "joint", "centre", "mu_max", "threshold", "collision", "mu_max set by (log, sample, t)"):
        table.add_column(col, justify="left" if col in ("monitor", "mu_max set by (log, sample, t)") else "right")
    for cal in cals:
        center = cal.center if cal.center is not None else np.zeros_like(cal.mu_max)
        collision = cal.collision_threshold
        for j, p in enumerate(cal.peaks):
            table.add_row(
                cal.monitor if j == 0 else "",
                str(j + 1),
                f"{center[j]:+.3f}",
                f"{cal.mu_max[j]:.3f}",
                f"{cal.threshold[j]:.3f} {cal.unit}",
                f"{collision[j]:.3f}",
                escape(f"{p.log}  #{p.index}  t = {p.t_s:.3f} s"),
            )
    return table


def samples_table(cals: Sequence[Calibration]) -> Table:
    table = Table(title="calibration samples (collision-free, past the observer start-up)", title_justify="left")
    for col in ("log", "samples", "used", "of", "share"):
        table.add_column(col, justify="left" if col in ("log", "samples") else "right")
    seen = dict.fromkeys(s for c in cals for s in c.samples)
    for s in seen:
        table.add_row(escape(s.log), s.what, str(s.used), str(s.total), f"{s.fraction:.0%}")
    first = cals[0]
    table.caption = f"start-up left out: first {first.settle_s:g} s of each log (5 / k_O)"
    return table


def friction_table(fm: FrictionModel) -> Table:
    """The identified friction per joint."""
    table = Table(title=escape(f"friction tau_F = F_v dq + F_c tanh(dq / v_s): {fm.source}"), title_justify="left")
    for col in ("joint", r"F_v \[Nm s/rad]", r"F_c \[Nm]", r"v_s \[rad/s]"):
        table.add_column(col, justify="right")
    for j in range(fm.n):
        table.add_row(str(j + 1), f"{fm.viscous[j]:.3f}", f"{fm.coulomb[j]:.3f}", f"{fm.velocity[j]:g}")
    return table


def compensation_table(settings: MonitorSettings, before: Sequence[Calibration], after: Sequence[Calibration]) -> Table:
    """Each monitor's thresholds without and with the compensation (friction, payload, static offset)."""
    what = [name for name, on in (("friction", settings.friction), ("payload", settings.payload),
                                  ("static offset", settings.static_offset)) if on is not None]  # fmt: skip
    pairs = [(b, a) for b in before for a in after if a.monitor == b.monitor and a.monitor != REFERENCE]
    drop = Table(title=f"thresholds without -> with {' + '.join(what) or 'no'} compensation", title_justify="left")
    for col in ("monitor", "without", "with", "change"):
        drop.add_column(col, justify="left" if col == "monitor" else "right")
    for b, a in pairs:
        change = (a.threshold - b.threshold) / b.threshold
        drop.add_row(
            a.monitor,
            " ".join(f"{v:.3f}" for v in b.threshold),
            " ".join(f"{v:.3f}" for v in a.threshold) + f" {a.unit}",
            " ".join(f"{v:+.0%}" for v in change),
        )
    return drop


def holdout_table(held: Sequence[HeldOut], margin: float) -> Table:
    table = Table(
        title=f"leave-one-log-out at margin {margin:g}: each log with thresholds from the others", title_justify="left"
    )
    for col in ("monitor", "held-out log", "events", "false", "free min", "false/min", "found", r"delay med \[ms]"):
        table.add_column(col, justify="left" if col in ("monitor", "held-out log") else "right", no_wrap=True)
    for h in held:
        s = h.score
        table.add_row(
            h.monitor, escape(h.log) + (" (in-sample)" if h.in_sample else ""), str(h.events), str(s.false),
            f"{h.minutes:.2f}", cell(s.false_per_min, ".2f"),
            f"{s.detected}/{s.n_contacts}" if h.truth else "–",
            cell(s.delay_ms_median, ".0f"),
        )  # fmt: skip
    return table


def roc_table(rows: Sequence[RocRow], margin: float) -> Table:
    in_sample = any(r.in_sample for r in rows)
    how = "in-sample (one log)" if in_sample else "leave-one-log-out"
    table = Table(
        title=f"detection vs false positives across margins ({how}); * the chosen margin", title_justify="left"
    )
    for col in ("monitor", "margin", "found", "rate", "false", "false/min", r"delay med \[ms]", r"delay p90 \[ms]"):
        table.add_column(col, justify="left" if col == "monitor" else "right", no_wrap=True)
    last = ""
    for r in rows:
        s = r.score
        table.add_row(
            r.monitor if r.monitor != last else "",
            f"{r.margin:g}" + ("*" if r.margin == margin else ""),
            f"{s.detected}/{s.n_contacts}" if s.n_contacts else "–",
            cell(s.detection_rate, ".0%"),
            str(s.false),
            cell(s.false_per_min, ".2f"),
            cell(s.delay_ms_median, ".0f"),
            cell(s.delay_ms_p90, ".0f"),
        )
        last = r.monitor
    return table


def paired_line(p: Paired) -> str:
    """One line: the monitor against the robot's own estimate, touch by touch, at the chosen margin."""
    return (
        f"{p.monitor} vs {p.reference} at margin {p.margin:g}, contact by contact: found by both {p.both} "
        f"(earlier {p.earlier}, same sample {p.same}, later {p.later}; median difference "
        f"{cell(p.difference_ms_median, '+.0f')} ms), only by {p.monitor} {p.only_monitor}, "
        f"only by {p.reference} {p.only_reference}"
    )


# ---- info ----


def _stamp(ns: int | None, t0: int | None) -> str:
    if ns is None or t0 is None:
        return "-"
    return f"{(ns - t0) * 1e-9:.3f}"


def topics_table(li: LogInfo) -> Table:
    """Rich table of a log's topics: type, encoding, messages, rate, first and last stamp (s from the log's start)."""
    t0 = li.start_ns
    table = Table(title="topics")
    table.add_column("topic", overflow="fold")
    table.add_column("type", overflow="fold")
    for col in ("encoding", "msgs", "Hz", "first \\[s]", "last \\[s]"):
        table.add_column(col, justify="right" if col != "encoding" else "left", no_wrap=True)
    for t in li.topics:
        table.add_row(
            plain(t.name),
            plain(t.type or "-"),
            plain(t.encoding),
            str(t.count),
            f"{t.rate_hz:.1f}",
            _stamp(t.first_ns, t0),
            _stamp(t.last_ns, t0),
        )
    return table


def signals_table(li: LogInfo) -> Table:
    """Rich table of the signals collide reads from a log: where each comes from and how it was found."""
    st = Table(title=f"signals (clock {li.clock_rate_hz:.1f} Hz, {li.n_samples} samples, {li.time_source} time)")
    st.add_column("signal")
    st.add_column("source")
    st.add_column("how")
    for s in li.signals:
        st.add_row(plain(s.signal), plain(s.path), plain(s.how + (f" ({s.detail})" if s.detail else "")))
    return st


# ---- simulate ----


def presets_table(robot: str, presets: Mapping[str, Scenario]) -> Table:
    """Rich table of the simulator's presets for a robot: rigid or flexible, duration, description."""
    table = Table(title=f"simulate presets for {robot}")
    table.add_column("preset", no_wrap=True)
    table.add_column("model", no_wrap=True)
    table.add_column("\\[s]", justify="right")
    table.add_column("description")
    for name, sc in presets.items():
        kind = ("flexible" if sc.flexible else "rigid") + (", realistic" if sc.effects.active else "")
        table.add_row(name, kind, f"{sc.duration_s:g}", sc.description)
    return table
