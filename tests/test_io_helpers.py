"""Writers of small real logs for the io tests (imported by tests/test_io*.py; holds no tests)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

JOINT_STATE_DEF = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


def js_msg(t_ns: int, names: Sequence[str], pos: Any = (), vel: Any = (), eff: Any = (), frame: str = "") -> dict:
    return {
        "header": {"stamp": {"sec": int(t_ns) // 1_000_000_000, "nanosec": int(t_ns) % 1_000_000_000}, "frame_id": frame},
        "name": list(names),
        "position": [float(x) for x in pos],
        "velocity": [float(x) for x in vel],
        "effort": [float(x) for x in eff],
    }


def write_ros2_mcap(
    path: Path,
    topics: Mapping[str, Sequence[tuple[int, dict]]],
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    json_channels: Mapping[str, Sequence[tuple[int, Any]]] | None = None,
    compression: str = "zstd",
    chunk_size: int = 1024 * 1024,
    log_times: Mapping[str, Sequence[int]] | None = None,
    schemas: Mapping[str, tuple[str, str]] | None = None,
) -> Path:
    """Write JointState (or other registered types) messages, interleaved by time, with mcap_ros2.

    topics: topic -> [(log_time_ns, message dict)], written in the given order per topic,
    merged across topics by log time. schemas: topic -> (type name, definition) for non-JointState.
    """
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=comp)
        reg: dict[str, Any] = {}
        for topic in topics:
            name, text = (schemas or {}).get(topic, ("sensor_msgs/msg/JointState", JOINT_STATE_DEF))
            if name not in reg:
                reg[name] = w.register_msgdef(name, text)
        events: list[tuple[int, int, str, Any]] = []
        k = 0
        for topic, msgs in topics.items():
            for t, m in msgs:
                events.append((t, k, topic, m))
                k += 1
        events.sort(key=lambda e: (e[0], e[1]))
        name_of = {topic: (schemas or {}).get(topic, ("sensor_msgs/msg/JointState", ""))[0] for topic in topics}
        json_ids: dict[str, int] = {}
        if json_channels:
            sid = w._writer.register_schema("collide/Contacts", "jsonschema", b"{}")
            for topic in json_channels:
                json_ids[topic] = w._writer.register_channel(topic, "json", sid)
            for topic, msgs in json_channels.items():
                for t, m in msgs:
                    w._writer.add_message(json_ids[topic], t, json.dumps(m).encode(), t)
        for t, _, topic, m in events:
            w.write_message(topic, reg[name_of[topic]], m, log_time=t, publish_time=t)
        for name, data in (metadata or {}).items():
            w.add_metadata(name, dict(data))
        w.finish()
    return path


def uniform_js(
    topic: str, n_samples: int, rate_hz: float, names: Sequence[str] = PANDA_JOINTS, t0_ns: int = 1_000_000_000,
    fn: Any = None, with_vel: bool = True, with_eff: bool = True,
) -> list[tuple[int, dict]]:
    """JointState messages at a fixed rate; fn(t_s) -> (n,) positions (default sin per joint)."""
    n = len(names)
    out = []
    for i in range(n_samples):
        t_ns = t0_ns + int(round(i * 1e9 / rate_hz))
        ts = (t_ns - t0_ns) * 1e-9
        pos = fn(ts) if fn is not None else np.sin(ts + np.arange(n))
        vel = np.cos(ts + np.arange(n)) if with_vel else []
        eff = 10.0 * np.arange(1, n + 1) + ts if with_eff else []
        out.append((t_ns, js_msg(t_ns, names, pos, vel, eff)))
    return out
