"""`collide analyze`: when the robot was hit, on which link, where and how hard."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from collide.analysis import Analysis, run_analysis
from collide.cli.app import app, console, handles_errors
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
    resolve_monitors,
)
from collide.monitors.momentum import default_monitor
from collide.report import (
    analyses_csv,
    analyses_json,
    contacts_table,
    events_table,
    score_table,
    tracks_csv,
    write_atomic,
)


@app.command()
@handles_errors
def analyze(
    logs: Annotated[list[Path], typer.Argument(help="Log files (MCAP, .bag, rosbag2 folder, CSV).")],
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
) -> None:
    """Detect, isolate and (with ground truth) score collisions in each log."""
    model = build_robot(robot, urdf, package_dir)
    settings = build_settings(model, k_o, beta_method, variant, stiffness)
    bindings = parse_bindings(signal)
    analyses: list[Analysis] = []
    for path in logs:
        rec = read_recording(path, model, bindings, time)
        names = resolve_monitors(monitor, default_monitor(rec))
        analysis = run_analysis(rec, model, names, settings, thresholds, tcp_frame=tcp)
        analyses.append(analysis)
        console.print(events_table(analysis))
        for extra in (contacts_table(analysis), score_table(analysis)):
            if extra is not None:
                console.print(extra)
    if json_out is not None:
        write_atomic(json_out, analyses_json(analyses))
    if csv_out is not None:
        write_atomic(csv_out, analyses_csv(analyses))
    if track_csv is not None:
        write_atomic(track_csv, tracks_csv(analyses))
