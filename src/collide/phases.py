"""Motion phases of a log: at rest, moving, accelerating (issue 13 item 7). No printing.

libfranka's setCollisionBehavior takes separate thresholds for "acceleration/deceleration and
constant velocity movement phases", and franka_ros users ask for one more, at rest: the model
errors a residual carries differ between them (friction is static at rest and flips sign with
the velocity, an inertia error shows only while accelerating). Each sample gets one phase of
the whole robot, by simple rules without hysteresis:

- accelerating: some |ddq_i| > ACCEL_RAD_S2;
- at rest: otherwise, when every |dq_i| < REST_SPEED_RAD_S;
- moving: otherwise.

dq is the logged link velocity (else the backward difference of q), low-passed causally at
PHASE_FILTER_HZ (first order: y_k = a y_(k-1) + (1 - a) x_k, y_0 = x_0, a = exp(-2 pi f dt)) so
that encoder noise does not flip the phase; ddq is the
backward difference of that filtered velocity. Both are causal: a robot could classify online.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from collide import spill
from collide.recursion import first_order_filter
from collide.signals import Recording

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

PHASES = ("rest", "moving", "accelerating")
REST, MOVING, ACCELERATING = 0, 1, 2
REST_SPEED_RAD_S = 0.05  # every |dq_i| below: at rest (also calibration's --bias rest and units' check)
ACCEL_RAD_S2 = 0.5  # some |ddq_i| above: accelerating
PHASE_FILTER_HZ = 5.0  # corner of the causal low-pass on dq before the rules


def _settled(x: FloatArray, a: float, y_prev: FloatArray) -> FloatArray:
    """y_k = a y_{k-1} + (1 - a) x_k from y_{-1} = y_prev: with z = y - y_prev, z_k = a z_{k-1} +
    (1 - a)(x_k - y_prev) from z_{-1} = 0 (first_order_filter); y_prev = x_0 gives y_0 = x_0."""
    out = spill.rows_op(np.subtract, x, y_prev)
    first_order_filter(out, a, out=out)
    return spill.rows_op(np.add, out, y_prev, out=out)


def classify(dq: FloatArray, dt: float) -> IntArray:
    """(N,) phase index (REST, MOVING, ACCELERATING) of each sample from the velocity dq (N, n).

    Block by block (collide.spill): the low-pass continues from the previous block's last
    filtered velocity (the same recursion) and ddq takes that velocity too, so a long log's
    result is the whole-array one and its temporaries one block's.
    """
    n = dq.shape[0]
    if n == 0 or dt <= 0:
        return np.full(n, MOVING, dtype=np.int64)
    if n < 2:
        return _phase(np.nan_to_num(np.asarray(dq, dtype=np.float64)), np.zeros(dq.shape))
    a = math.exp(-2.0 * math.pi * PHASE_FILTER_HZ * dt)
    phase: IntArray = spill.empty((n,), np.int64)
    v_last: FloatArray | None = None
    for i0, i1 in spill.blocks(n):
        x = np.asarray(dq[i0:i1], dtype=np.float64)
        if not np.isfinite(x.sum()):  # a finite sum: no NaN or inf to replace
            x = np.nan_to_num(x)
        v = _settled(x, a, x[0] if v_last is None else v_last)  # y_0 = x_0
        acc = np.empty_like(v)  # the backward difference of v, from the previous block's last (else 0)
        acc[0] = (v[0] - v_last) / dt if v_last is not None else 0.0
        np.subtract(v[1:], v[:-1], out=acc[1:])
        acc[1:] /= dt
        v_last = v[-1].copy()
        phase[i0:i1] = _phase(v, acc)
    return phase


def _phase(v: FloatArray, acc: FloatArray) -> IntArray:
    """The rules of the module doc on the filtered velocity v and acceleration acc (k, n)."""
    phase = np.full(v.shape[0], MOVING, dtype=np.int64)
    phase[spill.all_row(np.abs(v) < REST_SPEED_RAD_S)] = REST
    phase[spill.any_row(np.abs(acc) > ACCEL_RAD_S2)] = ACCELERATING
    return phase


def motion_phases(rec: Recording) -> IntArray | None:
    """The phase of every sample of rec (classify), from dq, else the backward difference of q; None without either."""
    if rec.n_samples < 2:
        return None
    if rec.has("dq"):
        dq = rec["dq"]
    elif rec.has("q"):
        dq = np.zeros_like(rec["q"])
        dq[1:] = np.diff(rec["q"], axis=0) / rec.dt_s
    else:
        return None
    return classify(dq, rec.dt_s)


__all__ = [
    "ACCELERATING",
    "ACCEL_RAD_S2",
    "MOVING",
    "PHASES",
    "PHASE_FILTER_HZ",
    "REST",
    "REST_SPEED_RAD_S",
    "classify",
    "motion_phases",
]
