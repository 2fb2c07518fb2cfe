"""How far the eq. 54 thresholds drop when the monitors compensate an identified friction model.

Run: python benchmarks/bench_friction.py [--margin 0.3] [--effects friction,sensing,realistic] [--highpass 8]

For each effect set (all with the simulator's link-side Coulomb friction 0.5 tanh(dq / 0.02)):
  friction   friction only
  sensing    friction + the torque-sensing chain of VII-B (0.3 Nm noise, 0.2 Nm hysteresis,
             12 bit, 300 Hz filters, 1 ms delay) and the 0.2 Nm harmonic-drive ripple
  realistic  all VII-B effects (adds the 1600-count encoder and the 2x hand mass)
it simulates collision-free rigid Panda logs at 1 kHz: two swings (every joint both ways,
seeds 0, 1) to identify the friction (collide.friction.identify_friction), and two held-out
logs of other motions (the free-motion preset's rest-to-rest move, seed 2; a slower swing,
seed 3) to calibrate the thresholds of the momentum observer (eq. 54, detect.calibrate_thresholds,
epsilon = mu_max + margin) without and with compensation (tau - tau_F_hat(dq)). Then a weak
push on link 4 (ramp-hold-release over 0.4 s during the move) at a few forces, detected with
both thresholds (detect.detect_events): the smallest force each one sees.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from rich.console import Console
from rich.table import Table

from collide.detect import LATE_TOLERANCE_S, Thresholds, calibrate_thresholds, contact_free_mask, detect_events
from collide.friction import identify_friction
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.common import friction_compensated
from collide.monitors.momentum import momentum_residual
from collide.robot import RobotModel, load_robot
from collide.signals import Recording
from collide.sim.dynamics import FRICTION_VELOCITY
from collide.simulate import PRESETS, ContactSpec, Effects, Scenario, Trajectory, simulate

F_C = 0.5  # the simulator's link-side Coulomb friction [Nm], survey VII-B item 6
SENSING = Effects(
    link_friction_nm=F_C,
    torque_noise_nm=0.3,
    torque_hysteresis_nm=0.2,
    torque_bits=12,
    filter_hz=300.0,
    delay_s=1e-3,
    ripple_nm=0.2,
)
EFFECT_SETS: dict[str, Effects] = {
    "friction": Effects(link_friction_nm=F_C),
    "sensing": SENSING,
    "realistic": replace(Effects.realistic(), motor_friction_nm=0.0),  # rigid: no motor side
}
SWING = Trajectory(kind="sine", amplitude=0.25, frequency_hz=(1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6), t0_s=0.0)
SLOW_SWING = Trajectory(kind="sine", amplitude=0.3, frequency_hz=(0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8), t0_s=0.0)
MOVE = PRESETS["free-motion"].trajectory
OTHER_MONITORS = ("velocity", "energy")
FORCES_N = (1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0)


def _free_logs(robot: RobotModel, effects: Effects) -> tuple[list[Recording], list[Recording]]:
    ident = [
        simulate(Scenario(name="swing", duration_s=3.0, trajectory=SWING, effects=effects), seed=s, robot=robot)
        for s in (0, 1)
    ]
    held = [
        simulate(replace(PRESETS["free-motion"], effects=effects), seed=2, robot=robot),
        simulate(
            Scenario(name="slow-swing", duration_s=3.0, trajectory=SLOW_SWING, effects=effects), seed=3, robot=robot
        ),
    ]
    return [r.recording for r in ident], [r.recording for r in held]


def _residual(robot: RobotModel, rec: Recording, settings: MonitorSettings) -> np.ndarray:
    """Momentum residual (eq. 46) on tau_m, minus tau_F_hat(dq) when settings.friction is set."""
    tau, _ = friction_compensated(rec["tau_m"], rec["dq"], settings)
    return momentum_residual(robot, rec["q"], rec["dq"], tau, rec.dt_s, settings)


def _detected(rec: Recording, r: np.ndarray, eps: np.ndarray) -> tuple[bool, int, float | None]:
    """(contact detected, false events, delay [ms]) with thresholds eps on residual r."""
    assert rec.ground_truth is not None
    (c,) = rec.ground_truth.contacts
    events = detect_events(rec.t_s, r, Thresholds(values=eps, source="calibrated"))
    hits = [e for e in events if e.t_detect_s <= c.t_end_s + LATE_TOLERANCE_S and (e.t_end_s or 1e9) >= c.t_start_s]
    false = len(events) - len(hits)
    return bool(hits), false, (hits[0].t_detect_s - c.t_start_s) * 1e3 if hits else None


def _fmt(x: np.ndarray) -> str:
    return "[" + " ".join(f"{v:.2f}" for v in x) + "]"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--margin", type=float, default=0.3, help="epsilon_safe of eq. 54 [Nm]")
    ap.add_argument("--effects", default=",".join(EFFECT_SETS), help="comma-separated effect sets")
    ap.add_argument("--highpass", type=float, default=0.0, help="identify_friction's friction_highpass_hz (0: one fit)")
    args = ap.parse_args()
    robot = load_robot("panda")
    settings = MonitorSettings()
    console = Console(width=200)
    summary: list[tuple[str, float, float]] = []
    for label in args.effects.split(","):
        effects = EFFECT_SETS[label]
        start = time.perf_counter()
        ident, held = _free_logs(robot, effects)
        model = identify_friction(ident, robot, replace(settings, options={"friction_highpass_hz": args.highpass}))
        comp = replace(settings, friction=model)
        raw_mu = [_residual(robot, r, settings)[contact_free_mask(r, settings.k_o)] for r in held]
        comp_mu = [_residual(robot, r, comp)[contact_free_mask(r, settings.k_o)] for r in held]
        raw_max, raw_eps = calibrate_thresholds(raw_mu, args.margin)
        comp_max, comp_eps = calibrate_thresholds(comp_mu, args.margin)

        t = Table(
            title=f"\\[{label}] momentum observer, K_O = 50 s^-1, 1 kHz; eq. 54 on 2 held-out logs, "
            f"epsilon_safe = {args.margin:g} Nm; friction identified on 2 other logs"
            + (f" (high-passed at {args.highpass:g} Hz)" if args.highpass else "")
            + (f"; left at 0: joints {model.unidentified}" if model.unidentified else ""),
            title_justify="left",
        )
        for col in ("joint", "sim F_c / F_v / v_s", "identified F_c [Nm]", "F_v [Nm s/rad]", "v_s [rad/s]",
                    "mu_max raw -> comp [Nm]", "mu_max cut", "threshold raw [Nm]", "threshold comp [Nm]", "reduction"):  # fmt: skip
            t.add_column(col, justify="left" if col == "joint" else "right", no_wrap=True)
        for i in range(robot.n):
            t.add_row(
                str(i + 1),
                f"{F_C:g} / 0 / {FRICTION_VELOCITY:g}",
                f"{model.coulomb[i]:.3f}",
                f"{model.viscous[i]:.3f}",
                f"{model.velocity[i]:g}",
                f"{raw_max[i]:.3f} -> {comp_max[i]:.3f}",
                f"{100 * (1 - comp_max[i] / raw_max[i]):.0f} %",
                f"{raw_eps[i]:.3f}",
                f"{comp_eps[i]:.3f}",
                f"{100 * (1 - comp_eps[i] / raw_eps[i]):.0f} %",
            )
        total = 100 * (1 - comp_eps.sum() / raw_eps.sum())
        t.add_row("all", "", "", "", "", f"{raw_max.sum():.2f} -> {comp_max.sum():.2f}",
                  f"{100 * (1 - comp_max.sum() / raw_max.sum()):.0f} %", f"{raw_eps.sum():.2f}",
                  f"{comp_eps.sum():.2f}", f"{total:.0f} %")  # fmt: skip
        console.print(t)
        # the monitors that read common.torque_signal compensate through MonitorSettings.friction
        for name in OTHER_MONITORS:
            mon = get_monitor(name)
            mus = {k: [mon.run(r, robot, st).residual[contact_free_mask(r, settings.k_o)] for r in held]
                   for k, st in (("raw", settings), ("comp", comp))}  # fmt: skip
            _, e_raw = calibrate_thresholds(mus["raw"], args.margin)
            _, e_comp = calibrate_thresholds(mus["comp"], args.margin)
            console.print(
                f"  {name} (via MonitorSettings.friction): thresholds raw {_fmt(e_raw)} -> comp {_fmt(e_comp)} "
                f"({100 * (1 - e_comp.sum() / e_raw.sum()):.0f} % of the sum)"
            )
        summary.append((label, float(np.median(1 - comp_eps / raw_eps)) * 100, total))

        hits = Table(
            title=f"\\[{label}] weak push on link 4, 0.4 s ramp-hold-release during the move", title_justify="left"
        )
        for col in (
            "force [N]",
            "peak |tau_ext| j1..7 [Nm]",
            "raw: found / false / delay",
            "comp: found / false / delay",
        ):
            hits.add_column(col, justify="right", no_wrap=True)
        for force in FORCES_N:
            sc = replace(
                PRESETS["free-motion"],
                name="weak-push",
                effects=effects,
                contacts=(ContactSpec(link=4, peak_force_n=force, t_start_s=1.1, duration_s=0.4),),
            )
            rec = simulate(sc, seed=4, robot=robot).recording
            assert rec.ground_truth is not None and rec.ground_truth.tau_ext is not None
            peak = np.abs(rec.ground_truth.tau_ext).max(axis=0)
            cells = []
            for s, eps in ((settings, raw_eps), (comp, comp_eps)):
                found, false, delay = _detected(rec, _residual(robot, rec, s), eps)
                cells.append(
                    f"{'yes' if found else 'no'} / {false} / " + (f"{delay:.0f} ms" if delay is not None else "–")
                )
            hits.add_row(f"{force:g}", " ".join(f"{v:.2f}" for v in peak), *cells)
        console.print(hits)
        console.print(f"\\[{label}] {time.perf_counter() - start:.1f} s (simulation included)\n")
    console.print("threshold reduction from friction compensation (median over joints / of the summed thresholds):")
    for label, med, total in summary:
        console.print(f"  {label:10s} {med:5.0f} % / {total:5.0f} %")


if __name__ == "__main__":
    main()
