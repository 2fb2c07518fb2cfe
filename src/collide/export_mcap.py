"""An analysis as MCAP channels (ROS 2, CDR) to overlay on the original log in Foxglove or PlotJuggler.

Every message is stamped on the analysed recording's clock, `Recording.t_ns` (log time =
publish time = header stamp), the clock of the input log (the uniform clock the readers align
the log onto; with `--time header`, the header stamps). Topics per monitor `<m>` (the monitor
name with '-' as '_', e.g. `/collide/link_momentum/...`, since ROS 2 names allow no '-'):

| topic | type | messages | content |
|---|---|---|---|
| `/collide/<m>/residual` | sensor_msgs/msg/JointState | one per sample | `effort` = mu (eqs. 41, 54 ...), `name` = joints (or the monitor for a scalar mu) |
| `/collide/<m>/threshold_upper`, `_lower` | sensor_msgs/msg/JointState | 2 (first and last sample) | `effort` = center +/- epsilon (eq. 54): a constant line |
| `/collide/<m>/collision` | std_msgs/msg/Bool | one per sample | true inside a detected event (i_detect..i_end) |
| `/collide/<m>/force` | geometry_msgs/msg/WrenchStamped | one per event with a force | settled F_ext (eq. 65) in the link frame, torque 0 (a pure force at the point) |
| `/collide/<m>/contact_point` | geometry_msgs/msg/PointStamped | one per event with a point | settled contact point in the link frame |

Event messages are stamped at the event's detection sample; `header.frame_id` is the link
frame (e.g. `panda_link4`, the URDF link name, as in a robot_state_publisher /tf). Skipped
monitors get no channel. An MCAP metadata record `collide_analysis` names the source log.

Per-sample messages are encoded in one numpy pass from a template that mcap_ros2 itself
encodes (their layout is fixed once the joint names are), so only the record writes loop.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.writer import CompressionType, Writer

from collide import spill
from collide.analysis import Analysis, MonitorReport
from collide.errors import ConfigError
from collide.mcap_internals import ros2_encoder
from collide.monitors import MonitorSettings
from collide.outfile import atomic_output
from collide.robot import RobotModel
from collide.sim.writer import HEADER_DEFINITIONS, JOINT_STATE, JOINT_STATE_DEFINITION, SEPARATOR

FloatArray = npt.NDArray[np.float64]

FORMAT_VERSION = "1"
BOOL = "std_msgs/msg/Bool"
BOOL_DEFINITION = "bool data\n"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
WRENCH_STAMPED_DEFINITION = f"""std_msgs/Header header
geometry_msgs/Wrench wrench

{HEADER_DEFINITIONS}
{SEPARATOR}
MSG: geometry_msgs/Wrench
geometry_msgs/Vector3 force
geometry_msgs/Vector3 torque

