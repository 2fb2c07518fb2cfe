"""Plots of analyses, written as PNG: what a monitor saw, per joint, and the monitors side by side.

- `analysis_figure`: one row per joint on a shared time axis (the survey's Fig. 16): the
  monitor's mu_i, its threshold band center_i +- epsilon_i (eq. 54), the detections (eq. 58's
  link), the ground-truth contact or label intervals, the true tau_ext_i (eq. 6) when the log
  has it, and the robot's own estimate (tau_ext_ref) where present.
- `comparison_figure`: one panel per monitor around one event (like Figs. 6, 10, 15, 16), each
  monitor's (mu_i - center_i) / epsilon_i, so every threshold sits at +-1.

Pure functions: they build matplotlib Figures on the Agg canvas (no display) and `save_figure`
writes them through a temporary file and a rename. matplotlib is imported inside the
functions, so importing collide (and `collide --help`) does not pay for it. No printing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from collide import spill
from collide.analysis import REFERENCE, Analysis, MonitorReport
from collide.errors import ConfigError, MonitorError
from collide.outfile import atomic_output, is_folder, is_special, numbered
from collide.signals import Contact

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FloatArray = npt.NDArray[np.float64]

DPI = 100
WIDTH_IN = 12.0  # 1200 px at DPI
ROW_IN = 1.05  # height per joint row of the analysis figure
MIN_HEIGHT_IN = 6.5  # 650 px at DPI: every figure is at least 1200 x 650 px
MAX_POINTS = 4000  # per line after min/max decimation: more than the pixels across
PRE_S, POST_S = 0.1, 0.25  # least window before / after an event in the comparison figure

C_MU = "tab:blue"
C_TRUE = "black"
C_REF = "tab:orange"
C_BAND = "0.55"
C_CONTACT = "tab:green"
C_DETECT = "tab:red"


@dataclass(frozen=True)
class PlotEvent:
    """One event a comparison figure can centre on: a ground-truth contact or a detection.

    log: index into the analyses; t_start_s / t_end_s: seconds from the log's first sample
    (t_end_s None for a detection still open when the log ends); label: for the title.
    """

    log: int
    t_start_s: float
    t_end_s: float | None
    label: str


# ---- files ----


def plot_paths(out: str | Path, logs: Sequence[str | Path]) -> list[Path | str]:
    """The PNG path for each log: out itself for one log, OUT-<log stem>.png for several.

    out may be a URL (s3://bucket/plots/run.png): the names are made the same way.

    Raises:
        ConfigError: out does not end in .png, or its folder does not exist.
    """
    from collide.io.remote import url_of

    url = url_of(out)
    out = Path(out)
    if is_special(out):  # `-`, a device or a FIFO: written directly, one log only
        if len(logs) > 1:
            raise ConfigError(f"--plot '{out}': with {len(logs)} logs, pass a file name (one PNG per log)")
        return [out]
    if out.suffix.lower() != ".png":
        raise ConfigError(f"--plot '{url or out}': expected a file name ending in .png, e.g. --plot residuals.png")
    folder = out.parent if str(out.parent) else Path(".")
    if url is None and not is_folder(folder):
        raise ConfigError(f"cannot write '{out}': folder '{folder}' does not exist")
    if len(logs) <= 1:
        return [url or out]
    stems = numbered([Path(str(p).rstrip("/")).stem for p in logs])
    if url is not None:
        return [f"{url[: -len(out.name)]}{out.stem}-{stem}{out.suffix}" for stem in stems]
    return [out.with_name(f"{out.stem}-{stem}{out.suffix}") for stem in stems]


def save_figure(fig: Figure, path: str | Path, dpi: int = DPI) -> Path | str:
    """Write fig as PNG to path through a temporary file in the same folder and a rename.

    Raises:
        ConfigError: the folder does not exist or is not writable, or path is a folder.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from collide.io.remote import url_of

    path = url_of(path) or Path(path)  # a URL stays one (Path would collapse its '//')
    with atomic_output(path) as stream:
        FigureCanvasAgg(fig)  # attaches itself to fig: render off-screen, whatever the default backend
        fig.savefig(stream, format="png", dpi=dpi)
    return path


def write_analysis_plot(analysis: Analysis, path: str | Path, monitor: str | None = None) -> Path | str:
    """analysis_figure of analysis, written as PNG to path (atomically); returns path."""
    return save_figure(analysis_figure(analysis, monitor), path)


def write_comparison_plot(
    analyses: Sequence[Analysis], path: str | Path, event: int = 1, monitors: Sequence[str] | None = None
) -> Path | str:
    """comparison_figure of analyses, written as PNG to path (atomically); returns path."""
    return save_figure(comparison_figure(analyses, event, monitors), path)


# ---- helpers ----


def _envelope(t: FloatArray, y: FloatArray, max_points: int = MAX_POINTS) -> tuple[FloatArray, FloatArray]:
    """(t, y) thinned to about max_points by keeping each bucket's min and max, in time order.

    t, y: (N,). Peaks survive (a 1 ms impact in an hour-long log still shows); NaN gaps stay.
    """
    n = t.shape[0]
    if n <= max_points:
        return t, y
    b = math.ceil(n / (max_points // 2))
    k = n // b
    rows_per = max(1, spill.BLOCK // b)  # buckets per block: a long log's series is never copied whole
    parts_t, parts_y = [], []
    for r0 in range(0, k, rows_per):
        r1 = min(k, r0 + rows_per)
        head_t = np.ascontiguousarray(t[r0 * b : r1 * b]).reshape(r1 - r0, b)
        head_y = np.ascontiguousarray(y[r0 * b : r1 * b]).reshape(r1 - r0, b)
        lo = np.argmin(np.where(np.isnan(head_y), np.inf, head_y), axis=1)
        hi = np.argmax(np.where(np.isnan(head_y), -np.inf, head_y), axis=1)
        idx = np.sort(np.stack([lo, hi], axis=1), axis=1)  # (rows, 2), time order in each bucket
        rows = np.arange(r1 - r0)[:, None]
        parts_t.append(head_t[rows, idx].ravel())
        parts_y.append(head_y[rows, idx].ravel())
    tt = np.concatenate([*parts_t, t[k * b :]])
    yy = np.concatenate([*parts_y, y[k * b :]])
    return tt, yy


def _figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _ran(analysis: Analysis) -> list[MonitorReport]:
    return [m for m in analysis.monitors if m.result is not None and m.thresholds is not None]


def _pick(analysis: Analysis, monitor: str | None) -> MonitorReport:
    """The report to plot: the one named, else the first monitor that ran (the robot's own
    estimate only when nothing else ran)."""
    ran = _ran(analysis)
    if monitor is not None:
        for m in analysis.monitors:
            if m.name == monitor:
                if m.result is None:
                    raise MonitorError(f"cannot plot monitor '{monitor}': it did not run ({m.skipped})")
                return m
        names = ", ".join(m.name for m in analysis.monitors)
        raise MonitorError(f"cannot plot monitor '{monitor}': not in this analysis (monitors: {names})")
    ours = [m for m in ran if m.name != REFERENCE] or ran
    if not ours:
        why = "; ".join(f"{m.name}: {m.skipped}" for m in analysis.monitors if m.skipped) or "no monitor"
        raise MonitorError(f"nothing to plot for {Path(analysis.recording.path).name or 'the log'}: {why}")
    return ours[0]


def _center(rep: MonitorReport) -> tuple[FloatArray, FloatArray]:
    """(center, epsilon) of rep's thresholds, each (m,)."""
    assert rep.thresholds is not None and rep.result is not None
    eps = np.asarray(rep.thresholds.values, dtype=np.float64)
    c = rep.thresholds.center
    center = np.zeros_like(eps) if c is None else np.asarray(c, dtype=np.float64)
    return center, eps


def _true_tau(analysis: Analysis, rep: MonitorReport) -> FloatArray | None:
    """The true tau_ext (N, n) when the log has it and rep estimates joint torques, else None."""
    gt = analysis.recording.ground_truth
    res = rep.result
    if gt is None or gt.tau_ext is None or res is None or not res.per_joint or res.unit != "Nm":
        return None
    return gt.tau_ext if gt.tau_ext.shape == res.residual.shape else None


def _reference(analysis: Analysis, rep: MonitorReport) -> FloatArray | None:
    """The robot's own estimate (N, n) to overlay on rep, or None."""
    rec, res = analysis.recording, rep.result
    if rep.name == REFERENCE or res is None or not res.per_joint or not rec.has(REFERENCE):
        return None
    ref = rec[REFERENCE]
    return ref if ref.shape == res.residual.shape else None


def _log_name(analysis: Analysis) -> str:
    return Path(analysis.recording.path).name or "log"


def _threshold_kind(rep: MonitorReport) -> str:
    src = rep.thresholds.source if rep.thresholds is not None else ""
    return "calibrated thresholds" if src.startswith("file") else "automatic thresholds"


# ---- the analysis figure ----


def analysis_figure(analysis: Analysis, monitor: str | None = None, zoom: bool = True) -> Figure:
    """One row per residual column on a shared time axis (seconds from the first sample).

    Each row: mu_i of the monitor (the one named, else the first that ran), the band
    center_i +- epsilon_i (eq. 54), a marker where each event was detected on the joints over
    threshold, the ground-truth contact (or label) intervals shaded, the true tau_ext_i as a
    dashed line when the log has it, and the robot's own estimate tau_ext_ref where present.
    With zoom, a second column shows the first contact (or, without ground truth, the first
    detection) up close when it is short against the log. At least 1200 x 650 px at DPI.

    Raises:
        MonitorError: the named monitor is not in the analysis or did not run; nothing ran.
    """
    rep = _pick(analysis, monitor)
    assert rep.result is not None and rep.thresholds is not None
    rec = analysis.recording
    t = rec.t_s
    mu = rep.result.residual
    m = mu.shape[1]
    center, eps = _center(rep)
    true = _true_tau(analysis, rep)
    ref = _reference(analysis, rep)
    contacts = rec.ground_truth.contacts if rec.ground_truth is not None else ()
    labels = bool(contacts) and all(c.profile == "label" for c in contacts)
    focus = _focus(rep, contacts, t) if zoom else None

    fig = _figure(WIDTH_IN, max(MIN_HEIGHT_IN, ROW_IN * m + 1.6))
    ncols = 1 if focus is None else 2
    grid = fig.subplots(m, ncols, sharex="col", sharey="row", squeeze=False,
                        width_ratios=[2.3, 1.0][:ncols])  # fmt: skip
    unit = rep.result.unit
    windows = [(float(t[0]), float(t[-1]) if t.size > 1 else float(t[0]) + 1.0)]
    if focus is not None:
        windows.append(focus[:2])
    for col, (w0, w1) in enumerate(windows):
        # the samples in [w0, w1] (t is a clock: one slice, views of a long log's series, no copy)
        sel = (
            slice(int(np.searchsorted(t, w0, side="left")), int(np.searchsorted(t, w1, side="right")))
            if col
            else slice(None)
        )
        tw = t[sel]
        for i in range(m):
            ax = grid[i, col]
            for c in contacts:
                if c.t_end_s >= w0 and c.t_start_s <= w1:
                    ax.axvspan(c.t_start_s, c.t_end_s, color=C_CONTACT, alpha=0.2, lw=0)
            if col == 0 and focus is not None:
                for edge in focus[:2]:  # where the zoom is
                    ax.axvline(edge, color="0.3", lw=0.7, ls=":")
            lo, hi = center[i] - eps[i], center[i] + eps[i]
            ax.axhspan(lo, hi, color=C_BAND, alpha=0.15, lw=0)
            ax.axhline(lo, color=C_BAND, lw=0.8, ls="--")
            ax.axhline(hi, color=C_BAND, lw=0.8, ls="--")
            if true is not None:
                ax.plot(*_envelope(tw, true[sel, i]), color=C_TRUE, lw=1.0, ls="--")
            if ref is not None:
                ax.plot(*_envelope(tw, ref[sel, i]), color=C_REF, lw=1.0)
            ax.plot(*_envelope(tw, mu[sel, i]), color=C_MU, lw=1.3)
            shown = [er.event for er in rep.events if w0 <= er.event.t_detect_s <= w1]
            if shown:  # one collection per row, however many events
                ax.vlines([ev.t_detect_s for ev in shown], 0.0, 1.0, transform=ax.get_xaxis_transform(),
                          color=C_DETECT, lw=0.8, alpha=0.6)  # fmt: skip
                over = [ev for ev in shown if i + 1 in ev.joints]
                if over:
                    ax.plot([ev.t_detect_s for ev in over], [mu[ev.i_detect, i] for ev in over],
                            marker="v", ms=8, color=C_DETECT, ls="none")  # fmt: skip
            if col == 0:
                name = rec.joint_names[i] if (rep.result.per_joint and i < rec.n_joints) else rep.name
                ax.set_ylabel(f"{_short_joint(name, i)}\n[{unit}]", rotation=0, ha="right", va="center", fontsize=9)
            ax.tick_params(labelsize=8)
            ax.grid(True, lw=0.3, alpha=0.5)
            _include(ax, lo, hi)
        grid[-1, col].set_xlabel("time [s] from the first sample" if col == 0 else "time [s]", fontsize=9)
        grid[0, col].set_xlim(w0, w1)
        _mark_events(grid[0, col], rep, w0, w1)
    if focus is not None:
        grid[0, 1].set_title(f"zoom: {focus[2]}", fontsize=9, pad=14)

    n_ev = len(rep.events)
    title = (f"{_log_name(analysis)}: {rep.name} (robot {analysis.robot}), "
             f"{n_ev} event{'s' if n_ev != 1 else ''}, {_threshold_kind(rep)}")  # fmt: skip
    if rep.score is not None:
        s = rep.score
        title += f"; vs ground truth: {s.detected} found, {s.missed} missed, {s.false} false"
    fig.suptitle(title, fontsize=11)
    _legend(fig, [
        ("line", C_MU, "-", f"μ ({rep.name})"),
        ("band", C_BAND, "--", "threshold center ± ε (eq. 54)"),
    ] + ([("marker", C_DETECT, "v", "detection (joints over threshold)")] if rep.events else [])
      + ([("span", C_CONTACT, "", "label interval" if labels else "ground-truth contact")] if contacts else [])
      + ([("line", C_TRUE, "--", "true τ_ext (eq. 6)")] if true is not None else [])
      + ([("line", C_REF, "-", "robot's estimate (tau_ext_ref)")] if ref is not None else []))  # fmt: skip
    return fig


def _window(t: FloatArray, t0: float, t1: float | None) -> tuple[float, float]:
    """The view around an event [t0, t1]: max(PRE_S, d/4) before, max(POST_S, d/2) after."""
    end = float(t[-1]) if t1 is None else t1
    d = max(end - t0, 0.0)
    return max(float(t[0]), t0 - max(PRE_S, 0.25 * d)), min(float(t[-1]), end + max(POST_S, 0.5 * d))


def _focus(rep: MonitorReport, contacts: Sequence[Contact], t: FloatArray) -> tuple[float, float, str] | None:
    """(w0, w1, what) around the first contact, else the first detection; None when there is
    neither or the window would cover most of the log anyway."""
    if t.size < 2:
        return None
    if contacts:
        c = contacts[0]
        w0, w1 = _window(t, c.t_start_s, c.t_end_s)
        what = f"first contact, {c.t_start_s:.3f}–{c.t_end_s:.3f} s"
    elif rep.events:
        ev = rep.events[0].event
        w0, w1 = _window(t, ev.t_detect_s, ev.t_end_s)
        what = f"first detection, {ev.t_detect_s:.3f} s"
    else:
        return None
    if w1 - w0 > 0.5 * (float(t[-1]) - float(t[0])):
        return None
    return w0, w1, what


def _short_joint(name: str, i: int) -> str:
    """'panda_joint3' -> 'joint 3'; other names as they are (cut to 14 characters)."""
    tail = name.rsplit("joint", 1)[-1].lstrip("_") if "joint" in name else ""
    return f"joint {tail}" if tail.isdigit() else (name[:14] or f"joint {i + 1}")


def _include(ax: Axes, lo: float, hi: float) -> None:
    """Keep the threshold band inside the view with some margin, whatever the data do."""
    y0, y1 = ax.get_ylim()
    pad = 0.5 * (hi - lo)
    ax.set_ylim(min(y0, lo - pad), max(y1, hi + pad))


def _mark_events(ax: Axes, rep: MonitorReport, w0: float, w1: float) -> None:
    """Number each detection in [w0, w1] above the top row: '#k link i'."""
    shown = [(k, er.event) for k, er in enumerate(rep.events, start=1) if w0 <= er.event.t_detect_s <= w1]
    if len(shown) > 12:  # too many to label; the markers remain
        return
    for k, ev in shown:
        text = f"#{k}" + (f" link {ev.link_index}" if ev.link_index > 0 else "")
        ax.annotate(text, (ev.t_detect_s, 1.0), xycoords=("data", "axes fraction"), xytext=(2, 2),
                    textcoords="offset points", fontsize=8, color=C_DETECT, va="bottom")  # fmt: skip


def _legend(fig: Figure, items: Sequence[tuple[str, str, str, str]]) -> None:
    """A legend below the panels from (kind, color, style, label) items.

    kind: "span" (a shaded interval), "band" (a shaded band with dashed edges), "rule" (a thin
    line: the comparison figure's threshold lines), "marker" (style: the marker), else a line.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = []
    for kind, color, style, label in items:
        if kind == "span":
            handles.append(Patch(facecolor=color, alpha=0.25, label=label))
        elif kind == "band":
            handles.append(Patch(facecolor=color, alpha=0.2, edgecolor=color, ls=style, label=label))
        elif kind == "rule":
            handles.append(Line2D([], [], color=color, ls=style, lw=1.2, label=label))
        elif kind == "marker":
            handles.append(Line2D([], [], color=color, marker=style, ls="none", ms=8, label=label))
        else:
            handles.append(Line2D([], [], color=color, ls=style, lw=1.5, label=label))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), fontsize=9, frameon=False)


# ---- the comparison figure ----


def plot_events(analyses: Sequence[Analysis]) -> list[PlotEvent]:
    """The events a comparison figure can centre on, in log order.

    The ground-truth contacts (or labels) of every log when any log has them; otherwise the
    detections of the first monitor that found any, log by log.
    """
    out: list[PlotEvent] = []
    if any(a.recording.ground_truth is not None and a.recording.ground_truth.contacts for a in analyses):
        for k, a in enumerate(analyses):
            gt = a.recording.ground_truth
            for c in gt.contacts if gt is not None else ():
                where = f"link {c.link_index}" if c.link_index > 0 else "label"
                out.append(
                    PlotEvent(k, c.t_start_s, c.t_end_s, f"contact {c.t_start_s:.3f}–{c.t_end_s:.3f} s, {where}")
                )
        return out
    names = [m.name for a in analyses for m in _ran(a) if m.events]
    if not names:
        return out
    first = names[0]
    for k, a in enumerate(analyses):
        for m in _ran(a):
            if m.name == first:
                for er in m.events:
                    ev = er.event
                    out.append(PlotEvent(k, ev.t_detect_s, ev.t_end_s, f"{first} detection at {ev.t_detect_s:.3f} s"))
    return out


def comparison_figure(analyses: Sequence[Analysis], event: int = 1, monitors: Sequence[str] | None = None) -> Figure:
    """The monitors side by side around one event: one panel per monitor that ran.

    event: 1-based index into plot_events(analyses) (the first ground-truth contact, or the
    first detection without ground truth); the window runs from max(PRE_S, a quarter of the
    event) before it to max(POST_S, half of it) after. Each panel shows (mu_i - center_i) /
    epsilon_i for every column, so the thresholds of eq. 54 are the lines at +-1, the true
    tau_ext of the most loaded joint scaled the same way (monitors in Nm), the contact shaded,
    and the monitor's detection with its delay. A log without any event shows whole.

    Raises:
        ConfigError: event is out of range.
        MonitorError: no monitor ran.
    """
    if not analyses:
        raise MonitorError("nothing to plot: no log was compared")
    events = plot_events(analyses)
    if events and not 1 <= event <= len(events):
        raise ConfigError(f"--plot-event {event}: the logs have {len(events)} event(s) to plot; pass 1..{len(events)}")
    if not events and event != 1:
        raise ConfigError(f"--plot-event {event}: the logs have no ground-truth contact and no detection")
    target = events[event - 1] if events else None
    analysis = analyses[target.log if target else 0]
    reps = [m for m in _ran(analysis) if monitors is None or m.name in monitors]
    if not reps:
        raise MonitorError(f"nothing to plot for {_log_name(analysis)}: no monitor ran")
    rec = analysis.recording
    t = rec.t_s
    if target is not None:
        t0 = target.t_start_s
        t1 = target.t_end_s if target.t_end_s is not None else float(t[-1])
        w0, w1 = _window(t, t0, t1)
    else:
        t0 = t1 = float("nan")
        w0, w1 = float(t[0]), float(t[-1])
    sel = np.flatnonzero((t >= w0) & (t <= w1))
    if sel.size == 0:
        sel = np.arange(t.size)
    tw = t[sel]

    k = len(reps)
    ncols = k if k <= 3 else (4 if k > 6 else 3)
    nrows = math.ceil(k / ncols)
    fig = _figure(max(WIDTH_IN, 3.4 * ncols), max(MIN_HEIGHT_IN, 2.8 * nrows + 1.6))
    grid = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    gt = rec.ground_truth
    contacts = gt.contacts if gt is not None else ()
    colors = _joint_colors(max(r.result.residual.shape[1] for r in reps if r.result is not None))
    loaded: int | None = None
    for idx, ax in enumerate(grid.ravel()):
        if idx >= k:
            ax.set_visible(False)
            continue
        rep = reps[idx]
        assert rep.result is not None
        center, eps = _center(rep)
        z = (rep.result.residual[sel] - center) / np.where(eps > 0, eps, np.nan)  # (K, m), eq. 54 at +-1
        for c in contacts:
            if c.t_end_s >= w0 and c.t_start_s <= w1:
                ax.axvspan(c.t_start_s, c.t_end_s, color=C_CONTACT, alpha=0.2, lw=0)
        ax.axhline(1.0, color=C_BAND, lw=0.9, ls="--")
        ax.axhline(-1.0, color=C_BAND, lw=0.9, ls="--")
        m = z.shape[1]
        for i in range(m):
            ax.plot(*_envelope(tw, z[:, i]), color=colors[i] if m > 1 else "0.15", lw=1.1)
        true = _true_tau(analysis, rep)
        if true is not None and target is not None:
            j = _loaded_joint(t, true, t0, t1)
            if j is not None:
                loaded = j
                # mu - center estimates tau_ext (the center is the collision-free offset)
                ax.plot(*_envelope(tw, true[sel, j] / eps[j]), color=C_TRUE, lw=1.0, ls="--")
        hit = _first_detection(rep, w0, w1, t0)
        title = rep.name + (" (robot)" if rep.name == REFERENCE else "")
        if hit is not None:
            ax.axvline(hit.event.t_detect_s, color=C_DETECT, lw=1.0)
            if target is not None and not math.isnan(t0):
                title += f": {1e3 * (hit.event.t_detect_s - t0):+.0f} ms"
            if hit.event.link_index > 0:
                title += f", link {hit.event.link_index}"
        elif target is not None:
            title += ": not detected"
        ax.set_title(title, fontsize=10)
        ax.text(0.01, 0.97, rep.result.unit + ("" if rep.result.per_joint else ", scalar"), transform=ax.transAxes,
                fontsize=7, va="top", color="0.4")  # fmt: skip
        ax.tick_params(labelsize=8)
        ax.grid(True, lw=0.3, alpha=0.5)
        _include(ax, -1.0, 1.0)
        if idx % ncols == 0:
            ax.set_ylabel("(μ − center) / ε", fontsize=9)
        if idx // ncols == nrows - 1 or idx + ncols >= k:
            ax.set_xlabel("time [s]", fontsize=9)
            ax.xaxis.set_tick_params(labelbottom=True)
    grid[0, 0].set_xlim(float(tw[0]), float(tw[-1]) if tw.size > 1 else float(tw[0]) + 1.0)

    what = f"around {target.label}" if target is not None else "over the whole log (no contact, no detection)"
    title = f"{_log_name(analysis)} (robot {analysis.robot}): the monitors {what}"
    skipped = [m.name for m in analysis.monitors if m.result is None]
    if skipped:
        title += "\nnot run here: " + ", ".join(skipped)
    fig.suptitle(title, fontsize=11)
    items = [("line", color, "-", f"joint {i + 1}") for i, color in enumerate(colors)]  # one per column
    items.append(("rule", C_BAND, "--", "threshold ±ε (eq. 54)"))
    if any(r.events for r in reps):
        items.append(("line", C_DETECT, "-", "detection (delay after onset)"))
    if contacts:
        labels = all(c.profile == "label" for c in contacts)
        items.append(("span", C_CONTACT, "", "label interval" if labels else "ground-truth contact"))
    if loaded is not None:
        items.append(("line", C_TRUE, "--", f"true τ_ext,{loaded + 1} / ε_{loaded + 1} (most loaded joint)"))
    _legend(fig, items)
    return fig


def _joint_colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    palette = [cmap(i) for i in range(10) if i != 3]  # tab10 without its red: red marks detections
    return [palette[i % len(palette)] for i in range(n)]


def _loaded_joint(t: FloatArray, tau: FloatArray, t0: float, t1: float) -> int | None:
    """The joint with the largest true |tau_ext| over [t0, t1] (0-based), None if all zero."""
    sel = (t >= t0) & (t <= t1)
    if not sel.any():
        return None
    peak = np.nanmax(np.abs(tau[sel]), axis=0)
    return int(np.argmax(peak)) if np.nanmax(peak) > 0 else None


def _first_detection(rep: MonitorReport, w0: float, w1: float, t0: float) -> Any:
    """rep's first event detected in [w0, w1] (at or after the onset t0 when t0 is a number), or None."""
    after = t0 if not math.isnan(t0) else w0
    for er in rep.events:
        ev = er.event
        if w0 <= ev.t_detect_s <= w1 and ev.t_detect_s >= after - 0.002:
            return er
    return None


__all__ = [
    "PlotEvent",
    "analysis_figure",
    "comparison_figure",
    "plot_events",
    "plot_paths",
    "save_figure",
    "write_analysis_plot",
    "write_comparison_plot",
]
