"""compare on analyze result files (collide.merge): the merge is the sum of its parts; CSV, JSON and
Markdown exports; bad result files are one-line errors.

Three logs from collide's simulator (impacts on links 6 and 4, a collision-free move, 500 Hz),
analysed through the CLI into a one-log result file and a several-log ({"logs": [...]}) one.
"""

from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.cli import app
from collide.errors import ConfigError
from collide.merge import merge_files, merged_csv, merged_json, merged_markdown, table_rows

runner = CliRunner()


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory, panda) -> dict[str, Path]:
    from collide.sim.presets import preset
    from collide.simulate import simulate, write_log

    folder = tmp_path_factory.mktemp("merge")
    logs = {}
    for name, preset_name, duration, seed in (("hit6", "link6-impact", 1.6, 0), ("hit4", "link4-impact", 1.5, 1),
                                              ("free", "free-motion", 1.0, 0)):  # fmt: skip
        sc = replace(preset(preset_name, panda), duration_s=duration, rate_hz=500.0)
        logs[name] = write_log(simulate(sc, seed=seed, robot=panda), folder / f"{name}.mcap")
    one, two = folder / "one.json", folder / "two.json"
    r = runner.invoke(app, ["analyze", str(logs["hit6"]), "-m", "momentum", "-m", "energy", "--json", str(one), "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["analyze", str(logs["hit4"]), str(logs["free"]), "-m", "momentum", "-m", "energy",
                            "--json", str(two), "-q"])  # fmt: skip
    assert r.exit_code == 0, r.output
    return {"one": one, "two": two, **logs}


def _log_docs(path: Path) -> list[dict]:
    doc = json.loads(path.read_text())
    return doc.get("logs", [doc])


@pytest.mark.slow
def test_merge_is_the_sum_of_the_parts(results):
    docs = _log_docs(results["one"]) + _log_docs(results["two"])
    assert "logs" in json.loads(results["two"].read_text())  # the several-log layout
    merged = merge_files([results["one"], results["two"]])
    assert merged.logs == tuple(d["log"] for d in docs) and len(merged.logs) == 3
    assert [r.monitor for r in merged.rows] == ["momentum", "energy"]
    for row in merged.rows:
        parts = [m for d in docs for m in d["monitors"] if m["name"] == row.monitor]
        scores = [m["score"] for m in parts]
        assert row.logs_run == 3 and row.logs_scored == 3
        assert row.events_per_log == tuple(len(m["events"]) for m in parts)
        assert row.events == sum(row.events_per_log)
        for key in ("detected", "missed", "false", "link_correct", "link_total"):
            assert getattr(row.score, key) == sum(s[key] for s in scores), key
        delays = [c["delay_ms"] for s in scores for c in s["contacts"] if c["detected"]]
        assert sorted(d * 1e3 for d in row.score.delays_s) == sorted(delays) and len(delays) == row.score.detected
        assert row.score.delay_ms_median == pytest.approx(float(np.median(delays)))
        assert row.score.delay_ms_max == pytest.approx(max(s["delay_ms_max"] for s in scores if s["delay_ms_max"]))
        assert row.samples == sum(d["n_samples"] for d in docs)
    momentum, energy = merged.rows
    # two impacts found on the right link, nothing on the free move
    assert (momentum.score.detected, momentum.score.missed, momentum.score.false) == (2, 0, 0)
    assert momentum.events_per_log == (1, 1, 0)
    assert momentum.link_accuracy == 1.0
    assert energy.link_accuracy is None and not energy.isolates  # energy names no link
    # merging a file with itself counts its logs twice, and says so
    twice = merge_files([results["one"], results["one"]])
    assert twice.rows[0].score.detected == 2 * merge_files([results["one"]]).rows[0].score.detected
    assert any("given more than once" in n for n in twice.notes)


@pytest.mark.slow
def test_exports_csv_json_markdown(results):
    merged = merge_files([results["one"], results["two"]], monitors=["momentum"])
    assert [r.monitor for r in merged.rows] == ["momentum"]
    rows = table_rows(merged)
    assert list(csv.reader(io.StringIO(merged_csv(merged)))) == rows
    doc = json.loads(merged_json(merged))
    assert doc["monitors"][0]["detected"] == 2 and doc["logs"] == list(merged.logs)
    assert len(doc["per_log"]) == 3
    md = merged_markdown(merged)
    table = [line for line in md.splitlines() if line.startswith("|")]
    assert len(table) == 2 + len(merged.rows)  # header, alignment, one row per monitor
    cells = [re.split(r"(?<!\\)\|", line)[1:-1] for line in table]  # split on unescaped pipes
    assert all(line.endswith("|") for line in table)
    assert all(len(c) == len(rows[0]) for c in cells)
    assert all(re.fullmatch(r" -{3,}:? ", c) for c in cells[1])
    assert [c.strip() for c in cells[0]] == rows[0]
    assert [c.strip() for c in cells[2]] == [v or "–" for v in rows[1]]
    for i, log in enumerate(merged.logs, start=1):
        assert f"{i}. `{log}`" in md


