"""The fuzz campaign of issue 15: bad input, faults and outputs. Run by hand:

    nice -n 19 python tools/fuzz.py --cases 10000 --seed 15 --out /tmp/collide-fuzz

Every case runs one collide command on a generated input, in a long-lived worker process (the
parent enforces the time budget, kills and restarts a worker that overruns it). A crash is:

* a traceback, or an exception other than collide's own (SystemExit from the CLI is fine);
* an exit code other than 0-3;
* a run over its time budget (a hang);
* more than 4 GB of memory (the worker's peak RSS);
* a modified input (sha256 of every input file before and after);
* a half-written output (a final output that does not parse as its kind, or a temp file left
  after a run that was not killed).

Classes: byte mutations of MCAP, bag, rosbag2, CSV, TOML and JSON inputs; structurally valid
MCAPs with semantic problems; random option combinations with odd values; faults (kill -9 and
SIGTERM at random moments of a run writing JSON, MCAP and PNG, read-only places as another
user, a full device, two runs writing the same output). The campaign prints a tally per class
and writes one minimal reproducer (input files + repro.sh) per distinct crash to OUT/crashes/.
The quick tier in tests/test_fuzz_campaign.py runs a few hundred of these cases in-process.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

MEMORY_LIMIT = 4 << 30  # bytes of peak RSS
EXIT_CODES = (0, 1, 2, 3)
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]

# ---- seeds: real files written with the real writers ----


def _js_definition() -> str:
    from collide.sim.writer import JOINT_STATE_DEFINITION

    return JOINT_STATE_DEFINITION


def write_mcap(path: Path, msgs: list[dict[str, Any]], *, topic: str = "/joint_states", compression: str = "zstd",
               crcs: bool = True, stamps: list[int] | None = None, encoding: str | None = None,
               schema: tuple[str, bytes] | None = None) -> Path:  # fmt: skip
    """JointState messages with mcap_ros2's writer; or, with encoding/schema, raw mcap records."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    stamps = stamps if stamps is not None else [1_000_000_000 + 5_000_000 * k for k in range(len(msgs))]
    with open(path, "wb") as f:
        if encoding is None and schema is None:
            from mcap_ros2.writer import Writer

            w = Writer(f, compression=comp, enable_crcs=crcs, chunk_size=4096)
            sch = w.register_msgdef("sensor_msgs/msg/JointState", _js_definition())
            for k, (m, t) in enumerate(zip(msgs, stamps)):
                w.write_message(topic, sch, m, log_time=t, publish_time=t, sequence=k)
            w.finish()
            return path
        raw = McapWriter(f, compression=comp, enable_crcs=crcs, chunk_size=4096)
        raw.start("ros2", "fuzz")
        name, data = schema or ("sensor_msgs/msg/JointState", _js_definition().encode())
        sid = raw.register_schema(name=name, encoding="ros2msg", data=data)
        cid = raw.register_channel(topic=topic, message_encoding=encoding or "cdr", schema_id=sid)
        for k, t in enumerate(stamps):
            raw.add_message(channel_id=cid, log_time=t, publish_time=t, sequence=k, data=os.urandom(64))
        raw.finish()
    return path


def js(k: int, n: int = 7, names: list[str] | None = None, value: float | None = None) -> dict[str, Any]:
    t = 1.0 + 0.005 * k
    names = names if names is not None else (JOINTS if n == 7 else [f"joint{i}" for i in range(n)])
    v = [0.1 * i + 0.01 * k if value is None else value for i in range(n)]
    return {"header": {"stamp": {"sec": int(t), "nanosec": int((t % 1) * 1e9)}, "frame_id": "base"},
            "name": names, "position": v, "velocity": [0.0] * n, "effort": [1.0] * n}  # fmt: skip


def write_bags(folder: Path, n: int = 60) -> dict[str, Path]:
    """A ROS 1 bag and rosbag2 folders (sqlite3 and mcap storage) with rosbags' writers."""
    import numpy as np
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    out = {}
    for kind, store in (("ros1", Stores.ROS1_NOETIC), ("sqlite3", Stores.ROS2_HUMBLE), ("mcap", Stores.ROS2_HUMBLE)):
        ts = get_typestore(store)
        JointState, Header, Time = ts.types["sensor_msgs/msg/JointState"], ts.types["std_msgs/msg/Header"], ts.types[
            "builtin_interfaces/msg/Time"]  # fmt: skip

        def msg(k: int) -> Any:
            stamp = Time(sec=1, nanosec=5_000_000 * k)
            hdr = Header(seq=k, stamp=stamp, frame_id="") if kind == "ros1" else Header(stamp=stamp, frame_id="")
            q = np.array([0.1 * i + 0.01 * k for i in range(7)])
            return JointState(header=hdr, name=list(JOINTS), position=q, velocity=np.zeros(7), effort=np.ones(7))

        if kind == "ros1":
            path = folder / "seed.bag"
            with Writer1(path) as w:
                conn = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
                for k in range(n):
                    w.write(conn, 1_000_000_000 + 5_000_000 * k, ts.serialize_ros1(msg(k), JointState.__msgtype__))
        else:
            path = folder / f"seed-{kind}"
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            with Writer2(path, version=8, storage_plugin=plugin) as w:
                conn = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
                for k in range(n):
                    w.write(conn, 1_000_000_000 + 5_000_000 * k, ts.serialize_cdr(msg(k), JointState.__msgtype__))
        out[kind] = path
    return out


