"""`collide compare`: every monitor on the same logs, measured beside the survey's Tables I/II."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich import box
from rich.markup import escape
from rich.table import Table

from collide.cli.app import QuietOpt, VerboseOpt, app, console, detail, handles_errors, set_verbosity
from collide.cli.options import (
    BetaOpt,
    ColumnsOpt,
    JointNamesOpt,
    KoOpt,
    LockJointOpt,
    MonitorOpt,
    MotorInertiaOpt,
    OptionOpt,
    PackageDirOpt,
    ReferenceOpt,
    RobotFileOpt,
    SignalOpt,
    StiffnessOpt,
    ThresholdsOpt,
    TimeOpt,
    TorqueConstantOpt,
    UrdfOpt,
    VariantOpt,
    build_robot,
    build_settings,
    parse_bindings,
    parse_floats,
    parse_joint_names,
    parse_option_items,
    read_recording,
    read_thresholds,
    resolve_monitors,
    robot_name,
    say_model_error,
)
from collide.compare import CompareRow, Comparison, compare_monitors, comparison_csv_rows
from collide.errors import ConfigError, MonitorError
from collide.merge import MergedResults, is_result_file
from collide.outfile import check_outputs
from collide.plot import plot_paths, write_comparison_plot
from collide.report import cell, write_atomic


def _frac(x: tuple[int, int] | None) -> str:
    return "–" if x is None else f"{x[0]}/{x[1]}"


WIDE = 150  # terminal columns from which the table also lists each monitor's needs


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


def comparison_json(c: Comparison) -> str:
    """The compare --json text."""
    return json.dumps(c.as_dict(), indent=2) + "\n"


def comparison_csv(c: Comparison) -> str:
    """The compare --csv text, one row per monitor."""
    buf = io.StringIO()
    csv.writer(buf).writerows(comparison_csv_rows(c))
    return buf.getvalue()


@app.command()
@handles_errors
def compare(
    logs: Annotated[
        list[Path],
        typer.Argument(
            help="Log files (MCAP, .bag, rosbag2 folder, CSV), or analyze --json result files (.json) to "
            "merge into one table; not both in one call."
        ),
    ],
    monitor: MonitorOpt = None,
    signal: SignalOpt = None,
    thresholds: ThresholdsOpt = None,
    robot: RobotFileOpt = None,
    urdf: UrdfOpt = None,
    package_dir: PackageDirOpt = None,
    lock_joint: LockJointOpt = None,
    joint_names: JointNamesOpt = None,
    torque_constant: TorqueConstantOpt = None,
    columns: ColumnsOpt = None,
    k_o: KoOpt = None,
    beta_method: BetaOpt = None,
    variant: VariantOpt = None,
    stiffness: StiffnessOpt = None,
    reference: ReferenceOpt = None,
    option: OptionOpt = None,
    motor_inertia: MotorInertiaOpt = None,
    time: TimeOpt = "log",
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the comparison as JSON here.")] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Write one CSV row per monitor here.")] = None,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            help="Write a PNG: the monitors side by side around one event, each μ divided by its threshold "
            "(the first ground-truth contact, else the first detection of the first monitor that found any; "
            "see --plot-event).",
        ),
    ] = None,
    plot_event: Annotated[
        int,
        typer.Option("--plot-event", help="With --plot: the K-th event (1-based, counted over the logs in order)."),
    ] = 1,
    md_out: Annotated[Path | None, typer.Option("--md", help="Write the table as Markdown here.")] = None,
    quiet: QuietOpt = False,
    verbose: VerboseOpt = False,
) -> None:
    """Run every monitor (or those named) on the logs: cost, delays, misses, isolation, vs Tables I/II.

    Given analyze result files (analyze --json) instead of logs, merge them into one table per
    monitor: summed detected/missed/false, pooled delays, link accuracy, events per log.
    """
    set_verbosity(quiet, verbose)
    results = [p for p in logs if is_result_file(p)]
    if results:
        if len(results) != len(logs):
            raise ConfigError(
                "compare takes logs or analyze result files (.json), not both: run collide analyze LOG "
                "--json OUT.json on the logs first, then compare the .json files"
            )
        log_only = {"--signal": signal, "--thresholds": thresholds, "--reference": reference,
                    "--option": option, "--motor-inertia": motor_inertia, "--plot": plot}  # fmt: skip
        given = [name for name, value in log_only.items() if value]
        if given:
            raise ConfigError(f"{', '.join(given)}: for logs only; result files are merged as analyze wrote them")
        check_outputs([("--json", json_out), ("--csv", csv_out), ("--md", md_out)], results)
        merge_results(results, monitor, json_out, csv_out, md_out)
        return
    if plot is not None:
        plot_paths(plot, [])  # a bad --plot path fails before the work
    elif plot_event != 1:
        raise ConfigError("--plot-event needs --plot OUT.png")
    inputs = [*logs, *(reference or ()), *(p for p in (thresholds, urdf) if p is not None)]
    check_outputs([("--json", json_out), ("--csv", csv_out), ("--md", md_out), ("--plot", plot)], inputs)
    tfile = read_thresholds(thresholds)
    model = build_robot(robot_name(robot, urdf, tfile), urdf, package_dir, lock_joint)
    settings = build_settings(model, k_o, beta_method, variant, stiffness, tfile, parse_option_items(option),
                              motor_inertia)  # fmt: skip
    say_model_error(settings)
    bindings = parse_bindings(signal)

    recordings = [
        read_recording(
            p,
            model,
            bindings,
            time,
            parse_joint_names(joint_names),
            parse_floats(torque_constant, "--torque-constant"),
            parse_joint_names(columns, "--columns"),
        )
        for p in logs
    ]
    for rec in recordings:
        detail(f"{rec.path}: " + ", ".join(f"{k} <- {v}" for k, v in rec.sources.items()))
    if reference:
        runs = tuple(
            read_recording(
                p,
                model,
                bindings,
                time,
                parse_joint_names(joint_names),
                parse_floats(torque_constant, "--torque-constant"),
                parse_joint_names(columns, "--columns"),
            )
            for p in reference
        )
        settings = replace(settings, reference_runs=runs)
    names = resolve_monitors(monitor, "all")
    result = compare_monitors(recordings, model, names, settings, tfile, keep_analyses=plot is not None)
    console.print(comparison_table(result, console.width))
    if json_out is not None:
        write_atomic(json_out, comparison_json(result))
    if csv_out is not None:
        write_atomic(csv_out, comparison_csv(result))
    if md_out is not None:
        from collide.merge import markdown_table

        title = f"## collide compare on {', '.join(Path(p).name for p in result.logs)} (robot {result.robot})\n\n"
        write_atomic(md_out, title + markdown_table(comparison_csv_rows(result)))
    if plot is not None:
        write_comparison_plot(result.analyses, plot, event=plot_event)
    ran = [r for r in result.rows if not r.reference]
    if ran and all(r.skipped is not None for r in ran):  # as analyze: nothing measured is a failure
        from collide.batch import no_monitor_ran

        raise MonitorError(no_monitor_ran([(r.name, r.skipped or "") for r in ran]))


def merge_results(paths: list[Path], monitor: list[str] | None, json_out: Path | None,
                  csv_out: Path | None, md_out: Path | None) -> None:  # fmt: skip
    """compare on result files: merge them (collide.merge), print the table, write the exports."""
    from collide.merge import merge_files, merged_csv, merged_json, merged_markdown

    names = None if not monitor or "all" in monitor else list(dict.fromkeys(monitor))
    merged = merge_files(paths, names)
    detail(f"merged {len(merged.per_log)} (log, monitor) results of {len(merged.logs)} logs "
           f"from {len(merged.sources)} files")  # fmt: skip
    console.print(merged_table(merged))
    for out, text in ((json_out, merged_json), (csv_out, merged_csv), (md_out, merged_markdown)):
        if out is not None:
            write_atomic(out, text(merged))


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
