"""Identification of the measured model error: the last link's payload and the static offset.

Both are fitted, as the friction is (collide.friction), on the momentum residual rather than on
tau - Y(q, q', q'') pi: the observer (eq. 46) is linear in the model's dynamic parameters and in
its input torque, so

    r(tau - tau_off - tau_F, pi + d_pi) = r(tau, pi) + D d_pi + F[Y_off] theta_off + F[Phi_F] theta_F

with F the observer's own first-order filter (friction.observed_regressors) and D the residual
of the observer per unit change of each of the last body's ten parameters (column k: the observer
run with the parameter bumped by one, minus the nominal run, both at zero torque: exact, since
p = M(q) q' and beta = g - C^T q' are linear in pi). No q'' is differentiated from quantized
encoder positions; the fit minimizes the signal whose collision-free maximum sets the thresholds
(eq. 54), with the observer's start-up (r(0) = 0) in every column alike.

Payload (identify_payload): the last body's (m, m c) ("mass+com") or all ten parameters
("inertia"), fitted jointly with per-joint nuisance terms (viscous and Coulomb friction at
v_s = 0.02 rad/s, a constant offset) that are not kept: friction and sensor offsets must not
leak into the mass. Which level is kept is decided on held-out data (each log predicted from
the others; a single log: each half from the other): a level must lower the held-out residual
by HELDOUT_GAIN over the simpler one. Not enough pose change or acceleration in the logs means
no gain: the simpler level is kept, with a warning. The result must be physical (model_error.
physical_problems), else the next simpler level is taken, with a warning.

Static offset (identify_static_offset): tau_off(q) = c + Y_g(q) delta, a constant per joint and
the gravity regressor of every body (4 per body, min-norm for the directions gravity cannot see),
fitted on the residual the monitors will see (payload and friction compensated as calibrated),
chosen among none / constant / constant+gravity by the same held-out rule.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.analysis import offset_compensated, with_payload
from collide.detect import contact_free_mask
from collide.errors import ConfigError
from collide.friction import identification_state, identify_friction, observed_regressors, shrink_kept
from collide.friction_model import VELOCITY_GRID, friction_regressors
from collide.model_error import (
    OFFSET_BASES,
    Payload,
    StaticOffset,
    body_parameters,
    gravity_regressor,
    last_body,
    physical_problems,
)
from collide.monitors.base import MonitorSettings, joint_gains
from collide.monitors.common import friction_compensated, torque_name
from collide.monitors.momentum import momentum_residual
from collide.robot import RobotModel
from collide.signals import Recording

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

MAX_ROWS = 60_000  # samples kept for the fit over all logs (every k-th: the filtered residual is smooth)
HELDOUT_GAIN = 0.02  # a richer model must lower the held-out mean square by this fraction
FLOOR_NM = 1e-3  # ... counted above this residual rms: round-off on a noise-free log is no gain
MIN_SAMPLES = 200
MIN_INDEPENDENT = 1e-4  # mass and centre columns must keep this share of their energy apart from the nuisance
# (measured: 2e-25 for a robot holding one pose, 2e-3 for the held-out sets' +-0.1-0.35 rad sine motion)
# Both sides of the fit are low-passed (zero-phase) at this cutoff [Hz]: the relation stays exact
# (the same linear filter on y and every column), while the noise that differentiated, quantized
# encoder positions put into p = M q' (flat above K_O at the observer's output, and in y and the
# inertial columns alike: errors in variables) drops out. Samples within 1 / (2 f) of a contact, a
# gap (detect.contact_free_mask) or a log end are left out (the filter smears them).
LOWPASS_HZ = 2.0
# A log is run through the observers and the low-pass in windows (_rows): CHUNK_S of its rows each,
# computed over MARGIN_DECAYS decay times more on either side, where a window's own start (the
# observer at r = 0: the difference decays as exp(-k_O t), eq. 48) and its edges in the zero-phase
# low-pass (the Butterworth's poles decay as exp(-2 pi f t / sqrt 2)) have faded to e^-30 ~ 1e-13:
# the rows are the whole log's to round-off, and memory holds one window's (n, 10) regressors, not
# the whole log's. A log up to CHUNK_S long is one window: the whole-array computation itself.
CHUNK_S = 60.0
MARGIN_DECAYS = 30.0
NUISANCE_VELOCITY = VELOCITY_GRID[2]  # rad/s, the friction nuisance's tanh smoothing
_MASS_COM = (0, 1, 2, 3)


@dataclass(frozen=True)
class _Log:
    """One log's identification data: the residual and the kept (contact-free, decimated) rows."""

    name: str
    q: FloatArray
    dq: FloatArray
    tau: FloatArray
    dt: float
    keep: BoolArray  # (N,) rows used