def write_csv(path: Path, n: int = 60, bom: bool = False) -> Path:
    import csv

    with open(path, "w", newline="", encoding="utf-8-sig" if bom else "utf-8") as f:
        w = csv.writer(f)
        w.writerow(["time"] + [f"{s}{i}" for s in ("q", "dq", "tau_J") for i in range(7)])
        for k in range(n):
            w.writerow([f"{0.005 * k:.3f}"] + [f"{0.1 * i + 0.01 * k:.4f}" for i in range(7)] + ["0"] * 7 + ["1"] * 7)
    return path


def build_seeds(folder: Path) -> dict[str, Path]:
    """Every seed of the campaign, written once: simulator log, MCAPs, bags, CSV, TOML, JSON."""
    from typer.testing import CliRunner

    from collide.cli import app

    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    seeds: dict[str, Path] = {}
    runner = CliRunner()
    sim = folder / "sim.mcap"
    r = runner.invoke(app, ["simulate", "link4-impact", "--duration", "1.4", "--rate", "200", "-o", str(sim), "-q"])
    assert r.exit_code == 0, r.output
    seeds["sim"] = sim
    seeds["mcap_zstd"] = write_mcap(folder / "js-zstd.mcap", [js(k) for k in range(60)])
    seeds["mcap_nocrc"] = write_mcap(folder / "js-nocrc.mcap", [js(k) for k in range(60)], compression="none",
                                     crcs=False)  # fmt: skip
    seeds.update({f"bag_{k}": v for k, v in write_bags(folder).items()})
    seeds["csv"] = write_csv(folder / "seed.csv")
    toml = folder / "thresholds.toml"
    r = runner.invoke(app, ["calibrate-threshold", str(sim), "-o", str(toml), "--no-validate", "-q"])
    assert r.exit_code == 0, r.output
    seeds["toml"] = toml
    result = folder / "result.json"
    r = runner.invoke(app, ["analyze", str(sim), "--json", str(result), "-q"])
    assert r.exit_code == 0, r.output
    seeds["json"] = result
    return seeds


# ---- cases ----


@dataclass
class Case:
    """One command on generated files. argv names files by their place in `scratch`."""

    klass: str
    argv: list[str]
    inputs: list[str] = field(default_factory=list)  # paths whose bytes must not change
    outputs: list[str] = field(default_factory=list)  # final outputs: complete or absent
    budget_s: float = 60.0
    note: str = ""  # what was done to the seed (for the reproducer)
    mutations: list[tuple[str, int, int]] = field(default_factory=list)
    seed_file: str = ""
    target: str = ""


def mutate(data: bytes, rng: random.Random, k: int | None = None) -> tuple[bytes, list[tuple[str, int, int]]]:
    """k random byte edits: flip, set to an edge value, delete, duplicate, or truncate."""
    ops: list[tuple[str, int, int]] = []
    for _ in range(k if k is not None else rng.choice((1, 1, 2, 3, 5, 8))):
        op = rng.choice(("set", "set", "set", "edge", "delete", "dup", "cut"))
        pos = rng.randrange(max(len(data), 1))
        arg = rng.randrange(256) if op == "set" else rng.choice((0, 0xFF, 0x7F, 0x80)) if op == "edge" else (
            rng.randrange(1, 64))  # fmt: skip
        ops.append((op, pos, arg))
    return apply(data, ops), ops