{SEPARATOR}
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
POINT_STAMPED_DEFINITION = f"""std_msgs/Header header
geometry_msgs/Point point

{HEADER_DEFINITIONS}
{SEPARATOR}
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""
METADATA_NAME = "collide_analysis"


def topic_prefix(monitor: str) -> str:
    """'/collide/<monitor>' with the characters ROS 2 names refuse ('-', '.') as '_'."""
    slug = "".join(c if c.isalnum() or c == "_" else "_" for c in monitor)
    return f"/collide/{slug}"


@dataclass(frozen=True)
class EventForce:
    """The settled estimate of one event in its link frame, for the force and point channels.

    force_link_n / point_link_m: (3,) in the axes of frame `link`, or None where unknown.
    """

    i_sample: int
    link: str
    force_link_n: FloatArray | None
    point_link_m: FloatArray | None


def event_forces(m: MonitorReport, robot: RobotModel, q: FloatArray) -> list[EventForce]:
    """Settled force and contact point of each isolated event of m, in the link frame.

    q: (N, n) the link positions the isolation used (monitors.base.link_state). The link's
    rotation R is taken at the mean q of the settling window, as isolate.estimate_event does,
    so f_link = R^T f_world is the reported force (eq. 65) in link axes.
    """
    import pinocchio as pin

    out = []
    for e in m.events:
        est = e.contact
        if est is None:
            continue
        s = est.settled
        force_link = None
        if s.force_world_n is not None:
            first, last = est.window
            with np.errstate(invalid="ignore"):
                q_set = np.nanmean(q[first : last + 1], axis=0)
            frame = robot.model.getFrameId(s.link)
            pin.framesForwardKinematics(robot.model, robot.data, q_set)
            rotation = np.asarray(robot.data.oMf[frame].rotation)
            force_link = rotation.T @ np.asarray(s.force_world_n, dtype=np.float64)
        point = None if s.contact_point_link_m is None else np.asarray(s.contact_point_link_m, dtype=np.float64)
        if force_link is not None or point is not None:
            out.append(EventForce(e.event.i_detect, s.link, force_link, point))
    return out


def _joint_state_payloads(encode: Callable[[Any], bytes], t_ns: npt.NDArray[np.int64],
                          names: Sequence[str], effort: FloatArray) -> list[bytes]:  # fmt: skip
    """CDR JointState payloads, one per row of effort (K, m), stamped t_ns (K,).

    The template is encoded by mcap_ros2 with zero stamp and effort; with the names fixed,
    stamp.sec / nanosec sit at bytes 4..12 (after the encapsulation header) and effort, the
    last field, fills the last 8 m bytes, so every row is the template with those replaced.
    """
    k, m = effort.shape
    header = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
    template = encode({"header": header, "name": list(names), "position": [], "velocity": [],
                       "effort": [0.0] * m})  # fmt: skip
    size = len(template)
    if m == 0 or template[-8 * m :] != bytes(8 * m) or template[:2] != b"\x00\x01":
        raise ConfigError(  # mcap_ros2 changed its encoding: no silently wrong bytes
            "mcap_ros2 encodes sensor_msgs/JointState in a layout --out-mcap does not know; "
            "install the mcap-ros2-support version in collide's requirements, or leave out --out-mcap"
        )
    dtype = np.dtype({"names": ["sec", "nsec", "effort"], "formats": ["<i4", "<u4", ("<f8", (m,))],
                      "offsets": [4, 8, size - 8 * m], "itemsize": size})  # fmt: skip
    buf = np.frombuffer(template * k, dtype=np.uint8).copy()  # bytes, not fields: keeps the gaps
    rows = buf.view(dtype)
    rows["sec"] = t_ns // 1_000_000_000
    rows["nsec"] = t_ns % 1_000_000_000
    rows["effort"] = effort
    raw = buf.tobytes()
    return [raw[i * size : (i + 1) * size] for i in range(k)]


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


def _xyz(v: FloatArray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


class _Out:
    """mcap Writer with ROS 2 schemas registered once and channels per topic."""

    def __init__(self, stream: Any) -> None:
        self.w = Writer(stream, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self.w.start(profile="ros2", library="collide")
        self.schemas: dict[str, int] = {}
        self.encoders: dict[str, Callable[[Any], bytes]] = {}
        self.defs = {JOINT_STATE: JOINT_STATE_DEFINITION, BOOL: BOOL_DEFINITION,
                     WRENCH_STAMPED: WRENCH_STAMPED_DEFINITION, POINT_STAMPED: POINT_STAMPED_DEFINITION}  # fmt: skip

    def channel(self, topic: str, datatype: str) -> int:
        if datatype not in self.schemas:
            text = self.defs[datatype]
            self.schemas[datatype] = self.w.register_schema(datatype, "ros2msg", text.encode())
            self.encoders[datatype] = ros2_encoder(datatype, text)  # the encoder mcap_ros2's own Writer uses
        return self.w.register_channel(topic=topic, message_encoding="cdr", schema_id=self.schemas[datatype])

    def encoder(self, datatype: str) -> Callable[[Any], bytes]:
        return self.encoders[datatype]


def _write(stream: Any, analysis: Analysis, robot: RobotModel, q: FloatArray | None) -> None:
    rec = analysis.recording
    t_ns = np.asarray(rec.t_ns, dtype=np.int64)
    n = rec.n_samples
    out = _Out(stream)
    # per sample k: (channel, payloads of samples a..b-1) written in time order, block by block (a
    # long log's payloads never exist all at once); thresholds at the first and last sample
    per_sample: list[tuple[int, Callable[[int, int], list[bytes]]]] = []
    at: dict[int, list[tuple[int, bytes]]] = {}
    monitors = []
    for m in analysis.monitors:
        if m.result is None or m.thresholds is None or n == 0:
            continue
        monitors.append(m.name)
        prefix = topic_prefix(m.name)
        mu = np.asarray(m.result.residual, dtype=np.float64)
        names = list(rec.joint_names) if mu.shape[1] == rec.n_joints and m.result.per_joint else (
            [m.name] if mu.shape[1] == 1 else [f"{m.name}_{i + 1}" for i in range(mu.shape[1])])  # fmt: skip
        ch = out.channel(f"{prefix}/residual", JOINT_STATE)
        enc = out.encoder(JOINT_STATE)
        per_sample.append((ch, partial(_residual_payloads, enc, t_ns, names, mu)))
        eps = np.asarray(m.thresholds.values, dtype=np.float64)
        center = np.zeros_like(eps) if m.thresholds.center is None else np.asarray(m.thresholds.center)
        ends = np.array(sorted({0, n - 1}), dtype=np.int64)
        for side, bound in (("upper", center + eps), ("lower", center - eps)):
            ch = out.channel(f"{prefix}/threshold_{side}", JOINT_STATE)
            payloads = _joint_state_payloads(out.encoder(JOINT_STATE), t_ns[ends], names,
                                             np.tile(bound, (ends.size, 1)))  # fmt: skip
            for i, data in zip(ends.tolist(), payloads):
                at.setdefault(i, []).append((ch, data))
        spans = [(e.event.i_detect, e.event.i_end + 1) for e in m.events]
        ch = out.channel(f"{prefix}/collision", BOOL)
        true, false = out.encoder(BOOL)({"data": True}), out.encoder(BOOL)({"data": False})
        per_sample.append((ch, partial(_flags, spans, true, false)))
        if q is None:
            continue
        forces = event_forces(m, robot, q)
        ch_f = ch_p = -1
        if any(f.force_link_n is not None for f in forces):
            ch_f = out.channel(f"{prefix}/force", WRENCH_STAMPED)
        if any(f.point_link_m is not None for f in forces):
            ch_p = out.channel(f"{prefix}/contact_point", POINT_STAMPED)
        for f in forces:
            header = {"stamp": _stamp(int(t_ns[f.i_sample])), "frame_id": f.link}
            if f.force_link_n is not None:
                msg = {"header": header, "wrench": {"force": _xyz(f.force_link_n), "torque": _xyz(np.zeros(3))}}
                at.setdefault(f.i_sample, []).append((ch_f, out.encoder(WRENCH_STAMPED)(msg)))
            if f.point_link_m is not None:
                msg = {"header": header, "point": _xyz(f.point_link_m)}
                at.setdefault(f.i_sample, []).append((ch_p, out.encoder(POINT_STAMPED)(msg)))
    out.w.add_metadata(METADATA_NAME, {
        "format_version": FORMAT_VERSION,
        "source_log": rec.path,
        "robot": analysis.robot,
        "monitors": json.dumps(monitors),
        "time_source": rec.time_source,
    })  # fmt: skip
    add = out.w.add_message
    for a, b in spill.blocks(n):
        stamps = t_ns[a:b].tolist()
        block = [(ch, payloads(a, b)) for ch, payloads in per_sample]
        for j, t in enumerate(stamps):
            for ch, rows in block:
                add(channel_id=ch, log_time=t, data=rows[j], publish_time=t)
            for ch, extra in at.get(a + j, ()):
                add(channel_id=ch, log_time=t, data=extra, publish_time=t)
    out.w.finish()


def _residual_payloads(
    encode: Callable[[Any], bytes], t_ns: npt.NDArray[np.int64], names: Sequence[str], mu: FloatArray, a: int, b: int
) -> list[bytes]:
    """The residual's JointState payloads of samples a..b-1."""
    return _joint_state_payloads(encode, t_ns[a:b], names, mu[a:b])


