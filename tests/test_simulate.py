"""The ground-truth simulator: physics of the integrator, ground truth, effects, the MCAP layout."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
import trimesh
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from collide.errors import ConfigError
from collide.robot import load_robot
from collide.sim.dynamics import hand_inertia, true_robot
from collide.sim.geometry import link_surface
from collide.simulate import PRESETS, ContactSpec, Effects, Scenario, Trajectory, simulate, write_log

PUSH4 = ContactSpec(link=4, peak_force_n=30.0, t_start_s=0.3, duration_s=0.3)


@pytest.fixture(scope="module")
def rigid_push():
    """1 s rigid run, all joints moving, a 30 N ramp-hold-release push on link 4."""
    return simulate(Scenario(duration_s=1.0, contacts=(PUSH4,)))


@pytest.fixture(scope="module")
def flexible_push():
    """0.8 s flexible run at a 5 kHz log, a 40 N half-sine on link 4."""
    contact = ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.3, duration_s=0.05, profile="half-sine")
    return simulate(Scenario(flexible=True, duration_s=0.8, rate_hz=5000.0, contacts=(contact,)))


def test_free_fall_conserves_energy(panda):
    """Zero torque, gravity only: T + U_g stays constant (the integrator adds no energy)."""
    res = simulate(Scenario(duration_s=0.5, controller="none", trajectory=Trajectory(kind="hold")))
    q, dq = res.recording["q"], res.recording["dq"]
    m, d = panda.model, panda.data
    T = np.array([pin.computeKineticEnergy(m, d, a, b) for a, b in zip(q, dq)])
    U = np.array([pin.computePotentialEnergy(m, d, a) for a in q])
    E = T + U
    assert T.max() > 5.0  # it really fell: several joule of kinetic energy
    assert np.abs(E - E[0]).max() < 1e-6 * T.max()


def test_flexible_free_fall_conserves_energy(panda):
    """Flexible joints, zero motor torque: T + 1/2 dtheta^T B dtheta + U_g + 1/2 delta^T K_J delta constant."""
    res = simulate(Scenario(flexible=True, duration_s=0.4, controller="none", trajectory=Trajectory(kind="hold")))
    rec = res.recording
    K, B = res.scenario.flexible_parameters()
    m, d = panda.model, panda.data
    E = np.array(
        [
            pin.computeKineticEnergy(m, d, q, v)
            + pin.computePotentialEnergy(m, d, q)
            + 0.5 * w @ (B * w)
            + 0.5 * (th - q) @ (K * (th - q))
            for q, v, th, w in zip(rec["q"], rec["dq"], rec["theta"], rec["dtheta"])
        ]
    )
    assert np.abs(rec["tau_J"]).max() > 5.0  # the joints really wind up
    assert np.abs(E - E[0]).max() < 1e-6 * np.ptp(np.array([pin.computePotentialEnergy(m, d, q) for q in rec["q"]]))


def test_rigid_log_satisfies_equation_5(rigid_push, panda):
    """M q'' + C q' + g = tau_m + tau_ext on the logged samples (q'' by central differences)."""
    rec = rigid_push.recording
    q, dq, dt = rec["q"], rec["dq"], rec.dt_s
    ddq = (dq[2:] - dq[:-2]) / (2 * dt)
    lhs = panda.inverse_dynamics(q[1:-1], dq[1:-1], ddq)
    rhs = rec["tau_m"][1:-1] + rec.ground_truth.tau_ext[1:-1]
    assert np.abs(rec.ground_truth.tau_ext).max() > 5.0
    assert np.abs(lhs - rhs).max() < 0.02


def test_tau_ext_equals_contact_jacobian_transpose_force(rigid_push, panda):
    """Ground truth tau_ext = J_c(q)^T f (eq. 6), J_c recomputed from the world-aligned frame Jacobian."""
    rec = rigid_push.recording
    (contact,) = rec.ground_truth.contacts
    m, d = panda.model, panda.data
    fid = panda.link_frame_id(contact.link_index)
    t = rec.t_s
    for k in np.searchsorted(t, [0.31, 0.4, 0.45, 0.55, 0.59]):
        pin.computeJointJacobians(m, d, rec["q"][k])
        pin.updateFramePlacements(m, d)
        J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        oMf = d.oMf[fid]
        p = oMf.act(np.array(contact.point_link_m))
        r = p - oMf.translation
        J_c = J[:3] - pin.skew(r) @ J[3:]  # linear velocity of the contact point
        f = PUSH4.profile_at(np.array([t[k]]))[0] * np.array(contact.force_world_n)
        np.testing.assert_allclose(rec.ground_truth.tau_ext[k], J_c.T @ f, atol=1e-9)
    outside = (t < PUSH4.t_start_s) | (t > PUSH4.t_end_s)
    assert not rec.ground_truth.tau_ext[outside].any()


