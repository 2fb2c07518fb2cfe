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
import functools
import hashlib
import json
import os
import tempfile
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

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
    # what trimesh's ray query on Trimesh(vertices, faces, process=False) uses: that mesh's own face
    # normals and its scale (the diagonal of its bounding box), kept so that a surface read from the
    # cache casts rays without importing trimesh (~0.75 CPU-s with scipy.spatial and networkx)
    ray_normals: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), compare=False, repr=False)
    scale: float = 1.0
    # what is made from the surface on first use (its trimesh, grids by spacing, embree scene): held
    # by the surface, so dropped with it (a model's surfaces live in _SURFACES, at most _MAX_MODELS)
    _made: dict[object, Any] = field(default_factory=dict, compare=False, repr=False)

    def made(self, key: object, make: Callable[[], Any]) -> Any:
        """What make() makes from the surface, kept under key: made once, by one thread while the
        others wait (contact isolation runs groups of events in threads over shared surfaces)."""
        got = self._made.get(key)
        if got is None:
            with _MAKING:
                got = self._made.get(key)
                if got is None:
                    got = self._made[key] = make()
        return got

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The surface as a trimesh.Trimesh (process=False), made on first use (it imports trimesh)."""

        def make() -> trimesh.Trimesh:
            import trimesh

            return trimesh.Trimesh(self.vertices, self.faces, process=False)

        return cast("trimesh.Trimesh", self.made("mesh", make))

    def sample(self, count: int, seed: int = 0) -> tuple[FloatArray, FloatArray]:
        """Return count points uniformly on the surface and their outward normals, joint frame."""
        import trimesh

        points, face_idx = trimesh.sample.sample_surface(self.mesh, count, seed=seed)
        return np.asarray(points, dtype=np.float64), self.normals[face_idx]

    def grid(self, spacing_m: float = 0.004) -> tuple[FloatArray, FloatArray]:  # 0.004: GRID_SPACING_M
        """Surface points about spacing_m apart (deterministic, cached) and their normals.

        Only points on the outside of the merged surface are kept: a point inside another
        closed part of the same link (link 7 and the hand overlap) cannot be touched.
        """

        def make() -> tuple[FloatArray, FloatArray]:  # under _MAKING: nothing else changes _made meanwhile
            if len([k for k in self._made if isinstance(k, tuple)]) >= _MAX_GRIDS:  # other spacings: the oldest goes
                del self._made[next(k for k in self._made if isinstance(k, tuple))]
            area = float(self.mesh.area)
            count = max(200, int(area / spacing_m**2))
            pts, nrm = self.sample(count, seed=0)
            # inside another closed part iff the ray along the outward normal crosses the
            # surface an odd number of times (a concave fold of the same part gives even)
            hits = intersect(self, pts + 1e-6 * nrm, nrm)
            t = np.where(np.isfinite(hits.t), hits.t, -np.inf)
            outside = np.sum(t > 1e-6, axis=1) % 2 == 0
            return pts[outside], nrm[outside]

        pts, nrm = self.made(("grid", spacing_m), make)
        return pts, nrm


_MAX_GRIDS = 4  # grid spacings kept per surface
_MAKING = threading.RLock()  # held while surfaces, or what is made from them, are made (LinkSurface.made, link_surface)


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
                _primitive_size(g.geometry),
            )
        )
    return tuple(key)


def _primitive_size(shape: Any) -> bytes:
    """A Box's, Sphere's, Cylinder's or Capsule's dimensions (what _geometry_mesh builds it from),
    as bytes; empty for a mesh, whose file's size and time the cache key holds instead."""
    dims = [
        np.asarray(getattr(shape, name), dtype=np.float64).ravel()
        for name in ("halfSide", "radius", "halfLength")
        if hasattr(shape, name)
    ]
    return np.concatenate(dims).tobytes() if dims else b""


_SURFACES: OrderedDict[tuple[object, ...], dict[int, LinkSurface]] = OrderedDict()  # keyed by the geometry itself
_MAX_MODELS = 8  # geometries whose surfaces are kept (the least recently used is dropped, with what was made from it)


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
        ray_mesh = trimesh.Trimesh(vertices, faces, process=False)
        surface = LinkSurface(
            joint_id=joint_id,
            vertices=vertices,
            faces=faces,
            triangles=vertices[faces],
            normals=np.asarray(merged.face_normals, dtype=np.float64),
            edges=vertices[edges_idx],
            parts=tuple(name for name, _ in parts),
            ray_normals=np.asarray(ray_mesh.face_normals, dtype=np.float64),
            scale=float(ray_mesh.scale),
        )
        surface._made["mesh"] = ray_mesh
        surfaces[joint_id] = surface
    return surfaces


