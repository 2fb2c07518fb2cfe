"""The surface search (isolate.search) against eq. 65 solved point by point with LAPACK."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from collide.isolate.meshes import link_surface
from collide.isolate.search import surface_search
from collide.robot import RobotModel, load_robot


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("panda")


@pytest.mark.parametrize("link", [4, 5])
def test_best_point_is_the_least_squares_force_of_eq_65(robot: RobotModel, link: int) -> None:
    """At every grid point f = (J_c^T)# mu, i.e. (J_c J_c^T + 1e-12 I) f = J_c mu, and
    rho = |mu - J_c^T f| (eqs. 60, 65); the search's point is the pushing point of least rho,
    with its f and rho, and its consistent forces bound |f|."""
    rng = np.random.default_rng(link)
    m, d = robot.model, robot.data
    fid = robot.link_frame_id(link)
    jid = m.frames[fid].parentJoint
    pts, nrm = link_surface(robot, link).grid(0.004)
    B = 3
    J, origin, pose = np.empty((B, 6, robot.n)), np.empty((B, 3)), np.empty((B, 4, 4))
    for b in range(B):
        pin.computeJointJacobians(m, d, rng.uniform(-1.5, 1.5, robot.n))
        pin.updateFramePlacements(m, d)
        J[b] = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
        origin[b], pose[b] = d.oMf[fid].translation, d.oMi[jid].homogeneous
    mu = rng.normal(scale=5.0, size=(B, robot.n))
    mu[:, link:] = rng.normal(scale=0.3, size=(B, robot.n - link))  # what the link's contact cannot explain
    got = surface_search((pts, nrm), J, origin, pose, mu, np.arange(B), link, 0.5, 0.01)
    for b in range(B):
        xw = pts @ pose[b, :3, :3].T + pose[b, :3, 3]
        r = xw - origin[b]
        S = np.zeros((len(pts), 3, 3))  # S(r) y = r x y
        S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
        S -= np.swapaxes(S, 1, 2)
        Jc = J[b, :3] - S @ J[b, 3:]  # eq. 60, (P, 3, n)
        G = Jc @ np.swapaxes(Jc, 1, 2) + 1e-12 * np.eye(3)
        f = np.linalg.solve(G, (Jc @ mu[b])[..., None])[..., 0]  # eq. 65
        rho = np.linalg.norm(mu[b] - np.einsum("pji,pj->pi", Jc, f), axis=1)
        push = np.einsum("pi,pi->p", f, nrm @ pose[b, :3, :3].T) < 0
        k = int(np.argmin(np.where(push, rho, np.inf)))
        assert got.searched[b]
        np.testing.assert_allclose(got.best[b], xw[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.force[b], f[k], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got.residual[b], rho[k], rtol=1e-9, atol=1e-12)
        lo, hi = got.force_range[b]
        assert lo <= np.linalg.norm(f[k]) + 1e-9 and np.linalg.norm(f[k]) <= hi + 1e-9
