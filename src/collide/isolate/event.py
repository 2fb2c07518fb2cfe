"""One detected event: the settled estimate and the time series over the event.

Settling. The momentum residual follows tau_ext through the first-order filter of eq. 47, so
r lags tau_ext with time constant 1/K_O (95 % of a step after 3/K_O). The settled estimate is
computed from the mean of q and mu over the window
    W = {k : i_detect + ceil(3 / (K_O dt)) <= k <= i_end  and  |mu_k| >= 0.5 max_event |mu|},
i.e. after the residual has had time to settle and while the contact is strong. For a force
fixed on the link and a still robot, mu keeps its direction, and the mean only averages noise;
during motion the rising and falling parts of a contact bias the direction in opposite senses.
When W has fewer than 2 samples (an impact shorter than 3/K_O) the sample of peak |mu| is
used instead: there d tau_ext/dt = 0, so the lag error (about (1/K_O) d tau_ext/dt) vanishes.

Baseline. Model errors (a heavier tool, friction) leave an offset in mu that the contact
wrench would absorb as a spurious force (on the simulator's realistic effects it moved the
point by 1-2 cm). With baseline="pre-event" the median of mu over
[i_detect - 3/K_O - 0.1 s, i_detect - 3/K_O) (before the contact's rise) is subtracted first;
skipped with a note when fewer than 10 samples precede the event.

A contact stops or reverses the joints it pushes, and Coulomb friction flips with their
velocity: on the realistic effects the friction seen by mu changed by 0.4-0.8 Nm between the
pre-event window and the event on most distal contacts, as much as a push gives joints 5-7, so
a constant baseline left the point 1-2 cm off. baseline="friction" subtracts, per sample,
    b_i(t) = c_i + theta_i . Phi~_i(t),   Phi_i = [dq_i, tanh(dq_i / v_s)]
the friction model of collide.friction_model (survey eq. 1) passed through the observer's
first-order filter (eq. 47: the residual sees an unmodelled torque filtered by K_O), with
theta_i <= 0 (friction is dissipative: the residual sees -tau_F) and v_s from VELOCITY_GRID
fitted by least squares on the contact-free samples (`free`: outside every event, from the
analysis' detection) within FRICTION_SPAN_S of the event, and c_i the median of mu_i - theta_i .
Phi~_i over the pre-event window. Without dq it falls back to "pre-event" with a note.
Both baselines are computed in isolate.baseline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import cast

import numpy as np
import numpy.typing as npt

from collide.errors import ConfigError, ModelError
from collide.isolate.baseline import friction_baselines, pre_event, settle_samples
from collide.isolate.contact import (
    ContactEstimate,
    IsolationSettings,
    _Batch,
    _check_inputs,
    _contact_from_batch,
    _estimate_batch,
    _estimate_series,
    _Series,
    contact_jacobian,
)
from collide.robot import RobotModel, threads

FloatArray = npt.NDArray[np.float64]

WINDOW_FRACTION = 0.5
LAG_SMOOTHING_S = 0.01
BASELINES = ("pre-event", "none", "friction")
EVENT_GROUP = 16  # events estimated together at most: what they share (friction fits' buffers,
# kinematics batches, ~2 MB an event) stays bounded on a log of thousands of events
# Groups are estimated robot.threads() at a time (default 2), each in a thread of its own (numpy
# releases the GIL in its loops; each thread takes a pin.Data of its own, isolate.kinematics): at
# most threads() x EVENT_GROUP events in flight. The same groups whatever the count: the same numbers.


@dataclass(frozen=True, eq=False)
class EventEstimate:
    """Settled estimate of one event and its time series over the event.

    settled: the estimate from the settling window (see module docstring).
    method: "window-mean" or "peak".
    baseline_nm: (n,) offset subtracted from mu before the estimates (baseline "friction": its
        mean over the settling window), or None.
    window: (first, last) sample indices (inclusive) the settled estimate used.
    i_peak: sample of the largest |mu| in the event.
    t_s: (M,) seconds, samples i_detect..i_end inclusive.
    force_world_n: (M, 3) per-sample contact force (eq. 65), NaN where unobservable.
    contact_point_world_m: (M, 3) per-sample contact point, NaN where none (always NaN when
        J_i lacks rank: the surface search runs for the settled estimate only).
    confidence: (M,) per-sample confidence, 0..1.
    mu_norm: (M,) |mu| [Nm].
    peak_force_n: largest |force_world_n| over the event [N] (NaN if never identified). The
        residual lags: for impacts shorter than ~3/K_O it under-reads the true peak.
    peak_force_lag_compensated_n: the same peak from tau_ext = r + r'/K_O (eq. 47 solved for
        tau_ext; r and r' over a 10 ms window) at the settled contact point held fixed on the
        link; NaN without a settled point. Recovers short impacts (40 ms half-sine: 0.97 of the
        true peak instead of 0.63) but amplifies noise (realistic effects: 1.1x on impacts,
        1.5x on pushes, where peak_force_n is the better number).
    """

    settled: ContactEstimate
    method: str
    window: tuple[int, int]
    baseline_nm: FloatArray | None
    i_peak: int
    t_s: FloatArray
    force_world_n: FloatArray
    contact_point_world_m: FloatArray
    confidence: FloatArray
    mu_norm: FloatArray
    peak_force_n: float
    peak_force_lag_compensated_n: float = math.nan

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary: the settled estimate, the window and the time series rows."""
        return {
            "settled": self.settled.as_dict(),
            "method": self.method,
            "window": list(self.window),
            "i_peak": self.i_peak,
            "peak_force_n": self.peak_force_n if math.isfinite(self.peak_force_n) else None,
            "peak_force_lag_compensated_n": (
                self.peak_force_lag_compensated_n if math.isfinite(self.peak_force_lag_compensated_n) else None
            ),
            "baseline_nm": None if self.baseline_nm is None else self.baseline_nm.tolist(),
            "series": self.rows(),
        }

    def rows(self) -> list[dict[str, float | None]]:
        """One dict per sample for CSV / JSON (NaN -> None)."""
        columns = (
            self.t_s.tolist(),
            *map(_finite_or_none, self.force_world_n.T),
            *map(_finite_or_none, self.contact_point_world_m.T),
            self.confidence.tolist(),
            self.mu_norm.tolist(),
        )
        return [dict(zip(ROW_KEYS, values)) for values in zip(*columns)]


