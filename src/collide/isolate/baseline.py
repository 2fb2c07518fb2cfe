"""What isolate.event subtracts from mu before it estimates a contact (its docstring: Baseline).

pre-event: the median of mu over [i_detect - 3/K_O - 0.1 s, i_detect - 3/K_O).
friction: that median taken of mu - theta . Phi~ plus, per sample, the friction model
    b_i(t) = theta_i . Phi~_i(t),   Phi_i = [dq_i, tanh(dq_i / v_s)]
(collide.friction_model, survey eq. 1, through the observer's filter of eq. 47), theta_i <= 0 and
v_s from VELOCITY_GRID fitted by least squares on the contact-free samples within FRICTION_SPAN_S
of the event.

friction_baselines forms the events' regressors one after the other in buffers sized once for the
longest span (a span's regressors are (span, n, 1 + G) floats, ~1.6 MB for 4 s at 1 kHz, and
fresh arrays of that size cost more in page faults than in arithmetic), then fits every event on
every v_s in one batch (_best_fits).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from collide.friction_model import VELOCITY_GRID
from collide.recursion import first_order_filter
from collide.spill import all_row, median_of_columns

FloatArray = npt.NDArray[np.float64]

SETTLE_TIME_CONSTANTS = 3.0
BASELINE_S = 0.1
# baseline="friction": the contact-free samples within this many seconds of an event fit the friction model
FRICTION_SPAN_S = 2.0
# ... and fewer of them than this many observer time constants 1/K_O do not
MIN_FIT_TIME_CONSTANTS = 10.0

Baseline = tuple[FloatArray | None, str | None]  # (offset (n,) or (M, n), or None with the reason)


def settle_samples(k_o: float, dt: float) -> int:
    """Samples the residual needs to settle after a step: ceil(3 / (K_O dt)) (eq. 47), 0 if unknown."""
    return int(math.ceil(SETTLE_TIME_CONSTANTS / (k_o * dt))) if k_o > 0 and dt > 0 else 0


def pre_event(mu: FloatArray, i_detect: int, k_o: float, dt: float) -> Baseline:
    """Median of mu before the event's rise, (n,), or None with the reason."""
    gap = settle_samples(k_o, dt)
    length = int(round(BASELINE_S / dt)) if dt > 0 else 0
    stop = i_detect - gap
    start = max(0, stop - length)
    if stop - start < 10:
        return None, "fewer than 10 samples before the event: mu used without baseline"
    window = mu[start:stop]
    base = median_of_columns(window)  # np.nanmedian's values
    if not np.all(np.isfinite(base)):
        return None, "no finite samples before the event: mu used without baseline"
    return base, None


def observed(x: FloatArray, k_o: float, dt: float, out: FloatArray | None = None) -> FloatArray:
    """x (N, ...) through the observer's first-order filter (eq. 47), started in steady state.

    As friction.observed_regressors (monitors.base.first_order_observer's discretisation: the
    trapezoid mean of the input, pole exp(-K_O dt)), but from y = x_0: the span starts mid-log.
    out: a buffer of x's shape (not x) to compute in.
    """
    drive = np.empty_like(x) if out is None else out  # the trapezoid means less x_0, filtered in place
    drive[0] = 0.0
    np.add(x[1:], x[:-1], out=drive[1:])
    drive[1:] *= 0.5
    drive[1:] -= x[:1]
    first_order_filter(drive, math.exp(-k_o * dt), out=drive)
    drive += x[:1]  # linear: x_0 stays x_0
    return drive


