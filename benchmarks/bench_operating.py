"""The operating point (K_O, margin) chosen by leave-one-log-out, and the levels per motion phase.

Run: python benchmarks/bench_operating.py [--monitor momentum [--monitor energy ...]] [--quick] [--no-real]

What calibrate-threshold does on labelled logs (collide.operating.choose_operating_point over
K_O_GRID x ROC_MARGINS, budget 0.3 false/min), on two sets:
- held-out simulated logs: bench_heldout.py's held-out set (seeds 1000+, the issue's realistic
  effect mix: noise, 12 bit, 300 Hz, 1 ms delay, 20-bit encoders, 0.5 Nm Coulomb friction, hand
  +10 %), 12 logs with two contacts each on links 3..7 and 4 collision-free logs, rigid Panda,
  ground truth as labels;
- the four real franka-tactile files (glove labels), link-momentum.
Each set: the grid scored by leave-one-log-out, the choice, and what the choice gives held out
(detection with an alarm of its own, false events per minute of contact-free time, median
delay), with the levels per motion phase (--phases) and with one level (the default).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from collide.calibration import ROC_MARGINS, Run, holdout, make_run, roc
from collide.monitors import MonitorSettings, get_monitor
from collide.operating import FIRST_ORDER_OBSERVERS, K_O_GRID, GridChoice, choose_operating_point, regain
from collide.phases import motion_phases
from collide.robot import load_robot
from collide.signals import Recording
from collide.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_heldout import DATA, HELDOUT_EFFECTS, scenario


def grid(name: str, recs: list[Recording], mus: list, labels: list[str], phases: bool) -> GridChoice:  # type: ignore[type-arg]
    rows = {}
    phase_of = [motion_phases(rec) if phases else None for rec in recs]  # classified once per log
    for k in K_O_GRID:
        runs: list[Run] = [
            make_run(rec, regain(mu, rec.dt_s, 50.0, k, rec.restart_indices), k, label, phases=False, phase=ph)
            for rec, mu, label, ph in zip(recs, mus, labels, phase_of)
        ]
        rows[k] = roc(holdout(name, "Nm", runs, ROC_MARGINS, 0.0, "median", phases))
    return choose_operating_point(rows, 0.3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--monitor",
        action="append",
        help="first-order observer(s) on the simulated set (repeatable; default momentum): "
        "each gets its own K_O (operating.choose_per_monitor, as calibrate-threshold -m A -m B)",
    )
    ap.add_argument("--quick", action="store_true", help="4 contact logs and 1 free log")
    ap.add_argument("--no-real", action="store_true")
    args = ap.parse_args()
    console = Console(width=150)
    robot = load_robot("panda")
    settings = MonitorSettings()
    n_logs, n_free = (4, 1) if args.quick else (12, 4)
    start = time.perf_counter()
    sets = []
    recs = [simulate(scenario(s, HELDOUT_EFFECTS, True), robot=robot).recording for s in range(1000, 1000 + n_logs)]
    recs += [simulate(scenario(s, HELDOUT_EFFECTS, False), robot=robot).recording for s in range(1500, 1500 + n_free)]
    labels = [f"sim-{k}" for k in range(len(recs))]
    for name in args.monitor or ["momentum"]:
        if name not in FIRST_ORDER_OBSERVERS:
            ap.error(f"--monitor {name}: the grid here uses regain, for the first-order observers only")
        mus = [get_monitor(name).run(r, robot, settings).residual for r in recs]
        sets.append((f"held-out sim, {name} ({n_logs} contact + {n_free} free logs)", name, recs, mus, labels))
    if not args.no_real:
        from collide.io import read_log

        files = sorted(DATA.glob("touch_*.csv"))
        real = [read_log(f, joint_names=robot.joint_names) for f in files]
        lm = get_monitor("link-momentum")
        sets.append(("real franka-tactile, link-momentum (4 files)", "link-momentum", real,
                     [lm.run(r, robot, settings).residual for r in real], [f.name for f in files]))  # fmt: skip
    table = Table(title="operating point by leave-one-log-out (budget 0.3 false/min), and what it gives held out")
    cols = ("logs", "levels", "K_O", "margin", "robust", "found (own alarm)", "false/min", "median delay [ms]",
            "at the first monitor's K_O")  # fmt: skip
    for col in cols:
        table.add_column(col, justify="left" if col in ("logs", "levels") else "right")
    first: dict[tuple[bool, bool], float] = {}  # (simulated, phases) -> the first monitor's K_O there
    for what, name, rs, ms, ls in sets:
        for phases in (True, False):
            c = grid(name, rs, ms, ls, phases)
            p = c.chosen.roc.score
            key = (what.startswith("held-out sim"), phases)
            shared = ""
            if key in first:  # what one K_O for every monitor (the first one's) would have given this one
                k = first[key]
                best = max((q for q in c.points if q.k_o == k and q.fp_per_min <= 0.3),
                           key=lambda q: q.roc.score.alarms, default=None)  # fmt: skip
                shared = f"K_O {k:g}: " + (f"{best.roc.score.alarms}/{p.n_contacts}" if best else "none in budget")
            first.setdefault(key, c.k_o)
            table.add_row(
                what, "per phase" if phases else "one level", f"{c.k_o:g}", f"{c.margin:g}",
                "yes" if c.robust else "no",
                f"{p.alarms}/{p.n_contacts} ({100 * p.alarms / max(p.n_contacts, 1):.1f} %)",
                f"{p.false} in {p.free_min or 0.0:.2f} min ({(p.false_per_min or 0.0):.2f})",
                f"{p.alarm_delay_ms_median:.0f}" if p.alarm_delay_ms_median is not None else "-", shared,
            )  # fmt: skip
    console.print(table)
    console.print(f"{time.perf_counter() - start:.0f} s", highlight=False)


if __name__ == "__main__":
    main()
