"""Joint friction: a viscous + smoothed-Coulomb model, identified from collision-free logs.

Model, per joint i (survey eq. 1: M q'' + C q' + g = tau_m - tau_F, tau_F dissipative,
tau_F(q') q' >= 0; equivalently M q'' + C q' + g + tau_F = tau + tau_ext with contact):

    tau_F,i(dq) = F_v,i dq_i + F_c,i tanh(dq_i / v_s,i)

F_v [Nm s/rad] viscous, F_c [Nm] Coulomb, v_s [rad/s] the smoothing velocity of the sign
function (the simulator uses the same tanh, collide.sim.dynamics.FRICTION_VELOCITY = 0.02).
Sign: tau_F is positive along dq, it opposes the motion; a monitor compensates by using
tau - tau_F_hat(dq) as its input torque (monitors.common.friction_compensated).

Which friction this is depends on the torque it is identified against: the friction between
the measured torque and the link. With tau_m on rigid joints (eq. 1) that is the whole joint
friction. With tau_J on flexible joints it is only the link-side tau_F,q of eq. 13 (which
eq. 16 neglects); the motor-side tau_F,theta of eqs. 15/17 acts before the torque sensor and
never enters a tau_J monitor (the survey's point in Section VI). On the DLR/KUKA LWR tau_F,q ~ 0, so the
identification returns ~0 there and compensation changes nothing; the simulator does add a
link-side Coulomb term on flexible joints, which the model then picks up. Identify on logs
of the kind you will analyze (same robot, same torque signal).

Identification (identify_friction): batched least squares on the momentum residual rather
than on tau - (M q'' + C q' + g). The observer (eq. 46) is linear in its input, so with
tau - tau_F_hat the residual is r_comp = r + Phi~ theta, where Phi~ are the regressors
[dq, tanh(dq / v_s)] passed through the observer's own first-order filter (the same exact
discretization, base.first_order_observer). Fitting theta to make r_comp small needs no
ddq (no double differentiation of quantized encoder positions, the weak point of eq. 31),
and it minimizes exactly the signal whose collision-free maximum sets the thresholds (eq. 54).
Optionally F_c is fitted with both sides high-passed (model errors at the motion's
frequencies drop out, the Coulomb term's reversals stay), F_v then unfiltered; see
identify_friction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from collide.detect import contact_free_mask
from collide.errors import ConfigError
from collide.friction_model import VELOCITY_GRID, FrictionModel, friction_regressors
from collide.monitors.base import MonitorSettings, filter_per_gain, joint_gains, link_state
from collide.monitors.common import torque_name
from collide.monitors.momentum import momentum_residual
from collide.monitors.optiontypes import FrictionOptions
from collide.robot import RobotModel
from collide.signals import Recording

FloatArray = npt.NDArray[np.float64]

# A joint must reach this speed [rad/s] in the collision-free samples to be identified ...
MIN_PEAK_SPEED = 0.05
# ... and move faster than MIN_PEAK_SPEED / 2 in at least this fraction of them.
MIN_MOVING_FRACTION = 0.05
# Fewer collision-free samples than this many observer time constants 1/k_O cannot be fitted.
MIN_TIME_CONSTANTS = 10.0
# identify_friction's option friction_highpass_hz [Hz]: 0 (default) = one unfiltered fit; the
# two-stage fit with this cutoff resists payload / model errors on briskly reversing motion.
HIGHPASS_HZ = 0.0
RECOMMENDED_HIGHPASS_HZ = 8.0


def observed_regressors(phi: FloatArray, dt: float, k_o: float | FloatArray) -> FloatArray:
    """Phi through the momentum observer's input path: r(tau - Phi theta) = r(tau) + result @ theta.

    phi: (N, ...) regressors; returns the same shape. Mirrors base.first_order_observer: drive
    = trapezoid mean of the input (0 at the first sample), filtered by a = exp(-k_O dt). k_o: one
    gain, or (n,) per joint (axis 1 of phi).
    """
    drive = np.zeros_like(phi)
    if phi.shape[0] < 2:
        return drive
    drive[1:] = 0.5 * (phi[1:] + phi[:-1])
    return filter_per_gain(drive, np.asarray(k_o, dtype=np.float64), dt)


@dataclass(frozen=True)
class _Samples:
    """Identification data of one recording (the filters need every sample; keep selects)."""

    dq: FloatArray  # (N, n) link velocity
    r: FloatArray  # (N, n) uncompensated momentum residual
    keep: npt.NDArray[np.bool_]  # (N,) contact-free samples
    keep_hp: npt.NDArray[np.bool_]  # (N,) contact-free, one high-pass time constant from contacts and ends
    dt: float


def identification_state(
    rec: Recording, robot: RobotModel, settings: MonitorSettings, subject: str
) -> tuple[str, FloatArray, FloatArray]:
    """The monitor's torque signal name and the link state (q, dq) a model-error fit (friction here,
    the payload and the static offset in collide.payload) is identified against.

    Raises:
        ConfigError: the log has no torque signal, or not the robot's number of joints.
    """
    name = torque_name(rec, settings, "friction")
    if name is None:
        raise ConfigError(
            f"{rec.path or 'log'} has neither tau_J nor tau_m: {subject} is identified against the "
            "monitor's torque; bind one with --signal tau_m=/topic.field"
        )
    q, dq, _ = link_state(rec, settings)
    if q.shape[1] != robot.n:
        raise ConfigError(f"{rec.path or 'log'} has {q.shape[1]} joints, the robot model {robot.n}; pass --robot")
    return name, q, dq


def shrink_kept(keep: npt.NDArray[np.bool_], m: int) -> npt.NDArray[np.bool_]:
    """keep, less every sample within m samples of a dropped one or of the log's ends (where a
    zero-phase filter of length ~m smears what was left out)."""
    near = np.convolve(np.pad(~keep, m, constant_values=True).astype(np.float64), np.ones(2 * m + 1), "valid")
    kept: npt.NDArray[np.bool_] = near == 0
    return kept


def _samples(rec: Recording, robot: RobotModel, settings: MonitorSettings, highpass_hz: float) -> _Samples:
    name, q, dq = identification_state(rec, robot, settings, "friction")
    r = momentum_residual(robot, q, dq, rec[name], rec.dt_s, settings)  # eq. 46 (or 67 with tau_J)
    keep = contact_free_mask(rec, settings.k_o)
    keep_hp = keep.copy()
    if highpass_hz > 0:  # the zero-phase filter smears a contact (and the log ends) over ~1/f
        keep_hp = shrink_kept(keep, int(math.ceil(1.0 / (highpass_hz * rec.dt_s))))
    return _Samples(dq=dq, r=r, keep=keep, keep_hp=keep_hp, dt=rec.dt_s)


def _highpass(x: FloatArray, dt: float, cutoff_hz: float) -> FloatArray:
    """Zero-phase second-order Butterworth high-pass along axis 0 (identity for cutoff 0)."""
    if cutoff_hz <= 0:
        return x
    from scipy.signal import butter, sosfiltfilt

    if cutoff_hz >= 0.5 / dt:
        raise ConfigError(
            f"friction_highpass_hz={cutoff_hz:g} is above the log's Nyquist frequency {0.5 / dt:g} Hz; "
            "lower it (0 = off)"
        )
    sos = butter(2, cutoff_hz, "highpass", fs=1.0 / dt, output="sos")
    out: FloatArray = sosfiltfilt(sos, x, axis=0)
    return out


def _check_excitation(dq: FloatArray, names: Sequence[str], n_samples: int, k_o: float, dt: float) -> None:
    """ConfigError when the contact-free samples cannot separate viscous and Coulomb friction."""
    if n_samples * dt < MIN_TIME_CONSTANTS / k_o:
        raise ConfigError(
            f"only {n_samples * dt:.3g} s of collision-free samples; friction identification needs "
            f"at least {MIN_TIME_CONSTANTS / k_o:.3g} s ({MIN_TIME_CONSTANTS:g}/k_O): give longer logs"
        )
    speed = np.abs(dq)
    peak = speed.max(axis=0)
    moving = (speed > 0.5 * MIN_PEAK_SPEED).mean(axis=0)
    weak = [i for i in range(dq.shape[1]) if peak[i] < MIN_PEAK_SPEED or moving[i] < MIN_MOVING_FRACTION]
    if weak:
        i = weak[0]
        raise ConfigError(
            f"joint {i + 1} ({names[i]}) barely moves in the collision-free samples (peak |dq| "
            f"{peak[i]:.3g} rad/s, moving {moving[i]:.0%} of the time; need {MIN_PEAK_SPEED:g} rad/s "
            f"and {MIN_MOVING_FRACTION:.0%}): record motion that moves every joint"
            + (f" (also joints {', '.join(str(j + 1) for j in weak[1:])})" if len(weak) > 1 else "")
        )


def _fit_nonnegative(a: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least squares y ~ a @ theta per joint with theta >= 0: (theta (n, 2), sse (n,)).

    a: (K, n, 2), y: (K, n). Two parameters: the unconstrained solution, or, where it has a
    negative entry, the better of the two one-parameter fits (clipped at 0).
    """
    gram = np.einsum("kia,kib->iab", a, a)  # (n, 2, 2)
    rhs = np.einsum("kia,ki->ia", a, y)  # (n, 2)
    yy = np.einsum("ki,ki->i", y, y)
    n = y.shape[1]
    candidates = [np.linalg.solve(gram + 1e-12 * np.eye(2), rhs[..., None])[..., 0]]
    for col in (0, 1):  # one parameter only
        theta = np.zeros((n, 2))
        theta[:, col] = np.maximum(rhs[:, col] / np.maximum(gram[:, col, col], 1e-300), 0.0)
        candidates.append(theta)
    candidates.append(np.zeros((n, 2)))
    best = np.zeros((n, 2))
    best_sse = np.full(n, np.inf)
    for theta in candidates:
        # sse = y'y - 2 theta' A'y + theta' A'A theta, per joint
        sse = yy - 2.0 * np.einsum("ia,ia->i", theta, rhs) + np.einsum("ia,iab,ib->i", theta, gram, theta)
        ok = (theta >= 0).all(axis=1) & (sse < best_sse)
        best[ok], best_sse[ok] = theta[ok], sse[ok]
    return best, np.maximum(best_sse, 0.0)


