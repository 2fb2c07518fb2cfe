"""analyze on a real Dask distributed cluster (a LocalCluster of 2 worker processes on 127.0.0.1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from collide.batch import AnalysisJob, analyze_logs, analyze_on_cluster, cluster_model_loads
from collide.errors import ConfigError
from collide.report import analysis_dict
from sources_guard import check_unchanged
from test_batch import _free_log, _hit_log

distributed = pytest.importorskip("distributed")


def _doc(outcome) -> object:  # type: ignore[no-untyped-def]
    if outcome.analysis is None:
        return outcome.error
    doc = analysis_dict(outcome.analysis)
    for m in doc["monitors"]:
        m.pop("compute_s")  # wall time
    return doc


@pytest.mark.slow
def test_a_local_cluster_of_two_workers_gives_the_local_results_and_loads_the_model_once_per_worker(
    tmp_path: Path,
) -> None:
    paths = [_hit_log(tmp_path / "hit.mcap"), _free_log(tmp_path / "free.mcap"), _hit_log(tmp_path / "b.mcap", 0.6)]
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    paths.insert(2, tmp_path / "broken.mcap")
    paths += [_free_log(tmp_path / f"free{i}.mcap") for i in range(3)]
    job = AnalysisJob(keep_series=False)
    serial = analyze_logs(paths, job)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
        on_cluster = analyze_logs(paths, job, cluster=lc.scheduler_address)
        with distributed.Client(lc) as client:
            loads = client.run(cluster_model_loads)
    check_unchanged()  # the workers imported the code this process runs
    assert [o.path for o in on_cluster] == paths  # input order
    assert [_doc(o) for o in on_cluster] == [_doc(o) for o in serial]
    assert on_cluster[2].error is not None and on_cluster[0].analysis.monitors[0].events
    assert len(loads) == 2 and sum(loads.values()) <= 2 and all(n <= 1 for n in loads.values()), loads


@pytest.mark.slow
def test_analyze_cluster_local_writes_the_json_of_a_local_run(tmp_path: Path) -> None:
    from collide.cli import app

    logs = [str(_hit_log(tmp_path / "hit.mcap")), str(_free_log(tmp_path / "free.mcap"))]
    r = CliRunner().invoke(app, ["analyze", *logs, "--json", str(tmp_path / "local.json")])
    assert r.exit_code == 0, r.output
    c = CliRunner().invoke(app, ["analyze", *logs, "--cluster", "local", "--jobs", "2",
                                 "--json", str(tmp_path / "cluster.json")])  # fmt: skip
    assert c.exit_code == 0, c.output
    check_unchanged()
    docs = [json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "cluster")]
    for doc in docs:
        for d in doc["logs"]:
            for m in d["monitors"]:
                m.pop("compute_s")
    assert docs[0] == docs[1] and docs[0]["logs"][0]["monitors"][0]["events"]
    assert r.output.splitlines()[-6:] == c.output.splitlines()[-6:]  # the same summary table


def test_an_unreachable_scheduler_is_one_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot reach a Dask scheduler"):
        analyze_on_cluster([tmp_path / "a.mcap"], AnalysisJob(), "tcp://127.0.0.1:9", connect_timeout_s=1)
