"""Detection (eq. 54), events, isolation of the colliding link (eq. 58), and scoring (score_events;
the Score type and its metrics are collide.scoring's).

Thresholds are per residual column. They come from a TOML file (calibrated on collision-free
motion, eq. 54: epsilon = mu_max + epsilon_safe; collide.thresholds_file reads and writes it),
or, without one, from the log itself by a robust rule that the contacts cannot inflate (see
auto_thresholds), refined for joint torques by a noise model of the log's contact-free part
(noise_model_thresholds: eq. 54 on the log's contact-free part, epsilon_i = max|mu_i - c_i| there
+ 3 sigma_i + 0.05 Nm, sigma_i the residual's fast noise; never above the robust rule).

Start-up. Every observer starts at r(0) = 0 (eq. 46) and reaches the residual's offset after a
few 1/K_O; the first startup_s(k_o, dt) = max(5 / K_O, 5 samples) of a log are never tested,
whatever the thresholds' origin, so no event starts there. After a gap in the log's stamps the
observers restart (monitors.base.run_monitor), and the gap with the start-up after it,
restart_windows, is not tested either (Thresholds.untested_s).

Events (detect_events). An event starts at the first sample where some |mu_i - c_i| > eps_i
(t_detect_s: the first crossing, eq. 54). It ends only once every |mu_i - c_i| has stayed below
the release level RELEASE_FRACTION * eps_i (at least the contact-free band of the second pass,
Thresholds.release_band) for HOLD_S (hysteresis), and events shorter than MIN_EVENT_S are
dropped (a noise spike). Neither moves t_detect_s.

Isolation (eq. 58, isolate_link). i_c = max{i : joint i changed, or over its threshold during
the event (a second contact)}, where "changed" compares the
residual with its own pre-event baseline: |mu_i - b_i| > ISOLATION_SIGMAS * s_i + ISOLATION_MIN,
with b_i the median and s_i = 1.4826 MAD of mu_i over BASELINE_S before the rise (ending 3/K_O
before the detection), the change taken over the event's first 3/K_O + ISOLATION_WINDOW_S.
A model error (friction, a heavier hand) shifts mu_i by a slowly varying offset that the
baseline removes, while the thresholds have to stay above it; a push on link 6 or 7 changes
mu_5..7 by 0.5-1 Nm, below the thresholds but far above those joints' noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from collide import spill
from collide.phases import PHASES
from collide.phases import REST as REST_PHASE
from collide.scoring import ContactScore, Score
from collide.signals import Contact, GroundTruth, Recording

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# Auto thresholds: |mu - median| > AUTO_SIGMAS * 1.4826 * MAD + epsilon_safe, per column, with
# epsilon_safe = max(the monitor's floor, AUTO_EFFORT_FRACTION * effort limit) for joint torques.
AUTO_SIGMAS = 7.0
AUTO_EFFORT_FRACTION = 0.02
# The absolute minimum of the automatic rule's epsilon_safe for Nm residuals: a noise-free log
# must not alarm on round-off (the per-joint spread, from the log, sits above it).
AUTO_MIN_NM = 0.05
# The automatic rule's second pass (noise_model_thresholds): the noise is measured on differences
# over this many 1/K_O; the first pass's events are left out from NOISE_PRE_EVENT_S before
# their detection (the contact's rise) to max(NOISE_POST_TIME_CONSTANTS / K_O, LATE_TOLERANCE_S)
# after their end (the observer's decay, eq. 48).
NOISE_WINDOW_TIME_CONSTANTS = 5.0
# eq. 54's epsilon_safe on the contact-free part: this many sigma of the residual's noise (+ AUTO_MIN_NM)
NOISE_MARGIN_SIGMAS = 3.0
NOISE_PRE_EVENT_S = 0.1
NOISE_POST_TIME_CONSTANTS = 5.0
# The observer start-up left out of every log: max(STARTUP_TIME_CONSTANTS / k_O, STARTUP_MIN_SAMPLES).
STARTUP_TIME_CONSTANTS = 5.0
STARTUP_MIN_SAMPLES = 5
# Two levels per joint, as libfranka's setCollisionBehavior sets them: a contact (lower, reported)
# and a collision (upper, the reflex). Without a calibrated collision level it is this many times
# the contact level (old thresholds files, the automatic rule).
COLLISION_FACTOR = 2.0
# Levels per motion phase (phases.PHASES): a phase with fewer tested samples than this keeps the
# whole-log level.
MIN_PHASE_SAMPLES = 100
# Events closer than this are one event (a residual hovering at the threshold).
MERGE_GAP_S = 0.05
# Hysteresis: an event ends when every |mu_i - c_i| < RELEASE_FRACTION * eps_i for HOLD_S.
RELEASE_FRACTION = 0.5
HOLD_S = 0.02
# Events shorter than this (samples from the first crossing to the last above the release
# level, times the period) are dropped.
MIN_EVENT_S = 0.005
# Baseline-relative isolation (eq. 58), see the module docstring.
ISOLATION_SIGMAS = 6.0
ISOLATION_MIN = 0.2
BASELINE_S = 0.1
ISOLATION_WINDOW_S = 0.0
MIN_BASELINE_SAMPLES = 10
# A detection may precede the true onset by this much (interpolation of the log clock).
ONSET_TOLERANCE_S = 0.002
# A detection still counts for a contact this long after the contact ended (decay 1/k_O).
LATE_TOLERANCE_S = 0.1


@dataclass(frozen=True)
class Thresholds:
    """Per-column detection thresholds epsilon_mu (eq. 54), in the residual's units.

    values: (m,) epsilon; a sample is over threshold when |mu_i - center_i| > epsilon_i.
    center: (m,) the collision-free offset the thresholds sit around (the automatic rule's
    median, or a calibrated static bias), or None for 0 (eq. 54 as written). source: how they
    were obtained, for reports. settle_s: samples before this time (seconds from the first
    sample) are not tested: an observer starts at r(0) = 0 (eq. 46) and needs a few 1/k_O to
    reach the offset, and a calibration that left that start-up out says nothing about it.
    """

    values: FloatArray
    source: str
    center: FloatArray | None = None
    settle_s: float = 0.0
    # (start, end) seconds not tested besides the start-up: each gap in the log and the
    # observer's start-up after it (restart_windows)
    untested_s: tuple[tuple[float, float], ...] = ()
    # per motion phase (phases.PHASES: rest, moving, accelerating), (P, m): the contact level and
    # the centre in each phase; None: values / center in every phase
    phase_values: FloatArray | None = None
    phase_center: FloatArray | None = None
    # the collision (reflex) level, (m,) and per phase (P, m); None: COLLISION_FACTOR x the contact level
    collision_values: FloatArray | None = None
    phase_collision: FloatArray | None = None
    # (m,) the band |mu_i - c_i| stayed in on the log's contact-free part (the automatic rule's
    # second pass); an event's release level is never below it, or it would not end; None:
    # release_fraction * epsilon alone
    release_band: FloatArray | None = None

    def levels(self, phase: npt.NDArray[np.int64] | None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(contact level, centre, collision level) at samples of the given phases, each (k, m) or (m,).

        phase: (k,) phase indices of the samples (phases.classify), or None: the whole-log levels.
        A level that is the same in every phase is its (m,) row, whatever phase says.
        """
        center: FloatArray = self.center if self.center is not None else np.zeros_like(self.values)
        if phase is not None and self.phase_values is not None:
            eps = _at(self.phase_values, phase)
            if self.phase_center is not None:
                center = _at(self.phase_center, phase)
            coll = _at(self.phase_collision, phase) if self.phase_collision is not None else COLLISION_FACTOR * eps
            return eps, center, coll
        coll = self.collision_values if self.collision_values is not None else COLLISION_FACTOR * self.values
        return self.values, center, coll

    def untested(self, t_s: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) True at the samples of t_s that are not tested: the start-up and the restart windows."""
        out: npt.NDArray[np.bool_] = np.asarray(t_s < self.settle_s) if self.settle_s > 0 else np.zeros(t_s.shape, bool)
        for a, b in self.untested_s:
            out |= (t_s >= a) & (t_s < b)
        return out


def _at(table: FloatArray, phase: npt.NDArray[np.int64]) -> FloatArray:
    """(k, m) rows of the (P, m) table at the phases (k,), or its (m,) row when all P rows are equal."""
    if (table == table[0]).all():
        row: FloatArray = table[0]
        return row
    out: FloatArray = np.take(table, phase, axis=0)  # table[phase], ~5x faster
    return out


@dataclass(frozen=True)
class Event:
    """One detected collision: samples i_detect..i_end (inclusive) over threshold (merged).

    joints: 1-based joints whose |mu_i| exceeded epsilon_i during the event.
    link_index: colliding link i_c (eq. 58) by isolate_link; 0 if not isolable.
    peak_residual: max |mu_i| over the event, one value per column.
    t_end_s is None when the log ends during the event.
    joints_changed: 1-based joints whose residual left its pre-event baseline (isolate_link).
    isolation: the rule that gave link_index: "baseline" or "threshold" (no baseline before
        the event: i_c = max joints, eq. 58 as written).
    """

    t_detect_s: float
    t_end_s: float | None
    i_detect: int
    i_end: int
    joints: tuple[int, ...]
    link_index: int
    peak_residual: tuple[float, ...]
    joints_changed: tuple[int, ...] = ()
    isolation: str = "threshold"
    # the highest level the event reached: "contact" (the lower threshold, eq. 54) or "collision"
    # (the upper one, the reflex); the motion phase at its detection (phases.PHASES, "" unknown)
    level: str = "contact"
    phase: str = ""


def startup_s(k_o: float, dt_s: float) -> float:
    """Seconds at a log's start that are not tested: max(5 / K_O, 5 samples) (eq. 46: r(0) = 0)."""
    by_gain = STARTUP_TIME_CONSTANTS / k_o if k_o > 0 else 0.0
    return max(by_gain, STARTUP_MIN_SAMPLES * max(dt_s, 0.0))


