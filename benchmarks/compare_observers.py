"""Which observer to pick: every tau_ext observer side by side, docs/monitors.md's tables.

    python benchmarks/compare_observers.py [--out DIR] [--real DIR] [--quick]

Runs these collide commands (printed as they run) and prints two markdown tables from their
--json output:

1. a held-out realistic simulated set (Section VII-B effects on a rigid Panda, seeds of its own,
   1001-1099, never used elsewhere):
       collide simulate PRESET --effects realistic --seed S --out DIR/sim/NAME.mcap
   (hits on links 3-7 while moving, a push at rest, an orthogonal push; free runs to calibrate
   on and a held-out free run for false events), then
       collide calibrate-threshold DIR/sim/cal-*.mcap -m M ... -o DIR/thresholds.toml
       collide compare DIR/sim/hit-*.mcap DIR/sim/free-*.mcap -m M ... --thresholds DIR/thresholds.toml --json DIR/sim.json
2. the four real Franka files (franka-tactile, 60 glove-labelled touches at rest, tau_J):
       collide compare REAL/touch_*.csv -m M ... --json DIR/real.json  (auto thresholds)

M: the momentum family, the velocity and direct estimates, and ext_observer's four
(disturbance, sliding-mode, kalman, filtered-dynamics), all at their defaults (K_O = 50 s^-1).
us/sample is compare's wall-clock cost per sample on this machine (shared: read it as a ranking).
--quick: two hits, one calibration run (a smoke run of the script itself).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

MONITORS = (
    "momentum",
    "link-momentum",
    "velocity",
    "direct",
    "disturbance",
    "sliding-mode",
    "kalman",
    "filtered-dynamics",
)
# (file stem, preset, seed): the held-out set
HITS = (
    ("hit-link3", "link3-impact", 1001),
    ("hit-link4", "link4-impact", 1002),
    ("hit-link5", "link5-impact", 1003),
    ("hit-link6", "link6-impact", 1004),
    ("hit-link7", "link7-impact", 1005),
    ("hit-at-rest", "hit-at-rest", 1006),
    ("hit-orthogonal", "orthogonal-force", 1007),
    ("hit-realistic", "realistic-impact", 1008),
)
CALIBRATION = (
    ("cal-free-1", "realistic-free", 1011),
    ("cal-free-2", "free-motion", 1012),
    ("cal-sine", "sine-free", 1013),
)
HELD_OUT_FREE = (("free-held-out", "realistic-free", 1021),)
REAL = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile"


def collide(*args: str) -> None:
    """Run one collide command in this interpreter's environment, echoing it; stop on failure."""
    print("$ collide " + " ".join(shlex.quote(a) for a in args), file=sys.stderr, flush=True)
    subprocess.run([sys.executable, "-c", "from collide.cli import main; main()", *args], check=True)


def monitor_args() -> list[str]:
    return [a for m in MONITORS for a in ("-m", m)]


def table(path: Path, title: str) -> str:
    """Markdown table of one compare --json result."""
    data = json.loads(path.read_text())
    rows = [
        f"**{title}** ({len(data['logs'])} logs)",
        "",
        "| monitor | µs/sample | detected | missed | false | delay median / max [ms] | link accuracy | at rest | orthogonal |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def num(x: object, fmt: str) -> str:
        return "–" if x is None else format(x, fmt)

    def frac(a: object, b: object) -> str:
        return "–" if not b else f"{a}/{b}"

    for m in data["monitors"]:
        if m["skipped"]:
            rows.append(f"| {m['name']} | skipped: {m['skipped']} | | | | | | | |")
            continue
        link = num(m["link_accuracy"], ".0%") if m["isolates"] else "no isolation"
        rows.append(
            f"| {m['name']} | {num(m['us_per_sample'], '.1f')} | {num(m['detected'], 'd')} | {num(m['missed'], 'd')} "
            f"| {num(m['false'], 'd')} | {num(m['delay_ms_median'], '.0f')} / {num(m['delay_ms_max'], '.0f')} | {link} "
            f"| {frac(m['at_rest_detected'], m['at_rest_total'])} | {frac(m['orthogonal_detected'], m['orthogonal_total'])} |"
        )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--real", type=Path, default=REAL, help="folder of the franka-tactile CSVs")
    ap.add_argument("--quick", action="store_true", help="two hits and one calibration run")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="collide-observers-"))
    sim = out / "sim"
    sim.mkdir(parents=True, exist_ok=True)
    hits, cal = (HITS[:2], CALIBRATION[:1]) if args.quick else (HITS, CALIBRATION)
    for stem, preset, seed in (*hits, *cal, *HELD_OUT_FREE):
        target = sim / f"{stem}.mcap"
        if not target.exists():
            collide("simulate", preset, "--effects", "realistic", "--seed", str(seed), "--out", str(target), "-q")
    thresholds = out / "thresholds.toml"
    collide(
        "calibrate-threshold",
        *(str(sim / f"{s}.mcap") for s, _, _ in cal),
        *monitor_args(),
        "-o",
        str(thresholds),
        "-q",
    )
    logs = [str(sim / f"{s}.mcap") for s, _, _ in (*hits, *HELD_OUT_FREE)]
    collide("compare", *logs, *monitor_args(), "--thresholds", str(thresholds), "--json", str(out / "sim.json"), "-q")
    print(
        table(
            out / "sim.json",
            "Held-out realistic simulated set (rigid Panda, all VII-B effects, thresholds calibrated on other free runs)",
        )
    )
    real = sorted(args.real.glob("touch_*.csv"))
    if real:
        collide("compare", *map(str, real), *monitor_args(), "--json", str(out / "real.json"), "-q")
        print()
        print(table(out / "real.json", "Real Franka Panda (franka-tactile, tau_J, 200 Hz, auto thresholds)"))
    else:
        print(f"\n(no franka-tactile CSVs under {args.real}: real-data table skipped)", file=sys.stderr)


if __name__ == "__main__":
    main()
