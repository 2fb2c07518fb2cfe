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
symmetric M_k: stable for every K_O dt. The time-varying linear recursion is evaluated in
blocks (linear_recursion: O(N) batched matrix products, loops over ~sqrt(N) blocks, not samples),
chunk by chunk with the state carried across, so memory stays bounded on long logs.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    joint_gains,
    link_state,
    register,
)
from collide.monitors.common import (
    TorqueVariantOptions,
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


VELOCITY_CHUNK = 1 << 15  # samples per pass (bounds the (chunk, n, n) arrays: ~13 MB each for n = 7)


def linear_recursion(e: FloatArray, b: FloatArray, r_init: FloatArray | None = None) -> FloatArray:
    """Solve r_k = E_k r_{k-1} + b_k for k = 0..N-1, r_{-1} = r_init (zero by default).

    e: (N, n, n); b: (N, n); r_init: (n,). Returns r (N, n). Without a per-sample Python loop,
    in O(N n^3) work: the samples are cut into B blocks of L ~ sqrt(N). Pass 1 runs the
    recursion inside all blocks at once from a zero state (a loop over the L positions, each
    step batched over the B blocks), keeping the running products P_j = E_j ... E_0 of each
    block; pass 2 carries the true state across the B block starts (a loop over B); pass 3
    adds P_j r_start to every sample: r = c + P r_start, the same sum in another order.
    """
    n_samples, n = b.shape
    if n_samples == 0:
        return np.zeros_like(b)
    length = max(1, int(np.ceil(np.sqrt(n_samples))))
    blocks = -(-n_samples // length)
    pad = blocks * length - n_samples
    eb = np.concatenate([e, np.zeros((pad, n, n))]).reshape(blocks, length, n, n)
    bb = np.concatenate([b, np.zeros((pad, n))]).reshape(blocks, length, n)
    c = np.empty_like(bb)  # zero-state response inside each block
    prod = np.empty_like(eb)  # P_j = E_j ... E_0 within each block
    c[:, 0] = bb[:, 0]
    prod[:, 0] = eb[:, 0]
    for j in range(1, length):  # pass 1: L steps, each over all blocks
        c[:, j] = (eb[:, j] @ c[:, j - 1, :, None])[..., 0] + bb[:, j]
        prod[:, j] = eb[:, j] @ prod[:, j - 1]
    starts = np.empty((blocks, n))  # r_{-1} of each block
    state = np.zeros(n) if r_init is None else np.asarray(r_init, dtype=np.float64)
    for k in range(blocks):  # pass 2: B steps
        starts[k] = state
        state = prod[k, -1] @ state + c[k, -1]
    r = c + (prod @ starts[:, None, :, None])[..., 0]  # pass 3
    out: FloatArray = r.reshape(blocks * length, n)[:n_samples]
    return out


def velocity_residual(
    robot: RobotModel,
    q: FloatArray,
    dq: FloatArray,
    tau: FloatArray,
    dt: float,
    k_o: float | FloatArray,
    chunk: int | None = None,
) -> FloatArray:
    """r of eq. 38, discretized exactly per sample (module docstring), (N, n).

    k_o: one gain or (n,) per joint, K_O = diag(k_o): exp(-K_O M^-1 dt) = K^1/2 exp(-S^-1 dt) K^-1/2
    with the symmetric S = K^-1/2 M K^-1/2 (similar matrices), so the eigendecomposition stays symmetric.

    Computed in chunks of `chunk` (default VELOCITY_CHUNK) intervals, the state r carried from one to the next, so the
    (chunk, n, n) arrays of M, its eigenvectors and E stay small whatever the log's length.
    """
    n_samples = q.shape[0]
    r = np.zeros_like(q)  # r_0 = 0 (eq. 38 at t = 0)
    if n_samples < 2:
        return r
    u = tau - robot.inverse_dynamics(q, dq, np.zeros_like(q))  # tau - n(q, dq)
    root = np.sqrt(np.broadcast_to(np.asarray(k_o, dtype=np.float64), (q.shape[1],)))  # K^1/2
    chunk = chunk or VELOCITY_CHUNK
    for start in range(1, n_samples, chunk):  # intervals [k-1, k], k = start..stop-1
        stop = min(start + chunk, n_samples)
        mass = robot.mass_matrices(q[start - 1 : stop])  # (k + 1, n, n)
        m_mid = 0.5 * (mass[1:] + mass[:-1])  # interval mean M_k
        s_mat = m_mid / root[None, :, None] / root[None, None, :]  # S_k = K^-1/2 M_k K^-1/2
        lam, vec = np.linalg.eigh(s_mat)  # S_k = V diag(lam) V^T, lam > 0
        decay = np.exp(-dt / lam)  # eigenvalues of E_k = exp(-K_O M_k^-1 dt)
        e = root[None, :, None] * ((vec * decay[:, None, :]) @ vec.transpose(0, 2, 1)) / root[None, None, :]
        ddq_mean = np.diff(dq[start - 1 : stop], axis=0) / dt
        d = (m_mid @ ddq_mean[..., None])[..., 0] - 0.5 * (u[start:stop] + u[start - 1 : stop - 1])
        b = d - (e @ d[..., None])[..., 0]  # (I - E_k) d_k
        r[start:stop] = linear_recursion(e, b, r[start - 1])
    return r


@register
class VelocityObserver:
    """Joint velocity observer, eq. 38; coupled, configuration-dependent response (eq. 41)."""

    name: ClassVar[str] = "velocity"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "velocity observer, eq. 38: dr/dt = K_O M^-1(q)(tau_ext - r)"
    Options: ClassVar[type[TorqueVariantOptions]] = TorqueVariantOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return (
            missing_torque(rec, settings, self.name)
            or missing_link_state(rec, settings)
            or missing_variant(rec, settings, self.name)
        )

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings, owner=self.name)
        r = velocity_residual(robot, q, dq, tau, rec.dt_s, joint_gains(settings, robot.n))
        mu, extras, notes = apply_variant(self.name, r, rec, robot, settings, tau)
        return MonitorResult(
            self.name,
            mu,
            notes=(
                how,
                note,
                "exact per-sample discretization of eq. 41 (matrix exponential)",
                *notes,
                ISOLATION_CAVEAT,
            ),
            extras=extras,
        )


__all__ = ["ISOLATION_CAVEAT", "VELOCITY_CHUNK", "linear_recursion", "velocity_residual"]
