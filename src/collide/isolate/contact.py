"""Where and how hard: link wrench, line of action, contact point, contact force (IV-B, IV-C).

Frames. J_i is Pinocchio's frame Jacobian of link i's body frame in LOCAL_WORLD_ALIGNED: rows
[v_o; omega] of the frame origin o_i in world axes. Then tau = J_i^T F for the wrench
F = [f; m] with world-axis components and the moment taken about o_i, so eq. 61 gives f̂ and
m̂ about o_i directly, eq. 63 reads S^T(f) r = m with r = x_c - o_i in world axes, and the
contact Jacobian of a point x is J_c = J_v - S(x - o_i) J_omega (eq. 60). The wrench is then
reported in the link frame (LOCAL: rotated into link axes, moment about o_i) and in the world
frame (Pinocchio's WORLD convention: world axes, moment about the world origin).

Rank. J_i loses row rank structurally for i < 6 (7-DoF arm: J_i has only i non-zero columns)
and near singularities. Singular values below rank_tol * sigma_max count as zero; the wrenches
in the null space of J_i^T produce no joint torque and cannot be seen. Then the line of action
and the contact point are not computed (None), and the null space is described.

Everything is computed for a batch of samples at once, the kinematics too (isolate.kinematics:
numpy over the batch for chains of revolute and prismatic joints, else Pinocchio per sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np
import numpy.typing as npt

from collide.errors import ModelError
from collide.isolate.kinematics import frame_kinematics
from collide.isolate.meshes import GRID_SPACING_M, LinkSurface, intersect, link_surface, nearest_to_lines
from collide.isolate.search import SearchResult, surface_search
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class IsolationSettings:
    """Tolerances of isolation and identification, and the confidence rule's scales.

    rank_tol: singular values of a Jacobian below rank_tol * sigma_max count as zero.
    mu_noise_nm: noise level of mu per joint [Nm] (the Panda at rest: ~0.5 Nm offsets).
    pitch_scale_m: |f.m|/|f|^2 (the pitch of the estimated wrench: 0 for a pure force) at
        which the pure-force factor of the confidence falls to 1/e.
    miss_scale_m: miss distance at which the miss factor of the confidence falls to 1/e.
    max_miss_m: a line missing the mesh by more than this gives no contact point (None).
    min_force_n: below this |f̂| no line of action is computed.
    vs_frame: frame of the virtual wrist sensor (eq. 66); None: the last link's frame.
    grid_spacing_m: spacing of the surface points of the surface search (rank-deficient J_i).
    max_ambiguity_m: the surface search gives a contact point only when all surface points
        consistent with mu lie within this distance of the best one.
    """

    rank_tol: float = 1e-2
    mu_noise_nm: float = 0.5
    pitch_scale_m: float = 0.02
    miss_scale_m: float = 0.01
    max_miss_m: float = 0.05
    min_force_n: float = 1e-6
    vs_frame: str | None = None
    grid_spacing_m: float = GRID_SPACING_M  # its grids are cached with the surfaces (isolate.meshes)
    max_ambiguity_m: float = 0.02


@dataclass(frozen=True, eq=False)
class ContactEstimate:
    """Isolation and identification of one contact on link i_c at one instant.

    Vectors are float64 arrays; None where the quantity is unobservable or undefined.
    mu: (n,) the residual used, = tau_ext estimate (Section IV-C).
    wrench_link: (6,) [f; m] of eq. 61 in link axes, moment about the link origin [N, Nm].
    wrench_world: (6,) the same wrench in world axes, moment about the world origin.
    jacobian_rank, jacobian_singular_values: of J_i (6 x n, LOCAL_WORLD_ALIGNED).
    unobservable: text naming the null space of J_i^T, or None at full row rank.
    unobservable_basis_link: (6, k) orthonormal wrench directions [f; m] (link axes, moment
        about the link origin) that produce no joint torque, or None.
    pitch_m: f.m / |f|^2 of the estimated wrench: 0 for a pure force (eq. 62).
    line_point_world: (3,) point D of eq. 64 (nearest to the link origin on the line of action).
    line_direction_world: (3,) unit f̂.
    candidates: (A, B) world points where the line enters (push) and leaves (pull) the mesh.
    contact_point_world_m / contact_point_link_m: the push point A, or when the line misses by
        at most max_miss_m the nearest surface point; with tcp_frame the TCP origin.
    miss_distance_m: 0 when the line hits the mesh, else distance of the nearest surface point.
    nearest_surface_point_world: (3,) that nearest point when the line misses.
    force_world_n: (3,) F̂_ext of eq. 65 at the contact point (or the force part of the TCP
        wrench), world axes; None without a contact point.
    moment_world_nm: (3,) moment about the TCP (world axes), only with tcp_frame.
    fit_residual_nm: |mu - J_c^T F̂_ext|: the part of mu the identified contact leaves unexplained.
    wrench_virtual_sensor: (6,) F̂_vs of eq. 66 in the sensor frame's axes, moment about its
        origin; only when the contact is on the last link (a wrist sensor sees only what acts
        beyond it).
    confidence: 0..1 (see _confidence and docs/isolation.md), for the contact point.
    method: how the point was found: "line" (eqs. 63-64 and the mesh), "surface-search"
        (rank-deficient J_i: the pure-force points of the surface that explain mu), "tcp", or
        "none".
    ambiguity_m: surface search only: how far the surface points consistent with mu spread
        from the best one (0: unique). Above max_ambiguity_m no point or force is given, and
        candidates holds up to 5 points spread over the consistent set.
    force_range_n: surface search only: (min, max) |f| over the consistent points [N].
    """

    link_index: int
    link: str
    mu: FloatArray
    wrench_link: FloatArray | None
    wrench_world: FloatArray | None
    jacobian_rank: int
    jacobian_singular_values: FloatArray
    unobservable: str | None
    unobservable_basis_link: FloatArray | None
    pitch_m: float | None
    line_point_world: FloatArray | None
    line_direction_world: FloatArray | None
    candidates: tuple[FloatArray, ...]
    contact_point_world_m: FloatArray | None
    contact_point_link_m: FloatArray | None
    miss_distance_m: float | None
    nearest_surface_point_world: FloatArray | None
    confidence: float
    force_world_n: FloatArray | None
    moment_world_nm: FloatArray | None = None
    fit_residual_nm: float | None = None
    tcp_frame: str | None = None
    virtual_sensor_frame: str | None = None
    wrench_virtual_sensor: FloatArray | None = None
    method: str = "line"
    ambiguity_m: float | None = None
    force_range_n: tuple[float, float] | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def force_magnitude_n(self) -> float | None:
        return None if self.force_world_n is None else float(np.linalg.norm(self.force_world_n))

    def as_dict(self) -> dict[str, object]:
        """JSON-ready dict: arrays as lists, NaN and missing values as None."""
        out: dict[str, object] = {}
        for f in fields(self):
            out[f.name] = _jsonable(getattr(self, f.name))
        out["force_magnitude_n"] = self.force_magnitude_n
        return out


def _jsonable(value: object) -> object:
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()] if value.ndim else _jsonable(value.item())
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


@dataclass(frozen=True, eq=False)
class _Batch:
    """Per-sample results for B samples (arrays with leading dimension B); NaN where undefined."""

    rank: IntArray  # (B,)
    sv: FloatArray  # (B, m) singular values of J_i
    u: FloatArray  # (B, 6, 6) left singular vectors of J_i (wrench space, LWA)
    wrench_lwa: FloatArray  # (B, 6) eq. 61, world axes, moment about o_i
    origin: FloatArray  # (B, 3) link frame origin o_i
    rotation: FloatArray  # (B, 3, 3) link frame orientation
    pitch: FloatArray  # (B,)
    line_point: FloatArray  # (B, 3) world
    line_dir: FloatArray  # (B, 3) world
    point_a: FloatArray  # (B, 3) push candidate
    point_b: FloatArray  # (B, 3) pull candidate
    nearest: FloatArray  # (B, 3)
    miss: FloatArray  # (B,)
    contact: FloatArray  # (B, 3) world
    force: FloatArray  # (B, 3) world
    moment: FloatArray  # (B, 3) world, TCP only
    fit_residual: FloatArray  # (B,)
    confidence: FloatArray  # (B,)
    vs_wrench: FloatArray  # (B, 6)
    jc_rank: IntArray  # (B,) rank of the contact Jacobian used in eq. 65
    searched: npt.NDArray[np.bool_]  # (B,) surface search used
    ambiguity: FloatArray  # (B,)
    force_range: FloatArray  # (B, 2)
    spread_points: FloatArray  # (B, K, 3) points over the consistent set (NaN padded)
    no_mesh: str | None  # why there is no surface, if so
    jacobian: FloatArray  # (B, 6, n) J_i, LOCAL_WORLD_ALIGNED
    wants_surface: npt.NDArray[np.bool_]  # (B,) the sample needed the link's surface (a line, or the search)

    def rows(self, sl: slice) -> _Batch:
        """The samples sl of the batch, as their own batch would give them: no_mesh only when one of
        them needed the surface (the estimates are per sample)."""
        cut = {f.name: v[sl] for f in fields(self) if isinstance(v := getattr(self, f.name), np.ndarray)}
        return replace(self, **cut, no_mesh=self.no_mesh if self.wants_surface[sl].any() else None)


def _pinv_transpose(J: FloatArray, rank_tol: float) -> tuple[FloatArray, IntArray, FloatArray, FloatArray]:
    """(J^T)# for a batch J (B, m, n) by SVD with a relative tolerance.

    Returns (pinv (B, m, n) such that F = pinv @ mu, rank (B,), singular values (B, k),
    U (B, m, m)).
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=True)  # J = U diag(s) Vt
    smax = s[:, :1]
    keep = s > rank_tol * np.maximum(smax, 1e-300)
    inv_s = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)  # (B, k)
    k = s.shape[1]
    # J^T = V diag(s) U^T, so (J^T)# = U diag(1/s) V^T, restricted to the kept values.
    pinv = np.einsum("bik,bk,bkj->bij", U[:, :, :k], inv_s, Vt[:, :k, :])
    return pinv, keep.sum(axis=1).astype(np.int64), s, U


