"""Long logs (issue 16): `collide analyze` end to end on 10 min, 1 h and 10 h of a 1 kHz log,
samples/s and peak anonymous memory (RssAnon), one fresh child process per log.

    python benchmarks/bench_stream.py                         # 600k and 3.6M samples, /joint_states only
    python benchmarks/bench_stream.py --samples 600000 3600000 36000000
    python benchmarks/bench_stream.py --full                  # bench_replay's whole layout (10 signals + truth)
    python benchmarks/bench_stream.py --extra --plot /tmp/p.png --out-mcap /tmp/o.mcap
    python benchmarks/bench_stream.py --format rosbag2 --samples 600000   # the same log as a rosbag2 folder

--format rosbag2 copies the log's ROS 2 messages (CDR bytes as they are) into a rosbag2 sqlite3
folder with rosbags' Writer (cached next to the log): it is read by rosbags' AnyReader, message by
message (collide.io.bags), not by the MCAP fast path. The folder has no collide metadata, so the
signals are the default JointState bindings and there is no ground truth.

The logs are bench_replay's tiled log (benchmarks/longlog.py writes it fast, byte for byte the
same file), by default with /joint_states (q, dq, tau_J) and the contacts only, so that the
10-hour one (36M samples) fits the disk: 6.6 GB of log, ~9 GB of spilled series while it is
analysed (collide.spill, in TMPDIR). Peak RssAnon is sampled every 20 ms in the child
(bench_replay.run_cli); the file pages of the mapped log and of the spilled series are not
anonymous memory. CPU s is the child's user + system time (steadier than wall on a shared machine). Nothing is asserted: the target (issue 16) is <= 1 GB at 1 h and at 10 h,
and flat CPU time per sample.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rich.console import Console
from rich.table import Table

import bench_replay as br
import longlog


def as_rosbag2(log: Path) -> Path:
    """The log's ROS 2 CDR channels copied into a rosbag2 sqlite3 folder (rosbags' Writer), cached."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = log.with_suffix(".rosbag2")
    if (out / "metadata.yaml").is_file():
        return out
    ts = get_typestore(Stores.LATEST)
    tmp = out.with_name(out.name + ".part")
    if tmp.exists():
        import shutil

        shutil.rmtree(tmp)
    with open(log, "rb") as f, Writer(tmp, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict[int, object] = {}
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding != "cdr" or schema is None or schema.name not in ts.types:
                continue
            if channel.id not in conns:
                conns[channel.id] = w.add_connection(channel.topic, schema.name, typestore=ts)
            w.write(conns[channel.id], msg.log_time, msg.data)
    tmp.rename(out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[600_000, 3_600_000])
    ap.add_argument("--full", action="store_true", help="bench_replay's whole layout, not /joint_states only")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench")
    ap.add_argument(
        "--format",
        choices=["mcap", "rosbag2"],
        default="mcap",
        help="the log as written, or copied to a rosbag2 folder",
    )
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more analyze options (last)")
    args = ap.parse_args()
    table = Table(title="collide analyze end to end (fresh process, 1 kHz, 7-DoF Panda, default monitor)",
                  title_justify="left")  # fmt: skip
    for col in ("log", "samples", "log MB", "wall s", "samples/s", "CPU s", "CPU µs/sample", "peak RSS MB",
                "peak RssAnon MB", "events"):  # fmt: skip
        table.add_column(col, justify="left" if col == "log" else "right")
    console = Console(width=150)
    for n in args.samples:
        path, made = longlog.cached_log_fast(args.cache, n, joints_only=not args.full)
        if made:
            console.print(f"wrote {path} in {made['write_s']:.0f} s")
        if args.format == "rosbag2":
            path = as_rosbag2(path)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "a.json"
            wall, rss, code, anon, cpu = br.run_cli(["analyze", str(path), "--json", str(out), *args.extra])
            events = str(br.analyze_events(out)) if code == 0 else f"exit {code}"
        table.add_row(path.name, f"{n:,}", f"{_size(path) / 1e6:.0f}", f"{wall:.1f}", br._rate(n, wall),
                      f"{cpu:.1f}", f"{cpu / n * 1e6:.2f}", f"{rss:.0f}", f"{anon:.0f}", events)  # fmt: skip
        console.print(table)


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size


if __name__ == "__main__":
    main()
