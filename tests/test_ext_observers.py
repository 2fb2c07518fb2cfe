"""The observers of ext_observer (Mamedov & Mikhel 2020) against their defining properties.

Logs with a known tau_ext: a perfectly stiff hold built exactly (q constant, dq = 0,
tau_m = g(q) - tau_ext, so dp/dt = 0 and every observer sees tau_ext alone), and the
independent joint-space simulation of test_observer (PD swing, tau_ext applied in joint space).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import bilinear, lfilter

from collide.monitors import MonitorSettings, get_monitor
from collide.signals import Recording
from collide.simulate import Q_READY
from test_observer import _simulate

NEW = ("disturbance", "filtered-dynamics", "kalman", "sliding-mode")


def _hold(panda, tau_ext: np.ndarray, dt: float = 1e-3) -> Recording:
    """Perfectly stiff hold at Q_READY: q constant, dq = 0, tau_m = g - tau_ext (eq. 5)."""
    n = tau_ext.shape[0]
    q = np.tile(np.asarray(Q_READY), (n, 1))
    t_ns = (np.arange(n) * dt * 1e9).round().astype(np.int64)
    signals = {"q": q, "dq": np.zeros_like(q), "tau_m": panda.gravity(q) - tau_ext}
    return Recording(t_ns=t_ns, signals=signals, joint_names=panda.joint_names)


@pytest.fixture(scope="module")
def moving(panda):
    """test_observer's PD swing with a 0.2 s push on joints 1-4 (0.3-0.5 s), 1 kHz, and its tau_ext."""
    return _simulate(panda)


def _burst(n: int, dt: float, t0: float = 0.1, width: float = 0.2) -> np.ndarray:
    """A smooth sin^2 burst of tau_ext on every joint (different amplitudes), (n, 7)."""
    t = np.arange(n) * dt
    s = np.clip((t - t0) / width, 0.0, 1.0)
    return (np.sin(np.pi * s) ** 2)[:, None] * np.array([3.0, -6.0, 2.0, 5.0, 1.0, -1.5, 0.5])


def _tustin_low_pass(x: np.ndarray, w: float, dt: float) -> np.ndarray:
    """w / (s + w) x, bilinear with the corner prewarped to w, from rest."""
    w_c = 2.0 / dt * np.tan(w * dt / 2.0)
    b, a = bilinear([w_c], [1.0, w_c], fs=1.0 / dt)
    return lfilter(b, a, x, axis=0)


# ---- filtered dynamics: its filter's response ----


@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_filtered_dynamics_is_its_tustin_low_pass_at_rest(panda, dt):
    n = int(0.5 / dt)
    tau_ext = _burst(n, dt)
    w = 40.0
    rec = _hold(panda, tau_ext, dt)
    r = get_monitor("filtered-dynamics").run(rec, panda, MonitorSettings(options={"filtered_dynamics_cutoff": w}))
    # the estimate is exactly the bilinear w / (s + w) of tau_ext (module docstring)
    assert np.abs(r.residual - _tustin_low_pass(tau_ext, w, dt)).max() < 1e-9
    # and that filter's corner: |H(e^{j w dt})| = 1/sqrt(2) at w (prewarped)
    b, a = bilinear([2 / dt * np.tan(w * dt / 2)], [1.0, 2 / dt * np.tan(w * dt / 2)], fs=1 / dt)
    z = np.exp(1j * w * dt)
    assert abs(np.polyval(b, z) / np.polyval(a, z)) == pytest.approx(2**-0.5, rel=1e-9)


def test_filtered_dynamics_follows_its_filter_while_moving(panda, moving):
    rec, tau_ext = moving
    for w in (25.0, 50.0):
        settings = MonitorSettings(k_o=w)  # the default cutoff is K_O
        r = get_monitor("filtered-dynamics").run(rec, panda, settings).residual
        expected = _tustin_low_pass(tau_ext, w, rec.dt_s)
        peak = np.abs(tau_ext).max()
        assert np.abs(r - expected).max() < 0.03 * peak
        # the same continuous filter as the momentum observer's (eq. 48), another discretization
        mom = get_monitor("momentum").run(rec, panda, settings).residual
        assert np.abs(r - mom).max() < 0.03 * peak


