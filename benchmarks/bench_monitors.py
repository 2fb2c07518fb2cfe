"""Cost of every registered monitor, microseconds per sample, on a 10 s 1 kHz log.

Run: python benchmarks/bench_monitors.py [SECONDS] [RATE_HZ]   (default 10 s at 1000 Hz)

The log is built, not simulated (the cost does not depend on what the torques mean): a smooth
multi-sine motion of the Panda with every signal of Tables I and II (q, dq, theta, dtheta,
tau_m, tau_J, q_d, dq_d, ddq_d), flexible-joint consistent (tau_J = ID(q), theta = q + K_J^-1 tau_J,
tau_m = B ddtheta + tau_J). Best of three runs per monitor; variants and beta methods separately.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from functools import partial

import numpy as np
import pinocchio as pin
from rich.console import Console
from rich.table import Table

from collide.monitors import MONITORS, MonitorSettings, get_monitor
from collide.robot import load_robot
from collide.signals import Recording

K_J = np.array([1e4, 1e4, 8e3, 8e3, 5e3, 4e3, 3e3])
B = np.array([0.6, 0.6, 0.5, 0.5, 0.25, 0.2, 0.15])
Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def build_log(robot, seconds: float, rate_hz: float) -> Recording:
    n = int(round(seconds * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    w = 2 * np.pi * np.array([0.12, 0.15, 0.18, 0.2, 0.22, 0.24, 0.25])
    a = np.array([0.4, 0.3, 0.3, 0.3, 0.4, 0.3, 0.4])
    q = Q0 + a * np.sin(w * t[:, None])
    dq = a * w * np.cos(w * t[:, None])
    ddq = -a * w**2 * np.sin(w * t[:, None])
    tau_j = robot.inverse_dynamics(q, dq, ddq)
    theta = q + tau_j / K_J
    dtheta = np.gradient(theta, t, axis=0)
    tau_m = B * np.gradient(dtheta, t, axis=0) + tau_j
    signals = {"q": q, "dq": dq, "q_d": q, "dq_d": dq, "ddq_d": ddq, "tau_J": tau_j, "tau_m": tau_m,
               "theta": theta, "dtheta": dtheta}  # fmt: skip
    return Recording(
        t_ns=(t * 1e9).round().astype(np.int64),
        signals=signals,
        joint_names=robot.joint_names,
        meta={"joint_stiffness": tuple(K_J), "motor_inertia": tuple(B)},
    )


def cost_us(fn, n: int, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    rate_hz = float(sys.argv[2]) if len(sys.argv) > 2 else 1000.0
    robot = load_robot("panda")
    rec = build_log(robot, seconds, rate_hz)
    rigid = Recording(rec.t_ns, {k: v for k, v in rec.signals.items() if k != "tau_J"}, rec.joint_names)
    base = MonitorSettings(reference_runs=(rec,))
    n = rec.n_samples
    rows: list[tuple[str, str, float]] = []
    for name in sorted(MONITORS):
        monitor = get_monitor(name)
        # the rigid log where the monitor can run on it (Table I), else the flexible one (Table II)
        log, kind = (rigid, "rigid, tau_m") if monitor.missing(rigid, base) is None else (rec, "flexible, tau_J")
        rows.append((name, kind, cost_us(partial(monitor.run, log, robot, base), n)))
    for method in ("ne-fd", "coriolis"):
        s = replace(base, beta_method=method)
        rows.append(
            (
                f"momentum, beta {method}",
                "rigid, tau_m",
                cost_us(partial(get_monitor("momentum").run, rigid, robot, s), n),
            )
        )
    for variant in ("highpass", "difference", "bandpass"):
        s = replace(base, variant=variant)
        rows.append(
            (
                f"momentum, variant {variant}",
                "rigid, tau_m",
                cost_us(partial(get_monitor("momentum").run, rigid, robot, s), n),
            )
        )
    s = replace(base, options={"energy_form": "kinetic"})
    rows.append(
        (
            "energy, kinetic form (eq. 28)",
            "rigid, tau_m",
            cost_us(lambda: get_monitor("energy").run(rigid, robot, s), n),
        )
    )
    table = Table(
        title=f"monitor cost, Panda, {seconds:g} s at {rate_hz:g} Hz (N = {n}), pin {pin.__version__}, best of 3",
        title_justify="left",
    )
    table.add_column("monitor")
    table.add_column("log")
    table.add_column("µs/sample", justify="right")
    table.add_column("samples/s", justify="right")
    for name, kind, us in rows:
        table.add_row(name, kind, f"{us:.2f}", f"{1e6 / us:,.0f}")
    Console().print(table)


if __name__ == "__main__":
    main()
