"""The Monitor protocol, its settings and result, the registry, and shared discretizations."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import pairwise
from typing import TYPE_CHECKING, ClassVar, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from collide.errors import MonitorError
from collide.monitors.optiontypes import OPTION_TYPES, MonitorOptions, NoOptions, parse_options
from collide.recursion import first_order_filter as first_order_filter  # re-exported: monitors filter with it
from collide.robot import RobotModel
from collide.signals import Recording

if TYPE_CHECKING:  # the model is below the monitors; its identification (collide.friction) above
    from collide.friction_model import FrictionModel
    from collide.model_error import Payload, StaticOffset

FloatArray = npt.NDArray[np.float64]
O = TypeVar("O", bound=MonitorOptions)


@dataclass(frozen=True)
class MonitorSettings:
    """Tuning shared by all monitors; each reads what it needs.

    k_o: observer gain [1/s], the same for every joint (the survey's real robots: 25-75); with
        k_o_joints, the smallest of them (what settling times and scalar observers use).
    k_o_joints: K_O per joint [1/s] (eq. 55's k_O,i), or None: k_o for every joint. Read through
        joint_gains(settings, n).
    beta_method: how beta = g - C^T dq is computed (Section III-F), see momentum.BETA_METHODS.
    variant: "raw" (mu = r), "highpass" (mu' of eq. 55), "difference" (mu'' of eq. 56) or
        "bandpass" (Section IV-A's filter bank, common.bandpass_variant).
    joint_stiffness: K_J estimate [Nm/rad] per joint, for q_hat = theta - K_J^-1 tau_J (eq. 25).
    motor_inertia: B [kg m^2] per joint, reflected through the gear (total momentum, eq. 69).
    reference_runs: earlier runs of the same trajectory (torque tube).
    options: the monitors' options, KEY or NAME.KEY -> value (monitors.optiontypes); checked when
        the settings are made (an unknown key or a bad value raises), read typed by options_of.
    friction: tau_F_hat(dq) to subtract from the input torque of the monitors (collide.friction,
        via common.torque_signal / friction_compensated); None = no compensation.
    payload: the identified last body (collide.payload); analysis.run_monitors runs every
        monitor on the robot model with it (model_error.Payload.apply). None: the model's own.
    static_offset: tau_off(q) that analysis.run_monitors subtracts from the torque signal before
        any monitor runs (model_error.StaticOffset). None: no offset compensation.
    """

    k_o: float = 50.0
    beta_method: str = "rnea"
    variant: str = "raw"
    joint_stiffness: tuple[float, ...] | None = None
    motor_inertia: tuple[float, ...] | None = None
    reference_runs: tuple[Recording, ...] = ()
    options: Mapping[str, object] = field(default_factory=dict)
    friction: FrictionModel | None = None
    k_o_joints: tuple[float, ...] | None = None
    payload: Payload | None = None
    static_offset: StaticOffset | None = None
    _typed: Mapping[str, MonitorOptions] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_typed", parse_options(self.options))

    def options_of(self, cls: type[O], owner: str) -> O:
        """The typed options of owner (a monitor's name, or "friction"): those set, else cls's defaults."""
        got = self._typed.get(owner)
        return got if isinstance(got, cls) else cls()

    def option(self, owner: str | None, key: str) -> object:
        """One option of owner, typed (its default when not set); owner None: the plain KEY's value."""
        if owner is not None:
            cls = OPTION_TYPES.get(owner, NoOptions)
            return getattr(self.options_of(cls, owner), key, None)
        for name, typed in self._typed.items():
            if key in OPTION_TYPES[name].names():
                return getattr(typed, key)
        return None


def joint_gains(settings: MonitorSettings, n: int) -> FloatArray:
    """K_O per joint, (n,): settings.k_o_joints when given, else settings.k_o for every joint.

    Raises:
        MonitorError: k_o_joints has another length than n.
    """
    if settings.k_o_joints is None:
        return np.full(n, float(settings.k_o))
    out = np.asarray(settings.k_o_joints, dtype=np.float64)
    if out.shape != (n,):
        raise MonitorError(f"per-joint K_O has {out.size} values, the robot {n} joints; give {n} values or one")
    return out


def uniform_gain(settings: MonitorSettings) -> bool:
    """True when every joint has the same K_O (k_o_joints unset or all equal)."""
    return settings.k_o_joints is None or len(set(settings.k_o_joints)) <= 1


@dataclass(frozen=True)
class MonitorResult:
    """The monitoring signal mu of one monitor over a recording.

    residual: (N, m) with m = n for per-joint monitors (an estimate of tau_ext or a torque-like
    signal), m = 1 for scalar monitors (energy: an estimate of the external power).
    """

    name: str
    residual: FloatArray
    unit: str = "Nm"
    per_joint: bool = True
    isolates: bool = True
    notes: tuple[str, ...] = ()
    extras: Mapping[str, FloatArray] = field(default_factory=dict)
    threshold_floor: float = 0.5  # epsilon_safe of eq. 54 in residual units, for auto thresholds


class Monitor(Protocol):
    """A collision monitor: declares the signals it needs and turns a recording into mu."""

    name: ClassVar[str]
    needs: ClassVar[tuple[str, ...]]
    summary: ClassVar[str]

    def missing(self, rec: Recording, settings: MonitorSettings) -> str | None:
        """Return why this monitor cannot run on rec (one line), or None."""
        ...

    def run(self, rec: Recording, robot: RobotModel, settings: MonitorSettings) -> MonitorResult:
        """Compute the monitoring signal for every sample of rec."""
        ...


@dataclass
class ChunkState:
    """What a streaming monitor carries from one time chunk of a log to the next.

    dt: the whole log's sample period (a chunk's own t_ns rounds it differently, which would
    shift a = exp(-k_o dt) by ~1e-6); carry: the monitor's own state, e.g. the last residual,
    momentum and modelled rate of a first-order observer (exact: its recursion is linear).
    """

    dt: float
    carry: dict[str, FloatArray] = field(default_factory=dict)


class ChunkedMonitor(Monitor, Protocol):
    """A monitor that can run on a log in time chunks with its state carried exactly (docs/architecture.md).

    streams(rec, settings) says whether run_chunk applies with these signals and settings (else
    the driver runs run() on the whole log). run_chunk(chunk, robot, settings, state) gets
    consecutive slices of the log (chunk: a Recording of samples i0..i1), the same state object
    each time (empty carry at the first chunk), and returns the MonitorResult of that slice:
    residual and extras (N_chunk, m) each, the same unit / notes / flags on every chunk. The
    concatenated residuals equal run()'s to round-off (1e-9 is tested).
    """

    def streams(self, rec: Recording, settings: MonitorSettings) -> bool: ...

    def run_chunk(
        self, chunk: Recording, robot: RobotModel, settings: MonitorSettings, state: ChunkState
    ) -> MonitorResult: ...


def can_stream(monitor: Monitor, rec: Recording, settings: MonitorSettings) -> bool:
    """True when monitor implements ChunkedMonitor and streams rec with these settings."""
    streams = getattr(monitor, "streams", None)
    return callable(getattr(monitor, "run_chunk", None)) and callable(streams) and bool(streams(rec, settings))


CHUNK_SAMPLES = 1 << 16  # samples per time chunk of a streamed monitor (~65 s at 1 kHz, ~90 MB of temporaries)
SPILL_BYTES = 256 << 20  # a streamed series larger than this lives in a temporary file (np.memmap), not in RAM


def series_buffer(n: int, m: int) -> FloatArray:
    """An (n, m) float64 array to fill: in memory, or above SPILL_BYTES a memory-mapped temporary
    file (its pages are file-backed, written back under memory pressure; the file is unlinked at
    once and goes with the array)."""
    from collide import spill

    if n * m * 8 <= min(SPILL_BYTES, spill.SPILL_BYTES):
        return np.empty((n, m))
    out: FloatArray = spill.empty((n, m))
    return out


def chunk_of(rec: Recording, i0: int, i1: int) -> Recording:
    """Samples i0..i1-1 of rec as a Recording (views, no copy; no ground truth)."""
    return replace(rec, t_ns=rec.t_ns[i0:i1], signals={k: v[i0:i1] for k, v in rec.signals.items()}, ground_truth=None)


def run_monitor(
    monitor: Monitor,
    rec: Recording,
    robot: RobotModel,
    settings: MonitorSettings,
    chunk_samples: int | None = CHUNK_SAMPLES,
    windows: WindowRunner | None = None,
) -> MonitorResult:
    """monitor.run(rec), or for a streaming monitor on a log longer than chunk_samples, its
    run_chunk over consecutive chunks with the state carried (ChunkedMonitor): the same result,
    with the temporaries of one chunk instead of the whole log's (the per-sample dynamics terms
    M dq, beta, ... are most of the memory). chunk_samples None: always whole.

    windows: runs windows of a longer log apart (run_window, e.g. on a cluster's workers) and
    gives their forced responses, joined here (join_windows); a monitor whose state is not a
    first-order observer's runs in chunks as without it.

    A log with gaps (rec.restart_indices) runs segment by segment: every observer starts again
    at the first sample after a gap (r = 0, eq. 46), as at the log's first, instead of
    integrating the interpolated samples across it; a monitor whose `restarts_after_gap` is
    False (one that lines the log up with reference runs by time) runs whole.
    """
    restarts = rec.restart_indices
    if restarts and getattr(monitor, "restarts_after_gap", True):
        return _run_segments(monitor, rec, robot, settings, chunk_samples, restarts, windows)
    n = rec.n_samples
    apart = windows is not None and chunk_samples is not None and n > windows.window_samples
    if apart and windows is not None and chunk_samples is not None and can_stream(monitor, rec, settings):
        try:
            parts = windows(windows_of(monitor.name, rec, windows.window_samples, chunk_samples))
        except NotFirstOrder:
            pass  # a monitor with another state (ext_observer's): the chunks below
        else:
            return join_windows(parts, n)
    if chunk_samples is None or n <= chunk_samples or not can_stream(monitor, rec, settings):
        return monitor.run(rec, robot, settings)
    chunked: ChunkedMonitor = monitor  # type: ignore[assignment]  # can_stream checked the methods
    state = ChunkState(dt=rec.dt_s)
    first: MonitorResult | None = None
    series: dict[str, FloatArray] = {}
    for i0 in range(0, n, chunk_samples):
        i1 = min(n, i0 + chunk_samples)
        part = chunked.run_chunk(chunk_of(rec, i0, i1), robot, settings, state)
        if first is None:
            first = part
            shared = {k: v for k, v in part.extras.items() if v is part.residual}  # raw: extras["residual"] is mu
            series = {"": series_buffer(n, part.residual.shape[1])}
            series.update({k: series_buffer(n, v.shape[1]) for k, v in part.extras.items() if k not in shared})
            series.update(dict.fromkeys(shared, series[""]))
        series[""][i0:i1] = part.residual
        for k, v in part.extras.items():
            if series[k] is not series[""]:
                series[k][i0:i1] = v
    if first is None:  # n > chunk_samples > 0: at least one chunk ran
        raise MonitorError(f"monitor '{monitor.name}': no samples to stream")
    return replace(first, residual=series.pop(""), extras=series)


def _run_segments(
    monitor: Monitor,
    rec: Recording,
    robot: RobotModel,
    settings: MonitorSettings,
    chunk_samples: int | None,
    restarts: Sequence[int],
    windows: WindowRunner | None = None,
) -> MonitorResult:
    """run_monitor on each stretch between restarts, the residuals (and extras) joined in time.

    A stretch of a single sample gets a zero residual (an observer's first sample, r_0 = 0).
    """
    bounds = [0, *restarts, rec.n_samples]
    parts: list[tuple[int, int, MonitorResult | None]] = []
    for i0, i1 in pairwise(bounds):
        whole = replace(chunk_of(rec, i0, i1), gaps_ns=())
        parts.append(
            (i0, i1, run_monitor(monitor, whole, robot, settings, chunk_samples, windows) if i1 - i0 > 1 else None)
        )
    first = next((p for _, _, p in parts if p is not None), None)
    if first is None:
        raise MonitorError(f"monitor '{monitor.name}': no stretch of two samples between the log's gaps")
    mu = series_buffer(rec.n_samples, first.residual.shape[1])
    extras = {k: series_buffer(rec.n_samples, v.shape[1]) for k, v in first.extras.items() if v is not first.residual}
    for i0, i1, part in parts:
        if part is None:
            mu[i0:i1] = 0.0
            for v in extras.values():
                v[i0:i1] = 0.0
            continue
        mu[i0:i1] = part.residual
        for k, v in extras.items():
            got = part.extras.get(k)
            v[i0:i1] = got if got is not None and got.shape == (i1 - i0, v.shape[1]) else np.nan
    shared = {k: mu for k, v in first.extras.items() if v is first.residual}
    notes = (*first.notes, f"restarted after {len(restarts)} gap(s) in the log (r = 0 again, eq. 46)")
    return replace(first, residual=mu, extras={**extras, **shared}, notes=notes)


MONITORS: dict[str, Monitor] = {}
M = TypeVar("M", bound=Monitor)


def register(cls: type[M]) -> type[M]:
    """Class decorator: instantiate the monitor and add it to MONITORS under its name.

    The class's `Options` (a MonitorOptions dataclass, monitors.optiontypes) declares its options;
    without one the monitor has none (an option given for it is an error).
    """
    instance = cls()
    MONITORS[instance.name] = instance
    OPTION_TYPES[instance.name] = getattr(cls, "Options", NoOptions)
    return cls


def get_monitor(name: str) -> Monitor:
    """Return the registered monitor of that name.

    Raises:
        MonitorError: unknown name.
    """
    try:
        return MONITORS[name]
    except KeyError:
        raise MonitorError(f"unknown monitor '{name}' (known: {', '.join(sorted(MONITORS))})") from None


def missing_signals(rec: Recording, needs: Sequence[str]) -> str | None:
    """Reason naming the signals of `needs` that rec lacks, or None."""
    absent = [s for s in needs if s not in rec.signals]
    if not absent:
        return None
    return f"needs {', '.join(absent)} (log has {', '.join(sorted(rec.signals)) or 'none'})"


# ---- shared discretizations ----


def first_order_observer(p: FloatArray, u: FloatArray, dt: float, k_o: float | FloatArray) -> FloatArray:
    """Residual of a momentum-type observer, r = k_o / (s + k_o) (dp/dt - u), eqs. 44-48.

    p: (N, m) the observed momentum (or energy); u: (N, m) its modelled rate of change
    without contact (tau - beta for the momentum observer). The first-order filter is
    discretized exactly (zero-order hold on the interval's mean input), so it is stable for
    any k_o * dt: r_k = a r_{k-1} + (1 - a) [(p_k - p_{k-1}) / dt - (u_{k-1} + u_k) / 2],
    a = exp(-k_o dt), r_0 = 0 (the observer starts at the first sample, eq. 46). k_o: one gain,
    or (m,) one per column (eq. 55's k_O,i), filtered column group by column group.
    """
    gains = np.asarray(k_o, dtype=np.float64)
    if np.any(gains <= 0) or not np.all(np.isfinite(gains)):
        raise MonitorError(f"observer gain k_o must be > 0 s^-1, got {k_o}")
    if p.shape[0] < 2:
        return np.zeros_like(p)
    drive = np.empty_like(p)  # built in place: the same operations as diff(p) / dt - (u_{k-1} + u_k) / 2
    drive[0] = 0.0
    np.subtract(p[1:], p[:-1], out=drive[1:])
    drive[1:] /= dt
    mean_u = u[1:] + u[:-1]
    mean_u *= 0.5
    drive[1:] -= mean_u
    del mean_u
    return filter_per_gain(drive, gains, dt)


def filter_per_gain(drive: FloatArray, gains: FloatArray, dt: float) -> FloatArray:
    """first_order_filter of (N, m, ...) drive with a = exp(-k_o dt): one gain, or (m,) one per column (axis 1).

    drive is the caller's own: with one gain it is filtered in place (and returned).
    """
    if gains.ndim == 0 or np.all(gains == gains.flat[0]):  # one gain: all columns at once, no gather/scatter copies
        return first_order_filter(drive, float(np.exp(-float(gains.flat[0]) * dt)), out=drive)
    out = np.empty_like(drive)
    for gain in np.unique(gains):
        cols = np.flatnonzero(gains == gain)
        out[:, cols] = first_order_filter(drive[:, cols], float(np.exp(-gain * dt)))
    return out


def first_order_observer_chunk(p: FloatArray, u: FloatArray, k_o: float | FloatArray, state: ChunkState) -> FloatArray:
    """first_order_observer on one time chunk, continuing from state (and updating it).

    The first chunk (empty carry) is first_order_observer itself (r_0 = 0). A later chunk's
    first drive uses the previous chunk's last p and u, and the filter starts from its last r:
    r_k = a^(k+1) r_prev + filter(drive)_k, the same recursion as over the whole log.
    """
    dt = state.dt
    if not state.carry:
        r = first_order_observer(p, u, dt, k_o)
    else:
        gains = np.asarray(k_o, dtype=np.float64)
        if np.any(gains <= 0) or not np.all(np.isfinite(gains)):
            raise MonitorError(f"observer gain k_o must be > 0 s^-1, got {k_o}")
        a = np.exp(-gains * dt)  # one pole, or (m,) per column
        # the previous chunk's last p and u in front, without concatenating: the same operations
        drive = np.empty_like(p)
        np.subtract(p[:1], state.carry["p"][None], out=drive[:1])
        np.subtract(p[1:], p[:-1], out=drive[1:])
        drive /= dt
        mean_u = np.empty_like(u)
        np.add(u[:1], state.carry["u"][None], out=mean_u[:1])
        np.add(u[1:], u[:-1], out=mean_u[1:])
        mean_u *= 0.5
        drive -= mean_u
        del mean_u
        # a^(k+1) r_prev: the filter y_k = a y_(k-1) + (1 - a) x_k starts from y_(-1) = r_prev when
        # x_0 carries a / (1 - a) r_prev more (its response a^k (1 - a) x_0); a non-finite r_prev
        # reaches every sample, as in the whole-log recursion
        if p.shape[0]:
            with np.errstate(divide="ignore", invalid="ignore"):  # a = 1 (k_o dt below 1e-16): the filter refuses it
                drive[0] += a / (1.0 - a) * state.carry["r"]
        r = filter_per_gain(drive, gains, dt)
    if p.shape[0]:
        pole = np.broadcast_to(np.exp(-np.asarray(k_o, dtype=np.float64) * dt), r.shape[1:]).copy()
        # "a": the pole, for windows run apart (run_window): the carry is then r alone, decaying as a^k
        state.carry = {"r": r[-1].copy(), "p": p[-1].copy(), "u": u[-1].copy(), "a": pole}
    return r


LINEAR_CARRY = {"r", "p", "u", "a"}  # a first-order observer's carry (first_order_observer_chunk)


class NotFirstOrder(MonitorError):
    """The monitor's chunk state is not a first-order observer's: its windows cannot run apart."""


WindowPart = tuple[int, "MonitorResult", FloatArray, FloatArray]  # (i0, forced response, last r, pole a)


class WindowRunner(Protocol):
    """Runs windows apart (run_window on each) and returns their WindowParts, in any order."""

    window_samples: int

    def __call__(self, windows: Iterator[Window]) -> list[WindowPart]: ...


@dataclass(frozen=True)
class Window:
    """Samples i0..i0 + n - 1 of a log for run_window: the window (views) and the sample before it."""

    monitor: str
    i0: int
    chunk: Recording
    before: Recording | None  # sample i0 - 1 (None for the first window)
    dt: float  # the whole log's period (ChunkState.dt)
    chunk_samples: int


def run_window(w: Window, robot: RobotModel, settings: MonitorSettings) -> tuple[MonitorResult, FloatArray, FloatArray]:
    """A first-order observer's forced response on one window: (result, last r, pole a).

    The observer's recursion is linear (eqs. 46, 67): over a window, r_k = a^(k+1) r_prev + f_k,
    where f is the response to the window's own drive starting from r = 0 (the drive's first
    difference needs the sample before: its p and u start it). So windows run apart (on the
    workers of a cluster), each from r = 0, and join_windows adds a^(k+1) r_prev afterwards.

    Raises:
        NotFirstOrder: the monitor's state is not a first-order observer's r (LINEAR_CARRY).
    """
    monitor: ChunkedMonitor = get_monitor(w.monitor)  # type: ignore[assignment]  # the caller checked can_stream
    state = ChunkState(dt=w.dt)
    if w.before is not None:
        monitor.run_chunk(w.before, robot, settings, state)  # p and u of sample i0 - 1 (its r is discarded)
        if set(state.carry) != LINEAR_CARRY:
            raise NotFirstOrder(f"monitor '{w.monitor}' keeps more than a first-order observer's state")
        state.carry["r"] = np.zeros_like(state.carry["r"])
    n = w.chunk.n_samples
    parts: list[FloatArray] = []
    first: MonitorResult | None = None
    for a in range(0, n, w.chunk_samples):
        part = monitor.run_chunk(chunk_of(w.chunk, a, min(n, a + w.chunk_samples)), robot, settings, state)
        if set(state.carry) != LINEAR_CARRY or any(v is not part.residual for v in part.extras.values()):
            raise NotFirstOrder(f"monitor '{w.monitor}' keeps more than a first-order observer's state")
        first = first or part
        parts.append(part.residual)
    assert first is not None  # n >= 1
    residual = np.concatenate(parts) if len(parts) > 1 else parts[0]
    result = replace(first, residual=residual, extras=dict.fromkeys(first.extras, residual))
    return result, state.carry["r"], state.carry["a"]


def join_windows(parts: Sequence[WindowPart], n: int) -> MonitorResult:
    """The whole log's result from run_window's forced responses (i0, result, last r, a), in any order.

    Window by window in time order: r_prev is the true r before the window (the previous
    window's last forced r plus a^len r_prev of the one before, eq. 46's recursion), and each
    window's residual gets a^(k+1) r_prev (until a^k underflows to 0, as first_order_observer_chunk).
    Equal to the sequential run to rounding (1e-15 relative), not bit for bit.
    """
    ordered = sorted(parts, key=lambda p: p[0])
    first = ordered[0][1]
    out = series_buffer(n, first.residual.shape[1])
    r_prev: FloatArray | None = None
    for i0, res, r_last, a in ordered:
        k = res.residual.shape[0]
        out[i0 : i0 + k] = res.residual
        if r_prev is not None:
            n_decay = k
            slowest = float(np.max(a))
            if 0.0 < slowest < 1.0 and np.all(np.isfinite(r_prev)):
                n_decay = min(k, math.ceil(UNDERFLOW_LOG / -math.log(slowest)))
            out[i0 : i0 + n_decay] += np.power(a, np.arange(1, n_decay + 1, dtype=np.float64)[:, None]) * r_prev
            r_last = r_last + np.power(a, float(k)) * r_prev
        r_prev = r_last
    return replace(first, residual=out, extras=dict.fromkeys(first.extras, out))


def windows_of(
    monitor: str, rec: Recording, window_samples: int, chunk_samples: int = CHUNK_SAMPLES
) -> Iterator[Window]:
    """rec cut into windows of window_samples for run_window (views of rec, no copies)."""
    dt = rec.dt_s
    for i0 in range(0, rec.n_samples, window_samples):
        i1 = min(rec.n_samples, i0 + window_samples)
        before = chunk_of(rec, i0 - 1, i0) if i0 else None
        yield Window(monitor, i0, chunk_of(rec, i0, i1), before, dt, chunk_samples)


UNDERFLOW_LOG = 746.0  # -ln of a float64 below the smallest subnormal (4.9e-324 = e^-744.4): a^k is 0 there


def high_pass(mu: FloatArray, dt: float, k_o: float | FloatArray) -> FloatArray:
    """High-pass monitoring signal mu' = T_O s mu = s / (s + k_o) tau_ext (eq. 55).

    With mu = k_o / (s + k_o) tau_ext, mu' is (1 / k_o) dmu/dt: a backward difference of mu.
    k_o: one gain, or (m,) one per column.
    """
    out = np.zeros_like(mu)
    out[1:] = np.diff(mu, axis=0) / (k_o * dt)
    return out


BANDPASS_HZ = 2.0  # default lower corner f_1 of the band-pass variant [Hz]


def band_pass(mu: FloatArray, dt: float, low_hz: float) -> tuple[FloatArray, FloatArray]:
    """(band, low): the filter bank of Section IV-A on mu = r = k_o / (s + k_o) tau_ext, (N, m) each.

    low = w_1 / (s + w_1) mu, w_1 = 2 pi low_hz: slow content (an intended push, model errors);
    band = mu - low = s / (s + w_1) mu = s k_o / ((s + w_1)(s + k_o)) tau_ext: the band w_1..k_o
    where an impact's content lies. With eq. 55's high band mu' = s / (s + k_o) tau_ext,
    low + band + high = tau_ext under ideal conditions (three complementary first-order bands).
    The low-pass is discretized exactly on the interval mean and starts settled on mu_0.

    Raises:
        MonitorError: low_hz not > 0.
    """
    if not low_hz > 0 or not np.isfinite(low_hz):
        raise MonitorError(f"band-pass corner must be a finite frequency > 0 Hz, got {low_hz}")
    a = float(np.exp(-2.0 * np.pi * low_hz * dt))
    mid = np.empty_like(mu)
    mid[:1] = 0.0
    mid[1:] = 0.5 * (mu[1:] + mu[:-1]) - mu[:1]
    low = first_order_filter(mid, a) + mu[:1] if mu.shape[0] else np.zeros_like(mu)
    return mu - low, low


def derivative(x: FloatArray, dt: float) -> FloatArray:
    """Time derivative of (N, m) samples by central differences (one-sided at the ends)."""
    if x.shape[0] < 2:
        return np.zeros_like(x)
    return np.gradient(x, dt, axis=0)


def backward_derivative(x: FloatArray, dt: float) -> FloatArray:
    """Causal time derivative (x_k - x_{k-1}) / dt along axis 0, the first sample taking the second's."""
    out = np.zeros_like(x)
    if x.shape[0] > 1:
        out[1:] = np.diff(x, axis=0) / dt
        out[0] = out[1]
    return out


def link_state(rec: Recording, settings: MonitorSettings) -> tuple[FloatArray, FloatArray, str]:
    """Link position and velocity: measured (q, dq), or q_hat = theta - K_J^-1 tau_J (eq. 25).

    Returns (q, dq, how) where how names the choice, for reports.

    Raises:
        MonitorError: neither q, dq nor theta, dtheta, tau_J with a stiffness are available.
    """
    if rec.has("q", "dq"):
        return rec["q"], rec["dq"], "q measured"
    if rec.has("q") and not rec.has("dq"):
        return rec["q"], backward_derivative(rec["q"], rec.dt_s), "q measured, dq differentiated (backward, causal)"
    stiffness = settings.joint_stiffness or rec.meta.get("joint_stiffness")
    if rec.has("theta", "tau_J") and stiffness is not None:
        k_j = np.asarray(stiffness, dtype=np.float64)
        q_hat = rec["theta"] - rec["tau_J"] / k_j
        # causal (backward) differences: what the robot could compute online
        dtheta = rec["dtheta"] if rec.has("dtheta") else backward_derivative(rec["theta"], rec.dt_s)
        dq_hat = dtheta - backward_derivative(rec["tau_J"], rec.dt_s) / k_j
        return q_hat, dq_hat, "q_hat = theta - K_J^-1 tau_J (eq. 25)"
    raise MonitorError("needs link position q (and dq), or theta and tau_J with a joint stiffness (--stiffness)")
