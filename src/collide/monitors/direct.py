"""Algebraic estimates of tau_ext: direct estimation (eq. 31) and inverse dynamics (eqs. 33-34).

Direct: tau_ext_hat = M(q) ddq + C(q, dq) dq + g(q) - tau, with ddq by numerical differentiation
of dq. Filter (documented choice): ddq by central differences of dq (settings.options["ddq"] =
"central", second order, one sample of look-ahead; or "backward", causal, half a sample late),
then the whole estimate low-passed by k_O / (s + k_O) (settings.options["direct_filter"] =
"observer", the default, the same bandwidth as the observers so their delays compare; "none"
gives eq. 31 unfiltered, exact on noise-free logs up to the O(dt^2) error of the difference).

Inverse dynamics: tau_ext_hat = tau_ff - tau, tau_ff = M(q_d) ddq_d + C(q_d, dq_d) dq_d + g(q_d);
valid only while q ~ q_d (eq. 32), i.e. before the contact has pushed the robot off its path.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    backward_derivative,
    derivative,
    joint_gains,
    link_state,
    register,
)
from collide.monitors.common import (
    desired_trajectory,
    inverse_dynamics_estimate,
    lowpass_first_order,
    missing_link_state,
    missing_torque,
    torque_signal,
)
from collide.robot import RobotModel
from collide.signals import Recording


def acceleration(dq: FloatArray, dt: float, method: str = "central") -> FloatArray:
    """ddq from dq (N, n): central differences (one-sided at the ends) or backward differences."""
    if method == "central":
        return derivative(dq, dt)
    if method == "backward":
        return backward_derivative(dq, dt)
    raise MonitorError(f"unknown ddq method '{method}' (known: central, backward)")


def direct_estimate(
    robot: RobotModel, q: FloatArray, dq: FloatArray, tau: FloatArray, dt: float, ddq_method: str = "central"
) -> FloatArray:
    """eq. 31 unfiltered: M(q) ddq + C(q, dq) dq + g(q) - tau, (N, n)."""
    ddq = acceleration(dq, dt, ddq_method)
    return robot.inverse_dynamics(q, dq, ddq) - tau


@register
class DirectEstimation:
    """Direct estimation of tau_ext, eq. 31, with ddq by numerical differentiation."""

    name: ClassVar[str] = "direct"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq", "ddq (differentiated)")
    summary: ClassVar[str] = "direct estimation, eq. 31: full dynamics with differentiated ddq"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return missing_torque(rec, settings) or missing_link_state(rec, settings)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings)
        method = str(settings.options.get("ddq", "central"))
        raw = direct_estimate(robot, q, dq, tau, rec.dt_s, method)
        filt = str(settings.options.get("direct_filter", "observer"))
        notes = [how, note, f"ddq: {method} difference of dq"]
        if filt == "observer":
            gains = joint_gains(settings, raw.shape[1])
            mu = lowpass_first_order(raw, rec.dt_s, gains)
            notes.append(
                f"estimate low-passed by k_O/(s+k_O), k_O = {', '.join(f'{g:g}' for g in np.unique(gains))} 1/s"
            )
        elif filt == "none":
            mu = raw
            notes.append("unfiltered")
        else:
            raise MonitorError(f"unknown direct_filter '{filt}' (known: observer, none)")
        return MonitorResult(self.name, mu, notes=tuple(notes), extras={"unfiltered": raw})


@register
class InverseDynamics:
    """Monitoring via inverse dynamics of the desired trajectory, eqs. 33-34."""

    name: ClassVar[str] = "inverse-dynamics"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q_d", "dq_d", "ddq_d")
    summary: ClassVar[str] = "inverse dynamics, eqs. 33-34: tau_ff(q_d) - tau, valid while q ~ q_d"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        reason = missing_torque(rec, settings)
        if reason is not None:
            return reason
        if not rec.has("q_d"):
            return "needs the desired trajectory q_d (and dq_d, ddq_d); bind with --signal q_d=/topic.field"
        return None

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        tau, note = torque_signal(rec, settings)
        *_, how = desired_trajectory(rec)
        mu = inverse_dynamics_estimate(robot, rec, tau)
        notes = [note, how, "valid only while q ~ q_d (eq. 32): a monitor, not an estimator"]
        extras: dict[str, FloatArray] = {}
        if rec.has("q"):
            err = np.abs(rec["q"] - rec["q_d"])
            extras["tracking_error"] = err
            notes.append(f"max |q - q_d| = {float(err.max()):.3g} rad")
        return MonitorResult(self.name, mu, notes=tuple(notes), extras=extras)


__all__ = ["acceleration", "direct_estimate"]
