"""Joint velocity observer (Section III-D, eqs. 37-41).

eq. 38: r = K_O (dq(t) - int_0^t M^-1(q) (tau - n(q, dq) + r) ds - dq(0)), n = C dq + g. Under
ideal conditions dr/dt = K_O M^-1(q) (tau_ext - r) (eq. 41): a filter whose bandwidth and
coupling between joints depend on the configuration (Fig. 6), unlike the momentum observer.

Discretization (practical.md: explicit Euler multiplies by K_O M^-1 dt, and lambda_max(M^-1) is
150-226 on the Panda, so it diverges at K_O = 50, 1 kHz). Per interval [k-1, k], freeze
M at the interval mean M_k and write the observer as the linear-in-r ODE
    dr/dt = -A_k (r - d_k),  A_k = K_O M_k^-1,  d_k = M_k (dq_k - dq_{k-1}) / dt - (u_{k-1} + u_k) / 2,
u = tau - n(q, dq) (d_k is the direct estimate of eq. 31 with the interval's mean acceleration).
Its exact solution over the interval is r_k = E_k r_{k-1} + (I - E_k) d_k with
E_k = exp(-A_k dt) = V diag(exp(-K_O dt / lambda_i)) V^T from the eigendecomposition of the
symmetric M_k: stable for every K_O dt. The time-varying linear recursion is evaluated for all
samples at once by a parallel prefix scan (log2 N batched matrix products).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    link_state,
    register,
)
from collide.monitors.common import (
    apply_variant,
    missing_link_state,
    missing_torque,
    missing_variant,
    torque_signal,
)
from collide.robot import RobotModel
from collide.signals import Recording

ISOLATION_CAVEAT = (
    "isolation caveat: r is coupled through M^-1(q) (eq. 41): during transients tau_ext on "
    "joint i also moves r_j, j != i, so i_c (eq. 58) can point past the contact link"
)


def linear_recursion(e: FloatArray, b: FloatArray) -> FloatArray:
    """Solve r_k = E_k r_{k-1} + b_k for k = 0..N-1 with r_{-1} = 0, by a prefix scan.

    e: (N, n, n); b: (N, n). Returns r (N, n). O(N n^3 log N) work in batched numpy.
    """
    p = e.copy()
    c = b.copy()
    p[0] = 0.0  # r_0 = b_0: nothing before the first sample
    n_samples = b.shape[0]
    shift = 1
    while shift < n_samples:
        # element k absorbs element k - shift: r_k = P_k (P_{k-s} r + c_{k-s}) + c_k
        # (each right-hand side is evaluated in full before it is stored, so in place is safe)
        c[shift:] = c[shift:] + np.einsum("kij,kj->ki", p[shift:], c[:-shift])
        p[shift:] = np.matmul(p[shift:], p[:-shift])
        p[:shift] = 0.0
        shift *= 2
    return c


def velocity_residual(
    robot: RobotModel, q: FloatArray, dq: FloatArray, tau: FloatArray, dt: float, k_o: float
) -> FloatArray:
    """r of eq. 38, discretized exactly per sample (module docstring), (N, n)."""
    n_samples, n = q.shape
    if n_samples < 2:
        return np.zeros_like(q)
    mass = robot.mass_matrices(q)  # (N, n, n)
    u = tau - robot.inverse_dynamics(q, dq, np.zeros_like(q))  # tau - n(q, dq)
    m_mid = 0.5 * (mass[1:] + mass[:-1])  # interval mean M_k, k = 1..N-1
    lam, vec = np.linalg.eigh(m_mid)  # M_k = V diag(lam) V^T, lam > 0
    decay = np.exp(-k_o * dt / lam)  # eigenvalues of E_k = exp(-K_O M_k^-1 dt)
    e = (vec * decay[:, None, :]) @ vec.transpose(0, 2, 1)  # V diag(decay) V^T
    d = np.einsum("kij,kj->ki", m_mid, np.diff(dq, axis=0) / dt) - 0.5 * (u[1:] + u[:-1])
    b = d - np.einsum("kij,kj->ki", e, d)  # (I - E_k) d_k
    e_all = np.concatenate([np.zeros((1, n, n)), e])
    b_all = np.concatenate([np.zeros((1, n)), b])  # r_0 = 0 (eq. 38 at t = 0)
    return linear_recursion(e_all, b_all)


@register
class VelocityObserver:
    """Joint velocity observer, eq. 38; coupled, configuration-dependent response (eq. 41)."""

    name: ClassVar[str] = "velocity"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "velocity observer, eq. 38: dr/dt = K_O M^-1(q)(tau_ext - r)"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return (
            missing_torque(rec, settings)
            or missing_link_state(rec, settings)
            or missing_variant(rec, settings, self.name)
        )

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings)
        r = velocity_residual(robot, q, dq, tau, rec.dt_s, settings.k_o)
        mu, extras, notes = apply_variant(self.name, r, rec, robot, settings, tau)
        return MonitorResult(
            self.name,
            mu,
            notes=(how, note, "exact per-sample discretization of eq. 41 (matrix exponential)", *notes, ISOLATION_CAVEAT),
            extras=extras,
        )


__all__ = ["ISOLATION_CAVEAT", "linear_recursion", "velocity_residual"]
