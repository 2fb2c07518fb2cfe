"""The measured tables of the docs, in markdown: each doc table names the command that prints it.

    python benchmarks/doc_tables.py SECTION [SECTION ...]     # print those tables
    python benchmarks/doc_tables.py --list                    # the sections and where they go
    python benchmarks/doc_tables.py --write [SECTION ...]     # rewrite them in place in the docs
                                                              # (all: also bench_table1's, bench_isolate's)

Every table is deterministic (detections, delays, links, ground truth; no timings), computed from
the shipped sample logs, the franka-tactile data and fresh simulator runs, through the collide
commands (`collide compare/analyze/calibrate-threshold ... --json`, run in this interpreter) or
the public library (collide.simulate, collide.io.read). A doc table made here sits below a line

    Made by `python benchmarks/doc_tables.py SECTION`

and --write replaces the first markdown table after that line with the section's output.
tests/test_docs.py checks that every such command in the docs names a script (and section) that
exists.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"
REAL = ROOT.parent / "shared" / "datasets" / "franka-tactile"
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), SAMPLES / "README.md")
MADE_BY = re.compile(r"Made by `python benchmarks/doc_tables\.py ([a-z0-9-]+)`")

RIGID_LOGS = ("hit-moving.mcap", "hit-at-rest.mcap", "orthogonal-force.mcap", "free-motion.mcap")
# file -> preset, in the order of regenerate.sh
SAMPLE_PRESETS = {
    "hit-moving.mcap": "link4-impact",
    "hit-at-rest.mcap": "hit-at-rest",
    "orthogonal-force.mcap": "orthogonal-force",
    "free-motion.mcap": "free-motion",
    "flexible-realistic.mcap": "flexible-realistic",
    "flexible-free.mcap": "flexible-free",
    "hit-link6.mcap": "link6-impact",
}
ROBOT_PRESETS = (
    "link3-impact",
    "link4-impact",
    "link6-impact",
    "link-sweep",
    "hit-at-rest",
    "orthogonal-force",
    "realistic-impact",
    "flexible-ideal",
    "flexible-realistic",
    "free-motion",
    "realistic-free",
    "flexible-free",
    "multi-contact",
)


def collide(*args: str, cwd: Path | None = None) -> None:
    """Run one collide command in this interpreter's environment, echoing it on stderr; stop on failure."""
    print("$ collide " + " ".join(shlex.quote(a) for a in args), file=sys.stderr, flush=True)
    subprocess.run([sys.executable, "-c", "from collide.cli import main; main()", *args], check=True, cwd=cwd)


def _work() -> Path:
    return Path(tempfile.mkdtemp(prefix="collide-doc-tables-"))


