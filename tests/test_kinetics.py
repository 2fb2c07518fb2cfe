"""collide.kinetics: p = M dq, g and C^T dq in one recursive pass equal Pinocchio's per-sample
crba, computeGeneralizedGravity and computeCoriolisMatrix (C^T dq = dT/dq, eq. 2)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from collide import kinetics
from collide.robot import RobotModel, load_robot


def _per_sample(model: pin.Model, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, ...]:
    data = model.createData()
    p, g, ctq = (np.empty_like(q) for _ in range(3))
    for k in range(q.shape[0]):
        m = pin.crba(model, data, q[k])
        m = np.triu(m) + np.triu(m, 1).T
        c = pin.computeCoriolisMatrix(model, data, q[k], dq[k])
        p[k], g[k], ctq[k] = m @ dq[k], pin.computeGeneralizedGravity(model, data, q[k]), c.T @ dq[k]
    return p, g, ctq


def _random_inertia(rng: np.random.Generator) -> pin.Inertia:
    a = rng.normal(size=(3, 3))
    rot = a @ a.T + 0.05 * np.eye(3)  # symmetric positive definite
    return pin.Inertia(float(rng.uniform(0.5, 3.0)), rng.normal(scale=0.1, size=3), rot * 0.01)


def _placement(rng: np.random.Generator) -> pin.SE3:
    return pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(scale=0.2, size=3))


def _mixed_model() -> pin.Model:
    """Every supported joint type, tilted placements, a branch (two children of joint 2), armature."""
    rng = np.random.default_rng(3)
    model = pin.Model()
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    joints = [
        (0, pin.JointModelRZ()),
        (1, pin.JointModelRevoluteUnaligned(axis)),
        (2, pin.JointModelPY()),
        (3, pin.JointModelRX()),
        (2, pin.JointModelPrismaticUnaligned(axis[::-1].copy())),  # second child of joint 2
        (5, pin.JointModelRY()),
        (6, pin.JointModelPX()),
        (7, pin.JointModelPZ()),
    ]
    for k, (parent, joint) in enumerate(joints, start=1):
        jid = model.addJoint(parent, joint, _placement(rng), f"j{k}")
        model.appendBodyToJoint(jid, _random_inertia(rng), pin.SE3.Identity())
    model.armature[:] = rng.uniform(0.0, 0.3, model.nv)
    return model


@pytest.mark.parametrize("which", ["panda", "mixed"])
def test_equals_pinocchio_per_sample(which):
    model = load_robot("panda").model if which == "panda" else _mixed_model()
    assert kinetics.supported(model)
    rng = np.random.default_rng(0)
    n_samples = kinetics.BLOCK + 37  # two blocks, the second partial
    q = rng.uniform(-2.0, 2.0, (n_samples, model.nv))
    dq = rng.uniform(-2.0, 2.0, (n_samples, model.nv))
    p, g, ctq = kinetics.momentum_gravity_coriolis_t(model, q, dq)
    ref_p, ref_g, ref_ctq = _per_sample(model, q, dq)
    for got, ref in ((p, ref_p), (g, ref_g), (ctq, ref_ctq)):
        assert np.abs(got - ref).max() < 1e-11 * max(1.0, np.abs(ref).max())
    assert np.abs(ref_ctq).max() > 1.0  # the velocity terms are really there
    threaded = kinetics.momentum_gravity_coriolis_t(model, q, dq, threads=2)
    for a, b in zip(threaded, (p, g, ctq)):
        assert np.array_equal(a, b)  # the same blocks, the same operations


def test_robot_model_uses_it_and_falls_back():
    """RobotModel.momentum_and_beta: the pass for a revolute chain; the RNEA route (same values
    to its O(h^2) difference) for a model with another joint type (a 3-DoF translation)."""
    rng = np.random.default_rng(1)
    panda = load_robot("panda")
    q = rng.uniform(-2.0, 2.0, (50, 7))
    dq = rng.uniform(-1.5, 1.5, (50, 7))
    p, beta = panda.momentum_and_beta(q, dq)
    p_rnea, beta_rnea = panda.momentum_and_beta_rnea(q, dq)
    assert np.abs(p - p_rnea).max() < 1e-8 and np.abs(beta - beta_rnea).max() < 1e-7

    model = _mixed_model()
    translation = pin.Model()
    jid = translation.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    translation.appendBodyToJoint(jid, _random_inertia(rng), pin.SE3.Identity())
    jid = translation.addJoint(jid, pin.JointModelTranslation(), _placement(rng), "b")
    translation.appendBodyToJoint(jid, _random_inertia(rng), pin.SE3.Identity())
    assert kinetics.supported(model) and not kinetics.supported(translation)
    robot = RobotModel("xyz", translation, None, ("a", "b"), ("a", "b"))
    q4 = rng.uniform(-1.0, 1.0, (20, 4))
    dq4 = rng.uniform(-1.0, 1.0, (20, 4))
    p4, beta4 = robot.momentum_and_beta(q4, dq4)  # the RNEA route
    ref_p, ref_g, ref_ctq = _per_sample(translation, q4, dq4)
    assert np.abs(p4 - ref_p).max() < 1e-8 and np.abs(beta4 - (ref_g - ref_ctq)).max() < 1e-7


def test_a_model_changed_in_place_is_not_run_with_its_old_constants():
    """The pass keeps the last model's plan (streamed logs call it once per chunk): a change in
    place of a body's inertia, a placement or gravity gives the changed model's values."""
    model = _mixed_model()
    rng = np.random.default_rng(4)
    q, dq = rng.normal(size=(50, model.nq)), rng.normal(size=(50, model.nv))
    first = kinetics.momentum_gravity_coriolis_t(model, q, dq)
    for change in (
        lambda m: m.inertias.__setitem__(3, _random_inertia(rng)),
        lambda m: m.jointPlacements.__setitem__(5, _placement(rng)),
        lambda m: setattr(m.gravity, "linear", np.array([0.0, 1.0, -9.0])),
    ):
        change(model)
        got = kinetics.momentum_gravity_coriolis_t(model, q, dq)
        want = _per_sample(model, q, dq)
        assert not all(np.allclose(a, b) for a, b in zip(got, first))
        for a, b in zip(got, want):
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9)
        first = got