def restart_windows(gaps_s: Sequence[tuple[float, float]], k_o: float, dt_s: float) -> tuple[tuple[float, float], ...]:
    """Per gap (start, end) in seconds, the window not tested: (start, end + startup_s(k_o, dt)).

    The samples inside a gap are interpolated, and the observers restart at its end (eq. 46).
    """
    settle = startup_s(k_o, dt_s)
    return tuple((float(a), float(b) + settle) for a, b in gaps_s)


def auto_thresholds(
    mu: FloatArray,
    floor: float | FloatArray = 0.5,
    sigmas: float = AUTO_SIGMAS,
    t_s: FloatArray | None = None,
    settle_s: float = 0.0,
    untested_s: tuple[tuple[float, float], ...] = (),
    phases: npt.NDArray[np.int64] | None = None,
) -> Thresholds:
    """Thresholds from the log itself: |mu_i - median_i| > sigmas * 1.4826 * MAD_i + floor_i.

    mu: (N, m). The median is the collision-free offset (model errors at the poses the log
    holds, eqs. 52-53) and 1.4826 * MAD a robust standard deviation; neither moves with the
    contacts as long as they cover less than half the log, so collision-free stretches set
    the level (a robust stand-in for mu_max of eq. 54). floor is epsilon_safe, in the
    residual's units: one value or (m,). With t_s, the samples before settle_s (the start-up)
    neither set the level nor are tested, nor those of the windows untested_s (restart_windows).
    With phases (N,) (phases.motion_phases), the samples at rest get their own centre (the
    median of the tested samples at rest, when there are MIN_PHASE_SAMPLES of them), every phase
    the whole log's level (phase_values, phase_center).
    """
    floor_arr = np.broadcast_to(np.asarray(floor, dtype=np.float64), mu.shape[1:])
    n = mu.shape[0]
    tested: npt.NDArray[np.bool_] | None = None  # None: every sample
    if t_s is not None:
        keep = ~Thresholds(np.zeros(0), "", settle_s=settle_s, untested_s=untested_s).untested(t_s)
        if np.count_nonzero(keep) >= 2 and not keep.all():
            tested = keep

    def robust_level(rows: npt.NDArray[np.bool_] | None) -> tuple[FloatArray, FloatArray]:
        """(centre, level) per column over the samples rows (None: all)."""
        # every column's exact median and MAD about it (NaN for no values), from the rows kept,
        # given block by block: no copy of a long log's residual
        med, mad = spill.median_mad_columns(lambda a, b: mu[a:b], n, mu.shape[1], rows)
        center = np.nan_to_num(med)
        spread = 1.4826 * mad
        values = sigmas * spread + floor_arr
        return center, np.where(np.isfinite(values), values, floor_arr)

    center, values = robust_level(tested)
    floors = " ".join(f"{v:.3g}" for v in floor_arr)
    source = f"auto: |mu - median| > {sigmas:g}*1.4826*MAD + [{floors}]"
    phase_values = phase_center = None
    if phases is not None and phases.shape == (n,):
        all_tested = tested if tested is not None else np.ones(n, dtype=bool)
        phase_values = np.tile(values, (len(PHASES), 1))
        phase_center = np.tile(center, (len(PHASES), 1))
        # at rest its own centre (the offset a model error leaves there differs: static friction),
        # with the whole log's level (a robust spread over one phase misses the transients at its
        # edges, a motion's onset); moving and accelerating keep the whole log's centre too: a
        # push makes the robot accelerate, so without labels a contact's samples would move it
        rows = all_tested & (phases == REST_PHASE)
        if np.count_nonzero(rows) >= MIN_PHASE_SAMPLES:
            phase_center[REST_PHASE], _ = robust_level(rows)
            source += ", own centre at rest"
    return Thresholds(
        values=values,
        source=source,
        center=center,
        settle_s=settle_s if t_s is not None else 0.0,
        untested_s=untested_s if t_s is not None else (),
        phase_values=phase_values,
        phase_center=phase_center,
    )


