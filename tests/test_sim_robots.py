"""The simulator on arms other than the Panda: UR5 (6 DoF) and xArm7 (7 DoF), a URDF arm.

Per robot one 1.1 s run while all joints move, with a push on a middle link and a hit on link n,
written with the real writer, read back with collide.io.read_log and analysed through the CLI.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
import trimesh
from mcap.reader import make_reader
from typer.testing import CliRunner

from collide.cli import app
from collide.io import read_log
from collide.robot import example_robot_data_share, load_robot, load_urdf
from collide.sim.dynamics import end_effector_inertia, true_robot
from collide.sim.robots import (
    DEFAULT_KJ,
    DEFAULT_KP,
    JOINT_DEFLECTION_RAD,
    MOTOR_ACCELERATION,
    PD_DEFLECTION_RAD,
    Q_READY,
)
from collide.simulate import (
    ContactSpec,
    Scenario,
    Trajectory,
    presets_with_reasons,
    robot_defaults,
    simulate,
    write_log,
)

runner = CliRunner()
ROBOTS = ("ur5", "xarm7")
MIDDLE = {"ur5": "forearm_link", "xarm7": 4}  # by name and by 1-based index
PUSH = {"peak_force_n": 40.0, "t_start_s": 0.3, "duration_s": 0.3}  # ramp-hold-release, 0.3-0.6 s
HIT = {"peak_force_n": 60.0, "t_start_s": 0.8, "duration_s": 0.05, "profile": "half-sine"}


# The last links are bodies of revolution about their own joint (the UR's wrist 3 cylinder, the
# xArm's link-7 disc): a push along the surface normal hardly loads that joint, so eq. 58 would
# name the link before. The hit on link n is therefore pushed 45 deg off the normal on the rim
# (inside a friction cone of mu = 1): point, outward normal and tangent in the link frame.
RIM = {
    "ur5": (6, (0.04, 0.07, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "xarm7": (7, (0.0375, 0.0, -0.014), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
}


def _last_link_contact(robot_name: str) -> ContactSpec:
    link, point, normal, tangent = RIM[robot_name]
    robot = load_robot(robot_name)
    sc = Scenario(robot=robot_name).resolved(robot)
    q = sc.trajectory.evaluate(np.array([HIT["t_start_s"]]))[0][0]
    pin.forwardKinematics(robot.model, robot.data, q)
    direction = robot.data.oMi[link].rotation @ ((np.array(tangent) - np.array(normal)) / np.sqrt(2.0))
    return ContactSpec(link=link, point=point, direction_world=tuple(direction), **HIT)


@pytest.fixture(scope="module", params=ROBOTS)
def run(request, tmp_path_factory):
    name = request.param
    robot = load_robot(name)
    contacts = (ContactSpec(link=MIDDLE[name], **PUSH), _last_link_contact(name))
    res = simulate(Scenario(name=f"{name}-two", robot=name, duration_s=1.1, contacts=contacts))
    path = write_log(res, tmp_path_factory.mktemp(name) / f"{name}.mcap")
    return name, robot, res, path


def test_log_round_trips_with_the_robots_joint_names(run):
    name, robot, res, path = run
    rec = read_log(path, joint_names=robot.joint_names)
    assert rec.joint_names == robot.joint_names and len(rec.joint_names) == robot.n
    for signal in ("q", "dq", "tau_m", "q_d"):
        np.testing.assert_array_equal(rec[signal], res.recording[signal])
    np.testing.assert_array_equal(rec.ground_truth.tau_ext, res.recording.ground_truth.tau_ext)
    assert [c.link_index for c in rec.ground_truth.contacts] == [3 if name == "ur5" else 4, robot.n]
    assert rec.ground_truth.contacts[0].link == robot.link_frames[rec.ground_truth.contacts[0].link_index - 1]
    assert rec.meta["robot"] == name and res.scenario.robot == name
    with open(path, "rb") as f:
        ((_, _, msg),) = make_reader(f).iter_messages(topics=["/collide/ground_truth/contacts"])
    assert json.loads(msg.data)["robot"] == name


def test_tau_ext_is_the_contact_jacobian_transpose_force(run):
    """tau_ext = J_c(q)^T f (eq. 6), J_c from the world-aligned frame Jacobian, for both contacts."""
    _, robot, res, _ = run
    rec = res.recording
    m, d = robot.model, robot.data
    t = rec.t_s
    specs = res.scenario.contacts
    for k in np.searchsorted(t, [0.35, 0.45, 0.55, 0.81, 0.825, 0.84]):
        expected = np.zeros(robot.n)
        pin.computeJointJacobians(m, d, rec["q"][k])
        pin.updateFramePlacements(m, d)
        for spec, c in zip(specs, rec.ground_truth.contacts):
            fid = robot.link_frame_id(c.link_index)
            J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            r = d.oMf[fid].rotation @ np.array(c.point_link_m)
            J_c = J[:3] - pin.skew(r) @ J[3:]
            expected += J_c.T @ (spec.profile_at(np.array([t[k]]))[0] * np.array(c.force_world_n))
        assert np.abs(expected).max() > 1.0
        np.testing.assert_allclose(rec.ground_truth.tau_ext[k], expected, atol=1e-9)
    quiet = (t < 0.3) | ((t > 0.6) & (t < 0.8)) | (t > 0.85)
    assert not rec.ground_truth.tau_ext[quiet].any()


def test_contact_points_lie_on_the_collision_mesh_and_push_in(run):
    name, robot, res, _ = run
    for spec, c in zip(res.scenario.contacts, res.recording.ground_truth.contacts):
        geoms = [
            g
            for g in robot.collision_model.geometryObjects
            if g.parentJoint == c.link_index and str(g.meshPath).endswith(".stl")
        ]
        meshes = []
        for g in geoms:
            mesh = trimesh.load(g.meshPath, force="mesh")
            mesh.apply_scale(np.asarray(g.meshScale))
            mesh.apply_transform(g.placement.homogeneous)  # into the joint frame
            meshes.append(mesh)
        frame = robot.model.frames[robot.link_frame_id(c.link_index)]
        p_joint = frame.placement.act(np.array(c.point_link_m))
        dist = min(trimesh.proximity.closest_point_naive(mesh, p_joint[None, :])[1][0] for mesh in meshes)
        assert dist < 1e-9, (name, c.link_index, dist)
        f = np.array(c.force_world_n)
        assert np.linalg.norm(f) == pytest.approx(spec.peak_force_n)
        mesh = meshes[0]
        _, _, face = trimesh.proximity.closest_point_naive(mesh, p_joint[None, :])
        q = res.scenario.trajectory.evaluate(np.array([spec.t_start_s]))[0][0]
        pin.forwardKinematics(robot.model, robot.data, q)
        normal_world = robot.data.oMi[c.link_index].rotation @ mesh.face_normals[face[0]]
        limit = -0.99 if spec.direction_world is None else -0.5  # into the surface
        assert f @ normal_world < limit * np.linalg.norm(f), (name, c.link_index)


def test_analyze_cli_finds_each_contact_on_its_link(run, tmp_path):
    """End to end: `collide analyze x.mcap --robot NAME --json` detects both contacts, right link, no false event."""
    name, _, res, path = run
    out = tmp_path / "a.json"
    r = runner.invoke(app, ["analyze", str(path), "--robot", name, "--json", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["robot"] == name
    (monitor,) = doc["monitors"]
    score = monitor["score"]
    assert score["missed"] == 0 and score["false"] == 0, score
    assert score["link_correct"] == score["link_total"] == 2, (score, monitor["events"])
    assert [e["link_index"] for e in monitor["events"]] == [c.link_index for c in res.recording.ground_truth.contacts]
    assert monitor["events"][0]["link"] == res.recording.ground_truth.contacts[0].link
    # the monitor's own lag after the true tau_ext crosses the threshold: about 1/K_O or less
    assert score["lag_ms_max"] <= 25.0, score
    push, hit = score["contacts"]
    assert push["delay_ms"] <= 50.0 and hit["delay_ms"] <= 15.0, score  # a slow 75 ms ramp; a 50 ms impact


def test_panda_model_on_a_ur5_log_is_one_clear_error(tmp_path):
    path = write_log(simulate(Scenario(robot="ur5", duration_s=0.2)), tmp_path / "ur5.mcap")
    r = runner.invoke(app, ["analyze", str(path), "--json", str(tmp_path / "x.json")])  # default --robot panda
    assert r.exit_code == 1, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert "panda_joint1" in r.output and "shoulder_pan_joint" in r.output and "--robot" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "x.json").exists()


def test_ur5_free_fall_conserves_energy():
    """Zero torque, gravity only, from the UR5's ready pose: T + U_g stays constant."""
    ur5 = load_robot("ur5")
    res = simulate(Scenario(robot="ur5", duration_s=0.5, controller="none", trajectory=Trajectory(kind="hold")))
    q, dq = res.recording["q"], res.recording["dq"]
    m, d = ur5.model, ur5.data
    T = np.array([pin.computeKineticEnergy(m, d, a, b) for a, b in zip(q, dq)])
    U = np.array([pin.computePotentialEnergy(m, d, a) for a in q])
    E = T + U
    assert T.max() > 5.0  # it really fell
    assert np.abs(E - E[0]).max() < 1e-6 * T.max()