def identify_friction(recordings: Sequence[Recording], robot: RobotModel, settings: MonitorSettings) -> FrictionModel:
    """Fit tau_F(dq) = F_v dq + F_c tanh(dq / v_s) per joint to collision-free logs.

    Least squares of the momentum residual (eq. 46 on tau_m, eq. 67 on tau_J; k_O and the beta
    method from settings) on the observer-filtered regressors [dq, tanh(dq / v_s)], over the
    contact-free samples of every log (detect.contact_free_mask: ground-truth or labelled
    contacts and their decay are left out, and each gap with the start-up after it), F_v, F_c >= 0. v_s: the best of VELOCITY_GRID per
    joint, or option friction_velocity for all.

    By default (option friction_highpass_hz = HIGHPASS_HZ = 0) one fit of F_v and
    F_c: accurate when the rigid-body model is right, whatever the motion. With a cutoff > 0
    (RECOMMENDED_HIGHPASS_HZ = 8 Hz) two stages, for logs with a payload or model error and
    motion that reverses briskly:
    1. F_c and v_s with residual and regressors both high-passed (zero-phase Butterworth).
       Filtering both sides keeps the linear model exact and removes what a wrong model leaves
       at the motion's own frequencies (payload, gravity, inertia errors), while the Coulomb
       term's sign change at each velocity reversal passes. Slow or rest-to-rest motion has
       too little of that left: F_c then comes out wrong (measured 0.19 instead of 0.5 Nm).
    2. F_v on the unfiltered residual with F_c fixed (viscous friction lives at the motion's
       frequencies, where only the unfiltered residual sees it).

    eq. 54 thresholds the largest collision-free |r|, so per joint the model keeps whichever
    of (F_v, F_c), (0, F_c), (0, 0) gives the smallest max |r| on these samples; a joint left
    at 0 by a non-zero fit is listed in .unidentified. dq is the link velocity the monitors
    use (base.link_state). settings.friction is ignored (the fit is on the raw torque).

    Raises:
        ConfigError: no logs, too few collision-free samples, a joint that barely moves, a
            log whose joints do not match the robot, or a malformed option.
        MonitorError: a log lacks the link state (q, or theta and tau_J with a stiffness).
    """
    if not recordings:
        raise ConfigError("friction identification needs at least one collision-free log")
    fopts = settings.options_of(FrictionOptions, "friction")  # checked when the settings were made
    cutoff = fopts.friction_highpass_hz
    fixed = fopts.friction_velocity
    data = [_samples(rec, robot, settings, cutoff) for rec in recordings]
    dq_free = np.concatenate([d.dq[d.keep] for d in data])
    _check_excitation(dq_free, recordings[0].joint_names, dq_free.shape[0], settings.k_o, data[0].dt)
    n_hp = sum(int(d.keep_hp.sum()) for d in data)
    if cutoff > 0 and n_hp * data[0].dt < MIN_TIME_CONSTANTS / settings.k_o:
        raise ConfigError(
            f"only {n_hp * data[0].dt:.3g} s of samples away from contacts and log ends for the "
            f"{cutoff:g} Hz high-pass; give longer collision-free logs or friction_highpass_hz=0"
        )
    y = -np.concatenate([d.r[d.keep] for d in data])  # want r + Phi~ theta = 0
    y_hp = -np.concatenate([_highpass(d.r, d.dt, cutoff)[d.keep_hp] for d in data]) if cutoff > 0 else y
    n = robot.n
    grid = (fixed,) if fixed is not None else VELOCITY_GRID
    theta = np.zeros((n, 2))
    velocity = np.full(n, grid[0])
    a_best = np.zeros((y.shape[0], n, 2))  # unfiltered observed regressors at each joint's v_s
    best_sse = np.full(n, np.inf)
    for v_s in grid:
        gains = joint_gains(settings, n)
        observed = [observed_regressors(friction_regressors(d.dq, v_s), d.dt, gains) for d in data]
        a = np.concatenate([o[d.keep] for o, d in zip(observed, data)])
        a_hp = a  # without high-pass keep_hp is keep: the fit's regressors are a itself
        if cutoff > 0:
            a_hp = np.concatenate([_highpass(o, d.dt, cutoff)[d.keep_hp] for o, d in zip(observed, data)])
        th, sse = _fit_nonnegative(a_hp, y_hp)  # stage 1 (the only one without high-pass)
        better = sse < best_sse
        theta[better], velocity[better], best_sse[better] = th[better], v_s, sse[better]
        a_best[:, better] = a[:, better]
    if cutoff > 0:  # stage 2: F_v with F_c fixed, on the unfiltered residual
        rest = y - a_best[..., 1] * theta[:, 1]
        gram = np.einsum("ki,ki->i", a_best[..., 0], a_best[..., 0])
        theta[:, 0] = np.maximum(np.einsum("ki,ki->i", a_best[..., 0], rest) / np.maximum(gram, 1e-300), 0.0)

    options = np.stack([theta, theta * np.array([0.0, 1.0]), np.zeros_like(theta)])  # (3, n, 2)
    # max |r_comp| per joint on the identification samples, for each option
    peaks = np.abs(y[None] - np.einsum("kia,cia->cki", a_best, options)).max(axis=1)  # (3, n)
    pick = np.argmin(peaks[::-1], axis=0)  # ties go to the simpler option (reversed order)
    pick = 2 - pick
    chosen = options[pick, np.arange(n)]
    unidentified = tuple(int(i) + 1 for i in np.flatnonzero((pick == 2) & theta.any(axis=1)))
    rms = np.sqrt(np.mean((y - np.einsum("kia,ia->ki", a_best, chosen)) ** 2, axis=0))
    how = f"F_c high-passed at {cutoff:g} Hz, then F_v unfiltered" if cutoff > 0 else "one unfiltered fit"
    return FrictionModel(
        viscous=tuple(float(v) for v in chosen[:, 0]),
        coulomb=tuple(float(v) for v in chosen[:, 1]),
        velocity=tuple(float(v) for v in velocity),
        source=(
            f"identified on {len(recordings)} log(s), {y.shape[0]} collision-free samples, "
            f"momentum residual k_O = {settings.k_o:g} s^-1, {how}"
            + (
                f"; joints {', '.join(map(str, unidentified))} left at 0 (compensation did not lower "
                "max |r|: model errors dominate)"
                if unidentified
                else ""
            )
        ),
        fit_rms=tuple(float(v) for v in rms),
        unidentified=unidentified,
    )


__all__ = [
    "HIGHPASS_HZ",
    "MIN_PEAK_SPEED",
    "RECOMMENDED_HIGHPASS_HZ",
    "VELOCITY_GRID",
    "FrictionModel",
    "friction_regressors",
    "identify_friction",
    "observed_regressors",
]
