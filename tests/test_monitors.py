"""Every monitor of Tables I and II against its defining property, on logs with ground truth.

Two kinds of logs: simulated ones from collide.simulate (Cartesian contacts on link meshes,
ground-truth tau_ext = J_c^T f), and small joint-space integrations built here (an external
torque applied directly in joint space, so the same tau_ext can be applied at two
configurations, Fig. 6), and exactly constructed logs (a perfectly stiff hold, q = q_d).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm
from scipy.signal import lfilter

from collide.monitors import MONITORS, MonitorSettings, get_monitor
from collide.monitors.momentum import BETA_METHODS
from collide.monitors.velocity import linear_recursion
from collide.signals import Recording
from collide.simulate import Q_READY, ContactSpec, Effects, Scenario, Trajectory, simulate

NO_ISOLATION = {"energy", "abs-torque", "torque-change", "motor-friction"}


def filtered(x: np.ndarray, dt: float, k_o: float) -> np.ndarray:
    """k_O / (s + k_O) x with the observers' discretization (interval mean, exact decay), eq. 48."""
    a = np.exp(-k_o * dt)
    mid = np.vstack([np.zeros((1, x.shape[1])), 0.5 * (x[1:] + x[:-1])])
    return lfilter([1 - a], [1, -a], mid, axis=0)


def _rec(t: np.ndarray, names: tuple[str, ...], **signals: np.ndarray) -> Recording:
    return Recording(t_ns=(t * 1e9).round().astype(np.int64), signals=signals, joint_names=names)


# ---- simulated logs (collide.simulate), small and shared per module ----

TURN_J1 = Trajectory(kind="quintic", q0=Q_READY, q1=(0.9,) + tuple(Q_READY[1:]), t0_s=0.1, T_s=1.1)
MOVE = Trajectory(kind="quintic", q0=Q_READY, q1=(0.5, -0.2, 0.3, -2.0, 0.2, 1.9, 0.5), t0_s=0.1, T_s=1.1)


def _push(direction=None, t=0.35, d=0.6, force=40.0, link=4, point=(-0.08, 0.0, 0.0)) -> ContactSpec:
    """A push at a fixed point of the link (snapped to its mesh), so the tests do not depend on
    how the simulator picks points."""
    return ContactSpec(link=link, peak_force_n=force, t_start_s=t, duration_s=d, direction_world=direction, point=point)


@pytest.fixture(scope="module")
def rigid_push():
    """Rigid, ideal, all joints moving; 30 N ramp-hold-release push on link 4 over 0.35-0.95 s."""
    return simulate(Scenario(name="rigid-push", duration_s=1.3, trajectory=MOVE, contacts=(_push(),))).recording


@pytest.fixture(scope="module")
def rigid_free():
    """The same motion without contact: the reference run of the torque tube."""
    return simulate(Scenario(name="rigid-free", duration_s=1.3, trajectory=MOVE)).recording


@pytest.fixture(scope="module")
def flexible_push():
    """Flexible joints, ideal: every signal of Table II (q, dq, theta, dtheta, tau_J, tau_m, q_d)."""
    return simulate(
        Scenario(name="flex-push", flexible=True, duration_s=1.3, trajectory=MOVE, contacts=(_push(),))
    ).recording


# ---- the registry: every monitor, the same checks ----


@pytest.mark.parametrize("name", sorted(MONITORS))
def test_monitor_skips_cleanly_without_its_signals(name, panda):
    t = np.arange(50) * 1e-3
    rec = _rec(t, panda.joint_names, q=np.zeros((50, 7)))  # positions only
    reason = get_monitor(name).missing(rec, MonitorSettings())
    assert isinstance(reason, str) and reason and "\n" not in reason
    empty = _rec(t, panda.joint_names)
    assert get_monitor(name).missing(empty, MonitorSettings())