def contact_jacobian(J: FloatArray, r: FloatArray) -> FloatArray:
    """J_c = J_v - S(r) J_omega (eq. 60) of the point x = o_i + r, from J_i = [J_v; J_omega].

    J: (..., 6, n) LOCAL_WORLD_ALIGNED; r: (..., 3) world axes; the leading dimensions
    broadcast. Returns (..., 3, n). S(r) J_omega is taken column by column, r x J_omega[:, k],
    with np.cross's operations (row i: r_u w_v - r_v w_u, (i, u, v) cyclic) but written straight
    into J_c's rows, without np.cross's (..., n, 3) temporaries and the transposed copy.
    """
    shape = np.broadcast_shapes(J.shape[:-2], r.shape[:-1]) + (3, J.shape[-1])
    jc: FloatArray = np.empty(shape)
    tmp = np.empty(shape[:-2] + shape[-1:])
    for i in range(3):
        u, v = (i + 1) % 3, (i + 2) % 3
        row = jc[..., i, :]
        np.multiply(r[..., u, None], J[..., 3 + v, :], out=row)
        np.multiply(r[..., v, None], J[..., 3 + u, :], out=tmp)
        row -= tmp
        np.subtract(J[..., i, :], row, out=row)
    return jc


def _frame_id(robot: RobotModel, name: str, what: str) -> int:
    if not robot.model.existFrame(name):
        names = [f.name for f in robot.model.frames]
        raise ModelError(f"{what} frame '{name}' not in robot '{robot.name}' (frames: {', '.join(names)})")
    return int(robot.model.getFrameId(name))


