"""Isolation and identification (survey IV-B, IV-C) on ideal static cases: mu = tau_ext = J_c^T f."""

from __future__ import annotations

import json
import os
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from collide import robot as robot_module
from collide.errors import ModelError
from collide.isolate import IsolationSettings, estimate_contact, estimate_event, estimate_events
from collide.isolate import event as isolate_event
from collide.isolate.kinematics import NUMPY_MIN_BATCH, frame_kinematics
from collide.isolate.meshes import (
    intersect_lines,
    intersect_lines_embree,
    link_surface,
    nearest_to_lines,
)
from collide.robot import RobotModel, load_robot

Q_POSES = (
    np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.7, 0.6]),
    np.array([-0.8, 0.5, -0.3, -1.2, 0.9, 2.3, -1.1]),
    np.array([1.2, -1.1, 0.8, -2.5, -1.4, 1.0, 2.0]),
)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("panda")


def _frame_state(robot: RobotModel, q: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray, pin.SE3]:
    m, d = robot.model, robot.data
    fid = m.getFrameId(frame)
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED).copy()
    return J, d.oMf[fid].translation.copy(), d.oMf[fid].copy()


def _point_jacobian(robot: RobotModel, q: np.ndarray, link: int, p_world: np.ndarray) -> np.ndarray:
    """3 x n linear Jacobian of a point fixed on link i, world axes (independent of isolate)."""
    J, o, _ = _frame_state(robot, q, robot.link_frames[link - 1])
    return J[:3] - pin.skew(p_world - o) @ J[3:]


def _ideal_cases(robot: RobotModel, link: int, count: int, seed: int):
    """Points on link i's outer surface with a force pushing into it; only points that are the
    first surface point along the force line (not hidden inside another merged part)."""
    rng = np.random.default_rng(seed)
    surface = link_surface(robot, link)
    pts, normals = surface.sample(count * 4, seed=seed)
    m, d = robot.model, robot.data
    jid = m.frames[robot.link_frame_id(link)].parentJoint
    out = []
    for k, (p, n) in enumerate(zip(pts, normals)):
        q = Q_POSES[k % len(Q_POSES)]
        # direction into the surface, up to 50 deg off the inward normal
        tangent = np.cross(n, rng.normal(size=3))
        tangent /= np.linalg.norm(tangent)
        ang = np.deg2rad(rng.uniform(0, 50))
        d_loc = -np.cos(ang) * n + np.sin(ang) * tangent
        hits = intersect_lines(surface, p[None], d_loc[None])
        t0 = hits.t[0][np.isfinite(hits.t[0])]
        if t0.size == 0 or abs(t0.min()) > 1e-9:
            continue  # hidden: another part of the link is hit first
        pin.forwardKinematics(m, d, q)
        oMi = d.oMi[jid]
        p_w = oMi.act(p)
        f_w = rng.uniform(10, 60) * (oMi.rotation @ d_loc)
        out.append((q, p_w, f_w))
        if len(out) == count:
            break
    return out


@pytest.mark.parametrize("link", [6, 7])
def test_ideal_static_recovers_point_and_force(robot: RobotModel, link: int) -> None:
    cases = _ideal_cases(robot, link, 12, seed=link)
    assert len(cases) >= 8
    for q, p_w, f_w in cases:
        mu = _point_jacobian(robot, q, link, p_w).T @ f_w  # tau_ext = J_c^T f (eq. 6)
        est = estimate_contact(robot, q, mu, link)
        assert est.jacobian_rank == 6 and est.unobservable is None
        assert est.contact_point_world_m is not None and est.force_world_n is not None
        np.testing.assert_allclose(est.contact_point_world_m, p_w, atol=1e-6)
        np.testing.assert_allclose(est.force_world_n, f_w, atol=1e-6)
        assert est.miss_distance_m == 0.0
        assert est.pitch_m is not None and abs(est.pitch_m) < 1e-9
        assert est.fit_residual_nm is not None and est.fit_residual_nm < 1e-8
        assert len(est.candidates) == 2  # A (push) and B (pull)
        a, b = est.candidates
        # B lies further along f than A, on the same line
        assert np.dot(b - a, f_w) >= -1e-12
        # exact data: only the noise factor (mu_noise_nm = 0.5 Nm by default) lowers confidence
        assert 0.0 < est.confidence <= 1.0
        exact = estimate_contact(robot, q, mu, link, settings=IsolationSettings(mu_noise_nm=0.0))
        assert exact.confidence > 1 - 1e-9
        noisy = estimate_contact(robot, q, mu, link, settings=IsolationSettings(mu_noise_nm=2.0))
        assert noisy.confidence < est.confidence or est.confidence == 0.0


def test_line_of_action_eqs_63_64(robot: RobotModel) -> None:
    link = 6
    q, p_w, f_w = _ideal_cases(robot, link, 1, seed=3)[0]
    mu = _point_jacobian(robot, q, link, p_w).T @ f_w
    est = estimate_contact(robot, q, mu, link)
    _, o, oMf = _frame_state(robot, q, robot.link_frames[link - 1])
    # wrench in world axes about the link origin, from the link-frame wrench
    R = oMf.rotation
    f, m = R @ est.wrench_link[:3], R @ est.wrench_link[3:]
    np.testing.assert_allclose(f, f_w, atol=1e-8)
    np.testing.assert_allclose(m, np.cross(p_w - o, f_w), atol=1e-8)  # m = r x f = S^T(f) r (63)
    r_d = est.line_point_world - o
    np.testing.assert_allclose(r_d, np.linalg.pinv(pin.skew(f).T) @ m, atol=1e-9)  # eq. 64
    assert abs(np.dot(r_d, f)) < 1e-9  # D is the foot of the perpendicular from o_i
    # the true point lies on the line of action
    u = est.line_direction_world
    off = (p_w - est.line_point_world) - np.dot(p_w - est.line_point_world, u) * u
    assert np.linalg.norm(off) < 1e-9
    # world wrench: moment about the world origin
    np.testing.assert_allclose(est.wrench_world[3:], np.cross(p_w, f_w), atol=1e-8)


