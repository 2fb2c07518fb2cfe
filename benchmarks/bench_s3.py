"""Logs in object storage on a cluster, by hand (issue 16, items 3 and 4): a real S3 API server
(moto's server mode) on 127.0.0.1, the shipped sample logs and bench_replay's 600k-sample log
uploaded as s3://fleet/run/, then

    collide analyze s3://fleet/run/ --cluster local --jobs 2 --json s3://fleet/out/report.json
    collide analyze LOCAL_COPY_OF_THE_FOLDER/ --json local.json

and the report read back from S3 compared with the local one (compute_s, a wall time, and the
log names aside). Needs `pip install ".[cluster]"` and moto[server]; nothing is asserted.

    python benchmarks/bench_s3.py --cache /tmp/collide-bench
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import boto3
from moto.server import ThreadedMotoServer

ROOT = Path(__file__).resolve().parent.parent
BUCKET = "fleet"


def comparable(doc: object) -> object:
    """The report without what differs between a local and an S3 run: wall times and log names."""
    if isinstance(doc, dict):
        return {k: comparable(v) for k, v in doc.items() if k not in ("compute_s", "log", "path")}
    if isinstance(doc, list):
        return [comparable(v) for v in doc]
    return doc


def timed(cmd: list[str], env: dict[str, str]) -> float:
    """Wall seconds of `collide CMD` in a child process (its tables go to this terminal)."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "collide.cli", *cmd], env=env, check=True)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench",
                    help="bench_replay's cache: its 600k-sample log is added when present")  # fmt: skip
    args = ap.parse_args()
    logs = sorted((ROOT / "sample_logs").glob("*.mcap")) + sorted(args.cache.glob("replay-600000-*.mcap"))
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # the server's line per request
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {**os.environ, "AWS_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ACCESS_KEY_ID": "testing",
           "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}  # fmt: skip
    os.environ.update(env)
    try:
        client = boto3.client("s3")
        client.create_bucket(Bucket=BUCKET)
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / "run"
            folder.mkdir()
            for log in logs:
                client.upload_file(str(log), BUCKET, f"run/{log.name}")
                shutil.copyfile(log, folder / log.name)
            size = sum(p.stat().st_size for p in logs) / 1e6
            print(f"{len(logs)} logs ({size:.0f} MB) in s3://{BUCKET}/run/ on the S3 server at {host}:{port}")
            local_json = Path(tmp) / "local.json"
            local_s = timed(["analyze", f"{folder}/", "--json", str(local_json)], env)
            cluster_s = timed(["analyze", f"s3://{BUCKET}/run/", "--cluster", "local", "--jobs", "2",
                               "--json", f"s3://{BUCKET}/out/report.json"], env)  # fmt: skip
            remote = json.loads(client.get_object(Bucket=BUCKET, Key="out/report.json")["Body"].read())
            local = json.loads(local_json.read_text())
    finally:
        server.stop()
    events = sum(len(m["events"]) for log in remote["logs"] for m in log["monitors"])
    print(f"in process, local folder: {local_s:.1f} s wall; S3 folder on --cluster local --jobs 2, "
          f"report to S3: {cluster_s:.1f} s wall (the LocalCluster's start included)")  # fmt: skip
    print(f"logs in the S3 report: {len(remote['logs'])}, events: {events}; equal to the local report "
          f"(compute_s and log names aside): {comparable(remote) == comparable(local)}")  # fmt: skip


if __name__ == "__main__":
    main()