def auto_thresholds_for(
    mu: FloatArray,
    unit: str,
    floor: float,
    effort_limit: FloatArray | None = None,
    t_s: FloatArray | None = None,
    settle_s: float = 0.0,
    per_joint_floor: bool = True,
    k_o: float = 0.0,
    gaps_s: Sequence[tuple[float, float]] = (),
    phases: npt.NDArray[np.int64] | None = None,
) -> Thresholds:
    """auto_thresholds with epsilon_safe per joint for Nm residuals.

    per_joint_floor (the default): epsilon_safe_i = AUTO_MIN_NM for Nm residuals, so each
    joint's level is set by its own measured spread (AUTO_SIGMAS * 1.4826 * MAD_i) and a noise-free log
    still does not alarm on round-off; with t_s and k_o that level is then refined by the noise
    model of the log's contact-free part (noise_model_thresholds). Otherwise the former rule: epsilon_safe_i = max(floor,
    AUTO_EFFORT_FRACTION * effort_limit_i), model errors growing with the torques a joint
    carries (the survey's VII-E uses 0.05 * tau_max). Other units (W, Nm/s) keep the monitor's
    floor either way. With t_s, the start-up is left out: settle_s, or with k_o at least
    startup_s(k_o, dt); and so is each gap gaps_s with the start-up after it (restart_windows).
    phases: levels per motion phase too (auto_thresholds).
    """
    untested: tuple[tuple[float, float], ...] = ()
    if t_s is not None and k_o > 0 and t_s.shape[0] > 1:
        settle_s = max(settle_s, startup_s(k_o, float(t_s[1] - t_s[0])))
        untested = restart_windows(gaps_s, k_o, float(t_s[1] - t_s[0]))
    floors = np.full(mu.shape[1], floor)
    if unit == "Nm" and per_joint_floor:
        floors = np.full(mu.shape[1], AUTO_MIN_NM)
    elif unit == "Nm" and effort_limit is not None and effort_limit.shape == floors.shape:
        floors = np.maximum(floors, AUTO_EFFORT_FRACTION * np.nan_to_num(effort_limit))
    robust = auto_thresholds(mu, floor=floors, t_s=t_s, settle_s=settle_s, untested_s=untested, phases=phases)
    if unit == "Nm" and per_joint_floor and t_s is not None and k_o > 0 and t_s.shape[0] > 1:
        return noise_model_thresholds(mu, t_s, robust, k_o, phases=phases)
    return robust