def test_surface_search_on_link5_and_ambiguity_on_link4(robot: RobotModel) -> None:
    """Rank-deficient J_i: pure-force points of the surface that explain mu (k = 5 equations
    for 5 unknowns: isolated solutions; k = 4: a curve, reported as ambiguous)."""
    exact = IsolationSettings(mu_noise_nm=0.0)
    located = 0
    for q, p_w, f_w in _ideal_cases(robot, 5, 10, seed=5):
        mu = _point_jacobian(robot, q, 5, p_w).T @ f_w
        est = estimate_contact(robot, q, mu, 5, settings=exact)
        assert est.jacobian_rank == 5 and est.unobservable is not None
        assert est.force_range_n is not None
        lo, hi = est.force_range_n
        assert lo - 1.0 <= np.linalg.norm(f_w) <= hi + 1.0  # the truth is among the consistent
        if est.method == "surface-search":
            located += 1
            assert est.ambiguity_m <= exact.max_ambiguity_m
            assert np.linalg.norm(est.contact_point_world_m - p_w) < 0.005  # 4 mm grid
            assert np.linalg.norm(est.force_world_n - f_w) < 0.1 * np.linalg.norm(f_w)
        else:
            assert est.contact_point_world_m is None and est.force_world_n is None
            assert len(est.candidates) >= 2 and est.ambiguity_m > exact.max_ambiguity_m
    assert located >= 2
    for q, p_w, f_w in _ideal_cases(robot, 4, 4, seed=4):
        mu = _point_jacobian(robot, q, 4, p_w).T @ f_w
        est = estimate_contact(robot, q, mu, 4, settings=exact)
        assert est.method == "none" and est.contact_point_world_m is None
        assert est.ambiguity_m > 0.05  # a curve of candidates
        assert est.force_range_n[0] - 1.0 <= np.linalg.norm(f_w)
        # some candidate lies near the truth
        assert min(np.linalg.norm(c - p_w) for c in est.candidates) < est.ambiguity_m + 1e-9


@pytest.mark.parametrize("link", [1, 3, 4, 5])
def test_rank_deficient_links_report_unobservable(robot: RobotModel, link: int) -> None:
    q = Q_POSES[0]
    J, _, oMf = _frame_state(robot, q, robot.link_frames[link - 1])
    mu = J.T @ np.array([5.0, -3.0, 8.0, 0.4, -0.2, 0.3])
    est = estimate_contact(robot, q, mu, link)
    assert est.jacobian_rank == link  # J_i has i non-zero columns
    assert est.unobservable is not None and f"{6 - link} of 6" in est.unobservable
    assert est.contact_point_world_m is None and est.force_world_n is None
    assert est.line_point_world is None and est.confidence == 0.0
    doc = json.loads(json.dumps(est.as_dict(), allow_nan=False))  # no NaN leaks into JSON
    assert doc["contact_point_world_m"] is None and doc["jacobian_rank"] == link
    basis = est.unobservable_basis_link
    assert basis is not None and basis.shape == (6, 6 - link)
    R = oMf.rotation
    basis_lwa = np.vstack([R @ basis[:3], R @ basis[3:]])
    # the null-space wrenches produce no joint torque
    np.testing.assert_allclose(J.T @ basis_lwa, 0.0, atol=1e-9)
    # the reported wrench reproduces mu (it is the observable, minimum-norm part)
    w_lwa = np.concatenate([R @ est.wrench_link[:3], R @ est.wrench_link[3:]])
    np.testing.assert_allclose(J.T @ w_lwa, mu, atol=1e-9)


def test_singular_configuration_is_flagged(robot: RobotModel) -> None:
    q = np.zeros(7)  # stretched up: joints 1, 3, 5 and 7 axes aligned -> J_6 loses rank
    J, _, _ = _frame_state(robot, q, "panda_link6")
    mu = J.T @ np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0])
    est = estimate_contact(robot, q, mu, 6)
    assert est.jacobian_rank < 6
    assert est.unobservable is not None
    assert est.contact_point_world_m is None
    assert est.jacobian_singular_values[-1] < 1e-2 * est.jacobian_singular_values[0]


def test_line_missing_the_mesh(robot: RobotModel) -> None:
    link = 7
    q = Q_POSES[0]
    surface = link_surface(robot, link)
    _, o, oMf = _frame_state(robot, q, robot.link_frames[link - 1])
    # a force whose line passes 0.3 m beside the link (pure force, not on the mesh)
    p_w = o + oMf.rotation @ np.array([0.3, 0.0, 0.1])
    f_w = oMf.rotation @ np.array([0.0, 0.0, -20.0])
    mu = _point_jacobian(robot, q, link, p_w).T @ f_w
    est = estimate_contact(robot, q, mu, link)
    assert est.candidates == ()
    assert est.miss_distance_m is not None and est.miss_distance_m > 0.1
    assert est.contact_point_world_m is None  # beyond max_miss_m
    assert est.nearest_surface_point_world is not None
    assert est.force_world_n is None  # not a pure force on this link's surface
    # the wrench itself is still the exact one (eq. 61), for whoever wants it
    np.testing.assert_allclose(est.wrench_world[:3], f_w, atol=1e-8)
    assert est.confidence < 1e-3
    assert any("misses" in n for n in est.notes)
    # the nearest point really is the nearest: no surface sample is closer to the line
    pts, _ = surface.sample(20000, seed=1)
    pm = robot.data.oMi[7]
    pts_w = (pm.rotation @ pts.T).T + pm.translation
    u = f_w / np.linalg.norm(f_w)
    rel = pts_w - p_w
    dist = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1)
    assert est.miss_distance_m <= dist.min() + 1e-9
    assert est.miss_distance_m >= dist.min() - 5e-3


