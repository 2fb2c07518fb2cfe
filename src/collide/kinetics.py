"""p = M(q) dq, g(q) and C^T(q, dq) dq of a fixed-base chain for N samples in one recursive pass.

The momentum observer needs p (eq. 9) and beta = g - C^T dq (eq. 43). With Mdot = C + C^T
(eq. 2) and Lagrange's equations (C dq = Mdot dq - dT/dq, T = 1/2 dq^T M dq), C^T dq = dT/dq:
the gradient of the kinetic energy in q. In spatial vectors (joint i with motion subspace S_i,
body velocity V_i = X_i V_parent + S_i dq_i, body momentum h_b = I_b V_b, subtree momentum
H_i = sum of h_b over the bodies carried by joint i, each sum taken in one frame):

    p_i        = S_i . H_i
    g_i        = S_i . F_i,          F_i = sum of I_b a_b, a_b = X_b a_parent, a_0 = (0, -g0) (NE(q, 0, 0))
    (C^T dq)_i = -S_i . (V_i x* H_i)  (x*: the spatial cross product on forces)

The last line is dT/dq_i = sum_b [h_b . dV_b/dq_i + 1/2 V_b . (dI_b/dq_i) V_b] with
dS_j/dq_i = S_i x S_j and dI_b/dq_i = S_i x* I_b - I_b S_i x for the bodies b that joint i
moves. The three are invariant under a change of frame, so each joint's terms are taken in its
own body frame, turned once so that the joint axis is z (frame'): there S_i, I_b and the
placements are constants, and the joint's motion is Rz(q) (or a shift q e_z). One forward pass
(velocities and gravity's accelerations, X_i = J(q_i) X_placement) and one backward pass
(subtree sums, H_parent += X_i^T H_i): O(n) per sample and exact (no finite difference,
round-off only), where the RNEA route of Section III-F takes three Newton-Euler calls and a
directional derivative of M. Vectorised over the samples with numpy in blocks: per joint and
block, the constant 6x6 parts are one matrix product over the (6, 2 x block) stack of velocity
and acceleration (or momentum and gravity wrench), and q enters as cos q and sin q on four rows
(about 15 numpy calls per joint and block). Joints: revolute and prismatic, about any axis
(other joint types: supported() is False and the caller takes the RNEA route).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]

BLOCK = 2048  # samples per pass: fewer numpy calls per sample than 1024 (CPU -20 %, measured); the
# largest matrix product, (6, 16) @ (16, 2 BLOCK), stays below 2 x 262144 multiply-adds, where
# OpenBLAS starts a second thread of its own (at 4096, on the shared machine: 5-10x slower)
REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": -1}
PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2, "JointModelPrismaticUnaligned": -1}
# Spatial vectors are stored in the order (wz, vz, wx, wy, vx, vy): row r holds the standard
# (wx, wy, wz, vx, vy, vz) component _L[r] (forces likewise, moment before force). A motion about
# z then leaves rows 0-1 and turns rows 2-5; a shift along z changes rows 4-5: contiguous slices.
_L = np.array([2, 5, 0, 1, 3, 4])


@dataclass(frozen=True)
class _Joint:
    """The constants of joint i in frame' (its body frame turned so that the joint axis is z).

    X_i = J(q) X_placement (child_X_parent, a motion transform) = A + c1 B + c2 C with
    (c1, c2) = (cos q, sin q) for a revolute joint, (1, q) for a prismatic one; B and C change
    rows lo..5 only. fwd: (m + 6, 6), rows 0..m-1 the C rows (m = 6 - lo), rows m.. A + B
    (rows lo.. then take c1); back: (6, 6 + m) X_i^T (the force transform to the parent) on
    [f with rows lo.. times c1; c2 f[lo:]]. inertia: (6, 6) the body's spatial inertia; srow:
    the row of S_i (0: wz, revolute; 1: vz, prismatic).
    """

    parent: int  # 0: the base; else the parent's 1-based joint index
    iv: int
    revolute: bool
    lo: int
    fwd: FloatArray
    back: FloatArray
    inertia: FloatArray
    srow: int

    @property
    def m(self) -> int:
        return 6 - self.lo


def supported(model: pin.Model) -> bool:
    """True when every joint is a one-DoF revolute or prismatic joint (what this pass handles)."""
    names = [model.joints[i].shortname() for i in range(1, model.njoints)]
    return model.njoints > 1 and all(n in REVOLUTE or n in PRISMATIC for n in names) and model.nq == model.nv


def _to_z(coord: int, axis: FloatArray) -> FloatArray:
    """A rotation Q with Q e_z = axis (for the coordinate axes a permutation: exact)."""
    if coord >= 0:
        return np.eye(3)[:, [(coord + 1) % 3, (coord + 2) % 3, coord]]
    u = axis / np.linalg.norm(axis)
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    x = a - (a @ u) * u
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(u, x), u])


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _motion(rot: FloatArray, r: FloatArray) -> FloatArray:
    """child_X_parent, [E 0; -E r x  E] (E = rot^T; standard order), of a frame with orientation
    rot and origin r in the parent's coordinates."""
    e = rot.T
    out = np.zeros((6, 6))
    out[:3, :3] = e
    out[3:, 3:] = e
    out[3:, :3] = -e @ _skew(r)
    return out


