"""collide.plot: the PNGs exist, are large enough, are not blank, and draw the numbers they claim to."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collide.analysis import REFERENCE, run_analysis
from collide.compare import compare_monitors
from collide.errors import ConfigError, MonitorError
from collide.io import read_log
from collide.monitors import MonitorSettings
from collide.plot import (
    MAX_POINTS,
    _envelope,
    analysis_figure,
    comparison_figure,
    plot_events,
    plot_paths,
    save_figure,
)

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
HIT = SAMPLES / "hit-link6.mcap"  # 25 N half-sine on link 6, 1.20-1.24 s (sample_logs/README.md)
SETTINGS = MonitorSettings(k_o=50.0)
TAB_BLUE = np.array([31, 119, 180])  # matplotlib's tab:blue, the colour of mu


@pytest.fixture(scope="module")
def hit(panda):
    rec = read_log(HIT, joint_names=panda.joint_names)
    # a stand-in for the robot's own estimate (Franka's tau_ext_hat_filtered): 90 % of the truth
    ref = 0.9 * rec.ground_truth.tau_ext
    return run_analysis(rec.with_signals(tau_ext_ref=ref), panda, ["momentum"], SETTINGS, isolate_contacts=False)


def _png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB")).astype(np.int64)


def _check_png(path: Path, fig) -> np.ndarray:
    """At least 1000 x 600 px, not blank, and more than one colour inside the first panel."""
    img = _png(path)
    h, w, _ = img.shape
    assert w >= 1000 and h >= 600, (w, h)
    assert img.std() > 20.0, "the image is (nearly) one colour"
    ax = fig.axes[0]
    x0, y0, x1, y1 = ax.get_window_extent().extents  # pixels, origin bottom-left (same dpi as saved)
    panel = img[int(h - y1) + 2 : int(h - y0) - 2, int(x0) + 2 : int(x1) - 2].reshape(-1, 3)
    assert panel.shape[0] > 1000
    assert len(np.unique(panel, axis=0)) > 5, "the first panel holds no data"
    return img


def test_analysis_png_is_large_not_blank_and_shows_mu(hit, tmp_path):
    fig = analysis_figure(hit)
    out = save_figure(fig, tmp_path / "a.png")
    img = _check_png(out, fig)
    blue = np.all(np.abs(img - TAB_BLUE) < 12, axis=2)
    assert blue.sum() > 2000, "the mu lines (tab:blue) are missing"
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"], "a temporary file was left behind"


def test_analysis_figure_draws_mu_band_truth_reference_and_detection(hit):
    rep = hit.monitors[0]
    mu = rep.result.residual
    (er,) = rep.events
    ev = er.event
    fig = analysis_figure(hit)
    rows = [ax for ax in fig.axes if ax.get_ylabel()]  # the left column, one row per joint
    assert len(rows) == 7 and len(fig.axes) == 14  # a zoom column beside the whole log
    j2 = rows[1]
    lines = {tuple(ln.get_color()) if not isinstance(ln.get_color(), str) else ln.get_color(): ln
             for ln in j2.get_lines()}  # fmt: skip
    mu_line = lines["tab:blue"]
    # the decimation keeps every sample of a 2501-sample log: the line is mu_2 itself
    assert np.array_equal(mu_line.get_ydata(), mu[:, 1])
    assert np.max(mu_line.get_ydata()) == pytest.approx(8.7, abs=0.1)  # the peak the events table prints
    assert np.array_equal(lines["black"].get_ydata(), hit.recording.ground_truth.tau_ext[:, 1])
    assert np.array_equal(lines["tab:orange"].get_ydata(), hit.recording[REFERENCE][:, 1])
    # the threshold band sits at center +- epsilon (eq. 54)
    eps, c = rep.thresholds.values[1], rep.thresholds.center[1]
    hlines = sorted(ln.get_ydata()[0] for ln in j2.get_lines() if len(set(ln.get_ydata())) == 1
                    and ln.get_linestyle() == "--")  # fmt: skip
    assert hlines[0] == pytest.approx(c - eps) and hlines[-1] == pytest.approx(c + eps)
    # a detection marker at (t_detect, mu_2(t_detect)) on joint 2, which was over threshold
    markers = [ln for ln in j2.get_lines() if ln.get_marker() == "v"]
    assert 2 in ev.joints and len(markers) == 1
    assert markers[0].get_xdata()[0] == ev.t_detect_s and markers[0].get_ydata()[0] == mu[ev.i_detect, 1]
    # joint 7 carries no torque from a link-6 contact (eq. 58): no marker there
    assert not [ln for ln in rows[6].get_lines() if ln.get_marker() == "v"]
    # the zoom column spans the contact 1.20-1.24 s and a little around it
    zoom = fig.axes[1]
    z0, z1 = zoom.get_xlim()
    assert z0 < 1.2 and z1 > 1.24 and z1 - z0 < 0.5
    assert "1 found, 0 missed, 0 false" in fig.get_suptitle()


def test_analysis_figure_refuses_a_monitor_that_did_not_run(hit):
    with pytest.raises(MonitorError, match="not in this analysis"):
        analysis_figure(hit, monitor="energy")


def test_envelope_keeps_the_one_sample_spike_of_a_long_log():
    n = 1_000_003
    t = np.arange(n) * 1e-3
    y = np.sin(t)
    y[777_777] = 50.0
    y[123_456] = -40.0
    tt, yy = _envelope(t, y)
    assert yy.size <= MAX_POINTS + 2 * n / (MAX_POINTS // 2)
    assert yy.max() == 50.0 and yy.min() == -40.0
    assert np.all(np.diff(tt) > 0)
    assert tt[-1] == t[-1]  # the tail that does not fill a bucket is kept


def test_comparison_png_puts_each_threshold_at_one(panda, tmp_path):
    rec = read_log(HIT, joint_names=panda.joint_names)
    comp = compare_monitors([rec], panda, ["momentum", "energy", "direct", "link-momentum"], SETTINGS,
                            keep_analyses=True)  # fmt: skip
    assert comp.analyses and [m.name for m in comp.analyses[0].monitors][:3] == ["momentum", "energy", "direct"]
    fig = comparison_figure(comp.analyses)
    out = save_figure(fig, tmp_path / "c.png")
    _check_png(out, fig)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title().split(":")[0] for ax in panels] == ["momentum", "energy", "direct"]  # link-momentum skipped
    assert "link-momentum" in fig.get_suptitle()
    mom = comp.analyses[0].monitors[0]
    ev = mom.events[0].event
    delay_ms = round(1e3 * (ev.t_detect_s - 1.2))
    assert panels[0].get_title() == f"momentum: +{delay_ms} ms, link 6"
    # normalised by the thresholds: joint 2's curve is (mu_2 - center_2) / eps_2 and crosses 1
    eps, c = mom.thresholds.values[1], mom.thresholds.center[1]
    t = rec.t_s
    x0, x1 = panels[0].get_xlim()
    sel = (t >= x0) & (t <= x1)
    curves = [y for y in (np.asarray(ln.get_ydata()) for ln in panels[0].get_lines()) if y.size == sel.sum()]
    assert any(np.allclose(y, (mom.result.residual[sel, 1] - c) / eps) for y in curves)
    assert max(np.max(y) for y in curves) > 1.0
    assert x0 < 1.2 and x1 > 1.24  # the whole contact is in view


def test_plot_events_and_their_range(hit):
    (only,) = plot_events([hit])
    assert (only.t_start_s, only.t_end_s) == pytest.approx((1.2, 1.24))
    with pytest.raises(ConfigError, match=r"--plot-event 2: .* 1 event\(s\) .* pass 1\.\.1"):
        comparison_figure([hit], event=2)


def test_plot_paths(tmp_path):
    assert plot_paths(tmp_path / "r.png", ["a/x.mcap"]) == [tmp_path / "r.png"]
    assert plot_paths(tmp_path / "r.png", ["a/x.mcap", "b/y.bag", "c/y.mcap"]) == [
        tmp_path / "r-x.png", tmp_path / "r-y-2.png", tmp_path / "r-y-3.png"]  # fmt: skip
    with pytest.raises(ConfigError, match="folder .* does not exist"):
        plot_paths(tmp_path / "missing" / "r.png", ["x.mcap"])
    with pytest.raises(ConfigError, match="ending in .png"):
        plot_paths(tmp_path / "r.pdf", ["x.mcap"])


def test_save_figure_into_a_missing_folder_is_a_config_error(hit, tmp_path):
    fig = analysis_figure(hit, zoom=False)
    with pytest.raises(ConfigError, match="does not exist"):
        save_figure(fig, tmp_path / "nope" / "a.png")


@pytest.mark.slow
def test_analyze_and_compare_write_their_plots_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from collide.cli import app

    runner = CliRunner()
    bag = tmp_path / "logs" / "bag"  # a rosbag2 folder of one MCAP: its recording's path is the .mcap inside
    bag.mkdir(parents=True)
    (bag / "bag_0.mcap").write_bytes(HIT.read_bytes())
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n")
    logs = [str(HIT), str(SAMPLES / "hit-at-rest.mcap"), str(bag)]
    r = runner.invoke(app, ["analyze", *logs, "--plot", str(tmp_path / "a.png")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    for stem in ("hit-link6", "hit-at-rest", "bag"):  # several logs: one OUT-<log stem>.png each
        img = _png(tmp_path / f"a-{stem}.png")
        assert img.shape[1] >= 1000 and img.shape[0] >= 600 and img.std() > 20.0
    r = runner.invoke(app, ["compare", str(HIT), "--monitor", "momentum", "--monitor", "energy",
                            "--plot", str(tmp_path / "c.png")], catch_exceptions=False)  # fmt: skip
    assert r.exit_code == 0, r.output
    img = _png(tmp_path / "c.png")
    assert img.shape[1] >= 1000 and img.shape[0] >= 600 and img.std() > 20.0
    r = runner.invoke(app, ["analyze", str(HIT), "--plot", str(tmp_path / "missing" / "a.png")])
    assert r.exit_code == 1 and "folder" in r.output and "does not exist" in r.output
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "a-bag.png",
        "a-hit-at-rest.png",
        "a-hit-link6.png",
        "c.png",
    ]
    assert not list(tmp_path.glob(".*")), "a temporary file was left behind"


@pytest.mark.slow
def test_analyze_plot_monitor_chooses_what_the_plot_draws(tmp_path):
    from typer.testing import CliRunner

    from collide.cli import app

    runner = CliRunner()
    both = ["analyze", str(HIT), "-m", "momentum", "-m", "energy", "--plot"]
    r = runner.invoke(app, [*both, str(tmp_path / "first.png")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*both, str(tmp_path / "energy.png"), "--plot-monitor", "energy"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    first, energy = _png(tmp_path / "first.png"), _png(tmp_path / "energy.png")
    assert energy.shape[1] >= 1000 and energy.shape[0] >= 600 and energy.std() > 20.0
    assert first.shape != energy.shape or not np.array_equal(first, energy)  # another monitor drawn
    r = runner.invoke(app, ["analyze", str(HIT), "--plot", str(tmp_path / "x.png"), "--plot-monitor", "velocity"])
    assert r.exit_code == 1 and "cannot plot monitor 'velocity'" in r.output and not (tmp_path / "x.png").exists()
    r = runner.invoke(app, ["analyze", str(HIT), "--plot-monitor", "energy"])
    assert r.exit_code == 1 and "--plot-monitor needs --plot" in r.output