def test_small_miss_uses_nearest_surface_point(robot: RobotModel) -> None:
    link = 6
    q, p_w, f_w = _ideal_cases(robot, link, 1, seed=11)[0]
    # shift the line sideways by 5 mm: the pure-force line now passes beside the true point
    side = np.cross(f_w, [0.3, -0.2, 0.9])
    side = 0.005 * side / np.linalg.norm(side)
    est0 = estimate_contact(robot, q, _point_jacobian(robot, q, link, p_w).T @ f_w, link)
    est = estimate_contact(robot, q, _point_jacobian(robot, q, link, p_w + side).T @ f_w, link)
    assert est.contact_point_world_m is not None
    if est.miss_distance_m and est.miss_distance_m > 0:
        assert est.miss_distance_m <= 0.005 + 1e-9
        assert est.confidence < est0.confidence
    assert np.linalg.norm(est.contact_point_world_m - p_w) < 0.02


def test_tcp_wrench_and_virtual_sensor(robot: RobotModel) -> None:
    q = Q_POSES[1]
    tcp = "panda_hand_tcp"
    Jt, p_tcp, _ = _frame_state(robot, q, tcp)
    F = np.array([12.0, -4.0, 30.0, 0.5, -1.0, 0.2])  # force and moment at the TCP, world axes
    mu = Jt.T @ F
    est = estimate_contact(robot, q, mu, 7, tcp_frame=tcp)
    np.testing.assert_allclose(est.force_world_n, F[:3], atol=1e-8)
    np.testing.assert_allclose(est.moment_world_nm, F[3:], atol=1e-8)
    np.testing.assert_allclose(est.contact_point_world_m, p_tcp, atol=1e-12)
    assert est.confidence > 0.99
    # virtual wrist sensor (eq. 66) at the last link's frame, in its own axes
    _, o7, oMf7 = _frame_state(robot, q, "panda_link7")
    R7 = oMf7.rotation
    expect = np.concatenate([R7.T @ F[:3], R7.T @ (F[3:] + np.cross(p_tcp - o7, F[:3]))])
    assert est.virtual_sensor_frame == "panda_link7"
    np.testing.assert_allclose(est.wrench_virtual_sensor, expect, atol=1e-8)
    # flange frame as the sensor
    est8 = estimate_contact(robot, q, mu, 7, settings=IsolationSettings(vs_frame="panda_link8"))
    _, o8, oMf8 = _frame_state(robot, q, "panda_link8")
    R8 = oMf8.rotation
    expect8 = np.concatenate([R8.T @ F[:3], R8.T @ (F[3:] + np.cross(p_tcp - o8, F[:3]))])
    np.testing.assert_allclose(est8.wrench_virtual_sensor, expect8, atol=1e-8)
    # a contact on link 6 is not seen by a wrist sensor
    J6, _, _ = _frame_state(robot, q, "panda_link6")
    assert estimate_contact(robot, q, J6.T @ F, 6).wrench_virtual_sensor is None


def test_bad_inputs_raise(robot: RobotModel) -> None:
    with pytest.raises(ModelError, match="must both be"):
        estimate_contact(robot, np.zeros(6), np.zeros(6), 6)
    with pytest.raises(ModelError, match="outside 1..7"):
        estimate_contact(robot, np.zeros(7), np.zeros(7), 8)
    with pytest.raises(ModelError, match="TCP frame 'nope'"):
        estimate_contact(robot, Q_POSES[0], np.ones(7), 7, tcp_frame="nope")


def test_embree_and_moller_trumbore_agree(robot: RobotModel) -> None:
    surface = link_surface(robot, 7)
    rng = np.random.default_rng(0)
    center = surface.vertices.mean(axis=0)
    p = center + rng.normal(scale=0.05, size=(400, 3))
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = intersect_lines(surface, p, d)
    b = intersect_lines_embree(surface, p, d)
    assert a.count.sum() > 300
    np.testing.assert_array_equal(a.count, b.count)
    w = min(a.t.shape[1], b.t.shape[1])
    np.testing.assert_allclose(a.t[:, :w], b.t[:, :w], atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(a.normal_dot[:, :w], b.normal_dot[:, :w], atol=1e-6, equal_nan=True)


def test_embree_rays_without_trimesh_hit_what_trimesh_hits_bit_for_bit(robot: RobotModel) -> None:
    """meshes._embree_hits (embreex alone) gives trimesh's RayMeshIntersector.intersects_location, every link."""
    from collide.isolate import meshes

    rng = np.random.default_rng(4)
    for link in range(1, 8):
        surface = link_surface(robot, link)
        center = 0.5 * (surface.vertices.min(axis=0) + surface.vertices.max(axis=0))
        p = center + rng.normal(scale=0.1, size=(500, 3))
        d = rng.normal(size=(500, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        got = meshes._embree_hits(surface, p, d)
        want = surface.mesh.ray.intersects_location(p, d, multiple_hits=True)
        assert got[0].shape[0] > 50
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_link_surfaces_read_from_the_cache_are_the_built_ones_and_need_no_trimesh(
    robot: RobotModel, tmp_path: Path
) -> None:
    """A fresh process reads the surfaces and their search grids from the cache file: the same arrays as
    built with trimesh, and isolation's ray queries run without importing it (nor scipy, networkx)."""
    import subprocess
    import sys

    from collide.isolate import meshes

    env = {**os.environ, "COLLIDE_CACHE_DIR": str(tmp_path)}
    code = (
        "import sys, numpy as np; from collide.robot import load_robot; from collide.isolate import meshes; "
        "r = load_robot('panda'); s = meshes.link_surface(r, 7); pts, nrm = s.grid(); "
        "h = meshes.intersect(s, pts[:50] + 0.05 * nrm[:50], -nrm[:50]); "
        "np.savez(sys.argv[1], v=s.vertices, n=s.normals, e=s.edges, rn=s.ray_normals, g=pts, gn=nrm, t=h.t); "
        "print(sorted(m for m in ('trimesh', 'scipy', 'networkx') if m in sys.modules))"
    )
    runs = []
    for i in range(2):  # the first builds and writes the cache, the second reads it
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"{i}.npz")], env=env,
                             capture_output=True, text=True, check=True)  # fmt: skip
        runs.append(out.stdout.strip())
    assert runs[0] == "['networkx', 'scipy', 'trimesh']" and runs[1] == "[]", runs
    assert len(list(tmp_path.glob("surfaces-*.npz"))) == 1
    first, second = (np.load(tmp_path / f"{i}.npz") for i in range(2))
    for k in first.files:
        assert np.array_equal(first[k], second[k], equal_nan=True), k
    built = link_surface(robot, 7)  # this process's own build (or its cache): the same geometry
    assert np.array_equal(built.vertices, second["v"]) and np.array_equal(built.ray_normals, second["rn"])
    assert IsolationSettings().grid_spacing_m == meshes.GRID_SPACING_M


