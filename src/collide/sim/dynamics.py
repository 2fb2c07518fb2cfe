"""Forward dynamics of the simulated robot: rigid (eq. 5) or flexible joints (eqs. 16-17).

Rigid:     M(q) q'' + C(q, q') q' + g(q) = tau_m + tau_ext - tau_F,q(q') + tau_HD        (5)
Flexible:  M(q) q'' + C(q, q') q' + g(q) = tau_J + tau_ext - tau_F,q(q') + tau_HD       (16)
           B theta'' + tau_J = tau_m - tau_F,theta(theta'),   tau_J = K_J (theta - q)  (17), (14)
tau_ext = J_c(q)^T f for every contact (eq. 6); Pinocchio's ABA takes the forces as wrenches in
each joint's local frame. The controller (PD + gravity of the NOMINAL model, evaluated inside
every RK4 stage, i.e. at the internal rate) tracks the desired trajectory; the TRUE model may
carry a heavier end effector (Effects.ee_mass_factor). The log samples the internal trajectory.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.errors import ConfigError
from collide.robot import RobotModel, example_robot_data_share, load_robot
from collide.signals import Contact, GroundTruth, Recording
from collide.sim.effects import measure
from collide.sim.geometry import (
    choose_point,
    joint_torque_of_force,
    link_surface,
    resolve_link,
)
from collide.sim.scenario import Effects, Scenario

FloatArray = npt.NDArray[np.float64]

LOG_START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: fixed, so files are reproducible
FRICTION_VELOCITY = 0.02  # rad/s: Coulomb friction smoothed as tanh(v / v_s), keeps the ODE non-stiff
STEP_RESOLUTION = 0.5  # largest omega * dt (and damping rate * dt) the integrator step may take
_HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@dataclass(frozen=True)
class SimulationResult:
    """A simulated run.

    recording: logged signals (after the measurement effects) on the uniform log clock, with
        ground_truth (contacts, tau_ext (N, n)) and meta.
    true_signals: the same signals before the measurement effects, name -> (N, n).
    internal_dt_s: integration step; wall_time_s: time the integration took.
    """

    scenario: Scenario
    recording: Recording
    true_signals: Mapping[str, FloatArray] = field(default_factory=dict)
    internal_dt_s: float = 0.0
    wall_time_s: float = 0.0


@dataclass(frozen=True)
class _ResolvedContact:
    joint: int
    point_joint: FloatArray  # (3,) in the joint frame
    force_peak_world: FloatArray  # (3,)
    spec_index: int


def hand_inertia(robot: RobotModel) -> pin.Inertia:
    """Inertia of the Panda hand and fingers, in the frame of joint 7 (from the URDF inertials)."""
    share = example_robot_data_share()
    urdf = share / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"
    root = ET.parse(urdf).getroot()
    total = pin.Inertia.Zero()
    for link in root.findall("link"):
        name = link.get("name")
        inertial = link.find("inertial")
        if name not in _HAND_LINKS or inertial is None:
            continue
        mass = float(inertial.find("mass").get("value"))  # type: ignore[union-attr, arg-type]
        origin = inertial.find("origin")
        com = np.fromstring(origin.get("xyz", "0 0 0"), sep=" ") if origin is not None else np.zeros(3)
        i = inertial.find("inertia").attrib  # type: ignore[union-attr]
        I = np.array(
            [
                [float(i["ixx"]), float(i["ixy"]), float(i["ixz"])],
                [float(i["ixy"]), float(i["iyy"]), float(i["iyz"])],
                [float(i["ixz"]), float(i["iyz"]), float(i["izz"])],
            ]
        )
        frame = robot.model.frames[robot.model.getFrameId(name)]
        total = total + frame.placement.act(pin.Inertia(mass, com, I))
    return total


def end_effector_inertia(robot: RobotModel) -> pin.Inertia:
    """The end effector whose mass Effects.ee_mass_factor scales, in the frame of joint n.

    Panda: the hand and fingers (hand_inertia). Any other arm: the whole last body (link n and
    every link fixed to it, e.g. a UR's ee_link), as the model lumps it into joint n.
    """
    if robot.name == "panda" and robot.n == 7:
        return hand_inertia(robot)
    return robot.model.inertias[robot.model.njoints - 1].copy()


def true_robot(nominal: RobotModel, ee_mass_factor: float) -> RobotModel:
    """The simulated robot: the nominal model, with the end effector's inertia scaled by ee_mass_factor."""
    if ee_mass_factor == 1.0:
        return nominal
    if ee_mass_factor <= 0.0:
        raise ConfigError(f"ee_mass_factor must be > 0, got {ee_mass_factor}")
    model = nominal.model.copy()
    extra = end_effector_inertia(nominal)
    scale = ee_mass_factor - 1.0
    scaled = pin.Inertia(extra.mass * scale, extra.lever, extra.inertia * scale)
    model.inertias[model.njoints - 1] = model.inertias[model.njoints - 1] + scaled
    return RobotModel(
        name=nominal.name + "-true",
        model=model,
        collision_model=nominal.collision_model,
        joint_names=nominal.joint_names,
        link_frames=nominal.link_frames,
    )


def _gravity(robot: RobotModel, q: FloatArray) -> FloatArray:
    """g(q) for one configuration (n,) (RobotModel.gravity batches (N, n) and squeezes N = 1)."""
    return np.array(pin.computeGeneralizedGravity(robot.model, robot.data, q))


def _equilibrium(
    scenario: Scenario,
    nominal: RobotModel,
    true: RobotModel,
    q_d: FloatArray,
    kp: FloatArray,
    g_nom_d: FloatArray,
    ripple: Callable[[FloatArray], FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """Rest state of the closed loop at q_d(0), so a log starts without a transient: (q, theta).

    The heavier true hand sags the arm and the ripple torque tau_HD(motor angle) pushes it;
    friction vanishes at rest. A fixed-point iteration (a contraction while the ripple's
    stiffness 2 N A stays below K_p).
    """
    q = q_d.copy()
    theta = q_d.copy()
    if scenario.flexible:
        K, _ = scenario.flexible_parameters(nominal)
        theta_d = q_d + g_nom_d / K
        for _ in range(200):
            load = _gravity(true, q) - ripple(theta)  # = K_J (theta - q) at rest, eq. 16
            theta = theta_d - (load - g_nom_d) / kp  # eq. 17 at rest
            q = theta - load / K
    else:
        for _ in range(200):
            q = q_d - (_gravity(true, q) - _gravity(nominal, q) - ripple(q)) / kp
    return q, theta


def _steps_per_sample(
    scenario: Scenario, true: RobotModel, q0: FloatArray, kp: FloatArray, kd: FloatArray, K: FloatArray, B: FloatArray
) -> tuple[int, float]:
    """Substeps per log period so that dt <= dt_internal_s and max(omega_max, damping rate) dt <= 0.5.

    At 0.5 RK4's growth factor matches exp(z) to 1e-4 on a decaying mode and its phase error on
    an oscillation is ~1e-4 rad per step: the joint oscillation and the fast PD modes are resolved.
    """
    M = pin.crba(true.model, true.data, q0)
    M = np.triu(M) + np.triu(M, 1).T
    n = true.n
    if scenario.flexible:
        Mbig = np.block([[M, np.zeros((n, n))], [np.zeros((n, n)), np.diag(B)]])
        Kbig = np.block([[np.diag(K), -np.diag(K)], [-np.diag(K), np.diag(K + kp)]])
        Dbig = np.block([[np.zeros((n, n)), np.zeros((n, n))], [np.zeros((n, n)), np.diag(kd)]])
    else:
        Mbig, Kbig, Dbig = M, np.diag(kp), np.diag(kd)
    Minv = np.linalg.inv(Mbig)
    omega = math.sqrt(max(np.linalg.eigvals(Minv @ Kbig).real.max(), 0.0))
    damping = float(np.linalg.eigvals(Minv @ Dbig).real.max())
    rate = max(omega, damping)
    log_dt = 1.0 / scenario.rate_hz
    h_max = min(scenario.dt_internal_s, STEP_RESOLUTION / rate if rate > 0 else scenario.dt_internal_s)
    return max(1, math.ceil(log_dt / h_max - 1e-9)), omega


Derivative = Callable[[int, FloatArray], FloatArray]  # (half-grid index, state x) -> dx/dt


@dataclass(frozen=True)
class _Clock:
    """The log clock and the integrator's: n_log samples, sub RK4 steps of h per log period.

    t_half holds every RK4 stage time t, t + h/2, t + h on one grid of step h/2: stage k of
    step s is index 2 s + (0, 1, 1, 2), and log sample k is index 2 k sub.
    """

    n_log: int
    sub: int
    h: float
    omega: float  # highest closed-loop frequency [rad/s] the step rule resolved
    t_half: FloatArray

    @property
    def n_steps(self) -> int:
        return (self.n_log - 1) * self.sub

    @property
    def log_index(self) -> npt.NDArray[np.intp]:
        """Half-grid index of each log sample, (n_log,)."""
        return np.arange(self.n_log) * 2 * self.sub


def _clock(
    scenario: Scenario, true: RobotModel, q0: FloatArray, kp: FloatArray, kd: FloatArray, K: FloatArray, B: FloatArray
) -> _Clock:
    """The clocks of the run: log samples at scenario.rate_hz, RK4 steps by _steps_per_sample."""
    n_log = int(math.floor(scenario.duration_s * scenario.rate_hz + 1e-9)) + 1
    sub, omega = _steps_per_sample(scenario, true, q0, kp, kd, K, B)
    h = (1.0 / scenario.rate_hz) / sub
    t_half: FloatArray = np.arange(2 * (n_log - 1) * sub + 1, dtype=np.float64) * (0.5 * h)
    return _Clock(n_log=n_log, sub=sub, h=h, omega=omega, t_half=t_half)


def _resolve_contacts(
    scenario: Scenario, nominal: RobotModel, t_half: FloatArray
) -> tuple[list[_ResolvedContact], FloatArray]:
    """Contact points (joint frame) and peak forces (world), and the force profiles on the half grid.

    Each point and direction is fixed at the desired configuration q_d(t_start): drawn on the
    link's collision mesh (choose_point, seeded per contact) or, for a given point, snapped to
    the mesh with the force along the inward normal unless a direction is given. Returns the
    contacts and profiles (n_contacts, len(t_half)) in [0, 1].
    """
    resolved: list[_ResolvedContact] = []
    profiles = np.zeros((len(scenario.contacts), t_half.shape[0]))
    for c_idx, spec in enumerate(scenario.contacts):
        joint = resolve_link(nominal, spec.link)
        surface = link_surface(nominal, joint)
        rng_c = np.random.default_rng([scenario.seed, 1, c_idx])
        q_start = scenario.trajectory.evaluate(np.array([spec.t_start_s]))[0][0]
        direction = None if spec.direction_world is None else np.asarray(spec.direction_world, dtype=np.float64)
        if spec.point is None:
            point, d = choose_point(nominal, surface, q_start, direction, rng_c)
        else:
            frame = nominal.model.frames[nominal.link_frame_id(joint)]  # the point is given in the link frame
            point, k = surface.closest(frame.placement.act(np.asarray(spec.point, dtype=np.float64)))
            pin.forwardKinematics(nominal.model, nominal.data, q_start)
            normal_world = nominal.data.oMi[joint].rotation @ surface.normals[k]
            d = -normal_world if direction is None else direction / np.linalg.norm(direction)
        resolved.append(_ResolvedContact(joint, point, spec.peak_force_n * d, c_idx))
        profiles[c_idx] = spec.profile_at(t_half)
    return resolved, profiles


@dataclass(frozen=True)
class _SetPoint:
    """The rigid controller's reference q_d, q_d' at every half-grid time (its g_nom is taken at q)."""

    pos: FloatArray
    vel: FloatArray


@dataclass(frozen=True)
class _MotorSetPoint:
    """The flexible controller's reference theta_d, theta_d' and feedforward g_nom(q_d) at every half-grid time."""

    pos: FloatArray
    vel: FloatArray
    gravity: FloatArray


def _motor_set_point(nominal: RobotModel, qd: FloatArray, dqd: FloatArray, K: FloatArray) -> _MotorSetPoint:
    """The flexible-joint motor set point theta_d = q_d + K_J^-1 g_nom(q_d) and its rate.

    At rest eq. (16) gives tau_J = K_J (theta - q) = g(q) (eq. 14), so this theta_d holds q_d
    on the nominal model. dtheta_d = dq_d + K_J^-1 (dg/dq) dq_d, the directional derivative of
    g by a central difference (analytic in t, so the log does not depend on the step).
    """
    g_nom = nominal.gravity(qd)
    eps = 1e-6
    dg = (nominal.gravity(qd + eps * dqd) - nominal.gravity(qd - eps * dqd)) / (2 * eps)
    return _MotorSetPoint(pos=qd + g_nom / K, vel=dqd + dg / K, gravity=g_nom)


def _pd_gravity(
    kp: FloatArray,
    kd: FloatArray,
    pos_d: FloatArray,
    pos: FloatArray,
    vel_d: FloatArray,
    vel: FloatArray,
    g: FloatArray,
) -> FloatArray:
    """The controller's motor torque tau_m = K_p (x_d - x) + K_d (x_d' - x') + g_nom.

    x = q (rigid, eq. 5: g_nom(q)) or theta (flexible, eq. 17: g_nom(q_d)); shapes broadcast,
    so one sample (n,) inside the dynamics and the whole log (N, n) give the same numbers.
    """
    return kp * (pos_d - pos) + kd * (vel_d - vel) + g


@dataclass(frozen=True)
class _Ripple:
    """Harmonic-drive ripple tau_HD = A sin(2 N theta + phi) (Section VII-B, effect 3).

    A = Effects.ripple_nm, at twice the motor-side frequency (N the gear ratio, theta the link-
    side motor angle), one seeded phase phi per joint.
    """

    amplitude: float
    frequency: float  # 2 N, rad of ripple per rad of motor angle (link side)
    phase: FloatArray

    def __call__(self, motor_pos: FloatArray) -> FloatArray:
        if not self.amplitude:
            return np.zeros(self.phase.shape[0])
        return self.amplitude * np.sin(self.frequency * motor_pos + self.phase)


def _ripple(effects: Effects, seed: int, n: int) -> _Ripple:
    """The ripple of the run; its phases come from their own stream, so switching it on moves nothing else."""
    phase = np.random.default_rng([seed, 3]).uniform(0.0, 2.0 * math.pi, n)
    return _Ripple(amplitude=effects.ripple_nm, frequency=2.0 * effects.gear_ratio, phase=phase)


def _coulomb(friction_nm: float, velocity: FloatArray) -> FloatArray:
    """Coulomb friction tau_F = F_c tanh(v / v_s), smoothed over v_s = FRICTION_VELOCITY (eqs. 5, 17)."""
    return friction_nm * np.tanh(velocity / FRICTION_VELOCITY)


def _link_disturbance(friction_nm: float, ripple: _Ripple, v: FloatArray, motor_pos: FloatArray) -> FloatArray:
    """Joint torque the link sees besides the drive: -tau_F,q(q') + tau_HD(theta) in eqs. (5) and (16)."""
    tau = np.zeros(v.shape[0])
    if friction_nm:
        tau -= _coulomb(friction_nm, v)
    if ripple.amplitude:
        tau += ripple(motor_pos)
    return tau


_ZERO_FORCE = pin.Force.Zero()
_ZERO3 = np.zeros(3)


class _ContactWrenches:
    """External forces for Pinocchio's ABA: tau_ext = J_c(q)^T f (eq. 6) as joint-frame wrenches.

    Pinocchio applies f_ext[j] in joint j's local frame: a force f at point p of that frame is
    the wrench (f, p x f) at the joint origin. Called with a half-grid index; returns None when
    no contact is active there (ABA without forces, the same numbers and faster).
    """

    def __init__(self, true: RobotModel, resolved: list[_ResolvedContact], profiles: FloatArray) -> None:
        self.model, self.data = true.model, true.data
        self.resolved = resolved
        self.profiles = profiles
        n_half = profiles.shape[1]
        self.active = np.asarray(profiles.any(axis=0), dtype=bool) if resolved else np.zeros(n_half, dtype=bool)
        self.at_point = [pin.SE3(np.eye(3), c.point_joint) for c in resolved]  # carries f to the joint origin
        self.fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            self.fext.append(pin.Force.Zero())
        self.touched: list[int] = []

    def __call__(self, i: int, q: FloatArray) -> pin.StdVec_Force | None:
        if not self.active[i]:  # the common case first: no contact at this stage
            return None
        pin.forwardKinematics(self.model, self.data, q)
        fext, touched = self.fext, self.touched
        for j in touched:
            fext[j] = _ZERO_FORCE
        touched.clear()
        for c, X in zip(self.resolved, self.at_point):
            s = self.profiles[c.spec_index, i]
            if s == 0.0:
                continue
            f_local = self.data.oMi[c.joint].rotation.T @ (s * c.force_peak_world)
            w = X.act(pin.Force(f_local, _ZERO3))
            fext[c.joint] = fext[c.joint] + w if c.joint in touched else w
            touched.append(c.joint)
        return fext


def _rigid_derivative(
    true: RobotModel,
    nominal: RobotModel,
    set_point: _SetPoint | None,
    kp: FloatArray,
    kd: FloatArray,
    friction_nm: float,
    ripple: _Ripple,
    wrenches: _ContactWrenches,
) -> Derivative:
    """dx/dt for x = (q, q') of the rigid robot, eq. (5).

    tau_m = K_p (q_d - q) + K_d (q_d' - q') + g_nom(q) (none without a controller, set_point
    None); the link adds -tau_F,q(q') and the ripple tau_HD(q) (a rigid joint: theta = q).
    """
    n = true.n
    tm, td = true.model, true.data
    nm, nd = nominal.model, nominal.data
    q_d, dq_d = (set_point.pos, set_point.vel) if set_point is not None else (None, None)

    def deriv(i: int, x: FloatArray) -> FloatArray:
        q, v = x[:n], x[n:]
        if q_d is not None and dq_d is not None:
            tau_m = _pd_gravity(kp, kd, q_d[i], q, dq_d[i], v, pin.computeGeneralizedGravity(nm, nd, q))
        else:
            tau_m = np.zeros(n)
        tau = tau_m + _link_disturbance(friction_nm, ripple, v, q)
        f = wrenches(i, q)
        a = pin.aba(tm, td, q, v, tau, f) if f is not None else pin.aba(tm, td, q, v, tau)  # q'' of (5)
        return np.concatenate([v, a])

    return deriv


def _flexible_derivative(
    true: RobotModel,
    set_point: _MotorSetPoint | None,
    kp: FloatArray,
    kd: FloatArray,
    K: FloatArray,
    B: FloatArray,
    friction_nm: tuple[float, float],
    ripple: _Ripple,
    wrenches: _ContactWrenches,
) -> Derivative:
    """dx/dt for x = (q, q', theta, theta') of the flexible-joint robot, eqs. (14), (16), (17).

    Link (16): driven by tau_J = K_J (theta - q) (14), minus tau_F,q(q'), plus tau_HD(theta).
    Motor (17): B theta'' = tau_m - tau_J - tau_F,theta(theta'), with tau_m = K_p (theta_d -
    theta) + K_d (theta_d' - theta') + g_nom(q_d) (none without a controller).
    friction_nm: (link, motor) Coulomb levels.
    """
    n = true.n
    tm, td = true.model, true.data
    fric_link, fric_motor = friction_nm
    zero_n = np.zeros(n)
    th_d, dth_d, g_d = (
        (set_point.pos, set_point.vel, set_point.gravity) if set_point is not None else (None, None, None)
    )

    def deriv(i: int, x: FloatArray) -> FloatArray:
        q, v, th, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_J = K * (th - q)  # (14)
        if th_d is not None and dth_d is not None and g_d is not None:
            tau_m = _pd_gravity(kp, kd, th_d[i], th, dth_d[i], w, g_d[i])
        else:
            tau_m = zero_n
        tau_link = tau_J + _link_disturbance(fric_link, ripple, v, th)
        f = wrenches(i, q)
        a = pin.aba(tm, td, q, v, tau_link, f) if f is not None else pin.aba(tm, td, q, v, tau_link)  # q'' of (16)
        tau_F = _coulomb(fric_motor, w) if fric_motor else 0.0
        dw = (tau_m - tau_J - tau_F) / B  # (17)
        return np.concatenate([v, a, w, dw])

    return deriv


def _integrate(deriv: Derivative, x0: FloatArray, clock: _Clock) -> tuple[FloatArray, float]:
    """Classic RK4 at step h on the half grid; keeps every sub-th state: (n_log, len(x)) and the wall time.

    Raises:
        ConfigError: the state left the finite numbers (gains or forces too large for the step).
    """
    h, sub = clock.h, clock.sub
    half = 0.5 * h
    states = np.empty((clock.n_log, x0.shape[0]))
    states[0] = x0
    x = x0
    start = time.perf_counter()
    for s in range(clock.n_steps):
        i = 2 * s
        k1 = deriv(i, x)
        k2 = deriv(i + 1, x + half * k1)
        k3 = deriv(i + 1, x + half * k2)
        k4 = deriv(i + 2, x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if not np.all(np.isfinite(x)):
            raise ConfigError(f"simulation diverged at t = {(s + 1) * h:.4f} s; lower the gains or the contact force")
        if (s + 1) % sub == 0:
            states[(s + 1) // sub] = x
    return states, time.perf_counter() - start


def _true_signals(
    scenario: Scenario,
    nominal: RobotModel,
    states: FloatArray,
    t_s: FloatArray,
    idx_h: npt.NDArray[np.intp],
    set_point: _SetPoint | _MotorSetPoint | None,
    kp: FloatArray,
    kd: FloatArray,
    K: FloatArray,
) -> dict[str, FloatArray]:
    """The true signals at the log samples, each (N, n): q, dq, the desired trajectory, tau_m;
    flexible adds theta, dtheta and tau_J = K_J (theta - q) (14). tau_m is the controller's
    torque on the logged state (_pd_gravity), 0 without a controller."""
    n = nominal.n
    q, dq = states[:, :n], states[:, n : 2 * n]
    q_d, dq_d, ddq_d = scenario.trajectory.evaluate(t_s)
    sig: dict[str, FloatArray] = {"q": q, "dq": dq, "q_d": q_d, "dq_d": dq_d, "ddq_d": ddq_d}
    if scenario.flexible:
        theta, dtheta = states[:, 2 * n : 3 * n], states[:, 3 * n :]
        sig["theta"], sig["dtheta"] = theta, dtheta
        sig["tau_J"] = K * (theta - q)
        if isinstance(set_point, _MotorSetPoint):
            sp = set_point
            sig["tau_m"] = _pd_gravity(kp, kd, sp.pos[idx_h], theta, sp.vel[idx_h], dtheta, sp.gravity[idx_h])
        else:
            sig["tau_m"] = np.zeros_like(q)
    elif set_point is not None:
        sig["tau_m"] = _pd_gravity(kp, kd, q_d, q, dq_d, dq, nominal.gravity(q))
    else:
        sig["tau_m"] = np.zeros_like(q)
    return sig


def _external_torque(
    true: RobotModel, resolved: list[_ResolvedContact], profiles: FloatArray, q: FloatArray, idx_h: npt.NDArray[np.intp]
) -> FloatArray:
    """Ground truth tau_ext = sum over contacts of J_c(q)^T f (eq. 6) at every log sample, (N, n)."""
    tau_ext = np.zeros((q.shape[0], true.n))
    for c in resolved:
        prof = profiles[c.spec_index, idx_h]
        for k_s in np.flatnonzero(prof):
            k = int(k_s)
            tau_ext[k] += joint_torque_of_force(
                true.model, true.data, q[k], c.joint, c.point_joint, prof[k] * c.force_peak_world
            )
    return tau_ext


def _contacts_truth(
    scenario: Scenario, nominal: RobotModel, true: RobotModel, resolved: list[_ResolvedContact], q: FloatArray
) -> tuple[Contact, ...]:
    """The ground-truth contacts: link, point in the link frame and in the world at the force peak, force."""
    out: list[Contact] = []
    tm, td = true.model, true.data
    for c in resolved:
        spec = scenario.contacts[c.spec_index]
        k_peak = int(np.clip(round(spec.t_peak_s * scenario.rate_hz), 0, q.shape[0] - 1))
        pin.forwardKinematics(tm, td, q[k_peak])
        frame = nominal.model.frames[nominal.link_frame_id(c.joint)]
        out.append(
            Contact(
                t_start_s=spec.t_start_s,
                t_end_s=spec.t_end_s,
                link=nominal.link_frames[c.joint - 1],
                link_index=c.joint,
                point_world_m=tuple(float(v) for v in td.oMi[c.joint].act(c.point_joint)),  # type: ignore[arg-type]
                point_link_m=tuple(float(v) for v in frame.placement.actInv(c.point_joint)),  # type: ignore[arg-type]
                force_world_n=tuple(float(v) for v in c.force_peak_world),  # type: ignore[arg-type]
                profile=spec.profile,
            )
        )
    return tuple(out)


def _run_meta(scenario: Scenario, K: FloatArray, B: FloatArray, clock: _Clock) -> dict[str, Any]:
    """The run's metadata (Recording.meta and GroundTruth.meta)."""
    flexible = scenario.flexible
    return {
        "layout": "flexible" if flexible else "rigid",
        "scenario": scenario.name,
        "seed": scenario.seed,
        "robot": scenario.robot,
        "flexible": flexible,
        "effects": scenario.effects.as_dict(),
        "joint_stiffness": tuple(float(v) for v in K) if flexible else None,
        "motor_inertia": tuple(float(v) for v in B) if flexible else None,
        "internal_dt_s": clock.h,
        "omega_max_rad_s": clock.omega,
    }


def simulate(scenario: Scenario, seed: int | None = None, robot: RobotModel | None = None) -> SimulationResult:
    """Integrate the scenario and return the logged recording with its ground truth.

    The steps: clocks (_clock), contacts on the link meshes (_resolve_contacts), the controller's
    set point, the rest state (_equilibrium), RK4 on eq. (5) or (14), (16), (17) (_integrate),
    the true signals and tau_ext = J_c^T f (eq. 6), then the sensors (effects.measure).

    Args:
        scenario: what to simulate (see Scenario); PRESETS holds ready ones.
        seed: overrides scenario.seed (contact points, noise, ripple phases).
        robot: the nominal model (default: load_robot(scenario.robot)); any fixed-base arm,
            e.g. collide.robot.load_urdf(...). Its name replaces scenario.robot.

    Returns:
        SimulationResult whose scenario is the one run: robot name, trajectory poses, gains,
        K_J and B filled in from the robot's defaults (collide.sim.robots) where they were None.

    Raises:
        ConfigError: inconsistent scenario (rate, contact interval, link, sizes).
        ModelError: the robot cannot be loaded or lacks collision meshes.
    """
    if seed is not None:
        scenario = replace(scenario, seed=int(seed))
    nominal = robot if robot is not None else load_robot(scenario.robot)
    n = nominal.n
    scenario.validate(n)
    scenario = scenario.resolved(nominal)
    effects = scenario.effects
    true = true_robot(nominal, effects.ee_mass_factor)
    kp, kd = scenario.gains(nominal)
    K, B = scenario.flexible_parameters(nominal)
    flexible = scenario.flexible
    controlled = scenario.controller == "pd"

    q_d0 = scenario.trajectory.evaluate(np.zeros(1))[0][0]
    clock = _clock(scenario, true, q_d0, kp, kd, K, B)
    qd_h, dqd_h, _ = scenario.trajectory.evaluate(clock.t_half)
    resolved, profiles = _resolve_contacts(scenario, nominal, clock.t_half)
    ripple = _ripple(effects, scenario.seed, n)
    rigid_set_point = _SetPoint(qd_h, dqd_h) if controlled and not flexible else None
    motor_set_point = _motor_set_point(nominal, qd_h, dqd_h, K) if controlled and flexible else None

    if controlled:
        q0, theta0 = _equilibrium(scenario, nominal, true, q_d0, kp, _gravity(nominal, q_d0), ripple)
    else:  # no controller: released from q_d(0) with the springs relaxed
        q0, theta0 = q_d0.copy(), q_d0.copy()
    wrenches = _ContactWrenches(true, resolved, profiles)
    if flexible:
        x0 = np.concatenate([q0, np.zeros(n), theta0, np.zeros(n)])
        friction = (effects.link_friction_nm, effects.motor_friction_nm)
        deriv = _flexible_derivative(true, motor_set_point, kp, kd, K, B, friction, ripple, wrenches)
    else:
        x0 = np.concatenate([q0, np.zeros(n)])
        deriv = _rigid_derivative(true, nominal, rigid_set_point, kp, kd, effects.link_friction_nm, ripple, wrenches)
    states, wall = _integrate(deriv, x0, clock)

    idx_h = clock.log_index
    t_s: FloatArray = clock.t_half[idx_h]
    true_sig = _true_signals(scenario, nominal, states, t_s, idx_h, motor_set_point or rigid_set_point, kp, kd, K)
    q = true_sig["q"]
    tau_ext = _external_torque(true, resolved, profiles, q, idx_h)
    contacts = _contacts_truth(scenario, nominal, true, resolved, q)

    # the sensors (Section VII-B): on tau_J when the joints are flexible, else on tau_m
    torque_name = "tau_J" if flexible else "tau_m"
    logged = measure(
        effects, t_s, true_sig, torque_name, nominal.effort_limit, np.random.default_rng([scenario.seed, 2])
    )

    meta = _run_meta(scenario, K, B, clock)
    recording = Recording(
        t_ns=LOG_START_NS + np.round(t_s * 1e9).astype(np.int64),
        signals=logged,
        joint_names=nominal.joint_names,
        path=f"simulate:{scenario.name}",
        sources={name: "simulate" for name in logged},
        time_source="log",
        ground_truth=GroundTruth(contacts=contacts, tau_ext=tau_ext, meta=meta),
        meta=meta,
    )
    return SimulationResult(scenario, recording, true_sig, clock.h, wall)