def noise_model_thresholds(
    mu: FloatArray,
    t_s: FloatArray,
    robust: Thresholds,
    k_o: float,
    phases: npt.NDArray[np.int64] | None = None,
    sigmas: float = NOISE_MARGIN_SIGMAS,
    floor: float = AUTO_MIN_NM,
) -> Thresholds:
    """The automatic rule's second pass: eq. 54 on the log's own contact-free part, with a noise margin.

    A model error (Coulomb friction flipping with the velocity's sign, a heavier hand) makes the
    collision-free residual a slowly varying offset plus fast noise. Its MAD about the median is
    then about the offset's amplitude, and the first pass (auto_thresholds: 7 x 1.4826 MAD) sets
    epsilon at ~10x that amplitude, which delays every alarm. Here the contact-free part is the
    tested samples outside the first pass's events (from NOISE_PRE_EVENT_S before the detection,
    the contact's rise, to max(5 / K_O, LATE_TOLERANCE_S) after the end, its decay, eq. 48).
    There, per column: mu_max_i, the half-width of the range of mu_i - c_i (the band is centred
    on the middle of that range, not on the median, which sits in one of friction's two levels),
    and the noise s_i = 1.4826 MAD / sqrt(2) of mu_i(t) - mu_i(t - L), L =
    NOISE_WINDOW_TIME_CONSTANTS / K_O (the noise decorrelates over L, the drift stays out). Then
        epsilon_i = min(first pass, mu_max_i + sigmas * s_i + floor)
    eq. 54 with epsilon_safe = sigmas * s_i + floor for what the contact-free part did not show.
    Never above the first pass, so a contact the first pass missed cannot raise it; a log with
    fewer than MIN_PHASE_SAMPLES contact-free samples keeps the first pass. The release level of
    the hysteresis is kept above mu_max_i + floor (Thresholds.release_band).

    mu: (N, m); t_s: (N,) seconds; robust: the first pass (its centres, start-up and restart
    windows are kept); phases: as in detect_events.
    """
    n, m = mu.shape
    dt = float(t_s[1] - t_s[0])
    if not dt > 0:
        return robust
    events = detect_events(t_s, mu, robust, isolates=False, k_o=k_o, phases=phases)
    lag = max(1, int(round(NOISE_WINDOW_TIME_CONSTANTS / (k_o * dt))))
    free = event_free_mask(t_s, events, robust, k_o)  # (N,) once, a byte per sample (spilled on a long log)
    values = robust.values.copy()
    if int(np.count_nonzero(free)) < MIN_PHASE_SAMPLES:
        return robust
    above, below = np.full(m, -np.inf), np.full(m, -np.inf)
    for a, b in spill.blocks(n):  # the range of mu_i - c_i over the free samples, all columns at once
        keep = free[a:b]
        if keep.any():
            _, center, _ = robust.levels(phases[a:b] if phases is not None else None)
            off = spill.rows_op(np.subtract, np.asarray(mu[a:b], dtype=np.float64), center)[keep]
            # np.nanmax / np.nanmin of each column (fmax / fmin leave NaN out, as before)
            low, high = spill.col_range(off, ignore_nan=True)
            above, below = np.fmax(above, high), np.fmax(below, -low)
    # mu_j(t) - mu_j(t - lag) where both samples are contact-free: over lag =
    # NOISE_WINDOW_TIME_CONSTANTS / K_O the observer's noise (correlated over 1/K_O, eq. 47)
    # decorrelates while the drift barely moves, so its spread is sqrt(2) sigma
    both = spill.fill((n,), lambda a, b: _lagged_and(free, a, b, lag), bool)

    def step(a: int, b: int) -> FloatArray:
        """mu(t) - mu(t - lag) on rows a..b-1, (b - a, m) (rows before lag: 0, never kept)."""
        out = np.zeros((b - a, m))
        lo = max(a, lag)
        if lo < b:
            np.subtract(mu[lo:b], mu[lo - lag : b - lag], out=out[lo - a :])
        return out

    noise = 1.4826 * spill.median_mad_columns(step, n, m, both)[1] / math.sqrt(2.0)
    # the band centred on the middle of the free residual's range: every contact-free mu_i - c_i
    # lies in [-below_i, above_i], so |mu_i - (c_i + shift_i)| <= (above_i + below_i) / 2 = mu_max_i
    # (a median sits in one of friction's two levels, and the band would have to reach across both)
    mu_max = (above + below) / 2
    level = mu_max + sigmas * noise + floor
    lower = np.isfinite(level) & (level < values)
    shift = np.where(lower, (above - below) / 2, 0.0)
    values = np.where(lower, level, values)
    # the collision-free residual stays within mu_max: a release level of half epsilon would sit
    # inside that band (friction's swing), and an event would never end
    band = np.where(lower, mu_max + floor, 0.0)
    center = robust.center + shift if robust.center is not None else shift
    phase_center = None if robust.phase_center is None else robust.phase_center + shift
    phase_values = None if robust.phase_values is None else np.minimum(robust.phase_values, values)
    source = (
        f"auto: |mu - c| > max|mu - c| + {sigmas:g} sigma + {floor:g} on the contact-free part, "
        f"at most {robust.source.removeprefix('auto: ')}"
    )
    return replace(
        robust,
        values=values,
        center=center,
        phase_values=phase_values,
        phase_center=phase_center,
        source=source,
        release_band=band,
    )