@pytest.mark.parametrize("name", sorted(MONITORS))
def test_monitor_runs_on_a_full_flexible_log(name, panda, flexible_push, rigid_free):
    rec = flexible_push
    settings = MonitorSettings(reference_runs=(flexible_push,))
    monitor = get_monitor(name)
    assert monitor.missing(rec, settings) is None
    res = monitor.run(rec, panda, settings)
    width = 1 if name == "energy" else 7
    assert res.residual.shape == (rec.n_samples, width)
    assert np.all(np.isfinite(res.residual))
    assert res.isolates == (name not in NO_ISOLATION)
    assert res.per_joint == (name != "energy")


@pytest.mark.parametrize("variant", ["highpass", "difference", "bandpass"])
@pytest.mark.parametrize("name", sorted(MONITORS))
def test_monitor_variants_run_or_skip_with_a_reason(name, variant, panda, flexible_push):
    """Every monitor either supports a variant (eqs. 55, 56) or says so in missing(); no crash."""
    rec = flexible_push
    settings = MonitorSettings(variant=variant, reference_runs=(flexible_push,))
    monitor = get_monitor(name)
    reason = monitor.missing(rec, settings)
    if reason is not None:
        assert variant in reason and "\n" not in reason
        return
    res = monitor.run(rec, panda, settings)
    assert np.all(np.isfinite(res.residual))
    if name in ("momentum", "link-momentum", "velocity", "total-momentum", "energy"):
        cite = {"highpass": "eq. 55", "difference": "eq. 56", "bandpass": "Section IV-A"}[variant]
        assert any(cite in n for n in res.notes)
    if variant == "highpass" and "residual" in res.extras:  # mu' = T_O d(r)/dt, eq. 55
        r = res.extras["residual"]
        assert np.allclose(res.residual[1:], np.diff(r, axis=0) / (50.0 * rec.dt_s))


ESTIMATORS = ("velocity", "direct", "link-momentum", "total-momentum")  # rigid momentum: tau_m misses B ddtheta


@pytest.mark.parametrize("name", ESTIMATORS)
def test_estimators_follow_tau_ext_on_an_ideal_flexible_log(name, panda, flexible_push):
    """Each tau_ext estimator ends up at tau_ext while a push is held (ideal log, no friction)."""
    rec = flexible_push
    r = get_monitor(name).run(rec, panda, MonitorSettings()).residual
    truth = rec.ground_truth.tau_ext
    hold = (rec.t_s > 0.6) & (rec.t_s < 0.75)  # the ramp ends at 0.5 s; 5 time constants later
    peak = np.abs(truth).max()
    # the velocity observer's slowest mode is k_O lambda_min(M^-1) ~ 50 * 0.35 = 17 1/s here (eq. 41):
    # it lags a tau_ext that keeps changing as the arm moves under the push
    tol = 0.10 if name == "velocity" else 0.05
    assert np.abs(r[hold] - truth[hold]).max() < tol * peak


# ---- momentum: beta methods of Section III-F ----


def test_beta_methods_agree(panda, rigid_push):
    rec = rigid_push
    q, dq, dt = rec["q"], rec["dq"], rec.dt_s
    exact = BETA_METHODS["coriolis"](panda, q, dq, dt)
    assert np.abs(BETA_METHODS["rnea"](panda, q, dq, dt) - exact).max() < 1e-6
    # method 1: Mdot by a backward difference of M along the log, O(dt)
    assert np.abs(BETA_METHODS["ne-fd"](panda, q, dq, dt) - exact).max() < 0.02
    truth = filtered(rec.ground_truth.tau_ext, dt, 50.0)
    peak = np.abs(rec.ground_truth.tau_ext).max()
    for method in BETA_METHODS:
        r = get_monitor("momentum").run(rec, panda, MonitorSettings(beta_method=method)).residual
        assert np.abs(r - truth).max() < 0.02 * peak, method  # eq. 48 with every beta


# ---- velocity observer: eq. 41, Fig. 6 ----

Q01 = np.zeros(7)
Q02 = np.array([0.0, 1.3, 0.0, 1.3, 0.0, 1.0, 0.0])