# ---- the surfaces on disk: a fresh process reads them instead of importing trimesh ----

SURFACE_CACHE_VERSION = 1  # bump when what is stored, or how it is built, changes
GRID_SPACING_M = 0.004  # the surface search's grid spacing (IsolationSettings.grid_spacing_m): cached too


def cache_dir() -> Path | None:
    """Where built link surfaces are kept: $COLLIDE_CACHE_DIR, else $XDG_CACHE_HOME/collide or
    ~/.cache/collide; COLLIDE_CACHE_DIR set to "" turns the cache off (None)."""
    chosen = os.environ.get("COLLIDE_CACHE_DIR")
    if chosen is not None:
        return Path(chosen) if chosen else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "collide"


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return ""


def _cache_file(robot: RobotModel, key: tuple[object, ...]) -> Path | None:
    """The cache file of these surfaces: named by the geometry, the mesh files' size and time,
    and the versions of what builds them (trimesh: loading, merging; embreex: the grid's rays)."""
    folder = cache_dir()
    if folder is None or robot.collision_model is None:
        return None
    files = []
    for g in robot.collision_model.geometryObjects:
        path = str(g.meshPath)
        with contextlib.suppress(OSError):
            st = os.stat(path) if path else None
            files.append((path, st.st_size, st.st_mtime_ns) if st is not None else (path,))
    ident = repr((SURFACE_CACHE_VERSION, key, files, _version("trimesh"), _version("embreex"), has_embree()))
    return folder / f"surfaces-{hashlib.sha1(ident.encode()).hexdigest()[:20]}.npz"


_FIELDS = ("vertices", "faces", "normals", "edges", "ray_normals", "grid_points", "grid_normals")


