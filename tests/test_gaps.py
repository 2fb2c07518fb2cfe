"""A gap in a log's stamps: the observers restart after it, its start-up is not tested, and no fit or
calibration uses it (issue 13 item 1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from collide.analysis import run_analysis
from collide.calibration import make_run
from collide.detect import contact_free_mask, startup_s
from collide.friction import identify_friction
from collide.io import read_log
from collide.monitors import MonitorSettings
from collide.payload import identify_payload
from collide.sim.dynamics import end_effector_inertia
from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate, write_log

GAP = (0.8, 1.0)  # seconds of samples the recorder lost


@pytest.fixture(scope="module")
def gap_log(tmp_path_factory):
    """2 s of brisk sine motion at 500 Hz, a push on link 4 at 1.5 s, and 0.2 s of samples missing at 0.8 s."""
    sc = Scenario(duration_s=2.0, rate_hz=500.0, trajectory=Trajectory(kind="sine", amplitude=0.4,
                  frequency_hz=1.0, t0_s=0.0), effects=Effects(torque_noise_nm=0.1),
                  contacts=(ContactSpec(link=4, peak_force_n=30.0, t_start_s=1.5, duration_s=0.2),))  # fmt: skip
    res = simulate(sc, seed=5)
    rec = res.recording
    keep = ~((rec.t_s >= GAP[0]) & (rec.t_s < GAP[1]))
    gt = rec.ground_truth
    assert gt is not None and gt.tau_ext is not None
    cut = replace(rec, t_ns=rec.t_ns[keep], signals={k: v[keep] for k, v in rec.signals.items()},
                  ground_truth=replace(gt, tau_ext=gt.tau_ext[keep]))  # fmt: skip
    path = tmp_path_factory.mktemp("gap") / "gap.mcap"
    write_log(replace(res, recording=cut), path)  # the real MCAP writer: the file has the gap
    return read_log(path)


def test_the_reader_knows_the_gap_and_where_the_observers_restart(gap_log):
    (start, end), *more = gap_log.gap_spans_s
    assert not more and start == pytest.approx(GAP[0] - 0.002, abs=1e-6) and end == pytest.approx(GAP[1], abs=1e-6)
    (k,) = gap_log.restart_indices
    assert gap_log.t_s[k] == pytest.approx(GAP[1], abs=1e-6)
    assert any("gaps longer than" in w and "restart" in w for w in gap_log.warnings)


def test_no_event_starts_in_the_gap_or_its_start_up_and_the_push_is_still_found(panda, gap_log):
    settings = MonitorSettings()
    (k,) = gap_log.restart_indices
    window_end = GAP[1] + startup_s(settings.k_o, gap_log.dt_s)
    for m in run_analysis(gap_log, panda, ["momentum", "direct"], settings, isolate_contacts=False).monitors:
        assert m.result is not None and m.score is not None
        assert np.all(m.result.residual[k] == 0.0)  # r = 0 again at the first sample after the gap (eq. 46)
        assert not [e for e in m.events if GAP[0] - 0.01 <= e.event.t_detect_s < window_end], m.name
        assert m.score.detected == 1 and m.score.false == 0, m.name
    # the same log read as if it had no gap: the observer integrates the interpolated samples and alarms there
    blind = run_analysis(replace(gap_log, gaps_ns=()), panda, ["momentum"], settings, isolate_contacts=False)
    assert any(GAP[0] - 0.01 <= e.event.t_detect_s < window_end for e in blind.monitors[0].events)


def test_calibration_leaves_the_gap_and_its_start_up_out(panda, gap_log):
    from collide.monitors import get_monitor

    mu = get_monitor("momentum").run(gap_log, panda, MonitorSettings()).residual
    run = make_run(gap_log, mu, 50.0)
    t = gap_log.t_s
    assert not run.free[(t >= GAP[0] - 0.002) & (t < GAP[1] + 0.1)].any()
    assert run.free[(t > GAP[1] + 0.1) & (t < 1.4)].all()


def _cut(res, gap: tuple[float, float], path):
    """The run with the samples of gap (s) lost, written with the real MCAP writer and read back."""
    rec = res.recording
    keep = ~((rec.t_s >= gap[0]) & (rec.t_s < gap[1]))
    cut = replace(rec, t_ns=rec.t_ns[keep], signals={k: v[keep] for k, v in rec.signals.items()}, ground_truth=None)
    write_log(replace(res, recording=cut), path)
    return read_log(path)


def test_every_fit_and_the_calibration_leave_the_gap_and_its_start_up_out(gap_log):
    """detect.contact_free_mask, shared by the friction, payload and offset fits and make_run."""
    k_o = MonitorSettings().k_o
    keep = contact_free_mask(gap_log, k_o)
    t = gap_log.t_s
    window = (t >= GAP[0] - 0.002) & (t < GAP[1] + startup_s(k_o, gap_log.dt_s))
    assert not keep[window].any() and keep[(t > GAP[1] + 0.1) & (t < 1.4)].all()
    assert keep[t < GAP[0] - 0.002].all()  # the log's own start-up is the caller's (a fit models r(0) = 0)
    assert contact_free_mask(replace(gap_log, gaps_ns=()), k_o)[window].all()  # read blind: kept


def test_friction_is_identified_across_a_gap(panda, tmp_path):
    """2 s of swinging with 0.5 Nm Coulomb friction and 0.2 s lost: the interpolated samples and the
    observer's transient after them are no friction (blind, measured: F_c 0 on five joints, fit rms 3.5 Nm)."""
    swing = Trajectory(kind="sine", amplitude=0.25, frequency_hz=(1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6), t0_s=0.0)
    sc = Scenario(name="swing", duration_s=2.0, rate_hz=500.0, trajectory=swing,
                  effects=Effects(link_friction_nm=0.5, torque_noise_nm=0.3))  # fmt: skip
    log = _cut(simulate(sc, seed=0, robot=panda), GAP, tmp_path / "swing.mcap")
    assert log.gap_spans_s
    model = identify_friction([log], panda, MonitorSettings())
    assert np.abs(np.array(model.coulomb) - 0.5).max() < 0.05, model.coulomb  # measured 0.014 at worst
    blind = identify_friction([replace(log, gaps_ns=())], panda, MonitorSettings())
    assert np.abs(np.array(blind.coulomb) - 0.5).max() > 0.2, blind.coulomb


def test_the_payload_is_identified_across_a_gap(panda, tmp_path):
    """3 s of sine motion, the hand 50 % heavier, 0.5 s lost: the mass within 10 % (measured 0.399
    for 0.38 kg); read blind, the gap's interpolated samples hide it (measured: no payload kept)."""
    rng = np.random.default_rng(301)
    amp = tuple(float(a) for a in rng.uniform(0.3, 0.6, 7))
    freq = tuple(float(f) for f in rng.uniform(0.3, 0.5, 7))
    traj = Trajectory(kind="sine", amplitude=amp, frequency_hz=freq, t0_s=0.0)
    sc = Scenario(duration_s=3.0, trajectory=traj, effects=Effects(ee_mass_factor=1.5, torque_noise_nm=0.1), seed=301)
    log = _cut(simulate(sc, robot=panda), (1.0, 1.5), tmp_path / "heavy.mcap")
    true_mass = 0.5 * end_effector_inertia(panda).mass
    fit = identify_payload([log], panda, MonitorSettings())
    assert fit.payload is not None and fit.payload.mass == pytest.approx(true_mass, rel=0.1)
    blind = identify_payload([replace(log, gaps_ns=())], panda, MonitorSettings()).payload
    assert blind is None or blind.mass != pytest.approx(true_mass, rel=0.1)
