"""`collide info LOG`: topics, rates, span, the signals collide finds and how, joints, gaps."""

from __future__ import annotations

import time as clock
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from collide.cli.app import QuietOpt, VerboseOpt, app, console, detail, handles_errors, plain, set_verbosity, warn
from collide.cli.options import ColumnsOpt, SignalOpt, TimeOpt, parse_bindings, parse_joint_names


def _stamp(ns: int | None, t0: int | None) -> str:
    if ns is None or t0 is None:
        return "-"
    return f"{(ns - t0) * 1e-9:.3f}"


@app.command()
@handles_errors
def info(
    log: Annotated[Path, typer.Argument(help="Log file (MCAP, .bag, rosbag2 folder, CSV).")],
    signal: SignalOpt = None,
    time: TimeOpt = "log",
    columns: ColumnsOpt = None,
    quiet: QuietOpt = False,
    verbose: VerboseOpt = False,
) -> None:
    """Show what a log holds and which signals collide reads from it."""
    from collide.io import inspect_log

    set_verbosity(quiet, verbose)
    start = clock.perf_counter()
    li = inspect_log(
        log,
        bindings=parse_bindings(signal) or None,
        time_source=time,
        table_columns=parse_joint_names(columns, "--columns"),
    )
    detail(f"inspected {li.path} in {clock.perf_counter() - start:.3f} s")
    for name, record in (li.metadata or {}).items():
        detail(f"metadata '{name}': " + ", ".join(f"{k}={v}" for k, v in record.items()))
    console.print(f"[bold]{plain(li.path)}[/]  ({plain(li.format)}, {li.duration_s:.3f} s)", highlight=False)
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
    console.print(table)
    if li.signals:
        st = Table(title=f"signals (clock {li.clock_rate_hz:.1f} Hz, {li.n_samples} samples, {li.time_source} time)")
        st.add_column("signal")
        st.add_column("source")
        st.add_column("how")
        for s in li.signals:
            st.add_row(plain(s.signal), plain(s.path), plain(s.how + (f" ({s.detail})" if s.detail else "")))
        console.print(st)
        console.print(f"joints: {plain(', '.join(map(str, li.joint_names)))}", highlight=False)
    if li.n_contacts is not None:
        console.print(f"ground truth: {li.n_contacts} contacts", highlight=False)
    for g in li.gaps:
        console.print(f"gap: {plain(g)}", highlight=False)
    for w in li.warnings:
        warn(w)
    if li.read_error:
        warn(f"signals not readable: {li.read_error}")
