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
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bench_replay import _CHILD, cached_log


def run_cli_cpu(args: list[str]) -> tuple[float, float, int, float]:
    """(wall s, CPU s, exit code, peak RssAnon MB of the command's own process) of `collide ARGS`.

    CPU is user + system time of the child and every descendant it waited for (os.wait4: the
    --jobs pool and the LocalCluster's workers are joined before it exits): on a shared machine
    it is a steadier measure of the work than the wall clock.
    """
    with tempfile.NamedTemporaryFile("r", suffix=".rss") as rss_file:
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, rss_file.name, *args],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
        assert proc.stderr is not None
        err = proc.stderr.read()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        text = Path(rss_file.name).read_text().split()
    if proc.returncode != 0:
        print(err.decode()[-2000:], file=sys.stderr)
    anon = float(text[1]) / 1024.0 if len(text) == 2 else float("nan")
    return wall, usage.ru_utime + usage.ru_stime, proc.returncode, anon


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
    for col in ("workers", "logs", "samples", "wall s", "samples/s", "CPU s", "CPU µs/sample",
                "marginal wall µs/sample", "marginal CPU µs/sample", "peak RssAnon MB"):  # fmt: skip
        table.add_column(col, justify="left" if col == "workers" else "right")
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for i in range(args.logs):
            link = Path(tmp) / f"arm{i:03d}.mcap"
            os.link(src, link)
            logs.append(str(link))
        half = logs[: args.logs // 2]
        for label, extra in runs:
            walls, cpus = {}, {}
            for batch in (half, logs):
                wall, cpu, code, anon = run_cli_cpu(
                    ["analyze", *batch, "--json", str(Path(tmp) / "out.json"), "-q", *extra]
                )
                walls[len(batch)] = wall if code == 0 else float("nan")
                cpus[len(batch)] = cpu if code == 0 else float("nan")
            k = args.logs - len(half)
            m_wall = (walls[args.logs] - walls[len(half)]) / (k * args.samples)
            m_cpu = (cpus[args.logs] - cpus[len(half)]) / (k * args.samples)
            for n_logs in (len(half), args.logs):
                n = n_logs * args.samples
                last = n_logs == args.logs
                table.add_row(label if not last else "", str(n_logs), f"{n:,}", f"{walls[n_logs]:.1f}",
                              _rate(n, walls[n_logs]), f"{cpus[n_logs]:.1f}", f"{cpus[n_logs] / n * 1e6:.2f}",
                              f"{m_wall * 1e6:.2f}" if last else "", f"{m_cpu * 1e6:.2f}" if last else "",
                              f"{anon:.0f}" if last else "")  # fmt: skip
    console.print(table)
    console.print(f"log: {src} (hard-linked {args.logs} times); os.cpu_count() = {os.cpu_count()}; "
                  f"load average {os.getloadavg()[0]:.1f} at the end")  # fmt: skip


if __name__ == "__main__":
    main()
