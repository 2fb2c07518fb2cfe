"""The momentum observer's defining property, eqs. 47-48, on an independent joint-space simulation.

The log here comes from a small self-contained integration (external torque applied in joint
space), not from collide.simulate, so the observer and the simulator check each other.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import lfilter

from collide.errors import MonitorError
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.base import first_order_filter, first_order_observer
from collide.signals import Recording

Q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])


def _tau_ext(t: float) -> np.ndarray:
    """A smooth 0.2 s push on joints 1-4 (what a contact on link 4 produces), Nm."""
    s = np.clip((t - 0.3) / 0.2, 0.0, 1.0)
    bump = np.sin(np.pi * s) ** 2
    return bump * np.array([4.0, -8.0, 3.0, 6.0, 0.0, 0.0, 0.0])


def _simulate(panda, duration=0.8, h=1e-4, log_every=10, moving=True):
    """PD + gravity along a smooth swing, semi-implicit Euler at h; returns a 1 kHz Recording and tau_ext."""
    m, d = panda.model, panda.data
    kp = np.array([600, 600, 600, 600, 250, 150, 50.0])
    kd = np.array([50, 50, 50, 50, 15, 12, 5.0])
    q, dq = Q0.copy(), np.zeros(7)
    t_log, Q, DQ, TAU, TEXT = [], [], [], [], []
    steps = int(round(duration / h))
    for k in range(steps + 1):
        t = k * h
        w = 2 * np.pi * 0.8 if moving else 0.0  # starts at rest: qd = q0 + 0.3 (1 - cos wt)
        qd = Q0 + 0.3 * (1 - np.cos(w * t))
        dqd = 0.3 * w * np.sin(w * t) * np.ones(7)
        tau_m = kp * (qd - q) + kd * (dqd - dq) + pin.computeGeneralizedGravity(m, d, q)
        tau_e = _tau_ext(t)
        if k % log_every == 0:
            t_log.append(t); Q.append(q.copy()); DQ.append(dq.copy()); TAU.append(tau_m); TEXT.append(tau_e)  # fmt: skip
        ddq = pin.aba(m, d, q, dq, tau_m + tau_e)
        dq = dq + h * ddq
        q = q + h * dq
    rec = Recording(
        t_ns=(np.array(t_log) * 1e9).round().astype(np.int64),
        signals={"q": np.array(Q), "dq": np.array(DQ), "tau_m": np.array(TAU)},
        joint_names=panda.joint_names,
    )
    return rec, np.array(TEXT)


@pytest.fixture(scope="module")
def moving_log(panda):
    return _simulate(panda)


@pytest.mark.parametrize("k_o", [25.0, 50.0, 150.0])
def test_residual_is_first_order_filtered_tau_ext(panda, moving_log, k_o):
    rec, tau_ext = moving_log
    r = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o)).residual
    # eq. 48: r_i = k_O / (s + k_O) tau_ext,i, the same exact discretization applied to tau_ext
    a = np.exp(-k_o * rec.dt_s)
    mid = np.vstack([np.zeros((1, 7)), 0.5 * (tau_ext[1:] + tau_ext[:-1])])
    expected = lfilter([1 - a], [1, -a], mid, axis=0)
    peak = np.abs(tau_ext).max(axis=0)
    for i in range(4):
        assert np.abs(r[:, i] - expected[:, i]).max() < 0.03 * peak[i], f"joint {i + 1}"
    # decoupled: joints the torque does not act on stay near zero (eq. 57)
    assert np.abs(r[:, 4:]).max() < 0.03 * peak.max()


def test_residual_near_zero_without_contact(panda):
    rec, _ = _simulate(panda, duration=0.25)  # the push starts at 0.3 s
    r = get_monitor("momentum").run(rec, panda, MonitorSettings()).residual
    assert np.abs(r).max() < 0.05


def test_observer_is_stable_for_any_gain_step():
    """A torque step through the discretized observer settles to the step for k_O dt up to 50."""
    n = 400
    u = np.zeros((n, 1))
    for k_o, dt in ((50.0, 1e-3), (50.0, 5e-3), (5000.0, 1e-2)):
        p = np.zeros((n, 1))
        p[200:, 0] = np.arange(n - 200) * dt * 2.0  # dp/dt = 2 from sample 200: tau_ext = 2
        r = first_order_observer(p, u, dt, k_o)
        assert np.all(np.isfinite(r)) and np.abs(r).max() <= 2.0 + 1e-9
        # after one sample the response is 1 - exp(-k_O dt) of the step (eq. 48, exact)
        assert r[201, 0] == pytest.approx(2.0 * (1 - np.exp(-k_o * dt)), rel=1e-9)
        assert r[-1, 0] == pytest.approx(2.0, rel=1e-3)


@pytest.mark.parametrize("a", [0.0, 0.5, np.exp(-0.05), np.exp(-5e-4), np.exp(-5.0)])
@pytest.mark.parametrize("n", [1, 7, 1000, 20011])
def test_vectorised_first_order_filter_equals_lfilter(a, n):
    x = np.random.default_rng(n).normal(size=(n, 3))
    y = first_order_filter(x, a)
    assert np.allclose(y, lfilter([1 - a], [1, -a], x, axis=0), rtol=1e-9, atol=1e-12)
    # in a buffer and in place (isolate.baseline filters in its buffers): the same bits
    buf = x.copy()
    assert np.array_equal(first_order_filter(x, a, out=np.empty_like(x)), y)
    assert np.array_equal(first_order_filter(buf, a, out=buf), y)


def test_first_order_filter_over_segments_and_in_any_buffer():
    """Past FILTER_SEGMENT samples (the blocks' starts carried across segments), with (N, 2, 2) samples
    and into a buffer that is not C-contiguous: lfilter's values, and the same bits everywhere."""
    from collide import recursion

    x = np.random.default_rng(9).normal(size=(recursion.FILTER_SEGMENT * 2 + 999, 2, 2))
    a = np.exp(-0.05)
    y = first_order_filter(x, a)
    assert np.allclose(y, lfilter([1 - a], [1, -a], x, axis=0), rtol=1e-9, atol=1e-12)
    buf = np.asfortranarray(np.empty_like(x))
    assert first_order_filter(x, a, out=buf) is buf and np.array_equal(buf, y)
    assert np.array_equal(first_order_filter(x[:, 0], a), y[:, 0])


def test_per_joint_gains_filter_each_joint_with_its_own_k_o(panda, moving_log):
    """eq. 55's k_O,i: r_i = k_O,i / (s + k_O,i) tau_ext,i, each joint as with that gain for all."""
    rec, _ = moving_log
    gains = (25.0, 25.0, 50.0, 150.0, 100.0, 100.0, 100.0)
    r = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=25.0, k_o_joints=gains)).residual
    for k_o in set(gains):
        same = get_monitor("momentum").run(rec, panda, MonitorSettings(k_o=k_o)).residual
        cols = [i for i, g in enumerate(gains) if g == k_o]
        assert np.abs(r[:, cols] - same[:, cols]).max() < 1e-12
    # streamed in time chunks (monitors.base.run_monitor), the per-joint poles carry across
    from collide.monitors.base import run_monitor

    settings = MonitorSettings(k_o=25.0, k_o_joints=gains)
    streamed = run_monitor(get_monitor("momentum"), rec, panda, settings, chunk_samples=123).residual
    assert np.abs(streamed - r).max() < 1e-9
    with pytest.raises(MonitorError, match="7 joints"):
        get_monitor("momentum").run(rec, panda, MonitorSettings(k_o_joints=(50.0, 50.0)))