def _logs(recordings: Sequence[Recording], robot: RobotModel, settings: MonitorSettings, what: str) -> list[_Log]:
    if not recordings:
        raise ConfigError(f"{what} identification needs at least one collision-free log")
    out = []
    for rec in recordings:
        name, q, dq = identification_state(rec, robot, settings, f"the {what}")
        keep = contact_free_mask(rec, settings.k_o) & np.all(np.isfinite(rec[name]), axis=1)
        keep = shrink_kept(keep, int(math.ceil(0.5 / (LOWPASS_HZ * rec.dt_s))))
        out.append(_Log(rec.path or "log", q, dq, rec[name], rec.dt_s, keep))
    total = sum(int(d.keep.sum()) for d in out)
    if total < MIN_SAMPLES:
        raise ConfigError(
            f"only {total} collision-free samples: the {what} needs at least {MIN_SAMPLES}; give longer logs"
        )
    stride = max(1, math.ceil(total / MAX_ROWS))
    if stride > 1:
        out = [_Log(d.name, d.q, d.dq, d.tau, d.dt, d.keep & (np.arange(d.keep.size) % stride == 0)) for d in out]
    return out


def _torque_name(recordings: Sequence[Recording], settings: MonitorSettings) -> str:
    return torque_name(recordings[0], settings, "friction") or "tau_m"


def _residual(robot: RobotModel, d: _Log, settings: MonitorSettings, tau: FloatArray | None = None) -> FloatArray:
    """The momentum residual r (N, n) of one log (eq. 46 / 67), with settings' friction compensated."""
    torque = d.tau if tau is None else tau
    torque, _ = friction_compensated(torque, d.dq, settings)
    return momentum_residual(robot, d.q, d.dq, torque, d.dt, settings)


def payload_columns(robot: RobotModel, d: _Log, settings: MonitorSettings) -> FloatArray:
    """D (N, n, 10): the momentum residual's change per unit of each of the last body's parameters."""
    jid = last_body(robot)
    nominal = body_parameters(robot)
    zero = np.zeros_like(d.q)
    r0 = momentum_residual(robot, d.q, d.dq, zero, d.dt, settings)
    out = np.empty((*d.q.shape, 10))
    for k in range(10):
        params = nominal.copy()
        params[k] += 1.0  # linear in pi: any step is exact; 1 keeps the mass > 0
        model = robot.model.copy()
        model.inertias[jid] = pin.Inertia.FromDynamicParameters(params)
        bumped = RobotModel(robot.name, model, None, robot.joint_names, robot.link_frames)
        out[:, :, k] = momentum_residual(bumped, d.q, d.dq, zero, d.dt, settings) - r0
    return out


@dataclass(frozen=True)
class _Problem:
    """Stacked fit data over the kept rows of every log: y ~ S @ a + per-joint P_i @ b_i."""

    y: FloatArray  # (K, n) minus the residual
    shared: FloatArray  # (K, n, p): columns acting on every joint (payload, gravity)
    joint: FloatArray  # (K, n, s): per-joint columns (friction, constant)
    fold: npt.NDArray[np.int64]  # (K,) held-out fold of each row


