"""Held-out accuracy: simulated logs with the Section VII-B effects, and the four real Franka files.

Run: python benchmarks/bench_heldout.py [--set heldout|tuning] [--monitor momentum] [--quick]
     python benchmarks/bench_heldout.py --payload-table [--quick]

Simulated part (collide.sim, rigid Panda, analyze's pipeline: collide.analysis.run_analysis with
no thresholds file, i.e. the automatic rule, as `collide analyze LOG --monitor momentum`):
- contact logs: 4 s of sine motion (random amplitudes and frequencies per log) with two contacts
  each on a random link 3..7, a 40-60 ms half-sine impact or a 0.3-0.6 s push, 25-60 N;
- collision-free logs of the same kind of motion;
- effects (the issue's realistic mix): torque noise, 12-bit torque over the effort limit, 300 Hz
  low-pass and 1 ms delay, 20-bit encoders with differentiated velocity, +-0.5 Nm link Coulomb
  friction, the hand 10 % heavier than the model. The held-out set uses seeds 1000+ and exactly
  that mix; the tuning set (for development only) uses seeds 1..99 and a neighbouring mix
  (0.25 Nm noise, 250 Hz, 0.4 Nm friction, hand +15 %).
- the same contact logs without effects ("ideal") give the delay the effects must not worsen.

Real part (../shared/datasets/franka-tactile, skipped when absent): link-momentum, leave-one-log-out
as calibrate-threshold validates (calibration.holdout: thresholds from the label==0 samples of
three files, margin 0.3 Nm, bias median, scored on the fourth).

--payload-table (issue 13 item 4, docs/calibration.md): logs with a wrong hand mass (+10 %, +30 %,
+0.5 kg at the hand), the held-out effects otherwise, seeds 2000+ (never tuned on): thresholds
calibrated on 3 free logs as calibrate-threshold does (momentum, bias median, margin 0.3), without
and with --payload --static-offset (and with --friction), then scored on 6 contact logs (12
contacts, links 3-7) and 2 free logs.

Printed: the issue's aims table (detection, isolated link, false events, median delay) and the
contact point / force direction errors of the settled estimates (link frame, against the truth).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from collide.analysis import run_analysis
from collide.calibration import holdout, make_run
from collide.detect import ONSET_TOLERANCE_S
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import RobotModel, load_robot
from collide.scoring import Score
from collide.signals import Contact
from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile"
LATE_S = 0.1

HELDOUT_EFFECTS = Effects(
    encoder_increments=2**20,  # 20-bit at the link (gear 1)
    gear_ratio=1.0,
    torque_noise_nm=0.3,
    torque_bits=12,
    filter_hz=300.0,
    delay_s=1e-3,
    link_friction_nm=0.5,
    ee_mass_factor=1.1,
)
TUNING_EFFECTS = Effects(
    encoder_increments=2**20,
    gear_ratio=1.0,
    torque_noise_nm=0.25,
    torque_bits=12,
    filter_hz=250.0,
    delay_s=1e-3,
    link_friction_nm=0.4,
    ee_mass_factor=1.15,
)


def scenario(seed: int, effects: Effects, contacts: bool) -> Scenario:
    """One 4 s log of sine motion; with contacts, two on random links 3..7 (seeded)."""
    rng = np.random.default_rng(seed)
    amp = tuple(float(a) for a in rng.uniform(0.1, 0.35, 7))
    freq = tuple(float(f) for f in rng.uniform(0.15, 0.35, 7))
    specs: list[ContactSpec] = []
    if contacts:
        for t_lo in (1.0, 2.5):
            link = int(rng.integers(3, 8))
            force = float(rng.uniform(25.0, 60.0))
            t0 = float(t_lo + rng.uniform(0.0, 0.4))
            if rng.random() < 0.5:
                specs.append(ContactSpec(link, force, t0, float(rng.uniform(0.04, 0.06)), "half-sine"))
            else:
                specs.append(ContactSpec(link, force, t0, float(rng.uniform(0.3, 0.6)), "ramp-hold-release"))
    return Scenario(
        name=f"heldout-{seed}",
        duration_s=4.0,
        trajectory=Trajectory(kind="sine", amplitude=amp, frequency_hz=freq, t0_s=0.0),
        contacts=tuple(specs),
        effects=effects,
        seed=seed,
    )


@dataclass
class Tally:
    contacts: int = 0
    detected: int = 0
    link_total: int = 0
    link_correct: int = 0
    false_contact_logs: int = 0
    false_free_logs: int = 0
    free_logs: int = 0
    delays_impact: list[float] = field(default_factory=list)
    delays_all: list[float] = field(default_factory=list)
    with_point: int = 0
    point_err: list[float] = field(default_factory=list)
    force_err: list[float] = field(default_factory=list)
    distal: int = 0  # detected, link right, on link 6 or 7
    distal_point: int = 0
    distal_point_err: list[float] = field(default_factory=list)
    distal_force_err: list[float] = field(default_factory=list)
    wrong_links: list[str] = field(default_factory=list)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _matching_event(events: tuple, c: Contact):  # type: ignore[no-untyped-def]
    lo, hi = c.t_start_s - ONSET_TOLERANCE_S, c.t_end_s + LATE_S
    return next((e for e in events if lo <= e.event.t_detect_s <= hi), None)


def score_sim(robot: RobotModel, monitor: str, seeds: list[int], free_seeds: list[int], effects: Effects) -> Tally:
    tally = Tally()
    settings = MonitorSettings()
    for seed, has_contacts in [(s, True) for s in seeds] + [(s, False) for s in free_seeds]:
        rec = simulate(scenario(seed, effects, has_contacts), robot=robot).recording
        rep = run_analysis(rec, robot, [monitor], settings).monitors[0]
        assert rep.score is not None
        if not has_contacts:
            tally.free_logs += 1
            tally.false_free_logs += rep.score.false
            continue
        tally.false_contact_logs += rep.score.false
        for cs in rep.score.contacts:
            c = cs.contact
            tally.contacts += 1
            if not cs.detected:
                continue
            tally.detected += 1
            if cs.delay_s is not None:
                tally.delays_all.append(cs.delay_s)
                if c.profile == "half-sine":
                    tally.delays_impact.append(cs.delay_s)
            if cs.link_correct is not None:
                tally.link_total += 1
                tally.link_correct += int(cs.link_correct)
                if not cs.link_correct:
                    tally.wrong_links.append(f"{c.link_index}->{cs.link_index}")
            if not cs.link_correct:
                continue
            ev = _matching_event(rep.events, c)
            est = ev.contact.settled if ev is not None and ev.contact is not None else None
            distal = c.link_index >= 6
            tally.distal += int(distal)
            if est is None or est.contact_point_link_m is None:
                continue
            tally.with_point += 1
            err = float(np.linalg.norm(est.contact_point_link_m - np.asarray(c.point_link_m)))
            tally.point_err.append(err)
            ferr = _angle_deg(est.force_world_n, np.asarray(c.force_world_n)) if est.force_world_n is not None else None
            if ferr is not None:
                tally.force_err.append(ferr)
            if distal:
                tally.distal_point += 1
                tally.distal_point_err.append(err)
                if ferr is not None:
                    tally.distal_force_err.append(ferr)
    return tally


@dataclass
class RealScore:
    """The real files' scores (pooled by collide.scoring.Score.pooled) and their events."""

    scores: list[Score] = field(default_factory=list)
    events: int = 0

    def add(self, score: Score, events: int) -> None:
        self.scores.append(score)
        self.events += events

    @property
    def total(self) -> Score:
        return Score.pooled(self.scores)


