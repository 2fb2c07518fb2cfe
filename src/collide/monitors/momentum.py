"""Momentum observers: rigid (eqs. 44-46) and link-side for flexible joints (eq. 67).

Both give r = k_o / (s + k_o) tau_ext componentwise (eqs. 47-48, 68): a decoupled first-order
estimate of the external joint torque, sensitive at rest and for any force direction.
"""

from __future__ import annotations

from typing import Callable, ClassVar


from collide.errors import MonitorError
from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    first_order_observer,
    high_pass,
    link_state,
    missing_signals,
    register,
)
from collide.robot import RobotModel
from collide.signals import Recording


def _beta_rnea(robot: RobotModel, q: FloatArray, dq: FloatArray, dt: float) -> FloatArray:
    """beta = g - C^T dq via batched RNEA and a directional derivative of M (robot.py)."""
    return robot.beta(q, dq)


BETA_METHODS: dict[str, Callable[[RobotModel, FloatArray, FloatArray, float], FloatArray]] = {
    "rnea": _beta_rnea,
}


def momentum_residual(
    robot: RobotModel,
    q: FloatArray,
    dq: FloatArray,
    tau: FloatArray,
    dt: float,
    settings: MonitorSettings,
) -> FloatArray:
    """r of eq. 46 (tau = tau_m) or eq. 67 (tau = tau_J), (N, n)."""
    try:
        beta_fn = BETA_METHODS[settings.beta_method]
    except KeyError:
        raise MonitorError(
            f"unknown beta method '{settings.beta_method}' (known: {', '.join(BETA_METHODS)})"
        ) from None
    p = robot.momentum(q, dq)  # p = M(q) dq, eq. 9
    beta = beta_fn(robot, q, dq, dt)  # eq. 43
    return first_order_observer(p, tau - beta, dt, settings.k_o)


def _apply_variant(
    name: str, r: FloatArray, dt: float, settings: MonitorSettings
) -> tuple[FloatArray, dict[str, FloatArray], tuple[str, ...]]:
    """Return (mu, extras, notes) for the chosen monitoring signal variant."""
    extras: dict[str, FloatArray] = {"residual": r}
    if settings.variant == "raw":
        return r, extras, ()
    if settings.variant == "highpass":
        return high_pass(r, dt, settings.k_o), extras, ("mu' = s/(s+k_O) tau_ext (eq. 55)",)
    raise MonitorError(f"monitor '{name}' has no variant '{settings.variant}' (known: raw, highpass)")


@register
class MomentumObserver:
    """Generalized momentum observer for rigid robots with motor torque (eq. 46)."""

    name: ClassVar[str] = "momentum"
    needs: ClassVar[tuple[str, ...]] = ("tau_m", "q", "dq")
    summary: ClassVar[str] = "momentum observer, eq. 46: r = K_O/(s+K_O) tau_ext"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return missing_signals(rec, ("tau_m", "q"))

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        r = momentum_residual(robot, q, dq, rec["tau_m"], rec.dt_s, settings)
        mu, extras, notes = _apply_variant(self.name, r, rec.dt_s, settings)
        return MonitorResult(self.name, mu, notes=(how, *notes), extras=extras)


@register
class LinkMomentumObserver:
    """Link-side momentum observer for flexible joints with joint torque sensing (eq. 67)."""

    name: ClassVar[str] = "link-momentum"
    needs: ClassVar[tuple[str, ...]] = ("tau_J", "q", "dq")
    summary: ClassVar[str] = "link momentum observer, eq. 67: independent of motor friction"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        if not rec.has("tau_J"):
            return missing_signals(rec, ("tau_J",))
        if rec.has("q"):
            return None
        if rec.has("theta") and (settings.joint_stiffness or rec.meta.get("joint_stiffness")):
            return None
        return "needs q, or theta with a joint stiffness (--stiffness) for q_hat (eq. 25)"

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        r = momentum_residual(robot, q, dq, rec["tau_J"], rec.dt_s, settings)
        mu, extras, notes = _apply_variant(self.name, r, rec.dt_s, settings)
        return MonitorResult(self.name, mu, notes=(how, *notes), extras=extras)


def default_monitor(rec: Recording) -> str:
    """The observer that fits the signals: link-momentum with tau_J, else momentum."""
    if rec.has("tau_J"):
        return "link-momentum"
    if rec.has("tau_m"):
        return "momentum"
    raise MonitorError(
        f"{rec.path or 'log'} has neither tau_m nor tau_J; bind one with --signal tau_m=/topic.field"
    )


__all__ = ["BETA_METHODS", "default_monitor", "momentum_residual"]