ROW_KEYS = ("t_s", "fx_n", "fy_n", "fz_n", "x_m", "y_m", "z_m", "confidence", "mu_norm_nm")


def _finite_or_none(x: FloatArray) -> list[float | None]:
    """x's values as Python floats, None where not finite (the column made at once, not per sample)."""
    out = x.astype(object)
    out[~np.isfinite(x)] = None
    return cast(list[float | None], out.tolist())


def settling_window(
    mu_norm: FloatArray, i_detect: int, i_end: int, k_o: float, dt_s: float
) -> tuple[str, int, int, int]:
    """Return (method, first, last, i_peak) of the settling window (module docstring).

    mu_norm: (N,) |mu| over the whole recording.
    """
    seg = mu_norm[i_detect : i_end + 1]
    i_peak = i_detect + int(np.argmax(seg))
    settle = settle_samples(k_o, dt_s)
    idx = np.arange(i_detect, i_end + 1)
    ok = (idx >= i_detect + settle) & (seg >= WINDOW_FRACTION * seg.max())
    if ok.sum() < 2:
        return "peak", i_peak, i_peak, i_peak
    sel = idx[ok]
    return "window-mean", int(sel[0]), int(sel[-1]), i_peak


def estimate_event(
    robot: RobotModel,
    q: FloatArray,
    mu: FloatArray,
    t_s: FloatArray,
    i_detect: int,
    i_end: int,
    link_index: int,
    k_o: float,
    tcp_frame: str | None = None,
    settings: IsolationSettings | None = None,
    baseline: str = "pre-event",
    dq: FloatArray | None = None,
    free: npt.NDArray[np.bool_] | None = None,
) -> EventEstimate:
    """Isolate and identify the contact of one detected event.

    Args:
        q, mu: (N, n) joint positions [rad] and residual [Nm] of the whole recording.
        t_s: (N,) seconds (uniform clock).
        i_detect, i_end: first and last sample of the event (inclusive).
        link_index: isolated link i_c (1-based, eq. 58).
        k_o: observer gain [1/s] of the residual (sets the settling time).
        tcp_frame: see estimate_contact.
        baseline: "pre-event" (subtract mu's median before the event), "friction" (the
            pre-event median and the friction model fitted around the event, module docstring)
            or "none".
        dq: (N, n) link velocities [rad/s], for baseline "friction".
        free: (N,) the contact-free samples the friction fit may use (detect.event_free_mask);
            None: all but this event's.

    Raises:
        ModelError: shapes do not match, or the event indices are outside the recording.
        ConfigError: unknown baseline.
    """
    events = [(i_detect, i_end, link_index)]
    return estimate_events(robot, q, mu, t_s, events, k_o, tcp_frame, settings, baseline, dq, free)[0]