def friction_baselines(
    mu: FloatArray,
    dq: FloatArray,
    t_s: FloatArray,
    events: Sequence[tuple[int, int]],
    k_o: float,
    free: npt.NDArray[np.bool_] | None,
) -> list[Baseline]:
    """(M, n) baseline over each event's samples (i_detect..i_end): pre-event offset + fitted friction.

    None with the reason when too few contact-free samples surround the event. The same for each
    event as alone; one set of buffers serves them all.
    """
    N, n = mu.shape
    dt = float(t_s[1] - t_s[0]) if N > 1 else 0.0
    if not (dt > 0 and k_o > 0):
        return [(None, "no clock or gain: pre-event baseline without the friction model")] * len(events)
    span = int(round(FRICTION_SPAN_S / dt))
    grid = np.asarray(VELOCITY_GRID, dtype=np.float64)
    width = max((min(N, e + 1 + span) - max(0, d - span) for d, e in events), default=0)
    x_buf, phi_buf = np.empty((2, width, n, 1 + grid.size))  # the regressors, filtered; x_buf then the fit rows
    out: list[Baseline | None] = [None] * len(events)
    fitted: list[tuple[int, int, int, int, FloatArray]] = []  # (event, i_detect, i_end, lo, its model's regressors)
    pair_moments: list[tuple[FloatArray, FloatArray, FloatArray]] = []  # each fitted event's
    gap = settle_samples(k_o, dt)
    for e, (i_detect, i_end) in enumerate(events):
        a, b = max(0, i_detect - span), min(N, i_end + 1 + span)
        x, phis = x_buf[: b - a], phi_buf[: b - a]
        rows = _fit_rows(mu, dq, free, a, b, i_detect, i_end, gap)
        if np.count_nonzero(rows) < MIN_FIT_TIME_CONSTANTS / (k_o * dt):
            out[e] = (
                None,
                "too few contact-free samples around the event: pre-event baseline without the friction model",
            )
            continue
        # friction_model.friction_regressors' columns [dq, tanh(dq / v_s)] for every v_s of the grid
        # (dq once), through the observer's filter in one pass: (M, n, 1 + G)
        x[..., 0] = v = np.nan_to_num(dq[a:b])
        _tanh_grid(v, grid, out=x[..., 1:])  # from dq's contiguous copy, not x's strided column
        observed(x, k_o, dt, out=phis)
        # the model is needed from the pre-event window (pre_event's) to the event's end only
        lo = max(a, i_detect - gap - int(round(BASELINE_S / dt)))
        fitted.append((e, i_detect, i_end, lo, phis[lo - a : i_end + 1 - a].copy()))
        fit_rows = np.compress(rows, phis, axis=0, out=x_buf[: np.count_nonzero(rows)])
        pair_moments.append(_pair_moments(fit_rows, mu[a:b][rows]))  # (G, n, 2, 2), (G, n, 2), (n,)
    if fitted:  # every event's fits on every v_s at once
        coefs = _best_fits(*(np.stack(m) for m in zip(*pair_moments)))
        for (e, i_detect, i_end, lo, win), coef in zip(fitted, coefs):
            model = np.einsum("mjk,jk->mj", win, coef)  # theta . Phi~ per joint
            center, why = pre_event(mu[lo : i_end + 1] - model, i_detect - lo, k_o, dt)  # the median of mu - model
            out[e] = (None, why) if center is None else (center + model[i_detect - lo :], None)
    return [o if o is not None else (None, None) for o in out]