def test_contact_point_lies_on_the_mesh_and_force_pushes_in(rigid_push, panda):
    (contact,) = rigid_push.recording.ground_truth.contacts
    geom = next(g for g in panda.collision_model.geometryObjects if g.name == "panda_link4_0")
    mesh = trimesh.load(geom.meshPath, force="mesh")
    mesh.apply_transform(geom.placement.homogeneous)  # link frame = joint frame on the Panda
    point = np.array([contact.point_link_m])
    _, distance, face = trimesh.proximity.closest_point_naive(mesh, point)
    assert distance[0] < 1e-9
    pin.forwardKinematics(panda.model, panda.data, rigid_push.scenario.trajectory.evaluate(np.array([0.3]))[0][0])
    normal_world = panda.data.oMi[4].rotation @ mesh.face_normals[face[0]]
    f = np.array(contact.force_world_n)
    assert np.linalg.norm(f) == pytest.approx(30.0)
    assert f @ normal_world < -0.99 * np.linalg.norm(f)  # into the surface, along -normal


def test_every_chosen_point_is_on_its_link_surface_and_outside_the_others(panda):
    contacts = tuple(ContactSpec(link=i, peak_force_n=20.0, t_start_s=0.05, duration_s=0.02) for i in range(2, 8))
    sc = Scenario(duration_s=0.08, contacts=contacts)
    q = sc.trajectory.evaluate(np.array([0.05]))[0][0]
    pin.forwardKinematics(panda.model, panda.data, q)
    others = {}
    for g in panda.collision_model.geometryObjects:
        if str(g.meshPath).endswith(".stl"):
            mesh = trimesh.load(g.meshPath, force="mesh")
            mesh.apply_transform((panda.data.oMi[g.parentJoint] * g.placement).homogeneous)
            others.setdefault(g.parentJoint, []).append(mesh)
    runs = [simulate(sc, seed=seed) for seed in range(8)]
    for c, res in ((c, r) for r in runs for c in r.recording.ground_truth.contacts):
        s = link_surface(panda, c.link_index)
        closest, _ = s.closest(np.array(c.point_link_m))
        assert np.linalg.norm(closest - np.array(c.point_link_m)) < 1e-9
        assert abs(res.recording.ground_truth.tau_ext[:, c.link_index - 1]).max() > 0.0
        p_world = panda.data.oMi[c.link_index].act(np.array(c.point_link_m))
        for joint, meshes in others.items():
            if joint != c.link_index:
                assert not any(m.contains(p_world[None, :])[0] for m in meshes), (c.link_index, joint)


def test_flexible_model_equations_16_17(flexible_push, panda):
    """tau_J = K_J (theta - q) (14); link (16) and motor (17) equations hold on the log."""
    res = flexible_push
    rec, sc = res.recording, res.scenario
    K, B = sc.flexible_parameters()
    np.testing.assert_allclose(rec["tau_J"], K * (rec["theta"] - rec["q"]), atol=1e-9)
    dt = rec.dt_s
    ddq = (rec["dq"][2:] - rec["dq"][:-2]) / (2 * dt)
    ddth = (rec["dtheta"][2:] - rec["dtheta"][:-2]) / (2 * dt)
    mid = slice(1, -1)
    link = (
        panda.inverse_dynamics(rec["q"][mid], rec["dq"][mid], ddq) - rec["tau_J"][mid] - rec.ground_truth.tau_ext[mid]
    )
    motor = B * ddth + rec["tau_J"][mid] - rec["tau_m"][mid]
    assert np.abs(link).max() < 0.05
    assert np.abs(motor).max() < 0.05
    # the joint oscillation is resolved: omega_max * dt_internal <= 0.5, and it is a stiff system
    assert rec.meta["omega_max_rad_s"] > 300.0
    assert rec.meta["omega_max_rad_s"] * res.internal_dt_s <= 0.5 + 1e-12
    assert rec.meta["joint_stiffness"] == tuple(K)


