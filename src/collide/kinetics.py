"""p = M(q) dq, g(q) and C^T(q, dq) dq of a fixed-base chain for N samples in one recursive pass.

The momentum observer needs p (eq. 9) and beta = g - C^T dq (eq. 43). With Mdot = C + C^T
(eq. 2) and Lagrange's equations (C dq = Mdot dq - dT/dq, T = 1/2 dq^T M dq), C^T dq = dT/dq:
the gradient of the kinetic energy in q. In world-frame spatial vectors (Plücker coordinates at
the world origin; joint i with motion subspace S_i, body velocity V_i = V_parent + S_i dq_i, body
momentum h_b = I_b V_b, subtree momentum H_i = sum of h_b over the bodies carried by joint i):

    p_i        = S_i . H_i
    g_i        = S_i . F_i,          F_i = sum of I_b (0, -g0) (the gravity wrenches, NE(q, 0, 0))
    (C^T dq)_i = -S_i . (V_i x* H_i)  (x*: the spatial cross product on forces)

The last line is dT/dq_i = sum_b [h_b . dV_b/dq_i + 1/2 V_b . (dI_b/dq_i) V_b] with
dS_j/dq_i = S_i x S_j and dI_b/dq_i = S_i x* I_b - I_b S_i x for the bodies b that joint i
moves. One forward pass (poses, velocities, momenta) and one backward pass (subtree sums): O(n)
per sample and exact (no finite difference, round-off only), where the RNEA route of
Section III-F takes three Newton-Euler calls and a directional derivative of M. Vectorised over
the samples with numpy, in blocks that stay in cache. Joints: revolute and prismatic, about any
axis (other joint types: supported() is False and the caller takes the RNEA route).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]

BLOCK = 2048  # samples per pass: the (3, BLOCK) temporaries (48 kB) stay in the CPU caches and below
# malloc's mmap threshold (at 4096, 96 kB, they were mapped and unmapped again: 2-10x the page faults)
_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": -1}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2, "JointModelPrismaticUnaligned": -1}


@dataclass(frozen=True)
class _Joint:
    """The constants of joint i: parent, velocity index, placement, axis, body inertia."""

    parent: int
    iv: int
    revolute: bool
    coord: int  # 0/1/2: the axis is the joint frame's x/y/z; -1: any axis
    axis: FloatArray  # (3,) unit axis in the joint frame
    rot: FloatArray  # (3, 3) placement in the parent joint's frame
    trans: FloatArray  # (3,)
    mass: float
    lever: FloatArray  # (3,) centre of mass in the joint frame
    inertia: FloatArray  # (3, 3) rotational inertia about the centre of mass, joint frame


def supported(model: pin.Model) -> bool:
    """True when every joint is a one-DoF revolute or prismatic joint (what this pass handles)."""
    names = [model.joints[i].shortname() for i in range(1, model.njoints)]
    return model.njoints > 1 and all(n in _REVOLUTE or n in _PRISMATIC for n in names) and model.nq == model.nv


def _joints(model: pin.Model) -> list[_Joint]:
    out = []
    for i in range(1, model.njoints):
        jm = model.joints[i]
        name = jm.shortname()
        revolute = name in _REVOLUTE
        coord = _REVOLUTE[name] if revolute else _PRISMATIC[name]
        if coord >= 0:
            axis = np.eye(3)[coord]
        else:
            axis = np.asarray(jm.extract().axis, dtype=np.float64)
        pl = model.jointPlacements[i]
        body = model.inertias[i]
        out.append(
            _Joint(
                parent=int(model.parents[i]),
                iv=int(jm.idx_v),
                revolute=revolute,
                coord=coord,
                axis=axis,
                rot=np.array(pl.rotation, dtype=np.float64),
                trans=np.array(pl.translation, dtype=np.float64),
                mass=float(body.mass),
                lever=np.array(body.lever, dtype=np.float64),
                inertia=np.array(body.inertia, dtype=np.float64),
            )
        )
    return out


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b for (3, N) columns of vectors."""
    out = np.empty_like(a)
    np.multiply(a[1], b[2], out=out[0])
    out[0] -= a[2] * b[1]
    np.multiply(a[2], b[0], out=out[1])
    out[1] -= a[0] * b[2]
    np.multiply(a[0], b[1], out=out[2])
    out[2] -= a[1] * b[0]
    return out


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """a . b for (3, N) columns of vectors, (N,)."""
    out: FloatArray = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def _combine(cols: list[FloatArray], coef: FloatArray) -> FloatArray:
    """sum_k coef[k] cols[k] over the nonzero coefficients, (3, N): R @ coef from R's columns.

    May return one of cols itself (a coefficient 1 alone): the pass never writes into its arrays.
    """
    out: FloatArray | None = None
    for k in range(3):
        c = float(coef[k])
        if c == 0.0:
            continue
        term = cols[k] if c == 1.0 else (-cols[k] if c == -1.0 else c * cols[k])
        out = term if out is None else out + term
    return np.zeros_like(cols[0]) if out is None else out


def _rotate_about(cols: list[FloatArray], j: _Joint, c: FloatArray, s: FloatArray) -> list[FloatArray]:
    """Columns of B Rot(axis, q) from B's columns (B = R_parent R_placement), c = cos q, s = sin q."""
    if j.coord >= 0:  # about a coordinate axis k: columns k+1 and k+2 turn, column k stays
        k = j.coord
        a, b = (k + 1) % 3, (k + 2) % 3
        out = list(cols)
        out[a] = c * cols[a] + s * cols[b]
        out[b] = c * cols[b] - s * cols[a]
        return out
    u = j.axis  # Rodrigues: Rot = c I + s [u]x + (1 - c) u u^T
    bu = _combine(cols, u)
    skew = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return [c * cols[m] + s * _combine(cols, skew[:, m]) + ((1.0 - c) * u[m]) * bu for m in range(3)]


