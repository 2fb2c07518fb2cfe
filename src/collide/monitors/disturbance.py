"""Nonlinear disturbance observer (ext_observer's DisturbanceObserver, after Mohammadi et al. 2013).

    tau_ext_hat = z + p(dq),  dz/dt = -L(q) z + L(q) (C dq + g - tau - p(dq)),
    p(dq) = Y dq,  L(q) = Y M^-1(q),  Y = diag(y) constant

(ext_observer: Y = (xi + 2 beta sigma) / 2 I from Mohammadi's design constants). With
M ddq + C dq + g = tau + tau_ext (eq. 5) this gives d tau_ext_hat / dt = Y M^-1(q) (tau_ext -
tau_ext_hat): at a frozen configuration the Q-filter Q(s) = (s I + Y M^-1)^-1 Y M^-1, a low-pass
of tau_ext whose bandwidth and coupling follow M(q). In continuous time this is the velocity
observer's eq. 41 with K_O M^-1 replaced by Y M^-1 (identical for Y = K_O I, the default: option
disturbance_gain, N m s, one or n values); the two differ in their discretization.

Discretization as ext_observer: implicit (backward) Euler with M and n = C dq + g at the
sample's own q, stable for any gain. In tau_ext_hat = d it reads
    (M_k Y^-1 + T_s I) d_k = M_k Y^-1 d_{k-1} + T_s delta_k,
    delta_k = M_k (dq_k - dq_{k-1}) / T_s + n_k - tau_k        (the direct estimate, eq. 31),
so d_k = E_k d_{k-1} + (I - E_k) delta_k with E_k = (M_k Y^-1 + T_s I)^-1 M_k Y^-1 = (I + T_s L_k)^-1:
one batched linear solve per sample, then velocity.linear_recursion (no per-sample loop).
d_0 = 0 (ext_observer's z_0 = -p(dq_0)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from collide.monitors.base import FloatArray, MonitorResult, MonitorSettings, link_state, register
from collide.monitors.common import (
    TorqueVariantOptions,
    apply_variant,
    torque_signal,
)
from collide.monitors.extobs import Carry, ExternalTorqueObserver, observer_gains, option_gains
from collide.monitors.optiontypes import numbers
from collide.monitors.velocity import ISOLATION_CAVEAT, VELOCITY_CHUNK, linear_recursion
from collide.robot import RobotModel
from collide.signals import Recording

GAIN_OPTION = "disturbance_gain"  # Y [N m s] per joint; default K_O


@dataclass(frozen=True)
class DisturbanceOptions(TorqueVariantOptions):
    disturbance_gain: tuple[float, ...] | None = numbers("gain Y [N m s], one or one per joint (default: K_O)")


def disturbance_estimate(
    robot: RobotModel,
    q: FloatArray,
    dq: FloatArray,
    tau: FloatArray,
    dt: float,
    gain: FloatArray,
    chunk: int | None = None,
    carry: Carry | None = None,
) -> FloatArray:
    """tau_ext_hat of the disturbance observer, implicit Euler (module docstring), (N, n).

    gain: Y per joint (n,). In chunks of `chunk` samples (default VELOCITY_CHUNK), d carried across.
    carry: a time chunk's state (ChunkState.carry: the last dq and d), continued and updated.
    """
    n_samples, n = q.shape
    d = np.zeros_like(q)
    if n_samples == 0:
        return d
    # samples before the first computed one: a log's first sample (d_0 = 0), or the previous chunk's last
    dq_all = np.concatenate([carry["dq"][None], dq]) if carry else dq
    d_all = np.concatenate([carry["d"][None], d]) if carry else d
    skip = 1 if carry else 0  # index offset of q, tau in dq_all / d_all
    nle = robot.inverse_dynamics(q, dq, np.zeros_like(q))  # n = C dq + g
    eye = np.eye(n)
    chunk = chunk or VELOCITY_CHUNK
    for start in range(1, n_samples + skip, chunk):  # rows of dq_all / d_all
        stop = min(start + chunk, n_samples + skip)
        rows = slice(start - skip, stop - skip)  # the same samples in q, tau
        mass = robot.mass_matrices(q[rows])  # M_k at the sample's q (ext_observer)
        m_y = mass / gain[None, None, :]  # M_k Y^-1 (columns scaled)
        e = np.asarray(np.linalg.solve(m_y + dt * eye, m_y), dtype=np.float64)  # E_k = (M_k Y^-1 + T_s I)^-1 M_k Y^-1
        acc = np.diff(dq_all[start - 1 : stop], axis=0) / dt
        delta = (mass @ acc[..., None])[..., 0] + nle[rows] - tau[rows]  # eq. 31, backward ddq
        b = delta - (e @ delta[..., None])[..., 0]  # (I - E_k) delta_k
        d_all[start:stop] = linear_recursion(e, b, d_all[start - 1])
    out = d_all[skip:]
    if carry is not None:
        carry.update(dq=dq[-1].copy(), d=out[-1].copy())
    return out


@register
class DisturbanceObserver(ExternalTorqueObserver):
    """Nonlinear disturbance observer, dd/dt = Y M^-1(q) (tau_ext - d), implicit Euler (ext_observer)."""

    name: ClassVar[str] = "disturbance"
    Options: ClassVar[type[DisturbanceOptions]] = DisturbanceOptions
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "disturbance observer (ext_observer, Mohammadi): Q(s) = (sI + Y M^-1)^-1 Y M^-1, Y = K_O"

    def streams(self, rec: Recording, settings: MonitorSettings) -> bool:
        return rec.has("q", "dq") and settings.variant == "raw"  # per-sample link state and terms

    def _run(
        self, rec: Recording, robot: RobotModel, settings: MonitorSettings, dt: float, carry: Carry | None
    ) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings, owner=self.name)
        gain = option_gains(settings, GAIN_OPTION, observer_gains(settings, robot.n), owner=self.name)
        r = disturbance_estimate(robot, q, dq, tau, dt, gain, carry=carry)
        mu, extras, vnotes = apply_variant(self.name, r, rec, robot, settings, tau)
        ys = ", ".join(f"{y:g}" for y in np.unique(gain))
        return MonitorResult(
            self.name,
            mu,
            notes=(how, note, f"implicit Euler, Y = {ys} N m s ({GAIN_OPTION})", *vnotes, ISOLATION_CAVEAT),
            extras=extras,
        )


__all__ = ["GAIN_OPTION", "disturbance_estimate"]
