"""Shared inputs and typed options of the external-torque observers of ext_observer.

mikhel1984/ext_observer (Mamedov & Mikhel, "Practical aspects of model-based collision
detection", Frontiers in Robotics and AI 2020) compares five observers of tau_ext: the momentum
observer (here `momentum`, eq. 46) and four more, here `disturbance`, `sliding-mode`, `kalman`
and `filtered-dynamics`. All four read the same batched terms as the momentum observer: the
momentum p = M(q) dq (eq. 9) and beta = g - C^T dq (eq. 43), or n = C dq + g, computed for all
samples at once (robot.py), and the input torque tau (tau_J when logged, else tau_m, minus the
friction model when one is set: common.torque_signal).

Their tunables are monitor options (MonitorSettings.options, `--option KEY=VALUE`); each is
read once by `option_gains`/`option_float`, which check type and range and raise MonitorError
with the key, the value and what is expected. Defaults derive from the observer gain K_O
(`--k-o`), so that with defaults every observer has the bandwidth of the momentum observer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import FloatArray, MonitorSettings, link_state
from collide.monitors.common import torque_signal
from collide.monitors.momentum import momentum_and_beta
from collide.robot import RobotModel
from collide.signals import Recording


def observer_gains(settings: MonitorSettings, n: int) -> FloatArray:
    """K_O per joint, (n,): settings.k_o_joints when given, else settings.k_o for every joint."""
    gains = getattr(settings, "k_o_joints", None)
    if gains is None:
        return np.full(n, float(settings.k_o))
    out = np.asarray(gains, dtype=np.float64)
    if out.shape != (n,):
        raise MonitorError(f"per-joint K_O has {out.size} values, the robot {n} joints; give {n} values or one")
    return out


def _as_values(key: str, value: object) -> list[float]:
    if isinstance(value, bool):
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers")
    if isinstance(value, int | float):
        return [float(value)]
    if isinstance(value, str):
        parts = [s for s in value.replace(" ", "").split(",") if s]
    elif isinstance(value, Sequence):
        parts = list(value)
    else:
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers")
    try:
        return [float(v) for v in parts]
    except (TypeError, ValueError):
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers") from None


def option_gains(
    settings: MonitorSettings, key: str, default: FloatArray, minimum: float = 0.0, strict: bool = True
) -> FloatArray:
    """Per-joint option `key`: one number for every joint or n comma-separated ones; default (n,).

    Raises:
        MonitorError: not numbers, the wrong count, not finite, or not > minimum (>= when not strict).
    """
    n = default.shape[0]
    value = settings.options.get(key)
    if value is None:
        return default
    values = _as_values(key, value)
    if len(values) not in (1, n):
        raise MonitorError(f"option {key}={value!r}: expected 1 or {n} values (one per joint), got {len(values)}")
    out = np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)).copy()
    bad = ~np.isfinite(out) | ((out <= minimum) if strict else (out < minimum))
    if bad.any():
        relation = ">" if strict else ">="
        raise MonitorError(f"option {key}={value!r}: every value must be finite and {relation} {minimum:g}")
    return out


def option_float(
    settings: MonitorSettings, key: str, default: float, minimum: float = 0.0, strict: bool = True
) -> float:
    """Scalar option `key` (a number > minimum, >= when not strict), else default.

    Raises:
        MonitorError: not one finite number in range.
    """
    value = settings.options.get(key)
    if value is None:
        return default
    values = _as_values(key, value)
    if len(values) != 1:
        raise MonitorError(f"option {key}={value!r}: expected one number")
    x = values[0]
    if not np.isfinite(x) or (x <= minimum if strict else x < minimum):
        relation = ">" if strict else ">="
        raise MonitorError(f"option {key}={value!r}: must be finite and {relation} {minimum:g}")
    return x


def option_choice(settings: MonitorSettings, key: str, choices: tuple[str, ...]) -> str:
    """String option `key`, one of choices (the first is the default).

    Raises:
        MonitorError: another value.
    """
    value = settings.options.get(key)
    if value is None:
        return choices[0]
    if str(value) not in choices:
        raise MonitorError(f"option {key}={value!r}: expected one of {', '.join(choices)}")
    return str(value)


def momentum_inputs(
    rec: Recording, robot: RobotModel, settings: MonitorSettings
) -> tuple[FloatArray, FloatArray, FloatArray, tuple[str, ...]]:
    """(p, u, tau, notes): p = M(q) dq (eq. 9), u = tau - beta (eq. 43's momentum rate without contact), (N, n).

    dp/dt = u + tau_ext (eqs. 9, 43): what every momentum-based observer of this family reads.
    """
    q, dq, how = link_state(rec, settings)
    tau, note = torque_signal(rec, settings)
    p, beta = momentum_and_beta(robot, q, dq, rec.dt_s, settings.beta_method)
    return p, tau - beta, tau, (how, note, f"beta: {settings.beta_method} (Section III-F)")


def momentum_drive(p: FloatArray, u: FloatArray, dt: float) -> FloatArray:
    """w_k = (p_k - p_{k-1}) / T_s - (u_{k-1} + u_k) / 2, w_0 = 0, (N, n).

    The momentum observer's input (base.first_order_observer): without noise, the interval's
    mean tau_ext, since dp/dt = u + tau_ext.
    """
    w = np.zeros_like(p)
    if p.shape[0] > 1:
        w[1:] = np.diff(p, axis=0) / dt - 0.5 * (u[1:] + u[:-1])
    return w


def pole_filter(v: FloatArray, a: FloatArray) -> FloatArray:
    """y_k = a_j y_{k-1} + v_k per column j of (N, n) v, y_{-1} = 0; a (n,) poles in (-1, 1).

    One scipy lfilter call per distinct pole (one call when every joint has the same gain).
    """
    from scipy.signal import lfilter

    out = np.empty_like(v)
    for pole in np.unique(a):
        cols = np.flatnonzero(a == pole)
        out[:, cols] = lfilter([1.0], [1.0, -float(pole)], v[:, cols], axis=0)
    return out


__all__ = [
    "momentum_drive",
    "momentum_inputs",
    "observer_gains",
    "option_choice",
    "option_float",
    "option_gains",
    "pole_filter",
]
