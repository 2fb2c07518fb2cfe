"""`collide analyze`: when the robot was hit, on which link, where and how hard."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from collide.analysis import Analysis
from collide.batch import AnalysisJob, LogOutcome, analyze_logs, analyze_recording, expand_logs
from collide.cli.app import app, console, err_console, handles_errors, warn
from collide.cli.options import (
    BetaOpt,
    KoOpt,
    MonitorOpt,
    PackageDirOpt,
    RobotOpt,
    SignalOpt,
    StiffnessOpt,
    ThresholdsOpt,
    TimeOpt,
    UrdfOpt,
    VariantOpt,
    build_robot,
    build_settings,
    parse_bindings,
    read_recording,
)
from collide.report import (
    analyses_csv,
    analyses_json,
    contacts_table,
    events_table,
    score_table,
    short_names,
    summary_table,
    tracks_csv,
    write_atomic,
)
from collide.robot import RobotModel


@app.command()
@handles_errors
def analyze(
    logs: Annotated[
        list[Path],
        typer.Argument(
            help="Logs (MCAP, .bag, rosbag2 folder, CSV), folders searched for them, or quoted globs "
            "('logs/*.mcap', 'logs/**/*.bag')."
        ),
    ],
    monitor: MonitorOpt = None,
    signal: SignalOpt = None,
    thresholds: ThresholdsOpt = None,
    robot: RobotOpt = "panda",
    urdf: UrdfOpt = None,
    package_dir: PackageDirOpt = None,
    k_o: KoOpt = 50.0,
    beta_method: BetaOpt = "rnea",
    variant: VariantOpt = "raw",
    stiffness: StiffnessOpt = None,
    tcp: Annotated[
        Optional[str], typer.Option("--tcp", help="Frame of a task contact (J_c = J_TCP, eq. 65).")
    ] = None,
    time: TimeOpt = "log",
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write the JSON report here.")] = None,
    csv_out: Annotated[Optional[Path], typer.Option("--csv", help="Write one CSV row per event here.")] = None,
    track_csv: Annotated[
        Optional[Path],
        typer.Option("--track-csv", help="Write the contact point and force over each event, per sample."),
    ] = None,
    jobs: Annotated[
        int, typer.Option("--jobs", "-j", help="Worker processes for several logs (0: one per CPU).")
    ] = 1,
    details: Annotated[
        bool, typer.Option("--details", help="With several logs, print each log's tables after the summary.")
    ] = False,
) -> None:
    """Detect, isolate and (with ground truth) score collisions in each log."""
    paths = expand_logs(logs)
    model = build_robot(robot, urdf, package_dir)
    job = AnalysisJob(
        robot=robot, urdf=urdf, package_dirs=tuple(package_dir or ()),
        monitors=tuple(monitor) if monitor else None,
        settings=build_settings(model, k_o, beta_method, variant, stiffness),
        bindings=parse_bindings(signal), time_source=time, thresholds=thresholds, tcp_frame=tcp,
    )  # fmt: skip
    failed: list[tuple[str, str]] = []
    if len(paths) == 1:  # one log: its tables; an error stops the command
        rec = read_recording(paths[0], model, job.bindings, time)
        analyses = [analyze_recording(rec, model, job)]
        print_details(analyses[0])
    else:
        job.check()  # an unknown monitor or a bad thresholds file: one error, not one per log
        outcomes = run_batch(paths, job, jobs, model)
        analyses = [o.analysis for o in outcomes if o.analysis is not None]
        failed = [(str(o.path), o.error) for o in outcomes if o.error is not None]
        console.print(summary_table(analyses, failed))
        if details:
            for a in analyses:
                print_details(a)
    several = len(paths) > 1
    if json_out is not None:
        write_atomic(json_out, analyses_json(analyses, failed, several=several))
    if csv_out is not None:
        write_atomic(csv_out, analyses_csv(analyses))
    if track_csv is not None:
        write_atomic(track_csv, tracks_csv(analyses))
    if failed:
        raise typer.Exit(1)


def print_details(a: Analysis) -> None:
    """One log's tables: events, contact point and force, score against ground truth."""
    console.print(events_table(a))
    for extra in (contacts_table(a), score_table(a)):
        if extra is not None:
            console.print(extra)


def run_batch(paths: list[Path], job: AnalysisJob, jobs: int, model: RobotModel) -> list[LogOutcome]:
    """analyze_logs with a transient progress bar on a terminal's stderr; warnings and errors as they come."""
    names = short_names([str(p) for p in paths])
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err_console, transient=True, disable=not err_console.is_terminal) as bar:
        task = bar.add_task(f"analysing {len(paths)} logs", total=len(paths))

        def on_result(i: int, outcome: LogOutcome) -> None:
            for w in outcome.warnings:
                warn(w)
            if outcome.error is not None:
                err_console.print(f"[bold red]error:[/] {escape(outcome.error)}", highlight=False, soft_wrap=True)
            bar.update(task, advance=1, description=f"analysed {names[i]}")

        return analyze_logs(paths, job, jobs, model=model, on_result=on_result)
