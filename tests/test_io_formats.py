"""Every supported input, written with the real writers, reads to the same numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collide.errors import LogReadError, ModelError, SignalError
from collide.io import read_log
from test_io_helpers import (
    FRANKA_STATE_ROS1,
    IIWA_JOINT_QUANTITY,
    PANDA_JOINTS,
    js_msg,
    rosbags_js,
    typestore,
    uniform_js,
    write_bag,
    write_json_mcap,
    write_ros1_mcap,
    write_ros2_mcap,
)

N = 200
RATE = 500.0
T0 = 2_000_000_000


def _expected(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    j = np.arange(7)
    return np.sin(t_s[:, None] + j), np.cos(t_s[:, None] + j), 10.0 * (j + 1) + t_s[:, None]


def _rosbags_msgs(ros1: bool) -> tuple[object, dict]:
    ts = typestore(ros1)
    items = []
    for i in range(N):
        t = T0 + int(i * 1e9 / RATE)
        s = (t - T0) * 1e-9
        q, dq, tau = (a[0] for a in _expected(np.array([s])))
        items.append((t, rosbags_js(ts, t, PANDA_JOINTS, q, dq, tau, ros1), "sensor_msgs/msg/JointState"))
    return ts, {"/joint_states": items}


def _check(rec) -> None:  # type: ignore[no-untyped-def]
    assert rec.n_samples == N
    assert rec.dt_s == pytest.approx(1.0 / RATE)
    q, dq, tau = _expected(rec.t_s)
    np.testing.assert_allclose(rec["q"], q, atol=1e-12)
    np.testing.assert_allclose(rec["dq"], dq, atol=1e-12)
    np.testing.assert_allclose(rec["tau_m"], tau, atol=1e-12)
    assert rec.joint_names == PANDA_JOINTS


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_ros2_mcap_compressions(tmp_path: Path, compression: str) -> None:
    msgs = uniform_js("/joint_states", N, RATE, t0_ns=T0)
    p = write_ros2_mcap(tmp_path / "a.mcap", {"/joint_states": msgs}, compression=compression, chunk_size=4096)
    _check(read_log(p, joint_names=PANDA_JOINTS))


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_ros1_mcap(tmp_path: Path, compression: str) -> None:
    ts, msgs = _rosbags_msgs(ros1=True)
    p = write_ros1_mcap(tmp_path / "r1.mcap", msgs, ts, compression=compression)
    rec = read_log(p, joint_names=PANDA_JOINTS)
    _check(rec)
    assert read_log(p, time_source="header").t_ns[0] == T0


def test_json_mcap(tmp_path: Path) -> None:
    msgs = uniform_js("/joint_states", N, RATE, t0_ns=T0)
    p = write_json_mcap(tmp_path / "j.mcap", {"/joint_states": msgs})
    _check(read_log(p, joint_names=PANDA_JOINTS))


def test_ros1_bag(tmp_path: Path) -> None:
    ts, msgs = _rosbags_msgs(ros1=True)
    p = write_bag(tmp_path / "a.bag", msgs, ts, "ros1")
    _check(read_log(p, joint_names=PANDA_JOINTS))
    hdr = read_log(p, time_source="header")
    assert hdr.time_source == "header" and hdr.t_ns[0] == T0


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_folder(tmp_path: Path, storage: str) -> None:
    ts, msgs = _rosbags_msgs(ros1=False)
    p = write_bag(tmp_path / "bag2", msgs, ts, storage)
    assert (p / "metadata.yaml").is_file()
    _check(read_log(p, joint_names=PANDA_JOINTS))
    from collide.io.read import open_source

    # one-file mcap storage is read by collide's own MCAP reader (fast path), sqlite3 by rosbags
    assert open_source(p).format == ("rosbag2 (mcap)" if storage == "mcap" else "rosbag2")


def _franka_ros1_msgs(ts: object, n: int = 100, rate: float = 1000.0) -> list:
    State = ts.types["franka_msgs/msg/FrankaState"]  # type: ignore[attr-defined]
    Header = ts.types["std_msgs/msg/Header"]  # type: ignore[attr-defined]
    Time = ts.types["builtin_interfaces/msg/Time"]  # type: ignore[attr-defined]
    out = []
    for i in range(n):
        t = T0 + int(i * 1e9 / rate)
        a = lambda k, off=0.0, i=i: np.full(k, float(i) + off)  # noqa: E731
        coll = np.zeros(7)
        if i >= 50:
            coll[3] = 1.0
        m = State(
            header=Header(seq=i, stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id=""),
            q=a(7, 0.1),
            q_d=a(7, 0.2),
            dq=a(7, 0.3),
            dq_d=a(7, 0.4),
            ddq_d=a(7, 0.5),
            theta=a(7, 0.6),
            dtheta=a(7, 0.7),
            tau_J=a(7, 0.8),
            dtau_J=a(7),
            tau_J_d=a(7),
            joint_contact=coll,
            joint_collision=coll,
            tau_ext_hat_filtered=np.arange(7.0) + 1.0,
            O_F_ext_hat_K=np.zeros(6),
        )
        out.append((t, m, "franka_msgs/msg/FrankaState"))
    return out


@pytest.mark.parametrize("container", ["bag", "mcap"])
def test_franka_state_ros1_autodetected(tmp_path: Path, container: str) -> None:
    ts = typestore(True, {"franka_msgs/msg/FrankaState": FRANKA_STATE_ROS1})
    msgs = {"/franka_state_controller/franka_states": _franka_ros1_msgs(ts)}
    if container == "bag":
        p = write_bag(tmp_path / "f.bag", msgs, ts, "ros1")
    else:
        p = write_ros1_mcap(tmp_path / "f.mcap", msgs, ts)
    rec = read_log(p, joint_names=PANDA_JOINTS)
    assert {"q", "dq", "theta", "dtheta", "tau_J", "q_d", "dq_d", "ddq_d", "tau_ext_ref", "collision_ref"} <= set(
        rec.signals
    )
    i = np.arange(100.0)
    np.testing.assert_allclose(rec["q"][:, 0], i + 0.1)
    np.testing.assert_allclose(rec["tau_J"][:, 6], i + 0.8)
    np.testing.assert_allclose(rec["dtheta"][:, 2], i + 0.7)
    # Franka's estimate is +(tau_J - model); the survey's tau_ext has the opposite sign
    np.testing.assert_allclose(rec["tau_ext_ref"][0], -(np.arange(7.0) + 1.0))
    assert rec.sources["tau_ext_ref"].startswith("-/franka_state_controller")
    assert rec["collision_ref"][:50, 3].max() == 0.0 and rec["collision_ref"][50:, 3].min() == 1.0
    assert rec.meta["bindings_how"]["q"] == "auto"
    # no names in FrankaState: a model of another size is refused
    from collide.errors import ModelError

    with pytest.raises(ModelError, match="has 7 values per message but the robot has 6 joints"):
        read_log(p, joint_names=PANDA_JOINTS[:6])


FRANKA_ROBOT_STATE_ROS2 = """std_msgs/Header header
CollisionIndicators collision_indicators
sensor_msgs/JointState measured_joint_state
sensor_msgs/JointState desired_joint_state
sensor_msgs/JointState measured_joint_motor_state
float64[7] ddq_d
float64[7] dtau_j
sensor_msgs/JointState tau_ext_hat_filtered
float64 time
uint8 robot_mode
================================================================================
MSG: franka_msgs/CollisionIndicators
geometry_msgs/Vector3 is_cartesian_linear_collision
float64[7] is_joint_collision
float64[7] is_joint_contact
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: sensor_msgs/JointState
std_msgs/Header header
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