def apply(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    buf = bytearray(data)
    for op, pos, arg in ops:
        if not buf:
            break
        pos %= len(buf)
        if op in ("set", "edge"):
            buf[pos] = arg
        elif op == "delete":
            del buf[pos : pos + arg]
        elif op == "dup":
            buf[pos:pos] = buf[pos : pos + arg]
        elif op == "cut":
            del buf[pos:]
    return bytes(buf)


def _text_edits(text: str, rng: random.Random) -> str:
    """Edits a human or a tool makes to a text file: markup, odd numbers, deep nesting, BOM, cells."""
    choice = rng.randrange(9)
    lines = text.splitlines(keepends=True)
    if choice == 0:
        return "\ufeff" + text
    if choice == 1 and lines:
        i = rng.randrange(len(lines))
        lines[i] = lines[i].rstrip("\n").rsplit(",", 1)[0] + "\n"
        return "".join(lines)
    if choice == 2:
        return text.replace("1", rng.choice(("1e300", "inf", "nan", "-0", "1e-320", "9" * 400)), rng.randrange(1, 4))
    if choice == 3:
        depth = rng.choice((100, 1000, 20000))
        return text + "\nx = " + "[" * depth + "]" * depth + "\n"
    if choice == 4:
        return text.replace("momentum", rng.choice(("[bold]m[/]", "[", "momentum]", "[/]")))
    if choice == 5:
        return text + rng.choice(('robot = "ur5"\n', "settle_s = 1e300\n", "threshold = inf\n", "[friction]\n"))
    if choice == 6:
        return text.replace("\n", "\r\n")
    if choice == 7:
        return text[: rng.randrange(len(text) + 1)]
    return text.replace(",", rng.choice((";", "\t", ",,", ", ")), rng.randrange(1, 50))


def semantic_mcap(path: Path, rng: random.Random) -> tuple[Path, str]:
    """A structurally valid MCAP with one semantic problem."""
    n = rng.choice((0, 1, 2, 3, 60))
    kind = rng.choice(("lengths", "stamps_negative", "stamps_huge", "stamps_same", "stamps_back", "count", "ten",
                       "nan", "inf", "huge", "encoding", "schema", "markup_topic", "markup_joint", "names_dup",
                       "empty_names"))  # fmt: skip
    n = max(n, 2) if kind not in ("count",) else n
    msgs = [js(k) for k in range(n)]
    stamps = None
    if kind == "lengths":
        for m in msgs:
            m[rng.choice(("position", "velocity", "effort", "name"))] = m["position"][: rng.randrange(7)]
    elif kind == "stamps_negative":
        stamps = [max(0, 5_000_000 * k - 10**9) for k in range(n)]  # mcap log times are unsigned: 0 and up
        for m in msgs:
            m["header"]["stamp"]["sec"] = -rng.randrange(1, 5)
    elif kind == "stamps_huge":
        stamps = [2**63 - 1 - 5_000_000 * (n - k) for k in range(n)]
    elif kind == "stamps_same":
        stamps = [10**9] * n
    elif kind == "stamps_back":
        stamps = [10**9 + 5_000_000 * (n - k) for k in range(n)]
    elif kind == "ten":
        msgs = [js(k, n=10) for k in range(n)]
    elif kind in ("nan", "inf", "huge"):
        value = {"nan": float("nan"), "inf": float("inf"), "huge": 1e300}[kind]
        for m in msgs[rng.randrange(n) :]:
            m[rng.choice(("position", "velocity", "effort"))] = [value] * 7
    elif kind == "markup_joint":
        names = [rng.choice(("[bold]j[/]", "[", "]", "j[1]", "[red]")) + str(i) for i in range(7)]
        msgs = [js(k, names=names) for k in range(n)]
    elif kind == "names_dup":
        msgs = [js(k, names=[JOINTS[0]] * 7) for k in range(n)]
    elif kind == "empty_names":
        msgs = [js(k, names=[]) for k in range(n)]
    if kind == "encoding":
        return write_mcap(path, msgs, encoding=rng.choice(("protobuf", "flatbuffer", "", "cbor"))), kind
    if kind == "schema":
        garbage = rng.choice((b"", b"\x00\xff" * 10, b"int32 x\n" * 3, b"string[ name\n", b"[bold]x[/] y\n"))
        return write_mcap(path, msgs, schema=(rng.choice(("sensor_msgs/msg/JointState", "[x]/y", "")), garbage)), kind
    topic = rng.choice(("/[bold]joint_states", "/js[0]", "/a]b[")) if kind == "markup_topic" else "/joint_states"
    return write_mcap(path, msgs, topic=topic, stamps=stamps), kind


ODD_OPTIONS: list[list[str]] = [
    ["--monitor", "all"], ["--monitor", "nope"], ["--monitor", "[bold]x"], ["-m", "momentum", "-m", "momentum"],
    ["--k-o", "1e-300"], ["--k-o", "1e308"], ["--k-o", "nan"], ["--k-o", "-1"], ["--k-o", "abc"], ["--k-o", "0.001"],
    ["--k-o", "1e6"], ["--variant", "highpass"], ["--variant", "difference"], ["--variant", "[x]"],
    ["--beta-method", "nope"], ["--stiffness", "0"], ["--stiffness", "1e308"], ["--stiffness", "1,2"],
    ["--stiffness", ",,"], ["--signal", "q=/joint_states.position[99]"], ["--signal", "q=/nope.x"],
    ["--signal", "tau_J=/joint_states.effort[2:1]"], ["--signal", "q="], ["--signal", "[x]=/a.b"],
    ["--time", "header"], ["--time", "nope"], ["--tcp", "nope_frame"], ["--tcp", "[bold]"],
    ["--plot-monitor", "energy"], ["--fail-on-collision"], ["--jobs", "0"], ["--jobs", "-5"], ["--details"],
    ["--robot", "ur5"], ["--robot", "nope"], ["--urdf", "/nonexistent.urdf"], ["--quiet", "--verbose"], ["-v"],
]  # fmt: skip


def option_case(rng: random.Random, log: str, scratch: Path, dev: Path) -> tuple[list[str], list[str]]:
    argv = [rng.choice(("analyze", "analyze", "compare", "calibrate-threshold")), log]
    outputs: list[str] = []
    for opts in rng.sample(ODD_OPTIONS, rng.randrange(1, 4)):
        argv += opts
    for opt, suffix in rng.sample([("--json", ".json"), ("--csv", ".csv"), ("--plot", ".png"), ("--out-mcap", ".mcap")],
                                  rng.randrange(0, 3)):  # fmt: skip
        if argv[0] == "compare" and opt == "--out-mcap":
            continue
        if argv[0] == "calibrate-threshold":
            opt, suffix = "--out", ".toml"
        target = rng.choice((str(scratch / f"o{suffix}"), str(scratch / "o.txt"), str(dev / "null"), str(dev / "full"),
                             "-", log, str(scratch), str(scratch / "missing" / f"o{suffix}")))  # fmt: skip
        argv += [opt, target]
        if target.startswith(str(scratch / "o")):
            outputs.append(target)
    return argv, outputs


def simulate_case(rng: random.Random, scratch: Path) -> tuple[list[str], list[str]]:
    out = str(scratch / "s.mcap")
    argv = ["simulate", rng.choice(("free-motion", "link4-impact", "flexible-ideal", "nope")), "-o", out, "-q"]
    for opt, values in (("--rate", ("1", "0", "-5", "1e9", "nan", "3", "200")),
                        ("--duration", ("0", "1e-9", "-1", "1e300", "0.05", "nan")),
                        ("--effects", ("ideal", "nope", ",", "realistic")), ("--seed", ("-1", "0", "99999999999")),
                        ("--robot", ("panda", "ur5", "nope"))):  # fmt: skip
        if rng.random() < 0.4:
            argv += [opt, rng.choice(values)]
    if "--duration" not in argv:
        argv += ["--duration", "0.1"]
    if "--rate" not in argv:
        argv += ["--rate", "100"]
    return argv, [out]


def make_case(i: int, rng: random.Random, seeds: dict[str, Path], scratch: Path, dev: Path,
              full: Path | None) -> Case:  # fmt: skip
    """Case number i: the class is drawn with the campaign's weights."""
    klass = rng.choices(
        ["mcap_bytes", "bag_bytes", "rosbag2_bytes", "csv_bytes", "toml_bytes", "json_bytes", "semantic", "options",
         "simulate", "full_disk", "kill", "readonly", "same_output"],
        weights=[24, 8, 8, 8, 8, 6, 16, 12, 3, 3, 2, 1, 1],
    )[0]  # fmt: skip
    if klass in ("kill", "readonly", "same_output") and not Path("/usr/bin/env").exists():
        klass = "options"
    if klass == "full_disk" and full is None:
        klass = "options"
    cmd = "info" if rng.random() < 0.5 else "analyze"
    if klass in ("mcap_bytes", "csv_bytes"):
        key = rng.choice(("sim", "mcap_zstd", "mcap_nocrc", "mcap_nocrc")) if klass == "mcap_bytes" else "csv"
        seed = seeds[key]
        data = seed.read_bytes()
        if klass == "csv_bytes" and rng.random() < 0.5:
            new = _text_edits(data.decode(), rng).encode("utf-8", "surrogatepass")
            ops: list[tuple[str, int, int]] = []
        else:
            new, ops = mutate(data, rng)
        target = scratch / f"f{seed.suffix}"
        target.write_bytes(new)
        argv = [cmd, str(target)] + (["--json", str(scratch / "o.json"), "-q"] if cmd == "analyze" else [])
        return Case(klass, argv, [str(target)], [str(scratch / "o.json")] if cmd == "analyze" else [], 60.0,
                    seed_file=str(seed), mutations=ops, target=str(target))  # fmt: skip
    if klass == "bag_bytes":
        seed = seeds["bag_ros1"]
        new, ops = mutate(seed.read_bytes(), rng)
        target = scratch / "f.bag"
        target.write_bytes(new)
        return Case(klass, [cmd, str(target)], [str(target)], [], 60.0, seed_file=str(seed), mutations=ops,
                    target=str(target))  # fmt: skip
    if klass == "rosbag2_bytes":
        src = seeds[rng.choice(("bag_sqlite3", "bag_mcap"))]
        folder = scratch / "bag2"
        shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(src, folder)
        files = sorted(p for p in folder.iterdir() if p.is_file())
        victim = rng.choice(files)
        if victim.name == "metadata.yaml" and rng.random() < 0.5:
            victim.write_text(_text_edits(victim.read_text(), rng), encoding="utf-8", errors="surrogatepass")
            ops = []
        else:
            new, ops = mutate(victim.read_bytes(), rng)
            victim.write_bytes(new)
        return Case(klass, [cmd, str(folder)], [str(p) for p in files], [], 60.0, note=f"mutated {victim.name}",
                    seed_file=str(src / victim.name), mutations=ops, target=str(victim))  # fmt: skip
    if klass in ("toml_bytes", "json_bytes"):
        seed = seeds["toml" if klass == "toml_bytes" else "json"]
        text = seed.read_text()
        if rng.random() < 0.6:
            new = _text_edits(text, rng).encode("utf-8", "surrogatepass")
            ops = []
        else:
            new, ops = mutate(text.encode(), rng)
        target = scratch / f"f{seed.suffix}"
        target.write_bytes(new)
        if klass == "toml_bytes":
            argv = ["analyze", str(seeds["sim"]), "--thresholds", str(target), "-q"]
        else:
            argv = ["compare", str(target), *(["--json", str(scratch / "m.json")] if rng.random() < 0.5 else [])]
        return Case(klass, argv, [str(target), str(seeds["sim"])], [str(scratch / "m.json")], 60.0,
                    seed_file=str(seed), mutations=ops, target=str(target))  # fmt: skip
    if klass == "semantic":
        path, kind = semantic_mcap(scratch / "sem.mcap", rng)
        argv = [cmd, str(path)] + (["--json", str(scratch / "o.json"), "-q"] if cmd == "analyze" else [])
        return Case(klass, argv, [str(path)], [str(scratch / "o.json")], 60.0, note=kind)
    if klass == "options":
        log = str(seeds[rng.choice(("sim", "sim", "csv", "bag_ros1"))])
        argv, outputs = option_case(rng, log, scratch, dev)
        return Case(klass, argv, [log], outputs, 120.0)
    if klass == "simulate":
        argv, outputs = simulate_case(rng, scratch)
        return Case(klass, argv, [], outputs, 120.0)
    if klass == "full_disk":
        assert full is not None
        opt, name = rng.choice((("--json", "o.json"), ("--out-mcap", "o.mcap"), ("--plot", "o.png"), ("--csv", "o.csv")))
        argv = ["analyze", str(seeds["sim"]), opt, str(full / name), "-q"]
        return Case(klass, argv, [str(seeds["sim"])], [str(full / name)], 60.0)
    # the fault cases run as separate processes (see run_fault)
    return Case(klass, [], [str(seeds["sim"])], [], 120.0, note=f"{rng.random():.6f}")


# ---- checking one run ----


def digest(paths: list[str]) -> dict[str, str]:
    out = {}
    for p in paths:
        with contextlib.suppress(OSError):
            out[p] = hashlib.sha256(Path(p).read_bytes()).hexdigest() if Path(p).is_file() else "folder"
    return out


def complete(path: Path) -> str | None:
    """None when the output at its final name is a complete file of its kind, else what is wrong."""
    try:
        data = path.read_bytes()
    except OSError as err:
        return f"unreadable ({err.strerror})"
    suffix = path.suffix
    try:
        if suffix == ".json":
            json.loads(data)
        elif suffix == ".png" and not data.endswith(b"IEND\xaeB`\x82"):
            return "PNG without IEND"
        elif suffix == ".mcap" and not (data.startswith(b"\x89MCAP0\r\n") and data.endswith(b"\x89MCAP0\r\n")):
            return "MCAP without its closing magic"
        elif suffix == ".toml":
            import tomllib

            tomllib.loads(data.decode())
        elif suffix == ".csv" and data and not data.endswith(b"\n"):
            return "CSV without a final newline"
    except (ValueError, UnicodeDecodeError) as err:
        return f"does not parse ({type(err).__name__})"
    return None


def leftovers(outputs: list[str]) -> list[str]:
    found = []
    for out in outputs:
        p = Path(out)
        with contextlib.suppress(OSError):
            found += [str(t) for t in p.parent.glob(f".{p.name}.*.tmp")]
    return found


def _collide_frame(tb: Any) -> str:
    """file:line of the innermost frame in collide (else the innermost frame): the crash's place."""
    frames = traceback.extract_tb(tb)
    ours = [f for f in frames if "/collide/" in f.filename] or frames
    f = ours[-1] if ours else None
    return f"{Path(f.filename).name}:{f.lineno}" if f else "?"


def run_in_worker(case: Case) -> dict[str, Any]:
    """Run one case in this process (a worker): exit code, exception, output, checks."""
    from typer.testing import CliRunner

    from collide.cli import app
    from collide.errors import CollideError

    for out in case.outputs:
        with contextlib.suppress(OSError):
            Path(out).unlink()
    before = digest(case.inputs)
    fd_capture = tempfile.TemporaryFile()
    saved = os.dup(2)
    os.dup2(fd_capture.fileno(), 2)  # what C++ libraries print on fd 2
    start = time.perf_counter()
    try:
        r = CliRunner().invoke(app, case.argv, catch_exceptions=True)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    seconds = time.perf_counter() - start
    fd_capture.seek(0)
    fd_text = fd_capture.read().decode(errors="replace")
    fd_capture.close()
    crash: list[str] = []
    exc = r.exception
    if exc is not None and not isinstance(exc, SystemExit):
        kind = "collide " if isinstance(exc, CollideError) else ""
        crash.append(f"{kind}exception {type(exc).__name__} at {_collide_frame(exc.__traceback__)}")
    if r.exit_code not in EXIT_CODES:
        crash.append(f"exit code {r.exit_code}")
    output = r.output
    if "Traceback (most recent call last)" in output or "Traceback (most recent call last)" in fd_text:
        crash.append("traceback printed")
    after = digest(case.inputs)
    if after != before:
        crash.append("input modified: " + ", ".join(p for p in before if after.get(p) != before[p]))
    for out in case.outputs:
        if Path(out).is_file() and (why := complete(Path(out))) is not None:
            crash.append(f"half-written output {Path(out).suffix}: {why}")
    if left := leftovers(case.outputs):
        crash.append(f"temp file left: {len(left)}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if rss > MEMORY_LIMIT:
        crash.append(f"memory {rss / 2**30:.1f} GB")
    lines = [ln for ln in output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    noise = [ln for ln in fd_text.splitlines() if ln.strip()]
    noise += [ln for ln in lines if "Warning:" in ln or "warnings.warn" in ln]
    message = errors[0] if errors else (lines[-1] if r.exit_code == 2 and lines else "")
    return {"code": r.exit_code, "crash": crash, "message": message[:300], "seconds": seconds, "noise": noise[:3]}


def _worker(inbox: Any, outbox: Any) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))  # a runaway allocation fails, not the machine
    import warnings

    warnings.simplefilter("default")
    import collide.cli  # noqa: F401  # import once: each case then costs its own work only

    while True:
        item = inbox.get()
        if item is None:
            return
        i, case = item
        try:
            outbox.put((i, run_in_worker(case)))
        except BaseException as err:  # noqa: BLE001 -- the harness itself: report, never die silently
            outbox.put((i, {"code": -1, "crash": [f"harness {type(err).__name__}: {err}"], "message": "",
                            "seconds": 0.0, "noise": []}))  # fmt: skip


class Pool:
    """One worker process at a time per slot; a case over its budget kills and replaces the worker."""

    def __init__(self) -> None:
        self.ctx = mp.get_context("spawn")  # fork after OpenMP threads ran can deadlock the child
        self._start()

    def _start(self) -> None:
        self.inbox, self.outbox = self.ctx.Queue(), self.ctx.Queue()
        self.proc = self.ctx.Process(target=_worker, args=(self.inbox, self.outbox), daemon=True)
        self.proc.start()

    def run(self, i: int, case: Case) -> dict[str, Any]:
        self.inbox.put((i, case))
        try:
            _, res = self.outbox.get(timeout=case.budget_s + 30.0)  # +30 s: a worker's first import
            if res["seconds"] > case.budget_s:
                res["crash"].append(f"over time budget ({res['seconds']:.0f} s > {case.budget_s:.0f} s)")
            return dict(res)
        except Exception:  # noqa: BLE001 -- queue.Empty, or the worker died
            alive = self.proc.is_alive()
            self.proc.kill()
            self.proc.join()
            self._start()
            what = "hang" if alive else f"worker died (exit {self.proc.exitcode})"
            return {"code": -9, "crash": [f"{what}: {case.argv[0] if case.argv else case.klass}"], "message": "",
                    "seconds": case.budget_s, "noise": []}  # fmt: skip

    def close(self) -> None:
        self.inbox.put(None)
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()


# ---- the fault cases: separate processes ----

CLI = [sys.executable, "-c", "import sys; from collide.cli import main; sys.argv[0] = 'collide'; main()"]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}