def estimate_events(
    robot: RobotModel,
    q: FloatArray,
    mu: FloatArray,
    t_s: FloatArray,
    events: Sequence[tuple[int, int, int]],
    k_o: float,
    tcp_frame: str | None = None,
    settings: IsolationSettings | None = None,
    baseline: str = "pre-event",
    dq: FloatArray | None = None,
    free: npt.NDArray[np.bool_] | None = None,
) -> list[EventEstimate]:
    """estimate_event of each (i_detect, i_end, link_index) of one recording, in their order.

    Each estimate is the one estimate_event gives the event alone (to round-off); what the events
    share is done once: the checks, the friction fits' buffers (isolate.baseline), and one batch
    of kinematics and estimates per isolated link for the settled estimates and one for the time
    series (isolate.contact._estimate_batch and _estimate_series are per sample, so a batch of
    several events' samples gives each event's rows).

    Raises:
        ModelError: shapes do not match, or an event's indices are outside the recording.
        ConfigError: unknown baseline.
    """
    if len(events) > EVENT_GROUP:  # in groups: the same estimates (each is the event's alone), bounded memory

        def group(g: int) -> list[EventEstimate]:
            part = events[g : g + EVENT_GROUP]
            return estimate_events(robot, q, mu, t_s, part, k_o, tcp_frame, settings, baseline, dq, free)

        starts = range(0, len(events), EVENT_GROUP)
        if threads() == 1:
            return [est for g in starts for est in group(g)]
        with ThreadPoolExecutor(min(threads(), len(starts))) as pool:
            return [est for part in pool.map(group, starts) for est in part]
    settings = settings or IsolationSettings()
    q = np.asarray(q, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.float64)
    t_s = np.asarray(t_s, dtype=np.float64)
    N = q.shape[0]
    for i_detect, i_end, link_index in events:
        _check_inputs(robot, q, mu, link_index)
        if not (0 <= i_detect <= i_end < N) or t_s.shape != (N,):
            raise ModelError(
                f"event samples {i_detect}..{i_end} and t_s {t_s.shape} must lie in a recording of "
                f"{N} samples; pass indices from detect_events on the same recording"
            )
    if baseline not in BASELINES:
        raise ConfigError(f"baseline '{baseline}' unknown; use one of {', '.join(BASELINES)}")
    dt = float(t_s[1] - t_s[0]) if N > 1 else 0.0
    prepared = [
        _prepare(q, mu, i_detect, i_end, k_o, dt, offset, note)
        for (i_detect, i_end, _), (offset, note) in zip(events, _offsets(mu, t_s, events, k_o, dt, baseline, dq, free))
    ]
    settled: list[ContactEstimate | None] = [None] * len(events)
    series: list[_Series | None] = [None] * len(events)
    by_link: dict[int, list[int]] = {}
    for k, (_, _, link_index) in enumerate(events):
        by_link.setdefault(link_index, []).append(k)
    for link_index, ks in by_link.items():
        q_set = np.concatenate([prepared[k].q_set for k in ks])
        mu_set = np.concatenate([prepared[k].mu_set for k in ks])
        b_set = _estimate_batch(robot, q_set, mu_set, link_index, tcp_frame, settings)
        for j, k in enumerate(ks):
            settled[k] = _settled(robot, b_set.rows(slice(j, j + 1)), prepared[k], link_index, tcp_frame, settings)
        # The surface search (rank-deficient J_i, ~2 ms per sample) runs for the settled
        # estimate only; the time series then holds NaN for links below 6.
        cuts = np.cumsum([0] + [prepared[k].q_ev.shape[0] for k in ks])
        q_ev = np.concatenate([prepared[k].q_ev for k in ks])
        mu_ev = np.concatenate([prepared[k].mu_ev for k in ks])
        with_point = any(s.contact_point_link_m is not None for k in ks if (s := settled[k]) is not None)
        b = _estimate_series(robot, q_ev, mu_ev, link_index, tcp_frame, settings, frames=with_point)
        for j, k in enumerate(ks):
            series[k] = b.rows(slice(int(cuts[j]), int(cuts[j + 1])))
    out = []
    for (i_detect, i_end, _), p, s, rows in zip(events, prepared, settled, series):
        assert s is not None and rows is not None  # every event's link had its batch
        peak_comp = _lag_compensated_peak(rows, s, p.mu_ev, dt, k_o) if tcp_frame is None else math.nan
        out.append(
            EventEstimate(
                settled=s,
                method=p.method,
                window=(p.first + i_detect, p.last + i_detect),
                baseline_nm=p.offset,
                i_peak=p.i_peak + i_detect,
                t_s=t_s[i_detect : i_end + 1].copy(),
                force_world_n=rows.force,
                contact_point_world_m=rows.contact,
                confidence=rows.confidence,
                mu_norm=p.mu_norm,
                peak_force_n=_peak(rows.force),
                peak_force_lag_compensated_n=peak_comp,
            )
        )
    return out


