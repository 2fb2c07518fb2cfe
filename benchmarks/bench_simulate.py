"""Simulator speed: simulated seconds per wall-clock second, and write_log throughput.

    python benchmarks/bench_simulate.py [--duration S] [--presets a,b,...] [--robot panda,ur5,xarm7]

Prints a table; nothing is asserted. Each run is done once (the machine is shared).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from rich.console import Console
from rich.table import Table

from collide.simulate import preset, simulate, write_log

DEFAULT = "free-motion,link4-impact,hit-at-rest,multi-contact,flexible-ideal,flexible-realistic"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--presets", default=DEFAULT)
    ap.add_argument("--robot", default="panda", help="comma list of built-in robots")
    args = ap.parse_args()
    table = Table(title=f"collide simulate, {args.duration:g} s per run, 1 kHz log")
    for col in (
        "robot",
        "preset",
        "model",
        "dt int. \\[µs]",
        "sim \\[s]",
        "wall \\[s]",
        "sim s / wall s",
        "write \\[s]",
        "msg/s",
        "MB",
    ):
        table.add_column(col, justify="left" if col in ("robot", "preset", "model") else "right")
    runs = [(robot, name) for robot in args.robot.split(",") for name in args.presets.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        for robot, name in runs:
            simulate(replace(preset("free-motion", robot), duration_s=0.05))  # load the model once
            sc = replace(preset(name, robot), duration_s=args.duration)
            sc = replace(sc, contacts=tuple(c for c in sc.contacts if c.t_end_s <= args.duration))
            t0 = time.perf_counter()
            res = simulate(sc)
            t_sim = time.perf_counter() - t0
            path = Path(tmp) / f"{robot}-{name}.mcap"
            t0 = time.perf_counter()
            write_log(res, path)
            t_write = time.perf_counter() - t0
            n_msgs = res.recording.n_samples * (5 if sc.flexible else 4)
            table.add_row(
                robot,
                name,
                ("flexible" if sc.flexible else "rigid") + (" +fx" if sc.effects.active else ""),
                f"{res.internal_dt_s * 1e6:.0f}",
                f"{res.recording.duration_s:.2f}",
                f"{t_sim:.2f}",
                f"{res.recording.duration_s / t_sim:.2f}",
                f"{t_write:.2f}",
                f"{n_msgs / t_write:,.0f}",
                f"{path.stat().st_size / 1e6:.2f}",
            )
    Console().print(table)


if __name__ == "__main__":
    main()
