"""`collide compare`: every monitor on the same logs, measured beside the survey's Tables I/II."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from collide.cli.app import app, console, handles_errors, warn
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
)
from collide.compare import Comparison, CompareRow, compare_monitors, comparison_csv_rows
from collide.errors import ConfigError
from collide.monitors import MONITORS
from collide.report import write_atomic


def _fmt(x: float | None, spec: str) -> str:
    return "–" if x is None else format(x, spec)


def _frac(x: tuple[int, int] | None) -> str:
    return "–" if x is None else f"{x[0]}/{x[1]}"


def comparison_table(c: Comparison) -> Table:
    """Rich table: one row per monitor, measured columns then the survey's rated ones."""
    logs = ", ".join(Path(p).name for p in c.logs)
    table = Table(title=f"compare on {logs} (robot {c.robot})", title_justify="left")
    columns = (
        ("monitor", "left"), ("needs", "left"), (r"µs/sample", "right"), ("det", "right"),
        ("miss", "right"), ("false", "right"), (r"delay med \[ms]", "right"), (r"delay max \[ms]", "right"),
        ("link acc", "right"), ("at rest", "right"), ("orthogonal", "right"),
        ("paper: cplx", "left"), ("mem", "left"), ("dual", "left"), ("overall", "left"),
    )  # fmt: skip
    for col, just in columns:
        table.add_column(col, justify=just)  # type: ignore[arg-type]
    for r in c.rows:
        table.add_row(*_cells(r))
    if c.ground_truth:
        table.caption = f"contact classes {c.contact_classes}"
    return table


def _cells(r: CompareRow) -> list[str]:
    p = r.rated
    paper = [p.complexity or "–", p.memory or "–", p.dual_use or "–", p.overall or "–"] if p else ["–"] * 4
    name = f"[italic]{r.name}[/] (robot)" if r.reference else r.name
    needs = ", ".join(r.needs)
    if r.skipped is not None:
        reason = r.skipped.split(" (log has ")[0]  # the full reason is in --json / --csv
        return [name, needs, f"[dim]skipped: {reason}[/]", *[""] * 8, *paper]
    link = "no isolation" if not r.isolates else _fmt(r.link_accuracy, ".0%")
    return [
        name, needs, _fmt(r.us_per_sample, ".2f"),
        _fmt(r.detected, "d"), _fmt(r.missed, "d"), _fmt(r.false, "d"),
        _fmt(r.delay_ms_median, ".1f"), _fmt(r.delay_ms_max, ".1f"),
        link if r.detected is not None else "–", _frac(r.at_rest), _frac(r.orthogonal), *paper,
    ]  # fmt: skip


def parse_options(items: list[str]) -> dict[str, object]:
    """['energy_form=kinetic', 'torque_change_cutoff_hz=0'] -> {'energy_form': 'kinetic', ...: 0.0}.

    Raises:
        ConfigError: an item without '='.
    """
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--option '{item}': expected KEY=VALUE, e.g. energy_form=kinetic")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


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
    reference: Annotated[
        Optional[list[Path]],
        typer.Option("--reference", help="Earlier run of the same trajectory, for torque-tube (repeatable)."),
    ] = None,
    option: Annotated[
        Optional[list[str]],
        typer.Option(
            "--option",
            help="Monitor option KEY=VALUE (repeatable): energy_form=kinetic, direct_filter=none, "
            "ddq=backward, torque_change_cutoff_hz=0, torque=tau_m.",
        ),
    ] = None,
    time: TimeOpt = "log",
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write the comparison as JSON here.")] = None,
    csv_out: Annotated[Optional[Path], typer.Option("--csv", help="Write one CSV row per monitor here.")] = None,
) -> None:
    """Run every monitor (or those named) on the logs: cost, delays, misses, isolation, vs Tables I/II."""
    model = build_robot(robot, urdf, package_dir)
    settings = build_settings(model, k_o, beta_method, variant, stiffness)
    bindings = parse_bindings(signal)
    if option:
        settings = replace(settings, options=parse_options(option))
    from collide.io import read_log  # imported here: io pulls in every reader

    def read(path: Path):  # type: ignore[no-untyped-def]
        rec = read_log(path, bindings=bindings or None, joint_names=model.joint_names, time_source=time)
        for w in rec.warnings:
            warn(f"{path}: {w}")
        return rec

    recordings = [read(p) for p in logs]
    if reference:
        settings = replace(settings, reference_runs=tuple(read(p) for p in reference))
    names = sorted(MONITORS) if (not monitor or "all" in monitor) else list(dict.fromkeys(monitor))
    result = compare_monitors(recordings, model, names, settings, thresholds)
    console.print(comparison_table(result))
    if json_out is not None:
        write_atomic(json_out, comparison_json(result))
    if csv_out is not None:
        write_atomic(csv_out, comparison_csv(result))