def _in_l(m6: FloatArray) -> FloatArray:
    """A 6x6 matrix of standard order in the stored order _L."""
    out: FloatArray = m6[np.ix_(_L, _L)]
    return out


def _spatial_inertia(mass: float, lever: FloatArray, rot_inertia: FloatArray) -> FloatArray:
    """[Ic + m c x c x^T, m c x; m c x^T, m 1]: the body's inertia about the frame origin."""
    cx = _skew(lever)
    out = np.zeros((6, 6))
    out[:3, :3] = rot_inertia - mass * cx @ cx
    out[:3, 3:] = mass * cx
    out[3:, :3] = -mass * cx
    out[3:, 3:] = mass * np.eye(3)
    return out


def _joints(model: pin.Model) -> list[_Joint]:
    out = []
    frames = [np.eye(3)]  # Q of each joint, frame' = joint frame Q (the base: identity)
    ez = _skew(np.array([0.0, 0.0, 1.0]))
    for i in range(1, model.njoints):
        jm = model.joints[i]
        name = jm.shortname()
        revolute = name in REVOLUTE
        coord = REVOLUTE[name] if revolute else PRISMATIC[name]
        axis = np.eye(3)[coord] if coord >= 0 else np.asarray(jm.extract().axis, dtype=np.float64)
        q_i = _to_z(coord, axis)
        parent = int(model.parents[i])
        q_p = frames[parent]
        frames.append(q_i)
        pl = model.jointPlacements[i]
        rot = q_p.T @ np.asarray(pl.rotation, dtype=np.float64) @ q_i  # frame' at q = 0, in parent'
        placement = _in_l(_motion(rot, q_p.T @ np.asarray(pl.translation, dtype=np.float64)))
        second = np.zeros((6, 6))  # C: sin q's part of Rz(q)^T on both halves, or q's of the shift
        if revolute:  # Rz(q)^T = diag(0, 0, 1) + cos q diag(1, 1, 0) + sin q [e_z]x^T
            second[:3, :3] = second[3:, 3:] = ez.T
            lo, srow = 2, 0
        else:  # shift q e_z: v' = v - q e_z x w
            second[3:, :3] = -ez
            lo, srow = 4, 1
        second = _in_l(second)
        body = model.inertias[i]
        inertia = _spatial_inertia(
            float(body.mass),
            q_i.T @ np.asarray(body.lever, dtype=np.float64),
            q_i.T @ np.asarray(body.inertia, dtype=np.float64) @ q_i,
        )
        out.append(
            _Joint(
                parent=parent,
                iv=int(jm.idx_v),
                revolute=revolute,
                lo=lo,
                fwd=np.ascontiguousarray(np.vstack([(second @ placement)[lo:], placement])),
                back=np.ascontiguousarray(placement.T @ np.hstack([np.eye(6), second.T[:, lo:]])),
                inertia=np.ascontiguousarray(_in_l(inertia)),
                srow=srow,
            )
        )
    return out


@dataclass(frozen=True)
class _Plan:
    """Where each joint's rows live, and the matrix that sums its subtree.

    Joint i's buffer: [C rows (m); V_i and a_i (6)], then, when joint i has one child c, c's
    [H_c and F_c (6); c2 rows (m_c)] (so that one product [I_i | X_c^T] sums the subtree).
    own_z[i]: joint i's H/F rows have a buffer of their own (its parent has other children, or
    is the base). subtree[i]: [I_i | X_c^T] for one child, I_i otherwise; children[i]: the
    children added one product each (none when the one child is in the stack).
    """

    joints: list[_Joint]
    rows: list[int]
    own_z: list[bool]
    subtree: list[FloatArray]
    children: list[list[int]]


