"""Frame placements and Jacobians of a batch of configurations, for isolate.contact.

Pinocchio has no batched Jacobian: from Python one computeJointJacobians per sample costs
~8-12 us. For a chain of 1-DoF revolute and prismatic joints (the Panda and the other arms
loaded here) the same quantities are products of rigid transforms, in numpy over the batch:
    oMi_j = oMi_parent(j) . jointPlacement_j . X_j(q_j),
X_j the rotation about (revolute: c I + s [a]x + (1 - c) a a^T, c = cos q, s = sin q) or the
translation along (prismatic: a q) the joint axis a_j, and the frame Jacobian in
LOCAL_WORLD_ALIGNED at the frame origin p (rows [v; omega], world axes) has for each joint j
supporting the frame the column
    revolute [w_j x (p - o_j); w_j],   prismatic [w_j; 0],   w_j = R_j a_j,
and 0 elsewhere (Pinocchio's getFrameJacobian, the same to round-off: test_isolate). Models
with other joints (a free flyer, spherical, unbounded or mimic joints), and batches of fewer than
NUMPY_MIN_BATCH samples, take Pinocchio per sample.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.kinetics import PRISMATIC, REVOLUTE
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# below this many samples Pinocchio per sample (~10 us each) is cheaper than the numpy chain's ~0.5 ms of calls
NUMPY_MIN_BATCH = 64


def frame_kinematics(
    robot: RobotModel, q: FloatArray, frame_ids: list[int], joint_id: int
) -> tuple[dict[int, FloatArray], dict[int, FloatArray], FloatArray]:
    """Per-sample frame Jacobians and placements: ({fid: (B, 6, nv)}, {fid: (B, 4, 4) oMf}, (B, 4, 4) oMi of joint_id)."""
    axes = _axes(robot.model) if q.shape[0] >= NUMPY_MIN_BATCH else None
    if axes is None:
        return _per_sample(robot, q, frame_ids, joint_id)
    model = robot.model
    B = q.shape[0]
    rot = np.empty((model.njoints, B, 3, 3))  # oMi per joint
    pos = np.empty((model.njoints, B, 3))
    rot[0], pos[0] = np.eye(3), 0.0
    last = max([joint_id] + [int(model.frames[f].parentJoint) for f in frame_ids])  # a parent precedes its joints
    for j in range(1, last + 1):
        kind, a, aligned = axes[j]
        placement = model.jointPlacements[j]
        qj = q[:, model.joints[j].idx_q]
        parent = model.parents[j]
        if kind == "revolute":
            np.matmul(rot[parent], _placed_rotation(placement.rotation, a, aligned, qj), out=rot[j])
            pos[j] = rot[parent] @ placement.translation + pos[parent]
        else:
            np.matmul(rot[parent], placement.rotation, out=rot[j])
            local_p = placement.translation + (placement.rotation @ a) * qj[:, None]
            pos[j] = np.einsum("bij,bj->bi", rot[parent], local_p) + pos[parent]
    jac, pose = {}, {}
    for f in frame_ids:
        frame = model.frames[f]
        i = int(frame.parentJoint)
        r_f = rot[i] @ frame.placement.rotation
        p_f = rot[i] @ frame.placement.translation + pos[i]
        pose[f] = _homogeneous(r_f, p_f)
        J = np.zeros((B, 6, model.nv))
        for j in list(model.supports[i])[1:]:
            kind, a, _ = axes[j]
            w = rot[j] @ a  # (B, 3) the joint axis in world axes
            col = model.joints[j].idx_v
            if kind == "revolute":
                J[:, :3, col] = np.cross(w, p_f - pos[j])
                J[:, 3:, col] = w
            else:
                J[:, :3, col] = w
        jac[f] = J
    return jac, pose, _homogeneous(rot[joint_id], pos[joint_id])


def _axes(model: pin.Model) -> list[tuple[str, FloatArray, int | None]] | None:
    """Per joint (kind, unit axis a_j in its frame, index of an aligned axis or None); None if a joint is neither."""
    out: list[tuple[str, FloatArray, int | None]] = [("universe", np.zeros(3), None)]
    if model.nq != model.nv:
        return None
    for j in range(1, model.njoints):
        jm = model.joints[j]
        name = str(jm.shortname())
        if name not in REVOLUTE and name not in PRISMATIC:
            return None
        kind = "revolute" if name in REVOLUTE else "prismatic"
        coord = REVOLUTE[name] if name in REVOLUTE else PRISMATIC[name]  # the axis' coordinate, -1: unaligned
        if coord >= 0:
            a = np.zeros(3)
            a[coord] = 1.0
            out.append((kind, a, coord))
        else:
            concrete: Any = jm.extract()
            a = np.asarray(concrete.axis, dtype=np.float64).ravel()
            out.append((kind, a / np.linalg.norm(a), None))
    return out


def _placed_rotation(placement: FloatArray, a: FloatArray, aligned: int | None, angle: FloatArray) -> FloatArray:
    """placement @ (rotation by angle (B,) about the unit axis a), (B, 3, 3).

    The rotation is c I + s [a]x + (1 - c) a a^T; about a coordinate axis k only the other two
    columns of placement turn: (col_u, col_v) -> (c col_u + s col_v, -s col_u + c col_v).
    """
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    if aligned is not None:
        u, v = (aligned + 1) % 3, (aligned + 2) % 3  # e_u x e_v = e_k
        out = np.empty((angle.shape[0], 3, 3))
        out[:, :, aligned] = placement[:, aligned]
        out[:, :, u] = c * placement[:, u] + s * placement[:, v]
        out[:, :, v] = c * placement[:, v] - s * placement[:, u]
        return out
    skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    turn = c[:, :, None] * np.eye(3) + s[:, :, None] * skew + (1.0 - c)[:, :, None] * np.outer(a, a)
    rotated: FloatArray = placement @ turn
    return rotated


def _homogeneous(r: FloatArray, p: FloatArray) -> FloatArray:
    out = np.zeros(r.shape[:-2] + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def _per_sample(
    robot: RobotModel, q: FloatArray, frame_ids: list[int], joint_id: int
) -> tuple[dict[int, FloatArray], dict[int, FloatArray], FloatArray]:
    """frame_kinematics by Pinocchio, one sample at a time (any joint types)."""
    model, data = robot.model, _data(robot)
    B = q.shape[0]
    jac = {f: np.empty((B, 6, model.nv)) for f in frame_ids}
    pose = {f: np.empty((B, 4, 4)) for f in frame_ids}
    joint_pose = np.empty((B, 4, 4))
    for k in range(B):  # ~8-12 us per sample
        pin.computeJointJacobians(model, data, q[k])
        pin.updateFramePlacements(model, data)
        for f in frame_ids:
            jac[f][k] = pin.getFrameJacobian(model, data, f, _LWA)
            pose[f][k] = data.oMf[f].homogeneous
        joint_pose[k] = data.oMi[joint_id].homogeneous
    return jac, pose, joint_pose


_LOCAL = threading.local()


def _data(robot: RobotModel) -> pin.Data:
    """robot.data on the main thread; on another its own pin.Data of the model, made once per thread and
    model (a Data is the algorithms' scratch space: two threads must not share one)."""
    if threading.current_thread() is threading.main_thread():
        return robot.data
    own = getattr(_LOCAL, "data", None)
    if own is None or own[0] is not robot.model:
        own = _LOCAL.data = (robot.model, robot.model.createData())
    return own[1]