@pytest.mark.slow
def test_compare_cli_on_result_files(tmp_path, results):
    outs = {k: tmp_path / f"m.{k}" for k in ("json", "csv", "md")}
    r = runner.invoke(app, ["compare", str(results["one"]), str(results["two"]),
                            "--json", str(outs["json"]), "--csv", str(outs["csv"]), "--md", str(outs["md"])])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "3 logs merged from 2 result files" in r.stdout and "momentum" in r.stdout
    assert json.loads(outs["json"].read_text())["monitors"][0]["monitor"] == "momentum"
    assert outs["csv"].read_text().splitlines()[0].startswith("monitor,logs_run")
    assert outs["md"].read_text().startswith("## collide results: 3 logs")
    r = runner.invoke(app, ["compare", str(results["one"]), str(results["hit4"])])
    assert r.exit_code == 1 and "not both" in r.output
    r = runner.invoke(app, ["compare", str(results["one"]), "--thresholds", str(tmp_path / "t.toml")])
    assert r.exit_code == 1 and "--thresholds: for logs only" in r.output
    r = runner.invoke(app, ["compare", str(results["one"]), "-m", "velocity"])
    assert r.exit_code == 1 and "not in the result files (monitors: momentum, energy)" in r.output


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not json at all", "is not JSON"),
        ("", "is not JSON"),
        ('{"robot": "panda"}', 'lacks "log" or a "monitors" list'),
        ("[]", "no log in it"),
        ('{"logs": 3}', '"logs" is not a list'),
        ("[1, 2]", "log 1 is a int, expected an object"),
        ('{"log": "x.mcap", "monitors": [{"events": []}]}', "has no name"),
        (
            '{"log": "x.mcap", "monitors": [{"name": "momentum", "events": [], "score": {"detected": "2"}}]}',
            "\"detected\" is '2', expected a count",
        ),
        (
            '{"log": "x.mcap", "monitors": [{"name": "momentum", "events": [{"link_index": "6"}]}]}',
            "\"link_index\" is '6', expected a count",
        ),
    ],
)
def test_bad_result_files_are_one_line_config_errors(tmp_path, text, message):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        merge_files([bad])
    assert "\n" not in str(err.value) and "analyze LOG --json" in str(err.value)
    r = runner.invoke(app, ["compare", str(bad)])
    assert r.exit_code == 1 and r.output.count("\n") == 1 and r.output.startswith("error:")


@pytest.mark.slow
def test_failed_logs_are_named_not_merged(tmp_path, results):
    only_failed = tmp_path / "failed.json"
    only_failed.write_text(json.dumps({"logs": [], "failed": [{"log": "broken.mcap", "error": "damaged"}]}))
    merged = merge_files([results["one"], only_failed])
    assert merged.logs == (json.loads(results["one"].read_text())["log"],)
    assert any("broken.mcap" in n for n in merged.notes)
    with pytest.raises(ConfigError, match="every log failed"):
        merge_files([only_failed])
    with pytest.raises(ConfigError, match="not found"):
        merge_files([tmp_path / "missing.json"])


@pytest.mark.slow
def test_compare_and_merge_give_the_same_scores_on_the_same_logs(results, tmp_path):
    """One Score type: compare on the logs and merge of their analyze results pool the same contacts."""
    out, merged_out = tmp_path / "compare.json", tmp_path / "merged.json"
    logs = [str(results[k]) for k in ("hit6", "hit4", "free")]
    r = runner.invoke(app, ["compare", *logs, "-m", "momentum", "-m", "energy", "--json", str(out), "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["compare", str(results["one"]), str(results["two"]), "--json", str(merged_out), "-q"])
    assert r.exit_code == 0, r.output
    compared = {m["name"]: m for m in json.loads(out.read_text())["monitors"]}
    merged = {m["monitor"]: m for m in json.loads(merged_out.read_text())["monitors"]}
    assert set(merged) == {"momentum", "energy"} <= set(compared)
    for name, row in merged.items():
        for key in ("detected", "missed", "false", "delay_ms_median", "delay_ms_max", "lag_ms_median", "link_accuracy"):
            assert row[key] == compared[name][key], (name, key)  # exactly: the same pooled numbers
    assert merged["momentum"]["link_accuracy"] == 1.0 and merged["momentum"]["detected"] == 2
    assert merged["energy"]["link_accuracy"] is None  # energy names no link (eq. 27 is a scalar)
