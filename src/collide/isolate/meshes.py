"""Collision surfaces of the links and line queries against them (Section IV-B, Fig. 5).

Each link's surface S_i is the union of the collision geometry objects attached to joint i
(for the Panda's link 7 this includes the hand and finger boxes the reduced model merged
there), in joint i's frame. Meshes are loaded once per model (cache keyed by the geometry).

Line queries: every intersection of an infinite line with the surface, by a vectorised
Möller–Trumbore test over all triangles (batched over lines). It was measured against
trimesh + embreex on the same lines (benchmarks/bench_isolate.py, docs/isolation.md): same hits,
and faster for the one-line-per-sample queries used here because embree's multiple-hit mode
re-casts a ray per hit from Python. When a line misses, the nearest surface point is found
exactly on the triangle edges (the distance from a line to a triangle it does not pierce is
attained on the triangle's boundary).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.errors import CollideError, ModelError
from collide.robot import RobotModel

if TYPE_CHECKING:  # trimesh is imported lazily at run time (import cost)
    import trimesh

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_EPS_DET = 1e-12


@dataclass(frozen=True)
class LinkSurface:
    """Triangle surface of one link in its joint's frame.

    vertices: (V, 3) [m], joint frame.  faces: (F, 3) vertex indices.
    triangles: (F, 3, 3) corners.  normals: (F, 3) outward unit normals (trimesh winding).
    edges: (E, 2, 3) unique edges.  parts: names of the geometry objects merged.
    """

    joint_id: int
    vertices: FloatArray
    faces: IntArray
    triangles: FloatArray
    normals: FloatArray
    edges: FloatArray
    parts: tuple[str, ...]
    mesh: object = field(default=None, compare=False, repr=False)  # trimesh.Trimesh, ray cache

    def sample(self, count: int, seed: int = 0) -> tuple[FloatArray, FloatArray]:
        """Return count points uniformly on the surface and their outward normals, joint frame."""
        import trimesh

        points, face_idx = trimesh.sample.sample_surface(self.mesh, count, seed=seed)
        return np.asarray(points, dtype=np.float64), self.normals[face_idx]

    def grid(self, spacing_m: float = 0.004) -> tuple[FloatArray, FloatArray]:
        """Surface points about spacing_m apart (deterministic, cached) and their normals.

        Only points on the outside of the merged surface are kept: a point inside another
        closed part of the same link (link 7 and the hand overlap) cannot be touched.
        """
        key = (id(self), spacing_m)
        if key not in _GRIDS:
            area = float(self.mesh.area)  # type: ignore[attr-defined]
            count = max(200, int(area / spacing_m**2))
            pts, nrm = self.sample(count, seed=0)
            # inside another closed part iff the ray along the outward normal crosses the
            # surface an odd number of times (a concave fold of the same part gives even)
            hits = intersect(self, pts + 1e-6 * nrm, nrm)
            t = np.where(np.isfinite(hits.t), hits.t, -np.inf)
            outside = np.sum(t > 1e-6, axis=1) % 2 == 0
            _GRIDS[key] = (self, pts[outside], nrm[outside])
        _, pts, nrm = _GRIDS[key]
        return pts, nrm


_GRIDS: dict[tuple[int, float], tuple[LinkSurface, FloatArray, FloatArray]] = {}


@dataclass(frozen=True)
class LineHits:
    """Intersections of B lines p + t d (d unit) with a surface, sorted by t per line.

    t: (B, H) line parameters [m], NaN-padded.  normal_dot: (B, H) d . n_outward at the hit
    (< 0: the line enters the surface there).  H is the largest number of hits of any line.
    """

    t: FloatArray
    normal_dot: FloatArray

    @property
    def count(self) -> IntArray:
        """(B,) number of hits per line."""
        n: IntArray = np.sum(np.isfinite(self.t), axis=1).astype(np.int64)
        return n


def _geometry_mesh(geom: pin.GeometryObject) -> trimesh.Trimesh | None:
    """Return a trimesh of one geometry object in its own frame, or None when unsupported."""
    import trimesh

    shape = geom.geometry
    kind = type(shape).__name__
    path = str(geom.meshPath)
    if path and Path(path).is_file():
        # force="mesh" makes load return a Trimesh; its annotation says only Geometry
        mesh = cast(trimesh.Trimesh, trimesh.load(path, force="mesh"))
        mesh.apply_scale(np.asarray(geom.meshScale, dtype=np.float64))
        return mesh
    made: trimesh.Trimesh | None = None  # trimesh.creation's functions are partly unannotated
    if kind == "Box":
        made = trimesh.creation.box(extents=2.0 * np.asarray(shape.halfSide, dtype=np.float64))
    elif kind == "Sphere":
        made = trimesh.creation.icosphere(subdivisions=2, radius=float(shape.radius))
    elif kind == "Cylinder":
        made = trimesh.creation.cylinder(radius=float(shape.radius), height=2.0 * float(shape.halfLength))
    elif kind == "Capsule":
        made = trimesh.creation.capsule(height=2.0 * float(shape.halfLength), radius=float(shape.radius))
    return made


def _geometry_key(robot: RobotModel) -> tuple[object, ...]:
    if robot.collision_model is None:
        return ()
    key: list[object] = []
    for g in robot.collision_model.geometryObjects:
        key.append(
            (
                g.name,
                int(g.parentJoint),
                str(g.meshPath),
                g.placement.homogeneous.round(12).tobytes(),
                type(g.geometry).__name__,
                np.asarray(g.meshScale).tobytes(),
            )
        )
    return tuple(key)


_SURFACES: dict[tuple[object, ...], dict[int, LinkSurface]] = {}  # keyed by the geometry itself


def _build_surfaces(robot: RobotModel) -> dict[int, LinkSurface]:
    import trimesh

    assert robot.collision_model is not None
    by_joint: dict[int, list[tuple[str, trimesh.Trimesh]]] = {}
    for g in robot.collision_model.geometryObjects:
        mesh = _geometry_mesh(g)
        if mesh is None:
            continue
        mesh.apply_transform(g.placement.homogeneous)  # geometry frame -> joint frame
        by_joint.setdefault(int(g.parentJoint), []).append((str(g.name), mesh))
    surfaces: dict[int, LinkSurface] = {}
    for joint_id, parts in by_joint.items():
        # concatenating Trimesh objects gives a Trimesh; the annotation says only Geometry
        merged = cast(trimesh.Trimesh, trimesh.util.concatenate([m for _, m in parts]))
        vertices = np.asarray(merged.vertices, dtype=np.float64)
        faces = np.asarray(merged.faces, dtype=np.int64)
        edges_idx = np.asarray(merged.edges_unique, dtype=np.int64)
        surfaces[joint_id] = LinkSurface(
            joint_id=joint_id,
            vertices=vertices,
            faces=faces,
            triangles=vertices[faces],
            normals=np.asarray(merged.face_normals, dtype=np.float64),
            edges=vertices[edges_idx],
            parts=tuple(name for name, _ in parts),
            mesh=trimesh.Trimesh(vertices, faces, process=False),
        )
    return surfaces


def prefetch_surfaces(robot: RobotModel) -> Callable[[], None]:
    """Build the link surfaces (and import trimesh) in a background thread; returns its join.

    For a fresh process that will isolate events: started before the log is read, the imports
    and the mesh sampling (1-3 s) overlap the read. Join it before the first isolation, and do
    not change the model meanwhile. Errors are left to the real call (link_surface raises them
    then); a model without meshes, or whose surfaces are built already, starts nothing.
    """
    import threading

    if robot.collision_model is None or _geometry_key(robot) in _SURFACES:
        return lambda: None

    def build() -> None:
        with contextlib.suppress(CollideError):
            link_surface(robot, 1)

    thread = threading.Thread(target=build, name="collide-surfaces", daemon=True)
    thread.start()
    return thread.join


def link_surface(robot: RobotModel, link_index: int) -> LinkSurface:
    """Return the collision surface of link i (1-based), in joint i's frame.

    Raises:
        ModelError: the model has no collision meshes, or link i has no geometry.
    """
    if robot.collision_model is None:
        raise ModelError(
            f"robot '{robot.name}' has no collision geometry; contact points need the URDF's "
            "collision meshes (pass --urdf with resolvable package:// paths)"
        )
    frame_id = robot.link_frame_id(link_index)
    joint_id = int(robot.model.frames[frame_id].parentJoint)
    key = _geometry_key(robot)
    surfaces = _SURFACES.get(key)
    if surfaces is None:
        if len(_SURFACES) >= 8:
            _SURFACES.clear()
        surfaces = _SURFACES[key] = _build_surfaces(robot)
    if joint_id not in surfaces:
        raise ModelError(
            f"link {link_index} ('{robot.link_frames[link_index - 1]}') has no collision geometry "
            f"in robot '{robot.name}'; contact points cannot be located on it"
        )
    return surfaces[joint_id]


def intersect_lines(surface: LinkSurface, points: FloatArray, directions: FloatArray) -> LineHits:
    """Intersect B infinite lines with the surface (vectorised Möller–Trumbore).

    points, directions: (B, 3) in the surface's (joint) frame; directions unit.
    """
    tri = surface.triangles
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]  # (F, 3)
    d = directions[:, None, :]  # (B, 1, 3)
    pvec = np.cross(d, e2[None])  # (B, F, 3)
    det = np.einsum("fk,bfk->bf", e1, pvec)
    ok = np.abs(det) > _EPS_DET
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = points[:, None, :] - v0[None]  # (B, F, 3)
    u = np.einsum("bfk,bfk->bf", tvec, pvec) * inv
    qvec = np.cross(tvec, e1[None])
    v = np.einsum("bk,bfk->bf", directions, qvec) * inv
    t = np.einsum("fk,bfk->bf", e2, qvec) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
    ndot = directions @ surface.normals.T  # (B, F)
    width = max(1, int(hit.sum(axis=1).max(initial=0)))
    t_sorted = np.where(hit, t, np.inf)
    order = np.argsort(t_sorted, axis=1)[:, :width]
    t_out = np.take_along_axis(t_sorted, order, axis=1)
    n_out = np.take_along_axis(ndot, order, axis=1)
    # A line through a shared edge or vertex hits two triangles at the same t: keep one.
    dup = np.zeros_like(t_out, dtype=bool)
    with np.errstate(invalid="ignore"):
        dup[:, 1:] = np.isfinite(t_out[:, 1:]) & (np.diff(t_out, axis=1) < 1e-9)
    t_out[dup] = np.inf
    resort = np.argsort(t_out, axis=1)
    t_out = np.take_along_axis(t_out, resort, axis=1)
    n_out = np.take_along_axis(n_out, resort, axis=1)
    missing = ~np.isfinite(t_out)
    t_out[missing] = np.nan
    n_out[missing] = np.nan
    return LineHits(t=t_out, normal_dot=n_out)


def intersect_lines_embree(surface: LinkSurface, points: FloatArray, directions: FloatArray) -> LineHits:
    """Same as intersect_lines with trimesh + embreex (float32 inside: hits agree to ~1e-7 m)."""
    caster = surface.mesh.ray  # type: ignore[attr-defined]  # embree when embreex is installed
    # Start each ray just outside the surface's bounding sphere, on the line (float32 precision).
    center = 0.5 * (surface.vertices.min(axis=0) + surface.vertices.max(axis=0))
    radius = float(np.linalg.norm(surface.vertices - center, axis=1).max()) + 0.05
    along = np.einsum("bk,bk->b", center[None] - points, directions)
    origins = points + (along - radius)[:, None] * directions
    locs, ray_idx, tri_idx = caster.intersects_location(origins, directions, multiple_hits=True)
    b = points.shape[0]
    t_all = np.einsum("ik,ik->i", locs - points[ray_idx], directions[ray_idx])
    counts = np.bincount(ray_idx, minlength=b)
    width = max(1, int(counts.max(initial=0)))
    t_out = np.full((b, width), np.nan)
    n_out = np.full((b, width), np.nan)
    ndot = np.einsum("ik,ik->i", directions[ray_idx], surface.normals[tri_idx])
    order = np.lexsort((t_all, ray_idx))
    slot = np.arange(order.size) - np.repeat(np.cumsum(counts) - counts, counts)
    t_out[ray_idx[order], slot] = t_all[order]
    n_out[ray_idx[order], slot] = ndot[order]
    return LineHits(t=t_out, normal_dot=n_out)


def nearest_to_lines(
    surface: LinkSurface, points: FloatArray, directions: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nearest surface point to each line, over the triangle edges (exact for missing lines).

    points, directions: (B, 3), joint frame, directions unit.
    Returns (surface_point (B, 3), line_parameter (B,), distance (B,) [m]).
    """
    a = surface.edges[:, 0]  # (E, 3)
    e = surface.edges[:, 1] - a  # (E, 3)
    w0 = a[None] - points[:, None, :]  # (B, E, 3)
    # Closest points between the line p + t d and the segment a + s e, s in [0, 1].
    ee = np.einsum("ek,ek->e", e, e)[None]  # (1, E)
    de = directions @ e.T  # (B, E)
    dw = np.einsum("bk,bek->be", directions, w0)
    ew = np.einsum("ek,bek->be", e, w0)
    denom = ee - de**2  # |d| = 1
    s = np.where(denom > 1e-15, (de * dw - ew) / np.where(denom > 1e-15, denom, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    seg = a[None] + s[..., None] * e[None]  # (B, E, 3)
    t = np.einsum("bk,bek->be", directions, seg - points[:, None, :])
    foot = points[:, None, :] + t[..., None] * directions[:, None, :]
    dist = np.linalg.norm(seg - foot, axis=2)
    best = np.argmin(dist, axis=1)
    rows = np.arange(points.shape[0])
    return seg[rows, best], t[rows, best], dist[rows, best]


def has_embree() -> bool:
    """Return True when trimesh can cast rays with embreex."""
    try:
        from trimesh.ray import has_embree as flag
    except ImportError:
        return False
    return bool(flag)


def intersect(surface: LinkSurface, points: FloatArray, directions: FloatArray) -> LineHits:
    """Intersect B lines with the surface: embree when installed (13x faster on a batch of
    300 lines, same hits), else the numpy Möller–Trumbore test."""
    if has_embree():
        return intersect_lines_embree(surface, points, directions)
    return intersect_lines(surface, points, directions)