def _held_joint_space(panda, q0, tau_ext_fn, duration=0.15, h=1e-4):
    """A stiff PD + gravity hold at q0, semi-implicit Euler at h, tau_ext applied in joint space; logged every step."""
    m, d = panda.model, panda.data
    kp = np.array([3000, 3000, 3000, 3000, 1000, 500, 200.0])
    kd = np.array([60, 60, 60, 60, 20, 10, 4.0])
    q, dq = q0.copy(), np.zeros(7)
    n = int(round(duration / h)) + 1
    Q, DQ, TAU, TEXT = (np.zeros((n, 7)) for _ in range(4))
    for k in range(n):
        tau_m = kp * (q0 - q) - kd * dq + pin.computeGeneralizedGravity(m, d, q)
        tau_e = tau_ext_fn(k * h)
        Q[k], DQ[k], TAU[k], TEXT[k] = q, dq, tau_m, tau_e
        dq = dq + h * pin.aba(m, d, q, dq, tau_m + tau_e)
        q = q + h * dq
    return _rec(np.arange(n) * h, panda.joint_names, q=Q, dq=DQ, tau_m=TAU), TEXT


def _step_joint3(t: float) -> np.ndarray:
    """Fig. 6: tau_ext,3 = 10 Nm for 10 ms <= t <= 80 ms."""
    out = np.zeros(7)
    out[2] = 10.0 if 0.01 <= t <= 0.08 else 0.0
    return out


def test_velocity_observer_response_depends_on_configuration(panda):
    k_o = 15.0  # the survey's Fig. 6 gain for the velocity observer
    mus, moms = [], []
    for q0 in (Q01, Q02):
        rec, text = _held_joint_space(panda, q0, _step_joint3)
        mus.append(get_monitor("velocity").run(rec, panda, MonitorSettings(k_o=k_o)).residual)
        moms.append(get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o)).residual)
        # eq. 41 with M frozen at q0 (the stiff hold barely moves): r = (I - exp(-K_O M^-1 t)) tau_ext
        t = rec.t_s
        a = k_o * np.linalg.inv(pin.crba(panda.model, panda.data, q0))
        a = np.triu(a) + np.triu(a, 1).T
        on = (t >= 0.01) & (t <= 0.08)
        expected = np.array([(np.eye(7) - expm(-a * (tk - 0.01))) @ text[i] for i, tk in enumerate(t) if on[i]])
        assert np.abs(mus[-1][on] - expected).max() < 0.05 * 10.0
    # the same tau_ext at two configurations: different velocity-observer transients ...
    assert np.abs(mus[0][:, 2] - mus[1][:, 2]).max() > 0.2 * 10.0
    # ... and coupling into other joints, while the momentum observer is decoupled and identical
    assert np.abs(np.delete(mus[1], 2, axis=1)).max() > 0.5
    assert np.abs(moms[0] - moms[1]).max() < 0.02 * 10.0
    assert np.abs(np.delete(moms[1], 2, axis=1)).max() < 0.02 * 10.0


def test_velocity_observer_stable_where_explicit_euler_diverges(panda):
    """k_O dt lambda_max(M^-1) >> 2 (explicit Euler unstable): the exact discretization settles."""
    t = np.arange(400) * 5e-3  # a 200 Hz log
    q = np.tile(Q_READY, (400, 1))
    tau_ext = np.zeros((400, 7))
    tau_ext[100:] = [1.0, -2.0, 1.5, 3.0, 0.5, -0.5, 0.2]
    g = panda.gravity(q)
    rec = _rec(t, panda.joint_names, q=q, dq=np.zeros_like(q), tau_m=g - tau_ext)  # stiff hold
    lam_max = np.linalg.eigvalsh(np.linalg.inv(panda.mass_matrices(q[:1])[0])).max()
    assert 500.0 * 5e-3 * lam_max > 100
    r = get_monitor("velocity").run(rec, panda, MonitorSettings(k_o=500.0)).residual
    assert np.all(np.isfinite(r))
    assert np.abs(r[-1] - tau_ext[-1]).max() < 1e-6