def test_nearest_to_lines_matches_dense_sampling(robot: RobotModel) -> None:
    surface = link_surface(robot, 6)
    pts, _ = surface.sample(30000, seed=2)
    rng = np.random.default_rng(5)
    p = surface.vertices.mean(axis=0) + rng.normal(scale=0.3, size=(20, 3))
    d = rng.normal(size=(20, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = intersect_lines(surface, p, d)
    sp, _, dist = nearest_to_lines(surface, p, d)
    for k in np.flatnonzero(hits.count == 0):
        rel = pts - p[k]
        brute = np.linalg.norm(rel - np.outer(rel @ d[k], d[k]), axis=1).min()
        assert dist[k] <= brute + 1e-9 and dist[k] >= brute - 3e-3
        rel_sp = sp[k] - p[k]
        assert abs(np.linalg.norm(rel_sp - (rel_sp @ d[k]) * d[k]) - dist[k]) < 1e-9


def _filtered(tau: np.ndarray, k_o: float, dt: float) -> np.ndarray:
    """r of eq. 47 for a given tau_ext: exact first-order discretization, r(0) = 0."""
    a = np.exp(-k_o * dt)
    r = np.zeros_like(tau)
    for k in range(1, tau.shape[0]):
        r[k] = a * r[k - 1] + (1 - a) * tau[k - 1]
    return r


def test_event_settles_on_the_contact(robot: RobotModel) -> None:
    link = 7
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=21)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(800) * dt
    profile = np.clip((t - 0.2) / 0.05, 0, 1) * np.clip((0.55 - t) / 0.05, 0, 1)  # ramp-hold-release
    tau = np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w)
    mu = _filtered(tau, k_o, dt)
    q = np.tile(q0, (t.size, 1))
    i_detect, i_end = 205, 600
    ev = estimate_event(robot, q, mu, t, i_detect, i_end, link, k_o)
    assert ev.method == "window-mean"
    assert ev.window[0] >= i_detect + 60  # 3 / K_O = 60 ms = 60 samples
    np.testing.assert_allclose(ev.settled.contact_point_world_m, p_w, atol=1e-6)
    # the residual reaches ~ (1 - e^-3..) of the force within the window; the mean is a bit lower
    assert np.linalg.norm(ev.settled.force_world_n) == pytest.approx(np.linalg.norm(f_w), rel=0.05)
    fdir = ev.settled.force_world_n / np.linalg.norm(ev.settled.force_world_n)
    assert np.dot(fdir, f_w / np.linalg.norm(f_w)) > np.cos(np.deg2rad(0.01))
    assert ev.t_s.shape == (i_end - i_detect + 1,)
    assert ev.force_world_n.shape == ev.contact_point_world_m.shape == (ev.t_s.size, 3)
    inside = np.all(np.isfinite(ev.contact_point_world_m), axis=1)
    assert inside.mean() > 0.9
    np.testing.assert_allclose(ev.contact_point_world_m[inside], np.broadcast_to(p_w, (inside.sum(), 3)), atol=1e-6)
    rows = json.loads(json.dumps(ev.rows()))
    assert len(rows) == ev.t_s.size and set(rows[0]) >= {"t_s", "fx_n", "x_m", "confidence"}
    doc = json.loads(json.dumps(ev.as_dict(), allow_nan=False))
    np.testing.assert_allclose(doc["settled"]["contact_point_world_m"], p_w, atol=1e-6)
    assert doc["settled"]["unobservable"] is None and doc["method"] == "window-mean"


def test_short_impact_falls_back_to_peak(robot: RobotModel) -> None:
    link = 6
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=31)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(300) * dt
    profile = np.exp(-0.5 * ((t - 0.1) / 0.004) ** 2)  # ~10 ms impact
    tau = np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w)
    mu = _filtered(tau, k_o, dt)
    q = np.tile(q0, (t.size, 1))
    ev = estimate_event(robot, q, mu, t, 95, 140, link, k_o)
    assert ev.method == "peak"
    assert ev.window == (ev.i_peak, ev.i_peak)
    np.testing.assert_allclose(ev.settled.contact_point_world_m, p_w, atol=1e-6)
    assert any("peak" in n for n in ev.settled.notes)
    with pytest.raises(ModelError, match="event samples"):
        estimate_event(robot, q, mu, t, 200, 400, link, k_o)


