"""Flexible-joint observers of Section VI besides the link momentum observer (momentum.py).

total-momentum, eq. 70: r = K_O (p_tot - int (tau_m - beta(q, dq) + r) ds - p_tot(0)) with
p_tot = M(q) dq + B dtheta (eq. 69). From eqs. 23-24, dp_tot/dt = tau_m - beta + tau_ext - tau_F,theta,
so r = K_O/(s+K_O) (tau_ext - tau_F,theta): no torque sensor needed, but motor friction enters.

motor-friction, the residual on the motor dynamics (eq. 17, B ddtheta + tau_J = tau_m - tau_F,theta):
r = K_O/(s+K_O) tau_F,theta, a model-less estimate of the motor-side friction ([67] in the
survey). tau_ext does not enter eq. 17: it is not a collision monitor, and does not isolate.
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
    first_order_observer,
    high_pass,
    joint_gains,
    link_state,
    missing_signals,
    register,
)
from collide.monitors.common import bandpass_variant, missing_link_state
from collide.monitors.momentum import momentum_and_beta
from collide.monitors.optiontypes import VariantOptions
from collide.robot import RobotModel
from collide.signals import Recording


def motor_inertia(rec: Recording, settings: MonitorSettings) -> FloatArray | None:
    """B (n,) [kg m^2] from settings.motor_inertia, else rec.meta["motor_inertia"], else None."""
    b = settings.motor_inertia if settings.motor_inertia is not None else rec.meta.get("motor_inertia")
    if b is None:
        return None
    out = np.asarray(b, dtype=np.float64).ravel()
    if out.shape != (rec.n_joints,):
        raise MonitorError(f"motor inertia B has {out.size} values, the log {rec.n_joints} joints")
    return out


def _motor_velocity(rec: Recording) -> tuple[FloatArray, str]:
    if rec.has("dtheta"):
        return rec["dtheta"], "dtheta measured"
    return backward_derivative(rec["theta"], rec.dt_s), "dtheta differentiated (backward, causal)"


def _variant(name: str, r: FloatArray, dt: float, settings: MonitorSettings) -> tuple[FloatArray, tuple[str, ...]]:
    if settings.variant == "raw":
        return r, ()
    if settings.variant == "highpass":
        return high_pass(r, dt, joint_gains(settings, r.shape[1])), ("mu' = s/(s+k_O) (eq. 55)",)
    if settings.variant == "bandpass":
        mu, _, notes = bandpass_variant(r, dt, settings, owner=name)
        return mu, notes
    raise MonitorError(f"monitor '{name}' has no variant '{settings.variant}' (known: raw, highpass, bandpass)")


def _missing_b(rec: Recording, settings: MonitorSettings) -> str | None:
    if settings.motor_inertia is None and rec.meta.get("motor_inertia") is None:
        return "needs the motor inertia B (--motor-inertia, or the log's motor_inertia)"
    return None


@register
class TotalMomentumObserver:
    """Total momentum observer, eq. 70: p_tot = M dq + B dtheta, driven by tau_m (no tau_J)."""

    name: ClassVar[str] = "total-momentum"
    Options: ClassVar[type[VariantOptions]] = VariantOptions
    needs: ClassVar[tuple[str, ...]] = ("tau_m", "theta", "dtheta", "q|q_hat", "B")
    summary: ClassVar[str] = "total momentum observer, eq. 70: no torque sensor, sees motor friction"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        if settings.variant not in ("raw", "highpass", "bandpass"):
            return f"variant '{settings.variant}' not available for {self.name} (raw, highpass, bandpass)"
        return (
            missing_signals(rec, ("tau_m", "theta")) or missing_link_state(rec, settings) or _missing_b(rec, settings)
        )

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        dtheta, how_theta = _motor_velocity(rec)
        b = motor_inertia(rec, settings)
        assert b is not None  # missing() checked
        p, beta = momentum_and_beta(robot, q, dq, rec.dt_s, settings.beta_method)  # eqs. 9, 43
        p_tot = p + b * dtheta  # eq. 69
        r = first_order_observer(p_tot, rec["tau_m"] - beta, rec.dt_s, joint_gains(settings, robot.n))  # eq. 70
        mu, notes = _variant(self.name, r, rec.dt_s, settings)
        return MonitorResult(
            self.name,
            mu,
            notes=(how, how_theta, "r ~ tau_ext - tau_F,theta: motor friction enters (Section VI)", *notes),
            extras={"residual": r},
        )


@register
class MotorFrictionObserver:
    """Residual of the motor dynamics (eq. 17): estimates the motor friction tau_F,theta."""

    name: ClassVar[str] = "motor-friction"
    Options: ClassVar[type[VariantOptions]] = VariantOptions
    needs: ClassVar[tuple[str, ...]] = ("tau_m", "tau_J", "theta", "dtheta", "B")
    summary: ClassVar[str] = "motor-side residual, eq. 17: estimates tau_F,theta, blind to tau_ext"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        if settings.variant not in ("raw", "highpass", "bandpass"):
            return f"variant '{settings.variant}' not available for {self.name} (raw, highpass, bandpass)"
        return missing_signals(rec, ("tau_m", "tau_J", "theta")) or _missing_b(rec, settings)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        dtheta, how_theta = _motor_velocity(rec)
        b = motor_inertia(rec, settings)
        assert b is not None
        p_theta = b * dtheta  # eq. 21
        # dp_theta/dt = tau_m - tau_J - tau_F,theta (eq. 24): observe -p_theta so r -> +tau_F,theta
        r = first_order_observer(-p_theta, rec["tau_J"] - rec["tau_m"], rec.dt_s, joint_gains(settings, robot.n))
        mu, notes = _variant(self.name, r, rec.dt_s, settings)
        return MonitorResult(
            self.name,
            mu,
            isolates=False,
            notes=(how_theta, "r ~ tau_F,theta (motor friction), not tau_ext: tau_ext is absent from eq. 17", *notes),
            extras={"residual": r},
        )


__all__ = ["motor_inertia"]
