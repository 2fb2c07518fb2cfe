"""What to simulate: trajectory, contacts, realistic effects, controller and model parameters.

Everything here is a frozen dataclass so a scenario can be hashed, printed and stored in a log
(`as_dict`). Defaults give a ready-to-run rigid scenario of the named robot (Panda unless
`robot=` says otherwise: poses and gains left None come from collide.sim.robots); tests build
one in a line:
    Scenario(duration_s=1.0, contacts=(ContactSpec(link=4, peak_force_n=30, t_start_s=0.4, duration_s=0.3),))
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from collide.errors import ConfigError
from collide.robot import RobotModel, load_robot
from collide.sim.robots import (
    Q_READY,
    Q_STEP,
    RobotDefaults,
    floats,
    robot_defaults,
)

FloatArray = npt.NDArray[np.float64]

MAX_DURATION_S = 3600.0  # a longer run (3.6 M samples at 1 kHz) is a typo, and would take hours
PROFILES = ("half-sine", "ramp-hold-release")
TRAJECTORY_KINDS = ("quintic", "sine", "hold")


@dataclass(frozen=True)
class Trajectory:
    """Desired joint trajectory q_d(t), smooth to the second derivative.

    kind: "quintic" (fifth-order rest-to-rest q0 -> q1 over T_s, starting at t0_s, then hold),
          "sine" (q0 + amplitude * sin(2 pi frequency_hz (t - t0_s)), started smoothly from rest
          over the first period by a quintic blend of the amplitude), "hold" (q0).
    q0, q1: joint positions [rad]; q0 None = the robot's ready pose, q1 None = ready + its default
            step (Panda: Q_READY, Q_READY + Q_STEP; simulate() fills them in, see `resolved`).
    amplitude [rad] and frequency_hz [Hz]: one value for all joints or one per joint.
    """

    kind: str = "quintic"
    q0: tuple[float, ...] | None = None
    q1: tuple[float, ...] | None = None
    t0_s: float = 0.2
    T_s: float = 1.5
    amplitude: float | tuple[float, ...] = 0.3
    frequency_hz: float | tuple[float, ...] = 0.25

    def validate(self, n: int) -> None:
        if self.kind not in TRAJECTORY_KINDS:
            raise ConfigError(f"trajectory kind '{self.kind}' unknown; use one of {', '.join(TRAJECTORY_KINDS)}")
        for name in ("q0", "q1"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ConfigError(f"trajectory {name} has {len(value)} values, expected {n}")
        if self.kind == "quintic" and self.T_s <= 0:
            raise ConfigError(f"quintic trajectory needs T_s > 0, got {self.T_s}")

    def resolved(self, ready: tuple[float, ...], step: tuple[float, ...]) -> Trajectory:
        """This trajectory with q0 None -> ready and q1 None -> ready + step (a robot's defaults)."""
        q0 = self.q0 if self.q0 is not None else tuple(ready)
        q1 = self.q1 if self.q1 is not None else tuple(a + b for a, b in zip(ready, step))
        return replace(self, q0=q0, q1=q1)

    def start(self) -> FloatArray:
        return np.asarray(self.q0 if self.q0 is not None else Q_READY, dtype=np.float64)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return q_d, dq_d, ddq_d, each (N, n), at times t (N,) seconds."""
        t = np.asarray(t, dtype=np.float64)[:, None]
        q0 = self.start()[None, :]
        if self.kind == "hold":
            z = np.zeros((t.shape[0], q0.shape[1]))
            return np.repeat(q0, t.shape[0], axis=0), z, z.copy()
        if self.kind == "quintic":
            end = self.q1 if self.q1 is not None else tuple(a + b for a, b in zip(Q_READY, Q_STEP))
            q1 = np.asarray(end, dtype=np.float64)[None, :]
            s, ds, dds = _quintic((t - self.t0_s) / self.T_s)
            d = q1 - q0
            return q0 + d * s, d * ds / self.T_s, d * dds / self.T_s**2
        # sine, with its amplitude blended in by a quintic over the first period so q_d starts at rest
        n = q0.shape[1]
        amp = np.broadcast_to(np.asarray(self.amplitude, dtype=np.float64), (n,))[None, :]
        freq = np.broadcast_to(np.asarray(self.frequency_hz, dtype=np.float64), (n,))[None, :]
        w = 2.0 * math.pi * freq
        tau = np.maximum(t - self.t0_s, 0.0)
        blend_T = 1.0 / max(float(freq.min()), 1e-6)
        b, db, ddb = _quintic(tau / blend_T)
        db, ddb = db / blend_T, ddb / blend_T**2
        sn, cs = np.sin(w * tau), np.cos(w * tau)
        x, dx, ddx = amp * sn, amp * w * cs, -amp * w**2 * sn
        q = q0 + b * x
        dq = db * x + b * dx
        ddq = ddb * x + 2.0 * db * dx + b * ddx
        return q, dq, ddq


def _quintic(u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Fifth-order rest-to-rest s(u) on [0, 1], clamped outside; returns s, ds/du, d2s/du2."""
    u = np.clip(u, 0.0, 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


@dataclass(frozen=True)
class ContactSpec:
    """One contact: a pure force at a point on the surface of a link's collision mesh.

    link: 1-based link index (link i moves with joint i) or the link frame name ("panda_link4").
    point: point in the link frame [m]; snapped to the closest point of the mesh surface.
           None: drawn deterministically from the seed among surface points where the force
           pushes into the link and gives a clear joint torque.
    direction_world: force direction, world frame (normalised); None: into the surface (-normal).
    peak_force_n: peak force magnitude [N].
    t_start_s, duration_s: contact interval, seconds from the log start.
    profile: "half-sine" (impact) or "ramp-hold-release" (quarter-duration cosine ramps).
    """

    link: int | str = 4
    peak_force_n: float = 30.0
    t_start_s: float = 0.5
    duration_s: float = 0.3
    profile: str = "ramp-hold-release"
    point: tuple[float, float, float] | None = None
    direction_world: tuple[float, float, float] | None = None

    def validate(self, duration_s: float) -> None:
        if self.profile not in PROFILES:
            raise ConfigError(f"contact profile '{self.profile}' unknown; use one of {', '.join(PROFILES)}")
        if self.duration_s <= 0 or self.peak_force_n < 0:
            raise ConfigError(
                f"contact needs duration_s > 0 and peak_force_n >= 0, got {self.duration_s}, {self.peak_force_n}"
            )
        if self.t_start_s < 0 or self.t_start_s + self.duration_s > duration_s:
            raise ConfigError(
                f"contact [{self.t_start_s}, {self.t_start_s + self.duration_s}] s lies outside the "
                f"log [0, {duration_s}] s; move it or lengthen the log"
            )
        if self.direction_world is not None and np.linalg.norm(self.direction_world) == 0:
            raise ConfigError("contact direction_world is the zero vector; give a direction or None")

    def profile_at(self, t: FloatArray) -> FloatArray:
        """Force scale in [0, 1] at times t (any shape), smooth (C1) at the interval ends."""
        u = (np.asarray(t, dtype=np.float64) - self.t_start_s) / self.duration_s
        inside = (u > 0.0) & (u < 1.0)
        if self.profile == "half-sine":
            return np.where(inside, np.sin(math.pi * np.clip(u, 0.0, 1.0)), 0.0)
        ramp = 0.25
        up = 0.5 - 0.5 * np.cos(math.pi * np.clip(u / ramp, 0.0, 1.0))
        down = 0.5 - 0.5 * np.cos(math.pi * np.clip((1.0 - u) / ramp, 0.0, 1.0))
        return np.where(inside, np.minimum(up, down), 0.0)

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    @property
    def t_peak_s(self) -> float:
        return self.t_start_s + 0.5 * self.duration_s


@dataclass(frozen=True)
class Effects:
    """Realistic effects of the survey's Section VII-B; a zero (or 1.0 for factors) switches one off.

    Measurement chain (applied to the logged samples, in this order): encoder quantization of the
    position signals; on the torque signal (tau_J when flexible, else tau_m): hysteresis (play
    operator of the given width), uniform noise, quantization to `torque_bits` over +-effort limit;
    first-order low-pass at `filter_hz` (positions, velocities, torque); `delay_s` on positions,
    velocities and torque (the survey's item 8: theta and tau_J both 1 ms late), and
    `torque_delay_s` on the torque only (the torque lagging the positions, Fig. 8's t_d,tauJ).  Velocities: when the encoder is quantized they are numerically
    differentiated from the quantized position (as the survey does), else the true ones.
    Physical effects (in the simulated dynamics, unknown to the logged torques): harmonic-drive
    ripple `ripple_nm * sin(2 N theta + phase)` (N = gear_ratio, twice the motor-velocity
    frequency), link-side Coulomb friction, motor-side Coulomb friction tau_F,theta (flexible only),
    and the true end-effector mass = `ee_mass_factor` x the nominal hand mass (monitors use nominal).
    """

    encoder_increments: int = 0
    gear_ratio: float = 100.0
    torque_noise_nm: float = 0.0
    torque_hysteresis_nm: float = 0.0
    torque_bits: int = 0
    filter_hz: float = 0.0
    ripple_nm: float = 0.0
    link_friction_nm: float = 0.0
    motor_friction_nm: float = 0.0
    delay_s: float = 0.0
    torque_delay_s: float = 0.0
    ee_mass_factor: float = 1.0

    @staticmethod
    def realistic() -> Effects:
        """All effects at the survey's values (VII-B), motor friction 1 Nm, hand mass x2."""
        return Effects(
            # The survey's "400 increments" on the motor side, read as a 400-line encoder decoded x4
            # (1600 counts per motor turn, 3.9e-5 rad at the link through a 100:1 gear).
            encoder_increments=400 * 4,
            torque_noise_nm=0.3,
            torque_hysteresis_nm=0.2,
            torque_bits=12,
            filter_hz=300.0,
            ripple_nm=0.2,
            link_friction_nm=0.5,
            motor_friction_nm=1.0,
            delay_s=1e-3,
            ee_mass_factor=2.0,
        )

    def only(self, *names: str) -> Effects:
        """Keep only the named effects of this set (others off), e.g. realistic().only("torque_noise_nm")."""
        _check_effect_names(names)
        return replace(Effects(), gear_ratio=self.gear_ratio, **{n: getattr(self, n) for n in names})

    def without(self, *names: str) -> Effects:
        """Switch the named effects off."""
        _check_effect_names(names)
        base = Effects()
        return replace(self, **{n: getattr(base, n) for n in names})

    @property
    def active(self) -> tuple[str, ...]:
        """Names of the effects that are switched on."""
        base = Effects()
        return tuple(n for n in EFFECT_NAMES if getattr(self, n) != getattr(base, n))

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


EFFECT_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Effects) if f.name != "gear_ratio")