@pytest.mark.parametrize("name", ["ur3", "ur5", "ur10", "xarm7"])
def test_defaults_follow_the_rule_and_the_ready_pose_is_regular(name):
    robot = load_robot(name)
    d = robot_defaults(robot)
    q = np.array(d.poses.ready)
    assert np.all(q > robot.lower_limit) and np.all(q < robot.upper_limit)
    pin.computeJointJacobians(robot.model, robot.data, q)
    J = pin.getJointJacobian(robot.model, robot.data, robot.n, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    assert np.linalg.svd(J, compute_uv=False)[5] > 0.1  # away from singular
    z = [robot.data.oMi[j].translation[2] for j in range(1, robot.n + 1)]
    assert min(z[1:]) >= z[0] - 1e-9  # the arm is above its shoulder
    tau = robot.effort_limit
    M = pin.crba(robot.model, robot.data, q)
    np.testing.assert_allclose(d.joints.kp, tau / PD_DEFLECTION_RAD)
    np.testing.assert_allclose(d.joints.kd, 2.0 * np.sqrt(tau / PD_DEFLECTION_RAD * np.diag(M)))
    np.testing.assert_allclose(d.joints.joint_stiffness, tau / JOINT_DEFLECTION_RAD)
    np.testing.assert_allclose(d.joints.motor_inertia, tau / MOTOR_ACCELERATION)
    for p in (d.poses.target, d.poses.reach, tuple(a + b for a, b in zip(d.poses.ready, d.poses.step))):
        assert np.all(np.array(p) > robot.lower_limit) and np.all(np.array(p) < robot.upper_limit)


def test_panda_keeps_its_table():
    d = robot_defaults(load_robot("panda"))
    assert d.joints.kp == DEFAULT_KP and d.joints.joint_stiffness == DEFAULT_KJ and d.poses.ready == Q_READY
    sc = Scenario().resolved(load_robot("panda"))
    assert sc.kp == DEFAULT_KP and sc.trajectory.q0 == Q_READY


def test_flexible_xarm7_resolves_its_fastest_joint():
    """The xArm's joint 7 (1e-4 kg m^2 against K_J = 2000 Nm/rad) sets the step: omega_max dt <= 0.5."""
    res = simulate(Scenario(robot="xarm7", flexible=True, duration_s=0.2))
    omega = res.recording.meta["omega_max_rad_s"]
    assert omega > 2000.0 and omega * res.internal_dt_s <= 0.5 + 1e-12
    K, _ = res.scenario.flexible_parameters()
    rec = res.recording
    np.testing.assert_allclose(rec["tau_J"], K * (rec["theta"] - rec["q"]), atol=1e-9)
    assert rec.meta["joint_stiffness"] == tuple(K) and len(K) == 7
    assert np.abs(rec["q"] - rec["q_d"]).max() < 0.01  # the motor PD tracks the move


def test_presets_adapt_or_say_why(tmp_path):
    presets, missing = presets_with_reasons("ur5")
    assert "link7-impact" in missing and "6 links" in missing["link7-impact"]
    ready = robot_defaults(load_robot("ur5")).poses.ready
    for sc in presets.values():
        sc.validate(6)
        assert sc.robot == "ur5" and max((int(c.link) for c in sc.contacts), default=1) <= 6
    assert presets["free-motion"].trajectory.q0 == ready
    r = runner.invoke(app, ["simulate", "link7-impact", "--robot", "ur5", "--out", str(tmp_path / "x.mcap")])
    assert r.exit_code == 1 and "not available for robot 'ur5'" in r.output
    out = tmp_path / "x7.mcap"
    r = runner.invoke(app, ["simulate", "link7-impact", "--robot", "xarm7", "--duration", "1.4", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "on xarm7" in r.output and "link 7" in r.output
    rec = read_log(out, joint_names=load_robot("xarm7").joint_names)
    assert rec.joint_names == tuple(f"joint{i}" for i in range(1, 8)) and rec.meta["robot"] == "xarm7"
    assert rec.ground_truth.contacts[0].link == "link7"


def test_a_urdf_arm_gets_a_searched_pose_and_runs():
    share = example_robot_data_share()
    urdf = share / "example-robot-data" / "robots" / "ur_description" / "urdf" / "ur5_robot.urdf"
    arm = load_urdf(urdf, package_dirs=[share], name="my-arm")
    d = robot_defaults(arm)
    assert d.poses.source == "searched" and d.joints.rule.startswith("derived")
    q = np.array(d.poses.ready)
    assert np.all(q > arm.lower_limit) and np.all(q < arm.upper_limit)
    res = simulate(Scenario(duration_s=0.3, contacts=(ContactSpec(link=3, t_start_s=0.1, duration_s=0.1),)), robot=arm)
    assert res.scenario.robot == "my-arm" and res.recording.joint_names == arm.joint_names
    assert np.abs(res.recording.ground_truth.tau_ext).max() > 1.0
    assert np.abs(res.recording["q"] - res.recording["q_d"]).max() < 0.01


def test_end_effector_mass_error_on_a_ur5():
    ur5 = load_robot("ur5")
    heavy = true_robot(ur5, 2.0)
    extra = sum(i.mass for i in heavy.model.inertias) - sum(i.mass for i in ur5.model.inertias)
    assert extra == pytest.approx(end_effector_inertia(ur5).mass) and extra > 0.1
    res = simulate(
        Scenario(
            robot="ur5",
            duration_s=0.2,
            trajectory=Trajectory(kind="hold"),
            effects=replace(Scenario().effects, ee_mass_factor=2.0),
        )
    )
    sag = res.recording["q"][0] - res.recording["q_d"][0]
    assert np.abs(sag).max() > 1e-4  # the heavier wrist sags the arm against the PD


def test_mesh_scale_is_applied_and_an_unreadable_mesh_is_a_model_error():
    """A URDF <mesh scale=...> (GeometryObject.meshScale) scales the contact surface; a .dae
    collision mesh without its reader gives a ModelError naming it, not a traceback."""
    from collide.errors import ModelError
    from collide.sim.geometry import link_surface

    ur5 = load_robot("ur5")
    plain = link_surface(ur5, 2).triangles
    geom = next(g for g in ur5.collision_model.geometryObjects if g.parentJoint == 2)
    geom.meshScale = np.array([2.0, 2.0, 2.0])
    np.testing.assert_allclose(link_surface(ur5, 2).triangles, 2.0 * plain)
    share = example_robot_data_share()
    dae = share / "example-robot-data" / "robots" / "ur_description" / "meshes" / "ur5" / "visual" / "forearm.dae"
    geom.meshPath = str(dae)
    try:
        import collada  # noqa: F401
    except ImportError:
        with pytest.raises(ModelError, match="forearm.dae"):
            link_surface(ur5, 2)
    else:
        assert len(link_surface(ur5, 2).triangles) > 100


def test_xarm7_flexible_step_is_in_rk4s_asymptotic_range():
    """At the default step (omega_max dt = 0.475, the link-7 mode at ~600 Hz) halving the step
    cuts the error against a 5x finer run by > 10 (fourth order: 16): the mode is resolved."""
    hit = ContactSpec(link=7, peak_force_n=20.0, t_start_s=0.05, duration_s=0.04, profile="half-sine")
    sc = Scenario(robot="xarm7", flexible=True, duration_s=0.15, contacts=(hit,))
    coarse, half, ref = (simulate(replace(sc, dt_internal_s=dt)) for dt in (2e-4, 6.25e-5, 2.5e-5))
    assert coarse.internal_dt_s == pytest.approx(1.25e-4)
    assert coarse.internal_dt_s * coarse.recording.meta["omega_max_rad_s"] <= 0.5
    for name in ("q", "dq", "tau_J"):
        e_coarse = np.abs(coarse.recording[name] - ref.recording[name]).max()
        e_half = np.abs(half.recording[name] - ref.recording[name]).max()
        assert e_coarse > 10.0 * e_half, (name, e_coarse, e_half)
    assert np.abs(coarse.recording["tau_J"] - ref.recording["tau_J"]).max() < 0.01  # Nm, of ~12 Nm
