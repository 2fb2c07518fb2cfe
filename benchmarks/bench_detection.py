"""Detection accuracy per simulated scenario: delay, lag, misses, false events, isolated link.

Run: python benchmarks/bench_detection.py [--seeds K] [--monitor NAME]
Simulates every preset of `collide simulate` (K seeds each, default 1), runs the default observer
(momentum for rigid logs, link-momentum for flexible ones) with the automatic thresholds, and,
for the realistic presets, also with thresholds calibrated (eq. 54, margin 0.5) on the
collision-free preset of the same model and effects (other seeds).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from rich.console import Console
from rich.table import Table

from collide.analysis import run_analysis
from collide.detect import Thresholds, calibrate_thresholds, detect_events, score_events
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.momentum import default_monitor
from collide.robot import load_robot
from collide.simulate import PRESETS, simulate

FREE_OF = {"realistic-impact": "realistic-free", "flexible-realistic": "flexible-free"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--monitor", default=None)
    args = ap.parse_args()
    robot = load_robot("panda")
    settings = MonitorSettings()
    table = Table(title=f"detection per scenario ({args.seeds} seed(s) each, K_O = 50 s⁻¹, 1 kHz)",
                  title_justify="left")  # fmt: skip
    for col in ("scenario", "monitor", "thresholds", "contacts", "found", "false",
                "delay med/max [ms]", "lag med [ms]", "link ok"):  # fmt: skip
        table.add_column(col, justify="left" if col in ("scenario", "monitor", "thresholds") else "right", no_wrap=True)
    for name, preset in PRESETS.items():
        recs = [simulate(dataclasses.replace(preset, seed=s)).recording for s in range(args.seeds)]
        monitor = args.monitor or default_monitor(recs[0])
        variants = [("auto", None)]
        if name in FREE_OF:
            free = [simulate(dataclasses.replace(PRESETS[FREE_OF[name]], seed=100 + s)).recording
                    for s in range(max(2, args.seeds))]  # fmt: skip
            mus = [get_monitor(monitor).run(r, robot, settings).residual for r in free]
            _, eps = calibrate_thresholds(mus, 0.5)
            variants.append((f"eq. 54 on {FREE_OF[name]}", Thresholds(eps, "calibrated")))
        for label, th in variants:
            totals = dict(contacts=0, found=0, false=0, link=0, link_total=0)
            delays: list[float] = []
            lags: list[float] = []
            for rec in recs:
                if th is None:
                    m = run_analysis(rec, robot, [monitor], settings, isolate_contacts=False).monitors[0]
                    score = m.score
                else:
                    mu = get_monitor(monitor).run(rec, robot, settings).residual
                    events = detect_events(rec.t_s, mu, th)
                    score = score_events(events, rec.ground_truth, t_s=rec.t_s, thresholds=th)
                assert score is not None
                totals["contacts"] += len(score.contacts)
                totals["found"] += score.detected
                totals["false"] += score.false
                totals["link"] += score.link_correct
                totals["link_total"] += score.link_total
                delays += list(score.delays_s)
                lags += list(score.lags_s)
            fmt = lambda xs, f: f"{f(xs) * 1e3:.0f}" if xs else "–"  # noqa: E731
            table.add_row(
                name, monitor, label, str(totals["contacts"]), str(totals["found"]), str(totals["false"]),
                f"{fmt(delays, np.median)} / {fmt(delays, np.max)}", fmt(lags, np.median),
                f"{totals['link']}/{totals['link_total']}" if totals["link_total"] else "–",
            )  # fmt: skip
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