# ---- every new observer ----


@pytest.mark.parametrize("name", NEW)
def test_bad_option_is_a_one_line_error(panda, name):
    from collide.errors import MonitorError

    rec = _hold(panda, np.zeros((50, 7)))
    key = {
        "disturbance": "disturbance_gain",
        "filtered-dynamics": "filtered_dynamics_cutoff",
        "kalman": "kalman_q",
        "sliding-mode": "sliding_s1",
    }[name]
    for bad in ("-1", "fast", "1,2"):
        with pytest.raises(MonitorError, match=key):
            get_monitor(name).run(rec, panda, MonitorSettings(options={key: bad}))


@pytest.mark.parametrize("name", NEW)
def test_defaults_find_the_link6_hit_and_nothing_on_free_motion(panda, name):
    from collide.analysis import run_analysis
    from collide.io.read import read_log

    samples = Path(__file__).resolve().parents[1] / "sample_logs"
    hit = read_log(samples / "hit-link6.mcap", joint_names=panda.joint_names)
    rep = run_analysis(hit, panda, [name], MonitorSettings(), isolate_contacts=False).monitors[0]
    assert rep.score is not None and rep.score.detected == 1 and rep.score.false == 0
    assert [e.event.link_index for e in rep.events] == [6]  # 25 N half-sine on link 6, 1.20-1.24 s
    free = read_log(samples / "free-motion.mcap", joint_names=panda.joint_names)
    assert run_analysis(free, panda, [name], MonitorSettings(), isolate_contacts=False).monitors[0].events == ()


# ---- sliding mode: finite-time convergence, chattering bound ----

STA = {"sliding_s2": 0.0, "sliding_t2": 0.0, "sliding_boundary": 0.0}  # the pure super-twisting law, sign(e)


def _step(n: int, dt: float, t0: float = 0.05) -> np.ndarray:
    t = np.arange(n)[:, None] * dt
    return np.where(t >= t0, np.array([1.0, -2.0, 1.5, 2.0, 0.5, -0.5, 0.3]), 0.0)


def _reach(err: np.ndarray, dt: float, floor: float, t0: float = 0.05) -> float:
    """Time from t0 after which err stays within floor on every joint."""
    outside = np.flatnonzero((err > floor).any(axis=1))
    return float(outside[-1] * dt - t0)


@pytest.mark.parametrize("s_1", [20.0, 50.0])
def test_sliding_mode_converges_in_finite_time_to_its_chattering_bound(panda, s_1):
    """A 2 Nm step at rest: sigma reaches tau_ext within S_1 T_s (the chattering of the Euler
    step, |sigma_k+1 - sigma_k| = S_1 T_s on the sliding set) at about the same time whatever T_s:
    finite-time, where a linear observer's time to a floor ~ T_s grows like ln(1 / T_s)."""
    reach, linear = [], []
    for dt in (1e-3, 2.5e-4):
        n = int(1.0 / dt)
        tau_ext = _step(n, dt)
        rec = _hold(panda, tau_ext, dt)
        r = get_monitor("sliding-mode").run(rec, panda, MonitorSettings(options={**STA, "sliding_s1": s_1}))
        err = np.abs(r.residual - tau_ext)
        t = np.arange(n) * dt
        assert err[t > 0.5].max() <= s_1 * dt * (1 + 1e-6)  # the chattering bound
        reach.append(_reach(err, dt, 3 * s_1 * dt))
        k_o = 3.0 / reach[0]  # a first-order observer about as fast
        mom = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o)).residual
        linear.append(_reach(np.abs(mom - tau_ext), dt, 3 * s_1 * dt))
    assert reach[0] < 2.0 / np.sqrt(s_1)  # converged well inside the log
    assert abs(reach[1] - reach[0]) < 0.25 * reach[0]  # about the same convergence time at 4x the rate
    assert linear[1] - linear[0] > 0.25 * linear[0]  # the exponential approach takes ln(4)/K_O longer


# ---- Kalman filter: steady state vs the first-order observer, its Riccati recursion, Butterworth ----