def _read_cache(path: Path) -> dict[int, LinkSurface] | None:
    """The surfaces stored in path (with their grids at GRID_SPACING_M), or None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # a damaged file: built again
        return None
    if meta.get("version") != SURFACE_CACHE_VERSION:
        return None
    surfaces: dict[int, LinkSurface] = {}
    try:
        for j in meta["joints"]:
            a = {f: arrays[f"{j}/{f}"] for f in _FIELDS}
            vertices = a["vertices"]
            faces = a["faces"]
            surface = LinkSurface(
                joint_id=int(j),
                vertices=vertices,
                faces=faces,
                triangles=vertices[faces],
                normals=a["normals"],
                edges=a["edges"],
                parts=tuple(meta["parts"][str(j)]),
                ray_normals=a["ray_normals"],
                scale=float(meta["scale"][str(j)]),
            )
            surface._made[("grid", GRID_SPACING_M)] = (a["grid_points"], a["grid_normals"])
            surfaces[int(j)] = surface
    except (KeyError, IndexError, TypeError, ValueError):
        return None
    return surfaces


def _write_cache(path: Path, surfaces: dict[int, LinkSurface]) -> None:
    """Store the surfaces and their grids at GRID_SPACING_M (made now) in path; a folder that cannot
    be written leaves the cache out (the next process builds the surfaces again)."""
    try:  # the folder first: a cache that cannot be written does not grid every link for nothing
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError:
        return
    arrays: dict[str, npt.NDArray[Any]] = {}
    for j, surface in surfaces.items():
        pts, nrm = surface.grid(GRID_SPACING_M)
        got = {"vertices": surface.vertices, "faces": surface.faces, "normals": surface.normals,
               "edges": surface.edges, "ray_normals": surface.ray_normals, "grid_points": pts, "grid_normals": nrm}  # fmt: skip
        arrays.update({f"{j}/{f}": v for f, v in got.items()})
    meta = {
        "version": SURFACE_CACHE_VERSION,
        "joints": sorted(surfaces),
        "parts": {str(j): list(s.parts) for j, s in surfaces.items()},
        "scale": {str(j): s.scale for j, s in surfaces.items()},
    }
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _surfaces_of(robot: RobotModel, key: tuple[object, ...]) -> dict[int, LinkSurface]:
    """The link surfaces from the cache file when it holds them, else built (trimesh) and stored."""
    path = _cache_file(robot, key)
    if (
        path is not None
    ):  # _read_cache: None for a missing or unreadable file (no is_file(): it raises on an unsearchable folder)
        got = _read_cache(path)
        if got is not None:
            return got
    surfaces = _build_surfaces(robot)
    if path is not None:
        _write_cache(path, surfaces)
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
    with _MAKING:  # one thread builds a model's surfaces (1-3 s); the LRU order changes under the lock
        surfaces = _SURFACES.get(key)
        if surfaces is None:
            surfaces = _surfaces_of(robot, key)
            while len(_SURFACES) >= _MAX_MODELS:
                _SURFACES.popitem(last=False)  # the least recently used
            _SURFACES[key] = surfaces
        else:
            _SURFACES.move_to_end(key)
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
    """Same as intersect_lines with embree (float32 inside: hits agree to ~1e-7 m)."""
    # Start each ray just outside the surface's bounding sphere, on the line (float32 precision).
    center = 0.5 * (surface.vertices.min(axis=0) + surface.vertices.max(axis=0))
    radius = float(np.linalg.norm(surface.vertices - center, axis=1).max()) + 0.05
    along = np.einsum("bk,bk->b", center[None] - points, directions)
    origins = points + (along - radius)[:, None] * directions
    locs, ray_idx, tri_idx = _embree_hits(surface, origins, directions)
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


# trimesh's ray_pyembree (5.x) RayMeshIntersector, done here with embreex itself so that casting
# rays does not import trimesh: the same scene (vertices shifted to their minimum, scaled to a box
# of ~100, float32) and the same loop of re-cast rays, so the same hits, bit for bit.
_RAY_OFFSET_FACTOR = 1e-6
_RAY_OFFSET_FLOOR = 1e-8
_MAX_HITS = 100
_TOL_ZERO = float(np.finfo(np.float64).resolution * 100)


def _unit_rows(v: FloatArray) -> FloatArray:
    """trimesh.util.unitize of (n, 3) rows (rows below _TOL_ZERO left as they are)."""
    norm = np.sqrt(np.dot(v * v, [1.0] * v.shape[1]))
    valid = norm > _TOL_ZERO
    norm[valid] **= -1
    out: FloatArray = v * norm.reshape((-1, 1))
    return out


def _scene(surface: LinkSurface) -> tuple[object, FloatArray, float]:
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    def make() -> tuple[object, FloatArray, float]:
        scale = 100.0 / surface.scale
        shifted = np.array(surface.vertices, dtype=np.float64)
        origin = shifted.min(axis=0)
        shifted = (shifted - origin) * scale
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=scene, vertices=shifted.astype(np.float32), indices=surface.faces.astype(np.int32))
        return scene, origin, scale

    scene, origin, scale = surface.made("scene", make)
    return scene, origin, scale


def _embree_hits(
    surface: LinkSurface, origins: FloatArray, directions: FloatArray
) -> tuple[FloatArray, IntArray, IntArray]:
    """Every hit of the rays: (locations (m, 3), ray index (m,), triangle index (m,)), as trimesh's
    RayMeshIntersector.intersects_location(origins, directions, multiple_hits=True) gives them."""
    scene, origin, scale = _scene(surface)

    def run(o: FloatArray, d: FloatArray) -> IntArray:
        shifted = (np.array(o, dtype=np.float64) - origin) * scale
        hit: IntArray = scene.run(shifted.astype(np.float32), d.astype(np.float32))  # type: ignore[attr-defined]
        return hit

    ray_origins = np.array(origins, dtype=np.float64)
    ray_directions = _unit_rows(np.array(directions, dtype=np.float64))
    tris: list[IntArray] = [np.zeros(0, dtype=np.int64)]
    rays: list[IntArray] = [np.zeros(0, dtype=np.int64)]
    locations: list[FloatArray] = [np.zeros((0, 3), dtype=np.float64)]
    base_offset = max(_RAY_OFFSET_FLOOR, surface.scale * _RAY_OFFSET_FACTOR)
    ray_offsets = ray_directions * base_offset
    plane_origins = surface.triangles[:, 0, :]
    plane_normals = surface.ray_normals
    last_hit = np.full(len(ray_origins), -1, dtype=np.int64)
    live = np.arange(len(ray_origins))
    for _depth in range(_MAX_HITS):
        query = run(ray_origins[live], ray_directions[live])
        hit = query != -1
        if not hit.any():
            break
        hit_rays = live[hit]
        hit_tris = query[hit]
        dupe = last_hit[hit_rays] == hit_tris
        last_hit[hit_rays] = hit_tris
        ok_rays = hit_rays[~dupe]
        ok_tris = hit_tris[~dupe]
        dupe_rays = hit_rays[dupe]
        # trimesh.intersections.planes_lines: each ray with its triangle's plane
        origin_vectors = plane_origins[ok_tris] - ray_origins[ok_rays]
        normals = plane_normals[ok_tris]
        projection_ori = np.dot(origin_vectors * normals, [1.0] * 3)
        projection_dir = np.dot(ray_directions[ok_rays] * normals, [1.0] * 3)
        valid = np.abs(projection_dir) > 1e-5
        distance = np.divide(projection_ori[valid], projection_dir[valid])
        new_origins = ray_directions[ok_rays][valid] * distance.reshape((-1, 1))
        new_origins += ray_origins[ok_rays][valid]
        ok_rays, ok_tris = ok_rays[valid], ok_tris[valid]
        locations.append(new_origins)
        tris.append(ok_tris)
        rays.append(ok_rays)
        ray_origins[ok_rays] = new_origins + ray_offsets[ok_rays]
        ray_offsets[ok_rays] = ray_directions[ok_rays] * base_offset
        ray_offsets[dupe_rays] *= 2.0
        ray_origins[dupe_rays] += ray_offsets[dupe_rays]
        live = np.concatenate([ok_rays, dupe_rays])
    return np.concatenate(locations), np.concatenate(rays), np.concatenate(tris)


def nearest_to_lines(
    surface: LinkSurface, points: FloatArray, directions: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nearest surface point to each line, over the triangle edges (exact for missing lines).

    points, directions: (B, 3), joint frame, directions unit.
    Returns (surface_point (B, 3), line_parameter (B,), distance (B,) [m]).
    Lines are taken NEAREST_BUDGET // E at a time (each line on its own: the same numbers), so
    that the (lines, E, 3) temporaries stay within the caches.
    """
    step = max(1, NEAREST_BUDGET // max(1, surface.edges.shape[0]))
    if points.shape[0] > step:
        parts = [
            _nearest(surface, points[k : k + step], directions[k : k + step]) for k in range(0, points.shape[0], step)
        ]
        sp, t, dist = (np.concatenate(col) for col in zip(*parts))
        return sp, t, dist
    return _nearest(surface, points, directions)


NEAREST_BUDGET = 8192  # lines x edges per pass of nearest_to_lines


def _nearest(
    surface: LinkSurface, points: FloatArray, directions: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    a, e, ee = _segments(surface)
    w0 = a[None] - points[:, None, :]  # (B, E, 3)
    # Closest points between the line p + t d and the segment a + s e, s in [0, 1].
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


def _segments(surface: LinkSurface) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The edges as segments a + s e: (a (E, 3), e (E, 3), e . e (1, E)), made once per surface."""

    def make() -> tuple[FloatArray, FloatArray, FloatArray]:
        a = surface.edges[:, 0]
        e = surface.edges[:, 1] - a
        return a, e, np.einsum("ek,ek->e", e, e)[None]

    return cast(tuple[FloatArray, FloatArray, FloatArray], surface.made("segments", make))


@functools.cache
def has_embree() -> bool:
    """Return True when rays can be cast with embreex (what trimesh's ray_pyembree needs too)."""
    try:
        import embreex.mesh_construction
        import embreex.rtcore_scene  # noqa: F401  # both, as trimesh's ray_pyembree
    except ImportError:
        return False
    return True


def intersect(surface: LinkSurface, points: FloatArray, directions: FloatArray) -> LineHits:
    """Intersect B lines with the surface: embree when installed (13x faster on a batch of
    300 lines, same hits), else the numpy Möller–Trumbore test."""
    if has_embree():
        return intersect_lines_embree(surface, points, directions)
    return intersect_lines(surface, points, directions)