def test_pre_event_baseline_removes_a_model_offset(robot: RobotModel) -> None:
    link = 6
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=41)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(800) * dt
    profile = np.clip((t - 0.3) / 0.05, 0, 1) * np.clip((0.65 - t) / 0.05, 0, 1)
    tau = np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w)
    offset = np.array([0.8, -1.2, 0.5, 0.9, -0.3, 0.4, 0.1])  # e.g. a heavier tool than modelled
    mu = _filtered(tau, k_o, dt) + offset
    q = np.tile(q0, (t.size, 1))
    ev = estimate_event(robot, q, mu, t, 305, 700, link, k_o)
    np.testing.assert_allclose(ev.baseline_nm, offset, atol=1e-9)
    np.testing.assert_allclose(ev.settled.contact_point_world_m, p_w, atol=1e-6)
    raw = estimate_event(robot, q, mu, t, 305, 700, link, k_o, baseline="none")
    assert raw.baseline_nm is None
    assert raw.settled.contact_point_world_m is None or (np.linalg.norm(raw.settled.contact_point_world_m - p_w) > 1e-3)
    from collide.errors import ConfigError

    with pytest.raises(ConfigError, match="baseline 'x' unknown"):
        estimate_event(robot, q, mu, t, 305, 700, link, k_o, baseline="x")
    # too little history before the event: no baseline, said in the notes
    early = estimate_event(robot, q, mu, t, 20, 700, link, k_o)
    assert early.baseline_nm is None and any("baseline" in n for n in early.settled.notes)


def test_friction_baseline_follows_the_friction_a_push_flips(robot: RobotModel) -> None:
    """Coulomb friction flips with each joint's velocity during a push: a constant pre-event baseline
    leaves that flip in mu and moves the point; the friction model fitted on the contact-free samples
    around the event (eq. 1's tau_F through the observer's filter, eq. 47) removes it."""
    link = 7
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=41)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(3000) * dt
    profile = np.clip((t - 1.3) / 0.05, 0, 1) * np.clip((1.75 - t) / 0.05, 0, 1)
    tau = np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w)
    # every joint reverses about every 0.6 s, so the push (1.3-1.75 s) sees some flip
    dq = 0.3 * np.sin(2 * np.pi * 0.8 * t[:, None] + np.linspace(0.0, 3.0, 7))
    friction = 0.5 * np.tanh(dq / 0.02)  # tau_F of eq. 1 (the simulator's smoothing velocity)
    offset = np.array([0.8, -1.2, 0.5, 0.9, -0.3, 0.4, 0.1])
    mu = _filtered(tau - friction, k_o, dt) + offset  # the residual sees -tau_F as external torque
    q = np.tile(q0, (t.size, 1))
    free = np.ones(t.size, dtype=bool)
    free[1150:1900] = False  # the event with its rise and decay
    i_detect, i_end = 1305, 1800
    fit = estimate_event(robot, q, mu, t, i_detect, i_end, link, k_o, baseline="friction", dq=dq, free=free)
    pre = estimate_event(robot, q, mu, t, i_detect, i_end, link, k_o)
    assert np.linalg.norm(fit.settled.contact_point_world_m - p_w) < 1e-3
    assert pre.settled.contact_point_world_m is None or np.linalg.norm(pre.settled.contact_point_world_m - p_w) > 5e-3
    w = slice(fit.window[0], fit.window[1] + 1)
    np.testing.assert_allclose(fit.baseline_nm, offset + _filtered(-friction, k_o, dt)[w].mean(axis=0), atol=0.02)
    # without the velocity: the pre-event baseline, said in the notes
    blind = estimate_event(robot, q, mu, t, i_detect, i_end, link, k_o, baseline="friction")
    np.testing.assert_allclose(blind.baseline_nm, pre.baseline_nm)
    assert any("no link velocity" in n for n in blind.settled.notes)


def test_events_estimated_together_are_each_as_alone(robot: RobotModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """estimate_events batches the events of one log (one friction buffer, one batch per link for the
    settled estimates and one for the series): each event's estimate is the one estimate_event gives it
    alone, on two links (one rank-deficient: the surface search) with the friction baseline; in groups
    of EVENT_GROUP events (bounded memory on a long log), the same."""
    dt, k_o = 0.001, 50.0
    t = np.arange(6000) * dt
    q0 = Q_POSES[0]
    tau = np.zeros((t.size, 7))
    events = [(1305, 1700, 7), (3005, 3400, 5), (4505, 4800, 7)]
    for (i0, i1, link), seed in zip(events, (81, 82, 83)):
        _, p_w, f_w = _ideal_cases(robot, link, 1, seed=seed)[0]  # the first case is at Q_POSES[0]
        s0, s1 = t[i0 - 5], t[i1 - 50]
        profile = np.clip((t - s0) / 0.05, 0, 1) * np.clip((s1 - t) / 0.05, 0, 1)
        tau += np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w)
    dq = 0.3 * np.sin(2 * np.pi * 0.8 * t[:, None] + np.linspace(0.0, 3.0, 7))
    mu = _filtered(tau - 0.5 * np.tanh(dq / 0.02), k_o, dt) + np.linspace(-0.5, 0.5, 7)
    q = np.tile(q0, (t.size, 1))
    free = np.ones(t.size, dtype=bool)
    for i0, i1, _ in events:
        free[i0 - 150 : i1 + 100] = False
    together = estimate_events(robot, q, mu, t, events, k_o, baseline="friction", dq=dq, free=free)
    assert [e.settled.link_index for e in together] == [7, 5, 7]
    assert together[1].settled.ambiguity_m is not None and together[0].settled.method == "line"  # searched; a line
    for (i0, i1, link), est in zip(events, together):
        alone = estimate_event(robot, q, mu, t, i0, i1, link, k_o, baseline="friction", dq=dq, free=free)
        assert json.dumps(est.as_dict()) == json.dumps(alone.as_dict())  # bit for bit, notes and all
    monkeypatch.setattr(isolate_event, "EVENT_GROUP", 2)
    grouped = estimate_events(robot, q, mu, t, events, k_o, baseline="friction", dq=dq, free=free)
    assert [json.dumps(e.as_dict()) for e in grouped] == [json.dumps(e.as_dict()) for e in together]


