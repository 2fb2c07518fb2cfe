"""Fleet scaling (issue 16): many logs through `collide analyze` on 1 and 2 workers, locally and on a
Dask LocalCluster, and the marginal cost per sample that docs/scaling.md extrapolates from.

    python benchmarks/bench_cluster.py                 # 8 logs of 60k samples (1 min at 1 kHz each)
    python benchmarks/bench_cluster.py --logs 4 --samples 60000

The logs are hard links to bench_replay's cached 1 kHz flexible-Panda log (default monitor
link-momentum, with isolation), so every run reads the same bytes. Each command runs in a fresh
child Python (imports, robot model and, for --cluster local, the cluster's start included). The
marginal cost is (wall(2K logs) - wall(K logs)) / (K * samples): what one more log costs once the
process (and the cluster) is up. Wall clock, one run each, on a shared machine; nothing asserted.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bench_replay import cached_log, run_cli


def _rate(n: float, s: float) -> str:
    return f"{n / s:,.0f}" if s > 0 else "–"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=8, help="logs in the larger batch (the smaller has half)")
    ap.add_argument("--samples", type=int, default=60_000, help="samples per log (1 kHz)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench")
    args = ap.parse_args()
    console = Console(width=140)
    src, _ = cached_log(args.cache, args.samples)
    runs = (("in process, 1 worker", []), ("--jobs 2 (process pool)", ["--jobs", "2"]),
            ("--cluster local --jobs 1", ["--cluster", "local", "--jobs", "1"]),
            ("--cluster local --jobs 2", ["--cluster", "local", "--jobs", "2"]))  # fmt: skip
    table = Table(title=f"collide analyze on many logs of {args.samples:,} samples (1 kHz, link-momentum + isolation)",
                  title_justify="left")  # fmt: skip
    for col in ("workers", "logs", "samples", "wall s", "samples/s", "marginal µs/sample", "marginal samples/s",
                "peak RssAnon MB"):  # fmt: skip
        table.add_column(col, justify="left" if col == "workers" else "right")
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for i in range(args.logs):
            link = Path(tmp) / f"arm{i:03d}.mcap"
            os.link(src, link)
            logs.append(str(link))
        half = logs[: args.logs // 2]
        for label, extra in runs:
            walls = {}
            for batch in (half, logs):
                wall, _, code, anon = run_cli(["analyze", *batch, "--json", str(Path(tmp) / "out.json"), "-q", *extra])
                walls[len(batch)] = wall if code == 0 else float("nan")
            k = args.logs - len(half)
            marginal = (walls[args.logs] - walls[len(half)]) / (k * args.samples)
            n = args.logs * args.samples
            table.add_row(label, str(args.logs), f"{n:,}", f"{walls[args.logs]:.1f}", _rate(n, walls[args.logs]),
                          f"{marginal * 1e6:.2f}", _rate(1.0, marginal), f"{anon:.0f}")  # fmt: skip
            table.add_row("", str(len(half)), f"{len(half) * args.samples:,}", f"{walls[len(half)]:.1f}",
                          _rate(len(half) * args.samples, walls[len(half)]), "", "", "")  # fmt: skip
    console.print(table)
    console.print(f"log: {src} (hard-linked {args.logs} times); os.cpu_count() = {os.cpu_count()}")


if __name__ == "__main__":
    main()