def _plan(joints: list[_Joint]) -> _Plan:
    kids: list[list[int]] = [[] for _ in joints]
    for i, j in enumerate(joints):
        if j.parent > 0:
            kids[j.parent - 1].append(i)
    rows: list[int] = []
    subtree: list[FloatArray] = []
    children: list[list[int]] = []
    for i, j in enumerate(joints):
        if len(kids[i]) == 1:
            c = joints[kids[i][0]]
            rows.append(j.m + 6 + 6 + c.m)
            subtree.append(np.ascontiguousarray(np.hstack([j.inertia, c.back])))
            children.append([])
        else:
            rows.append(j.m + 6)
            subtree.append(j.inertia)
            children.append(kids[i])
    own_z = [j.parent == 0 or len(kids[j.parent - 1]) != 1 for j in joints]
    return _Plan(joints, rows, own_z, subtree, children)


_PLANS: list[tuple[pin.Model, bytes, _Plan]] = []  # the last model's plan and the constants it was made from


def _constants(model: pin.Model) -> bytes:
    """What _joints reads of a model (joint types and axes, parents, placements, inertias,
    gravity), as bytes: a model changed in place gets a new plan."""
    names = [model.joints[i].shortname() for i in range(1, model.njoints)]
    numbers = [np.asarray(model.gravity.linear, dtype=np.float64), np.asarray(model.parents, dtype=np.float64)]
    for i, name in enumerate(names, start=1):
        numbers.append(np.asarray(model.inertias[i].toDynamicParameters(), dtype=np.float64))
        numbers.append(np.asarray(model.jointPlacements[i].homogeneous, dtype=np.float64).ravel())
        numbers.append(np.array([model.joints[i].idx_v], dtype=np.float64))
        if "Unaligned" in name:
            numbers.append(np.asarray(model.joints[i].extract().axis, dtype=np.float64))
    return " ".join(names).encode() + np.concatenate(numbers).tobytes()


def _plan_of(model: pin.Model) -> _Plan:
    """_plan(_joints(model)), kept for the next call on the same, unchanged model (a streamed log
    calls once per time chunk; making the plan costs ~1 ms)."""
    key = _constants(model)
    for known, constants, plan in _PLANS:
        if known is model and constants == key:
            return plan
    plan = _plan(_joints(model))
    _PLANS[:] = [(model, key, plan)]
    return plan


class _Work:
    """The buffers of one block of up to k samples, reused block after block (one per thread)."""

    def __init__(self, plan: _Plan, n: int, k: int) -> None:
        self.plan = plan
        self.stack = [np.empty(r * 2 * k) for r in plan.rows]
        self.z = [np.empty((6 + j.m) * 2 * k) if own else None for j, own in zip(plan.joints, plan.own_z)]
        self.cos = np.empty(n * k)
        self.sin = np.empty(n * k)
        self.tmp = np.empty(6 * 2 * k)
        self.t = np.empty(2 * 2 * k)
        self._views: dict[int, tuple[list[FloatArray], list[FloatArray]]] = {}

    def views(self, k: int) -> tuple[list[FloatArray], list[FloatArray]]:
        """(stack_i (rows, 2, k), z_i (6 + m, 2, k)) of joint i for a block of k samples (made once per k)."""
        got = self._views.get(k)
        if got is None:
            got = self._views[k] = self._make_views(k)
        return got

    def _make_views(self, k: int) -> tuple[list[FloatArray], list[FloatArray]]:
        plan = self.plan
        stack = [f[: r * 2 * k].reshape(r, 2, k) for f, r in zip(self.stack, plan.rows)]
        zs = []
        for i, j in enumerate(plan.joints):
            own = self.z[i]
            if own is not None:
                zs.append(own[: (6 + j.m) * 2 * k].reshape(6 + j.m, 2, k))
            else:
                parent = plan.joints[j.parent - 1]
                zs.append(stack[j.parent - 1][parent.m + 6 :])
        return stack, zs