def test_the_log_converges_with_the_integration_step():
    """An 8x finer internal step changes the flexible log by < 1e-6 (the default step resolves it)."""
    contact = ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.1, duration_s=0.05, profile="half-sine")
    sc = Scenario(flexible=True, duration_s=0.3, contacts=(contact,))
    a, b = simulate(sc), simulate(replace(sc, dt_internal_s=2.5e-5))
    assert a.internal_dt_s == pytest.approx(2e-4) and b.internal_dt_s == pytest.approx(2.5e-5)
    for name, tol in (("q", 1e-9), ("dq", 1e-6), ("theta", 1e-9), ("tau_J", 1e-5), ("tau_m", 1e-5)):
        assert np.abs(a.recording[name] - b.recording[name]).max() < tol, name


def test_mcap_has_the_simulator_layout(flexible_push, tmp_path):
    path = write_log(flexible_push, tmp_path / "flex.mcap")
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed away
    rec = flexible_push.recording
    decoded: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        (meta,) = [m for m in reader.iter_metadata() if m.name == "collide"]
        summary = reader.get_summary()
        cdr = [c.topic for c in summary.channels.values() if c.message_encoding == "cdr"]
        for schema, channel, message, msg in reader.iter_decoded_messages(topics=cdr):
            assert schema.name == "sensor_msgs/msg/JointState"
            decoded.setdefault(channel.topic, []).append((message, msg))
        for _schema, channel, message in reader.iter_messages(topics=["/collide/ground_truth/contacts"]):
            assert channel.message_encoding == "json"
            decoded.setdefault(channel.topic, []).append((message, None))
        compression = {c.compression for c in summary.chunk_indexes}
    assert meta.metadata["layout"] == "flexible" and meta.metadata["format_version"] == "1"
    bindings = json.loads(meta.metadata["bindings"])
    assert bindings["tau_J"] == "/joint_states.effort" and bindings["theta"] == "/motor_states.position"
    assert compression == {"zstd"}
    topics = {
        "/joint_states",
        "/motor_states",
        "/collide/desired",
        "/collide/ground_truth/tau_ext",
        "/collide/ground_truth/contacts",
    }
    assert set(decoded) == topics
    for topic in topics - {"/collide/ground_truth/contacts"}:
        msgs = decoded[topic]
        assert len(msgs) == rec.n_samples
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs]
        assert stamps == [r.log_time for r, _ in msgs] == rec.t_ns.tolist()
        assert list(msgs[0][1].name) == [f"panda_joint{i}" for i in range(1, 8)]
    js = np.array([m.effort for _, m in decoded["/joint_states"]])
    np.testing.assert_array_equal(js, rec["tau_J"])
    theta = np.array([m.position for _, m in decoded["/motor_states"]])
    np.testing.assert_array_equal(theta, rec["theta"])
    gt = np.array([m.effort for _, m in decoded["/collide/ground_truth/tau_ext"]])
    np.testing.assert_array_equal(gt, rec.ground_truth.tau_ext)
    assert len(decoded["/collide/ground_truth/tau_ext"][0][1].position) == 0
    ((raw, _),) = decoded["/collide/ground_truth/contacts"]
    doc = json.loads(raw.data)
    assert raw.log_time == rec.t_ns[0]
    (c,) = doc["contacts"]
    truth = rec.ground_truth.contacts[0]
    assert c["link_index"] == 4 and c["force_world_n"] == list(truth.force_world_n)
    assert doc["flexible"] is True and doc["joint_stiffness"] == list(flexible_push.scenario.flexible_parameters()[0])


def test_same_seed_same_file_other_seed_other_noise(tmp_path):
    sc = Scenario(
        duration_s=0.3, effects=Effects.realistic(), contacts=(ContactSpec(link=5, t_start_s=0.1, duration_s=0.1),)
    )
    a, b, c = simulate(sc, seed=7), simulate(sc, seed=7), simulate(sc, seed=8)
    pa, pb, pc = (write_log(r, tmp_path / f"{k}.mcap") for k, r in zip("abc", (a, b, c)))
    assert pa.read_bytes() == pb.read_bytes()
    assert pa.read_bytes() != pc.read_bytes()
    noise_a = a.recording["tau_m"] - a.true_signals["tau_m"]
    noise_c = c.recording["tau_m"] - c.true_signals["tau_m"]
    assert np.abs(noise_a - noise_c).max() > 0.1
    assert a.recording.ground_truth.contacts == b.recording.ground_truth.contacts
    assert a.recording.ground_truth.contacts[0].point_link_m != c.recording.ground_truth.contacts[0].point_link_m


