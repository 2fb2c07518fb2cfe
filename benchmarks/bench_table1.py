"""The qualitative pattern of the survey's Table I (Section V) on simulated logs, as a markdown table.

Run: python benchmarks/bench_table1.py [--ideal] [--old-direct]

Logs (collide.sim, rigid Panda, seeds 7000+, never tuned on): the held-out effect mix of
bench_heldout.py (torque noise, 12 bit, 300 Hz, 1 ms delay, 20-bit encoders, 0.5 Nm link
friction, hand +10 %) unless --ideal; six 4 s sine-motion logs with two contacts each on links
3..7 (impacts and pushes), one 40 N push on link 4 with the robot at rest, one downward push on
link 4 while only joint 1 turns (orthogonal to the velocity, eq. 30), and two collision-free logs.
Every monitor runs with its defaults (causal, direct filtered as the momentum observer) and the
automatic thresholds (collide.compare.compare_monitors, as `collide compare LOG... -m NAME`).
--old-direct adds direct with the former non-causal filter (central ddq, interval mean).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from collide.compare import compare_monitors
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import load_robot
from collide.simulate import PRESETS, Effects, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_heldout import HELDOUT_EFFECTS, scenario

MONITORS = ("momentum", "direct", "velocity", "energy", "inverse-dynamics", "abs-torque", "torque-change")


def _logs(effects: Effects) -> list:  # type: ignore[type-arg]
    robot = load_robot("panda")
    recs = [simulate(scenario(seed, effects, True), robot=robot).recording for seed in range(7000, 7006)]
    recs += [simulate(scenario(seed, effects, False), robot=robot).recording for seed in (7500, 7501)]
    rest = replace(PRESETS["hit-at-rest"], effects=effects)
    orth = replace(PRESETS["orthogonal-force"], effects=effects)
    recs += [simulate(rest, seed=7600, robot=robot).recording, simulate(orth, seed=7601, robot=robot).recording]
    return recs


def _free_spread(recs: list, name: str, settings: MonitorSettings) -> str:  # type: ignore[type-arg]
    """Median over joints of the residual's standard deviation on the collision-free logs, past 0.1 s."""
    robot = load_robot("panda")
    mon = get_monitor(name)
    sds = []
    for rec in recs:
        if rec.ground_truth is not None and rec.ground_truth.contacts:
            continue
        mu = mon.run(rec, robot, settings).residual[rec.t_s >= 0.1]
        sds.append(mu.std(axis=0))
    return f"{np.median(np.concatenate(sds)):.2f}" if sds else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ideal", action="store_true", help="no effects")
    ap.add_argument("--old-direct", action="store_true", help="also direct with central ddq and the interval mean")
    args = ap.parse_args()
    start = time.perf_counter()
    recs = _logs(Effects() if args.ideal else HELDOUT_EFFECTS)
    robot = load_robot("panda")
    rows = [(n, MonitorSettings()) for n in MONITORS]
    if args.old_direct:
        rows.append(("direct", MonitorSettings(options={"ddq": "central", "direct_filter": "interval-mean"})))
    print(
        "| monitor | found | false | delay median [ms] | link right | at rest | orthogonal | free-motion std [unit] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for k, (name, settings) in enumerate(rows):
        row = compare_monitors(recs, robot, [name], settings).rows[0]
        label = name + (" (central ddq, interval mean)" if k == len(MONITORS) else "")
        s = row.score  # None without ground truth
        total = s.n_contacts if s is not None else 0
        link = "no isolation" if row.link_accuracy is None else f"{100 * row.link_accuracy:.0f} %"
        rest = f"{row.at_rest[0]}/{row.at_rest[1]}" if row.at_rest else "-"
        orth = f"{row.orthogonal[0]}/{row.orthogonal[1]}" if row.orthogonal else "-"
        delay = f"{s.delay_ms_median:.0f}" if s is not None and s.delay_ms_median is not None else "-"
        spread = _free_spread(recs, name, settings)
        print(
            f"| {label} | {s.detected if s else None}/{total} | {s.false if s else None} | {delay} | {link} | {rest} | {orth} | "
            f"{spread} {row.unit} |"
        )
    print(f"\n{len(recs)} logs, {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
