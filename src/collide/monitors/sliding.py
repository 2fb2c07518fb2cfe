"""Sliding-mode momentum observer (ext_observer's SlidingModeObserver, after Garofalo et al. 2019).

A super-twisting observer of the momentum p = M(q) dq (eq. 9), with linear terms, per joint:

    e = p_hat - p,  s = sign(e) (tanh(e / b) with a boundary layer b > 0, ext_observer: b = 1/50)
    dp_hat/dt = tau - beta + sigma - T_2 e - T_1 sqrt|e| s        (dp/dt = tau - beta + tau_ext, eq. 43)
    dsigma/dt = -S_1 s - S_2 e,        tau_ext_hat = sigma.

For tau_ext with |d tau_ext / dt| below a bound set by S_1 the error e and sigma - tau_ext reach 0
in finite time (super-twisting, Levant / Moreno), unlike the exponential approach of the linear
observers. Discretized as ext_observer (explicit Euler, sigma_k returned before its update from
e_k), the sliding is approximate: sigma chatters about tau_ext by O(S_1 T_s) (|sigma_k+1 - sigma_k|
<= T_s (S_1 + S_2 |e_k|)), the error e by O(T_s^2).

Defaults: the linear part critically damped at the observer bandwidth, S_2 = K_O^2, T_2 = 2 K_O
(e'' + T_2 e' + S_2 e = -d tau_ext/dt once linearized); S_1 = 20 N m/s, T_1 = 2 sqrt(S_1) and
b = 0.02 N m s, ext_observer's example values. Options sliding_s1, sliding_t1, sliding_s2,
sliding_t2 (one or n values), sliding_boundary (0 = the sign function).

The super-twisting law is nonlinear in the state, so it runs as a per-sample recursion over the
batched p and tau - beta, each step vectorised across the joints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from collide.monitors.base import FloatArray, MonitorResult, MonitorSettings, register
from collide.monitors.common import (
    TorqueVariantOptions,
    apply_variant,
)
from collide.monitors.extobs import (
    Carry,
    ExternalTorqueObserver,
    momentum_inputs,
    observer_gains,
    option_float,
    option_gains,
)
from collide.monitors.optiontypes import numbers, optional_number
from collide.robot import RobotModel
from collide.signals import Recording

S1_OPTION, T1_OPTION = "sliding_s1", "sliding_t1"
S2_OPTION, T2_OPTION = "sliding_s2", "sliding_t2"
BOUNDARY_OPTION = "sliding_boundary"
DEFAULT_S1 = 20.0  # N m / s (ext_observer's example)
DEFAULT_BOUNDARY = 0.02  # N m s: ext_observer's tanh(50 e)


@dataclass(frozen=True)
class SlidingModeOptions(TorqueVariantOptions):
    sliding_s1: tuple[float, ...] | None = numbers("S_1 [N m / s], one or one per joint (default 20)", strict=False)
    sliding_t1: tuple[float, ...] | None = numbers("T_1, one or one per joint (default 2 sqrt(S_1))", strict=False)
    sliding_s2: tuple[float, ...] | None = numbers("S_2, one or one per joint (default K_O^2)", strict=False)
    sliding_t2: tuple[float, ...] | None = numbers("T_2, one or one per joint (default 2 K_O)", strict=False)
    sliding_boundary: float | None = optional_number(
        "boundary layer [N m s] of the sign function (default 0.02)", strict=False
    )


def sliding_mode(
    p: FloatArray,
    u: FloatArray,
    dt: float,
    gains: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    boundary: float,
    carry: Carry | None = None,
) -> FloatArray:
    """sigma (N, n) of the super-twisting observer (module docstring); p, u = tau - beta (N, n).

    gains: (T_1, S_1, T_2, S_2), each (n,). carry: a time chunk's state (ChunkState.carry: p_hat
    and sigma after the previous chunk's last sample), continued and updated.
    """
    t_1, s_1, t_2, s_2 = (np.asarray(g, dtype=np.float64) * dt for g in gains)  # times T_s once
    n_samples, n = p.shape
    out = np.empty_like(p)
    if n_samples == 0:
        return out
    # in the error e_k = p_hat_k - p_k: e_k+1 = (1 - T_2 T_s) e_k + T_s sigma_k - T_1 T_s sqrt|e_k| s_k + drive_k,
    # drive_k = u_k T_s - (p_k+1 - p_k); e_0 = 0 (ext_observer starts p_hat = p), sigma_0 = 0
    drive = u * dt
    drive[:-1] -= np.diff(p, axis=0)
    drive[-1] += p[-1]  # the last step leaves p_hat itself in e (the next p is the next chunk's)
    keep = 1.0 - t_2
    inv_b = 1.0 / boundary if boundary > 0 else 0.0
    e, sigma, s, w, e_next = (np.zeros(n) for _ in range(5))
    if carry:
        e = carry["p_hat"] - p[0]
        sigma = carry["sigma"].copy()
    for k in range(n_samples):  # nonlinear: one step per sample, vectorised over joints, no temporaries
        out[k] = sigma
        if boundary > 0:
            np.multiply(e, inv_b, out=s)
            np.tanh(s, out=s)
        else:
            np.sign(e, out=s)
        np.abs(e, out=w)
        np.sqrt(w, out=w)
        w *= t_1
        w *= s  # T_1 T_s sqrt|e| s
        np.multiply(e, keep, out=e_next)
        e_next += drive[k]
        e_next -= w
        np.multiply(sigma, dt, out=w)
        e_next += w
        np.multiply(e, s_2, out=w)
        sigma -= w
        np.multiply(s, s_1, out=w)
        sigma -= w
        e, e_next = e_next, e
    if carry is not None:
        carry.update(p_hat=e.copy(), sigma=sigma.copy())  # e holds p_hat after the last step
    return out


@register
class SlidingModeObserver(ExternalTorqueObserver):
    """Super-twisting sliding-mode momentum observer (Garofalo et al. 2019, ext_observer)."""

    name: ClassVar[str] = "sliding-mode"
    Options: ClassVar[type[SlidingModeOptions]] = SlidingModeOptions
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "sliding-mode observer (ext_observer): super-twisting on p, finite-time convergence"

    def _run(
        self, rec: Recording, robot: RobotModel, settings: MonitorSettings, dt: float, carry: Carry | None
    ) -> MonitorResult:
        n = robot.n
        k_o = observer_gains(settings, n)
        s_1 = option_gains(settings, S1_OPTION, np.full(n, DEFAULT_S1), strict=False, owner=self.name)
        t_1 = option_gains(settings, T1_OPTION, 2.0 * np.sqrt(s_1), strict=False, owner=self.name)
        s_2 = option_gains(settings, S2_OPTION, k_o**2, strict=False, owner=self.name)
        t_2 = option_gains(settings, T2_OPTION, 2.0 * k_o, strict=False, owner=self.name)
        boundary = option_float(settings, BOUNDARY_OPTION, DEFAULT_BOUNDARY, strict=False, owner=self.name)
        p, u, tau, notes = momentum_inputs(rec, robot, settings, owner=self.name)
        sigma = sliding_mode(p, u, dt, (t_1, s_1, t_2, s_2), boundary, carry)
        mu, extras, vnotes = apply_variant(self.name, sigma, rec, robot, settings, tau)
        layer = f"tanh(e/{boundary:g})" if boundary > 0 else "sign(e)"
        return MonitorResult(
            self.name,
            mu,
            notes=(*notes, f"super-twisting, explicit Euler, {layer}; chatter O(S_1 T_s)", *vnotes),
            extras=extras,
        )


__all__ = ["sliding_mode"]