def test_groups_in_threads_give_the_same_numbers(robot: RobotModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """The groups of events run robot.threads() at a time, each thread with a pin.Data of its own for
    the per-sample kinematics: on a moving arm, bit for bit the estimates of one group after the other."""
    dt, k_o = 0.001, 50.0
    t = np.arange(5000) * dt
    q = Q_POSES[1] + 0.3 * np.sin(2 * np.pi * 0.5 * t[:, None] + np.arange(7))
    dq = np.gradient(q, dt, axis=0)
    rng = np.random.default_rng(3)
    mu = rng.normal(scale=0.2, size=q.shape) + 4.0 * np.sin(2 * np.pi * 0.3 * t[:, None] + np.arange(7) ** 2)
    events = [(400 + 550 * k, 440 + 550 * k, (5, 6, 7)[k % 3]) for k in range(8)]
    free = np.ones(t.size, dtype=bool)
    for i0, i1, _ in events:
        free[i0 - 100 : i1 + 100] = False
    monkeypatch.setattr(isolate_event, "EVENT_GROUP", 2)
    runs = []
    for n in (1, 2):
        monkeypatch.setattr(robot_module, "_THREADS", n)
        found = estimate_events(robot, q, mu, t, events, k_o, baseline="friction", dq=dq, free=free)
        runs.append([json.dumps(e.as_dict()) for e in found])
    assert runs[0] == runs[1]


def test_per_sample_kinematics_from_two_threads_at_once(robot: RobotModel) -> None:
    """Batches below NUMPY_MIN_BATCH take Pinocchio per sample; two threads doing so at once each get
    their own numbers (a pin.Data each: with one shared, a thread reads the other's Jacobians)."""
    fid = robot.link_frame_id(6)
    jid = int(robot.model.frames[fid].parentJoint)
    rng = np.random.default_rng(0)
    qs = [rng.uniform(-1.0, 1.0, (NUMPY_MIN_BATCH - 1, robot.n)) for _ in range(2)]
    ref = [frame_kinematics(robot, q, [fid], jid)[0][fid] for q in qs]
    wrong = [0, 0]

    def work(i: int) -> None:
        for _ in range(50):
            wrong[i] += not np.array_equal(frame_kinematics(robot, qs[i], [fid], jid)[0][fid], ref[i])

    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # the threads take turns between any two Pinocchio calls
    try:
        threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(switch)
    assert wrong == [0, 0]


def test_without_collision_meshes_the_force_remains(robot: RobotModel) -> None:
    bare = RobotModel(
        name="panda-bare",
        model=robot.model.copy(),
        collision_model=None,
        joint_names=robot.joint_names,
        link_frames=robot.link_frames,
    )
    q, p_w, f_w = _ideal_cases(robot, 7, 1, seed=51)[0]
    mu = _point_jacobian(robot, q, 7, p_w).T @ f_w
    est = estimate_contact(bare, q, mu, 7)
    assert est.contact_point_world_m is None and est.confidence == 0.0
    np.testing.assert_allclose(est.force_world_n, f_w, atol=1e-8)  # eq. 61's force
    assert est.line_point_world is not None
    assert any("no collision geometry" in n for n in est.notes)
    assert estimate_contact(bare, q, _point_jacobian(robot, q, 5, p_w).T @ f_w, 5).contact_point_world_m is None


def test_nan_samples_do_not_break_the_event(robot: RobotModel) -> None:
    link = 7
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=61)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(600) * dt
    profile = np.clip((t - 0.2) / 0.05, 0, 1) * np.clip((0.5 - t) / 0.05, 0, 1)
    mu = _filtered(np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w), k_o, dt)
    q = np.tile(q0, (t.size, 1))
    q[330:335] = np.nan  # a gap in the log
    mu[400] = np.nan
    ev = estimate_event(robot, q, mu, t, 205, 550, link, k_o)
    np.testing.assert_allclose(ev.settled.contact_point_world_m, p_w, atol=1e-6)
    assert np.all(np.isnan(ev.contact_point_world_m[330 - 205 : 335 - 205]))
    assert np.all(ev.confidence[330 - 205 : 335 - 205] == 0.0)
    assert np.isfinite(ev.contact_point_world_m[300 - 205]).all()


def test_lag_compensation_recovers_a_short_impact(robot: RobotModel) -> None:
    link = 7
    q0, p_w, f_w = _ideal_cases(robot, link, 1, seed=71)[0]
    dt, k_o = 0.001, 50.0
    t = np.arange(400) * dt
    u = (t - 0.2) / 0.04
    profile = np.where((u > 0) & (u < 1), np.sin(np.pi * np.clip(u, 0, 1)), 0.0)  # 40 ms half-sine
    mu = _filtered(np.outer(profile, _point_jacobian(robot, q0, link, p_w).T @ f_w), k_o, dt)
    q = np.tile(q0, (t.size, 1))
    ev = estimate_event(robot, q, mu, t, 205, 300, link, k_o)
    true_peak = np.linalg.norm(f_w)
    assert ev.peak_force_n < 0.75 * true_peak  # the observer's low-pass under-reads it
    assert ev.peak_force_lag_compensated_n == pytest.approx(true_peak, rel=0.06)