def run_fault(case: Case, seeds: dict[str, Path], scratch: Path, rng: random.Random) -> dict[str, Any]:
    """kill -9 / SIGTERM during writes, read-only places as another user, two runs on one output."""
    folder = scratch / "fault"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(mode=0o777)
    folder.chmod(0o777)
    log = seeds["sim"]
    outs = [folder / "o.json", folder / "o.mcap", folder / "o.png"]
    argv = ["analyze", str(log), "--json", str(outs[0]), "--out-mcap", str(outs[1]), "--plot", str(outs[2]), "-q"]
    before = digest([str(log)])
    crash: list[str] = []
    message = ""
    start = time.perf_counter()
    if case.klass == "kill":
        sig = rng.choice((signal.SIGKILL, signal.SIGKILL, signal.SIGTERM))
        proc = subprocess.Popen([*CLI, *argv], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(rng.uniform(0.3, 6.0))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=case.budget_s)
        if b"Traceback" in err and proc.returncode == 0:
            crash.append("traceback printed")
        for p in outs:
            if p.exists() and (why := complete(p)) is not None:
                crash.append(f"half-written output {p.suffix} after {sig.name}: {why}")
        left = leftovers([str(p) for p in outs])
        if sig == signal.SIGTERM and left and proc.returncode == -signal.SIGTERM:
            crash.append(f"temp file left after SIGTERM: {len(left)}")
        if left:  # after kill -9 they stay; the next run on the same outputs removes them
            r = subprocess.run([*CLI, *argv], env=_env(), capture_output=True, timeout=case.budget_s)
            if r.returncode not in EXIT_CODES:
                crash.append(f"exit code {r.returncode}")
            if leftovers([str(p) for p in outs]):
                crash.append("stale temp file not removed by the next run")
        message = f"{sig.name} after {time.perf_counter() - start:.1f} s, {len(left)} temp files left"
    elif case.klass == "readonly":
        ro = folder / "ro"
        ro.mkdir()
        shutil.copy(log, ro / "in.mcap")
        (ro / "in.mcap").chmod(0o444)
        ro.chmod(0o555)
        target = rng.choice((ro / "o.json", ro / "in.mcap", folder / "o.json"))
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *CLI, "analyze", str(ro / "in.mcap"),
               "--json", str(target), "-q"]  # fmt: skip
        if os.geteuid() != 0 or shutil.which("setpriv") is None:
            cmd = cmd[4:]
        r = subprocess.run(cmd, env=_env(), capture_output=True, timeout=case.budget_s, cwd="/")
        err = r.stderr.decode(errors="replace")
        message = next((ln for ln in err.splitlines() if ln.startswith("error:")), "")
        if r.returncode not in EXIT_CODES:
            crash.append(f"exit code {r.returncode}")
        if "Traceback" in err:
            crash.append("traceback printed")
        if digest([str(ro / "in.mcap")]) != {str(ro / "in.mcap"): before[str(log)]}:
            crash.append("input modified")
        ro.chmod(0o755)
    else:  # same_output: two runs write one --json at once
        out = folder / "same.json"
        cmd = [*CLI, "analyze", str(log), "--json", str(out), "-q"]
        procs = [subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for _ in "ab"]
        codes = []
        for p in procs:
            _, err = p.communicate(timeout=case.budget_s)
            codes.append(p.returncode)
            if b"Traceback" in err:
                crash.append("traceback printed")
        if any(c not in EXIT_CODES for c in codes):
            crash.append(f"exit codes {codes}")
        if not out.exists() or complete(out) is not None:
            crash.append("the shared output is missing or half-written")
        if leftovers([str(out)]):
            crash.append("temp file left")
        message = f"exit codes {codes}"
    if digest([str(log)]) != before:
        crash.append("input modified")
    return {"code": 0, "crash": crash, "message": message, "seconds": time.perf_counter() - start, "noise": []}


