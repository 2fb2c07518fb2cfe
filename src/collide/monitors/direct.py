"""Algebraic estimates of tau_ext: direct estimation (eq. 31) and inverse dynamics (eqs. 33-34).

Direct: tau_ext_hat = M(q) ddq + C(q, dq) dq + g(q) - tau, with ddq by numerical differentiation
of dq. eq. 31 leaves the differentiation and the filter open; by default the direct estimate is
what a robot could compute online, filtered exactly as the momentum observer is, so that the two
compare on the physics and not on the filtering (with the former non-causal central ddq and an
extra two-sample mean, direct's residual on collision-free motion was half of momentum's):
- ddq: settings.options["ddq"] = "backward" (default, causal: (dq_k - dq_{k-1}) / dt) or "central"
  (second order, one sample of look-ahead: not online);
- settings.options["direct_filter"] = "observer" (default): k_O / (s + k_O) discretised as the
  momentum observer's r_k = a r_{k-1} + (1 - a) d_k, a = exp(-k_O dt) (eqs. 46-48), with
  d_k = M(q_k) ddq_k + [(n - tau)_k + (n - tau)_{k-1}] / 2, n = C(q, dq) dq + g(q): the same
  difference of the velocity and the same interval mean of the torques, started at r_0 = 0;
  "interval-mean" (the former default): the whole estimate's interval mean through that filter,
  started settled on the first sample; "none": eq. 31 unfiltered, exact on noise-free logs up to
  the O(dt) error of the difference.

Inverse dynamics: tau_ext_hat = tau_ff - tau, tau_ff = M(q_d) ddq_d + C(q_d, dq_d) dq_d + g(q_d);
valid only while q ~ q_d (eq. 32), i.e. before the contact has pushed the robot off its path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    backward_derivative,
    derivative,
    first_order_filter,
    joint_gains,
    link_state,
    register,
)
from collide.monitors.common import (
    TorqueOptions,
    desired_trajectory,
    inverse_dynamics_estimate,
    lowpass_first_order,
    missing_link_state,
    missing_torque,
    torque_signal,
)
from collide.monitors.optiontypes import choice
from collide.robot import RobotModel
from collide.signals import Recording


@dataclass(frozen=True)
class DirectOptions(TorqueOptions):
    ddq: str = choice("backward", "central", help="ddq from dq: backward differences (causal), or central")
    direct_filter: str = choice(
        "observer",
        "interval-mean",
        "none",
        help="k_O/(s+k_O) as the momentum observer, the former interval mean, or eq. 31 raw",
    )


def acceleration(dq: FloatArray, dt: float, method: str = "backward") -> FloatArray:
    """ddq from dq (N, n): central differences (one-sided at the ends) or backward differences."""
    if method == "central":
        return derivative(dq, dt)
    if method == "backward":
        return backward_derivative(dq, dt)
    raise MonitorError(f"unknown ddq method '{method}' (known: central, backward)")


def direct_estimate(
    robot: RobotModel, q: FloatArray, dq: FloatArray, tau: FloatArray, dt: float, ddq_method: str = "backward"
) -> FloatArray:
    """eq. 31 unfiltered: M(q) ddq + C(q, dq) dq + g(q) - tau, (N, n)."""
    ddq = acceleration(dq, dt, ddq_method)
    return robot.inverse_dynamics(q, dq, ddq) - tau


def observer_filtered(
    robot: RobotModel, q: FloatArray, dq: FloatArray, tau: FloatArray, raw: FloatArray, dt: float, gains: FloatArray
) -> FloatArray:
    """eq. 31 through k_O / (s + k_O) discretised as the momentum observer (module docstring).

    raw: (N, n) the unfiltered estimate M ddq + n - tau; gains: (n,) k_O per joint.
    """
    if raw.shape[0] < 2:
        return np.zeros_like(raw)
    rest = robot.inverse_dynamics(q, dq, np.zeros_like(dq)) - tau  # n(q, dq) - tau
    drive = raw - rest  # M(q_k) ddq_k
    drive[1:] += 0.5 * (rest[1:] + rest[:-1])  # the torques' interval mean, as the observer's (u_k-1 + u_k) / 2
    drive[0] = 0.0  # r_0 = 0, as the observer (eq. 46)
    out = np.empty_like(raw)
    for gain in np.unique(gains):
        cols = np.flatnonzero(gains == gain)
        out[:, cols] = first_order_filter(drive[:, cols], float(np.exp(-gain * dt)))
    return out


@register
class DirectEstimation:
    """Direct estimation of tau_ext, eq. 31, with ddq by numerical differentiation."""

    name: ClassVar[str] = "direct"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq", "ddq (differentiated)")
    summary: ClassVar[str] = "direct estimation, eq. 31: full dynamics with differentiated ddq"
    Options: ClassVar[type[DirectOptions]] = DirectOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return missing_torque(rec, settings, self.name) or missing_link_state(rec, settings)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings, owner=self.name)
        options = settings.options_of(DirectOptions, self.name)
        method = options.ddq
        raw = direct_estimate(robot, q, dq, tau, rec.dt_s, method)
        filt = options.direct_filter
        notes = [how, note, f"ddq: {method} difference of dq"]
        gains = joint_gains(settings, raw.shape[1])
        k_text = ", ".join(f"{g:g}" for g in np.unique(gains))
        if filt == "observer":
            mu = observer_filtered(robot, q, dq, tau, raw, rec.dt_s, gains)
            notes.append(f"k_O/(s+k_O) discretised as the momentum observer's, k_O = {k_text} 1/s")
        elif filt == "interval-mean":
            mu = lowpass_first_order(raw, rec.dt_s, gains)
            notes.append(f"estimate's interval mean low-passed by k_O/(s+k_O), k_O = {k_text} 1/s")
        elif filt == "none":
            mu = raw
            notes.append("unfiltered")
        else:
            raise MonitorError(f"unknown direct_filter '{filt}' (known: observer, interval-mean, none)")
        return MonitorResult(self.name, mu, notes=tuple(notes), extras={"unfiltered": raw})


@register
class InverseDynamics:
    """Monitoring via inverse dynamics of the desired trajectory, eqs. 33-34."""

    name: ClassVar[str] = "inverse-dynamics"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q_d", "dq_d", "ddq_d")
    summary: ClassVar[str] = "inverse dynamics, eqs. 33-34: tau_ff(q_d) - tau, valid while q ~ q_d"
    Options: ClassVar[type[TorqueOptions]] = TorqueOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        reason = missing_torque(rec, settings, self.name)
        if reason is not None:
            return reason
        if not rec.has("q_d"):
            return "needs the desired trajectory q_d (and dq_d, ddq_d); bind with --signal q_d=/topic.field"
        return None

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        tau, note = torque_signal(rec, settings, owner=self.name)
        *_, how = desired_trajectory(rec)
        mu = inverse_dynamics_estimate(robot, rec, tau)
        notes = [note, how, "valid only while q ~ q_d (eq. 32): a monitor, not an estimator"]
        extras: dict[str, FloatArray] = {}
        if rec.has("q"):
            err = np.abs(rec["q"] - rec["q_d"])
            extras["tracking_error"] = err
            notes.append(f"max |q - q_d| = {float(err.max()):.3g} rad")
        return MonitorResult(self.name, mu, notes=tuple(notes), extras=extras)


__all__ = ["DirectOptions", "acceleration", "direct_estimate", "observer_filtered"]