@dataclass(frozen=True, eq=False)
class _Frames:
    """Frame ids of one estimate and the kinematics of every sample (Pinocchio, LOCAL_WORLD_ALIGNED)."""

    link: int  # link i_c's body frame
    joint: int  # its parent joint (the mesh's frame)
    sensor: int  # the virtual wrist sensor's frame (eq. 66); in jac and pose only for the last link
    tcp: int | None  # the TCP frame of a task contact, or None
    jac: dict[int, FloatArray]  # frame id -> (B, 6, n)
    pose: dict[int, FloatArray]  # frame id -> (B, 4, 4)
    joint_pose: FloatArray  # (B, 4, 4) of the parent joint


def _frames(
    robot: RobotModel, q: FloatArray, link_index: int, tcp_frame: str | None, settings: IsolationSettings
) -> _Frames:
    """The frames of link i_c, the virtual sensor and the TCP, and their kinematics at every q (B, n)."""
    fid = robot.link_frame_id(link_index)
    joint_id = int(robot.model.frames[fid].parentJoint)
    vs_id = _frame_id(robot, settings.vs_frame or robot.link_frames[-1], "virtual sensor")
    tcp_id = _frame_id(robot, tcp_frame, "TCP") if tcp_frame is not None else None
    # the virtual sensor's kinematics only where eq. 66 is evaluated (contacts on the last link)
    vs = [vs_id] if link_index == robot.n else []
    ids = list(dict.fromkeys([fid, *vs] + ([tcp_id] if tcp_id is not None else [])))
    # All Jacobians world-aligned; the virtual sensor's wrench is rotated into its axes later.
    jac, pose, joint_pose = frame_kinematics(robot, q, ids, joint_id)
    return _Frames(fid, joint_id, vs_id, tcp_id, jac, pose, joint_pose)


@dataclass(frozen=True, eq=False)
class _LinkWrench:
    """eqs. 61, 62, 64 for B samples: the wrench on link i_c and its line of action."""

    pinv: FloatArray  # (B, 6, n) (J_i^T)#
    rank: IntArray  # (B,)
    sv: FloatArray  # (B, k) singular values of J_i
    u: FloatArray  # (B, 6, 6) left singular vectors (wrench space)
    wrench: FloatArray  # (B, 6) world axes, moment about o_i
    fnorm: FloatArray  # (B,) |f̂|
    full: npt.NDArray[np.bool_]  # (B,) J_i of full row rank
    has_line: npt.NDArray[np.bool_]  # (B,) full rank and |f̂| > min_force_n
    u_dir: FloatArray  # (B, 3) f̂ / |f̂| (0 where f̂ = 0)
    line_point: FloatArray  # (B, 3) D of eq. 64, NaN without a line
    line_dir: FloatArray  # (B, 3) NaN without a line
    pitch: FloatArray  # (B,) f.m / |f|^2, NaN without a line


def _link_wrench(J: FloatArray, origin: FloatArray, mu: FloatArray, settings: IsolationSettings) -> _LinkWrench:
    """F̂_i = (J_i^T)# mu (eq. 61), its pitch (eq. 62) and the line of action through D (eq. 64)."""
    pinv, rank, sv, U = _pinv_transpose(J, settings.rank_tol)
    wrench = np.einsum("bij,bj->bi", pinv, mu)  # world axes, moment about o_i
    f, m = wrench[:, :3], wrench[:, 3:]
    fnorm = np.linalg.norm(f, axis=1)
    full = rank >= 6
    has_line = full & (fnorm > settings.min_force_n)
    safe = np.where(fnorm > 0, fnorm, 1.0)
    u_dir = f / safe[:, None]
    pitch = np.einsum("bk,bk->b", f, m) / safe**2  # 0 for a pure force (eq. 62)
    # eq. 64: r_d = (S^T(f))# m = f x m / |f|^2 (the pseudoinverse of S^T(f) in closed form).
    r_d = np.cross(f, m) / (safe**2)[:, None]
    return _LinkWrench(
        pinv=pinv,
        rank=rank,
        sv=sv,
        u=U,
        wrench=wrench,
        fnorm=fnorm,
        full=full,
        has_line=has_line,
        u_dir=u_dir,
        line_point=np.where(has_line[:, None], origin + r_d, np.nan),
        line_dir=np.where(has_line[:, None], u_dir, np.nan),
        pitch=np.where(has_line, pitch, np.nan),
    )


