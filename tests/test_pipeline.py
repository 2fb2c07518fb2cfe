"""One loop runs the monitors (analysis.run_monitors): analyze, compare and calibrate-threshold agree."""

from __future__ import annotations

from pathlib import Path

from collide.analysis import REFERENCE, run_analysis, run_monitors
from collide.compare import compare_monitors
from collide.io import read_log
from collide.monitors import MonitorSettings

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
# a motor inertia of the wrong length: missing() cannot see it, the run raises a MonitorError
BAD_B = MonitorSettings(motor_inertia=(1.0, 2.0))


def test_a_monitor_that_fails_on_a_log_is_skipped_with_its_reason_everywhere(panda):
    rec = read_log(SAMPLES / "flexible-free.mcap", joint_names=panda.joint_names)
    names = ["total-momentum", "link-momentum"]
    runs = run_monitors(rec, panda, names, BAD_B)
    assert [r.name for r in runs] == names  # no reference on this log
    bad, good = runs
    assert bad.result is None and "motor inertia B has 2 values" in bad.skipped and bad.seconds == 0.0
    assert good.result is not None and good.skipped is None and good.seconds > 0
    # analyze: the log is not failed, the monitor is skipped with the same reason
    a = run_analysis(rec, panda, names, BAD_B, isolate_contacts=False)
    assert [(m.name, m.skipped) for m in a.monitors] == [(r.name, r.skipped) for r in runs]
    # compare: the same
    c = compare_monitors([rec], panda, names, BAD_B)
    row = next(r for r in c.rows if r.name == "total-momentum")
    assert row.skipped == bad.skipped


def test_the_robots_own_estimate_comes_last_from_the_same_loop(panda):
    from dataclasses import replace

    rec = read_log(SAMPLES / "hit-link6.mcap", joint_names=panda.joint_names)
    rec = replace(rec, signals={**rec.signals, REFERENCE: rec["tau_m"] * 0.0}, sources={REFERENCE: "/est"})
    runs = run_monitors(rec, panda, ["momentum"], MonitorSettings())
    assert [r.name for r in runs] == ["momentum", REFERENCE] and runs[-1].seconds == 0.0
    assert runs[-1].result is not None and runs[-1].result.notes == ("from /est",)
    only = run_monitors(rec, panda, ["momentum"], MonitorSettings(), include_reference=False)
    assert [r.name for r in only] == ["momentum"]
