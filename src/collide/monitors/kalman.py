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

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import FloatArray, MonitorResult, MonitorSettings, register
from collide.monitors.common import (
    TorqueVariantOptions,
    apply_variant,
)
from collide.monitors.extobs import (
    Carry,
    ExternalTorqueObserver,
    momentum_drive,
    momentum_inputs,
    observer_gains,
    option_choice,
    option_gains,
)
from collide.monitors.optiontypes import choice, numbers
from collide.robot import RobotModel
from collide.signals import Recording

MODELS = ("random-walk", "white")
MODEL_OPTION = "kalman_model"
Q_OPTION = "kalman_q"  # disturbance noise density per joint
R_OPTION = "kalman_r"  # momentum measurement noise density per joint
QP_OPTION = "kalman_q_momentum"  # momentum process noise density per joint (random-walk)


@dataclass(frozen=True)
class KalmanOptions(TorqueVariantOptions):
    kalman_model: str = choice(*MODELS, help="tau_ext a random walk, or white noise")
    kalman_q: tuple[float, ...] | None = numbers("disturbance noise density, one or one per joint (default from K_O)")
    kalman_r: tuple[float, ...] | None = numbers("momentum measurement noise density, one or one per joint (default 1)")
    kalman_q_momentum: tuple[float, ...] | None = numbers(
        "momentum process noise density (random-walk), one or one per joint (default 0)", strict=False
    )


def white_gain(q: FloatArray, r: FloatArray, dt: float) -> FloatArray:
    """Steady Kalman gain K (n,) of the momentum alone, Q = q T_s, R = r / T_s (scalar Riccati fixed point)."""
    q_d, r_d = q * dt, r / dt
    p = 0.5 * (q_d + np.sqrt(q_d**2 + 4.0 * q_d * r_d))  # P = P R / (P + R) + Q, a priori
    gain: FloatArray = p / (p + r_d)
    return gain


SDA_STEPS = 60  # doubling steps at most; each squares the contraction, ~10-20 reach round-off


def random_walk_gain(q: FloatArray, r: FloatArray, q_p: FloatArray, dt: float) -> FloatArray:
    """Steady Kalman gains (n, 2), (k_1 on p, k_2 on d), of the (p, d) model (module docstring).

    The a priori covariance P solves the filter DARE P = A P A^T - A P C^T (C P C^T + R)^-1 C P A^T + Q;
    here by the structured doubling algorithm, all joints' 2x2 equations at once (batched):
    A_0 = A^T, G_0 = C^T R^-1 C, H_0 = Q; W = (I + G H)^-1; A <- A W A, G <- G + A W G A^T,
    H <- H + A^T H W A; H -> P quadratically (scipy's solve_discrete_are gives the same P, one
    joint at a time, 50-100 ms per joint on this machine).

    Raises:
        MonitorError: no converged, positive solution for these noises.
    """
    n = q.shape[0]
    a = np.broadcast_to(np.array([[1.0, 0.0], [dt, 1.0]]), (n, 2, 2)).copy()  # A^T of A = [[1, dt], [0, 1]]
    g = np.zeros((n, 2, 2))
    g[:, 0, 0] = dt / r  # C^T R^-1 C with R = r / T_s
    h = np.empty((n, 2, 2))  # Q: white noise of densities q_p, q through A over T_s
    h[:, 0, 0] = q_p * dt + q * dt**3 / 3.0
    h[:, 0, 1] = h[:, 1, 0] = q * dt**2 / 2.0
    h[:, 1, 1] = q * dt
    eye = np.eye(2)
    done = False
    for _ in range(SDA_STEPS):
        w = np.linalg.inv(eye + g @ h)
        a_t = a.transpose(0, 2, 1)
        h_next = h + a_t @ h @ w @ a
        g = g + a @ w @ g @ a_t
        a = a @ w @ a
        done = bool(np.abs(h_next - h).max() <= 1e-14 * np.abs(h_next).max())
        h = h_next
        if done:
            break
    if not (done and np.all(np.isfinite(h)) and np.all(h[:, 0, 0] > 0)):
        raise MonitorError(f"kalman: no steady state for q={q.tolist()}, r={r.tolist()}; give positive, finite noises")
    gains: FloatArray = h[:, :, 0] / (h[:, 0, 0] + r / dt)[:, None]
    return gains