def _block(
    work: _Work,
    base: FloatArray,
    q: FloatArray,
    dq: FloatArray,
    out: tuple[FloatArray, FloatArray, FloatArray],
) -> None:
    """p (without armature), g and C^T dq, each (k, n), into out from (k, n) q and dq.

    In frame' of each body: v[i] = (6, 2, k) its velocity V_i beside the acceleration a_i that
    gravity gives (base: (0, -g0), as NE(q, 0, 0)); z[i][:6] = (6, 2, k) the subtree sums of
    I_b V_b (momentum H_i) and I_b a_b (gravity wrench F_i).
    """
    plan = work.plan
    k, n = q.shape
    cos = work.cos[: n * k].reshape(n, k)
    sin = work.sin[: n * k].reshape(n, k)
    # cos q and sin q from one libm call (numpy's float64 cos/sin/tan are scalar loops without
    # AVX-512, ~12 ns each): t = tan(q/2), cos q = 2/(1 + t^2) - 1, sin q = t 2/(1 + t^2), within
    # 3.3e-16 of cos and sin (also at q = +-pi, where t ~ 1.6e16); the pass 10-18 % less CPU
    np.multiply(q.T, 0.5, out=sin)
    np.tan(sin, out=sin)
    np.multiply(sin, sin, out=cos)
    cos += 1.0
    np.divide(2.0, cos, out=cos)
    sin *= cos
    cos -= 1.0
    stack, zs = work.views(k)
    for i, j in enumerate(plan.joints):  # V_i = X_i V_parent + S_i dq_i, a_i = X_i a_parent
        m, w = j.m, stack[i]
        if j.parent == 0:
            w[: m + 6] = (j.fwd @ base)[:, :, None]
        else:
            parent = plan.joints[j.parent - 1]
            np.matmul(
                j.fwd,
                stack[j.parent - 1][parent.m : parent.m + 6].reshape(6, 2 * k),
                out=w[: m + 6].reshape(m + 6, 2 * k),
            )
        second, moved = w[:m], w[m + j.lo : m + 6]
        if j.revolute:
            moved *= cos[j.iv]
            second *= sin[j.iv]
        else:
            second *= q[:, j.iv]
        moved += second
        w[m + j.srow, 0] += dq[:, j.iv]
    p, g, ctq = out
    tmp = work.tmp[: 6 * 2 * k].reshape(6, 2 * k)
    t = work.t[: 2 * 2 * k].reshape(2, 2, k)
    for i in range(len(plan.joints) - 1, -1, -1):
        j, z, m = plan.joints[i], zs[i], plan.joints[i].m
        w = stack[i]
        hf = z[:6].reshape(6, 2 * k)
        np.matmul(plan.subtree[i], w[m:].reshape(-1, 2 * k), out=hf)  # I_i (V_i, a_i) [+ X_c^T H_c]
        for c in plan.children[i]:  # + X_c^T (H_c, F_c), the other children
            np.matmul(plan.joints[c].back, zs[c].reshape(-1, 2 * k), out=tmp)
            hf += tmp
        v, h = w[m : m + 6, 0], z[:6, 0]
        p[:, j.iv] = h[j.srow]  # S . H
        g[:, j.iv] = z[j.srow, 1]  # S . F
        if j.revolute:  # -(w x h_ang + v x h_lin)_z
            np.multiply(v[2:6:2], h[3:6:2], out=t[0])
            np.multiply(v[3:6:2], h[2:6:2], out=t[1])
            t[1] -= t[0]
            np.add(t[1, 0], t[1, 1], out=ctq[:, j.iv])
        else:  # -(w x h_lin)_z
            np.multiply(v[3], h[4], out=t[0, 0])
            np.multiply(v[2], h[5], out=t[0, 1])
            np.subtract(t[0, 0], t[0, 1], out=ctq[:, j.iv])
        if j.parent > 0:  # the rows that X_i^T takes: [c1 f[lo:]; c2 f[lo:]]
            if j.revolute:
                np.multiply(z[j.lo : 6], sin[j.iv], out=z[6:])
                z[j.lo : 6] *= cos[j.iv]
            else:
                np.multiply(z[j.lo : 6], q[:, j.iv], out=z[6:])


def momentum_gravity_coriolis_t(
    model: pin.Model, q: FloatArray, dq: FloatArray, threads: int = 1
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(p, g, C^T dq) for every sample, each (N, n): p = M(q) dq (with the model's armature), g(q),
    C^T(q, dq) dq [Nm], as Pinocchio's crba, computeGeneralizedGravity and computeCoriolisMatrix
    give them (to round-off). The model must be supported(). threads > 1: blocks run in that many
    threads (numpy releases the GIL in its loops); the same blocks, so the same numbers."""
    plan = _plan_of(model)
    base = np.zeros((6, 2))  # the base's velocity 0 and acceleration (0, -g0)
    base[:, 1] = np.concatenate([np.zeros(3), -np.asarray(model.gravity.linear, dtype=np.float64)])[_L]
    armature = np.asarray(model.armature, dtype=np.float64)
    n_samples, n = q.shape
    p = np.empty((n_samples, n))
    g = np.empty((n_samples, n))
    ctq = np.empty((n_samples, n))
    starts = list(range(0, n_samples, BLOCK))
    n_threads = max(1, min(threads, len(starts)))

    def run(part: int) -> None:
        work = _Work(plan, n, min(BLOCK, n_samples))
        for start in starts[part::n_threads]:
            sl = slice(start, start + BLOCK)
            _block(work, base, q[sl], dq[sl], (p[sl], g[sl], ctq[sl]))

    if n_threads > 1:
        with ThreadPoolExecutor(n_threads) as pool:
            for _ in pool.map(run, range(n_threads)):
                pass
    else:
        run(0)
    if np.any(armature):
        p += armature * dq
    return p, g, ctq
