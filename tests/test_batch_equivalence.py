"""Batch results against a plain per-sample implementation, to 1e-9, on a short simulated log.

The reference is the obvious code: Pinocchio per sample (crba, computeCoriolisMatrix,
computeGeneralizedGravity, computePotentialEnergy, rnea, scipy's expm) and each observer's
recursion as a Python loop. The log is simulated, written with the real MCAP writer and read
back, so the batch side is exactly what `collide analyze` computes. (tests/test_robot.py checks
p, g and M on random states; this file checks the monitors' own paths on a trajectory.)
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm

from collide import robot as robot_module
from collide.io import read_log
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors import velocity as velocity_module
from collide.monitors.momentum import momentum_and_beta
from collide.simulate import ContactSpec, Scenario, Trajectory, simulate, write_log

TOL = 1e-9
K_O = 50.0


@pytest.fixture(scope="module")
def log(tmp_path_factory, panda):
    """0.6 s at 1 kHz of a rigid Panda moving on sines (up to ~1 rad/s), a 40 N push on link 4."""
    scenario = Scenario(
        name="equivalence",
        duration_s=0.6,
        trajectory=Trajectory(kind="sine", amplitude=0.5, frequency_hz=(1.0, 1.2, 0.8, 1.0, 1.5, 1.3, 1.1), t0_s=0.0),
        contacts=(ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.25, duration_s=0.2),),
    )
    path = tmp_path_factory.mktemp("equiv") / "equiv.mcap"
    write_log(simulate(scenario), path)
    return read_log(path, joint_names=panda.joint_names)


def _per_sample(panda, q, dq):
    """M, p = M dq, beta = g - C^T dq, g, n = C dq + g, U: Pinocchio one sample at a time."""
    m, d = panda.model, panda.data
    out = {k: [] for k in ("M", "p", "beta", "g", "n", "U")}
    for qk, dqk in zip(q, dq):
        mass = pin.crba(m, d, qk)
        mass = np.triu(mass) + np.triu(mass, 1).T
        c = pin.computeCoriolisMatrix(m, d, qk, dqk).copy()
        g = pin.computeGeneralizedGravity(m, d, qk).copy()
        out["M"].append(mass)
        out["p"].append(mass @ dqk)
        out["beta"].append(g - c.T @ dqk)  # eq. 43
        out["g"].append(g)
        out["n"].append(pin.rnea(m, d, qk, dqk, np.zeros_like(qk)).copy())
        out["U"].append(pin.computePotentialEnergy(m, d, qk))
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def exact(log, panda):
    return _per_sample(panda, log["q"], log["dq"])


def _observer_loop(p, u, dt, k_o):
    """r_k = a r_{k-1} + (1 - a) ((p_k - p_{k-1}) / dt - (u_{k-1} + u_k) / 2), r_0 = 0 (eqs. 44-46)."""
    a = math.exp(-k_o * dt)
    r = np.zeros_like(p)
    for k in range(1, p.shape[0]):
        r[k] = a * r[k - 1] + (1 - a) * ((p[k] - p[k - 1]) / dt - 0.5 * (u[k - 1] + u[k]))
    return r


def test_the_log_moves_and_is_hit(log):
    assert log.n_samples == 601 and log.rate_hz == pytest.approx(1000.0)
    assert np.abs(log["dq"]).max() > 0.8  # fast enough that C^T dq matters
    assert np.abs(log.ground_truth.tau_ext).max() > 5.0


@pytest.mark.parametrize("chunk", [None, 97])  # 97: RNEA chunk boundaries inside the log
def test_p_beta_g_match_per_sample(log, panda, exact, monkeypatch, chunk):
    if chunk is not None:
        monkeypatch.setattr(robot_module, "RNEA_CHUNK", chunk)
    q, dq = log["q"], log["dq"]
    p, beta = momentum_and_beta(panda, q, dq, log.dt_s, "rnea")
    assert np.abs(p - exact["p"]).max() < TOL
    assert np.abs(beta - exact["beta"]).max() < TOL
    assert np.abs(panda.momentum(q, dq) - exact["p"]).max() < TOL
    assert np.abs(panda.beta(q, dq) - exact["beta"]).max() < TOL
    assert np.abs(panda.gravity(q) - exact["g"]).max() < TOL
    assert np.abs(panda.mass_matrices(q, chunk=chunk or 20_000) - exact["M"]).max() < TOL
    assert np.abs(exact["beta"] - exact["g"]).max() > 1e-3  # the C^T dq term is really there


def test_momentum_observer_matches_a_python_loop(log, panda, exact):
    r = get_monitor("momentum").run(log, panda, MonitorSettings(k_o=K_O)).residual
    ref = _observer_loop(exact["p"], log["tau_m"] - exact["beta"], log.dt_s, K_O)  # eq. 46
    assert np.abs(r - ref).max() < TOL
    assert np.abs(ref).max() > 5.0  # the hit shows


@pytest.mark.parametrize("form", ["total", "kinetic"])
def test_energy_observer_matches_a_python_loop(log, panda, exact, form):
    dq, tau = log["dq"], log["tau_m"]
    settings = MonitorSettings(k_o=K_O, options={"energy_form": form})
    r = get_monitor("energy").run(log, panda, settings).residual
    kinetic = 0.5 * np.einsum("ki,ki->k", dq, exact["p"])
    if form == "total":  # eq. 26: E = T + U_g, driven by dq^T tau
        energy, power = kinetic + exact["U"], np.einsum("ki,ki->k", dq, tau)
    else:  # eq. 28: T, driven by dq^T (tau - g)
        energy, power = kinetic, np.einsum("ki,ki->k", dq, tau - exact["g"])
    ref = _observer_loop(energy[:, None], power[:, None], log.dt_s, K_O)
    assert r.shape == (log.n_samples, 1)
    assert np.abs(r - ref).max() < TOL
    assert np.abs(ref).max() > 0.1


@pytest.fixture(scope="module")
def velocity_ref(log, exact):
    """r of eq. 38 per interval with scipy's expm (velocity.py docstring): the exact recursion."""
    dq, dt = log["dq"], log.dt_s
    u = log["tau_m"] - exact["n"]
    ref = np.zeros_like(dq)
    for k in range(1, dq.shape[0]):
        m_mid = 0.5 * (exact["M"][k] + exact["M"][k - 1])
        e = expm(-K_O * dt * np.linalg.inv(m_mid))
        d = m_mid @ ((dq[k] - dq[k - 1]) / dt) - 0.5 * (u[k - 1] + u[k])
        ref[k] = e @ ref[k - 1] + (np.eye(7) - e) @ d
    return ref