# ---- reproducers ----


def minimize(pool: Pool, case: Case, signature: str) -> Case:
    """Drop byte edits one at a time while the crash keeps its signature (at most 40 runs)."""
    if not case.mutations or not case.seed_file:
        return case
    ops = list(case.mutations)
    data = Path(case.seed_file).read_bytes()
    runs = 0
    k = 0
    while k < len(ops) and runs < 40:
        trial = ops[:k] + ops[k + 1 :]
        Path(case.target).write_bytes(apply(data, trial))
        res = pool.run(-1, case)
        runs += 1
        if signature in res["crash"]:
            ops = trial
        else:
            k += 1
    Path(case.target).write_bytes(apply(data, ops))
    case.mutations = ops
    return case


def write_reproducer(folder: Path, case: Case, signature: str) -> Path:
    key = hashlib.sha1(signature.encode()).hexdigest()[:10]
    where = folder / key
    where.mkdir(parents=True, exist_ok=True)
    argv = list(case.argv)
    for p in case.inputs:
        src = Path(p)
        if src.is_file() and src.parent != ROOT / "sample_logs":
            shutil.copy(src, where / src.name)
            argv = [a.replace(str(src), src.name) for a in argv]
    (where / "repro.sh").write_text(
        "#!/bin/sh\n# " + signature + "\n# class " + case.klass + (f"; {case.note}" if case.note else "") + "\n"
        + f"cd \"$(dirname \"$0\")\" && PYTHONPATH={ROOT / 'src'} {sys.executable} -c "
        + "\"import sys; from collide.cli import main; sys.argv[0]='collide'; main()\" "
        + " ".join(f"'{a}'" for a in argv) + "\n"
    )  # fmt: skip
    (where / "case.json").write_text(json.dumps({"signature": signature, "class": case.klass, "argv": case.argv,
                                                 "mutations": case.mutations, "note": case.note}, indent=1))  # fmt: skip
    return where


