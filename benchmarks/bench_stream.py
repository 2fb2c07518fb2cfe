"""Long logs (issue 16): `collide analyze` end to end on 10 min, 1 h and 10 h of a 1 kHz log,
samples/s and peak anonymous memory (RssAnon), one fresh child process per log.

    python benchmarks/bench_stream.py                         # 600k and 3.6M samples, /joint_states only
    python benchmarks/bench_stream.py --samples 600000 3600000 36000000
    python benchmarks/bench_stream.py --full                  # bench_replay's whole layout (10 signals + truth)
    python benchmarks/bench_stream.py --extra --plot /tmp/p.png --out-mcap /tmp/o.mcap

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[600_000, 3_600_000])
    ap.add_argument("--full", action="store_true", help="bench_replay's whole layout, not /joint_states only")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench")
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
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "a.json"
            wall, rss, code, anon, cpu = br.run_cli(["analyze", str(path), "--json", str(out), *args.extra])
            events = str(br.analyze_events(out)) if code == 0 else f"exit {code}"
        table.add_row(path.name, f"{n:,}", f"{path.stat().st_size / 1e6:.0f}", f"{wall:.1f}", br._rate(n, wall),
                      f"{cpu:.1f}", f"{cpu / n * 1e6:.2f}", f"{rss:.0f}", f"{anon:.0f}", events)  # fmt: skip
        console.print(table)


if __name__ == "__main__":
    main()
