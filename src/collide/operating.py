"""The operating point (K_O, margin) chosen by leave-one-log-out on labelled logs. No printing.

The observer gain K_O sets how fast the residual follows a contact (r = K_O / (s + K_O) tau_ext,
eq. 48) and how much noise it passes; the margin epsilon_safe of eq. 54 sets how far above the
collision-free residual the thresholds sit. Both decide detection against false alarms, so
calibrate-threshold picks them together from a grid (K_O_GRID x the margins), each point scored
by leave-one-log-out (calibration.holdout: thresholds from the other logs' collision-free
samples, events scored on the held-out log's labels or ground truth).

Each monitor gets its own choice (calibrate-threshold runs the grid per monitor: their noise and
their response to a contact differ), written into its section with the table (GridChoice.record);
analyze and compare run each monitor at its section's k_o.

The choice (choose_operating_point): the most contacts detected, each by an alarm of its own
(an event starting in its window: one that runs on from an earlier contact raises none), within
the false-alarm budget
(false events per minute of held-out contact-free time); among ties the robust points first
(every grid neighbour, one K_O step or one margin step away, also within the budget), then the
shorter median delay, then fewer false alarms, then the larger margin, then the K_O nearest the
default 50 1/s.

Speed: the first-order observers (eqs. 44-48, base.first_order_observer) are linear in their
drive d_k = (p_k - p_{k-1}) / dt - mean u: r_k = a r_{k-1} + (1 - a) d_k with a = exp(-K_O dt).
The drive does not depend on K_O, so one dynamics pass at one K_O gives the residual at every
other by regain(): d is recovered exactly from r and filtered with the new pole. Monitors that
are not such an observer (or a non-raw variant, or per-joint gains) are run again per K_O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from collide.calibration import DEFAULT_MAX_FP_PER_MIN, HeldOut, RocRow, Run, holdout, roc
from collide.errors import ConfigError
from collide.monitors.base import first_order_filter

FloatArray = npt.NDArray[np.float64]

# The K_O grid [1/s]: the survey's robots run 25-75; 10 and 150 bracket them.
K_O_GRID = (10.0, 15.0, 25.0, 35.0, 50.0, 75.0, 100.0, 150.0)
DEFAULT_K_O = 50.0
# Monitors whose residual is base.first_order_observer at settings.k_o (variant raw): regain applies.
FIRST_ORDER_OBSERVERS = frozenset({"momentum", "link-momentum", "total-momentum", "motor-friction", "energy"})


def regain(mu: FloatArray, dt: float, k_from: float, k_to: float, restarts: Sequence[int] = ()) -> FloatArray:
    """The residual of a first-order observer at gain k_to from its residual mu (N, m) at k_from.

    mu_k = a mu_{k-1} + (1 - a) d_k (a = exp(-k_from dt), mu_{-1} = 0, base.first_order_observer)
    gives the drive d_k = (mu_k - a mu_{k-1}) / (1 - a), which the observer at k_to filters with
    a' = exp(-k_to dt). restarts: sample indices where the observer starts again from 0 (a
    gap in the log): mu_{k-1} counts as 0 there and the new filter starts from 0 too.

    Raises:
        ConfigError: a gain that is not > 0, or dt not > 0.
    """
    if not (k_from > 0 and k_to > 0 and dt > 0) or not all(map(math.isfinite, (k_from, k_to, dt))):
        raise ConfigError(f"regain: gains and period must be > 0, got {k_from}, {k_to}, {dt}")
    mu = np.asarray(mu, dtype=np.float64)
    if k_from == k_to or mu.shape[0] == 0:
        return mu.copy()
    a = math.exp(-k_from * dt)
    prev = np.zeros_like(mu)
    prev[1:] = mu[:-1]
    starts = sorted({0, *(int(i) for i in restarts if 0 < int(i) < mu.shape[0])})
    prev[starts] = 0.0
    drive = (mu - a * prev) / (1.0 - a)
    a_to = math.exp(-k_to * dt)
    out = np.empty_like(mu)
    for s, e in zip(starts, [*starts[1:], mu.shape[0]]):
        out[s:e] = first_order_filter(drive[s:e], a_to)
    return out


@dataclass(frozen=True)
class GridPoint:
    """One (K_O, margin) of the grid, scored by leave-one-log-out (roc: the summed held-out results)."""

    k_o: float
    roc: RocRow
    robust: bool = False

    @property
    def margin(self) -> float:
        return self.roc.margin

    @property
    def fp_per_min(self) -> float:
        """False events per minute; 0 without contact-free time (no false alarm could start)."""
        return self.roc.score.false_per_min if self.roc.score.false_per_min is not None else 0.0

    @property
    def delay_ms(self) -> float:
        d = self.roc.score.alarm_delay_ms_median
        return d if d is not None else math.inf


@dataclass(frozen=True)
class GridChoice:
    """The (K_O, margin) chosen by choose_operating_point and the table it chose from.

    points: every grid point (K_O outer, margin inner, ascending), robust set; fixed: which of
    k_o / margin the user fixed (a one-value axis); within_budget: the chosen point keeps the
    budget (else it has the fewest false alarms).
    """

    monitor: str
    k_o: float
    margin: float
    budget_per_min: float
    points: tuple[GridPoint, ...]
    within_budget: bool
    robust: bool
    fixed: tuple[str, ...] = ()

    @property
    def chosen(self) -> GridPoint:
        return next(p for p in self.points if p.k_o == self.k_o and p.margin == self.margin)

    def rows_at_k_o(self) -> tuple[RocRow, ...]:
        """The margin rows at the chosen K_O (calibration.OperatingPoint's table)."""
        return tuple(p.roc for p in self.points if p.k_o == self.k_o)

    def record(self) -> dict[str, object]:
        """TOML keys of the choice and its table: operating_point_table is a list of rows.

        k_o: the monitor's own K_O, which analyze and compare run it at (ThresholdsFile.k_o_of).
        """

        def num(x: float | None) -> float:
            return float("nan") if x is None else float(x)

        table = [
            {
                "k_o": float(p.k_o),
                "margin": float(p.margin),
                "detected": int(p.roc.score.alarms),
                "contacts": int(p.roc.score.n_contacts),
                "fp_per_min": num(p.roc.score.false_per_min),
                "median_delay_ms": num(p.roc.score.alarm_delay_ms_median),
                "robust": p.robust,
            }
            for p in self.points
        ]
        return {
            "k_o": float(self.k_o),
            "operating_point_k_o": float(self.k_o),
            "operating_point_margin": float(self.margin),
            "operating_point_budget_per_min": float(self.budget_per_min),
            "operating_point_robust": self.robust,
            "operating_point_within_budget": self.within_budget,
            "operating_point_fixed": list(self.fixed),
            "operating_point_table": table,
        }


def choose_operating_point(
    rows: Mapping[float, Sequence[RocRow]],
    max_fp_per_min: float = DEFAULT_MAX_FP_PER_MIN,
    fixed: Sequence[str] = (),
) -> GridChoice:
    """The (K_O, margin) that detects the most held-out contacts within the false-alarm budget.

    rows: per K_O, one monitor's RocRows over the same margins (roc(holdout(...)) on the runs at
    that K_O). Ties: robust first (the grid neighbours at the next K_O up and down, same margin,
    and the next margin up and down, same K_O, where they exist, all within the budget), then the
    shorter median delay, fewer false alarms, the larger margin, the K_O nearest DEFAULT_K_O.
    When no point keeps the budget: the fewest false alarms, then the most detections.

    Raises:
        ConfigError: no rows, rows of several monitors, or K_Os with different margins.
    """
    if not rows or not any(rows.values()):
        raise ConfigError("no leave-one-log-out results to choose K_O and the margin from; give two or more logs")
    gains = sorted(rows)
    margins = sorted(r.margin for r in rows[gains[0]])
    monitors = {r.monitor for k in gains for r in rows[k]}
    if len(monitors) != 1:
        raise ConfigError("choose_operating_point takes the rows of one monitor")
    if any(sorted(r.margin for r in rows[k]) != margins for k in gains):
        raise ConfigError("choose_operating_point: every K_O needs the same margins")
    grid = {(i, j): GridPoint(k, r) for i, k in enumerate(gains) for r in rows[k] for j in [margins.index(r.margin)]}
    ok = {key: p.fp_per_min <= max_fp_per_min for key, p in grid.items()}

    def robust(i: int, j: int) -> bool:
        near = ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
        return ok[(i, j)] and all(ok[n] for n in near if n in ok)

    points = {key: GridPoint(p.k_o, p.roc, robust(*key)) for key, p in grid.items()}
    within = [key for key in points if ok[key]]
    if within:
        best = max(
            within,
            key=lambda key: (
                points[key].roc.score.alarms,
                points[key].robust,
                -points[key].delay_ms,
                -points[key].fp_per_min,
                points[key].margin,
                -abs(math.log(points[key].k_o / DEFAULT_K_O)),
            ),
        )
    else:
        best = min(
            points,
            key=lambda key: (points[key].fp_per_min, -points[key].roc.score.alarms, -points[key].margin),
        )
    chosen = points[best]
    return GridChoice(
        monitor=monitors.pop(),
        k_o=chosen.k_o,
        margin=chosen.margin,
        budget_per_min=max_fp_per_min,
        points=tuple(points[key] for key in sorted(points)),
        within_budget=bool(within),
        robust=chosen.robust,
        fixed=tuple(fixed),
    )


class HeldOutAt:
    """Leave-one-log-out results per (monitor, K_O, margins), each computed once.

    runs_at(k): every monitor's Runs at K_O k (e.g. by regain from one dynamics pass); units: each
    monitor's residual unit. The K_O grid, the margin's choice and the validation table of
    calibrate-threshold all read the same held-out results from here.
    """

    def __init__(
        self,
        runs_at: Callable[[float], Mapping[str, Sequence[Run]]],
        units: Mapping[str, str],
        margin_rel: float = 0.0,
        bias: str = "none",
        phases: bool = False,
    ) -> None:
        self.runs_at, self.units = runs_at, units
        self.margin_rel, self.bias, self.phases = margin_rel, bias, phases
        self._done: dict[tuple[str, float, tuple[float, ...]], tuple[HeldOut, ...]] = {}

    def __call__(self, monitor: str, k_o: float, margins: Sequence[float]) -> tuple[HeldOut, ...]:
        key = (monitor, float(k_o), tuple(float(m) for m in margins))
        if key not in self._done:
            runs = self.runs_at(k_o)[monitor]
            self._done[key] = holdout(monitor, self.units[monitor], runs, key[2], self.margin_rel, self.bias,
                                      self.phases)  # fmt: skip
        return self._done[key]


def choose_per_monitor(
    held: Callable[[str, float, Sequence[float]], Sequence[HeldOut]],
    monitors: Sequence[str],
    gains: Sequence[float],
    margins: Sequence[float],
    max_fp_per_min: float = DEFAULT_MAX_FP_PER_MIN,
    fixed: Sequence[str] = (),
) -> dict[str, GridChoice]:
    """Each monitor's own (K_O, margin) from the grid gains x margins (choose_operating_point).

    held(monitor, k_o, margins): its leave-one-log-out results there (HeldOutAt). The monitors'
    noise and their response to a contact differ (a residual filtered harder needs a lower K_O
    to keep the budget), so one monitor's choice is not another's.
    """
    return {
        name: choose_operating_point({k: roc(held(name, k, margins)) for k in gains}, max_fp_per_min, fixed)
        for name in monitors
    }


__all__ = [
    "FIRST_ORDER_OBSERVERS",
    "K_O_GRID",
    "GridChoice",
    "GridPoint",
    "HeldOutAt",
    "choose_operating_point",
    "choose_per_monitor",
    "regain",
]