def _num(x: object, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def _frac(a: object, b: object) -> str:
    return "–" if not b else f"{a}/{b}"


def _md(text: str) -> str:
    """A table cell: '|' and '*' escaped (the survey's ***** ratings would start emphasis)."""
    return text.replace("|", "\\|").replace("*", "\\*")


def _needs(needs: Sequence[str]) -> str:
    return ", ".join(n.replace("|", " or ") for n in needs)


def comparison_table(path: Path) -> str:
    """Markdown of one `collide compare --json` result: detections, delays, isolation, Table I ratings.

    No µs/sample column: wall clock on a shared machine is not reproducible (bench_monitors.py
    measures cost).
    """
    data = json.loads(path.read_text())
    rows = [
        "| monitor | needs | det | miss | false | delay med / max [ms] | link acc | at rest | orthogonal "
        "| Table I: cplx / mem / dual / overall |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in data["monitors"]:
        p = m.get("paper") or {}
        paper = (
            " / ".join(_md(p.get(k) or "–") for k in ("complexity", "memory", "dual_use", "overall"))
            if p.get("complexity")
            else "– / – / – / –"
        )
        name = f"{m['name']} (robot's own)" if m.get("reference") else m["name"]
        needs = _needs(m.get("needs") or [])
        if m["skipped"]:
            reason = m["skipped"].split(" (log has ")[0]
            rows.append(f"| {name} | {needs} | skipped: {_md(reason)} | | | | | | | {paper} |")
            continue
        link = _num(m["link_accuracy"], ".0%") if m["isolates"] else "no isolation"
        delay = f"{_num(m['delay_ms_median'], '.0f')} / {_num(m['delay_ms_max'], '.0f')}"
        rows.append(
            f"| {name} | {needs} | {_num(m['detected'], 'd')} | {_num(m['missed'], 'd')} | {_num(m['false'], 'd')} "
            f"| {delay} | {link} | {_frac(m['at_rest_detected'], m['at_rest_total'])} "
            f"| {_frac(m['orthogonal_detected'], m['orthogonal_total'])} | {paper} |"
        )
    return "\n".join(rows)


# ---- sections ----


def sample_rigid() -> str:
    """docs/monitors.md "On the shipped sample logs": compare on the four rigid ideal logs."""
    out = _work() / "rigid.json"
    collide("compare", *RIGID_LOGS, "--reference", "free-motion.mcap", "--json", str(out), "-q", cwd=SAMPLES)
    return comparison_table(out)


def sample_flexible() -> str:
    """docs/monitors.md, flexible joints: thresholds calibrated on flexible-free, compare on both."""
    work = _work()
    flex = work / "flex.toml"
    collide("calibrate-threshold", "flexible-free.mcap", "-m", "all", "-o", str(flex), "-q", cwd=SAMPLES)
    out = work / "flexible.json"
    collide(
        "compare", "flexible-realistic.mcap", "flexible-free.mcap", "--reference", "flexible-free.mcap",
        "--thresholds", str(flex), "--json", str(out), "-q", cwd=SAMPLES,
    )  # fmt: skip
    return comparison_table(out)


def real() -> str:
    """docs/monitors.md "On real data": compare on the four franka-tactile recordings, auto thresholds."""
    out = _work() / "real.json"
    collide("compare", *map(str, _real_logs()), "--json", str(out), "-q")
    return comparison_table(out)


def sample_files() -> str:
    """sample_logs/README.md: file, size, preset and what it is (from the preset and the file)."""
    from collide.simulate import PRESETS

    rows = ["| file | bytes | preset | model, effects | what |", "|---|---|---|---|---|"]
    for name, preset in SAMPLE_PRESETS.items():
        sc = PRESETS[preset]
        size = f"{(SAMPLES / name).stat().st_size:,}".replace(",", " ")
        model = ("flexible joints" if sc.flexible else "rigid") + (
            ", all VII-B effects" if sc.effects.active else ", ideal"
        )
        rows.append(f"| `{name}` | {size} | `{preset}` | {model} | {_md(sc.description)} |")
    return "\n".join(rows)


def _vec(v: Sequence[float], fmt: str) -> str:
    """(x, y, z) with typographic minus signs and no "-0.0"."""
    cells = [format(x, fmt) for x in v]
    return "(" + ", ".join((c.lstrip("-") if float(c) == 0 else c).replace("-", "−") for c in cells) + ")"


def sample_truth() -> str:
    """sample_logs/README.md "Ground truth": each log's contacts and its largest true |tau_ext| per joint."""
    import numpy as np

    from collide.io.read import read_log

    rows = [
        "| file | link | profile | t [s] | force_world_n | point_link_m | point_world_m | max \\|tau_ext\\| per joint |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in SAMPLE_PRESETS:
        rec = read_log(SAMPLES / name)
        gt = rec.ground_truth
        assert gt is not None and gt.tau_ext is not None, name
        peak = np.abs(gt.tau_ext).max(axis=0)
        tau = ", ".join("0" if x < 0.05 else f"{x:.1f}" for x in peak) if peak.max() > 0 else "0"
        stem = name.removesuffix(".mcap")
        if not gt.contacts:
            rows.append(f"| {stem} | — | — | — | — | — | — | {tau} |")
        for c in gt.contacts:
            force = math.sqrt(sum(f * f for f in c.force_world_n))
            rows.append(
                f"| {stem} | {c.link} ({c.link_index}) | {c.profile}, {force:.0f} N | "
                f"{c.t_start_s:.2f}–{c.t_end_s:.2f} | {_vec(c.force_world_n, '.1f')} | "
                f"{_vec(c.point_link_m, '.3f')} | {_vec(c.point_world_m, '.3f')} | {tau} |"
            )
    return "\n".join(rows)


def _events_row(log: str, mon: dict[str, Any], truth: str) -> str:
    events = mon.get("events") or []
    score = mon.get("score") or {}
    links = ", ".join(str(e["link_index"]) for e in events) or "–"
    peak = [max(abs(x) for x in col) for col in zip(*(e["peak_residual_nm"] for e in events))] if events else []
    delay = _num(score.get("delay_ms_median"), ".0f")
    return (
        f"| {log} | {mon['name']} | {len(events)} | {links} | {truth} | {delay} "
        f"| {', '.join(f'{x:.1f}' for x in peak) or '–'} | {mon['threshold_source'].split(':')[0]}: "
        f"{', '.join(f'{x:.2g}' for x in mon['thresholds'])} |"
    )


def sample_analyze() -> str:
    """sample_logs/README.md "What to expect": analyze on every sample log (momentum; link-momentum on
    the flexible ones, thresholds calibrated on flexible-free): events, isolated link vs the truth."""
    from collide.io.read import read_log

    work = _work()
    flex = work / "flex.toml"
    collide("calibrate-threshold", "flexible-free.mcap", "-m", "link-momentum", "-o", str(flex), "-q", cwd=SAMPLES)
    rigid = [n for n, p in SAMPLE_PRESETS.items() if not n.startswith("flexible")]
    flexible = [n for n in SAMPLE_PRESETS if n.startswith("flexible")]
    collide("analyze", *rigid, "-m", "momentum", "--json", str(work / "rigid.json"), "-q", cwd=SAMPLES)
    collide(
        "analyze", *flexible, "-m", "link-momentum", "--thresholds", str(flex), "--json", str(work / "flex.json"),
        "-q", cwd=SAMPLES,
    )  # fmt: skip
    rows = [
        "| file | monitor | events | link found (i_c, eq. 58) | true link | delay med [ms] "
        "| peak \\|μ\\| per joint in the events [Nm] | thresholds per joint [Nm] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    by_name: dict[str, str] = {}
    for part in ("rigid.json", "flex.json"):
        for log in json.loads((work / part).read_text())["logs"]:
            gt = read_log(SAMPLES / log["log"]).ground_truth
            truth = ", ".join(str(c.link_index) for c in gt.contacts) if gt is not None and gt.contacts else "–"
            by_name[log["log"]] = "\n".join(_events_row(log["log"], m, truth) for m in log["monitors"])
    rows += [by_name[n] for n in SAMPLE_PRESETS]
    return "\n".join(rows)


def robots(names: Sequence[str] = ("ur5", "xarm7")) -> str:
    """docs/simulator.md "Other robots": every preset simulated on each robot, then `collide analyze --robot R`
    (momentum, k_O = 50, auto thresholds; link-momentum on flexible presets)."""
    from collide.robot import load_robot
    from collide.simulate import presets_for, simulate, write_log

    work = _work()
    table: dict[str, dict[str, str]] = {p: {} for p in ROBOT_PRESETS}
    for robot in names:
        model = load_robot(robot)
        presets = presets_for(model)
        logs: dict[str, list[str]] = {"rigid": [], "flexible": []}
        truth: dict[str, list[int]] = {}
        for name in ROBOT_PRESETS:
            if name not in presets:
                table[name][robot] = "not for this robot"
                continue
            res = simulate(presets[name], robot=model)
            path = work / f"{robot}-{name}.mcap"
            write_log(res, path)
            gt = res.recording.ground_truth
            truth[path.name] = [c.link_index for c in gt.contacts] if gt is not None else []
            logs["flexible" if presets[name].flexible else "rigid"].append(str(path))
        for kind, monitor in (("rigid", "momentum"), ("flexible", "link-momentum")):
            if not logs[kind]:
                continue
            out = work / f"{robot}-{kind}.json"
            collide("analyze", *logs[kind], "--robot", robot, "-m", monitor, "--json", str(out), "-q")
            for log in json.loads(out.read_text())["logs"]:
                mon = log["monitors"][0]
                s = mon.get("score") or {}
                true_links = truth[Path(log["log"]).name]
                found = [c.get("link_index_found") for c in s.get("contacts", []) if c.get("detected")]
                if not true_links:
                    n_ev = len(mon["events"])
                    cell = "no event" if not n_ev else f"{n_ev} false event" + ("s" if n_ev > 1 else "")
                else:
                    links = "/".join("–" if f is None else str(f) for f in found) or "–"
                    delay = _num(s.get("delay_ms_median"), ".0f")
                    cell = (
                        f"{s.get('detected')}/{len(true_links)} found, {s.get('false')} false, "
                        f"links {links} (true {'/'.join(map(str, true_links))}), {delay} ms"
                    )
                table[Path(log["log"]).stem.removeprefix(robot + "-")][robot] = cell
    rows = ["| preset | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    rows += [f"| {p} | " + " | ".join(table[p].get(r, "–") for r in names) + " |" for p in ROBOT_PRESETS]
    return "\n".join(rows)


def _real_logs() -> list[Path]:
    logs = sorted(REAL.glob("touch_*.csv"))
    if not logs:
        raise SystemExit(f"error: no franka-tactile CSVs under {REAL}; this table needs them")
    return logs


def real_bias() -> str:
    """docs/calibration.md: static bias, median of tau_J - g(q) outside the labelled touches, per file and pooled."""
    import numpy as np

    from collide.io.read import read_log
    from collide.robot import load_robot

    robot = load_robot("panda")
    rows = ["| file | " + " | ".join(f"j{i}" for i in range(1, 8)) + " |", "|---" * 8 + "|"]
    pooled = []
    for path in _real_logs():
        rec = read_log(path)
        gt = rec.ground_truth
        free = np.ones(rec.n_samples, dtype=bool)
        for c in gt.contacts if gt is not None else ():
            free &= (rec.t_s < c.t_start_s) | (rec.t_s > c.t_end_s)
        d = (np.asarray(rec["tau_J"]) - robot.gravity(np.asarray(rec["q"])))[free]
        pooled.append(d)
        rows.append(
            f"| {path.stem.removeprefix('touch_')} | " + " | ".join(f"{x:+.2f}" for x in np.median(d, axis=0)) + " |"
        )
    rows.append("| pooled | " + " | ".join(f"{x:+.2f}" for x in np.median(np.concatenate(pooled), axis=0)) + " |")
    return "\n".join(rows)


def real_roc() -> str:
    """docs/calibration.md: the ROC of calibrate-threshold on the four files (leave-one-log-out), from its thresholds file."""
    import tomllib

    work = _work()
    out = work / "th.toml"
    collide("calibrate-threshold", *map(str, _real_logs()), "--out", str(out), "-q")
    doc = tomllib.loads(out.read_text())
    rows = [
        "| monitor | margin [Nm] | found | false | false/min | delay med [ms] |",
        "|---|---|---|---|---|---|",
    ]
    for name, m in doc["monitors"].items():
        if "roc_margin" not in m:
            continue
        chosen = m.get("operating_point_margin", m.get("margin"))
        for k, margin in enumerate(m["roc_margin"]):
            cells = [
                f"{margin:g}",
                f"{m['roc_detected'][k]}/{m['roc_contacts'][k]}",
                f"{m['roc_false'][k]}",
                f"{m['roc_false_per_min'][k]:.3g}",
                f"{m['roc_delay_ms_median'][k]:.0f}",
            ]
            if margin == chosen:
                cells = [f"**{c}**" for c in cells]
            rows.append(f"| {name if k == 0 else ''} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def options() -> str:
    """docs/monitors.md "Options": every monitor option from its declaration (benchmarks/options_table.py)."""
    import contextlib
    import io

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import options_table

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        options_table.main()
    return buf.getvalue().rstrip("\n")


SECTIONS: dict[str, tuple[Callable[[], str], str]] = {
    "sample-rigid": (sample_rigid, "docs/monitors.md"),
    "sample-flexible": (sample_flexible, "docs/monitors.md"),
    "real": (real, "docs/monitors.md"),
    "sample-files": (sample_files, "sample_logs/README.md"),
    "sample-truth": (sample_truth, "sample_logs/README.md"),
    "sample-analyze": (sample_analyze, "sample_logs/README.md"),
    "robots": (robots, "docs/simulator.md"),
    "real-bias": (real_bias, "docs/calibration.md"),
    "real-roc": (real_roc, "docs/calibration.md"),
    "options": (options, "docs/monitors.md"),
}


# other scripts whose table --write regenerates too: the exact command a doc names -> its doc
SCRIPTS: dict[str, str] = {"bench_table1.py --old-direct": "docs/monitors.md"}


# scripts that print several titled tables (*title* or **title** ..., a blank line, the table): the
# command -> (its doc, titles left alone: wall-clock timings, 1e-15 errors). A table replaces the one below the
# line *title* in the doc.
TITLED: dict[str, tuple[str, tuple[str, ...]]] = {
    "bench_isolate.py --seeds 6 --markdown": ("docs/isolation.md", ("ray casting", "ideal static")),
    "compare_observers.py": ("docs/monitors.md", ()),
}


def _unescaped(line: str) -> str:
    return line.strip().strip("*").replace("\\|", "|")


def titled_tables(command: str) -> dict[str, str]:
    """title -> markdown table of every titled table `python benchmarks/COMMAND` prints."""
    script, *args = command.split()
    print(f"$ python benchmarks/{command}", file=sys.stderr, flush=True)
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args], check=True, capture_output=True, text=True
    ).stdout.split("\n")
    tables: dict[str, str] = {}
    for i, line in enumerate(out):
        if line.startswith("*") and i + 2 < len(out) and not out[i + 1] and out[i + 2].startswith("|"):
            end = next((k for k in range(i + 2, len(out)) if not out[k].startswith("|")), len(out))
            tables[_unescaped(line)] = "\n".join(out[i + 2 : end])
    return tables


def write_titled(command: str) -> None:
    """Replace each titled table of COMMAND in its doc, below its *title* line."""
    doc_name, skip = TITLED[command]
    doc = ROOT / doc_name
    lines = doc.read_text().split("\n")
    for title, table in titled_tables(command).items():
        if title.startswith(skip):
            continue
        at = next((i for i, x in enumerate(lines) if x.startswith("*") and _unescaped(x) == title), None)
        if at is None:
            print(f"warning: {doc_name} has no table titled *{title}*", file=sys.stderr)
            continue
        start = next(j for j in range(at + 1, len(lines)) if lines[j].startswith("|"))
        end = next((j for j in range(start, len(lines)) if not lines[j].startswith("|")), len(lines))
        lines[start:end] = table.split("\n")
    text = "\n".join(lines)
    if text != doc.read_text():
        doc.write_text(text)
        print(f"wrote {command} into {doc_name}", file=sys.stderr)


def script_table(command: str) -> str:
    """The first markdown table that `python benchmarks/COMMAND` prints."""
    script, *args = command.split()
    print(f"$ python benchmarks/{command}", file=sys.stderr, flush=True)
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args], check=True, capture_output=True, text=True
    ).stdout.split("\n")
    start = next(i for i, x in enumerate(out) if x.startswith("|"))
    end = next((i for i in range(start, len(out)) if not out[i].startswith("|")), len(out))
    return "\n".join(out[start:end])


def replace_table(text: str, section: str, table: str) -> tuple[str, bool]:
    """text with the first markdown table after "Made by `python benchmarks/doc_tables.py SECTION`"
    (or, for a command of SCRIPTS, "Made by `python benchmarks/COMMAND`") replaced by table."""
    lines = text.split("\n")
    done = False
    marker = f"Made by `python benchmarks/{section}`" if section in SCRIPTS else None
    for i, line in enumerate(lines):
        if marker is not None:
            if marker not in line:
                continue
        else:
            m = MADE_BY.search(line)
            if not m or m.group(1) != section:
                continue
        start = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("|")), None)
        if start is None:
            raise SystemExit(f"error: no table after 'Made by ... {section}' (line {i + 1})")
        end = start
        while end < len(lines) and lines[end].startswith("|"):
            end += 1
        lines[start:end] = table.split("\n")
        done = True
    return "\n".join(lines), done