def test_linear_recursion_matches_a_loop():
    rng = np.random.default_rng(1)
    e = rng.uniform(-0.5, 0.5, (37, 3, 3))
    b = rng.normal(size=(37, 3))
    r, ref = linear_recursion(e, b), np.zeros((37, 3))
    prev = np.zeros(3)
    for k in range(37):
        prev = (e[k] @ prev if k else 0.0) + b[k]
        ref[k] = prev
    assert np.allclose(r, ref, atol=1e-12)


# ---- energy observer: eqs. 26-30 ----


def test_energy_is_blind_at_rest_while_momentum_sees(panda):
    """A perfectly stiff hold (dq = 0, tau_m = g - tau_ext): eq. 27 drives r by dq^T tau_ext = 0."""
    n = 600
    t = np.arange(n) * 1e-3
    q = np.tile(Q_READY, (n, 1))
    tau_ext = np.zeros((n, 7))
    tau_ext[200:] = [2.0, -6.0, 1.0, 4.0, 0.5, 0.3, 0.1]
    rec = _rec(t, panda.joint_names, q=q, dq=np.zeros_like(q), tau_m=panda.gravity(q) - tau_ext)
    for form in ("total", "kinetic"):
        e = get_monitor("energy").run(rec, panda, MonitorSettings(options={"energy_form": form})).residual
        assert np.abs(e).max() < 1e-9
    r = get_monitor("momentum").run(rec, panda, MonitorSettings()).residual
    assert np.abs(r[-1] - tau_ext[-1]).max() < 1e-3


SIDE = (0.0, -0.08, 0.0)  # a point on link 4 away from joint 1's axis, so the turn moves it


@pytest.fixture(scope="module")
def turning_pushes():
    """Joint 1 turns; 30 N on link 4 downward (orthogonal to V_c, eq. 30) or against the motion."""
    ortho = simulate(
        Scenario(name="orthogonal", duration_s=1.3, trajectory=TURN_J1, contacts=(_push((0.0, 0.0, -1.0), point=SIDE),))
    ).recording
    p = np.asarray(ortho.ground_truth.contacts[0].point_world_m)
    against = -np.array([-p[1], p[0], 0.0]) / np.hypot(p[0], p[1])  # minus the tangent of joint 1's turn
    opposed = simulate(
        Scenario(name="against", duration_s=1.3, trajectory=TURN_J1, contacts=(_push(tuple(against), point=SIDE),))
    ).recording
    return ortho, opposed


def test_energy_blind_to_force_orthogonal_to_velocity(panda, turning_pushes):
    ortho, opposed = turning_pushes
    s = MonitorSettings()
    e_ortho = np.abs(get_monitor("energy").run(ortho, panda, s).residual).max()
    e_opp = np.abs(get_monitor("energy").run(opposed, panda, s).residual).max()
    assert e_opp > 1.0  # W: detects a force against the motion
    assert e_ortho < 0.15 * e_opp  # what remains is the power of the push's own deflection
    for rec in (ortho, opposed):  # the momentum observer sees both (eq. 47)
        r = get_monitor("momentum").run(rec, panda, s).residual
        assert np.abs(r).max() > 0.9 * np.abs(rec.ground_truth.tau_ext).max()


@pytest.mark.parametrize("form", ["total", "kinetic"])
def test_energy_follows_external_power(panda, rigid_push, form):
    """eq. 27: r = k_O / (s + k_O) dq^T tau_ext, in both forms (26) and (28)."""
    rec = rigid_push
    p_ext = np.einsum("ki,ki->k", rec["dq"], rec.ground_truth.tau_ext)[:, None]
    r = get_monitor("energy").run(rec, panda, MonitorSettings(options={"energy_form": form})).residual
    truth = filtered(p_ext, rec.dt_s, 50.0)
    assert np.abs(truth).max() > 0.5
    assert np.abs(r - truth).max() < 0.02 * np.abs(truth).max()


# ---- direct estimation (31) and inverse dynamics (33-34) ----


