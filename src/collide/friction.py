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
friction. With tau_J on flexible joints it is only the link-side tau_F,q of eq. 13; the
motor-side tau_F,theta of eq. 15/17 acts before the torque sensor and never enters a tau_J
monitor (the survey's point in Section VI). On the DLR/KUKA LWR tau_F,q ~ 0, so the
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from collide.detect import contact_free_mask
from collide.errors import ConfigError
from collide.monitors.base import MonitorSettings, first_order_filter, link_state
from collide.monitors.common import torque_name
from collide.monitors.momentum import momentum_residual
from collide.robot import RobotModel
from collide.signals import Recording

FloatArray = npt.NDArray[np.float64]

# Smoothing velocities tried per joint when settings.options["friction_velocity"] is not set [rad/s].
VELOCITY_GRID: tuple[float, ...] = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
# A joint must reach this speed [rad/s] in the collision-free samples to be identified ...
MIN_PEAK_SPEED = 0.05
# ... and move faster than MIN_PEAK_SPEED / 2 in at least this fraction of them.
MIN_MOVING_FRACTION = 0.05
# Fewer collision-free samples than this many observer time constants 1/k_O cannot be fitted.
MIN_TIME_CONSTANTS = 10.0
TOML_KEYS = ("viscous", "coulomb", "velocity")


@dataclass(frozen=True)
class FrictionModel:
    """Per-joint friction tau_F(dq) = viscous * dq + coulomb * tanh(dq / velocity) [Nm].

    viscous: (n,) F_v [Nm s/rad]; coulomb: (n,) F_c [Nm]; velocity: (n,) v_s > 0 [rad/s].
    source: how it was obtained, for reports. fit_rms: (n,) rms of the compensated momentum
    residual on the identification samples [Nm] (empty when not identified). Equality compares
    the parameters only.
    """

    viscous: tuple[float, ...]
    coulomb: tuple[float, ...]
    velocity: tuple[float, ...]
    source: str = field(default="", compare=False)
    fit_rms: tuple[float, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        n = len(self.viscous)
        if len(self.coulomb) != n or len(self.velocity) != n:
            raise ConfigError(
                f"friction model needs viscous, coulomb and velocity of one length, got "
                f"{len(self.viscous)}, {len(self.coulomb)}, {len(self.velocity)}"
            )
        values = (*self.viscous, *self.coulomb, *self.velocity)
        if not all(math.isfinite(v) for v in values) or min(self.velocity, default=1.0) <= 0:
            raise ConfigError(
                "friction model needs finite viscous and coulomb values and velocity > 0 rad/s; "
                "re-run the identification (collide calibrate-threshold --friction)"
            )

    @property
    def n(self) -> int:
        return len(self.viscous)

    def torque(self, dq: FloatArray) -> FloatArray:
        """tau_F_hat(dq) [Nm], (N, n) from (N, n) link velocities [rad/s]; positive along dq."""
        dq = np.asarray(dq, dtype=np.float64)
        f_v = np.asarray(self.viscous, dtype=np.float64)
        f_c = np.asarray(self.coulomb, dtype=np.float64)
        v_s = np.asarray(self.velocity, dtype=np.float64)
        tau: FloatArray = f_v * dq + f_c * np.tanh(dq / v_s)
        return tau

    def to_toml(self) -> dict[str, list[float]]:
        """The model as a TOML table: viscous, coulomb, velocity, each a list of n floats."""
        return {
            "viscous": [float(v) for v in self.viscous],
            "coulomb": [float(v) for v in self.coulomb],
            "velocity": [float(v) for v in self.velocity],
        }

    @classmethod
    def from_toml(cls, table: Mapping[str, object], n: int) -> FrictionModel:
        """Read a model from a TOML table {viscous = [...], coulomb = [...], velocity = [...]}.

        velocity may be one number for every joint; viscous or coulomb may be omitted (0).

        Raises:
            ConfigError: the table lacks both viscous and coulomb, has unknown keys, or a list
                of the wrong length, non-numbers, negative friction or a velocity <= 0.
        """
        if not isinstance(table, Mapping):
            raise ConfigError(
                f"friction must be a table with {', '.join(TOML_KEYS)}, got {type(table).__name__}; "
                "write it as collide calibrate-threshold --friction does"
            )
        unknown = sorted(set(table) - set(TOML_KEYS))
        if unknown:
            raise ConfigError(f"friction table has unknown keys {unknown}; known: {', '.join(TOML_KEYS)}")
        if "viscous" not in table and "coulomb" not in table:
            raise ConfigError("friction table needs viscous = [...] and/or coulomb = [...] (n values each)")

        def column(key: str, default: float) -> tuple[float, ...]:
            raw = table.get(key, default)
            if isinstance(raw, bool) or not isinstance(raw, (int, float, list, tuple)):
                raise ConfigError(f"friction.{key}: expected {n} numbers, got {raw!r}")
            items = [raw] * n if isinstance(raw, (int, float)) else list(raw)
            if len(items) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                raise ConfigError(f"friction.{key}: expected {n} numbers, got {raw!r}")
            values = tuple(float(v) for v in items)
            if key == "velocity" and min(values) <= 0:
                raise ConfigError(f"friction.velocity: expected values > 0 rad/s, got {list(values)}")
            if key != "velocity" and min(values) < 0:
                raise ConfigError(f"friction.{key}: friction is dissipative, expected values >= 0, got {list(values)}")
            return values

        return cls(
            viscous=column("viscous", 0.0),
            coulomb=column("coulomb", 0.0),
            velocity=column("velocity", VELOCITY_GRID[2]),
            source="thresholds file",
        )


def friction_regressors(dq: FloatArray, velocity: float | FloatArray) -> FloatArray:
    """Phi = [dq, tanh(dq / v_s)] per joint, (N, n, 2): tau_F = Phi @ (F_v, F_c)."""
    return np.stack([dq, np.tanh(dq / velocity)], axis=-1)


def observed_regressors(phi: FloatArray, dt: float, k_o: float) -> FloatArray:
    """Phi through the momentum observer's input path: r(tau - Phi theta) = r(tau) + result @ theta.

    phi: (N, ...) regressors; returns the same shape. Mirrors base.first_order_observer: drive
    = trapezoid mean of the input (0 at the first sample), filtered by a = exp(-k_O dt).
    """
    drive = np.zeros_like(phi)
    if phi.shape[0] < 2:
        return drive
    drive[1:] = 0.5 * (phi[1:] + phi[:-1])
    return first_order_filter(drive, float(np.exp(-k_o * dt)))


@dataclass(frozen=True)
class _Samples:
    """Identification data of one recording, already restricted to contact-free samples."""

    dq: FloatArray  # (N, n) full log (the filter needs every sample)
    r: FloatArray  # (N, n) uncompensated momentum residual
    keep: npt.NDArray[np.bool_]  # (N,) contact-free samples
    dt: float


def _samples(rec: Recording, robot: RobotModel, settings: MonitorSettings) -> _Samples:
    name = torque_name(rec, settings)
    if name is None:
        raise ConfigError(
            f"{rec.path or 'log'} has neither tau_J nor tau_m: friction is identified against the "
            "monitor's torque; bind one with --signal tau_m=/topic.field"
        )
    q, dq, _ = link_state(rec, settings)
    if q.shape[1] != robot.n:
        raise ConfigError(f"{rec.path or 'log'} has {q.shape[1]} joints, the robot model {robot.n}; pass --robot")
    r = momentum_residual(robot, q, dq, rec[name], rec.dt_s, settings)  # eq. 46 (or 67 with tau_J)
    return _Samples(dq=dq, r=r, keep=contact_free_mask(rec, settings.k_o), dt=rec.dt_s)


def _fixed_velocity(settings: MonitorSettings) -> float | None:
    raw = settings.options.get("friction_velocity")
    if raw is None:
        return None
    try:
        value = float(str(raw))
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise ConfigError(f"option friction_velocity={raw!r} must be a velocity > 0 rad/s (e.g. 0.02)")
    return value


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


def identify_friction(
    recordings: Sequence[Recording], robot: RobotModel, settings: MonitorSettings
) -> FrictionModel:
    """Fit tau_F(dq) = F_v dq + F_c tanh(dq / v_s) per joint to collision-free logs.

    Least squares of the momentum residual (eq. 46 on tau_m, eq. 67 on tau_J; k_O and the beta
    method from settings) on the observer-filtered regressors [dq, tanh(dq / v_s)], over the
    contact-free samples of every log (detect.contact_free_mask: ground-truth or labelled
    contacts and their decay are left out). F_v, F_c >= 0. v_s is the best per joint of
    VELOCITY_GRID, or settings.options["friction_velocity"] for all joints. dq is the link
    velocity the monitors use (base.link_state). settings.friction is ignored (the fit is on
    the uncompensated torque).

    Raises:
        ConfigError: no logs, too few collision-free samples, a joint that barely moves, or a
            log whose joints do not match the robot.
        MonitorError: a log lacks the link state (q, or theta and tau_J with a stiffness).
    """
    if not recordings:
        raise ConfigError("friction identification needs at least one collision-free log")
    data = [_samples(rec, robot, settings) for rec in recordings]
    dq_free = np.concatenate([d.dq[d.keep] for d in data])
    _check_excitation(dq_free, recordings[0].joint_names, dq_free.shape[0], settings.k_o, data[0].dt)
    y = -np.concatenate([d.r[d.keep] for d in data])  # want r + Phi~ theta = 0
    fixed = _fixed_velocity(settings)
    grid = (fixed,) if fixed is not None else VELOCITY_GRID
    n = robot.n
    theta = np.zeros((n, 2))
    velocity = np.full(n, grid[0])
    best_sse = np.full(n, np.inf)
    for v_s in grid:
        a = np.concatenate(
            [observed_regressors(friction_regressors(d.dq, v_s), d.dt, settings.k_o)[d.keep] for d in data]
        )
        th, sse = _fit_nonnegative(a, y)
        better = sse < best_sse
        theta[better], velocity[better], best_sse[better] = th[better], v_s, sse[better]
    rms = np.sqrt(best_sse / y.shape[0])
    return FrictionModel(
        viscous=tuple(float(v) for v in theta[:, 0]),
        coulomb=tuple(float(v) for v in theta[:, 1]),
        velocity=tuple(float(v) for v in velocity),
        source=(
            f"identified on {len(recordings)} log(s), {y.shape[0]} collision-free samples, "
            f"momentum residual k_O = {settings.k_o:g} s^-1"
        ),
        fit_rms=tuple(float(v) for v in rms),
    )


__all__ = [
    "MIN_PEAK_SPEED",
    "VELOCITY_GRID",
    "FrictionModel",
    "friction_regressors",
    "identify_friction",
    "observed_regressors",
]
