"""Per-robot defaults of the simulator: rest pose, moves, PD gains, joint stiffness, motor inertia.

The Panda keeps its hand-tuned table (Franka's joint-impedance gains, LWR-like K_J and B): every
Panda log stays byte-identical. Every other arm gets values derived per joint i from the model:

    tau_i  = effort limit of joint i (URDF); when missing (0, inf): max(4 |g_i(q_ready)|, 10 Nm)
    m_i    = M_ii(q_ready), the inertia joint i moves with the other joints held
    rigid PD:         K_p,i = tau_i / 0.15 rad          (the effort limit is reached at 0.15 rad)
                      K_d,i = 2 sqrt(K_p,i m_i)         (critically damped single joint)
    flexible joints:  K_J,i = tau_i / 0.01 rad          (1 cm-rad deflection at the effort limit)
                      B_i   = tau_i / 150 rad/s^2       (the motor alone reaches 150 rad/s^2)
    motor PD (on theta):  K_p,i = B_i * (50 rad/s)^2,  K_d,i = 2 B_i * 50 rad/s  (critical on B)

The constants are the Panda's proximal joints (87 Nm: K_p = 600 -> 0.145 rad, K_J = 1e4 -> 0.0087
rad, B = 0.6 -> 145 rad/s^2; its motor loop is ~50 rad/s, critically damped on B). The rule
gives the Panda K_p = 580 x4, 80 x3 (table 600 x4, 250, 150, 50), motor K_p = 1450, 1450,
1450, 1450, 200, 200, 200 (table 1500 ... 200); its distal table values are stiffer/more damped.

Poses: the built-in arms have a hand-picked ready pose (away from the shoulder, elbow and wrist
singularities, inside the limits, the arm above its base) and a move target; a URDF arm gets one
searched deterministically (see `search_ready_pose`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.errors import ModelError
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

PD_DEFLECTION_RAD = 0.15
JOINT_DEFLECTION_RAD = 0.01
MOTOR_ACCELERATION = 150.0  # rad/s^2 at the effort limit, motor side alone
MOTOR_BANDWIDTH = 50.0  # rad/s of the motor position loop
MISSING_EFFORT_FLOOR_NM = 10.0

# ---- the Panda's table (unchanged: the sample logs depend on it) ----
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
# A comfortable mid-workspace pose of the Panda (elbow up, wrist bent), rad.
Q_READY: tuple[float, ...] = (0.0, -0.35, 0.0, -2.2, 0.0, 1.9, 0.785)
Q_STEP: tuple[float, ...] = (0.5, 0.2, 0.2, 0.25, 0.2, 0.2, 0.3)  # default quintic move
# Controller gains (joint space PD + gravity), Franka's joint impedance example values.
DEFAULT_KP: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
DEFAULT_KD: tuple[float, ...] = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
# Flexible joints: link-side joint stiffness K_J [Nm/rad] and reflected motor inertia B [kg m^2]
# of a harmonic-drive arm (LWR-like: K_J a few 1e3 to 1e4, B = J_motor * N^2 ~ 0.1-0.6).
DEFAULT_KJ: tuple[float, ...] = (1.0e4, 1.0e4, 8.0e3, 8.0e3, 5.0e3, 4.0e3, 3.0e3)
DEFAULT_B: tuple[float, ...] = (0.6, 0.6, 0.5, 0.5, 0.25, 0.2, 0.15)
# Motor-side PD for the flexible robot (on theta, with gravity compensation at q_d).
DEFAULT_KP_FLEX: tuple[float, ...] = (1500.0, 1500.0, 1200.0, 1200.0, 500.0, 400.0, 200.0)
DEFAULT_KD_FLEX: tuple[float, ...] = (60.0, 60.0, 50.0, 50.0, 20.0, 15.0, 8.0)


@dataclass(frozen=True)
class RobotPoses:
    """Joint configurations [rad] the presets and default trajectories are built from, (n,) each.

    ready: rest pose (default q0); target: end of the presets' rest-to-rest move; step: the
    default quintic offset (q1 = ready + step); reach: arm reaching out, joint 1 at the start of
    the joint-1 turn (orthogonal-force preset), which turns joint 1 by +turn_rad;
    sine_amplitude [rad], sine_frequency_hz [Hz]: the sinusoid presets.
    """

    ready: tuple[float, ...]
    target: tuple[float, ...]
    step: tuple[float, ...]
    reach: tuple[float, ...]
    turn_rad: float
    sine_amplitude: tuple[float, ...]
    sine_frequency_hz: tuple[float, ...]
    source: str  # "tuned" or "searched"


@dataclass(frozen=True)
class JointDefaults:
    """Default controller and flexible-joint parameters, (n,) each.

    kp, kd: rigid PD on q [Nm/rad, Nm s/rad]; kp_flex, kd_flex: PD on theta (flexible);
    joint_stiffness K_J [Nm/rad]; motor_inertia B [kg m^2]; rule: where the values come from.
    """

    kp: tuple[float, ...]
    kd: tuple[float, ...]
    kp_flex: tuple[float, ...]
    kd_flex: tuple[float, ...]
    joint_stiffness: tuple[float, ...]
    motor_inertia: tuple[float, ...]
    rule: str


@dataclass(frozen=True)
class RobotDefaults:
    robot: str
    poses: RobotPoses
    joints: JointDefaults


_UR_READY = (0.0, -1.2, 1.6, -1.97, -1.57, 0.0)
_UR_POSES = RobotPoses(
    ready=_UR_READY,
    target=(0.8, -0.9, 1.25, -1.62, -1.27, -0.485),
    step=(0.5, 0.2, -0.2, 0.25, 0.2, 0.3),
    reach=(-0.6, -0.8, 1.1, -1.87, -1.57, 0.0),
    turn_rad=1.2,
    sine_amplitude=(0.4, 0.3, 0.3, 0.3, 0.4, 0.4),
    sine_frequency_hz=(0.12, 0.15, 0.18, 0.2, 0.22, 0.25),
    source="tuned",
)
_TUNED_POSES: dict[str, RobotPoses] = {
    "panda": RobotPoses(
        ready=Q_READY,
        target=(0.8, -0.05, 0.35, -1.85, 0.3, 2.25, 0.3),
        step=Q_STEP,
        reach=(-0.6, 0.25, 0.0, -1.6, 0.0, 1.85, 0.785),
        turn_rad=1.2,
        sine_amplitude=(0.4, 0.3, 0.3, 0.3, 0.4, 0.3, 0.4),
        sine_frequency_hz=(0.12, 0.15, 0.18, 0.2, 0.22, 0.24, 0.25),
        source="tuned",
    ),
    # UR: shoulder lifted, elbow bent 1.6 rad (q3 = 0 is the elbow singularity), wrist 2 at
    # -pi/2 (q5 = 0 aligns wrists 1 and 3), the wrist centre 0.5 m out from the base axis.
    "ur3": _UR_POSES,
    "ur5": _UR_POSES,
    "ur10": _UR_POSES,
    # xArm7: leaning back 0.3 rad (q2 = 0 aligns joints 1 and 3), elbow 1.0 rad, wrist 1.3 rad.
    "xarm7": RobotPoses(
        ready=(0.0, -0.3, 0.0, 1.0, 0.0, 1.3, 0.0),
        target=(0.8, -0.1, 0.35, 1.35, 0.3, 1.65, -0.485),
        step=(0.5, 0.15, 0.2, 0.25, 0.2, 0.2, 0.3),
        reach=(-0.6, 0.25, 0.0, 1.1, 0.0, 0.85, 0.0),
        turn_rad=1.2,
        sine_amplitude=(0.4, 0.2, 0.3, 0.3, 0.4, 0.3, 0.4),
        sine_frequency_hz=(0.12, 0.15, 0.18, 0.2, 0.22, 0.24, 0.25),
        source="tuned",
    ),
}


def floats(x: FloatArray) -> tuple[float, ...]:
    """An (n,) array as a tuple of Python floats (the frozen dataclasses' field type)."""
    return tuple(float(v) for v in x)


def is_panda(robot: RobotModel) -> bool:
    """The built-in Panda (its table and presets apply), by name and joint names."""
    return robot.name == "panda" and robot.joint_names == PANDA_JOINTS


def _tuned(robot: RobotModel) -> RobotPoses | None:
    poses = _TUNED_POSES.get(robot.name)
    if poses is None or len(poses.ready) != robot.n:
        return None
    if robot.name == "panda" and not is_panda(robot):
        return None
    return poses


def _mass_diagonal(robot: RobotModel, q: FloatArray) -> FloatArray:
    M = pin.crba(robot.model, robot.data, q)
    return np.array(np.diag(M), dtype=np.float64)


def effort_or_fallback(robot: RobotModel, q_ready: FloatArray) -> FloatArray:
    """Effort limits [Nm], (n,); a missing one (0, inf, nan) becomes max(4 |g_i(q_ready)|, 10 Nm)."""
    tau = robot.effort_limit
    g = np.abs(np.array(pin.computeGeneralizedGravity(robot.model, robot.data, q_ready)))
    fallback = np.maximum(4.0 * g, MISSING_EFFORT_FLOOR_NM)
    return np.where(np.isfinite(tau) & (tau > 0), tau, fallback)


def derived_joint_defaults(robot: RobotModel, q_ready: FloatArray) -> JointDefaults:
    """The rule of the module docstring, for any arm (the Panda's own table aside)."""
    tau = effort_or_fallback(robot, q_ready)
    m = _mass_diagonal(robot, q_ready)
    kp = tau / PD_DEFLECTION_RAD
    kd = 2.0 * np.sqrt(kp * m)
    K_J = tau / JOINT_DEFLECTION_RAD
    B = tau / MOTOR_ACCELERATION
    kp_flex = B * MOTOR_BANDWIDTH**2
    kd_flex = 2.0 * B * MOTOR_BANDWIDTH

    return JointDefaults(
        floats(kp),
        floats(kd),
        floats(kp_flex),
        floats(kd_flex),
        floats(K_J),
        floats(B),
        rule="derived: K_p = tau_max/0.15 rad, K_d = 2 sqrt(K_p M_ii), K_J = tau_max/0.01 rad, "
        "B = tau_max/(150 rad/s^2), motor PD 50 rad/s critical on B",
    )


def _within(robot: RobotModel, q: FloatArray, margin: float = 0.05) -> bool:
    lo, hi = robot.lower_limit, robot.upper_limit
    return bool(np.all(q >= lo + margin) and np.all(q <= hi - margin))


def _pose_score(robot: RobotModel, q: FloatArray) -> float:
    """Smallest singular value of the last joint's Jacobian (world-aligned), or -1 when the
    arm dips below its first joint's height."""
    model, data = robot.model, robot.data
    pin.computeJointJacobians(model, data, q)
    z = np.array([data.oMi[j].translation[2] for j in range(1, model.njoints)])
    if np.any(z[1:] < z[0] - 1e-9):
        return -1.0
    J = pin.getJointJacobian(model, data, model.njoints - 1, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    if J.size == 0 or not np.all(np.isfinite(J)):
        return -1.0  # no joint, or a pose the kinematics cannot evaluate: never the best
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[min(robot.n, 6, s.size) - 1])


def search_ready_pose(robot: RobotModel, candidates: int = 256) -> FloatArray:
    """A ready pose for an arm without a tuned one: the best of `candidates` deterministic draws.

    Each joint is drawn uniformly in the middle 60 % of its range (limits clipped to +-pi);
    kept are poses whose joint origins all stay at or above joint 1's height; the one whose
    last-joint Jacobian has the largest smallest singular value wins (farthest from singular).
    """
    if robot.n == 0:
        raise ModelError(f"robot '{robot.name}' has no joints to move; pass a URDF of an arm")
    # limits clipped to +-pi; a NaN or reversed limit (a degenerate URDF) counts as +-pi too
    lo = np.where(np.isfinite(robot.lower_limit), np.maximum(robot.lower_limit, -math.pi), -math.pi)
    hi = np.where(np.isfinite(robot.upper_limit), np.minimum(robot.upper_limit, math.pi), math.pi)
    lo, hi = np.where(lo < hi, lo, -math.pi), np.where(lo < hi, hi, math.pi)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    rng = np.random.default_rng(0)
    draws = mid + 0.6 * half * rng.uniform(-1.0, 1.0, size=(candidates, robot.n))
    draws = np.vstack([mid[None, :], draws])
    scores = np.array([_pose_score(robot, q) for q in draws])
    return np.asarray(draws[int(np.argmax(scores))], dtype=np.float64)


def _searched_poses(robot: RobotModel) -> RobotPoses:
    n = robot.n
    ready = search_ready_pose(robot)
    lo, hi = robot.lower_limit, robot.upper_limit
    # a 0.3 rad step on every joint, towards the middle of its range
    step = np.where(ready + 0.3 <= np.minimum(hi, math.pi) - 0.05, 0.3, -0.3)
    target = ready + step
    reach = ready.copy()
    turn = 1.2
    if n:
        reach[0] = ready[0] - 0.5 * turn
        if reach[0] < lo[0] or reach[0] + turn > hi[0]:
            turn = 0.0  # joint 1 cannot turn: the orthogonal-force preset is left out
            reach[0] = ready[0]

    return RobotPoses(
        ready=floats(ready),
        target=floats(target),
        step=floats(0.5 * step),
        reach=floats(reach),
        turn_rad=turn,
        sine_amplitude=(0.25,) * n,
        sine_frequency_hz=floats(np.linspace(0.12, 0.25, n)),
        source="searched",
    )


_CACHE: dict[tuple[object, ...], RobotDefaults] = {}


def robot_defaults(robot: RobotModel) -> RobotDefaults:
    """Poses and joint parameters the simulator uses for `robot` when a Scenario leaves them None."""
    key = (
        robot.name,
        robot.joint_names,
        tuple(robot.effort_limit),
        tuple(robot.lower_limit),
        tuple(robot.upper_limit),
        tuple(float(i.mass) for i in robot.model.inertias),
    )
    cached = _CACHE.get(key)
    if cached is not None:
        return cached
    poses = _tuned(robot) or _searched_poses(robot)
    if is_panda(robot):
        joints = JointDefaults(
            DEFAULT_KP,
            DEFAULT_KD,
            DEFAULT_KP_FLEX,
            DEFAULT_KD_FLEX,
            DEFAULT_KJ,
            DEFAULT_B,
            rule="panda table: Franka joint-impedance gains, LWR-like K_J and B",
        )
    else:
        joints = derived_joint_defaults(robot, np.asarray(poses.ready, dtype=np.float64))
    out = RobotDefaults(robot.name, poses, joints)
    _CACHE[key] = out
    return out