@pytest.fixture(scope="module")
def realistic_free():
    """Collision-free motion with torque noise, 12 bit, 300 Hz, 1 ms delay and 20-bit encoders."""
    effects = Effects(encoder_increments=2**20, gear_ratio=1.0, torque_noise_nm=0.3, torque_bits=12,
                      filter_hz=300.0, delay_s=1e-3)  # fmt: skip
    return simulate(
        Scenario(duration_s=0.8, trajectory=Trajectory(t0_s=0.0, T_s=0.8), effects=effects), seed=5
    ).recording


def test_direct_is_filtered_as_the_momentum_observer_by_default(panda, realistic_free):
    """Fair comparison: the same causal difference and discretisation give the same residual (noise and all)."""
    rec = realistic_free
    mom = get_monitor("momentum").run(rec, panda, MonitorSettings()).residual
    direct = get_monitor("direct").run(rec, panda, MonitorSettings()).residual
    assert np.abs(direct - mom).max() < 0.02 * np.abs(mom).max()
    # the former filter (central ddq, then the interval mean) smooths direct's noise beyond momentum's
    old = get_monitor("direct").run(rec, panda, MonitorSettings(options={"ddq": "central",
                                                                         "direct_filter": "interval-mean"})).residual  # fmt: skip
    assert np.abs(old - mom).max() > 5 * np.abs(direct - mom).max()


@pytest.mark.parametrize("name", ["direct", "momentum", "inverse-dynamics", "velocity", "energy"])
def test_default_residuals_are_causal(name, panda, realistic_free):
    """A robot computes them online: changing the log after sample k does not change mu up to k."""
    rec = realistic_free
    k = rec.n_samples // 2
    later = {s: v.copy() for s, v in rec.signals.items()}
    for s in later:
        later[s][k + 1 :] += 0.01  # every signal changes after k
    cut = Recording(rec.t_ns, later, rec.joint_names, sources=rec.sources, meta=rec.meta)
    mu = get_monitor(name).run(rec, panda, MonitorSettings()).residual
    mu_cut = get_monitor(name).run(cut, panda, MonitorSettings()).residual
    assert np.array_equal(mu[: k + 1], mu_cut[: k + 1])


def test_differentiated_velocities_are_causal(panda, realistic_free):
    """Without dq (and dq_d, ddq_d) in the log, the differences look back only."""
    rec = realistic_free
    k = rec.n_samples // 2
    bare = {s: v for s, v in rec.signals.items() if s not in ("dq", "dq_d", "ddq_d")}
    later = {s: v.copy() for s, v in bare.items()}
    for s in later:
        later[s][k + 1 :] += 0.01
    for name in ("direct", "inverse-dynamics"):
        a = get_monitor(name).run(Recording(rec.t_ns, bare, rec.joint_names), panda, MonitorSettings()).residual
        b = get_monitor(name).run(Recording(rec.t_ns, later, rec.joint_names), panda, MonitorSettings()).residual
        assert np.array_equal(a[: k + 1], b[: k + 1]), name


def test_direct_estimation_exact_on_noise_free_log(panda, rigid_push):
    rec = rigid_push
    raw = get_monitor("direct").run(rec, panda, MonitorSettings(options={"direct_filter": "none"})).residual
    truth = rec.ground_truth.tau_ext
    assert np.abs(raw - truth).max() < 0.03 * np.abs(truth).max()
    # the default filter k_O/(s+k_O) gives the momentum observer's response (eq. 48)
    filt = get_monitor("direct").run(rec, panda, MonitorSettings()).residual
    assert np.abs(filt - filtered(truth, rec.dt_s, 50.0)).max() < 0.03 * np.abs(truth).max()