def test_franka_robot_state_ros2_autodetected(tmp_path: Path) -> None:
    perm = [6, 5, 4, 3, 2, 1, 0]  # the measured state lists joints in reverse: reordered by name
    msgs = []
    for i in range(100):
        t = T0 + i * 1_000_000
        names = [PANDA_JOINTS[k] for k in perm]
        val = [float(k) + 0.001 * i for k in perm]
        js = js_msg(t, names, val, val, [10.0 + v for v in val])
        tau_ext = js_msg(t, PANDA_JOINTS, eff=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
        msgs.append(
            (
                t,
                {
                    "header": js["header"],
                    "collision_indicators": {
                        "is_cartesian_linear_collision": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "is_joint_collision": [0.0] * 6 + [float(i >= 30)],
                        "is_joint_contact": [0.0] * 7,
                    },
                    "measured_joint_state": js,
                    "desired_joint_state": js,
                    "measured_joint_motor_state": js_msg(t, PANDA_JOINTS, [0.5] * 7, [0.25] * 7, []),
                    "ddq_d": [0.0] * 7,
                    "dtau_j": [0.0] * 7,
                    "tau_ext_hat_filtered": tau_ext,
                    "time": 0.0,
                    "robot_mode": 2,
                },
            )
        )
    p = write_ros2_mcap(
        tmp_path / "fr.mcap",
        {"/franka_robot_state_broadcaster/robot_state": msgs},
        schemas={
            "/franka_robot_state_broadcaster/robot_state": ("franka_msgs/msg/FrankaRobotState", FRANKA_ROBOT_STATE_ROS2)
        },
    )
    rec = read_log(p, joint_names=PANDA_JOINTS)
    np.testing.assert_allclose(rec["q"][0], np.arange(7.0))
    np.testing.assert_allclose(rec["tau_J"][10], 10.0 + np.arange(7.0) + 0.01)
    np.testing.assert_allclose(rec["theta"][0], 0.5)
    np.testing.assert_allclose(rec["tau_ext_ref"][0], -np.arange(1.0, 8.0))
    assert rec["collision_ref"][29, 6] == 0.0 and rec["collision_ref"][30, 6] == 1.0


def test_iiwa_joint_torque(tmp_path: Path) -> None:
    defs = {
        "iiwa_msgs/msg/JointQuantity": IIWA_JOINT_QUANTITY,
        "iiwa_msgs/msg/JointTorque": "std_msgs/Header header\niiwa_msgs/JointQuantity torque\n",
        "iiwa_msgs/msg/JointPosition": "std_msgs/Header header\niiwa_msgs/JointQuantity position\n",
    }
    ts = typestore(True, defs)
    Q = ts.types["iiwa_msgs/msg/JointQuantity"]
    H = ts.types["std_msgs/msg/Header"]
    Tm = ts.types["builtin_interfaces/msg/Time"]
    JT, JP = ts.types["iiwa_msgs/msg/JointTorque"], ts.types["iiwa_msgs/msg/JointPosition"]
    tq, ps = [], []
    for i in range(100):
        t = T0 + i * 2_000_000
        h = H(seq=i, stamp=Tm(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id="")
        tq.append((t, JT(header=h, torque=Q(*[float(k) + 0.5 for k in range(7)])), "iiwa_msgs/msg/JointTorque"))
        ps.append((t, JP(header=h, position=Q(*[0.25 * k for k in range(7)])), "iiwa_msgs/msg/JointPosition"))
    p = write_bag(tmp_path / "iiwa.bag", {"/iiwa/state/JointTorque": tq, "/iiwa/state/JointPosition": ps}, ts)
    rec = read_log(p, joint_names=[f"iiwa_joint_{k}" for k in range(1, 8)])
    np.testing.assert_allclose(rec["tau_J"][0], np.arange(7.0) + 0.5)
    np.testing.assert_allclose(rec["q"][5], 0.25 * np.arange(7.0))
    assert rec.sources == {"q": "/iiwa/state/JointPosition.position", "tau_J": "/iiwa/state/JointTorque.torque"}


def test_csv_column_map_and_auto(tmp_path: Path) -> None:
    t = np.arange(300) / 200.0
    q = np.sin(t[:, None] + np.arange(7))
    cols = ["time"] + [f"pos_{k}" for k in range(7)] + [f"tau_J{k}" for k in range(7)] + ["label"]
    label = ((t > 0.5) & (t < 0.8)).astype(float)
    data = np.column_stack([t, q, 2 * q, label])
    p = tmp_path / "x.csv"
    np.savetxt(p, data, delimiter=",", header=",".join(cols), comments="")
    rec = read_log(p, bindings={"q": "pos_0..pos_6"})
    np.testing.assert_allclose(rec["q"], q, atol=1e-12)
    np.testing.assert_allclose(rec["tau_J"], 2 * q, atol=1e-12)
    assert rec.meta["bindings_how"] == {"q": "--signal", "tau_J": "auto"}
    (c,) = rec.ground_truth.contacts  # type: ignore[union-attr]
    assert c.link_index == 0 and c.t_start_s == pytest.approx(0.505) and c.t_end_s == pytest.approx(0.795)
    with pytest.raises(LogReadError, match="no column 'qq0'"):
        read_log(p, bindings={"q": "qq0..qq6"})
    with pytest.raises(SignalError, match="--time log"):
        read_log(p, time_source="header")
    with pytest.raises(SignalError, match="unknown signal 'qq'"):
        read_log(p, bindings={"qq": "pos_0..pos_6"})
    # too few columns for the model: the hint is a column range, not a message-path slice
    with pytest.raises(ModelError, match=r"has 3 values per row .* bind 7 columns, e.g. --signal q=q0..q6 or"):
        read_log(p, bindings={"q": "pos_0..pos_2"}, joint_names=[f"j{k}" for k in range(7)])


FRANKA_TACTILE = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile"


@pytest.mark.skipif(not (FRANKA_TACTILE / "touch_a4.csv").is_file(), reason="franka-tactile dataset not present")
def test_franka_tactile_csv_reads_with_no_options() -> None:
    rec = read_log(FRANKA_TACTILE / "touch_a4.csv", joint_names=PANDA_JOINTS)
    assert rec.rate_hz == pytest.approx(200.0, rel=1e-3)
    assert {"q", "dq", "tau_J", "q_d", "dq_d", "tau_ext_ref"} <= set(rec.signals)
    assert any("duplicate stamp" in w for w in rec.warnings)
    gt = rec.ground_truth
    assert gt is not None and len(gt.contacts) == 15
    assert all(c.link == "" and c.link_index == 0 and 0.2 < c.t_end_s - c.t_start_s < 1.0 for c in gt.contacts)
    # survey sign: tau_ext_ref = -(Franka's tau_ext); at rest eq. 16 gives tau_ext = g - tau_J, and
    # during touches Franka's estimate tracks tau_J - g: so ours moves against tau_J's deviation.
    raw = np.loadtxt(FRANKA_TACTILE / "touch_a4.csv", delimiter=",", skiprows=1, max_rows=1)
    np.testing.assert_allclose(rec["tau_ext_ref"][0], -raw[16:23])


@pytest.mark.skipif(not (FRANKA_TACTILE / "touch_a4.csv").is_file(), reason="franka-tactile dataset not present")
def test_franka_tau_ext_sign_matches_survey_convention() -> None:
    """tau_ext_ref (flipped Franka estimate) follows eq. 16 at rest, tau_ext = g(q) - tau_J."""
    from collide.robot import load_robot

    model = load_robot("panda")
    rec = read_log(FRANKA_TACTILE / "touch_a4.csv", joint_names=model.joint_names)
    est = model.gravity(rec["q"]) - rec["tau_J"]
    for j in (0, 2, 3, 4):  # joints the touches load clearly (std of est > 0.2 Nm)
        a = est[:, j] - est[:, j].mean()
        b = rec["tau_ext_ref"][:, j] - rec["tau_ext_ref"][:, j].mean()
        assert np.corrcoef(a, b)[0, 1] > 0.8, j
