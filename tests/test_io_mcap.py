"""read_log on real ROS 2 MCAP files written in tmp_path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from collide.errors import ConfigError, LogReadError, ModelError, SignalError
from collide.io import parse_path, read_log
from test_io_helpers import PANDA_JOINTS, js_msg, uniform_js, write_ros2_mcap


def test_single_joint_state_defaults(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "a.mcap", {"/joint_states": uniform_js("/joint_states", 500, 1000.0)})
    rec = read_log(p)
    assert rec.n_samples == 500
    assert rec.dt_s == pytest.approx(1e-3, rel=1e-9)
    assert np.all(np.diff(rec.t_ns) == 1_000_000)
    assert set(rec.signals) == {"q", "dq", "tau_m"}
    assert rec.sources["q"] == "/joint_states.position"
    assert rec.joint_names == PANDA_JOINTS
    t = rec.t_s
    # identity on the primary's own stamps: exactly the written values
    np.testing.assert_allclose(rec["q"], np.sin(t[:, None] + np.arange(7)), atol=1e-12)
    np.testing.assert_allclose(rec["tau_m"][:, 2], 30.0 + t, atol=1e-12)
    assert rec.time_source == "log"
    assert rec.path == str(p)
    assert rec.meta["bindings_how"]["q"] == "auto"


def test_two_rates_linear_interpolation_on_overlap(tmp_path: Path) -> None:
    # q at 1 kHz from t0 = 1 s; tau_J at 250 Hz starting 10 ms later, linear in time.
    fast = uniform_js("/fast", 1000, 1000.0)
    slow = []
    for i in range(240):
        t = 1_010_000_000 + i * 4_000_000
        ts = (t - 1_000_000_000) * 1e-9
        slow.append((t, js_msg(t, PANDA_JOINTS, eff=5.0 + 2.0 * ts * np.arange(1, 8))))
    p = write_ros2_mcap(tmp_path / "b.mcap", {"/fast": fast, "/slow": slow})
    rec = read_log(p, bindings={"q": "/fast.position", "tau_J": "/slow.effort"})
    # overlap: 1.010 .. 1.010 + 239*4 ms = 1.966 s, ticks of the 1 kHz primary
    assert rec.t_ns[0] == 1_010_000_000
    assert rec.t_ns[-1] == 1_966_000_000
    assert np.all(np.diff(rec.t_ns) == 1_000_000)
    ts = (rec.t_ns - 1_000_000_000) * 1e-9
    # a linear signal is reproduced exactly between its samples by linear interpolation
    np.testing.assert_allclose(rec["tau_J"], 5.0 + 2.0 * ts[:, None] * np.arange(1, 8), atol=1e-9)
    assert rec.sources == {"q": "/fast.position", "tau_J": "/slow.effort"}


def test_rate_override_and_index_paths(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "c.mcap", {"/js": uniform_js("/js", 1001, 1000.0)})
    rec = read_log(p, bindings={"q": "/js.position[0:3]", "dq": "-/js.velocity[0:3]"}, rate_hz=200.0)
    assert rec.n_samples == 201
    assert rec.dt_s == pytest.approx(5e-3)
    assert rec["q"].shape == (201, 3)
    np.testing.assert_allclose(rec["dq"], -np.cos(rec.t_s[:, None] + np.arange(3)), atol=2e-6)
    one = read_log(p, bindings={"q": "/js.position[6]", "tau_J": "/js.effort[6]"})
    assert one["tau_J"].shape == (1001, 1) and one["dq"].shape == (1001, 1)
    assert one.joint_names == ("panda_joint7",)
    np.testing.assert_allclose(one["dq"][:, 0], np.cos(one.t_s + 6), atol=1e-12)


def test_path_syntax() -> None:
    mp = parse_path("-/robot/state.measured_joint_state.position[1:4]")
    assert (mp.topic, mp.fields, mp.index, mp.negate) == (
        "/robot/state",
        ("measured_joint_state", "position"),
        (1, 4),
        True,
    )
    assert parse_path("/a.b[2]").index == 2
    for bad in ("joint_states.position", "/joint_states", "/x.a-b", "/x.[1]"):
        with pytest.raises(ConfigError, match="message path"):
            parse_path(bad)


def test_reorder_joint_names(tmp_path: Path) -> None:
    perm = [3, 0, 6, 1, 5, 2, 4]
    names = [PANDA_JOINTS[i] for i in perm]
    msgs = []
    for i in range(100):
        t = i * 1_000_000
        msgs.append((t, js_msg(t, names, pos=[float(j) for j in perm], vel=[0.0] * 7, eff=[1.0] * 7)))
    p = write_ros2_mcap(tmp_path / "r.mcap", {"/joint_states": msgs})
    rec = read_log(p, joint_names=PANDA_JOINTS)
    np.testing.assert_array_equal(rec["q"][0], np.arange(7.0))
    assert rec.joint_names == PANDA_JOINTS


def test_unknown_joint_names_error(tmp_path: Path) -> None:
    msgs = uniform_js("/joint_states", 50, 100.0, names=[f"j{i}" for i in range(7)])
    p = write_ros2_mcap(tmp_path / "u.mcap", {"/joint_states": msgs})
    with pytest.raises(ModelError, match=r"panda_joint1.*not in '/joint_states.position'"):
        read_log(p, joint_names=PANDA_JOINTS)


def test_extra_joints_in_log_are_ignored(tmp_path: Path) -> None:
    names = list(PANDA_JOINTS) + ["panda_finger_joint1", "panda_finger_joint2"]
    msgs = uniform_js("/joint_states", 50, 100.0, names=names)
    p = write_ros2_mcap(tmp_path / "f.mcap", {"/joint_states": msgs})
    rec = read_log(p, joint_names=PANDA_JOINTS)
    assert rec["q"].shape == (50, 7)


def test_simulator_layout_metadata_and_ground_truth(tmp_path: Path) -> None:
    n = 300
    link = uniform_js("/joint_states", n, 1000.0)
    motor = uniform_js("/motor_states", n, 1000.0, fn=lambda t: 2.0 + t * np.ones(7))
    gt = []
    for i in range(n):
        t = 1_000_000_000 + i * 1_000_000
        eff = np.zeros(7)
        if 100 <= i < 200:
            eff[:4] = [1.0, -2.0, 3.0, 0.5]
        gt.append((t, js_msg(t, PANDA_JOINTS, eff=eff)))
    bindings = {
        "q": "/joint_states.position",
        "dq": "/joint_states.velocity",
        "tau_J": "/joint_states.effort",
        "theta": "/motor_states.position",
        "dtheta": "/motor_states.velocity",
        "tau_m": "/motor_states.effort",
    }
    contacts = {
        "contacts": [
            {
                "t_start_s": 0.1,
                "t_end_s": 0.2,
                "link": "panda_link4",
                "link_index": 4,
                "point_world_m": [0.1, 0.2, 0.3],
                "point_link_m": [0.0, 0.0, 0.05],
                "force_world_n": [10.0, 0.0, 0.0],
                "profile": "ramp-hold-release",
            }
        ],
        "scenario": "link4-impact",
        "seed": 3,
        "robot": "panda",
        "flexible": True,
        "effects": {"noise": False},
        "joint_stiffness": [5000.0] * 7,
        "motor_inertia": [0.3] * 7,
    }
    p = write_ros2_mcap(
        tmp_path / "sim.mcap",
        {"/joint_states": link, "/motor_states": motor, "/collide/ground_truth/tau_ext": gt},
        metadata={"collide": {"layout": "flexible", "bindings": json.dumps(bindings), "format_version": "1"}},
        json_channels={"/collide/ground_truth/contacts": [(1_000_000_000, contacts)]},
    )
    rec = read_log(p, joint_names=PANDA_JOINTS)
    assert set(rec.signals) == set(bindings)
    assert rec.meta["bindings_how"]["theta"] == "metadata"
    assert rec.meta["layout"] == "flexible"
    assert rec.meta["joint_stiffness"] == [5000.0] * 7
    assert rec.meta["scenario"] == "link4-impact"
    np.testing.assert_allclose(rec["theta"], 2.0 + rec.t_s[:, None] * np.ones(7), atol=1e-12)
    gtr = rec.ground_truth
    assert gtr is not None and gtr.tau_ext is not None
    assert gtr.tau_ext.shape == (n, 7)
    np.testing.assert_allclose(gtr.tau_ext[150, :4], [1.0, -2.0, 3.0, 0.5])
    assert gtr.tau_ext[50].tolist() == [0.0] * 7
    (c,) = gtr.contacts
    assert (c.link, c.link_index, c.t_start_s, c.force_world_n) == ("panda_link4", 4, 0.1, (10.0, 0.0, 0.0))


def test_multiple_joint_state_topics_need_bindings(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "m.mcap", {"/a": uniform_js("/a", 20, 100.0), "/b": uniform_js("/b", 20, 100.0)})
    with pytest.raises(LogReadError, match=r"/a \(sensor_msgs/msg/JointState\).*--signal q="):
        read_log(p)


def test_missing_topic_and_field(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "a.mcap", {"/js": uniform_js("/js", 20, 100.0)})
    with pytest.raises(LogReadError, match=r"topic '/nope'.*topics: /js"):
        read_log(p, bindings={"q": "/nope.position"})
    with pytest.raises(LogReadError, match=r"no field 'positon'.*position"):
        read_log(p, bindings={"q": "/js.positon"})


def test_empty_effort_default_dropped(tmp_path: Path) -> None:
    p = write_ros2_mcap(tmp_path / "a.mcap", {"/js": uniform_js("/js", 20, 100.0, with_eff=False)})
    rec = read_log(p)
    assert set(rec.signals) == {"q", "dq"}
    with pytest.raises(LogReadError, match="empty arrays"):
        read_log(p, bindings={"tau_J": "/js.effort"})


def test_nan_few_dropped_many_error(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 1000, 1000.0)
    msgs[500][1]["position"][2] = float("nan")
    p = write_ros2_mcap(tmp_path / "n1.mcap", {"/js": msgs})
    rec = read_log(p)
    assert np.isfinite(rec["q"]).all()
    assert any("dropped 1 of 1000 samples with NaN" in w for w in rec.warnings)
    # the dropped sample is linearly interpolated from its neighbours
    assert rec["q"][500, 2] == pytest.approx(np.sin(0.5 + 2), abs=1e-5)
    for i in range(0, 1000, 50):
        msgs[i][1]["velocity"][0] = float("inf")
    p2 = write_ros2_mcap(tmp_path / "n2.mcap", {"/js": msgs})
    with pytest.raises(SignalError, match=r"signal 'dq' \(/js.velocity\) has 20 of 1000 samples with NaN or inf"):
        read_log(p2)


def test_duplicate_and_out_of_order_stamps(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 200, 1000.0)
    msgs.insert(50, msgs[49])  # duplicate stamp
    msgs[100], msgs[101] = msgs[101], msgs[100]  # out of order
    p = tmp_path / "d.mcap"
    # write in the given (file) order: one topic, no merge by time
    from mcap_ros2.writer import Writer

    from test_io_helpers import JOINT_STATE_DEF

    with open(p, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_DEF)
        for t, m in msgs:
            w.write_message("/js", s, m, log_time=t, publish_time=t)
        w.finish()
    rec = read_log(p)
    assert rec.n_samples == 200
    assert np.all(np.diff(rec.t_ns) == 1_000_000)
    assert any("duplicate stamp" in w for w in rec.warnings)
    assert any("out of order; sorted" in w for w in rec.warnings)
    np.testing.assert_allclose(rec["q"], np.sin(rec.t_s[:, None] + np.arange(7)), atol=1e-12)


def test_gap_warning(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 300, 1000.0)
    msgs = msgs[:100] + msgs[150:]  # a 51 ms hole in a 1 kHz stream
    p = write_ros2_mcap(tmp_path / "g.mcap", {"/js": msgs})
    rec = read_log(p)
    assert any("gaps longer than 10 periods" in w and "0.051 s at t=0.099" in w for w in rec.warnings)
    assert np.all(np.diff(rec.t_ns) == 1_000_000)  # still one uniform clock


def test_header_time(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 100, 1000.0)
    # log time 2 ms after the header stamp
    p = write_ros2_mcap(tmp_path / "h.mcap", {"/js": [(t + 2_000_000, m) for t, m in msgs]})
    log = read_log(p)
    hdr = read_log(p, time_source="header")
    assert hdr.time_source == "header"
    assert int(log.t_ns[0] - hdr.t_ns[0]) == 2_000_000
    with pytest.raises(SignalError, match="time source"):
        read_log(p, time_source="wall")


def test_degrees_warning(tmp_path: Path) -> None:
    deg = np.rad2deg([0.0, -0.78, 0.0, -2.35, 0.0, 1.57, 0.78])
    msgs = uniform_js("/js", 50, 100.0, fn=lambda t: deg)
    p = write_ros2_mcap(tmp_path / "deg.mcap", {"/js": msgs})
    lower = [-2.9, -1.76, -2.9, -3.07, -2.9, -0.02, -2.9]
    upper = [2.9, 1.76, 2.9, -0.07, 2.9, 3.75, 2.9]
    rec = read_log(p, joint_limits=(lower, upper))
    assert any("look like degrees" in w and "[2, 4, 6, 7]" in w for w in rec.warnings)
    ok = write_ros2_mcap(tmp_path / "rad.mcap", {"/js": uniform_js("/js", 50, 100.0, fn=lambda t: np.deg2rad(deg))})
    assert not any("joint limits" in w for w in read_log(ok, joint_limits=(lower, upper)).warnings)


def test_wrong_array_length(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 100, 100.0)
    for i in range(0, 100, 10):
        msgs[i] = (msgs[i][0], js_msg(msgs[i][0], PANDA_JOINTS[:6], pos=[0.0] * 6, vel=[0.0] * 6, eff=[0.0] * 6))
    p = write_ros2_mcap(tmp_path / "w.mcap", {"/js": msgs})
    with pytest.raises(LogReadError, match=r"arrays of varying length \(10x6, 90x7 values\)"):
        read_log(p)
    bare = [(t, js_msg(t, [], pos=[0.1] * 7, vel=[0.0] * 7)) for t in range(0, 200_000_000, 10_000_000)]
    nameless = write_ros2_mcap(tmp_path / "w2.mcap", {"/js": bare})
    with pytest.raises(ModelError, match=r"has 7 values per message but the robot has 6 joints"):
        read_log(nameless, joint_names=PANDA_JOINTS[:6])


def test_default_field_with_varying_length_dropped_with_warning(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 100, 100.0)
    for i in range(0, 100, 5):  # effort has 6 values in 20% of the messages; position is fine
        msgs[i][1]["effort"] = msgs[i][1]["effort"][:6]
    p = write_ros2_mcap(tmp_path / "e.mcap", {"/js": msgs})
    rec = read_log(p)
    assert set(rec.signals) == {"q", "dq"}
    assert any("tau_m=/js.effort skipped" in w and "varying length" in w for w in rec.warnings)
    with pytest.raises(LogReadError, match="varying length"):
        read_log(p, bindings={"tau_m": "/js.effort"})


def test_a_gap_is_a_pause_in_the_stamps_not_a_repeated_value_nor_a_held_flag(tmp_path: Path) -> None:
    """io.align.signal_gaps: a robot at rest (one value repeated at 1 kHz) has no gap; a flag published
    only on change (bursts of toggles, then pauses of 0.7 s) is held, not a stream that paused; a
    50 ms pause in the joint stream is one gap."""
    t0 = 1_000_000_000
    rest = uniform_js("/js", 2000, 1000.0, fn=lambda t: np.full(7, 0.3) if t < 1.0 else 0.3 + 0.1 * np.sin(t - 1.0 + np.arange(7)))  # fmt: skip
    changes = (
        [(0.0, 0)] + [(0.5 + 0.002 * k, k % 2) for k in range(6)] + [(1.2 + 0.002 * k, 1 - k % 2) for k in range(6)]
    )
    flags = [(t0 + round(s * 1e9), js_msg(t0 + round(s * 1e9), PANDA_JOINTS, eff=np.full(7, v))) for s, v in changes + [(1.999, 0)]]  # fmt: skip
    bind = {"q": "/js.position", "dq": "/js.velocity", "tau_m": "/js.effort", "collision_ref": "/flags.effort"}
    rec = read_log(write_ros2_mcap(tmp_path / "hold.mcap", {"/js": rest, "/flags": flags}), bindings=bind)
    assert rec.gaps_ns == () and rec.restart_indices == () and not [w for w in rec.warnings if "gap" in w]
    assert rec["collision_ref"][500:511, 0].max() == 1.0  # the flag is there, held (zero-order)
    paused = rest[:1200] + rest[1250:]
    rec = read_log(write_ros2_mcap(tmp_path / "pause.mcap", {"/js": paused, "/flags": flags}), bindings=bind)
    assert rec.gaps_ns == ((t0 + 1_199_000_000, t0 + 1_250_000_000),)
    gaps = [w for w in rec.warnings if "gap" in w]
    assert len(gaps) == 3 and not [w for w in gaps if "collision_ref" in w]  # q, dq, tau_m: one each
    assert gaps[0] == (
        "signal 'q' (/js.position): 1 gaps longer than 10 periods (1 ms), the longest 0.051 s at t=1.199 s; "
        "values across gaps are linearly interpolated; the monitors restart after each gap"
    )