def _offsets(
    mu: FloatArray,
    t_s: FloatArray,
    events: Sequence[tuple[int, int, int]],
    k_o: float,
    dt: float,
    baseline: str,
    dq: FloatArray | None,
    free: npt.NDArray[np.bool_] | None,
) -> list[tuple[FloatArray | None, str | None]]:
    """Each event's baseline (None, (n,), or (M, n) over its samples) and the note on it, if any."""
    fitted: list[tuple[FloatArray | None, str | None]] = [(None, None)] * len(events)
    if baseline == "friction" and dq is not None:
        dq = np.asarray(dq, dtype=np.float64)
        if dq.shape != mu.shape or (free is not None and np.shape(free) != (mu.shape[0],)):
            raise ModelError(f"dq {dq.shape} must be (N, n) as mu {mu.shape}, and free (N,); pass the log's own")
        fitted = friction_baselines(mu, dq, t_s, [(d, e) for d, e, _ in events], k_o, free)
    elif baseline == "friction":
        fitted = [(None, "no link velocity given: pre-event baseline without the friction model")] * len(events)
    out = []
    for (i_detect, _, _), (offset, note) in zip(events, fitted):
        if offset is None and baseline in ("pre-event", "friction"):
            offset, why = pre_event(mu, i_detect, k_o, dt)
            note = "; ".join(dict.fromkeys(x for x in (note, why) if x)) or None  # a reason once, not twice
        out.append((offset, note))
    return out


@dataclass(frozen=True, eq=False)
class _Prepared:
    """One event's samples with its baseline removed, its settling window and the settled means."""

    q_ev: FloatArray  # (M, n)
    mu_ev: FloatArray  # (M, n), baseline removed
    mu_norm: FloatArray  # (M,)
    method: str
    first: int  # settling window and peak, within the event
    last: int
    i_peak: int
    q_set: FloatArray  # (1, n) means over the settling window
    mu_set: FloatArray  # (1, n)
    offset: FloatArray | None  # the baseline reported: (n,) (a friction baseline's mean over the window)
    note: str | None


