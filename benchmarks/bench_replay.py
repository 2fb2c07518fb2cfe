"""Replay speed (issue 7): `collide analyze` end to end on long 1 kHz logs, every monitor's
samples/s, peak memory, a naive reference replay side by side, and cost against log length.

    python benchmarks/bench_replay.py                    # 600k samples (10 min at 1 kHz)
    python benchmarks/bench_replay.py --quick            # smoke run: 20k samples (~20 s cold, ~6 s cached)
    python benchmarks/bench_replay.py --linearity        # also 60k and 600k end to end
    python benchmarks/bench_replay.py --linearity --huge # and 3.6M samples (1 h of log: 1.9 GB, ~13 min to write once)

The log: a flexible-joint Panda (q, dq, tau_J on /joint_states; theta, dtheta, tau_m on
/motor_states; q_d, ground truth), all VII-B effects, multi-sine motion with a common period of
20 s and four hits on links 4-7 per period. 32 s are simulated with collide.simulate (RK4);
the last 20 s (one period, after the sine's start-up blend) are tiled to the wanted length with
continuous time stamps and written with mcap_ros2's Writer in collide.sim.writer's layout
(simulating 600k samples directly takes ~4 min here). The file is cached under
$TMPDIR/collide-bench, keyed by its parameters.

Timings are wall clock, one run each (the machine is shared), or the median of --repeat runs for
the end-to-end rows. collide's modules are compiled to bytecode first, as `pip install .` does: a
`collide` of a user's install does not compile its sources on every start, even where
PYTHONDONTWRITEBYTECODE is set (this sandbox sets it; it would add ~0.2 s to every child). Peak memory of a `collide analyze`
child is its VmHWM (peak RSS of its own address space, read at exit); per monitor, the tracemalloc peak of numpy allocations
during its run (Pinocchio's internal buffers are not counted). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

WINDOW_S = 20.0  # one common period of the multi-sine (all frequencies multiples of 0.05 Hz)
SETTLE_S = 12.0  # the sine's amplitude blend lasts one period of its slowest joint (10 s), then 2 s
FREQ_HZ = (0.1, 0.15, 0.2, 0.25, 0.2, 0.15, 0.25)
AMP_RAD = (0.4, 0.3, 0.3, 0.3, 0.4, 0.3, 0.4)
HITS = (  # (link, peak N, start s within the window, duration s, profile)
    (4, 40.0, 1.0, 0.05, "half-sine"),
    (5, 30.0, 5.5, 0.4, "ramp-hold-release"),
    (6, 30.0, 10.0, 0.1, "half-sine"),
    (7, 20.0, 14.5, 0.3, "ramp-hold-release"),
)
LOG_VERSION = "1"  # bump when the log recipe changes (invalidates the cache)
RIGID_MONITORS = (
    "abs-torque",
    "torque-change",
    "torque-tube",
    "energy",
    "direct",
    "inverse-dynamics",
    "velocity",
    "momentum",
)  # fmt: skip  (Table I rows of compare)


# ---------------------------------------------------------------- the log


def _simulate_window(seed: int):  # -> (SimulationResult, first sample index of the window)
    from collide.sim.robots import Q_READY
    from collide.simulate import ContactSpec, Effects, Scenario, Trajectory, simulate

    contacts = tuple(
        ContactSpec(link=link, peak_force_n=f, t_start_s=SETTLE_S + t, duration_s=d, profile=prof)
        for link, f, t, d, prof in HITS
    )
    scenario = Scenario(
        name="bench-replay",
        flexible=True,
        duration_s=SETTLE_S + WINDOW_S,
        trajectory=Trajectory(kind="sine", q0=Q_READY, amplitude=AMP_RAD, frequency_hz=FREQ_HZ, t0_s=0.0),
        contacts=contacts,
        effects=Effects.realistic(),
        seed=seed,
        description="bench_replay: multi-sine with a 20 s period, four hits per period",
    )
    res = simulate(scenario)
    rate = scenario.rate_hz
    return res, round(SETTLE_S * rate), round(WINDOW_S * rate)


def _tiled_contacts(res, i0: int, width: int, n_samples: int):
    from collide.signals import Contact

    gt = res.recording.ground_truth
    dt = res.recording.dt_s
    t_w0, period, end = i0 * dt, width * dt, (n_samples - 1) * dt
    out: list[Contact] = []
    for j in range(math.ceil(n_samples / width)):
        for c in gt.contacts:
            shift = j * period - t_w0
            if c.t_end_s + shift <= end:
                out.append(replace(c, t_start_s=c.t_start_s + shift, t_end_s=c.t_end_s + shift))
    return tuple(out)


def write_tiled_log(path: Path, n_samples: int, seed: int = 0) -> dict[str, float]:
    """Simulate one window, tile it to n_samples and write it in the simulator's MCAP layout."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as Ros2Writer

    from collide.sim import writer as sw

    t0 = time.perf_counter()
    res, i0, width = _simulate_window(seed)
    t_sim = time.perf_counter() - t0
    rec = res.recording
    window = {name: np.asarray(rec[name][i0 : i0 + width]) for name in rec.signals}
    tau_ext = np.asarray(rec.ground_truth.tau_ext[i0 : i0 + width])
    dt_ns = round(rec.dt_s * 1e9)
    t_first = int(rec.t_ns[0])
    names = list(rec.joint_names)
    streams = [
        (sw.TOPIC_JOINTS, ("q", "dq", "tau_J")),
        (sw.TOPIC_MOTORS, ("theta", "dtheta", "tau_m")),
        (sw.TOPIC_DESIRED, ("q_d", "dq_d", "ddq_d")),
    ]
    cols = {name: window[name].tolist() for name in window}
    gt_cols = tau_ext.tolist()
    empty: list[float] = []
    gt = replace(rec.ground_truth, contacts=_tiled_contacts(res, i0, width, n_samples))
    doc_res = replace(res, recording=replace(rec, ground_truth=gt))
    t0 = time.perf_counter()
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as stream:
        writer = Ros2Writer(stream, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        schema = writer.register_msgdef(sw.JOINT_STATE, sw.JOINT_STATE_DEFINITION)
        raw = writer._writer
        json_channel = raw.register_channel(topic=sw.TOPIC_CONTACTS, message_encoding="json", schema_id=0)
        raw.add_message(channel_id=json_channel, log_time=t_first, publish_time=t_first, sequence=0,
                        data=json.dumps(sw.contacts_document(doc_res), sort_keys=True).encode())  # fmt: skip
        for k in range(n_samples):
            i = k % width
            stamp = t_first + k * dt_ns
            header = {"stamp": {"sec": stamp // 1_000_000_000, "nanosec": stamp % 1_000_000_000}, "frame_id": ""}
            for topic, (a, b, c) in streams:
                writer.write_message(topic, schema, {"header": header, "name": names, "position": cols[a][i],
                                                     "velocity": cols[b][i], "effort": cols[c][i]},
                                     log_time=stamp, publish_time=stamp, sequence=k)  # fmt: skip
            writer.write_message(sw.TOPIC_TAU_EXT, schema, {"header": header, "name": names, "position": empty,
                                                            "velocity": empty, "effort": gt_cols[i]},
                                 log_time=stamp, publish_time=stamp, sequence=k)  # fmt: skip
        writer.add_metadata("collide", {"layout": "flexible",
                                        "bindings": json.dumps(sw.bindings(True), sort_keys=True),
                                        "format_version": sw.FORMAT_VERSION})  # fmt: skip
        writer.finish()
    os.replace(tmp, path)
    return {"simulate_s": t_sim, "write_s": time.perf_counter() - t0}


def cached_log(cache: Path, n_samples: int, seed: int = 0) -> tuple[Path, dict[str, float] | None]:
    """The tiled log of n_samples, written once into cache (None: it was already there)."""
    key = hashlib.sha1(repr((LOG_VERSION, n_samples, seed, WINDOW_S, SETTLE_S, FREQ_HZ, AMP_RAD, HITS)).encode())
    path = cache / f"replay-{n_samples}-{key.hexdigest()[:10]}.mcap"
    if path.is_file():
        return path, None
    cache.mkdir(parents=True, exist_ok=True)
    return path, write_tiled_log(path, n_samples, seed)


# ---------------------------------------------------------------- end to end


_CHILD = """
import atexit, sys, threading, time
_anon = [0]
def _status(key):
    with open('/proc/self/status') as f:
        return int(next((line.split()[1] for line in f if line.startswith(key)), '0'))
def _sample():
    while True:
        _anon[0] = max(_anon[0], _status('RssAnon:'))
        time.sleep(0.02)
def _peak():
    _anon[0] = max(_anon[0], _status('RssAnon:'))
    with open(out, 'w') as f:
        f.write(f"{_status('VmHWM:')} {_anon[0]}")
out = sys.argv[1]
atexit.register(_peak)
threading.Thread(target=_sample, daemon=True).start()
sys.argv = ['collide', *sys.argv[2:]]
from collide.cli import main
main()
"""


_REPLAY = """
import sys, time
from collide import spill
spill.keep_heap_pages()  # as the CLI does for its process
from collide.io import read_log
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import load_robot
robot = load_robot('panda')
t0 = time.perf_counter()
rec = read_log(sys.argv[1], joint_names=robot.joint_names)
t1 = time.perf_counter()
get_monitor(sys.argv[2]).run(rec, robot, MonitorSettings())
print(t1 - t0, time.perf_counter() - t1)
"""


def run_replay(path: Path, monitor: str) -> tuple[float, float]:
    """(read_log s, monitor s) in a fresh child Python, so the sizes do not share one heap."""
    out = subprocess.run(
        [sys.executable, "-c", _REPLAY, str(path), monitor], capture_output=True, text=True, check=True
    )
    read_s, monitor_s = (float(x) for x in out.stdout.split())
    return read_s, monitor_s


def run_cli(args: list[str]) -> tuple[float, float, int, float, float]:
    """(wall s, peak RSS MB, exit code, peak RssAnon MB, CPU s) of `collide ARGS` in a child Python (imports included).

    CPU s: the child's user + system time (all its threads), from getrusage(RUSAGE_CHILDREN).

    Peak RSS is the child's VmHWM (/proc/self/status at exit): the high-water mark of its own
    address space. (ru_maxrss from wait4 would also count the parent's pages at fork.) Peak
    RssAnon (anonymous memory: not the file pages of memory-mapped logs or spilled series) is
    sampled every 20 ms by a thread of the child.
    """
    with tempfile.NamedTemporaryFile("r", suffix=".rss") as rss_file:
        cmd = [sys.executable, "-c", _CHILD, rss_file.name, *args]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        text = Path(rss_file.name).read_text().split()
    if proc.returncode != 0:
        print(proc.stderr.decode()[-2000:], file=sys.stderr)
    hwm, anon = (float(v) / 1024.0 for v in text) if len(text) == 2 else (float("nan"), float("nan"))
    return wall, hwm, proc.returncode, anon, cpu


def run_cli_median(args: list[str], repeat: int) -> tuple[float, float, int, float, float]:
    """run_cli `repeat` times: the median run's wall and CPU s, the largest peaks, the first failing exit code."""
    runs = sorted((run_cli(args) for _ in range(max(1, repeat))), key=lambda r: r[0])
    wall, _, _, _, cpu = runs[len(runs) // 2]
    code = next((r[2] for r in runs if r[2] != 0), 0)
    return wall, max(r[1] for r in runs), code, max(r[3] for r in runs), cpu


def compile_collide() -> None:
    """Bytecode for collide's modules, as `pip install .` writes it (children only read it)."""
    import compileall

    import collide

    compileall.compile_dir(Path(collide.__file__).parent, quiet=1)


def analyze_events(json_path: Path) -> int:
    doc = json.loads(json_path.read_text())
    logs = doc.get("logs", [doc])
    return sum(len(m.get("events", [])) for log in logs for m in log.get("monitors", []))


# ---------------------------------------------------------------- naive reference


def naive_replay(path: Path, robot, n_max: int, k_o: float) -> dict[str, object]:
    """mcap_ros2 message by message, then per-sample Pinocchio and a Python observer loop.

    The link momentum observer of eq. 67 (what analyze runs on this log): q, dq, tau_J from
    /joint_states; p = M(q) dq (crba), beta = g - C^T dq (computeCoriolisMatrix,
    computeGeneralizedGravity, eq. 43), r by the recursion of base.first_order_observer.
    """
    import pinocchio as pin
    from mcap_ros2.reader import read_ros2_messages

    t0 = time.perf_counter()
    q_l, dq_l, tau_l, t_l = [], [], [], []
    for msg in read_ros2_messages(str(path), topics=["/joint_states"]):
        m = msg.ros_msg
        q_l.append(list(m.position))
        dq_l.append(list(m.velocity))
        tau_l.append(list(m.effort))
        t_l.append(msg.log_time_ns)
        if len(t_l) >= n_max:
            break
    q, dq, tau = np.array(q_l), np.array(dq_l), np.array(tau_l)
    t_decode = time.perf_counter() - t0
    n = q.shape[0]
    dt = (t_l[-1] - t_l[0]) * 1e-9 / (n - 1)
    model, data = robot.model, robot.data
    t0 = time.perf_counter()
    p = np.empty_like(q)
    beta = np.empty_like(q)
    for k in range(n):
        mass = pin.crba(model, data, q[k])
        mass = np.triu(mass) + np.triu(mass, 1).T
        c = pin.computeCoriolisMatrix(model, data, q[k], dq[k])
        g = pin.computeGeneralizedGravity(model, data, q[k])
        p[k] = mass @ dq[k]
        beta[k] = g - c.T @ dq[k]
    t_dyn = time.perf_counter() - t0
    t0 = time.perf_counter()
    a = math.exp(-k_o * dt)
    r = np.zeros_like(q)
    u = tau - beta
    rk = np.zeros(q.shape[1])
    for k in range(1, n):
        rk = a * rk + (1.0 - a) * ((p[k] - p[k - 1]) / dt - 0.5 * (u[k - 1] + u[k]))
        r[k] = rk
    t_rec = time.perf_counter() - t0
    return {"n": n, "decode_s": t_decode, "dynamics_s": t_dyn, "recursion_s": t_rec, "r": r}


# ---------------------------------------------------------------- main


def _rate(n: float, s: float) -> str:
    return f"{n / s:,.0f}" if s > 0 else "–"


def _load() -> str:
    """The 1-minute load average (the machine is shared: it says how far wall clock means anything)."""
    return f"{os.getloadavg()[0]:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=600_000, help="samples of the main log (1 kHz)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 20k samples, naive on 5k")
    ap.add_argument("--naive-samples", type=int, default=None,
                    help="samples of the naive replay (default: all up to 600k), extrapolated")  # fmt: skip
    ap.add_argument("--linearity", action="store_true", help="also analyze 60k and 600k samples end to end")
    ap.add_argument("--huge", action="store_true", help="with --linearity: 3.6M samples as well (slow to write once)")
    ap.add_argument("--huge10", action="store_true",
                    help="with --linearity: 36M samples as well (10 h of log: ~19 GB, over 2 h to write once)")  # fmt: skip
    ap.add_argument("--no-monitors", action="store_true", help="skip the per-monitor table")
    ap.add_argument("--repeat", type=int, default=1, help="end-to-end runs per command (the median is shown)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench")
    args = ap.parse_args()
    n_main = 20_000 if args.quick else args.samples
    n_naive = args.naive_samples or (5_000 if args.quick else min(n_main, 600_000))
    console = Console(width=140)

    from collide import spill
    from collide.io import read_log
    from collide.monitors import MONITORS, MonitorSettings
    from collide.robot import load_robot

    spill.keep_heap_pages()  # as the CLI does for its process (a process-wide allocator setting)
    robot = load_robot("panda")
    settings = MonitorSettings()
    path, made = cached_log(args.cache, n_main)
    notes = [f"log: {path} ({path.stat().st_size / 1e6:.0f} MB)"]
    if made:
        notes.append(f"log made now: simulate {made['simulate_s']:.1f} s + tile/write {made['write_s']:.1f} s")

    # -- end to end, one child process each (imports included)
    e2e = Table(title=f"collide analyze end to end, {n_main:,} samples (1 kHz, 7-DoF Panda, flexible)",
                title_justify="left")  # fmt: skip
    for col in ("command", "wall s", "samples/s", "CPU s", "samples/CPU-s", "load", "peak RSS MB",
                "peak RssAnon MB", "events"):  # fmt: skip
        e2e.add_column(col, justify="left" if col == "command" else "right")
    compile_collide()
    wall_imports, rss_imports, _, anon_imports, cpu_imports = run_cli_median(["--help"], args.repeat)
    e2e.add_row("collide --help (imports only)", f"{wall_imports:.2f}", "", f"{cpu_imports:.2f}", "", _load(),
                f"{rss_imports:.0f}", f"{anon_imports:.0f}", "")  # fmt: skip
    e2e_rows: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("analyze LOG (default: link-momentum, eq. 67)", []),
                             ("analyze LOG --monitor momentum (eq. 46)", ["--monitor", "momentum"])):  # fmt: skip
            out = Path(tmp) / "a.json"
            wall, rss, code, anon, cpu = run_cli_median(["analyze", str(path), "--json", str(out), *extra], args.repeat)
            events = str(analyze_events(out)) if code == 0 else f"exit {code}"
            e2e.add_row(label, f"{wall:.2f}", _rate(n_main, wall), f"{cpu:.2f}", _rate(n_main, cpu), _load(),
                        f"{rss:.0f}", f"{anon:.0f}", events)  # fmt: skip
            e2e_rows[label] = wall
    console.print(e2e)

    # -- in process: read once, then every registered monitor
    t0, c0 = time.perf_counter(), time.process_time()
    rec = read_log(path, joint_names=robot.joint_names)
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    n = rec.n_samples
    mon_secs: dict[str, float] = {}
    if not args.no_monitors:
        mt = Table(title=f"every registered monitor, in process, {n:,} samples (read_log {t_read:.2f} s, "
                         f"{_rate(n, t_read)} samples/s)", title_justify="left")  # fmt: skip
        for col in ("monitor", "s", "samples/s", "µs/sample", "peak MB (tracemalloc)"):
            mt.add_column(col, justify="left" if col == "monitor" else "right")
        # torque-tube needs an earlier run of the same trajectory: the log itself stands in
        tube = replace(settings, reference_runs=(rec,))
        for name, monitor in MONITORS.items():
            s = tube if name == "torque-tube" else settings
            if monitor.missing(rec, s) is not None:
                mt.add_row(name, "skipped", "", "", monitor.missing(rec, s) or "")
                continue
            t0 = time.perf_counter()
            monitor.run(rec, robot, s)
            secs = time.perf_counter() - t0
            tracemalloc.start()
            monitor.run(rec, robot, s)
            peak = tracemalloc.get_traced_memory()[1] / 1e6
            tracemalloc.stop()
            mon_secs[name] = secs
            mt.add_row(name, f"{secs:.3f}", _rate(n, secs), f"{secs / n * 1e6:.2f}", f"{peak:.0f}")
        rigid = [m for m in RIGID_MONITORS if m in mon_secs]
        total = sum(mon_secs[m] for m in rigid)
        mt.add_row(f"all rigid monitors of compare ({len(rigid)})", f"{total:.3f}", _rate(n, total),
                   f"{total / n * 1e6:.2f}", "")  # fmt: skip
        console.print(mt)

    # -- where analyze's time goes, in process (the default monitor)
    from collide.analysis import run_analysis
    from collide.monitors.momentum import default_monitor

    default = default_monitor(rec)
    st = Table(title=f"analyze stages in process, {n:,} samples, monitor {default}", title_justify="left")
    for col in ("stage", "s", "samples/s", "CPU s", "samples/CPU-s"):
        st.add_column(col, justify="left" if col == "stage" else "right")
    from collide.monitors import get_monitor
    from collide.monitors.base import run_monitor

    c0 = time.process_time()
    run_monitor(get_monitor(default), rec, robot, settings)  # its CPU time (all threads) alone
    c_mon = time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    bare = run_analysis(rec, robot, [default], settings, isolate_contacts=False)
    t_bare, c_bare = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    full = run_analysis(rec, robot, [default], settings)
    t_full, c_full = time.perf_counter() - t0, time.process_time() - c0
    mon = bare.monitors[0]

    def stage(label: str, wall: float, cpu: float) -> None:
        st.add_row(label, f"{wall:.2f}", _rate(n, wall), f"{cpu:.2f}", _rate(n, cpu))

    stage("read_log (MCAP fast path, 10 signals + ground truth)", t_read, c_read)
    stage(f"monitor {default}", mon.seconds, c_mon)
    stage("thresholds + events + scoring", t_bare - mon.seconds, c_bare - c_mon)
    stage(f"contact isolation of {len(full.monitors[0].events)} events (point, force)", t_full - t_bare,
          c_full - c_bare)  # fmt: skip
    stage("read + monitor (the replay)", t_read + mon.seconds, c_read + c_mon)
    stage("read + whole analysis", t_read + t_full, c_read + c_full)
    console.print(st)
    notes.append(f"load average after the in-process stages: {_load()} (2 cores)")

    # -- naive reference replay, side by side
    naive = naive_replay(path, robot, n_naive, settings.k_o)
    nn = int(naive["n"])  # type: ignore[call-overload]
    t_naive = float(naive["decode_s"]) + float(naive["dynamics_s"]) + float(naive["recursion_s"])  # type: ignore[arg-type]
    head = replace(rec, t_ns=rec.t_ns[:nn], signals={k: v[:nn] for k, v in rec.signals.items()}, ground_truth=None)
    r_batch = get_monitor("link-momentum").run(head, robot, settings).residual
    diff = float(np.abs(np.asarray(naive["r"]) - r_batch).max())
    nt = Table(title=f"naive reference replay, {nn:,} samples"
                     + (f" (of {n:,}: times extrapolated linearly)" if nn < n else ""),
               title_justify="left")  # fmt: skip
    for col in ("stage", "s", "samples/s", f"s for {n:,}"):
        nt.add_column(col, justify="left" if col == "stage" else "right")
    scale = n / nn
    for label, key in (("mcap_ros2 read_ros2_messages, /joint_states", "decode_s"),
                       ("Pinocchio per sample: crba, computeCoriolisMatrix, gravity", "dynamics_s"),
                       ("observer recursion, Python loop (eq. 67)", "recursion_s")):  # fmt: skip
        s = float(naive[key])  # type: ignore[arg-type]
        nt.add_row(label, f"{s:.2f}", _rate(nn, s), f"{s * scale:.1f}")
    nt.add_row("naive total", f"{t_naive:.2f}", _rate(nn, t_naive), f"{t_naive * scale:.1f}")
    default_wall = e2e_rows["analyze LOG (default: link-momentum, eq. 67)"]
    nt.add_row("collide analyze end to end (above)", f"{default_wall:.2f}", _rate(n, default_wall), "")
    nt.add_row("speed-up, analyze end to end vs naive", f"{t_naive * scale / default_wall:.1f}x", "", "")
    if "link-momentum" in mon_secs:
        nt.add_row("speed-up, batch monitor + read vs naive (in process)",
                   f"{t_naive * scale / (mon_secs['link-momentum'] + t_read):.1f}x", "", "")  # fmt: skip
    nt.add_row("max |r_naive - r_batch| [Nm]", f"{diff:.2e}", "", "")
    console.print(nt)

    # -- linearity
    if args.linearity:
        sizes = [60_000, 600_000] + ([3_600_000] if args.huge else []) + ([36_000_000] if args.huge10 else [])
        lt = Table(title=f"cost against log length: collide analyze LOG end to end; read_log + {default} in a child",
                   title_justify="left")  # fmt: skip
        for col in ("samples", "wall s", "samples/s", "µs/sample", "µs/sample - imports", "peak RSS MB",
                    "peak RssAnon MB", "events",
                    "read_log s", "monitor s", "replay µs/sample"):  # fmt: skip
            lt.add_column(col, justify="right")
        for size in sizes:
            lpath, lmade = cached_log(args.cache, size)
            if lmade:
                notes.append(f"{size:,}-sample log made now: simulate {lmade['simulate_s']:.1f} s + "
                             f"tile/write {lmade['write_s']:.1f} s")  # fmt: skip
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "a.json"
                wall, rss, code, anon, _ = run_cli(["analyze", str(lpath), "--json", str(out)])
                events = str(analyze_events(out)) if code == 0 else f"exit {code}"
            read_s, monitor_s = run_replay(lpath, default)
            lt.add_row(f"{size:,}", f"{wall:.2f}", _rate(size, wall), f"{wall / size * 1e6:.2f}",
                       f"{(wall - wall_imports) / size * 1e6:.2f}", f"{rss:.0f}", f"{anon:.0f}", events,
                       f"{read_s:.2f}", f"{monitor_s:.2f}", f"{(read_s + monitor_s) / size * 1e6:.2f}")  # fmt: skip
        console.print(lt)
    for line in notes:
        console.print(line)


if __name__ == "__main__":
    main()