def test_event_with_tcp_frame(robot: RobotModel) -> None:
    q0 = Q_POSES[2]
    tcp = "panda_hand_tcp"
    Jt, p_tcp, _ = _frame_state(robot, q0, tcp)
    F = np.array([-8.0, 15.0, -20.0, 0.3, 0.6, -0.4])
    dt, k_o = 0.001, 50.0
    t = np.arange(600) * dt
    profile = np.clip((t - 0.2) / 0.05, 0, 1) * np.clip((0.5 - t) / 0.05, 0, 1)
    mu = _filtered(np.outer(profile, Jt.T @ F), k_o, dt)
    q = np.tile(q0, (t.size, 1))
    ev = estimate_event(robot, q, mu, t, 205, 550, 7, k_o, tcp_frame=tcp)
    s = ev.settled
    assert s.method == "tcp" and s.tcp_frame == tcp
    np.testing.assert_allclose(s.contact_point_world_m, p_tcp, atol=1e-12)
    scale = np.linalg.norm(s.force_world_n) / np.linalg.norm(F[:3])
    np.testing.assert_allclose(s.force_world_n, scale * F[:3], atol=1e-6)  # direction exact
    np.testing.assert_allclose(s.moment_world_nm, scale * F[3:], atol=1e-6)
    assert ev.peak_force_n == pytest.approx(np.linalg.norm(F[:3]), rel=0.02)
    assert np.isnan(ev.peak_force_lag_compensated_n)  # defined for point contacts only


def _moments(phi: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centred least-squares moments per column j: (Phi_j^T Phi_j (n, k, k), Phi_j^T y_j (n, k), y_j^T y_j (n,)),
    the full k x k Gram (phi: (R, n, k), y: (R, n); centred over the R rows, the fit's constant)."""
    xc = phi - phi.mean(axis=0)
    yc = y - y.mean(axis=0)
    return np.einsum("rjk,rjl->jkl", xc, xc), np.einsum("rjk,rj->jk", xc, yc), np.einsum("rj,rj->j", yc, yc)


def test_pair_moments_are_the_moments_of_each_column_pair() -> None:
    """friction_baselines fits [dq, tanh(dq / v_s)] per v_s from _pair_moments, which forms only the sums
    the pairs [0, g] use: they equal the full centred moments of each pair (to round-off)."""
    from collide.isolate.baseline import _pair_moments

    rng = np.random.default_rng(5)
    R, n, k = 700, 3, 5
    phi = rng.normal(1.0, 2.0, (R, n, k)) * rng.uniform(0.01, 10.0, k)  # columns of other scales, offsets
    y = phi[..., 0] * 0.3 - phi[..., 2] + rng.normal(2.0, 0.5, (R, n))
    gram, rhs, total = _pair_moments(phi.copy(), y)  # it centres its phi in place
    assert gram.shape == (k - 1, n, 2, 2) and rhs.shape == (k - 1, n, 2) and total.shape == (n,)
    for g in range(1, k):
        want = _moments(phi[..., [0, g]], y)
        np.testing.assert_allclose(gram[g - 1], want[0], rtol=1e-12)
        np.testing.assert_allclose(rhs[g - 1], want[1], rtol=1e-12)
        np.testing.assert_allclose(total, want[2], rtol=1e-12)


def test_friction_fit_keeps_the_dissipative_sign_per_joint() -> None:
    """theta <= 0 per joint (the residual sees -tau_F): a joint whose residual follows +tanh gets no
    friction, one that follows -tanh gets it back, both fitted at once."""
    from collide.isolate.baseline import dissipative_fit

    rng = np.random.default_rng(3)
    v = np.sin(np.linspace(0, 12, 2000))
    phi = np.stack([v, np.tanh(v / 0.02)], axis=-1)[:, None, :].repeat(2, axis=1)  # (R, 2 joints, 2)
    y = np.stack([0.3 - 0.5 * phi[:, 0, 1], 0.3 + 0.5 * phi[:, 1, 1]], axis=1) + rng.normal(0, 0.01, (2000, 2))
    theta, ssr = dissipative_fit(*_moments(phi, y))
    assert theta[0, 1] == pytest.approx(-0.5, abs=0.01) and abs(theta[0, 0]) < 0.02
    assert np.all(theta <= 0) and np.all(theta[1] > -0.05)  # the wrong sign is not fitted
    assert ssr[0] < 1.0 < ssr[1]


def test_surface_cache_key_holds_a_primitives_size() -> None:
    """A box or cylinder has no mesh file whose size and time name the cache file: its dimensions
    must, or an edited URDF would be served the old surface from ~/.cache (a wrong contact point)."""
    from types import SimpleNamespace

    from collide.isolate import meshes

    fcl = pytest.importorskip("coal")

    def model(shape: object) -> Any:
        g = pin.GeometryObject("part", 1, pin.SE3.Identity(), shape)
        return SimpleNamespace(collision_model=SimpleNamespace(geometryObjects=[g]))

    assert meshes._geometry_key(model(fcl.Box(0.1, 0.1, 0.1))) != meshes._geometry_key(model(fcl.Box(0.2, 0.1, 0.1)))
    assert meshes._geometry_key(model(fcl.Cylinder(0.05, 0.3))) != meshes._geometry_key(model(fcl.Cylinder(0.05, 0.4)))
    assert meshes._geometry_key(model(fcl.Sphere(0.1))) == meshes._geometry_key(model(fcl.Sphere(0.1)))


def test_batched_kinematics_is_pinocchios(robot: RobotModel) -> None:
    """isolate.kinematics' numpy chain of transforms gives Pinocchio's frame placements and
    LOCAL_WORLD_ALIGNED Jacobians (to round-off), for the Panda's aligned revolute joints and for
    unaligned revolute and aligned/unaligned prismatic joints."""
    from collide.isolate.kinematics import _axes, _per_sample, frame_kinematics

    m = pin.Model()
    rng = np.random.default_rng(7)
    joints = (
        pin.JointModelRevoluteUnaligned(0.3, -0.5, 0.81),
        pin.JointModelPY(),
        pin.JointModelRX(),
        pin.JointModelPrismaticUnaligned(0.6, 0.0, -0.8),
    )
    parent = 0
    for k, jm in enumerate(joints):
        place = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), rng.uniform(-0.3, 0.3, 3))
        parent = m.addJoint(parent, jm, place, f"j{k}")
        m.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        m.addFrame(pin.Frame(f"f{k}", parent, 0, pin.SE3.Random(), pin.FrameType.OP_FRAME))
    small = RobotModel(name="chain", model=m, collision_model=None, joint_names=tuple(f"j{k}" for k in range(4)),
                       link_frames=tuple(f"f{k}" for k in range(4)))  # fmt: skip
    from collide.isolate.kinematics import NUMPY_MIN_BATCH as B

    for model, q in ((robot, rng.uniform(-2.5, 2.5, (B, 7))), (small, rng.uniform(-1.5, 1.5, (B, 4)))):
        assert _axes(model.model) is not None  # the batched path, not the fallback
        fids = [int(model.model.getFrameId(name)) for name in model.link_frames]
        jid = int(model.model.frames[fids[-1]].parentJoint)
        got, want = frame_kinematics(model, q, fids, jid), _per_sample(model, q, fids, jid)
        for f in fids:
            np.testing.assert_allclose(got[0][f], want[0][f], atol=1e-12)
            np.testing.assert_allclose(got[1][f], want[1][f], atol=1e-12)
        np.testing.assert_allclose(got[2], want[2], atol=1e-12)