def test_effects_switch_on_and_off():
    sc = Scenario(duration_s=0.5)
    ideal = simulate(sc)
    for name in ("q", "dq", "tau_m"):
        np.testing.assert_array_equal(ideal.recording[name], ideal.true_signals[name])
    noisy = simulate(replace(sc, effects=Effects.realistic().only("torque_noise_nm")))
    e = noisy.recording["tau_m"] - noisy.true_signals["tau_m"]
    assert np.abs(e).max() <= 0.3
    assert np.std(e) == pytest.approx(0.3 / np.sqrt(3.0), rel=0.1)  # uniform on +-0.3 Nm
    np.testing.assert_array_equal(noisy.recording["q"], noisy.true_signals["q"])
    quant = simulate(replace(sc, effects=Effects(torque_bits=12)))
    step = 2 * load_robot().effort_limit / 2**12
    ratio = quant.recording["tau_m"] / step
    np.testing.assert_allclose(ratio, np.round(ratio), atol=1e-6)
    enc = simulate(replace(sc, effects=Effects(encoder_increments=1600)))
    q_step = 2 * np.pi / (1600 * 100)
    assert np.abs(enc.recording["q"] - enc.true_signals["q"]).max() <= q_step / 2 + 1e-12
    assert "torque_noise_nm" in Effects.realistic().active and Effects().active == ()


def test_flexible_torque_effects_hit_tau_j_not_tau_m():
    res = simulate(
        Scenario(flexible=True, duration_s=0.4, effects=Effects(torque_noise_nm=0.3, encoder_increments=1600))
    )
    rec, true = res.recording, res.true_signals
    e = rec["tau_J"] - true["tau_J"]
    assert 0.25 < np.abs(e).max() <= 0.3
    np.testing.assert_array_equal(rec["tau_m"], true["tau_m"])  # the commanded torque is exact
    step = 2 * np.pi / (1600 * 100)
    for name in ("q", "theta"):
        np.testing.assert_allclose(rec[name] / step, np.round(rec[name] / step), atol=1e-6)
    np.testing.assert_allclose(rec["dtheta"][1:], np.diff(rec["theta"], axis=0) / rec.dt_s)


def test_friction_acts_in_the_dynamics_not_in_the_log(panda):
    """Link Coulomb friction is felt by the robot but not in tau_m: the model residual is -tau_F."""
    res = simulate(Scenario(duration_s=1.0, effects=Effects(link_friction_nm=0.5)))
    rec = res.recording
    q, dq, dt = rec["q"], rec["dq"], rec.dt_s
    ddq = (dq[2:] - dq[:-2]) / (2 * dt)
    resid = panda.inverse_dynamics(q[1:-1], dq[1:-1], ddq) - rec["tau_m"][1:-1]
    moving = np.abs(dq[1:-1]) > 0.2
    np.testing.assert_allclose(resid[moving], -0.5 * np.sign(dq[1:-1][moving]), atol=0.03)


def test_harmonic_drive_ripple_is_0_2_nm_at_twice_the_motor_angle(panda):
    """The unmeasured link torque is 0.2 sin(2 N q + phi): fit it by least squares in sin/cos of 2 N q."""
    res = simulate(Scenario(duration_s=1.5, effects=Effects(ripple_nm=0.2)))
    rec = res.recording
    q, dq, dt, mid = rec["q"], rec["dq"], rec.dt_s, slice(1, -1)
    ddq = (dq[2:] - dq[:-2]) / (2 * dt)
    resid = panda.inverse_dynamics(q[mid], dq[mid], ddq) - rec["tau_m"][mid]  # = tau_HD
    arg = 2.0 * res.scenario.effects.gear_ratio * q[mid]
    for j in range(7):
        A = np.stack([np.sin(arg[:, j]), np.cos(arg[:, j])], axis=1)
        coef, *_ = np.linalg.lstsq(A, resid[:, j], rcond=None)
        assert np.hypot(*coef) == pytest.approx(0.2, abs=0.005)
        assert np.abs(A @ coef - resid[:, j]).max() < 0.005


