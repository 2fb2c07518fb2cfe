"""The three industrial schemes of Table I (Section V): absolute torque, torque change, torque tube.

Model free; with tau_J instead of tau_m on flexible joints (Table II, via torque_signal).
Absolute torque and torque change give no isolation (Section V: "no isolation and
identification are possible"); the torque tube coarsely estimates tau_ext = tau_ref - tau.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import FloatArray, MonitorResult, MonitorSettings, register
from collide.monitors.common import (
    TorqueOptions,
    lowpass_first_order,
    missing_torque,
    torque_name,
    torque_signal,
)
from collide.monitors.optiontypes import choice, number
from collide.robot import RobotModel
from collide.signals import Recording

# The torque change tau_dot is a backward difference, low-passed at this cutoff by default
# (settings.options["torque_change_cutoff_hz"]; 0 disables): a raw difference of a quantized
# or noisy torque at 1 kHz is mostly noise.
TORQUE_CHANGE_CUTOFF_HZ = 50.0


@dataclass(frozen=True)
class TorqueChangeOptions(TorqueOptions):
    torque_change_cutoff_hz: float = number(
        TORQUE_CHANGE_CUTOFF_HZ,
        "first-order low-pass of tau_dot [Hz] (0 disables it)",
        what="a number in Hz (0 disables the low-pass)",
    )


@dataclass(frozen=True)
class TubeOptions(TorqueOptions):
    tube_signal: str = choice(
        "estimate", "excess", help="mu = tau_ref - tau, or its part outside the tube tau_ref +- margin"
    )


@register
class AbsoluteTorque:
    """|tau| >= tau_max (Table I): mu = tau itself, thresholded per joint."""

    name: ClassVar[str] = "abs-torque"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J",)
    summary: ClassVar[str] = "absolute torque, |tau| >= tau_max: heuristic, no isolation"
    Options: ClassVar[type[TorqueOptions]] = TorqueOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return missing_torque(rec, settings, self.name)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        tau, note = torque_signal(rec, settings, owner=self.name)
        return MonitorResult(
            self.name,
            tau.copy(),
            isolates=False,
            notes=(note, "mu = tau: gravity and dynamics are in it (friction dependent, low sensitivity)"),
        )


@register
class TorqueChange:
    """|dtau/dt| >= tau_dot_max (Table I): mu = tau_dot by a filtered backward difference."""

    name: ClassVar[str] = "torque-change"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J",)
    summary: ClassVar[str] = "torque change, |dtau/dt| >= max: fast transients only, no isolation"
    Options: ClassVar[type[TorqueChangeOptions]] = TorqueChangeOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return missing_torque(rec, settings, self.name)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        tau, note = torque_signal(rec, settings, owner=self.name)
        dt = rec.dt_s
        tau_dot = np.zeros_like(tau)
        if tau.shape[0] > 1:
            tau_dot[1:] = np.diff(tau, axis=0) / dt  # causal backward difference
        cutoff = settings.options_of(TorqueChangeOptions, self.name).torque_change_cutoff_hz
        notes = [note]
        if cutoff > 0:
            tau_dot = lowpass_first_order(tau_dot, dt, 2.0 * np.pi * cutoff)
            notes.append(f"tau_dot: backward difference, first-order low-pass at {cutoff:g} Hz")
        else:
            notes.append("tau_dot: backward difference, unfiltered")
        return MonitorResult(self.name, tau_dot, unit="Nm/s", isolates=False, notes=tuple(notes))


SAME_TRAJECTORY_RAD = 1e-3


def _on_clock(t: FloatArray, run: Recording, signal: str) -> FloatArray:
    """run[signal] (M, m) linearly interpolated onto the times t [s] (held past its ends), (N, m)."""
    x, ts = run[signal], run.t_s
    return np.column_stack([np.interp(t, ts, x[:, j]) for j in range(x.shape[1])])


def trajectory_gap(rec: Recording, run: Recording) -> float | None:
    """max |q_d - q_d,run| [rad] with run's q_d interpolated onto rec's clock; None without q_d."""
    if not (rec.has("q_d") and run.has("q_d")) or run["q_d"].shape[1] != rec["q_d"].shape[1]:
        return None
    return float(np.abs(_on_clock(rec.t_s, run, "q_d") - rec["q_d"]).max())


def tube_reference(
    rec: Recording, runs: tuple[Recording, ...], signal: str
) -> tuple[FloatArray, FloatArray, tuple[str, ...]]:
    """(tau_ref, margin, notes): mean and envelope of earlier runs of the same trajectory.

    Each run is aligned by time from its first sample and interpolated onto rec's clock
    (held at its last value past its end). tau_ref (N, n) is the mean over runs; margin (N, n)
    is max over runs of |run - tau_ref| (zero with a single run).

    Raises:
        MonitorError: a run lacks the signal or has a different number of joints.
    """
    t = rec.t_s
    n = rec.n_joints
    aligned = []
    notes: list[str] = []
    for k, run in enumerate(runs):
        if not run.has(signal):
            raise MonitorError(f"reference run {run.path or k + 1} has no {signal}; record the same signals")
        x = run[signal]
        if x.shape[1] != n:
            raise MonitorError(f"reference run {run.path or k + 1} has {x.shape[1]} joints, the log {n}")
        if run.duration_s + run.dt_s < rec.duration_s:
            notes.append(
                f"reference {run.path or k + 1} is shorter ({run.duration_s:.3f} s) than the log "
                f"({rec.duration_s:.3f} s): held at its last value"
            )
        aligned.append(_on_clock(t, run, signal))

    stack = np.stack(aligned)  # (R, N, n)
    ref = stack.mean(axis=0)
    margin = np.max(np.abs(stack - ref), axis=0)
    return ref, margin, tuple(notes)


@register
class TorqueTube:
    """tau_ext_hat ~ tau_ref(t) - tau(t) (Table I, Section V), tau_ref from earlier runs.

    settings.options["tube_signal"]: "estimate" (default, mu = tau_ref - tau) or "excess" (mu =
    what lies outside the tube tau_ref +- margin(t): the margin as the dynamic threshold of Section V).
    """

    name: ClassVar[str] = "torque-tube"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "reference run")
    restarts_after_gap: ClassVar[bool] = False  # lines the log up with its reference runs by time
    summary: ClassVar[str] = "torque tube, tau_ref(t) - tau(t): model free, needs prior runs"
    Options: ClassVar[type[TubeOptions]] = TubeOptions

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        reason = missing_torque(rec, settings, self.name)
        if reason is not None:
            return reason
        if not settings.reference_runs:
            return "needs an earlier run of the same trajectory (--reference LOG)"
        signal = torque_name(rec, settings, self.name)
        lacking = [r.path or str(k + 1) for k, r in enumerate(settings.reference_runs) if not r.has(str(signal))]
        if lacking:
            return f"reference run(s) {', '.join(lacking)} lack {signal}"
        for k, run in enumerate(settings.reference_runs):
            gap = trajectory_gap(rec, run)
            if gap is not None and gap > SAME_TRAJECTORY_RAD:
                return (
                    f"reference run {run.path or k + 1} follows another trajectory "
                    f"(|q_d - q_d,ref| up to {gap:.3g} rad): the tube needs the same one"
                )
        return None

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        # raw torque: the reference runs are raw too, and their friction cancels in the difference
        tau, note = torque_signal(rec, settings, compensate=False, owner=self.name)
        signal = str(torque_name(rec, settings, self.name))
        ref, margin, ref_notes = tube_reference(rec, settings.reference_runs, signal)
        estimate = ref - tau  # tau_ext ~ tau_ref - tau: same motion, so the difference is external
        excess = np.sign(estimate) * np.maximum(np.abs(estimate) - margin, 0.0)
        if settings.options_of(TubeOptions, self.name).tube_signal == "estimate":
            mu, how = estimate, "mu = tau_ref - tau (the tube's margin in extras['margin'])"
        else:  # "excess"
            mu, how = excess, "mu = the part of tau_ref - tau outside the tube (margin = dynamic threshold)"
        return MonitorResult(
            self.name,
            mu,
            notes=(
                note,
                how,
                f"tau_ref: mean of {len(settings.reference_runs)} reference run(s) aligned by time",
                "valid only while the trajectory and controller repeat the reference runs",
                *ref_notes,
            ),
            extras={"tau_ref": ref, "margin": margin, "estimate": estimate, "excess": excess},
        )


__all__ = [
    "SAME_TRAJECTORY_RAD",
    "TORQUE_CHANGE_CUTOFF_HZ",
    "TorqueChangeOptions",
    "TubeOptions",
    "trajectory_gap",
    "tube_reference",
]