def _solve(y: FloatArray, shared: FloatArray, joint: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Least squares of y (K, n) on shared (K, n, p) and per-joint (K, n, s) columns.

    Normal equations with columns scaled to unit rms, solved by a pseudo-inverse (min-norm for
    directions the data do not see). Returns (a (p,), b (n, s), the inverse normal matrix of a,
    in unscaled units).
    """
    _, n, p = shared.shape
    s = joint.shape[2]
    scale_a = np.sqrt(np.mean(shared**2, axis=(0, 1)))
    scale_b = np.sqrt(np.mean(joint**2, axis=0))  # (n, s)
    scale_a[scale_a == 0] = 1.0  # a column the data never excite: its parameter stays 0 (min-norm)
    scale_b[scale_b == 0] = 1.0
    a_sc = shared / scale_a
    b_sc = joint / scale_b
    size = p + n * s
    gram = np.zeros((size, size))
    rhs = np.zeros(size)
    gram[:p, :p] = np.einsum("kia,kib->ab", a_sc, a_sc)
    rhs[:p] = np.einsum("kia,ki->a", a_sc, y)
    cross = np.einsum("kia,kib->aib", a_sc, b_sc)  # (p, n, s)
    gram[:p, p:] = cross.reshape(p, n * s)
    gram[p:, :p] = gram[:p, p:].T
    own = np.einsum("kia,kib->iab", b_sc, b_sc)  # (n, s, s)
    for i in range(n):
        sl = slice(p + i * s, p + (i + 1) * s)
        gram[sl, sl] = own[i]
    rhs[p:] = np.einsum("kia,ki->ia", b_sc, y).reshape(-1)
    inv = np.linalg.pinv(gram, rcond=1e-9, hermitian=True)
    theta = inv @ rhs
    a = theta[:p] / scale_a
    b = theta[p:].reshape(n, s) / scale_b
    cov_a = inv[:p, :p] / np.outer(scale_a, scale_a)
    return a, b, cov_a


def _independent(shared: FloatArray, joint: FloatArray) -> FloatArray:
    """(p,) the fraction of each shared column's energy that the per-joint columns cannot explain.

    1 - R^2 of the column regressed on the nuisance (friction, constant): near 0 when, e.g., the
    robot holds one pose, and the weight of a payload is then indistinguishable from an offset.
    """
    n = shared.shape[1]
    out = np.ones(shared.shape[2])
    for c in range(shared.shape[2]):
        col = shared[:, :, c]
        total = float(np.sum(col**2))
        if total == 0:
            out[c] = 0.0
            continue
        rest = 0.0
        for i in range(n):
            a = joint[:, i, :]
            coef, *_ = np.linalg.lstsq(a, col[:, i], rcond=None)
            rest += float(np.sum((col[:, i] - a @ coef) ** 2))
        out[c] = rest / total
    return out


def _predict(shared: FloatArray, joint: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    out: FloatArray = np.einsum("kia,a->ki", shared, a) + np.einsum("kia,ia->ki", joint, b)
    return out


def _heldout_ms(problem: _Problem, columns: Sequence[int]) -> FloatArray:
    """(n,) mean square of the held-out residual, each fold predicted from the others, with these shared columns."""
    cols = list(columns)
    err = np.zeros(problem.y.shape[1])
    count = 0
    for f in np.unique(problem.fold):
        test = problem.fold == f
        train = ~test
        a, b, _ = _solve(problem.y[train], problem.shared[train][:, :, cols], problem.joint[train])
        rest = problem.y[test] - _predict(problem.shared[test][:, :, cols], problem.joint[test], a, b)
        err += np.sum(rest**2, axis=0)
        count += int(test.sum())
    return err / max(count, 1)


def _folds(logs: Sequence[_Log]) -> list[npt.NDArray[np.int64]]:
    """Held-out fold per kept row of each log: the log's index, or with one log its first / second half."""
    if len(logs) > 1:
        return [np.full(int(d.keep.sum()), i, dtype=np.int64) for i, d in enumerate(logs)]
    k = int(logs[0].keep.sum())
    return [(np.arange(k) >= k // 2).astype(np.int64)]


@dataclass(frozen=True)
class Level:
    """One candidate model and its held-out score: mean over joints of held-out mean square / that without it."""

    name: str
    score: float


def _choose(problem: _Problem, levels: Sequence[tuple[str, Sequence[int]]]) -> tuple[int, tuple[Level, ...]]:
    """Index of the level to keep, by the held-out rule (HELDOUT_GAIN over the next simpler one), and the table."""
    floor = FLOOR_NM**2
    base = _heldout_ms(problem, levels[0][1]) + floor
    scores = [1.0] + [float(np.mean((_heldout_ms(problem, cols) + floor) / base)) for _, cols in levels[1:]]
    pick = 0
    for k in range(1, len(levels)):
        if scores[k] < scores[pick] * (1.0 - HELDOUT_GAIN):
            pick = k
    return pick, tuple(Level(name, s) for (name, _), s in zip(levels, scores))


@dataclass(frozen=True)
class PayloadFit:
    """What identify_payload found: the payload (None: keep the model's last body), the held-out
    scores of each level, warnings (excitation, physical checks), and the residual's rms per joint
    over the fit rows without and with it (nuisance friction and offset removed in both)."""

    payload: Payload | None
    levels: tuple[Level, ...]
    warnings: tuple[str, ...]
    rms_before: FloatArray
    rms_after: FloatArray
    samples: int


def _lowpass(x: FloatArray, dt: float) -> FloatArray:
    """Zero-phase second-order Butterworth low-pass at LOWPASS_HZ along axis 0 (identity above Nyquist)."""
    from scipy.signal import butter, sosfiltfilt

    if 0.5 / dt <= LOWPASS_HZ or x.shape[0] < 16:
        return x
    sos = butter(2, LOWPASS_HZ, "lowpass", fs=1.0 / dt, output="sos")
    out: FloatArray = sosfiltfilt(sos, x, axis=0)
    return out


def _windows(n: int, dt: float, gains: FloatArray) -> list[tuple[int, int, int, int]]:
    """(lo, a, b, hi) per window of a log of n rows: rows a..b-1 are kept from the rows lo..hi-1 it
    is computed over (CHUNK_S, MARGIN_DECAYS); one window (0, 0, n, n) for a log up to CHUNK_S."""
    core = max(1, int(round(CHUNK_S / dt)))
    if n <= core:
        return [(0, 0, n, n)]
    decay = min(float(np.min(gains)), 2.0 * math.pi * LOWPASS_HZ / math.sqrt(2.0))  # slowest [1/s]
    m = max(16, int(math.ceil(MARGIN_DECAYS / (decay * dt))))  # _lowpass filters 16 rows or more
    return [(max(0, a - m), a, min(n, a + core), min(n, a + core + m)) for a in range(0, n, core)]


def _rows(logs: Sequence[_Log], make: Callable[[_Log], FloatArray], gains: FloatArray) -> FloatArray:
    """make(log) low-passed (LOWPASS_HZ) over the whole log, at the kept rows, stacked over the logs.

    Window by window (_windows), so that a long log's (N, n, ...) columns are never all in memory;
    gains: the observer gains (joint_gains), which set how long a window's start takes to fade.
    """
    parts = []
    for d in logs:
        for lo, a, b, hi in _windows(d.keep.size, d.dt, gains):
            if not d.keep[a:b].any():
                continue
            w = (
                d
                if (lo, hi) == (0, d.keep.size)
                else _Log(d.name, d.q[lo:hi], d.dq[lo:hi], d.tau[lo:hi], d.dt, d.keep[lo:hi])
            )
            parts.append(_lowpass(make(w), d.dt)[a - lo : b - lo][d.keep[a:b]])
    return np.concatenate(parts)


def _variance_inflation(settings: MonitorSettings, dt: float) -> float:
    """(1 + a) / (1 - a), a = exp(-k_O dt): how much the observer's low-pass correlates its noise."""
    a = math.exp(-settings.k_o * dt)
    return (1.0 + a) / max(1.0 - a, 1e-12)


def identify_payload(recordings: Sequence[Recording], robot: RobotModel, settings: MonitorSettings) -> PayloadFit:
    """The last body's dynamic parameters from collision-free logs (module docstring).

    The fit runs on the raw torque (settings.friction is not applied: friction is a nuisance of
    the fit here, identified again afterwards on the corrected model if asked for).

    Raises:
        ConfigError: no logs, too few collision-free samples, logs that do not fit the robot.
        MonitorError: a log lacks the link state.
    """
    # the fit's own residual: mu = r (raw), no compensation, no reference runs; every other setting kept
    raw = replace(settings, variant="raw", reference_runs=(), friction=None, payload=None, static_offset=None)
    logs = _logs(recordings, robot, raw, "payload")
    gains = joint_gains(raw, robot.n)
    y = -_rows(logs, lambda d: _residual(robot, d, raw), gains)
    shared = _rows(logs, lambda d: payload_columns(robot, d, raw), gains)

    def nuisance(d: _Log) -> FloatArray:
        phi = np.concatenate([friction_regressors(d.dq, NUISANCE_VELOCITY), np.ones((*d.q.shape, 1))], axis=2)
        return observed_regressors(phi, d.dt, gains)

    joint = _rows(logs, nuisance, gains)
    problem = _Problem(y, shared, joint, np.concatenate(_folds(logs)))
    levels = (("none", ()), ("mass+com", _MASS_COM), ("inertia", tuple(range(10))))
    pick, table = _choose(problem, levels)
    warnings: list[str] = []
    free = _independent(shared[:, :, list(_MASS_COM)], joint)
    if pick > 0 and free.min() < MIN_INDEPENDENT:
        warnings.append(
            f"payload: in these logs the last link's weight is {1 - free.min():.1%} a constant torque (too little "
            "pose change to tell a mass from a sensor offset); kept the model's last link"
        )
        pick = 0
    elif pick < 2:
        warnings.append(
            "payload: the logs do not determine the last link's rotational inertia (it did not lower the held-out "
            f"residual by {HELDOUT_GAIN:.0%}: too little acceleration); kept the model's"
            if pick == 1
            else "payload: neither the last link's mass and centre of mass nor its inertia lowered the held-out "
            f"residual by {HELDOUT_GAIN:.0%} (too little pose change, or the model is right); kept the model's last link"
        )
    nominal = body_parameters(robot)
    rms_before = np.sqrt(
        np.mean((y - _predict(shared[:, :, :0], joint, *_solve(y, shared[:, :, :0], joint)[:2])) ** 2, axis=0)
    )
    payload = None
    rms_after = rms_before
    vif = _variance_inflation(raw, logs[0].dt)
    while pick > 0:
        name, cols = levels[pick]
        a, b, cov = _solve(y, shared[:, :, list(cols)], joint)
        delta = np.zeros(10)
        delta[list(cols)] = a
        if (
            name == "mass+com" and delta[0] > 0
        ):  # the payload as a point mass at its centre: its inertia about the joint
            c = delta[1:4] / delta[0]
            point = delta[0] * (float(c @ c) * np.eye(3) - np.outer(c, c))
            delta[4:] = point[[0, 0, 1, 0, 1, 2], [0, 1, 1, 2, 2, 2]]
        params = nominal + delta
        problems = physical_problems(params)
        if problems:
            warnings.append(
                f"payload ({name}) not physical: {'; '.join(problems)}; "
                + ("kept mass and centre of mass only" if pick == 2 else "kept the model's last link")
            )
            pick -= 1
            continue
        rest = y - _predict(shared[:, :, list(cols)], joint, a, b)
        dof = max(rest.size - a.size - b.size, 1)
        std = math.sqrt(max(float(cov[0, 0]) * float(np.sum(rest**2)) / dof * vif, 0.0))
        rms_after = np.sqrt(np.mean(rest**2, axis=0))
        payload = Payload(
            joint=str(robot.model.names[last_body(robot)]),
            parameters=tuple(float(v) for v in params),
            nominal=tuple(float(v) for v in nominal),
            level=name,
            source=(
                f"identified on {len(logs)} log(s), {y.shape[0]} collision-free samples, momentum residual "
                f"k_O = {raw.k_o:g} s^-1, {name} with friction and offset nuisance; held-out scores "
                + ", ".join(f"{lv.name} {lv.score:.3f}" for lv in table)
            ),
            mass_std=std,
        )
        break
    return PayloadFit(payload, table, tuple(warnings), rms_before, rms_after, int(y.shape[0]))


@dataclass(frozen=True)
class OffsetFit:
    """What identify_static_offset found (offset None: none lowered the held-out residual)."""

    offset: StaticOffset | None
    levels: tuple[Level, ...]
    rms_before: FloatArray
    rms_after: FloatArray


def identify_static_offset(
    recordings: Sequence[Recording], robot: RobotModel, settings: MonitorSettings, friction_nuisance: bool = False
) -> OffsetFit:
    """tau_off(q) = c + Y_g(q) delta on the residual the monitors see (robot with its payload,
    settings.friction compensated), chosen among none / constant / constant+gravity on held-out data.

    friction_nuisance: fit per-joint viscous and Coulomb terms too (not kept), for an offset found
    before the friction (identify_model_error: a sensor offset would otherwise bias F_c).

    Raises:
        ConfigError: no logs, too few collision-free samples, logs that do not fit the robot.
    """
    logs = _logs(recordings, robot, settings, "static offset")
    gains = joint_gains(settings, robot.n)
    n = robot.n
    y = -_rows(logs, lambda d: _residual(robot, d, settings), gains)

    def constant_and_nuisance(d: _Log) -> FloatArray:
        phi = np.ones((*d.q.shape, 1))
        if friction_nuisance:
            phi = np.concatenate([phi, friction_regressors(d.dq, NUISANCE_VELOCITY)], axis=2)
        return observed_regressors(phi, d.dt, gains)

    ones = _rows(logs, constant_and_nuisance, gains)  # the constant first, then the nuisance
    nuisance = ones[:, :, 1:]

    def body_columns(body: int) -> Callable[[_Log], FloatArray]:
        cols = list(range(4 * body, 4 * body + 4))
        return lambda d: observed_regressors(gravity_regressor(robot, d.q, cols), d.dt, gains)

    # body by body: a window's (n, 4 n) would be n times its (n, 4)
    grav = np.concatenate([_rows(logs, body_columns(b), gains) for b in range(n)], axis=2)
    empty = np.zeros((*y.shape, 0))
    folds = np.concatenate(_folds(logs))
    # levels as shared-column sets over [gravity]; the constant is per joint (none: no joint columns)
    base = _heldout_ms(_Problem(y, empty, nuisance, folds), ())
    const = _heldout_ms(_Problem(y, empty, ones, folds), ())
    full = _heldout_ms(_Problem(y, grav, ones, folds), range(grav.shape[2]))
    floor = FLOOR_NM**2
    scores = [1.0, float(np.mean((const + floor) / (base + floor))), float(np.mean((full + floor) / (base + floor)))]
    pick = 0
    for k in (1, 2):
        if scores[k] < scores[pick] * (1.0 - HELDOUT_GAIN):
            pick = k
    table = tuple(Level(name, s) for name, s in zip(("none", *OFFSET_BASES), scores))
    rms_before = np.sqrt(np.mean((y - _predict(empty, nuisance, *_solve(y, empty, nuisance)[:2])) ** 2, axis=0))
    if pick == 0:
        return OffsetFit(None, table, rms_before, rms_before)
    shared = grav if pick == 2 else empty
    a, b, _ = _solve(y, shared, ones)
    rest = y - _predict(shared, ones, a, b)
    heldout = np.sqrt(full if pick == 2 else const)
    offset = StaticOffset(
        constant=tuple(float(v) for v in b[:, 0]),
        gravity=tuple(float(v) for v in a) if pick == 2 else (),
        torque_signal=_torque_name(recordings, settings),
        source=(
            f"identified on {len(logs)} log(s), {y.shape[0]} collision-free samples, momentum residual "
            f"k_O = {settings.k_o:g} s^-1; held-out scores " + ", ".join(f"{lv.name} {lv.score:.3f}" for lv in table)
        ),
        heldout_rms=tuple(float(v) for v in heldout),
    )
    assert offset.n == n
    return OffsetFit(offset, table, rms_before, np.sqrt(np.mean(rest**2, axis=0)))


@dataclass(frozen=True)
class ModelErrorFit:
    """identify_model_error's result: the settings to calibrate with, and what each step found."""

    settings: MonitorSettings
    payload: PayloadFit | None = None
    offset: OffsetFit | None = None


def identify_model_error(
    recordings: Sequence[Recording],
    robot: RobotModel,
    settings: MonitorSettings,
    payload: bool = True,
    friction: bool = False,
    static_offset: bool = True,
) -> ModelErrorFit:
    """calibrate-threshold's order: the payload first (friction and an offset as nuisance), then
    the friction on the corrected model, then the static offset on what the monitors see.

    identify_friction fits no constant, so with both friction and offset asked for, a first
    offset (with friction as nuisance) is taken out of the logs the friction is fitted on; the
    offset is then fitted again with that friction compensated. Returns settings with payload,
    friction and static_offset set as found (None where nothing was kept).
    """
    pfit = ofit = None
    if payload:
        pfit = identify_payload(recordings, robot, settings)
        settings = replace(settings, payload=pfit.payload)
    corrected = with_payload(robot, settings.payload)
    if friction:
        fit_on = list(recordings)
        if static_offset:
            first = identify_static_offset(recordings, corrected, settings, friction_nuisance=True).offset
            fit_on = [offset_compensated(r, corrected, first) for r in recordings]
        settings = replace(settings, friction=identify_friction(fit_on, corrected, settings))
    if static_offset:
        ofit = identify_static_offset(recordings, corrected, settings)
        settings = replace(settings, static_offset=ofit.offset)
    return ModelErrorFit(settings, pfit, ofit)


__all__ = [
    "HELDOUT_GAIN",
    "Level",
    "ModelErrorFit",
    "OffsetFit",
    "PayloadFit",
    "identify_model_error",
    "identify_payload",
    "identify_static_offset",
]
