"""`collide calibrate-threshold`: per-joint thresholds from collision-free motion (eq. 54)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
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
    TimeOpt,
    UrdfOpt,
    VariantOpt,
    build_robot,
    build_settings,
    parse_bindings,
    read_recording,
    resolve_monitors,
)
from collide.analysis import REFERENCE
from collide.detect import calibrate_thresholds, contact_free_mask, format_thresholds_toml
from collide.errors import ConfigError
from collide.monitors import get_monitor
from collide.monitors.momentum import default_monitor
from collide.report import write_atomic


@app.command("calibrate-threshold")
@handles_errors
def calibrate_threshold(
    logs: Annotated[list[Path], typer.Argument(help="Collision-free logs of representative motion.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="TOML file to write.")] = Path("thresholds.toml"),
    margin: Annotated[
        float, typer.Option("--margin", help="epsilon_safe added to mu_max, in the residual's units.")
    ] = 0.5,
    monitor: MonitorOpt = None,
    signal: SignalOpt = None,
    robot: RobotOpt = "panda",
    urdf: UrdfOpt = None,
    package_dir: PackageDirOpt = None,
    k_o: KoOpt = 50.0,
    beta_method: BetaOpt = "rnea",
    variant: VariantOpt = "raw",
    stiffness: StiffnessOpt = None,
    time: TimeOpt = "log",
) -> None:
    """Write thresholds = max |mu| over the logs + margin, per monitor and joint (eq. 54)."""
    if not 0 <= margin < math.inf:
        raise ConfigError(f"--margin {margin}: must be a finite number >= 0")
    model = build_robot(robot, urdf, package_dir)
    settings = build_settings(model, k_o, beta_method, variant, stiffness)
    bindings = parse_bindings(signal)
    mus: dict[str, list[np.ndarray]] = {}
    units: dict[str, str] = {}
    names: list[str] = []
    for path in logs:
        rec = read_recording(path, model, bindings, time)
        names = names or resolve_monitors(monitor, default_monitor(rec))
        keep = contact_free_mask(rec, settings.k_o)
        if not keep.all():
            warn(
                f"{path}: has {len(rec.ground_truth.contacts) if rec.ground_truth else 0} labelled "
                f"contacts; calibrating on the {keep.mean():.0%} of samples outside them"
            )
        if rec.has(REFERENCE):  # the robot's own estimate, thresholded alike for a fair comparison
            mus.setdefault(REFERENCE, []).append(rec[REFERENCE][keep])
            units[REFERENCE] = "Nm"
        for name in names:
            mon = get_monitor(name)
            reason = mon.missing(rec, settings)
            if reason is not None:
                warn(f"{path}: monitor '{name}' skipped: {reason}")
                continue
            result = mon.run(rec, model, settings)
            mus.setdefault(name, []).append(result.residual[keep])
            units[name] = result.unit
    if not mus:
        raise ConfigError("no monitor could run on these logs; check --signal and --monitor")
    entries = {}
    table = Table(title=f"thresholds (eq. 54), margin {margin:g}", title_justify="left")
    table.add_column("monitor")
    table.add_column("threshold per joint")
    for name, arrays in mus.items():
        mu_max, eps = calibrate_thresholds(arrays, margin)
        entries[name] = (mu_max, eps, margin, units[name])
        table.add_row(name, "  ".join(f"{v:.2f}" for v in eps) + f" {units[name]}")
    write_atomic(out, format_thresholds_toml(model.name, entries, [str(p) for p in logs]))
    console.print(table)
    console.print(f"wrote {out}")
