"""Helpers shared by the monitor families: the torque signal, the desired trajectory, the
inverse-dynamics estimate (eqs. 33-34) and the monitoring-signal variants (eqs. 55-56).

Flexible joints (Section VI, Table II): every method of Section III applies with tau_m replaced
by the joint torque tau_J and q by the link position q (or q_hat, eq. 25). The torque-based
monitors here therefore read `torque_signal`: tau_J when the log has it, else tau_m (or the one
named by settings.options["torque"]), and say which in their result notes.

Friction (collide.friction): with settings.friction set, torque_signal returns tau - tau_F_hat(dq)
(dq the link velocity of base.link_state), eq. 1's dissipative term moved to the input, so every
method it feeds is relieved of the friction the survey says bounds them all but the torque tube
(Section V). The tube compares against raw reference runs, so it must ask compensate=False.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import (
    BANDPASS_HZ,
    FloatArray,
    MonitorSettings,
    backward_derivative,
    band_pass,
    high_pass,
    joint_gains,
    link_state,
    missing_signals,
)
from collide.monitors.optiontypes import MonitorOptions, VariantOptions, choice
from collide.robot import RobotModel
from collide.signals import Recording

TORQUE_SIGNALS = ("tau_J", "tau_m")
VARIANTS = ("raw", "highpass", "difference", "bandpass")
BANDPASS_OPTION = "bandpass_hz"  # lower corner f_1 [Hz] of the band-pass variant


@dataclass(frozen=True)
class TorqueOptions(MonitorOptions):
    """The option of every monitor that reads torque_signal: which torque."""

    torque: str | None = choice(
        *TORQUE_SIGNALS, help="input torque (default: tau_J if logged, else tau_m)", optional=True
    )


@dataclass(frozen=True)
class TorqueVariantOptions(TorqueOptions, VariantOptions):
    """The options of a monitor that reads torque_signal and has the band-pass variant."""


def torque_name(rec: Recording, settings: MonitorSettings, owner: str | None = None) -> str | None:
    """Name of the input torque: owner's option torque, else tau_J if present, else tau_m.

    owner: the monitor (or "friction") whose options are read; None: the plain option torque.
    Returns None when the log has neither (or not the one asked for).
    """
    asked = settings.option(owner, "torque")
    if asked is not None:
        return str(asked) if rec.has(str(asked)) else None
    for name in TORQUE_SIGNALS:
        if rec.has(name):
            return name
    return None


def friction_compensated(tau: FloatArray, dq: FloatArray, settings: MonitorSettings) -> tuple[FloatArray, str | None]:
    """(tau - tau_F_hat(dq), note) with settings.friction, else (tau, None); tau, dq (N, n).

    The note says "friction compensated", for result notes.

    Raises:
        MonitorError: the friction model has another number of joints than tau.
    """
    model = settings.friction
    if model is None:
        return tau, None
    if model.n != tau.shape[1]:
        raise MonitorError(
            f"friction model has {model.n} joints, the torque {tau.shape[1]}; identify it for this robot"
        )
    return tau - model.torque(dq), "friction compensated: tau - tau_F_hat(dq) (eq. 1, collide.friction)"


def torque_signal(
    rec: Recording, settings: MonitorSettings, compensate: bool = True, owner: str | None = None
) -> tuple[FloatArray, str]:
    """(tau, note): the input torque (N, n) and a note naming it, for result notes (owner: torque_name).

    With settings.friction and compensate, tau - tau_F_hat(dq) (friction_compensated), dq from
    base.link_state; a log without the link state keeps tau and says so in the note.

    Raises:
        MonitorError: the log has neither tau_J nor tau_m.
    """
    name = torque_name(rec, settings, owner)
    if name is None:
        raise MonitorError(
            f"{rec.path or 'log'} has neither tau_J nor tau_m; bind one with --signal tau_m=/topic.field"
        )
    if name == "tau_J":
        tau, note = rec["tau_J"], "torque: tau_J (Table II: tau_m replaced by tau_J, Section VI)"
    else:
        tau, note = rec["tau_m"], "torque: tau_m"
    if not compensate or settings.friction is None:
        return tau, note
    try:
        _, dq, _ = link_state(rec, settings)
    except MonitorError:
        return tau, f"{note}; friction not compensated (no link velocity dq)"
    tau, fnote = friction_compensated(tau, dq, settings)
    return tau, f"{note}; {fnote}"


def missing_torque(rec: Recording, settings: MonitorSettings, owner: str | None = None) -> str | None:
    """One-line reason when no usable torque signal is present, else None (owner: torque_name)."""
    if torque_name(rec, settings, owner) is not None:
        return None
    asked = settings.option(owner, "torque")
    if asked is not None:
        return missing_signals(rec, (str(asked),))
    return f"needs tau_J or tau_m (log has {', '.join(sorted(rec.signals)) or 'none'})"


def missing_link_state(rec: Recording, settings: MonitorSettings) -> str | None:
    """Reason when neither q nor (theta, tau_J, stiffness) gives the link position (eq. 25)."""
    if rec.has("q"):
        return None
    if rec.has("theta", "tau_J") and (settings.joint_stiffness or rec.meta.get("joint_stiffness")):
        return None
    return "needs q, or theta and tau_J with a joint stiffness (--stiffness) for q_hat (eq. 25)"


def desired_trajectory(rec: Recording) -> tuple[FloatArray, FloatArray, FloatArray, str]:
    """(q_d, dq_d, ddq_d, note): the desired trajectory, differentiating what the log lacks.

    Raises:
        MonitorError: the log has no q_d.
    """
    if not rec.has("q_d"):
        raise MonitorError("needs the desired trajectory q_d; bind it with --signal q_d=/topic.field")
    q_d = rec["q_d"]
    notes = []
    if rec.has("dq_d"):
        dq_d = rec["dq_d"]
    else:
        dq_d = backward_derivative(q_d, rec.dt_s)
        notes.append("dq_d differentiated (backward, causal)")
    if rec.has("ddq_d"):
        ddq_d = rec["ddq_d"]
    else:
        ddq_d = backward_derivative(dq_d, rec.dt_s)
        notes.append("ddq_d differentiated (backward, causal)")
    return q_d, dq_d, ddq_d, ", ".join(notes) or "q_d, dq_d, ddq_d from the log"


def inverse_dynamics_estimate(robot: RobotModel, rec: Recording, tau: FloatArray) -> FloatArray:
    """tau_ext_hat = tau_ff - tau with tau_ff = M(q_d) ddq_d + C(q_d, dq_d) dq_d + g(q_d), eqs. 33-34.

    tau: (N, n) the applied torque (tau_m, or tau_J for flexible joints, Table II). Returns (N, n).
    """
    q_d, dq_d, ddq_d, _ = desired_trajectory(rec)
    tau_ff = robot.inverse_dynamics(q_d, dq_d, ddq_d)  # eq. 33
    return tau_ff - tau  # eq. 34


def missing_variant(
    rec: Recording, settings: MonitorSettings, name: str, supports_difference: bool = True
) -> str | None:
    """Reason why settings.variant cannot apply to monitor `name` on rec, else None."""
    if settings.variant not in VARIANTS:
        return f"unknown variant '{settings.variant}' (known: {', '.join(VARIANTS)})"
    if settings.variant == "difference":
        if not supports_difference:
            return f"variant 'difference' (eq. 56) applies to per-joint tau_ext observers, not {name}"
        if not rec.has("q_d"):
            return "variant 'difference' (eq. 56) needs the desired trajectory q_d (and dq_d, ddq_d)"
    return None


def apply_variant(
    name: str,
    r: FloatArray,
    rec: Recording,
    robot: RobotModel,
    settings: MonitorSettings,
    tau: FloatArray | None = None,
) -> tuple[FloatArray, dict[str, FloatArray], tuple[str, ...]]:
    """Return (mu, extras, notes) for settings.variant.

    raw: mu = r. highpass: mu' = s/(s+k_O) tau_ext (eq. 55). bandpass: the band s/(s+w_1) r of
    base.band_pass (Section IV-A's filter bank; extras band_low, band_high). difference: mu'' = tau_ext_hat - r
    with tau_ext_hat from inverse dynamics (eqs. 34, 56; needs q_d, valid while q ~ q_d, eq. 32).
    tau: the torque the observer used (needed for "difference").

    Raises:
        MonitorError: unknown variant, or "difference" without tau or q_d.
    """
    extras: dict[str, FloatArray] = {"residual": r}
    if settings.variant == "raw":
        return r, extras, ()
    if settings.variant == "highpass":
        gains = joint_gains(settings, r.shape[1])
        return high_pass(r, rec.dt_s, gains), extras, ("mu' = s/(s+k_O) tau_ext (eq. 55)",)
    if settings.variant == "bandpass":
        return bandpass_variant(r, rec.dt_s, settings, extras, owner=name)
    if settings.variant == "difference":
        if tau is None:
            raise MonitorError(f"monitor '{name}' has no variant 'difference' (known: raw, highpass)")
        tau_hat = inverse_dynamics_estimate(robot, rec, tau)
        extras["tau_ext_invdyn"] = tau_hat
        mu = tau_hat - r  # eq. 56
        return mu, extras, ("mu'' = tau_ext_invdyn - r ~ s/(s+k_O) tau_ext (eq. 56), while q ~ q_d",)
    raise MonitorError(f"monitor '{name}' has no variant '{settings.variant}' (known: {', '.join(VARIANTS)})")


def bandpass_variant(
    r: FloatArray,
    dt: float,
    settings: MonitorSettings,
    extras: dict[str, FloatArray] | None = None,
    owner: str | None = None,
) -> tuple[FloatArray, dict[str, FloatArray], tuple[str, ...]]:
    """(mu, extras, notes) of the band-pass variant: mu = s/(s+w_1) r, the bank's other bands in extras.

    f_1 = settings.options["bandpass_hz"] (default base.BANDPASS_HZ). extras: band_low = w_1/(s+w_1) r
    (what an intended, slow contact leaves), band_high = mu' of eq. 55.

    Raises:
        MonitorError: bandpass_hz is not a number > 0.
    """
    from collide.monitors.options import option_float

    low_hz = option_float(settings, BANDPASS_OPTION, BANDPASS_HZ, owner=owner)
    band, low = band_pass(r, dt, low_hz)
    out = dict(extras or {"residual": r})
    out["band_low"] = low
    out["band_high"] = high_pass(r, dt, joint_gains(settings, r.shape[1]) if r.shape[1] > 1 else settings.k_o)
    note = f"band-pass s/(s+w_1) mu, f_1 = {low_hz:g} Hz ({BANDPASS_OPTION}), up to K_O (Section IV-A filter bank)"
    return band, out, (note,)


def mass_matrices(robot: RobotModel, q: FloatArray, chunk: int = 20_000) -> FloatArray:
    """M(q) for every sample, (N, n, n): robot.mass_matrices (batched RNEA columns)."""
    return robot.mass_matrices(q, chunk)


def lowpass_first_order(x: FloatArray, dt: float, k: float | FloatArray) -> FloatArray:
    """y = k / (s + k) x, discretized exactly for a zero-order hold on the interval mean.

    x: (N, m); k one gain or (m,) per column. y_0 = x_0 (the filter starts settled on the first sample).
    """
    from scipy.signal import lfilter

    if x.shape[0] < 2:
        return x.copy()
    u = np.empty_like(x)
    u[0] = x[0]
    u[1:] = 0.5 * (x[1:] + x[:-1])
    gains = np.broadcast_to(np.asarray(k, dtype=np.float64), x.shape[1:])
    out = np.empty_like(x)
    out[0] = x[0]
    for gain in np.unique(gains):
        cols = np.flatnonzero(gains == gain)
        a = float(np.exp(-gain * dt))
        zi = (a * x[0, cols])[None, :]
        out[1:, cols] = lfilter([1.0 - a], [1.0, -a], u[1:, cols], axis=0, zi=zi)[0]
    return out


__all__ = [
    "BANDPASS_OPTION",
    "TORQUE_SIGNALS",
    "VARIANTS",
    "TorqueOptions",
    "TorqueVariantOptions",
    "apply_variant",
    "bandpass_variant",
    "desired_trajectory",
    "friction_compensated",
    "inverse_dynamics_estimate",
    "lowpass_first_order",
    "mass_matrices",
    "missing_link_state",
    "missing_torque",
    "missing_variant",
    "torque_name",
    "torque_signal",
]