def _fit_rows(
    mu: FloatArray,
    dq: FloatArray,
    free: npt.NDArray[np.bool_] | None,
    a: int,
    b: int,
    i_detect: int,
    i_end: int,
    gap: int,
) -> npt.NDArray[np.bool_]:
    """The span's samples a..b-1 the fit may use: free, finite, and never the event, its rise nor its decay."""
    rows = np.ones(b - a, dtype=bool) if free is None else np.asarray(free[a:b], dtype=bool).copy()
    rows[max(0, i_detect - gap - a) : min(b, i_end + 1 + 5 * gap // 3) - a] = False  # whatever free says
    rows &= all_row(np.isfinite(mu[a:b])) & all_row(np.isfinite(dq[a:b]))  # np.all(axis=1), a column at a time
    return rows


def _best_fits(gram: FloatArray, rhs: FloatArray, total: FloatArray) -> FloatArray:
    """theta per event and joint on its best v_s' two columns [dq, tanh(dq / v_s)], 0 elsewhere: (E, n, 1 + G).

    gram (E, G, n, 2, 2), rhs (E, G, n, 2), total (E, n): _pair_moments of each event's fit rows.
    """
    E, G, n = rhs.shape[:3]
    totals = np.broadcast_to(total[:, None, :], (E, G, n)).reshape(-1)
    theta_g, ssr_g = dissipative_fit(gram.reshape(-1, 2, 2), rhs.reshape(-1, 2), totals)
    theta_g, ssr_g = theta_g.reshape(E, G, n, 2), ssr_g.reshape(E, G, n)
    best = np.full((E, n), math.inf)  # the fits' sums of squares
    coef = np.zeros((E, n, 1 + G))
    for g in range(G):  # the first v_s of the smallest sum wins
        better = ssr_g[:, g] < best
        best = np.where(better, ssr_g[:, g], best)
        coef[better] = 0.0
        coef[better, 0] = theta_g[:, g][better, 0]
        coef[better, 1 + g] = theta_g[:, g][better, 1]
    return coef


def _tanh_grid(v: FloatArray, grid: FloatArray, out: FloatArray) -> FloatArray:
    """tanh(v / v_s) for every v_s of the grid into out (..., G), from expm1.

    tanh|y| = -E / (2 + E) with E = expm1(-2|y|); where the grid holds v_s and 2 v_s, E at v_s
    follows from E at 2 v_s as E (E + 2) (exp(2z) - 1 = (exp(z) - 1)(exp(z) + 1)): one expm1
    per octave chain instead of one tanh per v_s (tanh costs ~3 expm1 here). Equal to np.tanh
    to a few ulps.
    """
    a = np.abs(v)
    a *= -2.0
    sign = np.sign(v)
    e, tmp = np.empty_like(v), np.empty_like(v)  # in place: temporaries of this size cost page faults
    prev = math.nan
    for g in np.argsort(grid)[::-1]:  # largest v_s first: its half follows from it
        vs = float(grid[g])
        if prev == 2.0 * vs:
            np.add(e, 2.0, out=tmp)
            e *= tmp
        else:
            np.divide(a, vs, out=e)
            np.expm1(e, out=e)
        prev = vs
        col = out[..., g]
        np.add(e, 2.0, out=tmp)
        np.divide(e, tmp, out=tmp)
        np.negative(tmp, out=tmp)
        np.multiply(tmp, sign, out=col)
    return out


def _pair_moments(phi: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """moments of the column pairs [0, g] (g = 1..k-1) of every joint: ((k-1, n, 2, 2), (k-1, n, 2), (n,)).

    phi: (R, n, k), y: (R, n), centred over the R rows (the fit's constant). Only the sums the
    pairs use are formed (each joint's Gram diagonal and column 0's row), not the k x k Gram.
    """
    phi -= phi.mean(axis=0)  # centred in place (the caller's copy of the fit rows)
    yc = y - y.mean(axis=0)
    diag = np.einsum("rjk,rjk->jk", phi, phi)  # (n, k)
    cross = np.einsum("rj,rjk->jk", phi[..., 0], phi)  # (n, k): column 0 with each
    rhs_all = np.einsum("rjk,rj->jk", phi, yc)  # (n, k)
    total: FloatArray = np.einsum("rj,rj->j", yc, yc)
    k, n = phi.shape[2], phi.shape[1]
    gram = np.empty((k - 1, n, 2, 2))
    gram[..., 0, 0] = diag[:, 0]
    gram[..., 0, 1] = gram[..., 1, 0] = cross[:, 1:].T
    gram[..., 1, 1] = diag[:, 1:].T
    rhs = np.empty((k - 1, n, 2))
    rhs[..., 0] = rhs_all[:, 0]
    rhs[..., 1] = rhs_all[:, 1:].T
    return gram, rhs, total


def dissipative_fit(gram: FloatArray, rhs: FloatArray, total: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per column j, y_j ~ c_j + phi_j @ theta_j by least squares with theta_j <= 0 (the residual sees -tau_F).

    From the centred moments of each column j, Phi_j^T Phi_j (n, k, k), Phi_j^T y_j (n, k) and
    y_j^T y_j (n,) (_pair_moments' for k = 2 regressors; k small). Every subset of the k
    columns is fitted (normal equations, all columns at once); per column the best fit whose
    coefficients all have the dissipative sign wins (the empty subset, a constant, always
    qualifies). Returns (theta (n, k), sum of squared residuals (n,)).
    """
    k = gram.shape[1]
    best_ssr, best_theta = total, np.zeros((gram.shape[0], k))
    for mask in range(1, 1 << k):
        cols = [c for c in range(k) if mask >> c & 1]
        g, r = gram[:, cols][:, :, cols], rhs[:, cols]
        coef = np.einsum("jkl,jl->jk", _pinv(g), r)  # pinv: a column that never moves
        ssr = total - np.einsum("jk,jk->j", coef, r)  # the residual sum of squares of the LS fit
        ok = np.all(coef <= 0, axis=1) & (ssr < best_ssr)
        best_ssr = np.where(ok, ssr, best_ssr)
        best_theta[ok] = 0.0
        best_theta[np.ix_(ok, cols)] = coef[ok]
    return best_theta, best_ssr


def _pinv(g: FloatArray) -> FloatArray:
    """np.linalg.pinv of (m, k, k) Gram matrices; for k = 1 without an SVD per matrix: 1/g, or 0 for g = 0.

    np.linalg.pinv's own values there (its SVD gives s = |g| and u v = sign(g), kept while
    s > 1e-15 s), bit for bit for 1e-150 < |g| < 1e150 (beyond, LAPACK rescales); g is a sum of
    squared regressors of order 1 over the fit's rows.
    """
    if g.shape[1:] != (1, 1):
        return np.asarray(np.linalg.pinv(g), dtype=np.float64)
    out = np.zeros_like(g)
    np.divide(1.0, g, out=out, where=g != 0.0)
    return out
