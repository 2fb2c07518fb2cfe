"""Throughput of the batch dynamics terms and of the momentum observer (samples/s).

Run: python benchmarks/bench_dynamics.py [N]   (default N = 200000 random Panda states)
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pinocchio as pin
from rich.console import Console
from rich.table import Table

from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.base import first_order_observer
from collide.robot import load_robot
from collide.signals import Recording


def rate(fn, n: int, repeat: int = 3) -> float:
    best = min(_time(fn) for _ in range(repeat))
    return n / best


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    robot = load_robot("panda")
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.5, 1.5, (n, 7))
    dq = rng.uniform(-2, 2, (n, 7))
    tau = rng.normal(0, 5, (n, 7))
    m, d = robot.model, robot.data
    n_loop = min(n, 20_000)

    def loop_beta() -> None:
        for k in range(n_loop):
            pin.computeCoriolisMatrix(m, d, q[k], dq[k])
            d.C.T @ dq[k]
            pin.computeGeneralizedGravity(m, d, q[k])
            pin.crba(m, d, q[k])

    rec = Recording(
        t_ns=np.arange(n, dtype=np.int64) * 1_000_000,
        signals={"q": q, "dq": dq, "tau_m": tau},
        joint_names=robot.joint_names,
    )
    rows = [
        ("per-sample Python loop: crba, computeCoriolisMatrix, gravity", rate(loop_beta, n_loop, 1)),
        ("batch p = M dq (parallel RNEA)", rate(lambda: robot.momentum(q, dq), n)),
        ("batch beta = NE(q, dq, 0) - Mdot dq (3 parallel RNEA)", rate(lambda: robot.beta(q, dq), n)),
        (
            "observer recursion only (vectorised first-order filter)",
            rate(lambda: first_order_observer(q, tau, 1e-3, 50.0), n),
        ),
        ("momentum monitor end to end", rate(lambda: get_monitor("momentum").run(rec, robot, MonitorSettings()), n)),
    ]
    table = Table(title=f"batch dynamics, Panda, N = {n}, {pin.__version__=}", title_justify="left")
    table.add_column("what")
    table.add_column("samples/s", justify="right")
    table.add_column("µs/sample", justify="right")
    for what, r in rows:
        table.add_row(what, f"{r:,.0f}", f"{1e6 / r:.2f}")
    Console().print(table)


if __name__ == "__main__":
    main()
