"""Writers of small real logs for the io tests (imported by tests/test_io*.py; holds no tests)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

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
        "header": {
            "stamp": {"sec": int(t_ns) // 1_000_000_000, "nanosec": int(t_ns) % 1_000_000_000},
            "frame_id": frame,
        },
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
    enable_crcs: bool = True,
) -> Path:
    """Write JointState (or other registered types) messages, interleaved by time, with mcap_ros2.

    topics: topic -> [(log_time_ns, message dict)], written in the given order per topic,
    merged across topics by log time. schemas: topic -> (type name, definition) for non-JointState.
    """
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=comp, enable_crcs=enable_crcs)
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
    topic: str,
    n_samples: int,
    rate_hz: float,
    names: Sequence[str] = PANDA_JOINTS,
    t0_ns: int = 1_000_000_000,
    fn: Any = None,
    with_vel: bool = True,
    with_eff: bool = True,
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


# ---- ROS 1 / rosbag2 / other encodings, written with rosbags' and mcap's own writers ----

FRANKA_STATE_ROS1 = """std_msgs/Header header
float64[7] q
float64[7] q_d
float64[7] dq
float64[7] dq_d
float64[7] ddq_d
float64[7] theta
float64[7] dtheta
float64[7] tau_J
float64[7] dtau_J
float64[7] tau_J_d
float64[7] joint_contact
float64[7] joint_collision
float64[7] tau_ext_hat_filtered
float64[6] O_F_ext_hat_K
"""

IIWA_JOINT_QUANTITY = """float32 a1
float32 a2
float32 a3
float32 a4
float32 a5
float32 a6
float32 a7
"""


def typestore(ros1: bool, extra: Mapping[str, str] | None = None) -> Any:
    """A rosbags typestore with the standard types and the given (type -> msg text) ones."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    for name, text in (extra or {}).items():
        ts.register(get_types_from_msg(text, name))
    return ts


