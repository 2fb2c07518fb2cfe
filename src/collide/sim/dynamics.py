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
from collide.sim.scenario import Scenario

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


def simulate(scenario: Scenario, seed: int | None = None, robot: RobotModel | None = None) -> SimulationResult:
    """Integrate the scenario and return the logged recording with its ground truth.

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

    # ---- clocks ----
    n_log = int(math.floor(scenario.duration_s * scenario.rate_hz + 1e-9)) + 1
    log_dt = 1.0 / scenario.rate_hz
    q_d0 = scenario.trajectory.evaluate(np.zeros(1))[0][0]
    sub, omega = _steps_per_sample(scenario, true, q_d0, kp, kd, K, B)
    h = log_dt / sub
    n_steps = (n_log - 1) * sub
    t_half: FloatArray = np.arange(2 * n_steps + 1, dtype=np.float64) * (0.5 * h)  # RK4 stage times: t, t + h/2, t + h
    qd_h, dqd_h, _ = scenario.trajectory.evaluate(t_half)

    # ---- contacts: points and directions at the desired configuration at contact start ----
    resolved: list[_ResolvedContact] = []
    contacts_out: list[Contact] = []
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

    # ---- effects acting in the dynamics ----
    rng_phase = np.random.default_rng([scenario.seed, 3])
    ripple_phase = rng_phase.uniform(0.0, 2.0 * math.pi, n)
    ripple_a, ripple_w = effects.ripple_nm, 2.0 * effects.gear_ratio
    fric_link, fric_motor = effects.link_friction_nm, effects.motor_friction_nm if flexible else 0.0
    controlled = scenario.controller == "pd"

    # flexible: theta_d = q_d + K^-1 g_nom(q_d) (gravity-compensated motor set point)
    if flexible:
        g_nom_h = nominal.gravity(qd_h)
        thd_h = qd_h + g_nom_h / K
        # dtheta_d/dt = dq_d + K^-1 (dg/dq) dq_d, the directional derivative by a central difference
        eps = 1e-6
        dg = (nominal.gravity(qd_h + eps * dqd_h) - nominal.gravity(qd_h - eps * dqd_h)) / (2 * eps)
        dthd_h = dqd_h + dg / K

    def ripple(motor_pos: FloatArray) -> FloatArray:
        return ripple_a * np.sin(ripple_w * motor_pos + ripple_phase) if ripple_a else np.zeros(n)

    if controlled:
        q0, theta0 = _equilibrium(scenario, nominal, true, q_d0, kp, _gravity(nominal, q_d0), ripple)
    else:  # no controller: released from q_d(0) with the springs relaxed
        q0, theta0 = q_d0.copy(), q_d0.copy()
    if flexible:
        x = np.concatenate([q0, np.zeros(n), theta0, np.zeros(n)])
    else:
        x = np.concatenate([q0, np.zeros(n)])

    tm, td = true.model, true.data
    nm, nd = nominal.model, nominal.data
    fext = pin.StdVec_Force()
    for _ in range(tm.njoints):
        fext.append(pin.Force.Zero())
    zero_force = pin.Force.Zero()
    active_any = np.asarray(profiles.any(axis=0), dtype=bool) if resolved else np.zeros(t_half.shape[0], dtype=bool)

    # carries a force at the contact point to the joint origin: (f, p x f), both in the joint frame
    at_point = [pin.SE3(np.eye(3), c.point_joint) for c in resolved]
    zero3 = np.zeros(3)
    touched: list[int] = []

    def forces(i: int, q: FloatArray) -> pin.StdVec_Force | None:
        if not active_any[i]:
            return None
        pin.forwardKinematics(tm, td, q)
        for j in touched:
            fext[j] = zero_force
        touched.clear()
        for c, X in zip(resolved, at_point):
            s = profiles[c.spec_index, i]
            if s == 0.0:
                continue
            f_local = td.oMi[c.joint].rotation.T @ (s * c.force_peak_world)
            w = X.act(pin.Force(f_local, zero3))
            fext[c.joint] = fext[c.joint] + w if c.joint in touched else w
            touched.append(c.joint)
        return fext

    def disturbance(q: FloatArray, v: FloatArray, motor_pos: FloatArray) -> FloatArray:
        tau = np.zeros(n)
        if fric_link:
            tau -= fric_link * np.tanh(v / FRICTION_VELOCITY)
        if ripple_a:
            tau += ripple(motor_pos)
        return tau

    if flexible:

        def deriv(i: int, x: FloatArray) -> FloatArray:
            q, v, th, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
            tau_J = K * (th - q)  # (14)
            tau_m = kp * (thd_h[i] - th) + kd * (dthd_h[i] - w) + g_nom_h[i] if controlled else np.zeros(n)
            tau_link = tau_J + disturbance(q, v, th)
            f = forces(i, q)
            a = pin.aba(tm, td, q, v, tau_link, f) if f is not None else pin.aba(tm, td, q, v, tau_link)
            tau_F = fric_motor * np.tanh(w / FRICTION_VELOCITY) if fric_motor else 0.0
            dw = (tau_m - tau_J - tau_F) / B  # (17)
            return np.concatenate([v, a, w, dw])

    else:

        def deriv(i: int, x: FloatArray) -> FloatArray:
            q, v = x[:n], x[n:]
            if controlled:
                tau_m = kp * (qd_h[i] - q) + kd * (dqd_h[i] - v) + pin.computeGeneralizedGravity(nm, nd, q)
            else:
                tau_m = np.zeros(n)
            tau = tau_m + disturbance(q, v, q)
            f = forces(i, q)
            a = pin.aba(tm, td, q, v, tau, f) if f is not None else pin.aba(tm, td, q, v, tau)
            return np.concatenate([v, a])

    # ---- RK4 at the internal rate; keep every sub-th state ----
    states = np.empty((n_log, x.shape[0]))
    states[0] = x
    start = time.perf_counter()
    half = 0.5 * h
    for s in range(n_steps):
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
    wall = time.perf_counter() - start

    # ---- logged (true) signals at the log samples ----
    idx_h = np.arange(n_log) * 2 * sub  # half-grid index of each log sample
    t_s: FloatArray = t_half[idx_h]
    q, dq = states[:, :n], states[:, n : 2 * n]
    q_d, dq_d, ddq_d = scenario.trajectory.evaluate(t_s)
    true_sig: dict[str, FloatArray] = {"q": q, "dq": dq, "q_d": q_d, "dq_d": dq_d, "ddq_d": ddq_d}
    if flexible:
        theta, dtheta = states[:, 2 * n : 3 * n], states[:, 3 * n :]
        true_sig["theta"], true_sig["dtheta"] = theta, dtheta
        true_sig["tau_J"] = K * (theta - q)
        if controlled:
            true_sig["tau_m"] = kp * (thd_h[idx_h] - theta) + kd * (dthd_h[idx_h] - dtheta) + g_nom_h[idx_h]
        else:
            true_sig["tau_m"] = np.zeros_like(q)
    else:
        true_sig["tau_m"] = kp * (q_d - q) + kd * (dq_d - dq) + nominal.gravity(q) if controlled else np.zeros_like(q)

    # ---- ground truth: tau_ext = J_c^T f at every sample (eq. 6) ----
    tau_ext = np.zeros((n_log, n))
    for c in resolved:
        prof = profiles[c.spec_index, idx_h]
        for k_s in np.flatnonzero(prof):
            k = int(k_s)
            tau_ext[k] += joint_torque_of_force(tm, td, q[k], c.joint, c.point_joint, prof[k] * c.force_peak_world)
        spec = scenario.contacts[c.spec_index]
        k_peak = int(np.clip(round(spec.t_peak_s * scenario.rate_hz), 0, n_log - 1))
        pin.forwardKinematics(tm, td, q[k_peak])
        frame = nominal.model.frames[nominal.link_frame_id(c.joint)]
        contacts_out.append(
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

    # ---- measurement effects ----
    torque_name = "tau_J" if flexible else "tau_m"
    rng_noise = np.random.default_rng([scenario.seed, 2])
    logged = measure(effects, t_s, true_sig, torque_name, nominal.effort_limit, rng_noise)

    t_ns = LOG_START_NS + np.round(t_s * 1e9).astype(np.int64)
    meta: dict[str, Any] = {
        "layout": "flexible" if flexible else "rigid",
        "scenario": scenario.name,
        "seed": scenario.seed,
        "robot": scenario.robot,
        "flexible": flexible,
        "effects": effects.as_dict(),
        "joint_stiffness": tuple(float(v) for v in K) if flexible else None,
        "motor_inertia": tuple(float(v) for v in B) if flexible else None,
        "internal_dt_s": h,
        "omega_max_rad_s": omega,
    }
    recording = Recording(
        t_ns=t_ns,
        signals=logged,
        joint_names=nominal.joint_names,
        path=f"simulate:{scenario.name}",
        sources={name: "simulate" for name in logged},
        time_source="log",
        ground_truth=GroundTruth(contacts=tuple(contacts_out), tau_ext=tau_ext, meta=meta),
        meta=meta,
    )
    return SimulationResult(scenario, recording, true_sig, h, wall)
