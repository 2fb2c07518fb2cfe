"""Logs and outputs behind URLs: a real S3 API server (moto's server mode) and a real HTTP server on 127.0.0.1."""

from __future__ import annotations

import functools
import http.server
import json
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from collide.batch import expand_logs
from collide.errors import LogReadError
from collide.io import read_log
from collide.io.remote import url_of
from test_batch import _free_log, _hit_log, _rosbag2

boto3 = pytest.importorskip("boto3")
moto_server = pytest.importorskip("moto.server")
pytest.importorskip("s3fs")

BUCKET = "fleet"


def test_url_of_tells_urls_from_local_paths() -> None:
    assert url_of("s3://b/run/a.mcap") == "s3://b/run/a.mcap"
    assert url_of(Path("s3://b/run/a.mcap")) == "s3://b/run/a.mcap"  # Path collapses '//'
    assert url_of("https://host/x/") == "https://host/x/"
    assert url_of("/data/a.mcap") is None and url_of("logs/a.mcap") is None
    assert url_of("file:///data/a.mcap") is None and url_of("C:/logs/a.mcap") is None


@pytest.fixture(scope="module")
def s3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """A moto S3 server on 127.0.0.1 (a free port), reached through the standard AWS_* environment.

    s3://fleet/run/ holds a.mcap (a hit), sub/b.mcap (no hit), notes.txt, .hidden/x.mcap and a
    rosbag2 folder bag2/; the same files are kept locally to compare with.
    """
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {"AWS_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ACCESS_KEY_ID": "testing",
           "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}  # fmt: skip
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    d = tmp_path_factory.mktemp("s3")
    local = {"a.mcap": _hit_log(d / "a.mcap"), "sub/b.mcap": _free_log(d / "b.mcap"), "bag2": _rosbag2(d / "bag2")}
    client = boto3.client("s3")
    client.create_bucket(Bucket=BUCKET)
    client.upload_file(str(local["a.mcap"]), BUCKET, "run/a.mcap")
    client.upload_file(str(local["sub/b.mcap"]), BUCKET, "run/sub/b.mcap")
    client.upload_file(str(local["a.mcap"]), BUCKET, "run/.hidden/x.mcap")
    client.put_object(Bucket=BUCKET, Key="run/notes.txt", Body=b"not a log\n")
    client.put_object(Bucket=BUCKET, Key="docs/readme.txt", Body=b"not a log\n")
    for f in sorted(local["bag2"].iterdir()):
        client.upload_file(str(f), BUCKET, f"run/bag2/{f.name}")
    try:
        yield local
    finally:
        server.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_a_prefix_is_a_folder_globs_match_and_nothing_found_is_one_error(s3: dict[str, Path]) -> None:
    run = f"s3://{BUCKET}/run"
    assert expand_logs([f"{run}/"]) == [f"{run}/a.mcap", f"{run}/bag2", f"{run}/sub/b.mcap"]
    assert expand_logs([f"{run}/*.mcap"]) == [f"{run}/a.mcap"]
    assert expand_logs([f"{run}/**/*.mcap"]) == [f"{run}/a.mcap", f"{run}/bag2", f"{run}/sub/b.mcap"]
    assert expand_logs([f"{run}/a.mcap", f"{run}/"])[0] == f"{run}/a.mcap"  # order kept, duplicates go
    with pytest.raises(LogReadError, match="no logs match"):
        expand_logs([f"{run}/*.bag"])
    with pytest.raises(LogReadError, match="no such object or folder"):  # an S3 prefix with no keys
        expand_logs([f"s3://{BUCKET}/nothing/"])
    with pytest.raises(LogReadError, match="holds no logs"):
        expand_logs([f"s3://{BUCKET}/docs/"])


def test_a_log_read_from_s3_equals_the_local_one(s3: dict[str, Path]) -> None:
    remote, local = read_log(f"s3://{BUCKET}/run/a.mcap"), read_log(s3["a.mcap"])
    assert remote.path == f"s3://{BUCKET}/run/a.mcap"
    assert remote.n_samples == local.n_samples == 401 and remote.t_ns.tolist() == local.t_ns.tolist()
    for name, values in local.signals.items():
        assert (remote[name] == values).all(), name
    bag = read_log(f"s3://{BUCKET}/run/bag2")
    assert bag.n_samples == 50 and bag.path.startswith(f"s3://{BUCKET}/run/bag2/")
    with pytest.raises(LogReadError, match="no such object") as err:
        read_log(f"s3://{BUCKET}/run/missing.mcap")
    assert "\n" not in str(err.value)


def _app():  # type: ignore[no-untyped-def]
    from collide.cli import app

    return app


@pytest.mark.slow
def test_analyze_an_s3_folder_writes_to_s3_the_report_of_a_local_run(s3: dict[str, Path], tmp_path: Path) -> None:
    run, out = f"s3://{BUCKET}/run/", f"s3://{BUCKET}/out"
    r = CliRunner().invoke(_app(), ["analyze", run, "--json", f"{out}/report.json", "--csv", f"{out}/events.csv",
                                    "--out-mcap", f"{out}/mcap", "-q"])  # fmt: skip
    assert r.exit_code == 0, r.output
    client = boto3.client("s3")
    remote = json.loads(client.get_object(Bucket=BUCKET, Key="out/report.json")["Body"].read())
    local_logs = [str(s3["a.mcap"]), str(s3["bag2"]), str(s3["sub/b.mcap"])]
    r = CliRunner().invoke(_app(), ["analyze", *local_logs, "--json", str(tmp_path / "local.json"), "-q"])
    assert r.exit_code == 0, r.output
    local = json.loads((tmp_path / "local.json").read_text())
    assert [d["log"] for d in remote["logs"]] == [f"{run}a.mcap", f"{run}bag2/bag2.mcap", f"{run}sub/b.mcap"]
    for doc in (remote, local):
        for d in doc["logs"]:
            d.pop("log")
            for m in d["monitors"]:
                m.pop("compute_s")
    assert remote == local and remote["logs"][0]["monitors"][0]["events"]
    keys = {o["Key"] for o in client.list_objects_v2(Bucket=BUCKET, Prefix="out/")["Contents"]}
    assert {
        "out/events.csv",
        "out/mcap/a.collide.mcap",
        "out/mcap/bag2.collide.mcap",
        "out/mcap/b.collide.mcap",
    } <= keys
    one = CliRunner().invoke(_app(), ["analyze", f"{run}a.mcap", "--plot", f"{out}/a.png", "-q"])
    assert one.exit_code == 0, one.output
    png = client.get_object(Bucket=BUCKET, Key="out/a.png")["Body"].read()
    assert png.startswith(b"\x89PNG")
    missing = CliRunner().invoke(_app(), ["analyze", f"{run}none.mcap"])
    assert missing.exit_code == 1 and "error:" in missing.output and "no such object" in missing.output
    assert "Traceback" not in missing.output


@pytest.fixture
def http_root(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """A real HTTP server on 127.0.0.1 listing tmp_path (http.server's folder index)."""
    handler = functools.partial(_QuietHandler, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/", tmp_path
    finally:
        server.shutdown()
        thread.join()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


def test_an_http_folder_is_searched_without_following_a_link_loop(http_root: tuple[str, Path]) -> None:
    url, root = http_root
    (root / "day1").mkdir()
    _hit_log(root / "day1" / "a.mcap")
    (root / "day1" / "loop").symlink_to(root / "day1")  # served as day1/loop/, day1/loop/loop/, ...
    assert expand_logs([url]) == [f"{url}day1/a.mcap"]
    rec = read_log(f"{url}day1/a.mcap")
    assert rec.n_samples == 401 and rec.path == f"{url}day1/a.mcap"


def test_compare_and_calibrate_take_s3_folders_and_globs_as_analyze_does(s3: dict[str, Path], tmp_path: Path) -> None:
    """compare on s3://.../run/ (a folder) gives the rows of compare on the same logs read locally, and
    calibrate-threshold on an S3 glob writes the thresholds of the local file."""
    run = f"s3://{BUCKET}/run/"
    local_logs = [str(s3["a.mcap"]), str(s3["bag2"]), str(s3["sub/b.mcap"])]
    docs = []
    for args, name in (([run], "remote"), (local_logs, "local")):
        out = tmp_path / f"{name}.json"
        r = CliRunner().invoke(_app(), ["compare", *args, "-m", "momentum", "--json", str(out), "-q"])
        assert r.exit_code == 0, r.output
        doc = json.loads(out.read_text())
        for row in doc["monitors"]:
            row.pop("us_per_sample", None)
        docs.append(doc["monitors"])
    assert docs[0] == docs[1] and docs[0][0]["name"] == "momentum"
    texts = []
    for arg, name in ((f"s3://{BUCKET}/run/sub/*.mcap", "remote"), (str(s3["sub/b.mcap"]), "local")):
        out = tmp_path / f"{name}.toml"
        r = CliRunner().invoke(_app(), ["calibrate-threshold", arg, "--out", str(out), "-m", "momentum", "-q"])
        assert r.exit_code == 0, r.output
        texts.append([ln for ln in out.read_text().splitlines() if ln and not ln.startswith("#")])
    assert texts[0] == texts[1] and any(ln.startswith("threshold = ") for ln in texts[0])
