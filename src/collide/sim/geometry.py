"""Link surfaces for contacts: collision meshes in the parent-joint frame, point choice, J_c^T f."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import trimesh

from collide.errors import ConfigError, ModelError
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

_MESH_SUFFIXES = (".stl", ".obj", ".dae", ".ply")
APPROACH_CLEARANCE_M = 0.05
PUSHER_RADIUS_M = 0.01


@dataclass(frozen=True)
class LinkSurface:
    """The collision surface of link i in the frame of joint i.

    triangles: (F, 3, 3) vertices [m]; normals: (F, 3) outward unit normals; areas: (F,) [m^2].
    """

    link_index: int
    triangles: FloatArray
    normals: FloatArray
    areas: FloatArray

    def closest(self, point: FloatArray) -> tuple[FloatArray, int]:
        """Closest surface point to `point` (joint frame) and the index of its triangle."""
        candidates = trimesh.triangles.closest_point(self.triangles, np.repeat(point[None, :], len(self.triangles), 0))
        k = int(np.argmin(np.linalg.norm(candidates - point[None, :], axis=1)))
        return candidates[k], k


@lru_cache(maxsize=64)
def _load_mesh(path: str) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    try:
        mesh: Any = trimesh.load(path, force="mesh")
    except ImportError as err:  # e.g. COLLADA (.dae) needs pycollada
        raise ModelError(
            f"cannot read collision mesh '{path}' ({err}); install the reader it names or use STL collision meshes"
        ) from None
    except (OSError, ValueError) as err:
        raise ModelError(f"cannot read collision mesh '{path}': {err}; check the URDF's mesh path") from None
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def link_surface(robot: RobotModel, link_index: int) -> LinkSurface:
    """Load every mesh geometry carried by joint `link_index` (1-based), placed in that joint's frame.

    Raises:
        ModelError: the robot has no collision meshes on that link.
    """
    if robot.collision_model is None:
        raise ModelError(f"robot '{robot.name}' has no collision model; contacts need link meshes")
    tris = _mesh_triangles(robot, link_index)
    if not tris:
        raise ModelError(f"link {link_index} of robot '{robot.name}' has no collision mesh")
    triangles = np.concatenate(tris, axis=0)
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    keep = norm > 1e-12
    triangles, cross, norm = triangles[keep], cross[keep], norm[keep]
    return LinkSurface(link_index, triangles, cross / norm[:, None], 0.5 * norm)


def resolve_link(robot: RobotModel, link: int | str) -> int:
    """1-based link index from an index or a link frame name."""
    if isinstance(link, str):
        if link.isdigit():
            link = int(link)
        else:
            try:
                return robot.link_index_of(link)
            except ModelError as err:
                raise ConfigError(str(err)) from None
    if not 1 <= int(link) <= robot.n:
        raise ConfigError(f"contact link {link} outside 1..{robot.n}; give a link index or frame name")
    return int(link)


def world_meshes(robot: RobotModel, q: FloatArray) -> dict[int, FloatArray]:
    """Mesh triangles of the base (0) and links 1..n in the world frame at q: body -> (F, 3, 3)."""
    pin.forwardKinematics(robot.model, robot.data, q)
    out: dict[int, FloatArray] = {}
    for joint in range(robot.n + 1):
        try:
            local = link_surface(robot, joint).triangles if joint else _base_triangles(robot)
        except ModelError:
            continue
        M = robot.data.oMi[joint]
        out[joint] = local @ M.rotation.T + M.translation
    return out


def _mesh_triangles(robot: RobotModel, joint: int) -> list[FloatArray]:
    """Triangles (F, 3, 3) of each mesh file that joint `joint` (0: the base) carries, in its frame."""
    assert robot.collision_model is not None
    out: list[FloatArray] = []
    for geom in robot.collision_model.geometryObjects:
        if geom.parentJoint != joint or not str(geom.meshPath).lower().endswith(_MESH_SUFFIXES):
            continue
        vertices, faces = _load_mesh(str(geom.meshPath))
        v = vertices * np.asarray(geom.meshScale)[None, :]
        out.append((v @ geom.placement.rotation.T + geom.placement.translation[None, :])[faces])
    return out


def _base_triangles(robot: RobotModel) -> FloatArray:
    out = _mesh_triangles(robot, 0)
    if not out:
        raise ModelError("no base mesh")
    return np.concatenate(out, axis=0)


_MAX_PAIRS = 2_000_000  # rays x triangles per dense batch (memory ~ 24 bytes x this per temporary)


def ray_hits(origins: FloatArray, directions: FloatArray, triangles: FloatArray, reach: float) -> npt.NDArray[np.int64]:
    """Number of triangles (F, 3, 3) each ray (origins, unit directions (R, 3)) crosses within reach, (R,).

    Moller-Trumbore, vectorized over rays x triangles, in batches of rays of at most _MAX_PAIRS
    ray-triangle pairs (the per-pair arithmetic is the same whatever the batch).
    """
    if len(origins) == 0 or len(triangles) == 0:
        return np.zeros(len(origins), dtype=np.int64)
    step = max(1, _MAX_PAIRS // len(triangles))
    if len(origins) > step:
        return np.concatenate(
            [
                ray_hits(origins[i : i + step], directions[i : i + step], triangles, reach)
                for i in range(0, len(origins), step)
            ]
        )
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a  # (F, 3)
    pvec = np.cross(directions[:, None, :], e2[None, :, :])  # (R, F, 3)
    det = np.einsum("fk,rfk->rf", e1, pvec)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = origins[:, None, :] - a[None, :, :]
    u = np.einsum("rfk,rfk->rf", tvec, pvec) * inv
    qvec = np.cross(tvec, e1[None, :, :])
    v = np.einsum("rk,rfk->rf", directions, qvec) * inv
    t = np.einsum("fk,rfk->rf", e2, qvec) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= reach)
    return np.asarray(hit.sum(axis=1))


_CULL_PAIRS = 1_000_000  # above this many ray-triangle pairs, rays go in spatial groups (big meshes)
_CULL_GROUP = 64


def _segment_hits(
    origins: FloatArray, directions: FloatArray, tris: FloatArray, lo: FloatArray, hi: FloatArray, reach: float
) -> npt.NDArray[np.int64]:
    """ray_hits for finite rays, testing only the rays whose segment box overlaps the mesh box [lo, hi].

    With many pairs (the xArm's 5k-triangle meshes), the rays are sorted along the longest axis
    of their spread and tested in groups against the triangles whose box overlaps the group's
    segment box: exact (a triangle outside that box cannot be crossed), same per-pair arithmetic.
    """
    ends = origins + reach * directions
    seg_lo, seg_hi = np.minimum(origins, ends), np.maximum(origins, ends)
    near = np.all(seg_lo <= hi + 1e-9, axis=1) & np.all(seg_hi >= lo - 1e-9, axis=1)
    out = np.zeros(len(origins), dtype=np.int64)
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return out
    if len(idx) * len(tris) <= _CULL_PAIRS:
        out[idx] = ray_hits(origins[idx], directions[idx], tris, reach)
        return out
    tri_lo, tri_hi = tris.min(axis=1), tris.max(axis=1)  # (F, 3)
    axis = int(np.argmax(np.ptp(origins[idx], axis=0)))
    idx = idx[np.argsort(origins[idx, axis], kind="stable")]
    for start in range(0, len(idx), _CULL_GROUP):
        group = idx[start : start + _CULL_GROUP]
        g_lo, g_hi = seg_lo[group].min(axis=0), seg_hi[group].max(axis=0)
        keep = np.all(tri_lo <= g_hi + 1e-9, axis=1) & np.all(tri_hi >= g_lo - 1e-9, axis=1)
        if keep.any():
            out[group] = ray_hits(origins[group], directions[group], tris[keep], reach)
    return out


def reachable(
    points: FloatArray, approach: FloatArray, meshes: dict[int, FloatArray], own: int
) -> npt.NDArray[np.bool_]:
    """Surface points (world (R, 3)) a pusher can reach coming along `approach` (unit, (R, 3)).

    False when the point lies inside another body's (closed) mesh (odd crossing count of a ray),
    when the approach ray hits any mesh within APPROACH_CLEARANCE_M, or when one of four rays
    offset sideways by PUSHER_RADIUS_M hits another body (the point sits in a crease).
    Rays are tested only against meshes whose bounding box they can reach (exact: a ray outside
    the box cannot cross the mesh), which keeps 5k-triangle meshes (xArm) fast.
    """
    start = points + 1e-4 * approach
    ok = np.ones(len(points), dtype=bool)
    probe = np.repeat(np.array([[0.5773, 0.5774, 0.5775]]) / np.linalg.norm([0.5773, 0.5774, 0.5775]), len(points), 0)
    helper = np.where(np.abs(approach[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(approach, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(approach, e1)
    for body, tris in meshes.items():
        flat = tris.reshape(-1, 3)
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        ok &= _segment_hits(start, approach, tris, lo, hi, APPROACH_CLEARANCE_M) == 0
        if body != own:
            inside_box = np.all(points >= lo - 1e-9, axis=1) & np.all(points <= hi + 1e-9, axis=1)
            if inside_box.any():  # a point outside the box is outside the mesh
                crossings = np.zeros(len(points), dtype=np.int64)
                crossings[inside_box] = ray_hits(points[inside_box], probe[inside_box], tris, np.inf)
                ok &= crossings % 2 == 0
            for side in (e1, -e1, e2, -e2):
                ok &= _segment_hits(start + PUSHER_RADIUS_M * side, approach, tris, lo, hi, APPROACH_CLEARANCE_M) == 0
    return ok


def joint_torque_of_force(
    model: pin.Model, data: pin.Data, q: FloatArray, joint: int, point_joint: FloatArray, force_world: FloatArray
) -> FloatArray:
    """tau = J_c(q)^T f (eq. 6) for a pure force at a point fixed in joint `joint`'s frame, (n,).

    Uses the LOCAL joint Jacobian and the wrench at the joint origin (f, p x f), both in the
    joint frame: the same carriage of the force that the forward dynamics apply.
    """
    pin.computeJointJacobians(model, data, q)
    J = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL)
    R = data.oMi[joint].rotation
    f_local = R.T @ force_world
    wrench = np.concatenate([f_local, np.cross(point_joint, f_local)])
    return np.asarray(J.T @ wrench, dtype=np.float64)


def choose_point(
    robot: RobotModel,
    surface: LinkSurface,
    q: FloatArray,
    direction_world: FloatArray | None,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Draw a surface point (joint frame) and the force direction (world) for one contact.

    One uniform point is drawn in every triangle the force pushes into (direction . outward
    normal < -0.5 at q). Kept are the points whose unit force gives at least half the largest
    torque about the link's own joint (so eq. 58 can isolate the link) and the upper quartile of
    the total joint torque (a 20-60 N force is clearly visible), and that a pusher can reach:
    not inside another link's mesh, the approach ray against the force clear of every mesh for
    APPROACH_CLEARANCE_M, and of the other bodies within PUSHER_RADIUS_M of that ray. One is drawn with probability proportional to its triangle's area.
    """
    model, data = robot.model, robot.data
    pin.forwardKinematics(model, data, q)
    R = data.oMi[surface.link_index].rotation
    normals_world = surface.normals @ R.T
    if direction_world is None:
        dirs = -normals_world
        ok = np.ones(len(dirs), dtype=bool)
    else:
        d = direction_world / np.linalg.norm(direction_world)
        dirs = np.repeat(d[None, :], len(normals_world), 0)
        ok = normals_world @ d < -0.5
        if not ok.any():
            ok = normals_world @ d < 0.0
        if not ok.any():
            raise ConfigError(
                f"no surface of link {surface.link_index} faces against direction {tuple(d)}; "
                "give another direction_world or a point"
            )
    n_tri = len(surface.triangles)
    r1, r2 = np.sqrt(rng.random(n_tri))[:, None], rng.random(n_tri)[:, None]
    a, b, c = surface.triangles[:, 0], surface.triangles[:, 1], surface.triangles[:, 2]
    points = (1.0 - r1) * a + r1 * (1.0 - r2) * b + r1 * r2 * c  # uniform in each triangle
    pin.computeJointJacobians(model, data, q)
    J = pin.getJointJacobian(model, data, surface.link_index, pin.ReferenceFrame.LOCAL)
    f_local = dirs @ R  # rows: R^T d
    wrench = np.concatenate([f_local, np.cross(points, f_local)], axis=1)
    torque = wrench @ J  # (F, n), rows: (J^T w)^T per unit force
    own = np.abs(torque[:, surface.link_index - 1])  # about the link's own joint: eq. 58 isolates it
    total = np.linalg.norm(torque, axis=1)
    points_world = points @ R.T + data.oMi[surface.link_index].translation
    meshes = world_meshes(robot, q)

    def strong(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        mask = mask & (own >= 0.5 * own[mask].max())
        return np.asarray(mask & (total >= np.percentile(total[mask], 75.0)), dtype=bool)

    def reach(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        out = np.zeros_like(mask)
        idx = np.flatnonzero(mask)
        out[idx] = reachable(points_world[idx], -dirs[idx], meshes, surface.link_index)
        return out

    chosen = reach(strong(ok))
    if not chosen.any():  # the strongest points are hidden: take the strongest reachable ones
        reachable_any = reach(ok)
        if not reachable_any.any():
            raise ConfigError(
                f"no surface point of link {surface.link_index} is reachable from outside at the "
                "contact start; give a point or another direction_world"
            )
        chosen = strong(reachable_any)
    idx = np.flatnonzero(chosen)
    k = int(rng.choice(idx, p=surface.areas[idx] / surface.areas[idx].sum()))
    return points[k], dirs[k]