@pytest.mark.parametrize("chunk", [None, 7, 250])  # chunks of the velocity observer: state carried across
def test_velocity_observer_matches_a_loop_with_expm(log, panda, velocity_ref, monkeypatch, chunk):
    if chunk is not None:
        monkeypatch.setattr(velocity_module, "VELOCITY_CHUNK", chunk)
    r = get_monitor("velocity").run(log, panda, MonitorSettings(k_o=K_O)).residual
    assert np.abs(r - velocity_ref).max() < TOL
    assert np.abs(velocity_ref).max() > 5.0


def test_link_and_total_momentum_share_the_batched_terms(tmp_path, panda):
    """Flexible log: link-momentum (eq. 67) and total-momentum (eq. 70) against the loop."""
    scenario = Scenario(name="flex", flexible=True, duration_s=0.3,
                        trajectory=Trajectory(kind="sine", amplitude=0.4, frequency_hz=1.0, t0_s=0.0),
                        contacts=(ContactSpec(link=5, peak_force_n=30.0, t_start_s=0.1, duration_s=0.1),))  # fmt: skip
    write_log(simulate(scenario), tmp_path / "flex.mcap")
    rec = read_log(tmp_path / "flex.mcap", joint_names=panda.joint_names)
    ex = _per_sample(panda, rec["q"], rec["dq"])
    s = MonitorSettings(k_o=K_O)
    link = get_monitor("link-momentum").run(rec, panda, s).residual
    assert np.abs(link - _observer_loop(ex["p"], rec["tau_J"] - ex["beta"], rec.dt_s, K_O)).max() < TOL
    b = np.asarray(rec.meta["motor_inertia"], dtype=np.float64)
    total = get_monitor("total-momentum").run(rec, panda, s).residual
    ref = _observer_loop(ex["p"] + b * rec["dtheta"], rec["tau_m"] - ex["beta"], rec.dt_s, K_O)
    assert np.abs(total - ref).max() < TOL