def _riccati_gain(q: float, r: float, dt: float, steps: int = 20000) -> float:
    """The scalar Kalman recursion of the momentum alone run from P = 0 until it settles."""
    q_d, r_d, p = q * dt, r / dt, 0.0
    for _ in range(steps):
        p = p * r_d / (p + r_d) + q_d
    return p / (p + r_d)


@pytest.mark.parametrize("k_o", [25.0, 50.0])
def test_kalman_white_steady_state_is_the_momentum_observer(panda, moving, k_o):
    rec, _ = moving
    q, r = k_o**2 * 3.0, 3.0  # noise ratio q / r = K_O^2
    opts = {"kalman_model": "white", "kalman_q": q, "kalman_r": r}
    kal = get_monitor("kalman").run(rec, panda, MonitorSettings(options=opts)).residual
    gain = _riccati_gain(q, r, rec.dt_s)
    k_match = -np.log(1.0 - gain) / rec.dt_s  # exp(-K_O T_s) = 1 - K
    assert k_match == pytest.approx(np.sqrt(q / r), rel=0.01)
    mom = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_match)).residual
    assert np.abs(kal - mom).max() < 1e-9


def _kalman_loop(p: np.ndarray, u: np.ndarray, dt: float, q: float, r: float) -> np.ndarray:
    """ext_observer's KalmanFilter::step on x = (p, d) per joint, P_0 = 0, x_0 = (p_0, 0), time-varying gain.

    The prediction takes the interval's mean u, as the monitor does."""
    a = np.array([[1.0, dt], [0.0, 1.0]])
    qd = np.array([[q * dt**3 / 3, q * dt**2 / 2], [q * dt**2 / 2, q * dt]])
    out = np.zeros_like(p)
    for j in range(p.shape[1]):
        x, cov = np.array([p[0, j], 0.0]), np.zeros((2, 2))
        for k in range(1, p.shape[0]):
            x = a @ x + np.array([dt * 0.5 * (u[k, j] + u[k - 1, j]), 0.0])
            cov = a @ cov @ a.T + qd
            gain = cov[:, 0] / (cov[0, 0] + r / dt)
            x = x + gain * (p[k, j] - x[0])
            cov = cov - np.outer(gain, cov[0])
            out[k, j] = x[1]
    return out


def test_kalman_random_walk_is_its_riccati_recursion_after_the_transient(panda, moving):
    from collide.monitors.extobs import momentum_inputs

    rec, _ = moving
    rec = Recording(
        t_ns=rec.t_ns,
        signals={**rec.signals, "tau_m": rec["tau_m"] - 2.0},  # a constant 2 Nm tau_ext from the first sample on
        joint_names=rec.joint_names,
    )
    k_o = 50.0
    kal = get_monitor("kalman").run(rec, panda, MonitorSettings(k_o=k_o)).residual
    p, u, _, _ = momentum_inputs(rec, panda, MonitorSettings())
    ref = _kalman_loop(p, u, rec.dt_s, q=k_o**4, r=1.0)  # the defaults: r = 1, q = K_O^4 r
    t = rec.t_s
    assert np.abs(kal - ref)[t < 0.05].max() > 0.1  # P_0 = 0 starts with a smaller gain ...
    assert np.abs(kal - ref)[t > 0.3].max() < 1e-3  # ... that reaches the steady state


def test_kalman_random_walk_is_a_butterworth_at_its_noise_ratio(panda):
    from scipy.signal import lsim

    dt, n = 1e-3, 1000
    tau_ext = _step(n, dt)
    q, r = 40.0**4 * 0.5, 0.5  # w = (q / r)^(1/4) = 40 rad/s
    opts = {"kalman_q": q, "kalman_r": r}
    kal = get_monitor("kalman").run(_hold(panda, tau_ext, dt), panda, MonitorSettings(options=opts)).residual
    w = (q / r) ** 0.25
    t = np.arange(n) * dt
    system = ([w**2], [1.0, np.sqrt(2.0) * w, w**2])
    expected = np.column_stack([lsim(system, tau_ext[:, j], t)[1] for j in range(7)])
    assert np.abs(kal - expected).max() < 0.03 * np.abs(tau_ext).max()
    assert np.abs(kal[-1] - tau_ext[-1]).max() < 1e-6  # no steady-state error to a constant tau_ext