def _check_effect_names(names: tuple[str, ...]) -> None:
    unknown = [n for n in names if n not in EFFECT_NAMES]
    if unknown:
        raise ConfigError(f"unknown effects {unknown}; known: {', '.join(EFFECT_NAMES)}")


EFFECT_PRESETS: dict[str, Effects] = {"ideal": Effects(), "realistic": Effects.realistic()}

# The Panda's gains, K_J and B (DEFAULT_*) and poses (Q_READY, Q_STEP) live in collide.sim.robots.


@dataclass(frozen=True)
class Scenario:
    """A simulated run: robot, model kind, clock, trajectory, contacts, effects, seed, gains.

    rate_hz: log rate; the integration runs at an integer fraction of the log period, no longer
    than dt_internal_s (and short enough to resolve the flexible-joint eigenfrequency).
    robot: a built-in robot name (collide.robot.ROBOT_NAMES), or the name of the RobotModel
        passed to simulate().
    kp, kd: PD gains (on q for rigid, on theta for flexible); None = the robot's defaults
        (collide.sim.robots: the Panda's table, a rule from effort limits and M(q) otherwise).
    controller: "pd" (PD + nominal gravity compensation) or "none" (tau_m = 0, e.g. free fall).
    joint_stiffness (K_J), motor_inertia (B): flexible model parameters; None = the robot's defaults.
    """

    name: str = "custom"
    robot: str = "panda"
    flexible: bool = False
    duration_s: float = 2.0
    rate_hz: float = 1000.0
    trajectory: Trajectory = field(default_factory=Trajectory)
    contacts: tuple[ContactSpec, ...] = ()
    effects: Effects = field(default_factory=Effects)
    seed: int = 0
    kp: tuple[float, ...] | None = None
    kd: tuple[float, ...] | None = None
    joint_stiffness: tuple[float, ...] | None = None
    motor_inertia: tuple[float, ...] | None = None
    dt_internal_s: float = 2e-4
    controller: str = "pd"
    description: str = ""

    def validate(self, n: int) -> None:
        """Raise ConfigError on an inconsistent scenario."""
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)) or self.rate_hz > 20000:
            raise ConfigError(f"log rate {self.rate_hz} Hz invalid; use 1..20000 Hz (e.g. --rate 1000)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise ConfigError(f"seed {self.seed} invalid; use a whole number from 0 to 2^63 - 1 (e.g. --seed 7)")
        if not self.duration_s <= MAX_DURATION_S:  # also NaN
            raise ConfigError(
                f"duration {self.duration_s} s invalid; simulate at most {MAX_DURATION_S:g} s (e.g. --duration 3)"
            )
        if not self.duration_s > 0 or self.duration_s * self.rate_hz < 2:
            raise ConfigError(
                f"duration {self.duration_s} s at {self.rate_hz} Hz gives fewer than 2 samples; lengthen it"
            )
        if not 0 < self.dt_internal_s <= 2e-4:
            raise ConfigError(f"dt_internal_s must be in (0, 2e-4] s, got {self.dt_internal_s}")
        if self.controller not in ("pd", "none"):
            raise ConfigError(f"controller '{self.controller}' unknown; use 'pd' or 'none'")
        self.trajectory.validate(n)
        for c in self.contacts:
            c.validate(self.duration_s)
        for name in ("kp", "kd", "joint_stiffness", "motor_inertia"):
            value = getattr(self, name)
            if value is not None and (len(value) != n or min(value) <= 0):
                raise ConfigError(f"{name} needs {n} positive values, got {value}")

    def defaults(self, robot: RobotModel | None = None) -> RobotDefaults:
        """Poses and joint parameters of the robot (default: load_robot(self.robot))."""
        return robot_defaults(robot if robot is not None else load_robot(self.robot))

    def gains(self, robot: RobotModel | None = None) -> tuple[FloatArray, FloatArray]:
        """K_p, K_d (n,) each: the given ones, else the robot's defaults (on theta when flexible)."""
        kp, kd = self.kp, self.kd
        if kp is None or kd is None:
            j = self.defaults(robot).joints
            kp = kp or (j.kp_flex if self.flexible else j.kp)
            kd = kd or (j.kd_flex if self.flexible else j.kd)
        return np.asarray(kp, dtype=np.float64), np.asarray(kd, dtype=np.float64)

    def flexible_parameters(self, robot: RobotModel | None = None) -> tuple[FloatArray, FloatArray]:
        """K_J [Nm/rad] and B [kg m^2], (n,) each: the given ones, else the robot's defaults."""
        K, B = self.joint_stiffness, self.motor_inertia
        if K is None or B is None:
            j = self.defaults(robot).joints
            K = K or j.joint_stiffness
            B = B or j.motor_inertia
        return np.asarray(K, dtype=np.float64), np.asarray(B, dtype=np.float64)

    def resolved(self, robot: RobotModel) -> Scenario:
        """This scenario for `robot` with every None default filled in (trajectory poses, gains,
        K_J, B) and robot = robot.name: what simulate() runs and returns."""
        d = robot_defaults(robot)
        kp, kd = self.gains(robot)
        K, B = self.flexible_parameters(robot)

        return replace(
            self,
            robot=robot.name,
            trajectory=self.trajectory.resolved(d.poses.ready, d.poses.step),
            kp=floats(kp),
            kd=floats(kd),
            joint_stiffness=floats(K),
            motor_inertia=floats(B),
        )

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
