"""The measured model error: payload and static offset identified, stored, compensated.

Logs of the real Panda (example-robot-data) simulated with the hand heavier than the model
(collide.sim: Effects.ee_mass_factor scales the hand's inertia, so the payload's truth is
(factor - 1) x the hand's mass at the hand's centre of mass).
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from typer.testing import CliRunner

import collide.payload as payload_module
import collide.robot as robot_module
from collide.analysis import model_error_compensated, run_monitors
from collide.cli import app
from collide.cli.options import build_settings
from collide.errors import ConfigError
from collide.model_error import Payload, StaticOffset, body_parameters, gravity_regressor, physical_problems
from collide.monitors import MonitorSettings
from collide.monitors.momentum import momentum_residual
from collide.payload import _Log, _logs, identify_model_error, identify_payload, identify_static_offset, payload_columns
from collide.signals import Recording
from collide.sim.dynamics import end_effector_inertia
from collide.simulate import Effects, Scenario, Trajectory, simulate, write_log
from collide.thresholds_file import ThresholdsFile

DATA = Path(__file__).resolve().parent / "data"
FACTOR = 1.5  # hand 50 % heavier: +0.38 kg
NOISY = Effects(
    encoder_increments=2**20, gear_ratio=1.0, torque_noise_nm=0.3, torque_bits=12, filter_hz=300.0,
    delay_s=1e-3, link_friction_nm=0.5, ee_mass_factor=FACTOR,
)  # fmt: skip
runner = CliRunner()


def _run(panda, seed: int, effects: Effects, kind: str = "sine", duration: float = 3.0):
    """A simulated run of sine motion (0.3-0.6 rad, 0.3-0.5 Hz per joint: enough pose change)."""
    rng = np.random.default_rng(seed)
    amp = tuple(float(a) for a in rng.uniform(0.3, 0.6, 7))
    freq = tuple(float(f) for f in rng.uniform(0.3, 0.5, 7))
    traj = Trajectory(kind=kind, amplitude=amp, frequency_hz=freq, t0_s=0.0)
    return simulate(Scenario(duration_s=duration, trajectory=traj, effects=effects, seed=seed), robot=panda)


@pytest.fixture(scope="module")
def heavy_runs(panda):
    """Two collision-free runs to identify on and a shorter one held out, hand 50 % heavy, realistic sensing."""
    held = replace(NOISY, link_friction_nm=0.0)  # the payload the model error left to see
    return [_run(panda, 301, NOISY), _run(panda, 302, NOISY), _run(panda, 303, held, duration=2.0)]


@pytest.fixture(scope="module")
def heavy_logs(heavy_runs):
    return [res.recording for res in heavy_runs]


@pytest.fixture(scope="module")
def heavy_fit(panda, heavy_logs):
    return identify_payload(heavy_logs[:2], panda, MonitorSettings())


def test_the_payload_of_a_heavier_hand_is_found(panda, heavy_fit):
    hand = end_effector_inertia(panda)
    true_mass = (FACTOR - 1.0) * hand.mass
    p = heavy_fit.payload
    assert p is not None and p.joint == "panda_joint7"
    assert p.mass == pytest.approx(true_mass, rel=0.05)  # 0.38 kg within 5 %
    assert np.linalg.norm(p.com - np.asarray(hand.lever)) < 0.01  # centre within 1 cm
    assert not physical_problems(np.asarray(p.parameters))
    assert np.all(heavy_fit.rms_after < heavy_fit.rms_before)


def test_noise_free_logs_determine_all_ten_parameters(panda):
    logs = [_run(panda, seed, Effects(ee_mass_factor=FACTOR), duration=2.0).recording for seed in (311, 312)]
    fit = identify_payload(logs, panda, MonitorSettings())
    assert fit.payload is not None and fit.payload.level == "inertia" and not fit.warnings
    hand = end_effector_inertia(panda)
    truth = body_parameters(panda) + (FACTOR - 1.0) * np.asarray(hand.toDynamicParameters())
    assert np.allclose(fit.payload.parameters, truth, rtol=1e-3, atol=2e-5)  # kg, kg m, kg m^2


def test_compensation_shrinks_the_residual_on_a_held_out_log(panda, heavy_logs, heavy_fit):
    held = heavy_logs[2]
    settle = held.t_s >= 0.1
    plain = run_monitors(held, panda, ["momentum"], MonitorSettings())[0].result
    fixed_run = run_monitors(held, panda, ["momentum"], MonitorSettings(payload=heavy_fit.payload))[0]
    assert plain is not None and fixed_run.result is not None
    assert any("payload" in note for note in fixed_run.result.notes)

    def spread(mu: np.ndarray) -> np.ndarray:  # rms of mu about its median (the thresholds' centre)
        m = mu[settle]
        return np.sqrt(np.mean((m - np.median(m, axis=0)) ** 2, axis=0))

    before, after = spread(plain.residual), spread(fixed_run.result.residual)
    # the shoulder carries the hand's weight at the largest lever (measured: 0.27 -> 0.20 Nm); the
    # rest is the noise of differentiated encoder positions, which no model removes
    assert after[1] < 0.85 * before[1]
    assert after.sum() < before.sum()


def test_the_payload_columns_are_the_residuals_change_per_parameter(panda, heavy_logs):
    rec = heavy_logs[0]
    q, dq, tau = rec["q"][:600], rec["dq"][:600], rec["tau_m"][:600]
    d = _Log("log", q, dq, tau, rec.dt_s, np.ones(600, dtype=bool))
    settings = MonitorSettings()
    cols = payload_columns(panda, d, settings)
    delta = np.array([0.3, 0.01, -0.02, 0.05, 0.002, 1e-4, 0.001, -2e-4, 1e-4, 0.003])
    model = panda.model.copy()
    model.inertias[7] = pin.Inertia.FromDynamicParameters(body_parameters(panda) + delta)
    heavier = replace(panda, model=model, _pool=None, _pool_free=None)
    change = momentum_residual(heavier, q, dq, tau, rec.dt_s, settings) - momentum_residual(
        panda, q, dq, tau, rec.dt_s, settings
    )
    assert np.allclose(change, cols @ delta, atol=1e-8)


def test_the_gravity_regressor_is_pinocchios(panda):
    q = np.random.default_rng(3).uniform(-1.0, 1.0, (3, 7))
    ours = gravity_regressor(panda, q)
    for k in range(3):
        full = pin.computeJointTorqueRegressor(panda.model, panda.data, q[k], np.zeros(7), np.zeros(7))
        expected = np.concatenate([full[:, 10 * b : 10 * b + 4] for b in range(7)], axis=1)
        assert np.allclose(ours[k], expected, atol=1e-12)


def test_a_robot_at_rest_says_the_payload_cannot_be_identified(panda):
    still = _run(panda, 1, Effects(torque_noise_nm=0.3, ee_mass_factor=FACTOR), kind="hold", duration=1.5)
    fit = identify_payload([still.recording], panda, MonitorSettings())
    assert fit.payload is None  # one pose: the hand's weight is a constant offset, not a mass
    assert any("too little pose change" in w for w in fit.warnings)


def test_a_static_offset_is_found_and_a_gravity_basis_is_not_overfitted(panda, heavy_logs):
    offset = np.array([0.4, -0.6, 0.2, 0.5, -0.3, 0.1, 0.25])
    logs = [replace(r, signals={**r.signals, "tau_m": r["tau_m"] + offset}) for r in heavy_logs[:2]]
    # as calibrate-threshold --payload --friction --static-offset
    found = identify_model_error(logs, panda, MonitorSettings(), payload=True, friction=True, static_offset=True)
    fit, settings = found.offset, found.settings
    assert fit is not None and fit.offset is not None
    assert fit.offset.basis == "constant"  # the gravity basis lost on held-out data
    assert np.allclose(fit.offset.constant, offset, atol=0.05)
    assert found.payload is not None and found.payload.payload is not None
    assert found.payload.payload.mass == pytest.approx(0.38, rel=0.05)  # the offset did not leak into the mass
    assert settings.friction is not None and np.allclose(settings.friction.coulomb, 0.5, atol=0.1)
    # analyze subtracts it from the torque before the monitors
    robot, rec, _, note = model_error_compensated(logs[0], panda, settings)
    assert robot.model.inertias[7].mass == pytest.approx(found.payload.payload.parameters[0])
    assert note is not None and "static offset" in note
    assert np.allclose(rec["tau_m"], heavy_logs[0]["tau_m"] + offset - np.asarray(fit.offset.constant))


def test_the_file_round_trips_payload_and_offset(panda, heavy_fit, tmp_path):
    p = heavy_fit.payload
    off = StaticOffset(constant=(0.1,) * 7, gravity=tuple(np.linspace(-0.01, 0.01, 28)), torque_signal="tau_m")
    tf = replace(ThresholdsFile.load(DATA / "thresholds-k_o-25.toml"), payload=p.to_toml(), static_offset=off.to_toml())
    path = tmp_path / "th.toml"
    path.write_text(tf.dumps())
    again = ThresholdsFile.load(path)
    p2 = Payload.from_toml(again.payload or {})
    assert np.allclose(p2.parameters, p.parameters, rtol=1e-5) and p2.level == p.level
    assert p2.mass == pytest.approx(p.mass, rel=1e-4)
    off2 = StaticOffset.from_toml(again.static_offset or {}, 7)
    assert np.allclose(off2.constant, off.constant) and np.allclose(off2.gravity, off.gravity, atol=1e-7)
    q = np.random.default_rng(0).uniform(-1, 1, (4, 7))
    assert np.allclose(off2.torque(panda, q), off.torque(panda, q), atol=1e-6)
    settings = build_settings(panda, None, None, None, None, again)
    assert settings.payload is not None and settings.static_offset is not None
    assert settings.k_o == 25.0  # the rest of the file as before


def test_an_old_file_without_them_still_loads(panda):
    for name in ("thresholds-k_o-25.toml", "thresholds-format-v0.toml"):
        tf = ThresholdsFile.load(DATA / name)
        assert tf.payload is None and tf.static_offset is None
        settings = build_settings(panda, None, None, None, None, tf)
        assert settings.payload is None and settings.static_offset is None
        assert "[payload]" not in tf.dumps()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"parameters": [-1.0] + [0.0] * 9}, "not physical"),
        ({"nominal": [2.0] + [0.01] * 9}, "another URDF"),
        ({"joint": "panda_joint6"}, "last joint"),
        ({"parameters": "heavy"}, "10 numbers"),
    ],
)
def test_a_bad_payload_table_is_a_config_error(panda, heavy_fit, change, match):
    table = {**heavy_fit.payload.to_toml(), **change}
    doc = {"robot": "panda", "threshold": 1.0, "payload": table}
    with pytest.raises(ConfigError, match=match):
        build_settings(panda, None, None, None, None, ThresholdsFile.from_dict(doc))


@pytest.mark.slow
def test_calibrate_writes_them_and_analyze_says_so(heavy_runs, tmp_path):
    paths = [write_log(res, tmp_path / f"free{k}.mcap") for k, res in enumerate(heavy_runs[:2])]
    out = tmp_path / "th.toml"
    args = ["calibrate-threshold", *map(str, paths), "--payload", "--static-offset", "-o", str(out), "--no-validate"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "payload: +0.3" in r.output and "thresholds without -> with payload" in r.output
    doc = tomllib.loads(out.read_text())
    assert doc["payload"]["mass"] == pytest.approx(0.38, rel=0.05)
    a = runner.invoke(app, ["analyze", str(paths[0]), "--thresholds", str(out)])
    assert a.exit_code == 0, a.output
    assert "payload: +0.3" in a.output and "from thresholds file" in a.output


def _heavy_exact_log(panda, seconds: float, rate_hz: float) -> Recording:
    """A rigid log with tau_m = M ddq + C dq + g of the hand 50 % heavier exactly (eq. 1), no contact."""
    t = np.arange(int(seconds * rate_hz) + 1) / rate_hz
    w = 2 * np.pi * np.array([0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6])
    q0 = np.array([0.0, -0.35, 0.0, -2.2, 0.0, 1.9, 0.785])
    q = q0 + 0.4 * np.sin(w * t[:, None])
    dq = 0.4 * w * np.cos(w * t[:, None])
    ddq = -0.4 * w**2 * np.sin(w * t[:, None])
    model = panda.model.copy()
    extra = (FACTOR - 1.0) * np.asarray(end_effector_inertia(panda).toDynamicParameters())
    model.inertias[7] = pin.Inertia.FromDynamicParameters(body_parameters(panda) + extra)
    tau = replace(panda, model=model, _pool=None, _pool_free=None).inverse_dynamics(q, dq, ddq)
    return Recording(t_ns=(t * 1e9).round().astype(np.int64), signals={"q": q, "dq": dq, "tau_m": tau},
                     joint_names=panda.joint_names)  # fmt: skip


def test_the_fits_in_windows_are_the_whole_log_fits(panda, monkeypatch):
    """A 12 s log in 4 s windows (each computed over 3.4 s more on either side): payload, scores and offset
    equal the whole-array fit to 1e-9."""
    rec = _heavy_exact_log(panda, 12.0, rate_hz=250.0)
    settings = MonitorSettings()
    whole = identify_payload([rec], panda, settings)
    assert whole.payload is not None
    whole_offset = identify_static_offset([rec], panda, replace(settings, payload=whole.payload))
    monkeypatch.setattr(payload_module, "CHUNK_S", 4.0)
    windows = payload_module._windows(rec.n_samples, rec.dt_s, np.full(7, settings.k_o))
    assert len(windows) == 4 and windows[1] == (155, 1000, 2000, 2845)  # 3001 rows; a window inside the log
    windowed = identify_payload([rec], panda, settings)
    assert windowed.payload is not None and windowed.payload.level == whole.payload.level
    np.testing.assert_allclose(windowed.payload.parameters, whole.payload.parameters, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose([lv.score for lv in windowed.levels], [lv.score for lv in whole.levels], rtol=1e-9)
    np.testing.assert_allclose(windowed.rms_after, whole.rms_after, rtol=1e-9, atol=1e-12)
    offset = identify_static_offset([rec], panda, replace(settings, payload=windowed.payload))
    assert (offset.offset is None) == (whole_offset.offset is None)
    np.testing.assert_allclose([lv.score for lv in offset.levels], [lv.score for lv in whole_offset.levels], rtol=1e-9)


def test_every_window_is_long_enough_to_low_pass():
    """_lowpass leaves fewer than 16 rows unfiltered: a 4.1 Hz log whose last window keeps one row
    (the margin there is 14 rows by the decay rule) still gets 16 rows before it."""
    n = 2 * round(payload_module.CHUNK_S * 4.1) + 1
    windows = payload_module._windows(n, 1 / 4.1, np.full(7, 50.0))
    assert len(windows) == 3 and windows[-1][2] - windows[-1][1] == 1
    assert min(hi - lo for lo, _, _, hi in windows) >= 16


@pytest.mark.slow
def test_the_payload_regressors_of_a_long_log_are_computed_window_by_window(panda, monkeypatch):
    """The (N, n, 10) columns of a log are never all in memory: in 10 s windows, the peak numpy
    allocation of the fit rows (every 20th row kept) is the same on a 60 s log as on a 30 s one,
    and the rows are the whole log's."""
    import tracemalloc

    settings = MonitorSettings()
    gains = np.full(7, settings.k_o)

    def rows_and_peak(seconds: float) -> tuple[np.ndarray, int]:
        logs = _logs([_heavy_exact_log(panda, seconds, rate_hz=250.0)], panda, settings, "payload")
        logs = [replace(d, keep=d.keep & (np.arange(d.keep.size) % 20 == 0)) for d in logs]
        tracemalloc.start()
        rows = payload_module._rows(logs, lambda d: payload_columns(panda, d, settings), gains)
        size = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return rows, size

    # measured in one thread: in two, each of kinetics' threads has work buffers of its own
    # (collide.kinetics._Work, a few MB whatever the log's length), checked below not to grow
    monkeypatch.setattr(robot_module, "_THREADS", 1)
    whole, whole_peak = rows_and_peak(30.0)  # one window (CHUNK_S = 60 s)
    monkeypatch.setattr(payload_module, "CHUNK_S", 10.0)
    rows, short_peak = rows_and_peak(30.0)
    _, long_peak = rows_and_peak(60.0)
    np.testing.assert_allclose(rows, whole, rtol=0, atol=1e-9 * np.abs(whole).max())
    # measured: 9.5 and 9.7 MB; 16.8 MB as one window (a window is 16.8 s of rows of the 30 s)
    assert long_peak < 1.15 * short_peak and short_peak < 0.75 * whole_peak, (whole_peak, short_peak, long_peak)
    monkeypatch.setattr(robot_module, "_THREADS", 2)
    rows_2, short_peak_2 = rows_and_peak(30.0)
    _, long_peak_2 = rows_and_peak(60.0)
    assert np.array_equal(rows_2, rows)  # the same blocks in two threads: the same numbers
    assert long_peak_2 < 1.15 * short_peak_2, (short_peak_2, long_peak_2)
