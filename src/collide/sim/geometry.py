"""Link surfaces for contacts: collision meshes in the parent-joint frame, point choice, J_c^T f."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import trimesh

from collide.errors import ConfigError, ModelError
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

_MESH_SUFFIXES = (".stl", ".obj", ".dae", ".ply")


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
    mesh = trimesh.load(path, force="mesh")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def link_surface(robot: RobotModel, link_index: int) -> LinkSurface:
    """Load every mesh geometry carried by joint `link_index` (1-based), placed in that joint's frame.

    Raises:
        ModelError: the robot has no collision meshes on that link.
    """
    if robot.collision_model is None:
        raise ModelError(f"robot '{robot.name}' has no collision model; contacts need link meshes")
    tris: list[FloatArray] = []
    for geom in robot.collision_model.geometryObjects:
        if geom.parentJoint != link_index or not str(geom.meshPath).lower().endswith(_MESH_SUFFIXES):
            continue
        vertices, faces = _load_mesh(str(geom.meshPath))
        v = vertices * np.asarray(geom.meshScale)[None, :]
        v = v @ geom.placement.rotation.T + geom.placement.translation[None, :]
        tris.append(v[faces])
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
    return J.T @ wrench


def choose_point(
    robot: RobotModel,
    surface: LinkSurface,
    q: FloatArray,
    direction_world: FloatArray | None,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Draw a surface point (joint frame) and the force direction (world) for one contact.

    Candidates are triangles the force pushes into (direction . outward normal < -0.5 at q) and
    whose unit force gives at least half the largest torque about the link's own joint and the
    median total joint torque over the link (so a 20-60 N force is clearly visible and isolable by eq. 58); one is drawn with probability proportional to its area, then a uniform
    point inside it.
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
    centroids = surface.triangles.mean(axis=1)
    pin.computeJointJacobians(model, data, q)
    J = pin.getJointJacobian(model, data, surface.link_index, pin.ReferenceFrame.LOCAL)
    f_local = dirs @ R  # rows: R^T d
    wrench = np.concatenate([f_local, np.cross(centroids, f_local)], axis=1)
    torque = wrench @ J  # (F, n), rows: (J^T w)^T per unit force
    own = np.abs(torque[:, surface.link_index - 1])  # about the link's own joint: eq. 58 isolates it
    ok &= own >= 0.5 * own[ok].max()
    total = np.linalg.norm(torque, axis=1)
    ok &= total >= np.median(total[ok])
    idx = np.flatnonzero(ok)
    weights = surface.areas[idx] / surface.areas[idx].sum()
    k = int(rng.choice(idx, p=weights))
    r1, r2 = rng.random(2)
    s = np.sqrt(r1)
    a, b, c = surface.triangles[k]
    point = (1.0 - s) * a + s * (1.0 - r2) * b + s * r2 * c
    return point, dirs[k]