@dataclass(frozen=True, eq=False)
class _LinePoints:
    """Where the lines of action meet the link's mesh (eq. 64 and the surface), B samples, NaN where none."""

    point_a: FloatArray  # (B, 3) push candidate: the line enters the surface
    point_b: FloatArray  # (B, 3) pull candidate: the line leaves it
    nearest: FloatArray  # (B, 3) nearest surface point of a line that misses
    miss: FloatArray  # (B,) 0 on a hit, else that distance
    contact: FloatArray  # (B, 3) A, or the nearest point within max_miss_m

    @staticmethod
    def empty(B: int) -> _LinePoints:
        nan3 = np.full((B, 3), np.nan)
        return _LinePoints(nan3.copy(), nan3.copy(), nan3.copy(), np.full(B, np.nan), nan3.copy())


def _line_points(
    surface: LinkSurface, joint_pose: FloatArray, lw: _LinkWrench, settings: IsolationSettings
) -> _LinePoints:
    """Intersect each line of action with the link's mesh: the contact point candidates (IV-B)."""
    out = _LinePoints.empty(joint_pose.shape[0])
    idx = np.flatnonzero(lw.has_line)
    Rj = joint_pose[idx, :3, :3]
    pj = joint_pose[idx, :3, 3]
    # Lines into the surface's (joint) frame.
    p_loc = np.einsum("bji,bj->bi", Rj, lw.line_point[idx] - pj)
    d_loc = np.einsum("bji,bj->bi", Rj, lw.u_dir[idx])
    hits = intersect(surface, p_loc, d_loc)
    hit = hits.count > 0
    # A: the first point along f where the line enters the surface (d . n < 0): a force
    # pushing there points into the link. B: the last point (leaves): pulling.
    entering = np.where(np.isfinite(hits.t) & (hits.normal_dot < 0), hits.t, np.inf)
    t_a = np.min(entering, axis=1)
    t_first = np.nanmin(np.where(np.isfinite(hits.t), hits.t, np.inf), axis=1)
    t_a = np.where(np.isfinite(t_a), t_a, t_first)
    t_b = np.max(np.where(np.isfinite(hits.t), hits.t, -np.inf), axis=1)
    for arr, tt in ((out.point_a, t_a), (out.point_b, t_b)):
        vals = lw.line_point[idx] + tt[:, None] * lw.u_dir[idx]
        arr[idx[hit]] = vals[hit]
    out.miss[idx[hit]] = 0.0
    out.contact[idx[hit]] = out.point_a[idx[hit]]
    if np.any(~hit):
        jm = np.flatnonzero(~hit)
        sp, _, dist = nearest_to_lines(surface, p_loc[jm], d_loc[jm])
        sp_world = np.einsum("bij,bj->bi", Rj[jm], sp) + pj[jm]
        out.nearest[idx[jm]] = sp_world
        out.miss[idx[jm]] = dist
        close = dist <= settings.max_miss_m
        out.contact[idx[jm[close]]] = sp_world[close]
    return out


def _point_force(
    J: FloatArray, origin: FloatArray, contact: FloatArray, mu: FloatArray, rank_tol: float
) -> tuple[FloatArray, FloatArray, IntArray]:
    """eq. 65 at each contact point: F̂ = (J_c^T)# mu, J_c = J_v - S(x_c - o_i) J_omega (eq. 60).

    Returns (force (B, 3) world axes, fit residual |mu - J_c^T F̂| (B,), rank of J_c (B,)), NaN / 0
    where there is no point.
    """
    B = contact.shape[0]
    force, fit, jc_rank = np.full((B, 3), np.nan), np.full(B, np.nan), np.zeros(B, dtype=np.int64)
    ok = np.all(np.isfinite(contact), axis=1)
    if np.any(ok):
        Jc = contact_jacobian(J[ok], contact[ok] - origin[ok])
        pinv_c, rk, _, _ = _pinv_transpose(Jc, rank_tol)
        fc = np.einsum("bij,bj->bi", pinv_c, mu[ok])
        force[ok] = fc
        jc_rank[ok] = rk
        fit[ok] = np.linalg.norm(mu[ok] - np.einsum("bji,bj->bi", Jc, fc), axis=1)
    return force, fit, jc_rank