def _tracking_log(panda, q_offset: float = 0.0):
    """q = q_d + offset exactly; tau = ID(q, dq, ddq) - tau_ext: what a perfect tracker would log."""
    n = 800
    t = np.arange(n) * 1e-3
    w = 2 * np.pi * 0.7
    q_d = Q_READY + 0.3 * np.sin(w * t)[:, None] * np.ones(7)
    dq_d = 0.3 * w * np.cos(w * t)[:, None] * np.ones(7)
    ddq_d = -0.3 * w**2 * np.sin(w * t)[:, None] * np.ones(7)
    tau_ext = np.zeros((n, 7))
    tau_ext[300:500] = [3.0, -5.0, 2.0, 4.0, 0.0, 0.0, 0.0]
    q = q_d + q_offset
    tau = panda.inverse_dynamics(q, dq_d, ddq_d) - tau_ext
    rec = _rec(t, panda.joint_names, q=q, dq=dq_d, tau_m=tau, q_d=q_d, dq_d=dq_d, ddq_d=ddq_d)
    return rec, tau_ext


def test_inverse_dynamics_right_while_tracking(panda):
    rec, tau_ext = _tracking_log(panda)
    mu = get_monitor("inverse-dynamics").run(rec, panda, MonitorSettings()).residual
    assert np.abs(mu - tau_ext).max() < 1e-9
    # off the desired path (q - q_d = 0.1 rad) the estimate is wrong by the model mismatch (eq. 32)
    off, _ = _tracking_log(panda, q_offset=0.1)
    mu_off = get_monitor("inverse-dynamics").run(off, panda, MonitorSettings()).residual
    assert np.abs(mu_off - tau_ext).max() > 0.5


def test_inverse_dynamics_on_simulated_log_tracks_while_q_near_qd(panda, rigid_push):
    rec = rigid_push
    mu = get_monitor("inverse-dynamics").run(rec, panda, MonitorSettings()).residual
    truth = rec.ground_truth.tau_ext
    err = np.abs(mu - truth).max(axis=1)
    track = np.abs(rec["q"] - rec["q_d"]).max(axis=1)
    peak = np.abs(truth).max()
    before = rec.t_s < 0.3  # no contact yet: q ~ q_d (PD + gravity, no feedforward: 5 mrad lag)
    assert track[before].max() < 0.006 and err[before].max() < 1.0 < 0.2 * peak
    # pushed off the path (|q - q_d| three times larger), eq. 32 fails and so does the estimate
    off = track > 0.015
    assert off.any() and err[off].max() > 2.0 * err[before].max()


def test_difference_variant_is_high_pass(panda):
    """mu'' = tau_ext_invdyn - r ~ s/(s+k_O) tau_ext (eq. 56), exactly while q = q_d."""
    rec, tau_ext = _tracking_log(panda)
    k_o = 50.0
    mu = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o, variant="difference")).residual
    expected = tau_ext - filtered(tau_ext, rec.dt_s, k_o)
    assert np.abs(mu - expected).max() < 0.03 * np.abs(tau_ext).max() + 0.05
    hp = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o, variant="highpass")).residual
    assert np.abs(hp[320:]).max() < np.abs(hp[300:305]).max()  # mu' decays after the step (eq. 55)


# ---- industrial schemes ----


def _stiff_hold(panda, tau_ext: np.ndarray, dt: float = 1e-3) -> Recording:
    """q constant, dq = 0, tau_m = g - tau_ext: every observer sees tau_ext alone."""
    q = np.tile(Q_READY, (tau_ext.shape[0], 1))
    t = np.arange(tau_ext.shape[0]) * dt
    return _rec(t, panda.joint_names, q=q, dq=np.zeros_like(q), tau_m=panda.gravity(q) - tau_ext)