def kalman_estimate(
    w: FloatArray,
    dt: float,
    model: str,
    q: FloatArray,
    r: FloatArray,
    q_p: FloatArray,
    carry: Carry | None = None,
) -> FloatArray:
    """d_hat (N, n) of the steady-state filter on the drive w (N, n) (module docstring).

    carry: a time chunk's state (ChunkState.carry "zi": each joint's filter state), continued and updated.
    """
    from scipy.signal import lfilter

    if model == "white":
        gain = white_gain(q, r, dt)
        num, den = gain[:, None], np.stack([np.ones_like(gain), gain - 1.0], axis=1)  # d_k = (1 - K) d_k-1 + K w_k
    else:
        k_1, k_2 = random_walk_gain(q, r, q_p, dt).T
        num = (k_2 * dt)[:, None]
        den = np.stack([np.ones_like(k_1), k_1 + k_2 * dt - 2.0, 1.0 - k_1], axis=1)
    out = np.empty_like(w)
    zi = carry["zi"] if carry else np.zeros((w.shape[1], den.shape[1] - 1))
    zf = np.empty_like(zi)
    for j in range(w.shape[1]):  # n IIR filters, each over all samples
        out[:, j], zf[j] = lfilter(num[j], den[j], w[:, j], zi=zi[j])
    if carry is not None:
        carry["zi"] = zf
    return out


@register
class KalmanObserver(ExternalTorqueObserver):
    """Steady-state Kalman filter of (p, tau_ext) per joint (ext_observer's DKalmanObserver)."""

    name: ClassVar[str] = "kalman"
    Options: ClassVar[type[KalmanOptions]] = KalmanOptions
    needs: ClassVar[tuple[str, ...]] = ("tau_m|tau_J", "q", "dq")
    summary: ClassVar[str] = "Kalman filter (ext_observer): p measured, tau_ext a random walk; Butterworth at K_O"

    def _run(
        self, rec: Recording, robot: RobotModel, settings: MonitorSettings, dt: float, carry: Carry | None
    ) -> MonitorResult:
        model = option_choice(settings, MODEL_OPTION, MODELS, owner=self.name)
        k_o = observer_gains(settings, robot.n)
        r = option_gains(settings, R_OPTION, np.ones(robot.n), owner=self.name)
        q = option_gains(settings, Q_OPTION, r * k_o ** (4 if model == "random-walk" else 2), owner=self.name)
        q_p = option_gains(settings, QP_OPTION, np.zeros(robot.n), strict=False, owner=self.name)
        p, u, tau, notes = momentum_inputs(rec, robot, settings, owner=self.name)
        w = momentum_drive(p, u, dt, carry)
        d_hat = kalman_estimate(w, dt, model, q, r, q_p, carry)
        if carry is not None and p.shape[0]:
            carry.update(p=p[-1].copy(), u=u[-1].copy())
        mu, extras, vnotes = apply_variant(self.name, d_hat, rec, robot, settings, tau)
        if model == "white":
            how = "white disturbance: the first-order momentum observer with K_O = -ln(1 - K)/T_s ~ sqrt(q/r)"
        else:
            how = "random-walk disturbance: w^2/(s^2 + sqrt(2) w s + w^2) tau_ext, w = (q/r)^(1/4) (q_p = 0)"
        return MonitorResult(self.name, mu, notes=(*notes, f"steady-state Kalman gain; {how}", *vnotes), extras=extras)


__all__ = ["MODELS", "kalman_estimate", "random_walk_gain", "white_gain"]