def _tcp_wrench(Jt: FloatArray, mu: FloatArray, rank_tol: float) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """The task wrench at the TCP (IV-C, 1): (J_TCP^T)# mu; (force, moment, fit residual, rank of J_TCP)."""
    B = mu.shape[0]
    pinv_t, jc_rank, _, _ = _pinv_transpose(Jt, rank_tol)
    w_t = np.einsum("bij,bj->bi", pinv_t, mu)
    ok = jc_rank >= 6
    force, moment = np.full((B, 3), np.nan), np.full((B, 3), np.nan)
    force[ok], moment[ok] = w_t[ok, :3], w_t[ok, 3:]
    fit = np.linalg.norm(mu - np.einsum("bji,bj->bi", Jt, w_t), axis=1)
    return force, moment, fit, jc_rank


def _virtual_sensor(Jvs: FloatArray, pose_vs: FloatArray, mu: FloatArray, rank_tol: float) -> FloatArray:
    """eq. 66: the wrench a wrist sensor would read, in its own axes (moment about its origin), (B, 6)."""
    pinv_v, rk_v, _, _ = _pinv_transpose(Jvs, rank_tol)
    w_v = np.einsum("bij,bj->bi", pinv_v, mu)
    Rv = pose_vs[:, :3, :3]
    local = np.concatenate([np.einsum("bji,bj->bi", Rv, w_v[:, :3]), np.einsum("bji,bj->bi", Rv, w_v[:, 3:])], axis=1)
    out = np.full((mu.shape[0], 6), np.nan)
    out[rk_v >= 6] = local[rk_v >= 6]
    return out


def _surface(robot: RobotModel, link_index: int) -> tuple[LinkSurface | None, str | None]:
    """The link's collision surface, or None with the reason (no mesh: the wrench and its force still hold)."""
    try:
        return link_surface(robot, link_index), None
    except ModelError as err:
        return None, str(err)


def _estimate_batch(
    robot: RobotModel,
    q: FloatArray,
    mu: FloatArray,
    link_index: int,
    tcp_frame: str | None,
    settings: IsolationSettings,
    search_surface: bool = True,
) -> _Batch:
    """Isolation and identification of a contact on link i_c for B samples at once (Sections IV-B, IV-C).

    q, mu: (B, n) joint positions and residual (the tau_ext estimate). The steps, by equation:
    the wrench on link i_c, F̂_i = (J_i^T)# mu (eq. 61), its pitch (eq. 62) and line of action
    (eq. 64) where J_i has full row rank (_link_wrench); the line's entry point into the link's
    mesh as the contact point (_line_points); the contact force at that point by eq. 65 with
    J_c of eq. 60 (_point_force), or with tcp_frame the TCP wrench (_tcp_wrench); the virtual
    wrist sensor's wrench when i_c is the last link (eq. 66, _virtual_sensor); the confidence
    (_confidence); and, where J_i lacks rank and search_surface, the surface points whose pure
    force explains mu (isolate.search). Samples with NaN in q or mu (gaps in a log) give NaN
    results and confidence 0, not an SVD failure.
    """
    B = q.shape[0]
    valid = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(mu), axis=1)
    if not np.all(valid):
        q = np.where(valid[:, None], q, 0.0)
        mu = np.where(valid[:, None], mu, 0.0)
    fr = _frames(robot, q, link_index, tcp_frame, settings)
    J = fr.jac[fr.link]
    origin = fr.pose[fr.link][:, :3, 3]
    rotation = fr.pose[fr.link][:, :3, :3]
    lw = _link_wrench(J, origin, mu, settings)

    surface: LinkSurface | None = None
    no_mesh: str | None = None
    if fr.tcp is None and np.any(lw.has_line):
        surface, no_mesh = _surface(robot, link_index)
    pts = _line_points(surface, fr.joint_pose, lw, settings) if surface is not None else _LinePoints.empty(B)
    contact = pts.contact
    moment = np.full((B, 3), np.nan)
    if fr.tcp is not None:
        force, moment, fit, jc_rank = _tcp_wrench(fr.jac[fr.tcp], mu, settings.rank_tol)
        contact = fr.pose[fr.tcp][:, :3, 3].copy()
    else:
        force, fit, jc_rank = _point_force(J, origin, contact, mu, settings.rank_tol)
        # A line missing the surface by more than max_miss_m contradicts "a pure force on link
        # i_c": the force of eq. 61 is then not trusted either (force None). Without a mesh
        # there is no such evidence, and the force of eq. 61 is the contact force.
        if no_mesh is not None:
            force[lw.has_line] = lw.wrench[lw.has_line, :3]

    vs_wrench = np.full((B, 6), np.nan)
    if link_index == robot.n:
        vs_wrench = _virtual_sensor(fr.jac[fr.sensor], fr.pose[fr.sensor], mu, settings.rank_tol)

    miss = pts.miss
    confidence = _confidence(
        settings, J, lw.pinv, lw.rank, lw.fnorm, lw.pitch, miss, contact, fit, mu,
        tcp=fr.tcp is not None, jc_rank=jc_rank,
    )  # fmt: skip

    # Rank-deficient J_i: search the surface for pure-force points that explain mu.
    n_cols = int(np.sum(np.linalg.norm(J[0], axis=0) > 1e-12)) if B else 0
    search = SearchResult.empty(B)
    todo = np.flatnonzero(~lw.full & (np.linalg.norm(mu, axis=1) > 0))
    wants_search = search_surface and fr.tcp is None and n_cols > 3 and todo.size > 0
    wants_surface = lw.has_line.copy() if fr.tcp is None else np.zeros(B, dtype=bool)  # per sample: see _Batch.rows
    if wants_search:
        wants_surface[todo] = True
    if wants_search and surface is None and no_mesh is None:
        surface, no_mesh = _surface(robot, link_index)
    if wants_search and surface is not None:
        grid = surface.grid(settings.grid_spacing_m)
        search = surface_search(
            grid, J, origin, fr.joint_pose, mu, todo, n_cols, settings.mu_noise_nm, settings.miss_scale_m
        )
        ok = search.searched & (search.ambiguity <= settings.max_ambiguity_m)
        contact[ok] = search.best[ok]
        force[ok] = search.force[ok]
        miss[ok] = 0.0
        fit[ok] = search.residual[ok]
        confidence[ok] = search.confidence[ok]
    wrench, line_point, line_dir, pitch = lw.wrench, lw.line_point, lw.line_dir, lw.pitch
    if not np.all(valid):
        bad = ~valid
        for arr in (wrench, line_point, line_dir, pts.point_a, pts.point_b, pts.nearest, contact, force, moment):
            arr[bad] = np.nan
        vs_wrench[bad] = np.nan
        pitch[bad] = miss[bad] = fit[bad] = np.nan
        confidence[bad] = 0.0
    return _Batch(
        rank=lw.rank,
        sv=lw.sv,
        u=lw.u,
        wrench_lwa=wrench,
        origin=origin,
        rotation=rotation,
        pitch=pitch,
        line_point=line_point,
        line_dir=line_dir,
        point_a=pts.point_a,
        point_b=pts.point_b,
        nearest=pts.nearest,
        miss=miss,
        contact=contact,
        force=force,
        moment=moment,
        fit_residual=fit,
        confidence=confidence,
        vs_wrench=vs_wrench,
        jc_rank=jc_rank,
        searched=search.searched,
        ambiguity=search.ambiguity,
        force_range=search.force_range,
        spread_points=search.points,
        no_mesh=no_mesh,
        jacobian=J,
        wants_surface=wants_surface,
    )