def score_real(robot: RobotModel, monitor: str = "link-momentum") -> tuple[RealScore, RealScore] | None:
    """(leave-one-log-out with calibrated thresholds, the automatic rule on each file alone)."""
    from collide.io import read_log

    files = sorted(DATA.glob("touch_*.csv"))
    if not files:
        return None
    settings = MonitorSettings()
    runs = []
    mon = get_monitor(monitor)
    unit = "Nm"
    auto = RealScore()
    for f in files:
        rec = read_log(f, joint_names=robot.joint_names)
        result = mon.run(rec, robot, settings)
        unit = result.unit
        runs.append(make_run(rec, result.residual, settings.k_o, f.name))
        rep = run_analysis(rec, robot, [monitor], settings, isolate_contacts=False, include_reference=False)
        m = rep.monitors[0]
        assert m.score is not None
        auto.add(m.score, len(m.events))
    lolo = RealScore()
    for h in holdout(monitor, unit, runs, margins=(0.3,), bias="median"):
        if h.truth:
            lolo.add(h.score, h.events)
    return lolo, auto


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.0f} % ({a}/{b})" if b else "-"


def _med(x: list[float], scale: float = 1.0, fmt: str = ".0f") -> str:
    return f"{np.median(x) * scale:{fmt}}" if x else "-"