# ---- the campaign ----


def mount_full(folder: Path) -> Path | None:
    """A 64 kB tmpfs, nearly full (root only); None when it cannot be mounted here."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return None
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True).returncode:
        return None
    (folder / "fill").write_bytes(b"\0" * 60_000)
    return folder


def private_devices(folder: Path) -> Path:
    """null and full device nodes of our own (root only), never the system's /dev entries."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, minor in (("null", 3), ("full", 7)):
        node = folder / name
        if not node.exists() and os.geteuid() == 0:
            os.mknod(node, 0o666 | 0o020000, os.makedev(1, minor))
    return folder


def campaign(n: int, seed: int, out: Path, classes: set[str] | None = None, quiet: bool = False,
             faults: bool = True) -> dict[str, Any]:  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    seeds = build_seeds(out / "seeds")
    scratch = out / "scratch"
    scratch.mkdir(exist_ok=True)
    dev = private_devices(out / "dev")
    full = mount_full(out / "full")
    rng = random.Random(seed)
    pool = Pool()
    tally: dict[str, Counter[str]] = defaultdict(Counter)
    messages: dict[str, Counter[str]] = defaultdict(Counter)
    crashes: dict[str, tuple[Case, dict[str, Any]]] = {}
    noisy: Counter[str] = Counter()
    slowest: dict[str, float] = defaultdict(float)
    started = time.time()
    try:
        for i in range(n):
            case = make_case(i, rng, seeds, scratch, dev, full)
            if classes and case.klass not in classes:
                continue
            if case.klass in ("kill", "readonly", "same_output"):
                if not faults:
                    continue
                res = run_fault(case, seeds, scratch, rng)
            else:
                res = pool.run(i, case)
            tally[case.klass]["cases"] += 1
            tally[case.klass][f"exit {res['code']}"] += 1
            slowest[case.klass] = max(slowest[case.klass], res["seconds"])
            if res["message"]:
                messages[case.klass][_shape(res["message"])] += 1
            if res["noise"]:
                noisy[res["noise"][0][:120]] += 1
            for sig in res["crash"]:
                tally[case.klass]["crashes"] += 1
                if sig.startswith("hang"):
                    tally[case.klass]["hangs"] += 1
                if sig not in crashes:
                    crashes[sig] = (case, res)
                    write_reproducer(out / "crashes", case, sig)  # now: the next case overwrites scratch
                    if not quiet:
                        print(f"[{i}] CRASH {case.klass}: {sig} :: {' '.join(case.argv)[:200]}", flush=True)
            if not quiet and (i + 1) % 500 == 0:
                total = sum(t["cases"] for t in tally.values())
                bad = sum(t["crashes"] for t in tally.values())
                print(f"{i + 1} cases, {total} run, {bad} crashes, {time.time() - started:.0f} s", flush=True)
        repro = out / "crashes"
        for sig, (case, _) in crashes.items():
            if case.mutations and case.klass not in ("kill", "readonly", "same_output"):
                write_reproducer(repro, minimize(pool, case, sig), sig)  # the seed with fewer byte edits
    finally:
        pool.close()
        if full is not None:
            subprocess.run(["umount", "-l", str(full)], check=False)
    return {"tally": tally, "crashes": crashes, "messages": messages, "noisy": noisy, "slowest": slowest,
            "seconds": time.time() - started}  # fmt: skip


