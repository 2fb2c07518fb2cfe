"""End-to-end cost of `collide analyze`: read, monitor, detect, isolate, per stage, and peak memory.

Run: python benchmarks/bench_analyze.py [SECONDS]   (default 30 s of simulated 1 kHz log)
The log is simulated once into a temporary folder (sine motion with a hit every 2 s).
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from collide.analysis import run_analysis
from collide.io import read_log
from collide.monitors import MonitorSettings
from collide.robot import load_robot
from collide.simulate import PRESETS, ContactSpec, simulate, write_log


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    base = PRESETS["sine-free"]
    hits = tuple(
        ContactSpec(link=4 + (k % 4), peak_force_n=40.0, t_start_s=1.0 + 2.0 * k, duration_s=0.05, profile="half-sine")
        for k in range(int((seconds - 1.0) // 2.0))
    )
    scenario = type(base)(**{**base.__dict__, "duration_s": seconds, "contacts": hits, "name": "bench"})
    robot = load_robot("panda")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        write_log(simulate(scenario), path)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        rec = read_log(path, joint_names=robot.joint_names)
        t_read = time.perf_counter() - t0
        rows = []
        for isolate in (False, True):
            t0 = time.perf_counter()
            a = run_analysis(rec, robot, ["momentum"], MonitorSettings(), isolate_contacts=isolate)
            rows.append((isolate, time.perf_counter() - t0, a))
    n = rec.n_samples
    table = Table(
        title=f"collide analyze, {seconds:g} s at 1 kHz ({n} samples, {len(hits)} hits)", title_justify="left"
    )
    for col in ("stage", "s", "µs/sample"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    table.add_row("(simulate + write, not part of analyze)", f"{t_sim:.2f}", "")
    table.add_row("read_log (MCAP, 3 topics + ground truth)", f"{t_read:.3f}", f"{t_read / n * 1e6:.2f}")
    for isolate, dt, a in rows:
        m = a.monitors[0]
        what = "momentum + detect + score" + (" + isolate each event" if isolate else "")
        table.add_row(f"{what} ({len(m.events)} events)", f"{dt:.3f}", f"{dt / n * 1e6:.2f}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    Console().print(table)
    Console().print(f"peak resident memory of this process: {peak_mb:.0f} MB")
    score = rows[-1][2].monitors[0].score
    if score is not None:
        Console().print(
            f"detected {score.detected}/{score.detected + score.missed}, false {score.false}, "
            f"link right {score.link_correct}/{score.link_total}"
        )


if __name__ == "__main__":
    main()
