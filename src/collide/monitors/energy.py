"""Energy observer (Section III-A): a scalar estimate of the external power P_ext = dq^T tau_ext.

eq. 26: r = k_O (E(t) - int_0^t (dq^T tau + r) ds - E(0)), E = T + U_g; its dynamics (eq. 27)
dr/dt = k_O (dq^T tau_ext - r) make it blind when dq = 0 and when F_ext is orthogonal to the
contact velocity (eq. 30). No isolation.

The kinetic-energy form (eq. 28, settings.options["energy_form"] = "kinetic") replaces U_g by
the integral of dq^T g (eq. 29): r = k_O (T - int (dq^T (tau - g) + r) ds - T(0)). The survey
prints "+ g_hat" in eq. 28; with its eq. 5 (g on the left-hand side) dT/dt = dq^T (tau + tau_ext - g),
so the consistent sign is minus, which is what makes (28) equal to (26) through (29).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pinocchio as pin

from collide.errors import MonitorError
from collide.monitors.base import (
    FloatArray,
    MonitorResult,
    MonitorSettings,
    first_order_observer,
    high_pass,
    link_state,
    register,
    uniform_gain,
)
from collide.monitors.common import (
    TorqueVariantOptions,
    bandpass_variant,
    missing_link_state,
    missing_torque,
    missing_variant,
    torque_signal,
)
from collide.monitors.optiontypes import choice
from collide.robot import RobotModel
from collide.signals import Recording

ENERGY_FORMS = ("total", "kinetic")


@dataclass(frozen=True)
class EnergyOptions(TorqueVariantOptions):
    energy_form: str = choice(*ENERGY_FORMS, help="E = T + U_g (eq. 26) or T with the integral of dq^T g (eq. 28)")


def potential_energy(robot: RobotModel, q: FloatArray) -> FloatArray:
    """U_g(q) [J] for every sample, (N,). One Pinocchio call per sample (no batched version)."""
    model, data = robot.model, robot.data
    out = np.empty(q.shape[0])
    for k in range(q.shape[0]):
        out[k] = pin.computePotentialEnergy(model, data, q[k])
    return out


def energy_residual(
    robot: RobotModel,
    q: FloatArray,
    dq: FloatArray,
    tau: FloatArray,
    dt: float,
    k_o: float,
    form: str = "total",
) -> FloatArray:
    """r of eq. 26 (form "total") or eq. 28 (form "kinetic"), (N, 1) [W].

    Both are the first-order filter r = k_O / (s + k_O) (dE/dt - dq^T tau), discretized as
    base.first_order_observer does for the momentum observer.
    """
    kinetic = 0.5 * np.einsum("ki,ki->k", dq, robot.momentum(q, dq))  # T = 1/2 dq^T M dq
    if form == "total":
        energy = kinetic + potential_energy(robot, q)  # E = T + U_g, eq. 7
        power = np.einsum("ki,ki->k", dq, tau)  # dq^T tau
    elif form == "kinetic":
        energy = kinetic
        power = np.einsum("ki,ki->k", dq, tau - robot.gravity(q))  # dq^T (tau - g), eq. 29
    else:
        raise MonitorError(f"unknown energy_form '{form}' (known: {', '.join(ENERGY_FORMS)})")
    return first_order_observer(energy[:, None], power[:, None], dt, k_o)


@register
class EnergyObserver:
    """Energy observer, eq. 26 (or its kinetic form, eq. 28): scalar, no isolation."""

    name: ClassVar[str] = "energy"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "energy observer, eq. 26: r = k_O/(s+k_O) dq^T tau_ext, blind at rest"
    Options: ClassVar[type[EnergyOptions]] = EnergyOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        if not uniform_gain(settings):
            return "per-joint K_O does not apply to the scalar energy observer (eq. 26); give one --k-o value"
        return (
            missing_variant(rec, settings, self.name, supports_difference=False)
            or missing_torque(rec, settings, self.name)
            or missing_link_state(rec, settings)
        )

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        form = settings.options_of(EnergyOptions, self.name).energy_form
        q, dq, how = link_state(rec, settings)
        tau, note = torque_signal(rec, settings, owner=self.name)
        r = energy_residual(robot, q, dq, tau, rec.dt_s, settings.k_o, form)
        notes = [how, note, f"form: {'eq. 28 (kinetic energy)' if form == 'kinetic' else 'eq. 26 (T + U_g)'}"]
        mu = r
        if settings.variant == "highpass":
            mu = high_pass(r, rec.dt_s, settings.k_o)
            notes.append("mu' = s/(s+k_O) P_ext (eq. 55)")
        elif settings.variant == "bandpass":
            mu, _, bnotes = bandpass_variant(r, rec.dt_s, settings, owner=self.name)
            notes.extend(bnotes)
        elif settings.variant != "raw":
            raise MonitorError(f"monitor 'energy' has no variant '{settings.variant}' (known: raw, highpass, bandpass)")
        notes.append("blind when dq = 0 or F_ext orthogonal to the contact velocity (eq. 30)")
        return MonitorResult(
            self.name,
            mu,
            unit="W",
            per_joint=False,
            isolates=False,
            notes=tuple(notes),
            extras={"residual": r},
        )


__all__ = ["ENERGY_FORMS", "EnergyOptions", "energy_residual", "potential_energy"]
