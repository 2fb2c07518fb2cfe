"""Kalman-filter observer of tau_ext (ext_observer's DKalmanObserver, after Hu & Xiong 2017).

Per joint, the momentum p = M(q) dq (eq. 9) is measured and dp/dt = u + d with u = tau - beta
(eq. 43) and d = tau_ext. Two disturbance models (option kalman_model):

random-walk (default, ext_observer's S = 0, H = I): state x = (p, d), dd/dt white noise of
    density q; p measured with noise density r (kalman_q, kalman_r; kalman_q_momentum adds process
    noise of density q_p on p). Discretized exactly over T_s: A = [[1, T_s], [0, 1]],
    Q = [[q_p T_s + q T_s^3 / 3, q T_s^2 / 2], [q T_s^2 / 2, q T_s]], R = r / T_s. In continuous
    time (q_p = 0) the steady-state filter is d_hat = w^2 / (s^2 + sqrt(2) w s + w^2) tau_ext with
    w = (q / r)^(1/4): a second-order Butterworth low-pass. Default q = K_O^4 r: w = K_O.
white: state p alone, d white process noise of density q on dp/dt; d_hat is the correction the
    update makes over the interval, K e_k / T_s. Its steady state is the first-order momentum
    observer (eqs. 46, 48) with exp(-K_O T_s) = 1 - K: K_O ~ sqrt(q / r) (default q = K_O^2 r).

Both run with the steady-state gain K (P at the solution of the discrete algebraic Riccati
equation from the first sample, instead of ext_observer's P_0 = 0, whose gain grows to K within
a few time constants), so the filter is linear time-invariant and runs as one IIR filter per
joint (scipy lfilter) on the momentum observer's input w_k = (p_k - p_{k-1}) / T_s - mean u
(extobs.momentum_drive). The prediction uses the interval's mean u, as base.first_order_observer.
With e_k the innovation, v = e / T_s and gain (k_1, k_2):
    v_k = w_k - d_{k-1} + (1 - k_1) v_{k-1},  d_k = d_{k-1} + k_2 T_s v_k
    => d_hat = k_2 T_s / (1 + (k_1 + k_2 T_s - 2) z^-1 + (1 - k_1) z^-2) w.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.linalg import solve_discrete_are

from collide.errors import MonitorError
from collide.monitors.base import FloatArray, MonitorResult, MonitorSettings, register
from collide.monitors.common import apply_variant, missing_link_state, missing_torque, missing_variant
from collide.monitors.extobs import (
    momentum_drive,
    momentum_inputs,
    observer_gains,
    option_choice,
    option_gains,
    pole_filter,
)
from collide.robot import RobotModel
from collide.signals import Recording

MODELS = ("random-walk", "white")
MODEL_OPTION = "kalman_model"
Q_OPTION = "kalman_q"  # disturbance noise density per joint
R_OPTION = "kalman_r"  # momentum measurement noise density per joint
QP_OPTION = "kalman_q_momentum"  # momentum process noise density per joint (random-walk)


def white_gain(q: FloatArray, r: FloatArray, dt: float) -> FloatArray:
    """Steady Kalman gain K (n,) of the momentum alone, Q = q T_s, R = r / T_s (scalar Riccati fixed point)."""
    q_d, r_d = q * dt, r / dt
    p = 0.5 * (q_d + np.sqrt(q_d**2 + 4.0 * q_d * r_d))  # P = P R / (P + R) + Q, a priori
    gain: FloatArray = p / (p + r_d)
    return gain


def random_walk_gain(q: FloatArray, r: FloatArray, q_p: FloatArray, dt: float) -> FloatArray:
    """Steady Kalman gains (n, 2), (k_1 on p, k_2 on d), of the (p, d) model (module docstring).

    Raises:
        MonitorError: the Riccati equation has no stabilizing solution for these noises.
    """
    a = np.array([[1.0, dt], [0.0, 1.0]])
    c = np.array([[1.0], [0.0]])  # C^T
    out = np.empty((q.shape[0], 2))
    for j in range(q.shape[0]):  # n 2x2 Riccati equations
        qd = np.array([[q_p[j] * dt + q[j] * dt**3 / 3.0, q[j] * dt**2 / 2.0], [q[j] * dt**2 / 2.0, q[j] * dt]])
        try:
            p = solve_discrete_are(a.T, c, qd, np.array([[r[j] / dt]]))
        except (ValueError, np.linalg.LinAlgError) as err:
            raise MonitorError(
                f"kalman: no steady state for joint {j + 1} with q={q[j]:g}, r={r[j]:g}: {err}"
            ) from None
        out[j] = p[:, 0] / (p[0, 0] + r[j] / dt)
    return out


def kalman_estimate(w: FloatArray, dt: float, model: str, q: FloatArray, r: FloatArray, q_p: FloatArray) -> FloatArray:
    """d_hat (N, n) of the steady-state filter on the drive w (N, n) (module docstring)."""
    from scipy.signal import lfilter

    if model == "white":
        gain = white_gain(q, r, dt)
        return pole_filter(gain * w, 1.0 - gain)  # d_k = (1 - K) d_{k-1} + K w_k
    gains = random_walk_gain(q, r, q_p, dt)
    out = np.empty_like(w)
    for j, (k_1, k_2) in enumerate(gains):
        out[:, j] = lfilter([k_2 * dt], [1.0, k_1 + k_2 * dt - 2.0, 1.0 - k_1], w[:, j])
    return out


@register
class KalmanObserver:
    """Steady-state Kalman filter of (p, tau_ext) per joint (ext_observer's DKalmanObserver)."""

    name: ClassVar[str] = "kalman"
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "Kalman filter (ext_observer): p measured, tau_ext a random walk; Butterworth at K_O"

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        return (
            missing_torque(rec, settings)
            or missing_link_state(rec, settings)
            or missing_variant(rec, settings, self.name)
        )

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        model = option_choice(settings, MODEL_OPTION, MODELS)
        k_o = observer_gains(settings, robot.n)
        r = option_gains(settings, R_OPTION, np.ones(robot.n))
        q = option_gains(settings, Q_OPTION, r * k_o ** (4 if model == "random-walk" else 2))
        q_p = option_gains(settings, QP_OPTION, np.zeros(robot.n), strict=False)
        p, u, tau, notes = momentum_inputs(rec, robot, settings)
        d_hat = kalman_estimate(momentum_drive(p, u, rec.dt_s), rec.dt_s, model, q, r, q_p)
        mu, extras, vnotes = apply_variant(self.name, d_hat, rec, robot, settings, tau)
        if model == "white":
            how = "white disturbance: the first-order momentum observer with K_O = -ln(1 - K)/T_s ~ sqrt(q/r)"
        else:
            how = "random-walk disturbance: w^2/(s^2 + sqrt(2) w s + w^2) tau_ext, w = (q/r)^(1/4) (q_p = 0)"
        return MonitorResult(self.name, mu, notes=(*notes, f"steady-state Kalman gain; {how}", *vnotes), extras=extras)


__all__ = ["MODELS", "kalman_estimate", "random_walk_gain", "white_gain"]
