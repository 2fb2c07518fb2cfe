"""Write bench_replay's tiled 1 kHz log fast: the same file, byte for byte, in minutes instead of hours.

bench_replay.write_tiled_log serialises every message with mcap_ros2's encoder from Python lists
(~2.5k samples/s here: 37 min for a 1-hour log under load). The messages of one topic differ
only in their stamp and their three float64 arrays, so here each topic's first message is
encoded by mcap_ros2 as there, its layout read by collide's own CDR parser
(collide.io.fastpath.parse_template), and the messages of a block of samples are that
template with the stamps and floats written in by numpy; each goes to the same mcap Writer
(writer._writer.add_message, the call mcap_ros2's write_message ends in), in the same order
with the same times and sequence numbers. The file is then bench_replay's exactly
(tests: benchmarks/longlog.py --check N compares the two files' bytes for N samples).

    python benchmarks/longlog.py --samples 3600000          # writes into bench_replay's cache
    python benchmarks/longlog.py --check 3000               # byte-compare with write_tiled_log
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_replay as br

BLOCK = 20_000  # samples per vectorised block (one window of the tiling)


def _rows(
    template: bytes, arrays: tuple[tuple[int, int], ...], stamps: np.ndarray, cols: list[np.ndarray]
) -> np.ndarray:
    """(k, L) uint8 messages: the template with stamps (k,) ns and the float arrays (k, n) written in."""
    k = stamps.shape[0]
    rows = np.empty((k, len(template)), dtype=np.uint8)
    rows[:] = np.frombuffer(template, dtype=np.uint8)
    rows[:, 4:8] = (stamps // 1_000_000_000).astype("<i4").view(np.uint8).reshape(k, 4)
    rows[:, 8:12] = (stamps % 1_000_000_000).astype("<u4").view(np.uint8).reshape(k, 4)
    for (off, count), col in zip(arrays, cols):
        if count:
            rows[:, off : off + 8 * count] = np.ascontiguousarray(col, dtype="<f8").view(np.uint8).reshape(k, 8 * count)
    return rows


def write_tiled_log_fast(path: Path, n_samples: int, seed: int = 0, joints_only: bool = False) -> dict[str, float]:
    """bench_replay.write_tiled_log's file, with the messages built by numpy (see the module doc).

    joints_only: /joint_states (q, dq, tau_J) and the contacts only, bound by the metadata as
    q, dq, tau_J (so analyze runs the same default monitor, link-momentum): 3x smaller, for the
    10-hour log (the full layout would be 19 GB of log and 22 GB of spilled signals).
    """
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as Ros2Writer

    from collide.io.fastpath import parse_template
    from collide.sim import writer as sw

    t0 = time.perf_counter()
    res, i0, width = br._simulate_window(seed)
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
    gt = replace(rec.ground_truth, contacts=br._tiled_contacts(res, i0, width, n_samples))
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
        # sample 0 as write_tiled_log writes it: registers the channels in its order, gives the templates
        header = {"stamp": {"sec": t_first // 1_000_000_000, "nanosec": t_first % 1_000_000_000}, "frame_id": ""}
        topics = [(topic, tuple(window[c] for c in cols)) for topic, cols in streams]
        topics.append((sw.TOPIC_TAU_EXT, (np.zeros((width, 0)), np.zeros((width, 0)), tau_ext)))
        if joints_only:
            topics = topics[:1]
        for topic, (a, b, c) in topics:
            writer.write_message(topic, schema, {"header": header, "name": names, "position": a[0].tolist(),
                                                 "velocity": b[0].tolist(), "effort": c[0].tolist()},
                                 log_time=t_first, publish_time=t_first, sequence=0)  # fmt: skip
        encoder = writer._encoders[schema.id]
        plan = []
        for topic, (a, b, c) in topics:
            first = encoder({"header": header, "name": names, "position": a[0].tolist(), "velocity": b[0].tolist(),
                             "effort": c[0].tolist()})  # fmt: skip
            tmpl = parse_template(first)
            assert tmpl is not None
            plan.append((writer._channel_ids[topic], first, tmpl.arrays, (a, b, c)))
        for k0 in range(1, n_samples, BLOCK):
            k1 = min(n_samples, k0 + BLOCK)
            ks = np.arange(k0, k1, dtype=np.int64)
            stamps = t_first + ks * dt_ns
            idx = ks % width
            built = [(cid, _rows(data, arrays, stamps, [x[idx] for x in cols])) for cid, data, arrays, cols in plan]
            stamp_list = stamps.tolist()
            for j, k in enumerate(range(k0, k1)):
                s = stamp_list[j]
                for cid, rows in built:
                    raw.add_message(channel_id=cid, log_time=s, publish_time=s, sequence=k, data=rows[j].tobytes())
        bindings = sw.bindings(True)
        if joints_only:
            bindings = {k: v for k, v in bindings.items() if v.startswith(sw.TOPIC_JOINTS + ".")}
        writer.add_metadata("collide", {"layout": "flexible",
                                        "bindings": json.dumps(bindings, sort_keys=True),
                                        "format_version": sw.FORMAT_VERSION})  # fmt: skip
        writer.finish()
    os.replace(tmp, path)
    return {"simulate_s": t_sim, "write_s": time.perf_counter() - t0}


def cached_log_fast(
    cache: Path, n_samples: int, seed: int = 0, joints_only: bool = False
) -> tuple[Path, dict[str, float] | None]:
    """bench_replay.cached_log's file (same name and bytes), written by write_tiled_log_fast;
    joints_only: the /joint_states-only log, named joints-N-KEY.mcap."""
    import hashlib

    key = hashlib.sha1(
        repr((br.LOG_VERSION, n_samples, seed, br.WINDOW_S, br.SETTLE_S, br.FREQ_HZ, br.AMP_RAD, br.HITS)).encode()
    )
    path = cache / f"{'joints' if joints_only else 'replay'}-{n_samples}-{key.hexdigest()[:10]}.mcap"
    if path.is_file():
        return path, None
    cache.mkdir(parents=True, exist_ok=True)
    return path, write_tiled_log_fast(path, n_samples, seed, joints_only)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=600_000)
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "collide-bench")
    ap.add_argument("--joints-only", action="store_true", help="/joint_states (q, dq, tau_J) and contacts only")
    ap.add_argument("--check", type=int, default=0, help="write N samples both ways and compare the bytes")
    args = ap.parse_args()
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            a, b = Path(tmp) / "slow.mcap", Path(tmp) / "fast.mcap"
            ts = br.write_tiled_log(a, args.check)
            tf = write_tiled_log_fast(b, args.check)
            same = a.read_bytes() == b.read_bytes()
            print(f"{args.check} samples: identical={same}; write_tiled_log {ts['write_s']:.2f} s, "
                  f"fast {tf['write_s']:.2f} s ({a.stat().st_size} / {b.stat().st_size} bytes)")  # fmt: skip
            sys.exit(0 if same else 1)
    path, made = cached_log_fast(args.cache, args.samples, joints_only=args.joints_only)
    size = path.stat().st_size / 1e6
    if made:
        rate = args.samples / made["write_s"]
        print(f"{path}: {size:.0f} MB written in {made['write_s']:.1f} s ({rate:,.0f} samples/s)")
    else:
        print(f"{path}: {size:.0f} MB (cached)")


if __name__ == "__main__":
    main()
