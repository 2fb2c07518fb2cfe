"""Filtered-dynamics observer (ext_observer's FDynObserver; Mamedov & Mikhel 2020).

The dynamics dp/dt = tau - beta + tau_ext (eqs. 9, 43) are passed through a first-order
low-pass F(s) = w / (s + w), which removes the derivative of p from the estimate:

    tau_ext_hat = F(s) (s p - tau + beta) = w p - w^2 / (s + w) p + w / (s + w) (beta - tau)

so that tau_ext_hat = w / (s + w) tau_ext: in continuous time the same transfer function as the
momentum observer's (eq. 48) with K_O = w; what differs is the discretization. As in ext_observer
both filters are bilinear (Tustin) with the corner prewarped to w: with W = tan(w T_s / 2),
F_1(z) = W / (1 + W) (1 + z^-1) / (1 - a z^-1) and F_2(z) = -(2 / T_s) W^2 / (1 + W) (same
denominator), a = (1 - W) / (1 + W). Both start settled on the first sample, and the estimate is 0
there. ext_observer adds w p; here it is w_c p with w_c = (2 / T_s) W, the analog corner of the
prewarped filters, so that a constant p gives exactly 0 (w and w_c differ by w^3 T_s^2 / 12).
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
    pole_filter,
)
from collide.monitors.optiontypes import numbers, per_joint
from collide.robot import RobotModel
from collide.signals import Recording

CUTOFF_OPTION = "filtered_dynamics_cutoff"  # w [rad/s] per joint; default K_O


@dataclass(frozen=True)
class FilteredDynamicsOptions(TorqueVariantOptions):
    filtered_dynamics_cutoff: tuple[float, ...] | None = numbers(
        "cutoff w [rad/s] of the filters, one or one per joint (default: K_O)", minimum=0.0
    )


def filtered_dynamics(
    p: FloatArray, u: FloatArray, dt: float, cutoff: FloatArray, carry: Carry | None = None
) -> FloatArray:
    """tau_ext_hat of the filtered dynamics (module docstring), (N, n).

    p: (N, n) momentum; u: (N, n) tau - beta; cutoff: (n,) w [rad/s] per joint. carry: a time
    chunk's state (ChunkState.carry: the last p, u and filter output y), continued and updated.
    """
    out = np.zeros_like(p)
    if p.shape[0] == 0:
        return out
    w_t = np.tan(0.5 * cutoff * dt)  # prewarped corner, W
    a = (1.0 - w_t) / (1.0 + w_t)
    k_1 = w_t / (1.0 + w_t)  # F_1 numerator, on beta - tau = -u
    k_2 = -(2.0 / dt) * w_t**2 / (1.0 + w_t)  # F_2 numerator, on p
    w_c = (2.0 / dt) * w_t
    # both filters share the pole a: one recursion on the sum of their inputs, y_k = a y_{k-1} + v_k
    v = np.empty_like(p)
    v[1:] = k_1 * -(u[1:] + u[:-1]) + k_2 * (p[1:] + p[:-1])
    if carry:  # a later chunk: the recursion continues from the previous chunk's last sample
        v[0] = k_1 * -(u[0] + carry["u"]) + k_2 * (p[0] + carry["p"])
        y = pole_filter(v, a, carry["y"])
        out[:] = y + w_c * p
    else:
        v[0] = -u[0] - w_c * p[0]  # F_1 settled on -u_0, F_2 on p_0 (their steady outputs)
        y = pole_filter(v, a)
        out[1:] = y[1:] + w_c * p[1:]  # the estimate is 0 at the first sample
    if carry is not None:
        carry.update(p=p[-1].copy(), u=u[-1].copy(), y=y[-1].copy())
    return out


@register
class FilteredDynamicsObserver(ExternalTorqueObserver):
    """Filtered dynamics: tau_ext_hat = w/(s+w) (dp/dt - tau + beta), Tustin filters (ext_observer)."""

    name: ClassVar[str] = "filtered-dynamics"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "filtered dynamics (ext_observer): w/(s+w) tau_ext by Tustin filters, w = K_O"
    Options: ClassVar[type[FilteredDynamicsOptions]] = FilteredDynamicsOptions

    def _run(
        self, rec: Recording, robot: RobotModel, settings: MonitorSettings, dt: float, carry: Carry | None
    ) -> MonitorResult:
        p, u, tau, notes = momentum_inputs(rec, robot, settings, owner=self.name)
        given = settings.options_of(FilteredDynamicsOptions, self.name).filtered_dynamics_cutoff
        cutoff = observer_gains(settings, robot.n) if given is None else per_joint(given, robot.n, CUTOFF_OPTION)
        r = filtered_dynamics(p, u, dt, cutoff, carry)
        mu, extras, vnotes = apply_variant(self.name, r, rec, robot, settings, tau)
        cut = ", ".join(f"{c:g}" for c in np.unique(cutoff))
        return MonitorResult(
            self.name,
            mu,
            notes=(*notes, f"Tustin first-order filters, w = {cut} rad/s ({CUTOFF_OPTION})", *vnotes),
            extras=extras,
        )


__all__ = ["CUTOFF_OPTION", "filtered_dynamics"]