@dataclass(frozen=True, eq=False)
class _Series:
    """What an event reports per sample (isolate.event): _estimate_batch's force, contact point and
    confidence, with the link's frame and J_i for the lag-compensated peak; B samples."""

    force: FloatArray  # (B, 3) world, NaN where none
    contact: FloatArray  # (B, 3) world, NaN where none
    confidence: FloatArray  # (B,)
    rotation: FloatArray | None  # (B, 3, 3) link frame orientation; None: not asked for (_estimate_series)
    jacobian: FloatArray | None  # (B, 6, n) J_i, LOCAL_WORLD_ALIGNED; None with rotation

    def rows(self, sl: slice) -> _Series:
        cut = None if self.rotation is None or self.jacobian is None else (self.rotation[sl], self.jacobian[sl])
        return _Series(self.force[sl], self.contact[sl], self.confidence[sl], *(cut or (None, None)))


def _estimate_series(
    robot: RobotModel,
    q: FloatArray,
    mu: FloatArray,
    link_index: int,
    tcp_frame: str | None,
    settings: IsolationSettings,
    frames: bool = True,
) -> _Series:
    """_estimate_batch's force, contact point and confidence per sample, without the surface search.

    J_i has a non-zero column only for each joint that supports link i (Rank, module docstring):
    with fewer than 6 of them its rank is below 6 at every q, so there is no line of action (eq.
    64) and _estimate_batch gives no point, no force and confidence 0 at every sample. Those are
    given here without the SVDs of eq. 61 (on the bench log's link-5 events, 70 ms of CPU), and
    without the kinematics unless frames (the link's frame and J_i: the lag-compensated peak
    needs them where the settled estimate has a point).
    """
    fid = robot.link_frame_id(link_index)
    supports = list(robot.model.supports[int(robot.model.frames[fid].parentJoint)])[1:]
    if tcp_frame is not None or sum(int(robot.model.joints[j].nv) for j in supports) >= 6:
        b = _estimate_batch(robot, q, mu, link_index, tcp_frame, settings, search_surface=False)
        return _Series(b.force, b.contact, b.confidence, b.rotation, b.jacobian)
    B = q.shape[0]
    nan3 = np.full((B, 3), np.nan)
    if not frames:
        return _Series(nan3, nan3.copy(), np.zeros(B), None, None)
    valid = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(mu), axis=1)
    fr = _frames(robot, np.where(valid[:, None], q, 0.0), link_index, tcp_frame, settings)  # as _estimate_batch's
    return _Series(nan3, nan3.copy(), np.zeros(B), fr.pose[fr.link][:, :3, :3], fr.jac[fr.link])