def _prepare(
    q: FloatArray,
    mu: FloatArray,
    i_detect: int,
    i_end: int,
    k_o: float,
    dt: float,
    offset: FloatArray | None,
    note: str | None,
) -> _Prepared:
    ev = slice(i_detect, i_end + 1)
    # only the event's samples from here on: the cost of an event does not grow with the log
    q_ev, mu_ev = q[ev], mu[ev] if offset is None else mu[ev] - offset
    mu_norm = np.nan_to_num(np.linalg.norm(mu_ev, axis=1), nan=0.0)
    method, first, last, i_peak = settling_window(mu_norm, 0, i_end - i_detect, k_o, dt)
    sl = slice(first, last + 1)  # within the event
    with np.errstate(invalid="ignore"):
        q_set = np.nanmean(q_ev[sl], axis=0, keepdims=True)
        mu_set = np.nanmean(mu_ev[sl], axis=0, keepdims=True)
    if offset is not None and offset.ndim == 2:
        offset = np.nanmean(offset[sl], axis=0)  # reported: the baseline over the settling window
    return _Prepared(q_ev, mu_ev, mu_norm, method, first, last, i_peak, q_set, mu_set, offset, note)


def _settled(
    robot: RobotModel,
    b_set: _Batch,
    p: _Prepared,
    link_index: int,
    tcp_frame: str | None,
    settings: IsolationSettings,
) -> ContactEstimate:
    """The settled estimate of one event from its row of the settled batch, with the notes on how it was taken."""
    settled = _contact_from_batch(robot, b_set, 0, p.mu_set[0], link_index, tcp_frame, settings)
    if p.method == "peak":
        settled = _with_note(settled, "impact shorter than 3/K_O: estimate at the peak of |mu|")
    if p.note:
        settled = _with_note(settled, p.note)
    return settled


def _lag_compensated_peak(b: _Series, settled: ContactEstimate, mu: FloatArray, dt: float, k_o: float) -> float:
    """Peak |F| (eq. 65) from mu + mu'/K_O at the settled point fixed on the link."""
    if settled.contact_point_link_m is None or mu.shape[0] < 3 or not (k_o > 0 and dt > 0):
        return math.nan
    # eq. 47: r' = K_O (tau_ext - r), so tau_ext = r + r'/K_O; r' and r over the same
    # LAG_SMOOTHING_S window (a plain central difference amplified realistic noise 3-5x).
    N = mu.shape[0]
    h = max(1, int(round(LAG_SMOOTHING_S / dt / 2)))
    idx = np.arange(N)
    lo, hi = np.clip(idx - h, 0, N - 1), np.clip(idx + h, 0, N - 1)
    csum = np.vstack([np.zeros((1, mu.shape[1])), np.cumsum(np.nan_to_num(mu), axis=0)])
    mean = (csum[hi + 1] - csum[lo]) / (hi - lo + 1)[:, None]
    slope = (mu[hi] - mu[lo]) / ((hi - lo) * dt)[:, None]
    tau = mean + slope / k_o
    assert b.rotation is not None and b.jacobian is not None  # asked for where a settled point is
    r = np.einsum("bij,j->bi", b.rotation, settled.contact_point_link_m)  # x_c - o_i, world axes
    Jc = contact_jacobian(b.jacobian, r)  # eq. 60
    f = np.einsum("bij,bj->bi", np.linalg.pinv(np.swapaxes(Jc, 1, 2)), tau)  # eq. 65
    return _peak(f)


def _peak(force: FloatArray) -> float:
    norms = np.linalg.norm(force, axis=1)
    return float(np.nanmax(norms)) if np.isfinite(norms).any() else math.nan


def _with_note(est: ContactEstimate, note: str) -> ContactEstimate:
    return replace(est, notes=est.notes + (note,))