def test_bandpass_variant_tells_an_impact_from_a_slow_push(panda):
    """Section IV-A's filter bank: the same 5 Nm on joint 2 as a 40 ms hit and as a 0.8 s ramp to a hold."""
    n, dt = 2000, 1e-3
    t = np.arange(n) * dt
    hit = np.where((t >= 0.5) & (t <= 0.54), np.sin(np.pi * (t - 0.5) / 0.04), 0.0)
    push = 0.5 * (1 - np.cos(np.pi * np.clip((t - 0.5) / 0.8, 0.0, 1.0)))
    ratios = []
    for profile in (hit, push):
        tau_ext = np.zeros((n, 7))
        tau_ext[:, 1] = 5.0 * profile
        res = get_monitor("momentum").run(_stiff_hold(panda, tau_ext), panda, MonitorSettings(variant="bandpass"))
        r, band, low = res.extras["residual"], res.residual, res.extras["band_low"]
        assert np.abs(band + low - r).max() < 1e-12  # the bank's bands add up to the residual
        assert np.abs(res.extras["band_high"] + r - tau_ext).max() < 0.25  # and with eq. 55's to tau_ext
        ratios.append(np.abs(band[:, 1]).max() / np.abs(r[:, 1]).max())
    assert ratios[0] > 0.7  # the hit passes the band
    assert ratios[1] < 0.25  # the slow push stays below it
    # a higher corner keeps less of the slow push
    tau_ext = np.zeros((n, 7))
    tau_ext[:, 1] = 5.0 * push
    high = MonitorSettings(variant="bandpass", options={"bandpass_hz": 5.0})
    band5 = get_monitor("momentum").run(_stiff_hold(panda, tau_ext), panda, high).residual
    assert np.abs(band5[:, 1]).max() < 0.5 * ratios[1] * 5.0


def test_torque_tube_estimates_tau_ext_from_a_reference_run(panda, rigid_push, rigid_free):
    settings = MonitorSettings(reference_runs=(rigid_free,))
    tube = get_monitor("torque-tube")
    assert "reference" in tube.missing(rigid_push, MonitorSettings())
    mu = tube.run(rigid_push, panda, settings).residual
    before = rigid_push.t_s < 0.34
    assert np.abs(mu[before]).max() < 1e-6  # same trajectory, same controller: identical torques
    truth = rigid_push.ground_truth.tau_ext
    # a coarse estimate (Section V): the PD lets the push move the arm off the reference path
    hold = (rigid_push.t_s > 0.55) & (rigid_push.t_s < 0.75)
    assert np.abs(mu[hold] - truth[hold]).max() < 0.25 * np.abs(truth).max()
    contact = (rigid_push.t_s > 0.35) & (rigid_push.t_s < 0.95)
    assert np.corrcoef(mu[contact].ravel(), truth[contact].ravel())[0, 1] > 0.95


def test_torque_tube_margin_from_several_runs(panda, rigid_push, rigid_free):
    """Two reference runs 0.2 Nm apart: tau_ref is their mean, the tube +-0.1 Nm; excess is outside it."""
    shifted = rigid_free.with_signals(tau_m=rigid_free["tau_m"] + 0.2)
    settings = MonitorSettings(reference_runs=(rigid_free, shifted), options={"tube_signal": "excess"})
    res = get_monitor("torque-tube").run(rigid_push, panda, settings)
    assert np.allclose(res.extras["margin"], 0.1)
    est = res.extras["estimate"]
    assert np.allclose(est[rigid_push.t_s < 0.34], 0.1)  # tau_ref = free + 0.1, tau = free
    expected = np.sign(est) * np.maximum(np.abs(est) - res.extras["margin"], 0.0)
    assert np.array_equal(res.residual, expected) and np.abs(res.residual[rigid_push.t_s < 0.34]).max() < 1e-9


def test_abs_torque_and_torque_change(panda):
    n = 400
    t = np.arange(n) * 1e-3
    tau = np.zeros((n, 7))
    tau[:, 0] = 5.0 * t  # a 5 Nm/s ramp
    rec = _rec(t, panda.joint_names, tau_m=tau)
    assert np.array_equal(get_monitor("abs-torque").run(rec, panda, MonitorSettings()).residual, tau)
    d = get_monitor("torque-change").run(rec, panda, MonitorSettings()).residual
    assert d[-1, 0] == pytest.approx(5.0, rel=1e-3) and np.abs(d[:, 1:]).max() == 0.0


# ---- flexible joints: link vs total momentum, motor friction (Section VI) ----