# ---- disturbance observer: tau_ext low-passed by its Q-filter ----


def test_disturbance_observer_is_its_q_filter_at_rest(panda):
    from scipy.linalg import expm

    dt, n = 1e-3, 600
    tau_ext = _step(n, dt)
    rec = _hold(panda, tau_ext, dt)
    m_inv = np.linalg.inv(panda.mass_matrices(rec["q"][:1])[0])
    ks = np.arange(n) - int(round(0.05 / dt))  # samples since the step
    for y in (2.0, 50.0):
        d = get_monitor("disturbance").run(rec, panda, MonitorSettings(options={"disturbance_gain": y})).residual
        big_l = y * m_inv  # L = Y M^-1
        e = np.linalg.inv(np.eye(7) + dt * big_l)  # the implicit-Euler Q-filter's step: d_k = E d_k-1 + (I - E) tau_ext
        exact = [(np.eye(7) - np.linalg.matrix_power(e, k + 1)) @ tau_ext[-1] if k >= 0 else np.zeros(7) for k in ks]
        assert np.abs(d - np.array(exact)).max() < 1e-9
        if y == 2.0:  # L T_s small: the continuous Q(s) = (sI + L)^-1 L, step response (I - exp(-L t)) tau_ext
            cont = [(np.eye(7) - expm(-big_l * k * dt)) @ tau_ext[-1] if k >= 0 else np.zeros(7) for k in ks]
            assert np.abs(d - np.array(cont)).max() < 0.05 * np.abs(tau_ext).max()
        else:  # a low-pass with unit DC gain: it settles on tau_ext
            assert np.abs(d[-1] - tau_ext[-1]).max() < 1e-3


def test_disturbance_observer_is_the_velocity_observers_filter_while_moving(panda, moving):
    """Y = K_O I gives dd/dt = K_O M^-1 (tau_ext - d), eq. 41; only the discretizations differ."""
    rec, tau_ext = moving
    for k_o in (25.0, 50.0):
        d = get_monitor("disturbance").run(rec, panda, MonitorSettings(k_o=k_o)).residual
        v = get_monitor("velocity").run(rec, panda, MonitorSettings(k_o=k_o)).residual
        assert np.abs(d - v).max() < 0.03 * np.abs(tau_ext).max()


def test_kalman_gain_by_doubling_is_the_dare_solution():
    from scipy.linalg import solve_discrete_are

    from collide.monitors.kalman import random_walk_gain

    dt, q, r, q_p = 1e-3, np.array([50.0**4, 20.0**4]), np.array([1.0, 0.3]), np.array([0.0, 0.5])
    gains = random_walk_gain(q, r, q_p, dt)
    a, c = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[1.0], [0.0]])
    for j in range(2):
        qd = np.array([[q_p[j] * dt + q[j] * dt**3 / 3, q[j] * dt**2 / 2], [q[j] * dt**2 / 2, q[j] * dt]])
        p = solve_discrete_are(a.T, c, qd, np.array([[r[j] / dt]]))
        np.testing.assert_allclose(gains[j], p[:, 0] / (p[0, 0] + r[j] / dt), rtol=1e-9)


@pytest.mark.parametrize("name", NEW)
def test_streamed_in_time_chunks_equals_the_whole_log(panda, moving, name):
    """The chunk protocol (monitors.base.run_monitor): state carried across chunks, the same residual."""
    from collide.monitors.base import can_stream, run_monitor

    rec, _ = moving
    monitor, settings = get_monitor(name), MonitorSettings()
    assert can_stream(monitor, rec, settings)
    whole = monitor.run(rec, panda, settings).residual
    assert np.abs(whole).max() > 1.0  # not a vacuous comparison
    for chunk in (17, 300):
        streamed = run_monitor(monitor, rec, panda, settings, chunk_samples=chunk).residual
        assert np.abs(streamed - whole).max() < 1e-9, chunk
