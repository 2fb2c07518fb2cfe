"""One long log cut into time windows that run apart (monitors.base.run_window / join_windows),
in process and on a real Dask LocalCluster of 2 worker processes: the observer recursion is
linear, so the joined residual equals the sequential one to rounding and the events are the same."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from collide import batch
from collide.analysis import run_analysis
from collide.batch import AnalysisJob, analyze_logs, analyze_on_cluster, cluster_model_loads
from collide.io import read_log
from collide.monitors import MonitorSettings
from collide.monitors.base import Window, WindowPart, run_window
from collide.report import analysis_dict
from collide.sim.scenario import ContactSpec
from collide.simulate import PRESETS, simulate, write_log
from sources_guard import check_unchanged
from test_stream import _close


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A rigid log (tau_m) and a flexible one (tau_J), 1 s at 500 Hz, a 40 N hit on link 4 at 0.4-0.44 s."""
    d = tmp_path_factory.mktemp("windows")
    hit = ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.4, duration_s=0.04, profile="half-sine")
    out = {}
    for name, preset in (("rigid", "link4-impact"), ("flexible", "flexible-ideal")):
        sc = replace(PRESETS[preset], duration_s=1.0, rate_hz=500.0, contacts=(hit,))
        out[name] = write_log(simulate(sc), d / f"{name}.mcap")
    return out


def _untimed(a) -> dict:  # type: ignore[no-untyped-def]
    doc = analysis_dict(a)
    for m in doc["monitors"]:
        m.pop("compute_s")  # wall time
    return doc


class InProcess:
    """A WindowRunner that runs each window here, last window first (order must not matter)."""

    def __init__(self, robot, window_samples: int, settings: MonitorSettings) -> None:  # type: ignore[no-untyped-def]
        self.robot, self.window_samples, self.settings = robot, window_samples, settings
        self.windows = 0

    def __call__(self, windows: Iterator[Window]) -> list[WindowPart]:
        out = []
        for w in reversed(list(windows)):
            result, r, a = run_window(w, self.robot, self.settings)
            out.append((w.i0, result, r, a))
            self.windows += 1
        return out


@pytest.mark.parametrize(("log", "monitor"), [("rigid", "momentum"), ("flexible", "link-momentum")])
def test_windows_run_apart_join_to_the_sequential_residual_and_events(
    logs: dict[str, Path], log: str, monitor: str, panda
) -> None:  # type: ignore[no-untyped-def]
    rec = read_log(logs[log])
    settings = MonitorSettings()
    whole = run_analysis(rec, panda, [monitor], settings)
    (w,) = [m for m in whole.monitors if m.name == monitor]
    assert [e.event.link_index for e in w.events] == [4]
    # windows of 37 and 100 samples: boundaries at 0.396 s and 0.4 s, inside the hit's rise and decay
    for size in (37, 100):
        runner = InProcess(panda, size, settings)
        got = run_analysis(rec, panda, [monitor], settings, chunk_samples=16, windows=runner)
        (c,) = [m for m in got.monitors if m.name == monitor]
        assert runner.windows == -(-rec.n_samples // size) > 5
        np.testing.assert_allclose(c.result.residual, w.result.residual, rtol=0, atol=1e-9)
        assert [(e.event.i_detect, e.event.i_end, e.event.link_index) for e in c.events] == [
            (e.event.i_detect, e.event.i_end, e.event.link_index) for e in w.events
        ]
        _close(_untimed(got), _untimed(whole), "analysis")


def test_a_monitor_with_another_state_runs_in_chunks_instead(logs: dict[str, Path], panda) -> None:  # type: ignore[no-untyped-def]
    rec = read_log(logs["rigid"])
    settings = MonitorSettings()
    whole = run_analysis(rec, panda, ["sliding-mode"], settings, chunk_samples=64)
    runner = InProcess(panda, 100, settings)
    got = run_analysis(rec, panda, ["sliding-mode"], settings, chunk_samples=64, windows=runner)
    assert got.monitors[0].result is not None
    assert got.monitors[0].result.residual.tobytes() == whole.monitors[0].result.residual.tobytes()


distributed = pytest.importorskip("distributed")


def _doc(outcome) -> dict:  # type: ignore[no-untyped-def]
    assert outcome.error is None, outcome.error
    return _untimed(outcome.analysis)


@pytest.mark.slow
def test_one_log_cut_over_a_local_cluster_of_two_workers_gives_the_local_result(
    logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(batch, "CLUSTER_WINDOW_SAMPLES", 60)  # 9 windows, one boundary at 0.36 s, one at 0.48 s
    job = AnalysisJob(keep_series=True)
    (local,) = analyze_logs([logs["flexible"]], job)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
        (cut,) = analyze_on_cluster([logs["flexible"]], job, lc.scheduler_address)
        with distributed.Client(lc) as client:
            loads = client.run(cluster_model_loads)
    check_unchanged()  # the workers imported the code this process runs
    # the windows ran on the workers, each built the model once
    assert len(loads) == 2 and sum(loads.values()) >= 1 and all(n <= 1 for n in loads.values()), loads
    a, b = local.analysis, cut.analysis
    np.testing.assert_allclose(b.monitors[0].result.residual, a.monitors[0].result.residual, rtol=0, atol=1e-9)
    assert a.monitors[0].events and [e.event.i_detect for e in b.monitors[0].events] == [
        e.event.i_detect for e in a.monitors[0].events
    ]
    _close(_doc(cut), _doc(local), "analysis")
