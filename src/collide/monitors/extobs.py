"""Shared inputs and typed options of the external-torque observers of ext_observer.

mikhel1984/ext_observer (Mamedov & Mikhel, "Practical aspects of model-based collision
detection", Frontiers in Robotics and AI 2020) compares five observers of tau_ext: the momentum
observer (here `momentum`, eq. 46) and four more, here `disturbance`, `sliding-mode`, `kalman`
and `filtered-dynamics`. All four read the same batched terms as the momentum observer: the
momentum p = M(q) dq (eq. 9) and beta = g - C^T dq (eq. 43), or n = C dq + g, computed for all
samples at once (robot.py), and the input torque tau (tau_J when logged, else tau_m, minus the
friction model when one is set: common.torque_signal).

Their tunables are monitor options (each monitor's Options, monitors.optiontypes; `--option KEY=VALUE`
or NAME.KEY=VALUE), checked when the settings are made, then read by `option_gains`/`option_float`
(owner: the monitor), which broadcast them to the joints and check the count, raising MonitorError
with the key, the value and what is expected. Defaults derive from the observer gain K_O
(`--k-o`), so that with defaults every observer has the bandwidth of the momentum observer.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from collide.monitors.base import ChunkState, FloatArray, MonitorResult, MonitorSettings, link_state
from collide.monitors.common import missing_link_state, missing_torque, missing_variant, torque_signal
from collide.monitors.momentum import momentum_and_beta, streams_momentum
from collide.monitors.options import observer_gains, option_choice, option_float, option_gains
from collide.robot import RobotModel
from collide.signals import Recording

Carry = dict[str, FloatArray]  # what a streamed monitor carries between time chunks (ChunkState.carry)


def momentum_inputs(
    rec: Recording, robot: RobotModel, settings: MonitorSettings, owner: str | None = None
) -> tuple[FloatArray, FloatArray, FloatArray, tuple[str, ...]]:
    """(p, u, tau, notes): p = M(q) dq (eq. 9), u = tau - beta (eq. 43's momentum rate without contact), (N, n).

    dp/dt = u + tau_ext (eqs. 9, 43): what every momentum-based observer of this family reads.
    owner: the monitor whose option torque picks the torque (common.torque_name).
    """
    q, dq, how = link_state(rec, settings)
    tau, note = torque_signal(rec, settings, owner=owner)
    p, beta = momentum_and_beta(robot, q, dq, rec.dt_s, settings.beta_method)
    return p, tau - beta, tau, (how, note, f"beta: {settings.beta_method} (Section III-F)")


def momentum_drive(p: FloatArray, u: FloatArray, dt: float, carry: Carry | None = None) -> FloatArray:
    """w_k = (p_k - p_{k-1}) / T_s - (u_{k-1} + u_k) / 2, w_0 = 0, (N, n).

    The momentum observer's input (base.first_order_observer): without noise, the interval's
    mean tau_ext, since dp/dt = u + tau_ext. carry: a time chunk after the first (its "p", "u" the
    previous chunk's last samples): w_0 continues from them.
    """
    w = np.zeros_like(p)
    if p.shape[0] > 1:
        w[1:] = np.diff(p, axis=0) / dt - 0.5 * (u[1:] + u[:-1])
    if carry and p.shape[0]:
        w[0] = (p[0] - carry["p"]) / dt - 0.5 * (u[0] + carry["u"])
    return w


def pole_filter(v: FloatArray, a: FloatArray, y_prev: FloatArray | None = None) -> FloatArray:
    """y_k = a_j y_{k-1} + v_k per column j of (N, n) v, y_{-1} = y_prev (zero by default); a (n,) poles in (-1, 1).

    One scipy lfilter call per distinct pole (one call when every joint has the same gain).
    """
    from scipy.signal import lfilter

    out = np.empty_like(v)
    start = np.zeros(v.shape[1]) if y_prev is None else y_prev
    for pole in np.unique(a):
        cols = np.flatnonzero(a == pole)
        zi = (float(pole) * start[cols])[None, :]
        out[:, cols] = lfilter([1.0], [1.0, -float(pole)], v[:, cols], axis=0, zi=zi)[0]
    return out


def streams_momentum_inputs(rec: Recording, settings: MonitorSettings) -> bool:
    """True when momentum_inputs is per sample (chunks give the whole log's values): momentum.streams_momentum."""
    return streams_momentum(rec, settings)


class ExternalTorqueObserver:
    """What the four ext_observer monitors share: their inputs, the check of them, and running whole or in chunks.

    A subclass sets name, Options, needs and summary (the registry's fields) and implements _run, which
    computes the residual over rec with the period dt, continuing and updating carry when it is given
    (a time chunk after the first; ChunkState.carry) and starting from rest when it is None.
    """

    name: ClassVar[str]

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return (
            missing_torque(rec, settings, self.name)
            or missing_link_state(rec, settings)
            or missing_variant(rec, settings, self.name)
        )

    def streams(self, rec: Recording, settings: MonitorSettings) -> bool:
        return streams_momentum_inputs(rec, settings)

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        return self._run(rec, robot, settings, rec.dt_s, None)

    def run_chunk(
        self, chunk: Recording, robot: RobotModel, settings: MonitorSettings, state: ChunkState
    ) -> MonitorResult:
        return self._run(chunk, robot, settings, state.dt, state.carry)

    def _run(
        self, rec: Recording, robot: RobotModel, settings: MonitorSettings, dt: float, carry: Carry | None
    ) -> MonitorResult:
        raise NotImplementedError


__all__ = [
    "Carry",
    "ExternalTorqueObserver",
    "momentum_drive",
    "momentum_inputs",
    "observer_gains",
    "option_choice",
    "option_float",
    "option_gains",
    "pole_filter",
    "streams_momentum_inputs",
]
