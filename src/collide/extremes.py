"""Extreme values of a collision-free residual: a Gumbel fit of window peaks (issue 13 item 7). No printing.

The collision (reflex) level of libfranka's setCollisionBehavior stops the robot, so it has to
sit where the collision-free motion does not reach it in a working shift, not only in the few
seconds of logs it was calibrated on (that is eq. 54's mu_max, the contact level). The peaks of
|mu_i - c_i| over windows of WINDOW_S are maxima of many weakly correlated samples (the
observer's memory is 1/K_O, 7-100 ms): by the Fisher-Tippett-Gnedenko theorem their law tends
to a generalized extreme-value law, fitted here in its Gumbel form (light, exponential-like tails,
as Gaussian noise and bounded model errors give), by L-moments (Hosking 1990: unbiased and stable
from a few dozen peaks, where maximum likelihood is not):

    F(x) = exp(-exp(-(x - loc) / scale)),  scale = l2 / ln 2,  loc = l1 - gamma * scale.

The peak over n independent windows is Gumbel(loc + scale ln n, scale), so the level that the
collision-free motion exceeds with probability `risk` in a horizon of n windows is

    x(n, risk) = loc + scale * (ln n - ln(-ln(1 - risk))).

A Gaussian's window maxima have a lighter tail than the Gumbel that fits them (the Gumbel is
their limit from above), so the extrapolation errs on the high side: a reflex level a little
too high rather than one the free motion reaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

EULER_GAMMA = 0.5772156649015329
WINDOW_S = 0.25  # window of one peak: many observer time constants (1/K_O), short enough for a dozen per log
HORIZON_H = 8.0  # the horizon the collision level must hold for: a working shift
RISK = 0.01  # the probability that collision-free motion reaches the collision level once in the horizon
MIN_WINDOWS = 10  # fewer peaks than this: no fit (the caller falls back)
MIN_FILL = 0.5  # a window counts when at least this fraction of its samples are usable


@dataclass(frozen=True)
class GumbelFit:
    """Gumbel laws of the window peaks of |mu_i - c_i|, one per column.

    loc, scale: (m,) location and scale; windows: how many peaks were fitted; window_s: the
    window length they came from.
    """

    loc: FloatArray
    scale: FloatArray
    windows: int
    window_s: float

    def level(self, n_windows: float, risk: float = RISK) -> FloatArray:
        """(m,) the level that the peak over n_windows windows exceeds with probability risk."""
        out: FloatArray = self.loc + self.scale * (math.log(max(n_windows, 1.0)) - math.log(-math.log1p(-risk)))
        return out

    def exceedance(self, level: FloatArray, n_windows: float) -> FloatArray:
        """(m,) the probability that the peak over n_windows windows exceeds level (per column)."""
        z = (np.asarray(level, dtype=np.float64) - self.loc) / np.where(self.scale > 0, self.scale, np.inf)
        out: FloatArray = -np.expm1(-n_windows * np.exp(-z))
        return out


def horizon_windows(horizon_h: float, window_s: float, fraction: float = 1.0) -> float:
    """How many windows of window_s the horizon holds (fraction: of the time spent in one phase)."""
    return max(1.0, horizon_h * 3600.0 * fraction / window_s)


def fit_gumbel(peaks: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(loc, scale), each (m,), of a Gumbel law fitted to peaks (K, m) by L-moments (K >= 2).

    l1 = b0 and l2 = 2 b1 - b0 with b0 the mean and b1 = mean over the sorted peaks x_(i) of
    (i - 1) / (K - 1) x_(i); scale = l2 / ln 2, loc = l1 - gamma scale (Hosking 1990).
    """
    x = np.sort(np.asarray(peaks, dtype=np.float64), axis=0)
    k = x.shape[0]
    b0 = x.mean(axis=0)
    weights = np.arange(k, dtype=np.float64) / (k - 1)
    b1 = (weights[:, None] * x).mean(axis=0)
    scale = np.maximum(2.0 * b1 - b0, 0.0) / math.log(2.0)
    loc = b0 - EULER_GAMMA * scale
    return loc, scale


def window_peaks(t_s: FloatArray, dev: FloatArray, usable: BoolArray, window_s: float = WINDOW_S) -> FloatArray:
    """(K, m) the peak of dev (N, m) over the usable samples of each window of window_s seconds.

    Windows are counted from the first sample; a window enters when at least MIN_FILL of the
    samples a full window holds are usable (a contact, the start-up or another phase cut the rest).
    """
    n = t_s.shape[0]
    if n < 2 or not usable.any():
        return np.empty((0, dev.shape[1]))
    dt = float(t_s[-1] - t_s[0]) / (n - 1)
    per_window = max(1, int(round(window_s / dt))) if dt > 0 else n
    index = np.floor((t_s - t_s[0]) / window_s).astype(np.int64) if dt > 0 else np.zeros(n, np.int64)
    starts = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])  # the clock is non-decreasing
    masked = np.where(usable[:, None], dev, -np.inf)
    peaks = np.maximum.reduceat(masked, starts, axis=0)
    counts = np.add.reduceat(usable.astype(np.int64), starts)
    keep = counts >= MIN_FILL * per_window
    out: FloatArray = peaks[keep]
    return out


__all__ = [
    "HORIZON_H",
    "MIN_WINDOWS",
    "RISK",
    "WINDOW_S",
    "GumbelFit",
    "fit_gumbel",
    "horizon_windows",
    "window_peaks",
]