def test_surface_caches_are_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    """A process that analyses logs of many robot models (a batch worker) keeps the surfaces of at most
    _MAX_MODELS of them, and what was made from a dropped model's surfaces (trimesh, grids, embree
    scene) goes with them, the least recently used model first; a surface keeps at most _MAX_GRIDS grid spacings."""
    import gc
    import weakref
    from collections import OrderedDict

    from collide.isolate import meshes

    fcl = pytest.importorskip("coal")
    monkeypatch.setenv("COLLIDE_CACHE_DIR", "")  # built here, not read from ~/.cache
    monkeypatch.setattr(meshes, "_SURFACES", OrderedDict())
    made = []
    first = None
    for k in range(meshes._MAX_MODELS + 2):
        m = pin.Model()
        j = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
        m.appendBodyToJoint(j, pin.Inertia.Random(), pin.SE3.Identity())
        m.addFrame(pin.Frame("link1", j, 0, pin.SE3.Identity(), pin.FrameType.BODY))
        geom = pin.GeometryModel()
        geom.addGeometryObject(pin.GeometryObject("box", j, pin.SE3.Identity(), fcl.Box(0.1 + 0.01 * k, 0.1, 0.1)))
        robot = RobotModel(name=f"box{k}", model=m, collision_model=geom, joint_names=("j1",), link_frames=("link1",))
        surface = meshes.link_surface(robot, 1)
        if first is None:
            first = robot
        else:  # a hit: the first model used again, its surface the same object
            assert meshes.link_surface(first, 1) is made[0]()
        for spacing in (0.02, 0.025, 0.03, 0.035, 0.04)[: meshes._MAX_GRIDS + 1 if k == 0 else 1]:
            surface.grid(spacing)
        assert sum(isinstance(key, tuple) for key in surface._made) <= meshes._MAX_GRIDS
        meshes.intersect(surface, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))  # its embree scene, if installed
        made.append(weakref.ref(surface))
        del surface
    gc.collect()
    assert len(meshes._SURFACES) <= meshes._MAX_MODELS
    alive = [r() is not None for r in made]
    # the first model, used in every round, kept; the two least recently used (models 1 and 2) dropped
    assert alive == [True, False, False] + [True] * (meshes._MAX_MODELS - 1)


def test_two_threads_make_a_models_surfaces_and_grids_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """Contact isolation runs groups of events in threads over the same surfaces: a model's surfaces
    and a surface's grid are made once (by one thread, the other waits for them), and a grid made
    while the other thread adds to the same surface does not fail."""
    from collections import OrderedDict

    from collide.isolate import meshes

    fcl = pytest.importorskip("coal")
    monkeypatch.setenv("COLLIDE_CACHE_DIR", "")  # built here, not read from ~/.cache
    monkeypatch.setattr(meshes, "_SURFACES", OrderedDict())
    m = pin.Model()
    j = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j1")
    m.appendBodyToJoint(j, pin.Inertia.Random(), pin.SE3.Identity())
    m.addFrame(pin.Frame("link1", j, 0, pin.SE3.Identity(), pin.FrameType.BODY))
    geom = pin.GeometryModel()
    geom.addGeometryObject(pin.GeometryObject("box", j, pin.SE3.Identity(), fcl.Box(0.1, 0.1, 0.1)))
    robot = RobotModel(name="box", model=m, collision_model=geom, joint_names=("j1",), link_frames=("link1",))
    built, sampled = [], []
    build, sample = meshes._build_surfaces, meshes.LinkSurface.sample

    def slow_build(r: RobotModel) -> dict[int, meshes.LinkSurface]:
        built.append(1)
        threading.Event().wait(0.2)  # long enough for the other thread to look for the surfaces too
        return build(r)

    def slow_sample(self: meshes.LinkSurface, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        sampled.append(1)
        threading.Event().wait(0.2)
        return sample(self, count, seed)

    monkeypatch.setattr(meshes, "_build_surfaces", slow_build)
    monkeypatch.setattr(meshes.LinkSurface, "sample", slow_sample)
    grids: list[tuple[np.ndarray, np.ndarray]] = []

    def isolate() -> None:
        surface = meshes.link_surface(robot, 1)
        grids.append(surface.grid(0.02))
        meshes.nearest_to_lines(surface, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))  # its segments

    threads = [threading.Thread(target=isolate) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(built) == 1 and len(sampled) == 1 and len(grids) == 2
    assert grids[0][0] is grids[1][0]  # the same grid object, made once