def _shape(message: str) -> str:
    """An error line with its paths and numbers blanked, so that equal messages count together."""
    import re

    text = re.sub(r"/[^\s':,()]+", "PATH", message)
    text = re.sub(r"\b\d+(\.\d+)?(e[-+]?\d+)?\b", "N", text)
    return text[:160]


def report(res: dict[str, Any]) -> None:
    tally = res["tally"]
    print(f"\nfuzz campaign: {sum(t['cases'] for t in tally.values())} cases in {res['seconds']:.0f} s")
    print(f"{'class':<15} {'cases':>6} {'crash':>6} {'hang':>5} {'exit 0':>7} {'exit 1':>7} {'exit 2':>7} "
          f"{'exit 3':>7} {'max s':>6}")  # fmt: skip
    for klass in sorted(tally):
        t = tally[klass]
        print(f"{klass:<15} {t['cases']:>6} {t['crashes']:>6} {t['hangs']:>5} {t['exit 0']:>7} {t['exit 1']:>7} "
              f"{t['exit 2']:>7} {t['exit 3']:>7} {res['slowest'][klass]:>6.1f}")  # fmt: skip
    total = Counter[str]()
    for t in tally.values():
        total.update(t)
    print(f"{'total':<15} {total['cases']:>6} {total['crashes']:>6} {total['hangs']:>5}")
    print(f"\ndistinct crashes: {len(res['crashes'])}")
    for sig, (case, _) in res["crashes"].items():
        print(f"  {sig}  [{case.klass}] {' '.join(case.argv)[:160]}")
    print("\nmost frequent messages per class:")
    for klass in sorted(res["messages"]):
        for msg, count in res["messages"][klass].most_common(4):
            print(f"  {klass:<14} {count:>5}  {msg}")
    if res["noisy"]:
        print("\noutput besides the error line (C++ / numpy):")
        for text, count in res["noisy"].most_common(5):
            print(f"  {count:>5}  {text}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "collide-fuzz")
    ap.add_argument("--classes", default="", help="comma list: run only these classes")
    ap.add_argument("--no-faults", action="store_true", help="skip the subprocess fault cases")
    args = ap.parse_args()
    res = campaign(args.cases, args.seed, args.out, set(filter(None, args.classes.split(","))) or None,
                   faults=not args.no_faults)  # fmt: skip
    report(res)
    (args.out / "tally.json").write_text(json.dumps({k: dict(v) for k, v in res["tally"].items()}, indent=1))
    return 1 if res["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
