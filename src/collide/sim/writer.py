"""Write a simulated run as a ROS 2 MCAP in the layout of docs/architecture.md ("Simulator log layout")."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

from collide.errors import ConfigError
from collide.mcap_internals import raw_writer
from collide.sim.dynamics import SimulationResult

FORMAT_VERSION = "1"
JOINT_STATE = "sensor_msgs/msg/JointState"
SEPARATOR = "=" * 80  # between a ROS 2 message definition and each of its dependencies
# the definitions a message with a std_msgs/Header depends on, as they follow its own
HEADER_DEFINITIONS = f"""{SEPARATOR}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

{SEPARATOR}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
JOINT_STATE_DEFINITION = f"""std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort

{HEADER_DEFINITIONS}"""

TOPIC_JOINTS = "/joint_states"
TOPIC_MOTORS = "/motor_states"
TOPIC_DESIRED = "/collide/desired"
TOPIC_TAU_EXT = "/collide/ground_truth/tau_ext"
TOPIC_CONTACTS = "/collide/ground_truth/contacts"


def bindings(flexible: bool) -> dict[str, str]:
    """Signal name -> message path of the simulator layout."""
    b = {
        "q": f"{TOPIC_JOINTS}.position",
        "dq": f"{TOPIC_JOINTS}.velocity",
        "q_d": f"{TOPIC_DESIRED}.position",
        "dq_d": f"{TOPIC_DESIRED}.velocity",
        "ddq_d": f"{TOPIC_DESIRED}.effort",
    }
    if flexible:
        b.update(
            {
                "tau_J": f"{TOPIC_JOINTS}.effort",
                "theta": f"{TOPIC_MOTORS}.position",
                "dtheta": f"{TOPIC_MOTORS}.velocity",
                "tau_m": f"{TOPIC_MOTORS}.effort",
            }
        )
    else:
        b["tau_m"] = f"{TOPIC_JOINTS}.effort"
    return b


def contacts_document(res: SimulationResult) -> dict[str, Any]:
    """The JSON message of /collide/ground_truth/contacts."""
    rec = res.recording
    gt = rec.ground_truth
    meta = rec.meta
    return {
        "contacts": [
            {
                "t_start_s": c.t_start_s,
                "t_end_s": c.t_end_s,
                "link": c.link,
                "link_index": c.link_index,
                "point_world_m": list(c.point_world_m),
                "point_link_m": list(c.point_link_m),
                "force_world_n": list(c.force_world_n),
                "profile": c.profile,
            }
            for c in (gt.contacts if gt is not None else ())
        ],
        "scenario": res.scenario.name,
        "seed": res.scenario.seed,
        "robot": res.scenario.robot,
        "flexible": res.scenario.flexible,
        "effects": res.scenario.effects.as_dict(),
        "joint_stiffness": list(meta["joint_stiffness"]) if meta.get("joint_stiffness") else None,  # type: ignore[call-overload]
        "motor_inertia": list(meta["motor_inertia"]) if meta.get("motor_inertia") else None,  # type: ignore[call-overload]
        "description": res.scenario.description,
        "internal_dt_s": res.internal_dt_s,
    }


def write_log(res: SimulationResult, path: str | Path, chunk_size: int = 1 << 20) -> Path:
    """Write the run to `path` (.mcap, zstd chunks) atomically: a temp file in the folder, renamed.

    (The CLI writes through collide.outfile.atomic_output instead, which also handles `-`,
    devices and leftovers: see write_mcap.)

    Raises:
        ConfigError: the folder does not exist or the file cannot be written.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ConfigError(f"output folder '{folder}' does not exist; create it or pass another --out")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as stream:
            write_mcap(res, stream, chunk_size)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_name, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp_name, path)
    except OSError as err:
        raise ConfigError(f"cannot write '{path}': {err.strerror}") from None
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return path


def write_mcap(res: SimulationResult, stream: BinaryIO, chunk_size: int = 1 << 20) -> None:
    """Write the run as MCAP (zstd chunks) into a binary stream."""
    rec = res.recording
    flexible = res.scenario.flexible
    names = list(rec.joint_names)
    t_ns = rec.t_ns
    sec = (t_ns // 1_000_000_000).tolist()
    nsec = (t_ns % 1_000_000_000).tolist()
    empty: list[float] = []

    def columns(*signals: str) -> list[list[list[float]]]:
        return [np.asarray(rec[s], dtype=np.float64).tolist() for s in signals]

    streams: list[tuple[str, list[list[list[float]]]]] = []
    if flexible:
        streams.append((TOPIC_JOINTS, columns("q", "dq", "tau_J")))
        streams.append((TOPIC_MOTORS, columns("theta", "dtheta", "tau_m")))
    else:
        streams.append((TOPIC_JOINTS, columns("q", "dq", "tau_m")))
    streams.append((TOPIC_DESIRED, columns("q_d", "dq_d", "ddq_d")))
    tau_ext = rec.ground_truth.tau_ext if rec.ground_truth is not None else None
    if tau_ext is None:
        tau_ext = np.zeros((rec.n_samples, rec.n_joints))
    tau_ext_rows: list[list[float]] = np.asarray(tau_ext).tolist()

    writer = Ros2Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    schema = writer.register_msgdef(JOINT_STATE, JOINT_STATE_DEFINITION)
    raw = raw_writer(writer)  # mcap's own Writer, for the JSON channel
    json_channel = raw.register_channel(topic=TOPIC_CONTACTS, message_encoding="json", schema_id=0)
    raw.add_message(
        channel_id=json_channel,
        log_time=int(t_ns[0]),
        publish_time=int(t_ns[0]),
        sequence=0,
        data=json.dumps(contacts_document(res), sort_keys=True).encode(),
    )
    for k in range(rec.n_samples):
        header = {"stamp": {"sec": sec[k], "nanosec": nsec[k]}, "frame_id": ""}
        stamp = int(t_ns[k])
        for topic, (pos, vel, eff) in streams:
            writer.write_message(
                topic,
                schema,
                {"header": header, "name": names, "position": pos[k], "velocity": vel[k], "effort": eff[k]},
                log_time=stamp,
                publish_time=stamp,
                sequence=k,
            )
        writer.write_message(
            TOPIC_TAU_EXT,
            schema,
            {"header": header, "name": names, "position": empty, "velocity": empty, "effort": tau_ext_rows[k]},
            log_time=stamp,
            publish_time=stamp,
            sequence=k,
        )
    writer.add_metadata(
        "collide",
        {
            "layout": "flexible" if flexible else "rigid",
            "bindings": json.dumps(bindings(flexible), sort_keys=True),
            "format_version": FORMAT_VERSION,
        },
    )
    writer.finish()