def _confidence(
    settings: IsolationSettings,
    J: FloatArray,
    pinv: FloatArray,
    rank: IntArray,
    fnorm: FloatArray,
    pitch: FloatArray,
    miss: FloatArray,
    contact: FloatArray,
    fit: FloatArray,
    mu: FloatArray,
    *,
    tcp: bool,
    jc_rank: IntArray,
) -> FloatArray:
    """Confidence of the contact point and force, 0..1: a product of factors.

    rank:  0 unless J_i has full row rank (6), then 1.
    snr:   1 - f_noise/|f̂|, f_noise = mu_noise * ||force rows of (J_i^T)#||_2: the force the
           noise level of mu can fake in the worst direction.
    pure:  exp(-|pitch| / pitch_scale): a pure force (eq. 62) has zero pitch.
    miss:  exp(-miss / miss_scale): 1 when the line hits the mesh.
    With tcp_frame, rank and snr use J_TCP and the pure/miss factors are replaced by
    exp(-fit/(3 mu_noise)) (how well the TCP wrench explains mu).
    """
    if tcp:
        c_rank = (jc_rank >= 6).astype(np.float64)
        c_fit = np.exp(-np.nan_to_num(fit, nan=np.inf) / (3.0 * settings.mu_noise_nm))
        return c_rank * c_fit
    conf: FloatArray = np.zeros(rank.shape[0])  # rank < 6: 0 whatever the other factors
    full = np.flatnonzero(rank >= 6)
    if full.size == 0:  # a link below 6 on a 7-DoF arm: no ord-2 norms to take
        return conf
    f_noise = settings.mu_noise_nm * np.linalg.norm(pinv[full, :3, :], ord=2, axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        c_snr = np.clip(1.0 - f_noise / fnorm[full], 0.0, 1.0)
    c_pure = np.exp(-np.abs(np.nan_to_num(pitch[full], nan=np.inf)) / settings.pitch_scale_m)
    c_miss = np.exp(-np.nan_to_num(miss[full], nan=np.inf) / settings.miss_scale_m)
    c_point = np.all(np.isfinite(contact[full]), axis=1).astype(np.float64)
    conf[full] = np.nan_to_num(c_snr * c_pure * c_miss * c_point, nan=0.0)
    return conf


def _describe_null(basis_link: FloatArray, link: str) -> str:
    """Describe the null space of J_i^T (6, k) in words, link axes."""
    parts = []
    for col in basis_link.T:
        fpart, mpart = col[:3], col[3:]
        fn, mn = float(np.linalg.norm(fpart)), float(np.linalg.norm(mpart))
        if mn < 1e-3 * max(fn, 1e-300):
            parts.append(f"force along ({fpart[0] / fn:+.2f}, {fpart[1] / fn:+.2f}, {fpart[2] / fn:+.2f})")
        elif fn < 1e-3 * max(mn, 1e-300):
            parts.append(f"moment about ({mpart[0] / mn:+.2f}, {mpart[1] / mn:+.2f}, {mpart[2] / mn:+.2f})")
        else:
            parts.append(
                f"wrench f=({fpart[0]:+.2f}, {fpart[1]:+.2f}, {fpart[2]:+.2f}) "
                f"m=({mpart[0]:+.2f}, {mpart[1]:+.2f}, {mpart[2]:+.2f})"
            )
    k = basis_link.shape[1]
    return (
        f"{k} of 6 wrench directions on {link} produce no joint torque (null space of J^T, "
        f"{link} axes, moment about its origin, N and Nm per unit): " + "; ".join(parts)
    )


def _check_inputs(robot: RobotModel, q: FloatArray, mu: FloatArray, link_index: int) -> None:
    if q.shape != mu.shape or q.ndim != 2 or q.shape[1] != robot.n:
        raise ModelError(f"q {q.shape} and mu {mu.shape} must both be (N, {robot.n}) for robot '{robot.name}'")
    if not 1 <= link_index <= robot.n:
        raise ModelError(f"link index {link_index} outside 1..{robot.n}; pass the isolated link i_c")


def _contact_from_batch(
    robot: RobotModel,
    b: _Batch,
    k: int,
    mu: FloatArray,
    link_index: int,
    tcp_frame: str | None,
    settings: IsolationSettings,
) -> ContactEstimate:
    link = robot.link_frames[link_index - 1]
    notes: list[str] = []
    R, o = b.rotation[k], b.origin[k]
    w = b.wrench_lwa[k]
    rank = int(b.rank[k])
    full = rank >= 6
    wrench_link = np.concatenate([R.T @ w[:3], R.T @ w[3:]])
    wrench_world = np.concatenate([w[:3], w[3:] + np.cross(o, w[:3])])
    unobservable = None
    basis_link = None
    method = "tcp" if tcp_frame is not None else ("line" if full else "none")
    candidates = tuple(p.copy() for p in (b.point_a[k], b.point_b[k]) if np.all(np.isfinite(p)))
    ambiguity = force_range = None
    if not full:
        basis = b.u[k][:, rank:]  # null space of J_i^T in LWA wrench coordinates
        basis_link = np.concatenate([R.T @ basis[:3], R.T @ basis[3:]], axis=0)
        unobservable = _describe_null(basis_link, link)
        notes.append(
            f"J of {link} has rank {rank} < 6: the wrench shown is its observable part only "
            "(minimum norm); no line of action"
        )
        if tcp_frame is None and b.searched[k]:
            ambiguity = float(b.ambiguity[k])
            force_range = (float(b.force_range[k, 0]), float(b.force_range[k, 1]))
            candidates = tuple(p.copy() for p in b.spread_points[k] if np.all(np.isfinite(p)))
            if ambiguity <= settings.max_ambiguity_m:
                method = "surface-search"
                notes.append(
                    f"contact point from the surface search: the pure-force points of {link} "
                    f"that explain mu lie within {ambiguity * 1e3:.0f} mm"
                )
            else:
                notes.append(
                    f"pure-force contact points that explain mu spread over {ambiguity * 1e2:.0f} cm "
                    f"of {link}'s surface (candidates): ambiguous, no contact point; "
                    f"|f| between {force_range[0]:.1f} and {force_range[1]:.1f} N"
                )
        elif tcp_frame is None:
            notes.append("too few joints react to locate a point (needs link index >= 4)")

    def vec(a: FloatArray) -> FloatArray | None:
        return a.copy() if np.all(np.isfinite(a)) else None

    contact = vec(b.contact[k])
    miss = float(b.miss[k]) if np.isfinite(b.miss[k]) else None
    if tcp_frame is None and full:
        if miss is not None and miss > 0:
            if contact is None:
                notes.append(
                    f"line of action misses {link}'s mesh by {miss * 1e3:.1f} mm "
                    f"(> {settings.max_miss_m * 1e3:.0f} mm): not a pure force on {link}; the "
                    "contact may be on a more proximal link, carry a moment, or be several; "
                    "no contact point or force"
                )
            else:
                notes.append(
                    f"line of action misses {link}'s mesh by {miss * 1e3:.1f} mm: "
                    "contact point is the nearest surface point"
                )
        if np.isfinite(b.pitch[k]) and abs(b.pitch[k]) > settings.pitch_scale_m:
            notes.append(
                f"wrench is not a pure force (pitch {b.pitch[k] * 1e3:.0f} mm): contact moments or a second contact"
            )
    if tcp_frame is not None:
        tcp_joint = int(robot.model.frames[robot.model.getFrameId(tcp_frame)].parentJoint)
        if link_index != tcp_joint:
            notes.append(
                f"isolated link {link_index} is not the TCP's link (joint {tcp_joint}): "
                "the TCP wrench may not explain mu"
            )
        if int(b.jc_rank[k]) < 6:
            notes.append(f"J of TCP frame {tcp_frame} has rank {int(b.jc_rank[k])} < 6: no TCP wrench")
    if b.no_mesh is not None and tcp_frame is None:
        notes.append(f"no contact point: {b.no_mesh}")
    contact_link = None if contact is None else R.T @ (contact - o)
    force = vec(b.force[k])
    vs_name = settings.vs_frame or robot.link_frames[-1]
    return ContactEstimate(
        link_index=link_index,
        link=link,
        mu=mu.copy(),
        wrench_link=wrench_link,
        wrench_world=wrench_world if full else None,
        jacobian_rank=rank,
        jacobian_singular_values=b.sv[k].copy(),
        unobservable=unobservable,
        unobservable_basis_link=basis_link,
        pitch_m=float(b.pitch[k]) if np.isfinite(b.pitch[k]) else None,
        line_point_world=vec(b.line_point[k]),
        line_direction_world=vec(b.line_dir[k]),
        candidates=candidates,
        contact_point_world_m=contact,
        contact_point_link_m=contact_link,
        miss_distance_m=miss,
        nearest_surface_point_world=vec(b.nearest[k]),
        confidence=float(b.confidence[k]),
        force_world_n=force,
        moment_world_nm=vec(b.moment[k]) if tcp_frame is not None else None,
        fit_residual_nm=float(b.fit_residual[k]) if np.isfinite(b.fit_residual[k]) else None,
        tcp_frame=tcp_frame,
        virtual_sensor_frame=vs_name,
        wrench_virtual_sensor=vec(b.vs_wrench[k]),
        method=method if (contact is not None or method == "none") else "none",
        ambiguity_m=ambiguity,
        force_range_n=force_range,
        notes=tuple(notes),
    )


def estimate_contact(
    robot: RobotModel,
    q: FloatArray,
    mu: FloatArray,
    link_index: int,
    tcp_frame: str | None = None,
    settings: IsolationSettings | None = None,
) -> ContactEstimate:
    """Isolate and identify one contact from the settled residual mu at configuration q.

    Args:
        robot: the model, with collision meshes for contact points.
        q: (n,) joint positions [rad].
        mu: (n,) the residual, an estimate of tau_ext [Nm] (survey sign, eq. 5).
        link_index: isolated link i_c, 1-based (eq. 58).
        tcp_frame: a frame name for task contacts: J_c = J_TCP, full 6-D wrench (IV-C, 1).
        settings: tolerances and the confidence rule's scales.

    Raises:
        ModelError: shapes do not match the robot, unknown frame, or no collision geometry.
    """
    settings = settings or IsolationSettings()
    q2 = np.atleast_2d(np.asarray(q, dtype=np.float64))
    mu2 = np.atleast_2d(np.asarray(mu, dtype=np.float64))
    _check_inputs(robot, q2, mu2, link_index)
    b = _estimate_batch(robot, q2[:1], mu2[:1], link_index, tcp_frame, settings)
    return _contact_from_batch(robot, b, 0, mu2[0], link_index, tcp_frame, settings)
