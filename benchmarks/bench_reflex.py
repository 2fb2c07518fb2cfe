"""The collision (reflex) level on held-out logs: Gumbel rule against 2 x the contact level (issue 13 item 7).

Run: python benchmarks/bench_reflex.py [--quick] [--no-real]

Leave-one-log-out as calibrate-threshold validates: thresholds from the collision-free samples of
the other logs (calibration.calibrate: margin 0.3, bias median, K_O 50, one level), scored on the
held-out log. The collision level either from the Gumbel fit of the free window peaks
extrapolated to an 8 h shift at risk 0.01 (the default, collide.extremes) or, as before, 2 x the
contact level (--collision-factor 2). Sets:
- held-out simulated logs (bench_heldout.py's: seeds 1000+, the issue's realistic effect mix),
  12 contact logs (24 contacts on links 3-7) and 4 collision-free logs, momentum; plus 20 more
  collision-free logs (seeds 1600+, 80 s) that are only ever held out;
- the four franka-tactile files (glove labels), link-momentum.
Printed per set and rule: the collision level (median and range over the joints), contacts whose
residual reached it (calibration.collision_reached), false reflexes (events at the collision level
that start outside every contact) on held-out collision-free time, and the largest held-out
collision-free |mu - c| as a fraction of the collision level (below 1: never reached).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from collide.calibration import Run, calibrate, collision_reached, make_run
from collide.detect import LATE_TOLERANCE_S, ONSET_TOLERANCE_S, detect_events
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import load_robot
from collide.signals import Recording
from collide.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_heldout import DATA, HELDOUT_EFFECTS, scenario


def _false_reflexes(run: Run, events: list) -> int:  # type: ignore[type-arg]
    windows = [
        (c.t_start_s - ONSET_TOLERANCE_S, c.t_end_s + LATE_TOLERANCE_S)
        for c in (run.truth.contacts if run.truth else ())
    ]
    return sum(
        1 for ev in events if ev.level == "collision" and not any(lo <= ev.t_detect_s <= hi for lo, hi in windows)
    )


def score(name: str, runs: list[Run], extra_free: list[Run], factor: float | None) -> dict[str, object]:
    """Leave-one-log-out over runs (calibrating), extra_free only ever held out (against all of runs)."""
    reached = total = false = 0
    ratio = 0.0
    levels = []
    minutes = 0.0
    for i, held in enumerate([*runs, *extra_free]):
        others = [r for k, r in enumerate(runs) if k != i]
        cal = calibrate(name, "Nm", others, margin=0.3, bias="median", collision_factor=factor)
        levels.append(cal.collision_threshold)
        th = cal.thresholds()
        events = detect_events(held.t_s, held.mu, th, isolates=False)
        false += _false_reflexes(held, events)
        got = collision_reached([held], th)
        if got is not None:
            reached += got[0]
            total += got[1]
        _, center, coll = th.levels(None)
        free = held.free
        if free.any():
            ratio = max(ratio, float(np.max(np.abs(held.mu[free] - center) / coll)))
            minutes += float(np.count_nonzero(free)) * float(held.t_s[1] - held.t_s[0]) / 60.0
    lv = np.median(np.stack(levels), axis=0)
    return {
        "level": f"{np.median(lv):.2f} ({lv.min():.2f}-{lv.max():.2f})",
        "reached": f"{reached}/{total}",
        "false": f"{false} in {minutes:.1f} min",
        "ratio": f"{ratio:.2f}",
    }


def _runs(name: str, recs: list[Recording], settings: MonitorSettings, robot: object) -> list[Run]:
    mon = get_monitor(name)
    return [
        make_run(rec, mon.run(rec, robot, settings).residual, settings.k_o, f"log{k}", phases=False)  # type: ignore[arg-type]
        for k, rec in enumerate(recs)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 contact logs, 1 free log, 4 extra free logs")
    ap.add_argument("--no-real", action="store_true")
    args = ap.parse_args()
    console = Console(width=150)
    robot = load_robot("panda")
    settings = MonitorSettings()
    n_logs, n_free, n_extra = (4, 1, 4) if args.quick else (12, 4, 20)
    start = time.perf_counter()
    recs = [simulate(scenario(s, HELDOUT_EFFECTS, True), robot=robot).recording for s in range(1000, 1000 + n_logs)]
    recs += [simulate(scenario(s, HELDOUT_EFFECTS, False), robot=robot).recording for s in range(1500, 1500 + n_free)]
    extra = [simulate(scenario(s, HELDOUT_EFFECTS, False), robot=robot).recording for s in range(1600, 1600 + n_extra)]
    sets = [
        (f"held-out sim, momentum ({n_logs} contact + {n_free} free logs, {n_extra} more free held out)", "momentum",
         _runs("momentum", recs, settings, robot), _runs("momentum", extra, settings, robot)),
    ]  # fmt: skip
    if not args.no_real:
        from collide.io import read_log

        files = sorted(DATA.glob("touch_*.csv"))
        real = [read_log(f, joint_names=robot.joint_names) for f in files]
        if real:
            sets.append(("real franka-tactile, link-momentum (4 files)", "link-momentum",
                         _runs("link-momentum", real, settings, robot), []))  # fmt: skip
    table = Table(title="collision (reflex) level by leave-one-log-out (margin 0.3, bias median, K_O 50)")
    cols = ("logs", "rule", "collision level [Nm]", "contacts reaching it", "false reflexes", "max free / level")
    for col in cols:
        table.add_column(col, justify="left" if col in ("logs", "rule") else "right")
    for what, name, runs, free in sets:
        for rule, factor in (("Gumbel, 8 h, risk 0.01", None), ("2 x contact level", 2.0)):
            s = score(name, runs, free, factor)
            table.add_row(what, rule, str(s["level"]), str(s["reached"]), str(s["false"]), str(s["ratio"]))
    console.print(table)
    console.print(f"{time.perf_counter() - start:.0f} s", highlight=False)


if __name__ == "__main__":
    main()
