"""Logs as other labs record them (issue 14): Franka states with upper-case field names in ROS 2
MCAP and rosbag2-mcap, URDFs with joints the log lacks, joint names with another prefix, ROS 1
CSV exports, motor currents and degenerate logs. Every file is written by the real writers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from collide.io import read_log
from test_io_helpers import FRANKA_STATE_ROS1, typestore, write_bag

T0 = 1_700_000_000_000_000_000

# franka_msgs/FrankaState as franka_ros ships it (ROS 1; a ROS 2 port keeps the field names):
# the full definition, upper-case names and all, as a recorder embeds it.
FRANKA_STATE_FULL = """std_msgs/Header header
float64[6] cartesian_collision
float64[6] cartesian_contact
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
float64[6] K_F_ext_hat_K
float64[2] elbow
float64[2] elbow_d
float64[2] elbow_c
float64[2] delbow_c
float64[2] ddelbow_c
float64[7] joint_collision
float64[7] joint_contact
float64[6] O_F_ext_hat_K
float64[6] O_dP_EE_d
float64[3] O_ddP_O
float64[6] O_dP_EE_c
float64[6] O_ddP_EE_c
float64[7] tau_ext_hat_filtered
float64 m_ee
float64[3] F_x_Cee
float64[9] I_ee
float64 m_load
float64[3] F_x_Cload
float64[9] I_load
float64 m_total
float64[3] F_x_Ctotal
float64[9] I_total
float64[16] O_T_EE
float64[16] O_T_EE_d
float64[16] O_T_EE_c
float64[16] F_T_EE
float64[16] F_T_NE
float64[16] NE_T_EE
float64[16] EE_T_K
float64 time
float64 control_command_success_rate
uint8 ROBOT_MODE_OTHER=0
uint8 ROBOT_MODE_IDLE=1
uint8 ROBOT_MODE_MOVE=2
uint8 robot_mode
franka_msgs/Errors current_errors
franka_msgs/Errors last_motion_errors
"""
FRANKA_ERRORS = "\n".join(
    f"bool {n}"
    for n in (
        "joint_position_limits_violation",
        "cartesian_position_limits_violation",
        "self_collision_avoidance_violation",
        "joint_velocity_violation",
        "tau_J_range_violation",
    )
)
FRANKA_TYPES = {"franka_msgs/msg/FrankaState": FRANKA_STATE_FULL, "franka_msgs/msg/Errors": FRANKA_ERRORS}


def franka_full_msgs(ts: Any, ros1: bool, n: int = 200, rate: float = 1000.0) -> list[tuple[int, Any, str]]:
    """FrankaState messages with every field set; q = 0.1 i, tau_J = 1 + joint index."""
    fields = ts.types["franka_msgs/msg/FrankaState"].__dataclass_fields__
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Errors = ts.types["franka_msgs/msg/Errors"]
    State = ts.types["franka_msgs/msg/FrankaState"]
    sizes = {line.split()[1]: line.split()[0] for line in FRANKA_STATE_FULL.splitlines() if "=" not in line}
    out = []
    for i in range(n):
        t = T0 + int(i * 1e9 / rate)
        stamp = Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        kw: dict[str, Any] = {}
        for name in fields:
            typ = sizes.get(name, "")
            if name == "header":
                kw[name] = Header(seq=i, stamp=stamp, frame_id="") if ros1 else Header(stamp=stamp, frame_id="")
            elif typ.startswith("float64["):
                kw[name] = np.zeros(int(typ[8:-1]))
            elif typ == "float64":
                kw[name] = 0.0
            elif typ == "uint8":
                kw[name] = 2
            elif typ == "franka_msgs/Errors":
                kw[name] = Errors(*([False] * 5))
        kw["q"] = np.full(7, 0.001 * i) + np.arange(7) * 0.1
        kw["dq"] = np.full(7, 1.0)
        kw["tau_J"] = 1.0 + np.arange(7.0)
        kw["O_T_EE"] = np.eye(4).ravel()
        out.append((t, State(**kw), "franka_msgs/msg/FrankaState"))
    return out


def _check_franka(rec: Any, n: int = 200) -> None:
    assert rec.n_samples == n
    assert {"q", "dq", "tau_J", "theta", "tau_ext_ref", "collision_ref"} <= set(rec.signals)
    np.testing.assert_allclose(rec["tau_J"], np.broadcast_to(1.0 + np.arange(7.0), (n, 7)))
    np.testing.assert_allclose(rec["q"][:, 1] - rec["q"][:, 0], 0.1, atol=1e-12)


def write_ros2_franka_mcap(path: Path, ts: Any, msgs: list[tuple[int, Any, str]]) -> Path:
    """A ROS 2 MCAP written with mcap's own writer: the FrankaState schema registered as ros2msg
    with its full definition (dependencies appended, as ros2 bag record embeds them), CDR payloads."""
    from mcap.writer import CompressionType, Writer

    typ = "franka_msgs/msg/FrankaState"
    text, _ = ts.generate_msgdef(typ, ros_version=2)
    assert "tau_J" in text and "K_F_ext_hat_K" in text and "O_T_EE" in text
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="rosbag2")
        sid = w.register_schema(typ, "ros2msg", text.encode())
        ch = w.register_channel("/franka_state_controller/franka_states", "cdr", sid)
        for t, m, _ in msgs:
            w.add_message(ch, t, ts.serialize_cdr(m, typ), t)
        w.finish()
    return path


def test_mcap_ros2_refuses_the_franka_definition() -> None:
    """The premise: mcap_ros2's own parser rejects upper-case field names (so collide must not rely on it)."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    ts = typestore(False, FRANKA_TYPES)
    text, _ = ts.generate_msgdef("franka_msgs/msg/FrankaState", ros_version=2)
    schema = Schema(id=1, name="franka_msgs/msg/FrankaState", encoding="ros2msg", data=text.encode())
    with pytest.raises(Exception, match="tau_J"):
        DecoderFactory().decoder_for("cdr", schema)


def test_franka_state_ros2_mcap_upper_case(tmp_path: Path) -> None:
    ts = typestore(False, FRANKA_TYPES)
    p = write_ros2_franka_mcap(tmp_path / "fr3.mcap", ts, franka_full_msgs(ts, ros1=False))
    _check_franka(read_log(p))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_franka_bag_converted_to_rosbag2(tmp_path: Path, storage: str) -> None:
    """A ROS 1 FrankaState bag, converted to rosbag2 by rosbags' converter, reads like the bag."""
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    ts = typestore(True, FRANKA_TYPES)
    bag = write_bag(tmp_path / "fr3.bag", {"/franka_state_controller/franka_states": franka_full_msgs(ts, True)}, ts)
    _check_franka(read_log(bag))
    out = tmp_path / storage
    convert([bag], out, storage, 9, None, "file", get_typestore(Stores.ROS2_HUMBLE), None, [], [], [], [])
    assert (out / "metadata.yaml").is_file()
    _check_franka(read_log(out))


def test_franka_short_definition_still_reads(tmp_path: Path) -> None:
    """The short FrankaState of the other io tests still reads through rosbag2-mcap."""
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    from test_io_formats import _franka_ros1_msgs

    ts = typestore(True, {"franka_msgs/msg/FrankaState": FRANKA_STATE_ROS1})
    bag = write_bag(tmp_path / "a.bag", {"/franka_states": _franka_ros1_msgs(ts)}, ts)
    convert([bag], tmp_path / "b2", "mcap", 9, None, "file", get_typestore(Stores.ROS2_HUMBLE), None, [], [], [], [])
    assert "tau_J" in read_log(tmp_path / "b2").signals