VARIANTS = (
    ("none", False, False),
    ("--payload --static-offset", True, False),
    ("--friction", False, True),
    ("--friction --payload --static-offset", True, True),
)


def calibrated_settings(robot: RobotModel, recs: list, model_error: bool, friction: bool) -> tuple:  # type: ignore[type-arg]
    """As calibrate-threshold LOGS [--payload --static-offset] [--friction]: (settings, ThresholdsFile, note)."""
    from collide.analysis import run_monitors
    from collide.calibration import calibrate, thresholds_file
    from collide.payload import identify_model_error

    found = identify_model_error(recs, robot, MonitorSettings(), model_error, friction, model_error)
    settings = found.settings
    note = ""
    if found.payload is not None:
        note = f"{settings.payload.mass:+.3f} kg" if settings.payload is not None else "none"
    if found.offset is not None:
        note += f", offset {settings.static_offset.basis if settings.static_offset is not None else 'none'}"
    runs = [
        make_run(rec, run_monitors(rec, robot, ["momentum"], settings)[0].result.residual, settings.k_o, f"cal{k}")
        for k, rec in enumerate(recs)
    ]
    cal = calibrate("momentum", "Nm", runs, margin=0.3, bias="median")
    return settings, thresholds_file(robot.name, [cal], {"k_o": settings.k_o}), note