def _flags(spans: Sequence[tuple[int, int]], true: bytes, false: bytes, a: int, b: int) -> list[bytes]:
    """The collision flag's payloads of samples a..b-1: true inside an event's [i_detect, i_end]."""
    inside = np.zeros(b - a, dtype=bool)
    for s, e in spans:
        if s < b and e > a:
            inside[max(s, a) - a : min(e, b) - a] = True
    return [true if x else false for x in inside.tolist()]


def write_analysis_mcap(path: str | Path, analysis: Analysis, robot: RobotModel,
                        settings: MonitorSettings) -> Path | str:  # fmt: skip
    """Write the analysis as MCAP channels (module docstring) to path, atomically.

    robot and settings must be those of the analysis: they give the link positions the
    isolation used, for the force and contact point in the link frame.

    Raises:
        ConfigError: the folder does not exist or is not writable, or path is a folder.
    """
    from collide.errors import MonitorError
    from collide.monitors.base import link_state

    try:
        q: FloatArray | None = link_state(analysis.recording, settings)[0]
    except MonitorError:
        q = None  # no link positions: no event was isolated either
    from collide.io.remote import url_of

    path = url_of(path) or Path(path)  # a URL stays one (Path would collapse its '//')
    with atomic_output(path) as stream:
        _write(stream, analysis, robot, q)
    return path


__all__ = ["EventForce", "event_forces", "topic_prefix", "write_analysis_mcap"]