def _lagged_and(free: npt.NDArray[np.bool_], a: int, b: int, lag: int) -> npt.NDArray[np.bool_]:
    """free[t] & free[t - lag] on rows a..b-1 of free (N,), False for t < lag."""
    out = np.zeros(b - a, dtype=bool)
    lo = max(a, lag)
    if lo < b:
        np.logical_and(free[lo:b], free[lo - lag : b - lag], out=out[lo - a :])
    return out


@dataclass(frozen=True)
class _EventWindows:
    """Each event's span with its contact's rise and decay: [t_detect - NOISE_PRE_EVENT_S, t_end + tail]."""

    lo: FloatArray  # (E,) seconds, in time order
    reach: FloatArray  # (E,) the latest window end among the first k + 1

    @staticmethod
    def of(t_s: FloatArray, events: Sequence[Event], k_o: float) -> _EventWindows:
        tail = max(NOISE_POST_TIME_CONSTANTS / k_o, LATE_TOLERANCE_S) if k_o > 0 else LATE_TOLERANCE_S
        lo = np.array([t_s[e.i_detect] - NOISE_PRE_EVENT_S for e in events], dtype=np.float64)
        hi = np.array([(t_s[e.i_end] if e.t_end_s is not None else t_s[-1]) + tail for e in events], dtype=np.float64)
        return _EventWindows(lo, np.maximum.accumulate(hi) if hi.size else hi)

    def clear(self, t_s: FloatArray, mask: npt.NDArray[np.bool_]) -> None:
        """Set mask (N,) False at the samples of the clock t_s (non-decreasing) inside some window.

        [lo_k, reach_k] lies in the union of the first k + 1 windows (the one that reaches
        furthest starts no later than lo_k) and the k-th window lies in it, so the union is the
        samples from the first at or after lo_k to the last at or before reach_k, one slice each.
        """
        starts = np.searchsorted(t_s, self.lo, side="left")
        stops = np.searchsorted(t_s, self.reach, side="right")
        for a, b in zip(starts.tolist(), stops.tolist()):
            mask[a:b] = False


def event_free_mask(
    t_s: FloatArray, events: Sequence[Event], thresholds: Thresholds, k_o: float
) -> npt.NDArray[np.bool_]:
    """(N,) True at the tested samples outside every event and its contact's rise and decay.

    The windows are noise_model_thresholds': NOISE_PRE_EVENT_S before each detection to
    max(NOISE_POST_TIME_CONSTANTS / K_O, LATE_TOLERANCE_S) after its end; the start-up and the
    restart windows (Thresholds.untested) are not free either. The samples a model-error fit
    may use (isolate.estimate_event's friction baseline).
    """
    free = spill.fill((t_s.shape[0],), lambda a, b: ~thresholds.untested(t_s[a:b]), bool)
    _EventWindows.of(t_s, events, k_o).clear(t_s, free)  # t_s is the log's clock (Recording.t_ns: increasing)
    return free


def with_startup(
    thresholds: Thresholds, t_s: FloatArray, k_o: float, gaps_s: Sequence[tuple[float, float]] = ()
) -> Thresholds:
    """The thresholds with at least the start-up startup_s(k_o, dt) of the log t_s left out,
    and each gap of gaps_s with the start-up after it (restart_windows).

    A file may record a longer settle_s (calibrate-threshold's 5 / K_O at its own K_O), and
    an older one none: either way no event starts during the observer's start-up (eq. 46).
    """
    dt = float(t_s[1] - t_s[0]) if t_s.shape[0] > 1 else 0.0
    settle = startup_s(k_o, dt)
    out = thresholds if thresholds.settle_s >= settle else replace(thresholds, settle_s=settle)
    windows = restart_windows(gaps_s, k_o, dt)
    return replace(out, untested_s=out.untested_s + windows) if windows else out


def calibrate_thresholds(mus: Sequence[FloatArray], epsilon_safe: float) -> tuple[FloatArray, FloatArray]:
    """eq. 54 on collision-free runs: mu_max = max |mu| per column, epsilon = mu_max + epsilon_safe.

    Returns (mu_max, epsilon), each (m,).
    """
    mu_max = np.max(np.stack([np.nanmax(np.abs(m), axis=0) for m in mus]), axis=0)
    return mu_max, mu_max + epsilon_safe


DETECT_BLOCK = 1 << 16  # samples per block of detect_events' threshold test