def payload_table(robot: RobotModel, quick: bool, console: Console) -> None:
    """Thresholds, detection, link accuracy and false events with a wrong hand mass, without and with identification."""
    from dataclasses import replace

    from collide.sim.dynamics import end_effector_inertia

    hand = end_effector_inertia(robot).mass
    cases = (("hand +10 %", 1.1), ("hand +30 %", 1.3), ("+0.5 kg at the hand", 1.0 + 0.5 / hand))
    n_cal, n_contact, n_free = (2, 2, 1) if quick else (3, 6, 2)
    rows: list[tuple[str, ...]] = []
    table = Table(title="wrong hand mass: thresholds and detection without and with the identification (momentum)")
    for col in ("hand", "calibrate-threshold", "payload found", "threshold per joint [Nm]", "mean change",
                "detection", "isolated link", "false events", "median delay [ms]"):  # fmt: skip
        table.add_column(col, justify="right")
    for label, factor in cases:
        eff = replace(HELDOUT_EFFECTS, ee_mass_factor=factor)
        cal_recs = [simulate(scenario(s, eff, False), robot=robot).recording for s in range(2000, 2000 + n_cal)]
        contact_recs = [simulate(scenario(s, eff, True), robot=robot).recording for s in range(2100, 2100 + n_contact)]
        free_recs = [simulate(scenario(s, eff, False), robot=robot).recording for s in range(2200, 2200 + n_free)]
        first = None
        for name, model_error, friction in VARIANTS:
            settings, tfile, note = calibrated_settings(robot, cal_recs, model_error, friction)
            th = tfile.thresholds("momentum", robot.n).values
            first = th if first is None else first
            t = Tally()
            for k, rec in enumerate(contact_recs + free_recs):
                rep = run_analysis(rec, robot, ["momentum"], settings, tfile, isolate_contacts=False).monitors[0]
                assert rep.score is not None
                if k >= len(contact_recs):
                    t.false_free_logs += rep.score.false
                    continue
                t.false_contact_logs += rep.score.false
                for cs in rep.score.contacts:
                    t.contacts += 1
                    t.detected += int(cs.detected)
                    if cs.detected and cs.delay_s is not None:
                        t.delays_all.append(cs.delay_s)
                    if cs.link_correct is not None:
                        t.link_total += 1
                        t.link_correct += int(cs.link_correct)
            row = (
                f"{label} ({(factor - 1.0) * hand:+.3f} kg)" if name == "none" else "",
                name,
                note or "-",
                " ".join(f"{v:.2f}" for v in th),
                f"{np.mean(th / first - 1.0):+.0%}",
                _pct(t.detected, t.contacts),
                _pct(t.link_correct, t.link_total),
                f"{t.false_free_logs} free, {t.false_contact_logs} contact logs",
                _med(t.delays_all, 1e3),
            )
            table.add_row(*row)
            rows.append(row)
    console.print(table)
    cols = [str(c.header) for c in table.columns]
    print("\n| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))  # the same table for docs/calibration.md
    for row in rows:
        print("| " + " | ".join(f"`{x}`" if x.startswith("--") else x for x in row) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("heldout", "tuning"), default="heldout")
    ap.add_argument("--monitor", default="momentum")
    ap.add_argument("--quick", action="store_true", help="4 contact logs, 1 free log, no real data")
    ap.add_argument(
        "--payload-table", action="store_true", help="wrong hand mass: without / with --payload --static-offset"
    )
    args = ap.parse_args()
    console = Console(width=200 if args.payload_table else 150)
    robot = load_robot("panda")
    if args.payload_table:
        start = time.perf_counter()
        payload_table(robot, args.quick, console)
        console.print(f"{time.perf_counter() - start:.0f} s", highlight=False)
        return
    n_logs, n_free = (4, 1) if args.quick else (12, 4)
    base = 1000 if args.set == "heldout" else 1
    seeds = list(range(base, base + n_logs))
    free_seeds = list(range(base + 500, base + 500 + n_free)) if args.set == "heldout" else list(range(60, 60 + n_free))
    effects = HELDOUT_EFFECTS if args.set == "heldout" else TUNING_EFFECTS
    start = time.perf_counter()
    real_t = score_sim(robot, args.monitor, seeds, free_seeds, effects)
    ideal_t = score_sim(robot, args.monitor, seeds, [], Effects())
    real = None if args.quick else score_real(robot)
    wall = time.perf_counter() - start

    table = Table(title=f"{args.set} set, monitor {args.monitor} (real files: link-momentum, leave-one-log-out)")
    for col in ("logs", "detection", "isolated link", "false events", "median delay [ms]"):
        table.add_column(col, justify="right")
    table.add_row(
        f"realistic sim ({len(seeds)} logs, {real_t.contacts} contacts, {real_t.free_logs} free)",
        _pct(real_t.detected, real_t.contacts),
        _pct(real_t.link_correct, real_t.link_total),
        f"{real_t.false_free_logs} on free logs, {real_t.false_contact_logs} on contact logs",
        f"impacts {_med(real_t.delays_impact, 1e3)}, all {_med(real_t.delays_all, 1e3)}",
    )
    table.add_row(
        "ideal sim (same contacts)",
        _pct(ideal_t.detected, ideal_t.contacts),
        _pct(ideal_t.link_correct, ideal_t.link_total),
        f"{ideal_t.false_contact_logs} on contact logs",
        f"impacts {_med(ideal_t.delays_impact, 1e3)}, all {_med(ideal_t.delays_all, 1e3)}",
    )
    if real is not None:
        for name, r in zip(("real touches (4 files, calibrated LOLO)", "real touches (4 files, automatic rule)"), real):
            s = r.total
            table.add_row(
                name,
                _pct(s.detected, s.n_contacts),
                "-",
                f"{s.false} ({s.false_per_min:.2f}/min), {r.events} events"
                if s.false_per_min is not None
                else str(s.false),
                _med(list(s.delays_s), 1e3),
            )
    console.print(table)

    pt = Table(title="contact point and force direction (settled estimate, detected contacts with the right link)")
    for col in ("logs", "with a point", "median point error [cm]", "median force direction error [deg]"):
        pt.add_column(col, justify="right")
    for name, t in (("realistic", real_t), ("ideal", ideal_t)):
        pt.add_row(
            f"{name}, links 3-7",
            _pct(t.with_point, t.link_correct),
            _med(t.point_err, 100.0, ".2f"),
            _med(t.force_err, 1.0, ".1f"),
        )
        pt.add_row(
            f"{name}, links 6-7",
            _pct(t.distal_point, t.distal),
            _med(t.distal_point_err, 100.0, ".2f"),
            _med(t.distal_force_err, 1.0, ".1f"),
        )
    console.print(pt)
    if real_t.wrong_links:
        console.print(f"wrong links (true->isolated), realistic: {', '.join(real_t.wrong_links)}", highlight=False)
    console.print(f"{wall:.0f} s", highlight=False)


if __name__ == "__main__":
    main()
