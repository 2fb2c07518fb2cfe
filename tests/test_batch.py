"""Many logs at once (collide.batch, analyze with several logs): expansion, worker processes, layouts."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from collide.batch import AnalysisJob, LogOutcome, analyze_logs, expand_logs, is_rosbag2, worker_count
from collide.cli.render import summary_table
from collide.errors import ConfigError, LogReadError, MonitorError
from collide.report import analyses_json, analysis_dict, event_dict
from collide.sim.scenario import ContactSpec
from collide.simulate import PRESETS, Scenario, simulate, write_log
from sources_guard import check_unchanged
from test_io_helpers import PANDA_JOINTS, rosbags_js, typestore, write_bag

HIT_T_S = 0.4  # the 40 N half-sine hit on link 4 of _hit_log starts here


def _hit_log(path: Path, duration_s: float = 0.8) -> Path:
    """A short moving Panda log with one 40 ms, 40 N hit on link 4 at 0.4 s (500 Hz)."""
    hit = ContactSpec(link=4, peak_force_n=40.0, t_start_s=HIT_T_S, duration_s=0.04, profile="half-sine")
    sc = replace(PRESETS["link4-impact"], duration_s=duration_s, rate_hz=500.0, contacts=(hit,))
    return write_log(simulate(sc), path)


def _free_log(path: Path) -> Path:
    return write_log(simulate(Scenario(duration_s=0.3, rate_hz=500.0)), path)


def _rosbag2(path: Path) -> Path:
    """A real rosbag2 folder (MCAP storage: metadata.yaml beside a .mcap) of 50 JointState messages."""
    ts = typestore(ros1=False)
    items = []
    for i in range(50):
        t = 1_000_000_000 + i * 2_000_000
        q = np.full(7, 0.1 * i / 50)
        items.append((t, rosbags_js(ts, t, PANDA_JOINTS, q, np.zeros(7), np.ones(7), False),
                      "sensor_msgs/msg/JointState"))  # fmt: skip
    return write_bag(path, {"/joint_states": items}, ts, "mcap")


# ---- expansion ----


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """logs/{b.mcap, a.mcap, notes.txt, bag2/ (rosbag2), sub/{c.csv, d.bag}, .hidden/x.mcap, empty/}."""
    logs = tmp_path / "logs"
    (logs / "sub").mkdir(parents=True)
    (logs / ".hidden").mkdir()
    (logs / "empty").mkdir()
    for name in ("b.mcap", "a.mcap", ".hidden/x.mcap", "sub/d.bag"):
        (logs / name).write_bytes(b"\x89MCAP0\r\n")  # expansion looks at names, not contents
    (logs / "sub" / "c.csv").write_text("t,q0\n0,0\n")
    (logs / "notes.txt").write_text("not a log\n")
    _rosbag2(logs / "bag2")
    return logs


def test_a_folder_is_searched_recursively_and_a_rosbag2_folder_stays_one_log(tree: Path) -> None:
    bag = tree / "bag2"
    assert is_rosbag2(bag) and list(bag.glob("*.mcap")), "the rosbag2 writer put a .mcap in the folder"
    expected = [tree / "a.mcap", tree / "b.mcap", bag, tree / "sub" / "c.csv", tree / "sub" / "d.bag"]
    assert expand_logs([tree]) == expected  # sorted; .txt, hidden and the bag's own .mcap left out
    assert expand_logs([bag]) == [bag]  # given directly: one log, not searched inside
    assert expand_logs([tree / "sub", str(tree / "sub")]) == expected[3:]  # named twice: once


def test_globs_plain_and_recursive(tree: Path) -> None:
    bag = tree / "bag2"
    assert expand_logs([str(tree / "*.mcap")]) == [tree / "a.mcap", tree / "b.mcap"]
    # '**' reaches the bag's storage file, which stands for the bag; dot folders are skipped
    assert expand_logs([str(tree / "**" / "*.mcap")]) == [tree / "a.mcap", tree / "b.mcap", bag]
    assert expand_logs([str(tree / "**" / "*.csv")]) == [tree / "sub" / "c.csv"]
    assert expand_logs([str(tree / "*")]) == expand_logs([tree])  # matched folders are searched


def test_arguments_keep_their_order_and_duplicates_go(tree: Path) -> None:
    b, a = tree / "b.mcap", tree / "a.mcap"
    assert expand_logs([b, str(tree / "*.mcap"), tree / "sub" / ".." / "a.mcap"]) == [b, a]
    missing = tree / "missing.mcap"
    assert expand_logs([missing, a]) == [missing, a]  # reported when read, as for one log


def test_a_glob_or_folder_matching_nothing_is_one_error_naming_the_search(tree: Path) -> None:
    with pytest.raises(LogReadError, match=r"no logs match '.*\*\.bag' \(searched for \.mcap, \.bag, \.csv "
                                           r"files and rosbag2 folders \(with metadata\.yaml\)\); .*quote"):  # fmt: skip
        expand_logs([str(tree / "*.bag")])
    with pytest.raises(LogReadError, match=r"folder '.*empty' holds no logs \(searched it recursively for \.mcap"):
        expand_logs([tree / "a.mcap", tree / "empty"])


def test_worker_count() -> None:
    assert worker_count(1, 5) == 1 and worker_count(4, 2) == 2 and worker_count(3, 0) == 1
    assert worker_count(0, 64) == (os.cpu_count() or 1)
    with pytest.raises(ConfigError, match="--jobs -1"):
        worker_count(-1, 3)


def test_job_check_names_a_bad_monitor_or_thresholds_file_once(tmp_path: Path) -> None:
    with pytest.raises(MonitorError, match="unknown monitor 'nope'"):
        AnalysisJob(monitors=("momentum", "nope")).check()
    with pytest.raises(ConfigError, match="not found"):
        AnalysisJob(thresholds=tmp_path / "none.toml").check()
    AnalysisJob(monitors=("all",)).check()


# ---- analysing many logs ----


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[LogOutcome], list[LogOutcome]]:
    """Four logs, not in sorted order, one of them damaged; analysed with --jobs 1 and --jobs 2.

    The first log is the longest, so with two workers the second and third finish before it.
    """
    d = tmp_path_factory.mktemp("batch")
    paths = [_hit_log(d / "long-hit.mcap", 1.6), _free_log(d / "free.mcap")]
    (d / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    paths += [d / "broken.mcap", _hit_log(d / "hit.mcap")]
    job = AnalysisJob()
    # as analyze runs several logs: workers write the log's own outputs, then drop the arrays
    lean = replace(job, keep_series=False, plots={str(paths[3]): d / "hit.png"})
    return paths, analyze_logs(paths, job, jobs=1), analyze_logs(paths, lean, jobs=2)


def _comparable(o: LogOutcome) -> object:
    if o.analysis is None:
        return o.error
    doc = analysis_dict(o.analysis)
    for m in doc["monitors"]:
        m.pop("compute_s")  # wall time
    return doc


@pytest.mark.slow
def test_jobs_2_gives_the_results_of_jobs_1_in_input_order(batch) -> None:  # type: ignore[no-untyped-def]
    check_unchanged()  # the --jobs 2 workers imported the code this process runs
    paths, serial, parallel = batch
    assert [o.path for o in serial] == [o.path for o in parallel] == paths
    assert [_comparable(o) for o in parallel] == [_comparable(o) for o in serial]
    assert [o.analysis.recording.path for o in parallel if o.analysis] == [
        str(p) for i, p in enumerate(paths) if i != 2
    ]


@pytest.mark.slow
def test_lean_outcomes_keep_the_report_and_drop_the_arrays(batch) -> None:  # type: ignore[no-untyped-def]
    paths, serial, parallel = batch
    full, lean = serial[3].analysis, parallel[3].analysis
    assert full.recording.signals and full.monitors[0].result.residual.shape == (401, 7)
    assert lean.recording.signals == {} and lean.monitors[0].result.residual.shape == (0, 7)
    assert lean.recording.ground_truth.tau_ext is None and lean.recording.ground_truth.contacts
    assert [event_dict(e) for e in lean.monitors[0].events] == [event_dict(e) for e in full.monitors[0].events]
    assert lean.monitors[0].events[0].contact is not None  # the estimate's series stay, for --track-csv
    assert parallel[3].written == (paths[3].parent / "hit.png",) and parallel[3].written[0].stat().st_size > 10_000
    assert all(o.written == () for o in serial + parallel[:3])


@pytest.mark.slow
def test_one_broken_log_fails_alone(batch) -> None:  # type: ignore[no-untyped-def]
    paths, serial, parallel = batch
    for outcomes in (serial, parallel):
        assert [o.ok for o in outcomes] == [True, True, False, True]
        assert outcomes[2].error is not None and outcomes[2].error.startswith(f"{paths[2]}: ")
        assert "\n" not in outcomes[2].error and outcomes[2].analysis is None
        for o in (outcomes[0], outcomes[3]):  # the hits: found at 0.4 s on link 4, nothing else
            (m,) = o.analysis.monitors
            (e,) = m.events
            assert e.event.link_index == 4 and HIT_T_S < e.event.t_detect_s < HIT_T_S + 0.03
            assert (m.score.detected, m.score.missed, m.score.false) == (1, 0, 0)
        assert outcomes[1].analysis.monitors[0].events == ()
        # the long log has twice the samples of the short hit (1.6 s vs 0.8 s at 500 Hz)
        assert outcomes[0].analysis.recording.n_samples == 801 and outcomes[3].analysis.recording.n_samples == 401


@pytest.mark.slow
def test_json_layouts_one_log_and_several(batch) -> None:  # type: ignore[no-untyped-def]
    paths, serial, _ = batch
    good = [o.analysis for o in serial if o.analysis is not None]
    failed = [(str(o.path), o.error) for o in serial if o.error is not None]
    assert json.loads(analyses_json(good[:1])) == json.loads(json.dumps(analysis_dict(good[0])))
    doc = json.loads(analyses_json(good, failed))
    assert set(doc) == {"logs", "failed"}
    assert [d["log"] for d in doc["logs"]] == [str(p) for i, p in enumerate(paths) if i != 2]
    assert doc["logs"] == [json.loads(json.dumps(analysis_dict(a))) for a in good]
    assert doc["failed"] == [{"log": str(paths[2]), "error": serial[2].error}]
    # a batch of two where one failed keeps the several-log layout
    assert set(json.loads(analyses_json(good[:1], failed))) == {"logs", "failed"}


@pytest.mark.slow
def test_summary_table_one_row_per_log_and_monitor(batch) -> None:  # type: ignore[no-untyped-def]
    _, serial, _ = batch
    good = [o.analysis for o in serial if o.analysis is not None]
    console = Console(width=200, record=True, no_color=True)
    console.print(summary_table(good, [(str(serial[2].path), serial[2].error or "")]))
    text = console.export_text()
    rows = {line.split()[0]: line.split() for line in text.splitlines() if ".mcap" in line}
    assert rows["long-hit.mcap"] == ["long-hit.mcap", "1.60", "momentum", "1", rows["long-hit.mcap"][4], "4", "1/0/0"]
    assert HIT_T_S < float(rows["hit.mcap"][4]) < HIT_T_S + 0.03
    assert rows["free.mcap"] == ["free.mcap", "0.30", "momentum", "0", "–", "–", "0/0/0"]
    assert rows["broken.mcap"] == ["broken.mcap", "failed"]
    assert "4 logs: 2 events, 1 failed" in text


# ---- the command ----


@pytest.mark.slow
def test_analyze_a_glob_and_a_rosbag2_folder_with_two_jobs(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    _hit_log(logs / "hit.mcap")
    _free_log(logs / "free.mcap")
    (logs / "broken.mcap").write_bytes(b"")
    bag = _rosbag2(tmp_path / "bag2")
    out, rows = tmp_path / "all.json", tmp_path / "all.csv"
    args = ["analyze", str(logs / "*.mcap"), str(bag), "--jobs", "2", "--json", str(out), "--csv", str(rows)]
    r = CliRunner().invoke(__import__("collide.cli", fromlist=["app"]).app, [*args, "--details"])
    assert r.exit_code == 1, r.output  # the empty log fails; the others are reported
    assert r.output.count("error:") == 1 and "broken.mcap: empty file" in r.output, r.output
    assert "4 logs: 1 events, 1 failed" in r.output and "Traceback" not in r.output
    assert "against ground truth" in r.output  # --details: the per-log tables too
    doc = json.loads(out.read_text())
    assert [Path(d["log"]).name for d in doc["logs"][:2]] == ["free.mcap", "hit.mcap"]  # the glob, sorted
    assert Path(doc["logs"][2]["log"]).parent == bag  # the bag's storage file (read directly)
    assert doc["failed"][0]["log"] == str(logs / "broken.mcap")
    free, hit, from_bag = doc["logs"]
    assert free["monitors"][0]["events"] == [] and from_bag["n_samples"] == 50
    (event,) = hit["monitors"][0]["events"]
    assert event["link_index"] == 4 and hit["monitors"][0]["score"]["detected"] == 1
    (row,) = csv.DictReader(rows.open())
    assert row["log"] == hit["log"] and float(row["t_detect_s"]) == pytest.approx(event["t_detect_s"], abs=1e-6)