def detect_events(
    t_s: FloatArray,
    mu: FloatArray,
    thresholds: Thresholds,
    isolates: bool = True,
    merge_gap_s: float = MERGE_GAP_S,
    k_o: float = 50.0,
    release_fraction: float = RELEASE_FRACTION,
    hold_s: float = HOLD_S,
    min_duration_s: float = MIN_EVENT_S,
    isolation: str = "baseline",
    phases: npt.NDArray[np.int64] | None = None,
) -> list[Event]:
    """Find the intervals where any |mu_i - center_i| > epsilon_i (eq. 54), isolate each (eq. 58).

    t_s: (N,) seconds from the first sample; mu: (N, m). peak_residual is max |mu_i| (raw).
    An event starts at the first crossing of epsilon and ends once every column has stayed
    below release_fraction * epsilon for hold_s; events shorter than min_duration_s are
    dropped; events closer than merge_gap_s are merged. release_fraction = 1, hold_s = 0 and
    min_duration_s = 0 give the plain intervals over threshold. isolation: "baseline"
    (isolate_link, the default) or "threshold" (i_c = the highest joint over epsilon_i).
    k_o: the residual's gain (where its baseline ends before the event).
    phases: (N,) the motion phase of each sample (phases.motion_phases): with thresholds that
    have levels per phase, each sample is tested against its phase's (Thresholds.levels).
    Each event records the highest level it reached ("collision" when some |mu_i - c_i| went
    over the collision level, else "contact") and the phase at its detection.
    """

    def deviation(a: int, b: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, BoolArray | None]:
        """On samples a..b-1: (|mu - c| (b - a, m), the contact level, the release level, the
        collision level (each (m,) or (b - a, m)), the samples not tested (b - a,) or None)."""
        eps, offset, coll = thresholds.levels(phases[a:b] if phases is not None else None)
        block = np.asarray(mu[a:b], dtype=np.float64)
        if not np.isfinite(block.sum()):  # a finite sum: no NaN or inf to replace
            block = np.nan_to_num(block)
        dev = spill.rows_op(np.subtract, block, offset)
        np.abs(dev, out=dev)
        release = release_fraction * eps
        if thresholds.release_band is not None:
            release = np.maximum(release, np.minimum(thresholds.release_band, eps))
        startup = None
        if thresholds.settle_s > 0 or thresholds.untested_s:
            startup = thresholds.untested(t_s[a:b])  # the observer's start-ups (eq. 46) are not tested
        return dev, eps, release, coll, startup

    def crossings(a: int, b: int) -> tuple[BoolArray, BoolArray]:
        """On samples a..b-1: (any column over epsilon (b - a,), eq. 54; any over the release level)."""
        dev, eps, release, _, startup = deviation(a, b)
        h = spill.any_row(spill.rows_op(np.greater, dev, eps))
        r = spill.any_row(spill.rows_op(np.greater, dev, release)) | h
        if startup is not None:
            h[startup] = False
            r[startup] = False
        return h, r

    def levels_at(a: int, b: int) -> tuple[BoolArray, BoolArray]:
        """On samples a..b-1: (over epsilon (b - a, m), eq. 54; any column over the collision level (b - a,))."""
        dev, eps, _, coll, startup = deviation(a, b)
        o: BoolArray = spill.rows_op(np.greater, dev, eps)
        c = spill.any_row(spill.rows_op(np.greater, dev, coll))
        if startup is not None:
            o[startup] = False
            c[startup] = False
        return o, c

    # in blocks: the (N, m) temporaries of a long log would be several times the residual itself
    hits: list[BoolArray] = [np.zeros(0, bool)]
    releases: list[BoolArray] = [np.zeros(0, bool)]
    for a in range(0, len(t_s), DETECT_BLOCK):
        h, r = crossings(a, a + DETECT_BLOCK)
        hits.append(h)
        releases.append(r)
    hit, above_release = np.concatenate(hits), np.concatenate(releases)
    if not hit.any():
        return []
    n = len(t_s)
    runs = _runs(above_release, t_s, hold_s)
    # each run above the release level that holds a crossing is an event from its first crossing
    first_hit = np.flatnonzero(hit)
    spans: list[list[int]] = []
    for s, e in runs:
        k = int(np.searchsorted(first_hit, s))
        if k < first_hit.size and first_hit[k] <= e:
            spans.append([int(first_hit[k]), e])
    # an event's duration: the samples it covers times the period (a one-sample event lasts dt)
    dt = float(t_s[1] - t_s[0]) if n > 1 else 0.0
    spans = [[s, e] for s, e in spans if e == n - 1 or (e - s + 1) * dt >= min_duration_s * (1 - 1e-9)]
    if not spans:
        return []
    merged: list[list[int]] = [spans[0]]
    for s, e in spans[1:]:
        if t_s[s] - t_s[merged[-1][1]] < merge_gap_s:
            merged[-1][1] = e
        else:
            merged.append([s, e])
    events = []
    for s, e in merged:
        over, collided = levels_at(s, e + 1)
        cols = np.flatnonzero(over.any(axis=0))
        joints = tuple(int(c) + 1 for c in cols)
        peak = np.max(np.abs(mu[s : e + 1]), axis=0)
        link, rule = 0, "threshold"
        changed: tuple[int, ...] = ()
        if isolates and joints:
            link = max(joints)  # eq. 58 on the thresholds
            if isolation == "baseline":
                found = isolate_link(t_s, mu, s, e, k_o)
                if found is not None:
                    # a joint over its threshold later in the event also counts (a second contact
                    # starting during the event: eq. 58 takes the highest contacted link)
                    changed, rule = found, "baseline"
                    link = max(changed + joints)
        events.append(
            Event(
                t_detect_s=float(t_s[s]),
                t_end_s=float(t_s[e]) if e < n - 1 else None,
                i_detect=s,
                i_end=e,
                joints=joints,
                link_index=link,
                peak_residual=tuple(float(v) for v in peak),
                joints_changed=changed,
                isolation=rule,
                level="collision" if collided.any() else "contact",
                phase=PHASES[int(phases[s])] if phases is not None else "",
            )
        )
    return events