def rosbags_js(ts: Any, t_ns: int, names: Sequence[str], pos: Any, vel: Any, eff: Any, ros1: bool) -> Any:
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    JS = ts.types["sensor_msgs/msg/JointState"]
    stamp = Time(sec=int(t_ns) // 1_000_000_000, nanosec=int(t_ns) % 1_000_000_000)
    hdr = Header(seq=0, stamp=stamp, frame_id="") if ros1 else Header(stamp=stamp, frame_id="")
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    return JS(header=hdr, name=list(names), position=f(pos), velocity=f(vel), effort=f(eff))


def write_bag(path: Path, msgs: Mapping[str, Sequence[tuple[int, Any, str]]], ts: Any, kind: str = "ros1") -> Path:
    """msgs: topic -> [(t_ns, message object, msgtype)]. kind: ros1 | sqlite3 | mcap."""
    events = sorted((t, topic, m, typ) for topic, items in msgs.items() for t, m, typ in items)
    if kind == "ros1":
        from rosbags.rosbag1 import Writer as W1

        with W1(path) as w:
            conns = {}
            for topic, items in msgs.items():
                conns[topic] = w.add_connection(topic, items[0][2], typestore=ts)
            for t, topic, m, typ in events:
                w.write(conns[topic], t, ts.serialize_ros1(m, typ))
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with W2(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, items in msgs.items():
            conns[topic] = w.add_connection(topic, items[0][2], typestore=ts)
        for t, topic, m, typ in events:
            w.write(conns[topic], t, ts.serialize_cdr(m, typ))
    return path


def write_ros1_mcap(
    path: Path, msgs: Mapping[str, Sequence[tuple[int, Any, str]]], ts: Any, compression: str = "zstd"
) -> Path:
    """A ROS 1-encoded MCAP (profile ros1): ros1msg schemas, ros1-serialized messages."""
    from mcap.writer import CompressionType, Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    with open(path, "wb") as f:
        w = Writer(f, compression=comp)
        w.start(profile="ros1", library="collide-tests")
        chans = {}
        for topic, items in msgs.items():
            typ = items[0][2]
            text, _ = ts.generate_msgdef(typ)
            parts = typ.split("/")
            sid = w.register_schema(f"{parts[0]}/{parts[-1]}", "ros1msg", text.encode())
            chans[topic] = w.register_channel(topic, "ros1", sid)
        events = sorted((t, topic, m, typ) for topic, items in msgs.items() for t, m, typ in items)
        for t, topic, m, typ in events:
            w.add_message(chans[topic], t, ts.serialize_ros1(m, typ), t)
        w.finish()
    return path


def write_json_mcap(
    path: Path, msgs: Mapping[str, Sequence[tuple[int, dict]]], typename: str = "sensor_msgs/msg/JointState"
) -> Path:
    """A JSON-encoded MCAP (Foxglove style)."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="collide-tests")
        sid = w.register_schema(typename, "jsonschema", b'{"type": "object"}')
        chans = {topic: w.register_channel(topic, "json", sid) for topic in msgs}
        events = sorted((t, topic, m) for topic, items in msgs.items() for t, m in items)
        for t, topic, m in events:
            w.add_message(chans[topic], t, json.dumps(m).encode(), t)
        w.finish()
    return path


def cdr_joint_state(
    t_ns: int,
    names: Sequence[str],
    pos: Sequence[float],
    vel: Sequence[float],
    eff: Sequence[float],
    frame: str = "",
    big_endian: bool = False,
    empty_frame_len0: bool = False,
) -> bytes:
    """Hand-made CDR of sensor_msgs/msg/JointState (either endianness; frame_id length 0 or 1 when empty)."""
    import struct

    e = ">" if big_endian else "<"
    out = bytearray(b"\x00\x00\x00\x00" if big_endian else b"\x00\x01\x00\x00")

    def align(a: int) -> None:
        while (len(out) - 4) % a:
            out.append(0)

    def string(s: str, zero_len: bool = False) -> None:
        align(4)
        if zero_len and not s:
            out.extend(struct.pack(e + "I", 0))
            return
        b = s.encode() + b"\x00"
        out.extend(struct.pack(e + "I", len(b)))
        out.extend(b)

    out.extend(struct.pack(e + "iI", int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000))
    string(frame, empty_frame_len0)
    align(4)
    out.extend(struct.pack(e + "I", len(names)))
    for n in names:
        string(n)
    for arr in (pos, vel, eff):
        align(4)
        out.extend(struct.pack(e + "I", len(arr)))
        if len(arr):
            align(8)
            out.extend(struct.pack(e + f"{len(arr)}d", *arr))
    return bytes(out)


def write_raw_cdr_mcap(
    path: Path,
    events: Sequence[tuple[str, int, bytes] | tuple[str, dict[str, str]]],
    compression: str = "zstd",
    chunk_size: int = 4096,
    use_chunking: bool = True,
    other_types: Mapping[str, tuple[str, str]] | None = None,
    js_def: str = JOINT_STATE_DEF,
) -> Path:
    """events in file order: (topic, log_time_ns, CDR bytes), or (name, {key: value}) for a Metadata
    record at that place. JointState (definition js_def) unless other_types[topic]; channels are
    registered when their first message comes (so a Channel record may sit mid-chunk)."""
    from mcap.writer import CompressionType, Writer

    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    with open(path, "wb") as f:
        w = Writer(f, compression=comp, chunk_size=chunk_size, use_chunking=use_chunking)
        w.start(profile="ros2", library="collide-tests")
        schemas: dict[str, int] = {}
        chans: dict[str, int] = {}
        for e in events:
            if len(e) == 2:
                w.add_metadata(*e)
                continue
            topic, t, data = e
            if topic not in chans:
                name, text = (other_types or {}).get(topic, ("sensor_msgs/msg/JointState", js_def))
                if name not in schemas:
                    schemas[name] = w.register_schema(name, "ros2msg", text.encode())
                chans[topic] = w.register_channel(topic, "cdr", schemas[name])
            w.add_message(chans[topic], t, data, t)
        w.finish()
    return path
