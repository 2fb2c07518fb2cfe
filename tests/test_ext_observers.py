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

NEW = ("filtered-dynamics",)


def _hold(panda, tau_ext: np.ndarray, dt: float = 1e-3) -> Recording:
    """Perfectly stiff hold at Q_READY: q constant, dq = 0, tau_m = g - tau_ext (eq. 5)."""
    n = tau_ext.shape[0]
    q = np.tile(np.asarray(Q_READY), (n, 1))
    t_ns = (np.arange(n) * dt * 1e9).round().astype(np.int64)
    signals = {"q": q, "dq": np.zeros_like(q), "tau_m": panda.gravity(q) - tau_ext}
    return Recording(t_ns=t_ns, signals=signals, joint_names=panda.joint_names)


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


def test_filtered_dynamics_follows_its_filter_while_moving(panda):
    rec, tau_ext = _simulate(panda)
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
    key = {"filtered-dynamics": "filtered_dynamics_cutoff"}[name]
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