def _runs(active: npt.NDArray[np.bool_], t_s: FloatArray, hold_s: float) -> list[tuple[int, int]]:
    """(first, last) inclusive of the runs of active samples, runs less than hold_s apart joined."""
    edges = np.diff(np.concatenate(([0], active.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    if starts.size == 0:
        return []
    # a pause below the release level shorter than hold_s does not end the event
    joined = np.ones(starts.size, dtype=bool)
    if starts.size > 1:
        joined[1:] = t_s[starts[1:]] - t_s[ends[:-1]] >= hold_s
    first = starts[joined]
    last = ends[np.concatenate((np.flatnonzero(joined)[1:] - 1, [starts.size - 1]))]
    return [(int(a), int(b)) for a, b in zip(first, last)]


def isolate_link(t_s: FloatArray, mu: FloatArray, i_detect: int, i_end: int, k_o: float) -> tuple[int, ...] | None:
    """The joints whose residual the contact changed, 1-based (eq. 58: i_c is the largest).

    Baseline b_i: median of mu_i over BASELINE_S ending 3/K_O before i_detect (before the
    residual's rise, eq. 47); noise s_i = 1.4826 MAD of mu_i there. Joint i changed when
    max |mu_i - b_i| over [i_detect, i_detect + 3/K_O + ISOLATION_WINDOW_S] (within the event)
    exceeds ISOLATION_SIGMAS * s_i + ISOLATION_MIN. None when fewer than MIN_BASELINE_SAMPLES
    precede the event (the caller falls back to the thresholds).
    """
    if t_s.shape[0] < 2 or k_o <= 0:
        return None
    dt = float(t_s[1] - t_s[0])
    gap = int(math.ceil(3.0 / (k_o * dt)))
    stop = i_detect - gap
    start = max(0, stop - int(round(BASELINE_S / dt)))
    if stop - start < MIN_BASELINE_SAMPLES:
        return None
    base_mu = np.asarray(mu[start:stop], dtype=np.float64)
    base = spill.median_of_columns(base_mu)
    noise = 1.4826 * spill.median_of_columns(np.abs(base_mu - base))
    last = min(i_end, i_detect + gap + int(round(ISOLATION_WINDOW_S / dt)))
    change = np.nanmax(np.abs(mu[i_detect : last + 1] - base), axis=0)
    changed = np.flatnonzero(np.nan_to_num(change) > ISOLATION_SIGMAS * np.nan_to_num(noise) + ISOLATION_MIN)
    return tuple(int(c) + 1 for c in changed)


def score_events(
    events: Sequence[Event],
    truth: GroundTruth,
    late_tolerance_s: float = LATE_TOLERANCE_S,
    t_s: FloatArray | None = None,
    thresholds: Thresholds | None = None,
) -> Score:
    """Match events to true contacts; count detections, misses, false events and delays.

    An event covers a contact when it overlaps the contact's interval, from ONSET_TOLERANCE_S
    before its onset to late_tolerance_s after its end. An event is true when it starts inside
    the window of a contact it covers, and false otherwise (it started with no contact). A
    contact is detected by the first true event covering it; its delay is that event's start
    minus the onset, or 0 when the event was already running for an earlier contact (a second,
    overlapping contact cannot raise a new alarm). The expected link of an event is the highest
    link among the contacts it covers: eq. 58 with several contacts, since joints beyond every
    contacted link stay silent (eq. 57). Contacts with link_index 0 (e.g. glove labels) are not
    scored for the link.

    With the true tau_ext (truth.tau_ext, (N, n)), t_s and per-joint thresholds, each contact
    also gets its lag: detection time minus the first time |tau_ext_i| > epsilon_i. The delay
    includes how slowly the force rises (a ramp); the lag is what the monitor adds (eq. 48).
    """

    def window(c: Contact) -> tuple[float, float]:
        return c.t_start_s - ONSET_TOLERANCE_S, c.t_end_s + late_tolerance_s

    def starts_in(ev: Event, c: Contact) -> bool:
        lo, hi = window(c)
        return lo <= ev.t_detect_s <= hi

    contacts = truth.contacts
    visible = _visible_onsets(truth, t_s, thresholds)
    # for every (event, contact) pair as arrays (a long log has thousands of each): the event covers the
    # contact when t_detect <= hi and its end (inf while running) >= lo; it starts in it when lo <= t_detect <= hi
    lo_w = np.array([window(c)[0] for c in contacts], dtype=np.float64)
    hi_w = np.array([window(c)[1] for c in contacts], dtype=np.float64)
    t_ev = np.array([ev.t_detect_s for ev in events], dtype=np.float64)
    end_ev = np.array([ev.t_end_s if ev.t_end_s is not None else np.inf for ev in events], dtype=np.float64)
    covered_idx = [np.flatnonzero((t <= hi_w) & (e >= lo_w)) for t, e in zip(t_ev, end_ev)]
    covered = [[contacts[j] for j in idx] for idx in covered_idx]
    is_true_arr = np.array(
        [bool(((lo_w[idx] <= t) & (t <= hi_w[idx])).any()) for t, idx in zip(t_ev, covered_idx)], dtype=bool
    )
    is_true = is_true_arr.tolist()
    scores = []
    for i, c in enumerate(contacts):
        t_visible = visible[i] if visible is not None else None
        seen = None if visible is None else t_visible is not None
        # the first true event covering c
        hit = np.flatnonzero(is_true_arr & (t_ev <= hi_w[i]) & (end_ev >= lo_w[i])) if events else np.zeros(0, int)
        k = int(hit[0]) if hit.size else None
        if k is None:
            scores.append(ContactScore(c, False, None, None, None, None, seen))
            continue
        ev = events[k]
        expected = max(other.link_index for other in covered[k])
        link_ok = (ev.link_index == expected) if c.link_index > 0 and expected > 0 else None
        own_alarm = ev.t_detect_s >= c.t_start_s - ONSET_TOLERANCE_S
        delay = max(0.0, ev.t_detect_s - c.t_start_s) if own_alarm else 0.0
        lag = ev.t_detect_s - t_visible if (own_alarm and t_visible is not None) else None
        scores.append(ContactScore(c, True, delay, ev.link_index, link_ok, lag, seen, own_alarm=starts_in(ev, c)))
    detected = [s for s in scores if s.detected]
    linked = [s for s in detected if s.link_correct is not None]
    free_s = None
    if t_s is not None and len(t_s) > 1:
        busy = np.zeros(len(t_s), dtype=bool)
        for c in contacts:  # t_s is a clock: the samples in [lo, hi] are one slice (not N per contact)
            lo, hi = window(c)
            busy[_span(t_s, lo, hi)] = True
        if thresholds is not None:
            busy |= thresholds.untested(t_s)  # not tested, so no false event can start there
        free_s = float(np.count_nonzero(~busy)) * float(t_s[-1] - t_s[0]) / (len(t_s) - 1)
    return Score(
        detected=len(detected),
        missed=len(scores) - len(detected),
        false=sum(1 for t in is_true if not t),
        delays_s=tuple(s.delay_s for s in detected if s.delay_s is not None),
        link_correct=sum(1 for s in linked if s.link_correct),
        link_total=len(linked),
        contacts=tuple(scores),
        lags_s=tuple(s.lag_s for s in detected if s.lag_s is not None),
        free_min=free_s / 60.0 if free_s is not None else None,
    )


def _visible_onsets(
    truth: GroundTruth, t_s: FloatArray | None, thresholds: Thresholds | None
) -> list[float | None] | None:
    """Per contact, the first time the true |tau_ext_i| exceeds epsilon_i (None: never).

    Returns None when the true tau_ext or per-joint thresholds are not available.
    """
    tau = truth.tau_ext
    if tau is None or t_s is None or thresholds is None or thresholds.values.shape != tau.shape[1:]:
        return None
    eps = thresholds.values

    def over_in(a: int, b: int) -> npt.NDArray[np.bool_]:
        return spill.any_row(spill.rows_op(np.greater, np.abs(tau[a:b]), eps))

    over_any = spill.fill((tau.shape[0],), over_in, bool)
    out: list[float | None] = []
    for c in truth.contacts:  # the samples of [t_start, t_end]: one slice of the clock t_s
        span = _span(t_s, c.t_start_s, c.t_end_s)
        over = over_any[span]
        out.append(float(t_s[span.start + int(np.argmax(over))]) if over.any() else None)
    return out


def _span(t_s: FloatArray, lo: float, hi: float) -> slice:
    """The samples with lo <= t_s <= hi of a non-decreasing clock t_s, as one slice."""
    return slice(int(np.searchsorted(t_s, lo, side="left")), int(np.searchsorted(t_s, hi, side="right")))


def contact_free_mask(rec: Recording, k_o: float, decay_time_constants: float = 5.0) -> npt.NDArray[np.bool_]:
    """(N,) True where the recording is free of known contacts (and of their residual decay) and
    of its gaps (and the observer's start-up after each): the samples every fit and the
    calibration may use.

    Contacts come from ground truth or labels; each interval is extended by
    decay_time_constants / k_O so that the observer's decay (eq. 48) is excluded too, and by at
    least LATE_TOLERANCE_S, the window after a contact in which score_events still credits a
    detection to it: a fast observer (K_O = 150: 33 ms) would otherwise calibrate on the tail of
    a touch whose glove label ends before the force does. Each gap of rec.gap_spans_s is left out
    with the start-up after it (restart_windows): its samples are interpolated, not measured, and
    the observers restart at its end (eq. 46); the log's own start-up is the caller's to leave out.
    """
    keep = np.ones(rec.n_samples, dtype=bool)
    windows = restart_windows(rec.gap_spans_s, k_o, rec.dt_s)
    if rec.ground_truth is None and not windows:
        return keep
    t = rec.t_s
    for a, b in windows:
        keep &= ~((t >= a) & (t < b))
    if rec.ground_truth is None:
        return keep
    tail = max(decay_time_constants / k_o, LATE_TOLERANCE_S)
    for c in rec.ground_truth.contacts:
        keep &= ~((t >= c.t_start_s) & (t <= c.t_end_s + tail))
    return keep
