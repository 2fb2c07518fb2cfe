"""Batch dynamics terms against Pinocchio's per-sample exact algorithms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from collide.errors import ModelError
from collide.robot import load_robot, load_urdf


def test_panda_is_a_7dof_arm_with_collision_meshes(panda):
    assert panda.n == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda.link_frames == tuple(f"panda_link{i}" for i in range(1, 8))
    parents = {g.parentJoint for g in panda.collision_model.geometryObjects}
    assert set(range(1, 8)) <= parents  # every moving link has a mesh
    assert np.allclose(panda.effort_limit, [87, 87, 87, 87, 12, 12, 12])


def test_batch_terms_match_exact_per_sample(panda):
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.5, 1.5, (50, 7))
    dq = rng.uniform(-2, 2, (50, 7))
    p, beta, g = panda.momentum(q, dq), panda.beta(q, dq), panda.gravity(q)
    m, d = panda.model, panda.data
    for k in range(50):
        M = pin.crba(m, d, q[k])
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(m, d, q[k], dq[k])
        gk = pin.computeGeneralizedGravity(m, d, q[k])
        assert np.allclose(p[k], M @ dq[k], atol=1e-10)
        assert np.allclose(g[k], gk, atol=1e-10)
        assert np.allclose(beta[k], gk - C.T @ dq[k], atol=1e-6)  # eq. 43
    assert np.allclose(
        panda.mass_matrices(q[:3])[1], np.triu(pin.crba(m, d, q[1])) + np.triu(pin.crba(m, d, q[1]), 1).T
    )


def test_batched_mass_matrices_equal_crba_on_every_sample_and_chunk(panda):
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.5, 1.5, (7, 7))
    m, d = panda.model, panda.data
    exact = np.stack([np.triu(M) + np.triu(M, 1).T for M in (pin.crba(m, d, qk).copy() for qk in q)])
    for chunk in (1, 3, 7, 20_000):  # chunk boundaries inside, at and past the batch end
        M = panda.mass_matrices(q, chunk=chunk)
        assert M.shape == (7, 7, 7)
        assert np.abs(M - exact).max() < 1e-12
        assert np.array_equal(M, M.transpose(0, 2, 1))  # exactly symmetric
    assert panda.mass_matrices(q[:0]).shape == (0, 7, 7)


def test_joint_order_reorders_and_rejects_unknown(panda):
    names = list(reversed(panda.joint_names))
    idx = panda.joint_order(names)
    assert [names[i] for i in idx] == list(panda.joint_names)
    with pytest.raises(ModelError, match="panda_joint1.*not in the log"):
        panda.joint_order(["joint_a"] + list(panda.joint_names[1:]))


def test_unknown_robot_and_missing_urdf_are_clear_errors(tmp_path):
    with pytest.raises(ModelError, match="unknown robot 'kuka'"):
        load_robot("kuka")
    with pytest.raises(ModelError, match="not found"):
        load_urdf(tmp_path / "nope.urdf")


def test_a_batch_of_one_keeps_its_shape(panda):
    q = np.zeros((1, 7))
    assert panda.gravity(q).shape == (1, 7) and panda.beta(q, q).shape == (1, 7)


@pytest.mark.parametrize("name", ["ur5", "xarm7"])
def test_other_builtin_arms_load_with_meshes_and_exact_batch_terms(name):
    robot = load_robot(name)
    assert robot.n in (6, 7) and len(robot.link_frames) == robot.n
    assert robot.collision_model is not None and robot.collision_model.ngeoms > 0
    rng = np.random.default_rng(2)
    q, dq = rng.uniform(-1, 1, (5, robot.n)), rng.uniform(-1, 1, (5, robot.n))
    beta = robot.beta(q, dq)
    for k in range(5):
        C = pin.computeCoriolisMatrix(robot.model, robot.data, q[k], dq[k])
        g = pin.computeGeneralizedGravity(robot.model, robot.data, q[k])
        assert np.allclose(beta[k], g - C.T @ dq[k], atol=1e-6)
