"""The collision (reflex) level from the extreme values of collision-free residuals (issue 13 item 7)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.calibration import Run, calibrate, thresholds_file
from collide.cli import app
from collide.errors import ConfigError
from collide.extremes import MIN_WINDOWS, WINDOW_S, GumbelFit, fit_gumbel, window_peaks
from collide.monitors.base import first_order_filter
from collide.phases import MOVING, REST
from collide.signals import Contact, GroundTruth
from collide.thresholds_file import ThresholdsFile

DT = 0.001
DATA = Path(__file__).parent / "data"
runner = CliRunner()


def _residual(rng, n, m=3, k_o=50.0, sigma=0.3):
    """The momentum observer's residual on collision-free motion with white torque noise: eq. 48's
    first-order filter r = K_O / (s + K_O) tau_noise, at 1 kHz."""
    return first_order_filter(rng.normal(0.0, sigma, (n, m)), math.exp(-k_o * DT))


def _run(mu, truth=None, phase=None, free=None):
    t = np.arange(mu.shape[0]) * DT
    return Run("log", t, mu, np.ones(t.size, bool) if free is None else free, None, truth=truth, phase=phase)


def test_the_l_moment_fit_recovers_a_gumbel_law_and_its_level_holds_its_rate_over_a_horizon():
    rng = np.random.default_rng(3)
    loc, scale = np.array([1.0, 2.0]), np.array([0.1, 0.4])
    peaks = rng.gumbel(loc, scale, (20_000, 2))
    got_loc, got_scale = fit_gumbel(peaks)
    assert np.allclose(got_loc, loc, atol=0.03) and np.allclose(got_scale, scale, rtol=0.05)
    fit = GumbelFit(got_loc, got_scale, 20_000, WINDOW_S)
    for n, risk in ((1, 0.2), (50, 0.2), (50, 0.5)):
        level = fit.level(n, risk)
        horizons = rng.gumbel(loc, scale, (2000, n, 2)).max(axis=1)  # held out: the peak of n fresh windows
        assert np.allclose((horizons > level).mean(axis=0), risk, atol=0.05), (n, risk)
        assert np.allclose(fit.exceedance(level, n), risk)
    # the horizon moves the level by scale * ln n: a level fitted for one window would be exceeded
    # far more often over fifty
    one = fit.level(1, 0.2)
    assert (rng.gumbel(loc, scale, (2000, 50, 2)).max(axis=1) > one).mean() > 0.9


def test_on_the_observer_residual_the_level_holds_its_rate_for_one_window_and_errs_high_beyond():
    """Eq. 48's residual is Gaussian: its window peaks have a lighter tail than the Gumbel fitted to
    them, so the rate is the predicted one where the fit is a fit (one window) and below it where
    the fit extrapolates (up to 10^4 windows, 40 min): the level errs on the safe side."""
    rng = np.random.default_rng(4)
    mu = _residual(rng, 120_000)  # 2 min of collision-free residual calibrates
    cal = calibrate("m", "Nm", [_run(mu)], margin=0.0)
    fit = cal.gumbel
    assert fit is not None and fit.windows == 480
    held = _residual(rng, 1_000_000)  # 1000 s held out
    peaks = window_peaks(np.arange(held.shape[0]) * DT, np.abs(held), np.ones(held.shape[0], bool))
    for risk in (0.05, 0.2, 0.5):
        assert np.allclose((peaks > fit.level(1, risk)).mean(axis=0), risk, atol=0.06), risk
    for n in (10, 100, 1000, 4000):
        horizons = peaks[: (peaks.shape[0] // n) * n].reshape(-1, n, 3).max(axis=1)
        rate = (horizons > fit.level(n, 0.3)).mean()
        assert rate <= 0.3 + 0.05, (n, rate)
    # the collision level: above what free motion reached here and there, and above the contact level
    coll = cal.collision_threshold
    assert np.all(coll >= cal.threshold) and np.all(coll > np.abs(held).max(axis=0))


def test_the_collision_level_is_never_below_the_contact_level_and_the_factor_overrides_it():
    rng = np.random.default_rng(5)
    mu = _residual(rng, 100_000)
    mu[50_000:50_010, 0] += 10.0  # one large excursion: mu_max above what the window peaks extrapolate to
    cal = calibrate("m", "Nm", [_run(mu)], margin=0.2)
    assert cal.collision_rule == "gumbel" and cal.collision_mu_max is not None
    assert cal.collision_mu_max[0] < cal.mu_max[0]
    assert cal.collision_threshold[0] == pytest.approx(cal.threshold[0])  # max(x, mu_max) + margin
    assert np.all(cal.collision_threshold[1:] > cal.threshold[1:])
    fixed = calibrate("m", "Nm", [_run(mu)], margin=0.2, collision_factor=3.0)
    assert fixed.collision_rule == "factor" and np.allclose(fixed.collision_threshold, 3.0 * fixed.threshold)
    short = calibrate("m", "Nm", [_run(mu[: int((MIN_WINDOWS - 1) * WINDOW_S / DT)])], margin=0.2)
    assert short.collision_rule == "factor" and short.gumbel is None  # too few windows: the default factor
    with pytest.raises(ConfigError, match="risk in"):
        calibrate("m", "Nm", [_run(mu)], risk=1.5)


def test_per_phase_each_phase_gets_its_own_fit_and_the_labelled_contacts_that_reached_it_are_counted():
    rng = np.random.default_rng(6)
    n = 20_000
    phase = np.where(np.arange(n) < n // 2, REST, MOVING)
    mu = _residual(rng, n, m=2)
    mu[phase == MOVING] *= 4.0  # moving: four times the noise
    t = np.arange(n) * DT
    soft, hard = (Contact(a, a + 0.3, "", 0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3) for a in (13.0, 15.0))
    mu[(t >= 13.0) & (t < 13.3), 0] += 0.9  # a touch while moving, over the contact level only
    mu[(t >= 15.0) & (t < 15.3), 1] += 20.0  # a hit far over any collision level
    truth = GroundTruth((soft, hard), meta={"source": "label column"})
    free = ~(((t >= 12.9) & (t < 13.5)) | ((t >= 14.9) & (t < 15.5)))
    cal = calibrate("m", "Nm", [_run(mu, truth, phase, free)], margin=0.1, bias="median", phases=True)
    levels = cal.phase_collision_threshold
    assert cal.collision_rule == "gumbel" and levels is not None
    assert np.all(levels[MOVING] > 2.5 * levels[REST])
    assert np.all(levels >= cal.phase_threshold)
    assert cal.collision_reached == (1, 2)
    text = thresholds_file("panda", [cal]).dumps()
    entry = ThresholdsFile.from_dict(__import__("tomllib").loads(text), None).monitors["m"].values
    assert entry["collision_rule"] == "gumbel" and entry["collision_horizon_h"] == 8.0
    assert entry["collision_contacts_reached"] == 1 and entry["collision_contacts"] == 2
    assert len(entry["gumbel_loc"]) == 2 and entry["collision_windows"] == cal.gumbel.windows
    assert "1 of 2 labelled contacts reached it" in text


def test_old_thresholds_files_still_load_with_the_factor_rule(tmp_path):
    for name in ("thresholds-format-v0.toml", "thresholds-k_o-25.toml"):
        shutil.copy(DATA / name, tmp_path / name)
        th = ThresholdsFile.load(tmp_path / name).thresholds("momentum", 7)
        _, _, coll = th.levels(None)
        assert np.allclose(coll, 2.0 * th.values)
    factor_file = tmp_path / "factor.toml"  # as written before the Gumbel rule: a collision_factor and its level
    factor_file.write_text(
        '[monitors."m"]\nthreshold = [1.0, 2.0]\ncollision_factor = 2.0\ncollision_threshold = [2.0, 4.0]\n'
    )
    th = ThresholdsFile.load(factor_file).thresholds("m", 2)
    assert np.allclose(th.levels(None)[2], [2.0, 4.0])


@pytest.mark.slow
def test_calibrate_threshold_writes_the_gumbel_collision_level_and_the_factor_on_request(tmp_path):
    from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate, write_log

    logs = []
    for seed in (1, 2):
        sc = Scenario(duration_s=4.0, trajectory=Trajectory(t0_s=0.1, T_s=3.5), seed=seed,
                      effects=Effects(torque_noise_nm=0.2),
                      contacts=(ContactSpec(link=4, peak_force_n=60.0, t_start_s=2.0, duration_s=0.3),))  # fmt: skip
        path = tmp_path / f"log{seed}.mcap"
        write_log(simulate(sc), path)
        logs.append(str(path))
    out = tmp_path / "th.toml"
    r = runner.invoke(app, ["calibrate-threshold", *logs, "-m", "momentum", "--out", str(out), "--k-o", "50",
                            "--margin", "0.3", "--no-validate"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "Gumbel fit" in r.output and "labelled contacts reached it" in r.output
    entry = ThresholdsFile.load(out).monitors["momentum"].values
    assert entry["collision_rule"] == "gumbel" and entry["collision_contacts"] == 2
    assert all(c >= t for c, t in zip(entry["collision_threshold"], entry["threshold"]))
    r = runner.invoke(app, ["calibrate-threshold", *logs, "-m", "momentum", "--out", str(out), "--k-o", "50",
                            "--margin", "0.3", "--no-validate", "--collision-factor", "3"])  # fmt: skip
    assert r.exit_code == 0, r.output
    entry = ThresholdsFile.load(out).monitors["momentum"].values
    assert entry["collision_rule"] == "factor" and entry["collision_factor"] == 3.0
    assert np.allclose(entry["collision_threshold"], 3.0 * np.asarray(entry["threshold"]), rtol=1e-5)
