"""Measurement chain of the survey's Section VII-B, applied to the true logged samples.

The physical effects (friction, harmonic-drive ripple, end-effector mass) act inside the
simulated dynamics (dynamics.py); this module turns true signals into what sensors would log.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from collide.sim.scenario import Effects

FloatArray = npt.NDArray[np.float64]


def quantize(x: FloatArray, step: FloatArray | float) -> FloatArray:
    """Round to the nearest multiple of step (per column when step is (n,))."""
    return np.round(x / step) * step


def hysteresis(x: FloatArray, width: float) -> FloatArray:
    """Play operator of total width `width`: the output follows x only once |x - y| > width/2, (N, n)."""
    half = 0.5 * width
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, x.shape[0]):  # a recursion in k, vectorized over joints
        y[k] = np.clip(y[k - 1], x[k] - half, x[k] + half)
    return y


def low_pass(x: FloatArray, cutoff_hz: float, dt_s: float) -> FloatArray:
    """First-order low-pass 1/(1 + s/w_c), exact for piecewise-constant input, started at rest on x[0]."""
    a = math.exp(-2.0 * math.pi * cutoff_hz * dt_s)
    zi = (a * x[0])[None, :]
    y, _ = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=zi)
    return np.asarray(y)


def delay(x: FloatArray, t_s: FloatArray, delay_s: float) -> FloatArray:
    """x(t - delay), linearly interpolated, holding x[0] before the start, (N, n)."""
    return np.stack([np.interp(t_s - delay_s, t_s, x[:, j]) for j in range(x.shape[1])], axis=1)


def backward_difference(x: FloatArray, dt_s: float, first: FloatArray) -> FloatArray:
    """Causal numerical derivative (x_k - x_{k-1}) / dt; row 0 is `first`."""
    d = np.empty_like(x)
    d[0] = first
    d[1:] = np.diff(x, axis=0) / dt_s
    return d


def measure(
    effects: Effects,
    t_s: FloatArray,
    true: Mapping[str, FloatArray],
    torque_name: str,
    effort_limit: FloatArray,
    rng: np.random.Generator,
) -> dict[str, FloatArray]:
    """Apply the measurement effects to the true signals; returns the logged signals.

    true: q, dq (and theta, dtheta for a flexible robot), the torque signal `torque_name`
    (tau_m rigid, tau_J flexible) and anything else, which passes unchanged (tau_m commanded
    on a flexible robot, desired trajectory). Each array (N, n).
    """
    out = {k: v.copy() for k, v in true.items()}
    dt = float(t_s[1] - t_s[0])
    position_pairs = [("q", "dq")] + ([("theta", "dtheta")] if "theta" in true else [])

    if effects.encoder_increments > 0:
        step = 2.0 * math.pi / (effects.encoder_increments * effects.gear_ratio)
        for pos, vel in position_pairs:
            out[pos] = quantize(true[pos], step)
            out[vel] = backward_difference(out[pos], dt, true[vel][0])

    tau = out[torque_name]
    if effects.torque_hysteresis_nm > 0:
        tau = hysteresis(tau, effects.torque_hysteresis_nm)
    if effects.torque_noise_nm > 0:
        tau = tau + rng.uniform(-effects.torque_noise_nm, effects.torque_noise_nm, size=tau.shape)
    if effects.torque_bits > 0:
        tau = quantize(tau, 2.0 * effort_limit / 2**effects.torque_bits)
    out[torque_name] = tau

    measured = [p for pair in position_pairs for p in pair] + [torque_name]
    if effects.filter_hz > 0:
        for name in measured:
            out[name] = low_pass(out[name], effects.filter_hz, dt)
    if effects.delay_s > 0:
        for name in measured:
            out[name] = delay(out[name], t_s, effects.delay_s)
    if effects.torque_delay_s > 0:
        out[torque_name] = delay(out[torque_name], t_s, effects.torque_delay_s)
    return out