@pytest.fixture(scope="module")
def flexible_friction():
    """Flexible joints, collision-free move, motor-side Coulomb friction 1 Nm (eq. 17)."""
    return simulate(
        Scenario(
            name="flex-friction", flexible=True, duration_s=1.3, trajectory=MOVE, effects=Effects(motor_friction_nm=1.0)
        )
    ).recording


def test_total_momentum_sees_motor_friction_link_momentum_does_not(panda, flexible_friction):
    rec = flexible_friction
    s = MonitorSettings()
    link = get_monitor("link-momentum").run(rec, panda, s).residual
    total = get_monitor("total-momentum").run(rec, panda, s).residual
    fric = get_monitor("motor-friction").run(rec, panda, s).residual
    moving = (rec.t_s > 0.4) & (rec.t_s < 0.9)
    assert np.abs(link).max() < 0.05  # eq. 67 independent of tau_F,theta
    assert np.abs(total[moving]).min(axis=0).max() > 0.8  # r = -K_O/(s+K_O) tau_F,theta, ~1 Nm
    # motor-side residual estimates tau_F,theta = 1 Nm * tanh(dtheta / v_s), and r_tot = r_link - r_F
    expected = filtered(1.0 * np.tanh(rec["dtheta"] / 0.02), rec.dt_s, 50.0)
    assert np.abs(fric - expected).max() < 0.05
    assert np.abs(total - (link - fric)).max() < 1e-9


def test_flexible_monitors_use_q_hat_without_link_encoders(panda, flexible_push):
    """Without q, the link momentum observer runs on q_hat = theta - K_J^-1 tau_J (eq. 25)."""
    signals = {k: v for k, v in flexible_push.signals.items() if k not in ("q", "dq")}
    rec = Recording(
        flexible_push.t_ns,
        signals,
        flexible_push.joint_names,
        meta=flexible_push.meta,
        ground_truth=flexible_push.ground_truth,
    )
    res = get_monitor("link-momentum").run(rec, panda, MonitorSettings())
    assert any("q_hat" in n for n in res.notes)
    truth = rec.ground_truth.tau_ext
    assert np.abs(res.residual - filtered(truth, rec.dt_s, 50.0)).max() < 0.05 * np.abs(truth).max()
    energy = get_monitor("energy").run(rec, panda, MonitorSettings())
    assert any("tau_J" in n for n in energy.notes)  # Table II: tau_J replaces tau_m


def test_velocity_observer_with_per_joint_gains(panda):
    """K_O = diag(k_i): at a stiff hold r = (I - exp(-K_O M^-1 t)) tau_ext (eq. 41), still exact."""
    n, dt = 300, 1e-3
    tau_ext = np.zeros((n, 7))
    tau_ext[50:] = [1.0, -2.0, 1.5, 3.0, 0.5, -0.5, 0.2]
    rec = _stiff_hold(panda, tau_ext, dt)
    gains = np.array([20.0, 20.0, 40.0, 40.0, 80.0, 80.0, 80.0])
    settings = MonitorSettings(k_o=20.0, k_o_joints=tuple(gains))
    r = get_monitor("velocity").run(rec, panda, settings).residual
    a = np.diag(gains) @ np.linalg.inv(panda.mass_matrices(rec["q"][:1])[0])
    # the step enters between samples 49 and 50 as the interval mean (half of it), then fully
    half = expm(-a * dt)
    expected = np.zeros((n, 7))
    expected[50] = (np.eye(7) - half) @ (0.5 * tau_ext[50])
    for k in range(51, n):
        expected[k] = half @ expected[k - 1] + (np.eye(7) - half) @ tau_ext[k]
    assert np.abs(r - expected).max() < 1e-9
    same = MonitorSettings(k_o=40.0, k_o_joints=(40.0,) * 7)  # equal gains: the scalar observer
    assert np.allclose(get_monitor("velocity").run(rec, panda, same).residual,
                       get_monitor("velocity").run(rec, panda, MonitorSettings(k_o=40.0)).residual, atol=1e-10)  # fmt: skip
    assert "per-joint" in get_monitor("energy").missing(rec, settings)  # scalar: one gain only