def test_motor_friction_acts_on_the_motor_only(panda):
    """tau_F,theta enters eq. 17 (B theta'' + tau_J = tau_m - tau_F,theta), not the link equation 16."""
    res = simulate(Scenario(flexible=True, duration_s=1.2, effects=Effects(motor_friction_nm=1.0)))
    rec = res.recording
    _, B = res.scenario.flexible_parameters()
    dt, mid = rec.dt_s, slice(1, -1)
    ddq = (rec["dq"][2:] - rec["dq"][:-2]) / (2 * dt)
    ddth = (rec["dtheta"][2:] - rec["dtheta"][:-2]) / (2 * dt)
    motor = B * ddth + rec["tau_J"][mid] - rec["tau_m"][mid]
    link = panda.inverse_dynamics(rec["q"][mid], rec["dq"][mid], ddq) - rec["tau_J"][mid]
    moving = np.abs(rec["dtheta"][mid]) > 0.2
    assert moving.sum() > 1000
    np.testing.assert_allclose(motor[moving], -1.0 * np.sign(rec["dtheta"][mid][moving]), atol=0.05)
    assert np.abs(link).max() < 0.05


def test_true_robot_carries_twice_the_hand_mass(panda):
    hand = hand_inertia(panda)
    assert hand.mass == pytest.approx(0.76)
    heavy = true_robot(panda, 2.0)
    total = sum(i.mass for i in heavy.model.inertias) - sum(i.mass for i in panda.model.inertias)
    assert total == pytest.approx(0.76)
    q = np.repeat(PRESETS["hit-at-rest"].trajectory.start()[None, :], 2, axis=0)
    dg = heavy.gravity(q) - panda.gravity(q)
    assert abs(dg[0, 1]) > 2.0  # a 0.76 kg error ~0.5 m out on the shoulder


def test_orthogonal_force_does_no_net_work(panda):
    """orthogonal-force preset: the force is orthogonal to the contact point's velocity (eq. 30).

    The net work int q_dot^T tau_ext dt (what the energy observer integrates) is a few percent of
    int |f| |v_c| dt, the work the same force would do along the velocity; only the PD's
    compliance under the push lets the point give way a little.
    """
    sc = replace(PRESETS["orthogonal-force"], duration_s=2.1)
    rec = simulate(sc).recording
    (contact,) = rec.ground_truth.contacts
    power = np.einsum("ij,ij->i", rec["dq"], rec.ground_truth.tau_ext)
    m, d = panda.model, panda.data
    fid = panda.link_frame_id(4)
    s = sc.contacts[0].profile_at(rec.t_s)
    parallel = np.zeros(rec.n_samples)
    for k in np.flatnonzero(s):
        pin.forwardKinematics(m, d, rec["q"][k], rec["dq"][k])
        pin.updateFramePlacements(m, d)
        v = pin.getFrameVelocity(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = d.oMf[fid].rotation @ np.array(contact.point_link_m)
        parallel[k] = np.linalg.norm(v.linear + np.cross(v.angular, r)) * s[k] * 40.0
    assert np.abs(rec.ground_truth.tau_ext).max() > 10.0
    assert parallel.sum() * rec.dt_s > 5.0  # J: the point really moves under the force
    assert abs(power.sum()) < 0.05 * parallel.sum()


def test_presets_are_consistent(panda):
    for name, sc in PRESETS.items():
        sc.validate(panda.n)
        assert sc.name == name and sc.description
        assert ("free" in name) == (not sc.contacts)
        for c in sc.contacts:
            assert 20.0 <= c.peak_force_n <= 60.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rate_hz": 0.0}, "log rate"),
        ({"duration_s": 1.0, "contacts": (ContactSpec(t_start_s=0.9, duration_s=0.3),)}, "outside the log"),
        ({"contacts": (ContactSpec(profile="square"),)}, "profile"),
        ({"contacts": (ContactSpec(link=9),)}, "outside 1..7"),
        ({"trajectory": Trajectory(kind="spline")}, "trajectory kind"),
    ],
)
def test_bad_scenarios_raise_config_error(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        simulate(Scenario(**kwargs))