def write(sections: Sequence[str]) -> None:
    """Rewrite the sections' tables in every doc that names them."""
    for name in sections:
        if name in TITLED:
            write_titled(name)
            continue
        table = script_table(name) if name in SCRIPTS else SECTIONS[name][0]()
        hit = False
        for doc in DOCS:
            text = doc.read_text()
            new, found = replace_table(text, name, table)
            hit |= found
            if new != text:
                doc.write_text(new)
                print(f"wrote {name} into {doc.relative_to(ROOT)}", file=sys.stderr)
        if not hit:
            print(f"warning: no doc names 'doc_tables.py {name}'", file=sys.stderr)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sections", nargs="*", help="sections to print (default with --write: all)")
    ap.add_argument("--list", action="store_true", help="list the sections and the docs they go into")
    ap.add_argument("--write", action="store_true", help="rewrite the tables in place in the docs")
    args = ap.parse_args()
    unknown = [s for s in args.sections if s not in SECTIONS and s not in SCRIPTS and s not in TITLED]
    if unknown:
        ap.error(f"unknown section(s) {', '.join(unknown)}; choose from {', '.join(SECTIONS)}")
    if args.list or (not args.sections and not args.write):
        for name, (fn, doc) in SECTIONS.items():
            print(f"{name:16s} {doc:24s} {(fn.__doc__ or '').splitlines()[0]}")
        for command, doc in SCRIPTS.items():
            print(f"{'(--write)':16s} {doc:24s} the table of `python benchmarks/{command}`")
        for command, (doc, _) in TITLED.items():
            print(f"{'(--write)':16s} {doc:24s} the titled tables of `python benchmarks/{command}`")
        return
    if args.write:
        write(args.sections or [*SECTIONS, *SCRIPTS, *TITLED])
        return
    for name in args.sections:
        if name in TITLED:
            print("\n\n".join(f"*{t}*\n\n{table}" for t, table in titled_tables(name).items()))
        else:
            print(script_table(name) if name in SCRIPTS else SECTIONS[name][0]())
        print()


if __name__ == "__main__":
    main()