def _block(
    joints: list[_Joint], g0: FloatArray, q: FloatArray, dq: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(p, g, C^T dq), each (n, k), for q and dq given as (n, k) rows."""
    n, k = q.shape
    cos, sin = np.cos(q), np.sin(q)
    nj = len(joints) + 1
    rot: list[list[FloatArray]] = [[np.broadcast_to(np.eye(3)[:, m : m + 1], (3, k)) for m in range(3)]]
    org: list[FloatArray] = [np.zeros((3, k))]
    ang: list[FloatArray] = [np.zeros((3, k))]  # angular velocity of body i
    lin: list[FloatArray] = [np.zeros((3, k))]  # velocity of body i's point at the world origin
    s_ang: list[FloatArray] = [ang[0]]  # S_i = (s_ang, s_lin)
    s_lin: list[FloatArray] = [ang[0]]
    h_ang: list[FloatArray] = [ang[0]]  # subtree momentum about the origin (angular, linear)
    h_lin: list[FloatArray] = [ang[0]]
    f_ang: list[FloatArray] = [ang[0]]  # subtree gravity wrench (moment about the origin, force)
    f_lin: list[FloatArray] = [ang[0]]
    for j in joints:
        pr = rot[j.parent]
        base = [_combine(pr, j.rot[:, m]) for m in range(3)]  # R_parent R_placement
        o = org[j.parent] + _combine(pr, j.trans)
        x = dq[j.iv]
        if j.revolute:
            r = _rotate_about(base, j, cos[j.iv], sin[j.iv])
            sa = _combine(base, j.axis)  # the world axis (Rot(axis, q) leaves it)
            sl = _cross(o, sa)  # o x a: the velocity at the origin of a unit rotation about the axis
            w = ang[j.parent] + sa * x
        else:
            r = base
            sa = np.zeros((3, k))
            sl = _combine(base, j.axis)
            o = o + sl * q[j.iv]
            w = ang[j.parent]
        v = lin[j.parent] + sl * x
        com = o + _combine(r, j.lever)
        mom = j.mass * (v + _cross(w, com))  # m times the velocity of the centre of mass
        w_body = np.stack([_dot(r[m], w) for m in range(3)])  # R^T w
        iw = j.inertia @ w_body
        spin = r[0] * iw[0]
        spin += r[1] * iw[1]
        spin += r[2] * iw[2]
        grav = np.broadcast_to((j.mass * -g0)[:, None], (3, k))  # I_b (0, -g0): the force -m g0
        rot.append(r)
        org.append(o)
        ang.append(w)
        lin.append(v)
        s_ang.append(sa)
        s_lin.append(sl)
        h_ang.append(spin + _cross(com, mom))
        h_lin.append(mom)
        f_ang.append(_cross(com, grav))
        f_lin.append(np.array(grav))
    p = np.empty((n, k))
    g = np.empty((n, k))
    ctq = np.empty((n, k))
    for i in range(nj - 1, 0, -1):
        j = joints[i - 1]
        sa, sl, ha, hl = s_ang[i], s_lin[i], h_ang[i], h_lin[i]
        p[j.iv] = _dot(sa, ha) + _dot(sl, hl)
        g[j.iv] = _dot(sa, f_ang[i]) + _dot(sl, f_lin[i])
        w, v = ang[i], lin[i]
        ctq[j.iv] = -(_dot(sa, _cross(w, ha) + _cross(v, hl)) + _dot(sl, _cross(w, hl)))  # -S . (V x* H)
        if j.parent > 0:
            h_ang[j.parent] = h_ang[j.parent] + ha
            h_lin[j.parent] = h_lin[j.parent] + hl
            f_ang[j.parent] = f_ang[j.parent] + f_ang[i]
            f_lin[j.parent] = f_lin[j.parent] + f_lin[i]
    return p, g, ctq


def momentum_gravity_coriolis_t(
    model: pin.Model, q: FloatArray, dq: FloatArray, threads: int = 1
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(p, g, C^T dq) for every sample, each (N, n): p = M(q) dq (with the model's armature), g(q),
    C^T(q, dq) dq [Nm], as Pinocchio's crba, computeGeneralizedGravity and computeCoriolisMatrix
    give them (to round-off). The model must be supported(). threads > 1: blocks run in that many
    threads (numpy releases the GIL in its loops)."""
    joints = _joints(model)
    g0 = np.asarray(model.gravity.linear, dtype=np.float64)
    armature = np.asarray(model.armature, dtype=np.float64)
    n_samples, n = q.shape
    p = np.empty((n_samples, n))
    g = np.empty((n_samples, n))
    ctq = np.empty((n_samples, n))

    def run(start: int) -> None:
        sl = slice(start, start + BLOCK)
        qb, dqb = np.ascontiguousarray(q[sl].T), np.ascontiguousarray(dq[sl].T)
        pb, gb, cb = _block(joints, g0, qb, dqb)
        p[sl] = (pb + armature[:, None] * dqb).T
        g[sl] = gb.T
        ctq[sl] = cb.T

    starts = range(0, n_samples, BLOCK)
    if threads > 1 and len(starts) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(threads, len(starts))) as pool:
            for _ in pool.map(run, starts):
                pass
    else:
        for start in starts:
            run(start)
    return p, g, ctq
