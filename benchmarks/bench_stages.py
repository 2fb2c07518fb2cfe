"""The middle of `collide analyze` stage by stage, in process (issue 16 item 2): motion phases,
the monitor pass, the automatic thresholds, detection and scoring, each run several times on
one log read once, with the min and median of wall and CPU time (time.process_time, all threads).

    python benchmarks/bench_stages.py                          # bench_replay's 600k-sample log, 5 runs
    python benchmarks/bench_stages.py --runs 9 --stages thresholds detect
    python benchmarks/bench_stages.py --log LOG.mcap

The log is bench_replay's tiled 1 kHz log (written once into --cache when missing). The last
line is a digest of what the stages computed (phases, mu, the thresholds, the events): equal
digests mean the same results bit for bit, e.g. before and after a change. On a shared machine
compare CPU times, and alternate the trees (PYTHONPATH=A/src, B/src, A, B). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from rich.console import Console
from rich.table import Table

import bench_replay as br

STAGES = ("phases", "monitors", "thresholds", "detect", "score", "analysis")


def timed(fn: Callable[[], Any], runs: int) -> tuple[Any, list[float], list[float]]:
    """(fn's last result, wall seconds, CPU seconds) of runs calls."""
    walls, cpus, out = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return out, walls, cpus


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, help="an MCAP log (default: bench_replay's 600k-sample log)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/collide-bench"), help="where bench_replay's log is")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    args = ap.parse_args()

    from collide import spill
    from collide.analysis import run_analysis, run_monitors
    from collide.detect import detect_events, score_events
    from collide.io import read_log
    from collide.monitors import MonitorSettings
    from collide.monitors.momentum import default_monitor
    from collide.phases import motion_phases
    from collide.robot import load_robot
    from collide.thresholds_file import thresholds_for

    spill.keep_heap_pages()  # as the CLI does for its process
    robot = load_robot("panda")
    path = args.log if args.log is not None else br.cached_log(args.cache, 600_000)[0]
    rec = read_log(path, joint_names=robot.joint_names)
    settings = MonitorSettings()
    name = default_monitor(rec)
    n, t_s = rec.n_samples, rec.t_s

    # each stage on the previous stages' results, computed once here
    phases = motion_phases(rec)
    run = run_monitors(rec, robot, [name], settings)[0]
    res = run.result
    assert res is not None, run.skipped
    mu = res.residual

    def thresholds() -> Any:
        return thresholds_for(None, name, mu, res.unit, res.threshold_floor, robot.effort_limit, t_s=t_s,
                              k_o=run.k_o, gaps_s=rec.gap_spans_s, phases=phases)  # fmt: skip

    th = thresholds()
    isolates = res.isolates and res.per_joint
    events = detect_events(t_s, mu, th, isolates=isolates, k_o=run.k_o, phases=phases)
    work: dict[str, Callable[[], Any]] = {
        "phases": lambda: motion_phases(rec),
        "monitors": lambda: run_monitors(rec, robot, [name], settings),
        "thresholds": thresholds,
        "detect": lambda: detect_events(t_s, mu, th, isolates=isolates, k_o=run.k_o, phases=phases),
        "score": lambda: (
            score_events(events, rec.ground_truth, t_s=t_s, thresholds=th) if rec.ground_truth is not None else None
        ),
        "analysis": lambda: run_analysis(rec, robot, [name], settings, isolate_contacts=False),
    }
    labels = {
        "phases": "motion phases (phases.motion_phases)",
        "monitors": f"monitor pass, {name} (analysis.run_monitors)",
        "thresholds": "automatic thresholds (thresholds_file.thresholds_for)",
        "detect": "events (detect.detect_events)",
        "score": "scoring (detect.score_events)",
        "analysis": "all of them (run_analysis without isolation)",
    }
    table = Table(title=f"analyze's stages in process, {n:,} samples, {args.runs} runs each", title_justify="left")
    for col in ("stage", "wall min s", "wall median s", "CPU min s", "CPU median s"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    for stage in args.stages:
        _, walls, cpus = timed(work[stage], args.runs)
        table.add_row(labels[stage], f"{min(walls):.3f}", f"{statistics.median(walls):.3f}", f"{min(cpus):.3f}",
                      f"{statistics.median(cpus):.3f}")  # fmt: skip
    console = Console(width=140)
    console.print(table)
    digest = hashlib.sha256()
    for part in (phases, np.ascontiguousarray(mu)):
        digest.update(np.asarray(part).tobytes())
    digest.update(pickle.dumps((th.values, th.center, th.phase_values, th.phase_center, th.release_band, th.source)))
    digest.update(repr(events).encode())
    console.print(
        f"log {path}; digest of phases, mu, thresholds, events: {digest.hexdigest()[:16]} ({len(events)} events)"
    )


if __name__ == "__main__":
    main()
