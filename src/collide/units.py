"""Units of the torque signal: motor currents scaled by drive gains, and a check against g(q).

UR drivers publish motor current [A] in JointState.effort; a UR10e's drive gains are 8.5-10.7 Nm/A,
so a current analysed as a torque reads about 10x low. --torque-constant scales it into
tau_m = K i. The check compares the torque signal with the model's gravity torque g(q): at rest
(or, over the log, where gravity dominates) tau ~ g(q) (eq. 16 with tau_ext = 0), so a
least-squares gain far from 1 on the joints that carry a clear gravity torque is the sign of
amperes, degrees or a wrong model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from collide.errors import ConfigError, SignalError
from collide.phases import REST_SPEED_RAD_S
from collide.signals import Recording

if TYPE_CHECKING:
    from collide.robot import RobotModel

UNIT_FACTOR = 3.0  # |gain| >= 3 or <= 1/3 against g(q): another unit
MIN_REST_SAMPLES = 20
CLEAR_GRAVITY_NM = 1.0  # a joint with a clear gravity torque: median |g_i| above this ...
CLEAR_GRAVITY_REL = 0.2  # ... and above this fraction of the largest joint's
CHECK_SAMPLES = 4000  # samples the check looks at (evenly spread): g(q) of all is not needed


def torque_signal(rec: Recording, bound: Sequence[str] = ()) -> str | None:
    """The torque signal the monitors read: the one the caller bound (tau_m first), else tau_m, else tau_J."""
    for name in ("tau_m", "tau_J"):
        if name in bound and rec.has(name):
            return name
    for name in ("tau_m", "tau_J"):
        if rec.has(name):
            return name
    return None


def apply_torque_constant(rec: Recording, k: Sequence[float], bound: Sequence[str] = ()) -> Recording:
    """rec with the bound torque signal, a motor current [A], scaled into tau_m = K i [Nm].

    k: one gain [Nm/A] for every joint, or one per joint (model order).

    Raises:
        SignalError: the log has no torque signal.
        ConfigError: the number of gains is neither 1 nor the number of joints.
    """
    name = torque_signal(rec, bound)
    if name is None:
        raise SignalError(
            f"{rec.path}: --torque-constant scales a motor current, but the log has no torque signal; "
            "bind it, e.g. --signal tau_m=/joint_states.effort"
        )
    n = rec[name].shape[1]
    if len(k) not in (1, n):
        raise ConfigError(f"--torque-constant: expected 1 or {n} values (Nm/A, one per joint), got {len(k)}")
    gains = np.broadcast_to(np.asarray(k, dtype=np.float64), (n,))
    signals = dict(rec.signals)
    signals[name] = rec[name] * gains  # tau_m = K_i i_i, per joint
    meta = dict(rec.meta)
    meta["torque_constant"] = [float(x) for x in gains]
    return replace(rec, signals=signals, meta=meta)


def gravity_unit_warning(rec: Recording, model: RobotModel, bound: Sequence[str] = ()) -> str | None:
    """A one-line warning when the torque signal disagrees with g(q) by a factor >= 3, else None.

    Per joint with a clear gravity torque, the least-squares gain k_i = <tau_i, g_i> / <g_i, g_i>
    over the samples at rest (all joints slower than phases.REST_SPEED_RAD_S), or over the log when it never
    rests; the median gain decides.
    """
    name = torque_signal(rec, bound)
    if name is None or not rec.has("q") or rec["q"].shape[1] != model.n or rec[name].shape[1] != model.n:
        return None
    n_samples = rec.n_samples
    idx = np.unique(np.linspace(0, n_samples - 1, min(n_samples, CHECK_SAMPLES)).astype(np.int64))
    q, tau = rec["q"][idx], rec[name][idx]
    where = "over the log"
    if rec.has("dq"):
        rest = np.abs(rec["dq"][idx]).max(axis=1) < REST_SPEED_RAD_S
        if int(rest.sum()) >= MIN_REST_SAMPLES:
            q, tau, where = q[rest], tau[rest], "at rest"
    g = model.gravity(q)
    level = np.median(np.abs(g), axis=0)
    clear = level > max(CLEAR_GRAVITY_NM, CLEAR_GRAVITY_REL * float(level.max()))
    if not clear.any():
        return None
    gains = (tau[:, clear] * g[:, clear]).sum(axis=0) / (g[:, clear] ** 2).sum(axis=0)
    k = float(np.median(gains))
    if 1.0 / UNIT_FACTOR < abs(k) < UNIT_FACTOR:
        return None
    joints = [int(j) + 1 for j in np.flatnonzero(clear)]
    if abs(k) <= 1.0 / UNIT_FACTOR:
        factor = f"reads {1.0 / abs(k):.3g}x below" if k != 0 else "does not follow"
        hint = (
            "it looks like motor current [A], not torque [Nm]: pass --torque-constant K (Nm/A, one or one per "
            "joint), or check the units and the --robot model"
        )
    else:
        factor = f"reads {abs(k):.3g}x above"
        hint = "it looks like another unit than Nm (mNm? a gear ratio?) or the wrong --robot model"
    src = rec.sources.get(name, name)
    return f"signal '{name}' ({src}) {factor} the model's gravity torque g(q) [Nm] on joints {joints} ({where}); {hint}"


__all__ = ["apply_torque_constant", "gravity_unit_warning", "torque_signal"]
