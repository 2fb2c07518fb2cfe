"""Measured model error: the payload on the last link and a pose-dependent static torque offset.

Model types below the monitors, like friction_model: calibrate-threshold identifies them
(collide.payload), the thresholds file stores them, and analysis.run_monitors compensates them
before any monitor runs.

Payload. The dynamics are linear in the ten dynamic parameters of each body (survey eq. 1,
M q'' + C q' + g = Y(q, q', q'') pi), pi = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz,
I_zz) in Pinocchio's order (Inertia.toDynamicParameters: first moment m c and the rotational
inertia about the joint frame's origin). A payload changes only the last body's pi; `Payload`
holds the identified pi of that body and `apply` puts it into a copy of the robot model
(model.inertias[n]), so every monitor's M, C, g and beta carry it.

Static offset. What is left at rest after the rigid-body model: a torque-sensor offset per
joint and the gravity error of the other links. Gravity is linear in each body's (m, m c), so
tau_off(q) = c + Y_g(q) delta, with Y_g the gravity regressor (4 columns per body) and delta the
gravity parameters' error. It is subtracted from the torque signal the monitors read, as the
friction compensation is (monitors.common.friction_compensated).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from collide.errors import ConfigError
from collide.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

PARAMETER_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
PAYLOAD_LEVELS = ("mass+com", "inertia")
OFFSET_BASES = ("constant", "constant+gravity")
GRAVITY_NAMES = ("m", "mx", "my", "mz")  # the gravity parameters of one body
MAX_COM_RADIUS_M = 0.5  # a last link's centre of mass farther than this from its joint is not a payload


def last_body(robot: RobotModel) -> int:
    """Pinocchio joint id of the last actuated joint (its body is the one a payload changes)."""
    return int(robot.model.njoints - 1)


def body_parameters(robot: RobotModel, joint_id: int | None = None) -> FloatArray:
    """(10,) dynamic parameters of one body (default: the last), Pinocchio's order (PARAMETER_NAMES)."""
    jid = last_body(robot) if joint_id is None else joint_id
    out: FloatArray = np.asarray(robot.model.inertias[jid].toDynamicParameters(), dtype=np.float64).copy()
    return out


def physical_problems(parameters: FloatArray) -> list[str]:
    """Why a body's dynamic parameters are not physical (empty: they are).

    mass > 0; centre of mass within MAX_COM_RADIUS_M of the joint; the rotational inertia about
    the centre of mass positive definite and obeying the triangle inequalities.
    """
    p = np.asarray(parameters, dtype=np.float64)
    if p.shape != (10,) or not np.all(np.isfinite(p)):
        return ["not 10 finite numbers"]
    mass = float(p[0])
    if not mass > 0:
        return [f"mass {mass:.3g} kg is not > 0"]
    out = []
    com = p[1:4] / mass
    if float(np.linalg.norm(com)) > MAX_COM_RADIUS_M:
        out.append(
            f"centre of mass {np.linalg.norm(com) * 100:.1f} cm from the joint (> {MAX_COM_RADIUS_M * 100:g} cm)"
        )
    ixx, ixy, iyy, ixz, iyz, izz = p[4:]
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    skew = np.array([[0.0, -com[2], com[1]], [com[2], 0.0, -com[0]], [-com[1], com[0], 0.0]])
    at_com = inertia + mass * skew @ skew  # parallel axis: I_c = I_o - m [c]x^T [c]x
    eig = np.linalg.eigvalsh(at_com)
    if eig[0] <= 0:
        out.append(
            f"rotational inertia about the centre of mass not positive definite (eigenvalues {eig.round(6).tolist()})"
        )
    elif eig[2] > eig[0] + eig[1] + 1e-12:
        out.append("rotational inertia violates the triangle inequality")
    return out


@dataclass(frozen=True)
class Payload:
    """The identified dynamic parameters of the last body (joint `joint`), and the model's.

    parameters, nominal: (10,) each, PARAMETER_NAMES order. level: what was identified,
    "mass+com" (m and m c; the rotational inertia is the model's plus the payload as a point
    mass) or "inertia" (all ten). mass / com: the payload itself, the difference from the model.
    """

    joint: str
    parameters: tuple[float, ...]
    nominal: tuple[float, ...]
    level: str = "mass+com"
    source: str = field(default="", compare=False)
    mass_std: float = field(default=math.nan, compare=False)

    def __post_init__(self) -> None:
        if len(self.parameters) != 10 or len(self.nominal) != 10:
            raise ConfigError("payload: parameters and nominal need 10 values each (m, mx, my, mz, Ixx..Izz)")
        if self.level not in PAYLOAD_LEVELS:
            raise ConfigError(f"payload level '{self.level}' unknown; use one of {', '.join(PAYLOAD_LEVELS)}")
        problems = physical_problems(np.asarray(self.parameters))
        if problems:
            raise ConfigError(f"payload of {self.joint} is not physical: {'; '.join(problems)}; calibrate again")

    @property
    def delta(self) -> FloatArray:
        """(10,) identified minus the model's parameters."""
        out: FloatArray = np.asarray(self.parameters) - np.asarray(self.nominal)
        return out

    @property
    def mass(self) -> float:
        """The payload's mass [kg]: identified minus the model's last-body mass (negative: lighter)."""
        return float(self.delta[0])

    @property
    def com(self) -> FloatArray:
        """(3,) the payload's centre of mass in the last joint's frame [m] (NaN when its mass is ~0)."""
        d = self.delta
        if abs(d[0]) < 1e-9:
            return np.full(3, np.nan)
        out: FloatArray = d[1:4] / d[0]
        return out

    def describe(self) -> str:
        """E.g. '+0.210 kg at (-0.7, 0.7, 13.8) cm in panda_joint7's frame (mass+com)'."""
        c = self.com * 100.0
        where = f"({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) cm" if np.all(np.isfinite(c)) else "(no centre)"
        return f"{self.mass:+.3f} kg at {where} in {self.joint}'s frame ({self.level})"

    def apply(self, robot: RobotModel) -> RobotModel:
        """A copy of robot whose last body has these parameters (same name, joints, meshes).

        Raises:
            ConfigError: the model's last joint is not `joint`, or its last body differs from the
                one the payload was identified on (another model: calibrate again).
        """
        jid = last_body(robot)
        name = str(robot.model.names[jid])
        if name != self.joint:
            raise ConfigError(
                f"payload identified on joint '{self.joint}', the model's last joint is '{name}': calibrate again"
            )
        own = body_parameters(robot)
        if not np.allclose(own, self.nominal, rtol=1e-5, atol=1e-8):
            raise ConfigError(
                f"payload identified on a model whose last link weighs {self.nominal[0]:.4g} kg, this model's "
                f"{own[0]:.4g} kg (another URDF?): calibrate again with this model"
            )
        model = robot.model.copy()
        model.inertias[jid] = pin.Inertia.FromDynamicParameters(np.asarray(self.parameters, dtype=np.float64))
        return RobotModel(
            name=robot.name,
            model=model,
            collision_model=robot.collision_model,
            joint_names=robot.joint_names,
            link_frames=robot.link_frames,
            urdf=robot.urdf,
            locked=dict(robot.locked),
            warnings=robot.warnings,
        )

    def to_toml(self) -> dict[str, object]:
        return {
            "joint": self.joint,
            "level": self.level,
            "mass": self.mass,
            "com": [float(v) for v in self.com] if np.all(np.isfinite(self.com)) else [0.0, 0.0, 0.0],
            "parameters": [float(v) for v in self.parameters],
            "nominal": [float(v) for v in self.nominal],
            "source": self.source,
        }

    @classmethod
    def from_toml(cls, table: Mapping[str, object]) -> Payload:
        """Read a [payload] table (to_toml); mass and com are for the reader, parameters rule.

        Raises:
            ConfigError: missing or malformed keys, or parameters that are not physical.
        """
        if not isinstance(table, Mapping):
            raise ConfigError("payload must be a table with joint, parameters and nominal")
        joint = table.get("joint")
        if not isinstance(joint, str):
            raise ConfigError(f"payload.joint must be the last joint's name in quotes, got {joint!r}")
        level = table.get("level", "mass+com")
        if not isinstance(level, str):
            raise ConfigError(f"payload.level must be one of {', '.join(PAYLOAD_LEVELS)}, got {level!r}")
        source = table.get("source", "thresholds file")
        return cls(
            joint=joint,
            parameters=_numbers(table.get("parameters"), 10, "payload.parameters"),
            nominal=_numbers(table.get("nominal"), 10, "payload.nominal"),
            level=level,
            source=str(source),
        )


def _numbers(raw: object, n: int | None, key: str) -> tuple[float, ...]:
    if not isinstance(raw, (list, tuple)) or (n is not None and len(raw) != n):
        raise ConfigError(f"{key}: expected {n if n is not None else 'a list of'} numbers, got {raw!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in raw):
        raise ConfigError(f"{key}: expected finite numbers, got {raw!r}")
    return tuple(float(v) for v in raw)


def _gravity_models(robot: RobotModel, delta: FloatArray) -> tuple[RobotModel, RobotModel]:
    """Two models whose gravity torques differ by Y_g(q) delta; delta (n, 4) per body (m, m c).

    A body's gravity is linear in (m, m c) but Pinocchio's Inertia holds (m, c): a body of mass
    0 with a first moment cannot be written. So both models give body b a base mass
    1 + |delta_m| (centre at the joint), the second adds delta: g_2 - g_1 = Y_g(q) delta exactly.
    """
    base = robot.model.copy()
    plus = robot.model.copy()
    for b in range(delta.shape[0]):
        m0 = 1.0 + abs(float(delta[b, 0]))
        base.inertias[b + 1] = pin.Inertia(m0, np.zeros(3), 1e-3 * np.eye(3))
        mass = m0 + float(delta[b, 0])
        plus.inertias[b + 1] = pin.Inertia(mass, np.asarray(delta[b, 1:4], dtype=np.float64) / mass, 1e-3 * np.eye(3))

    def make(model: pin.Model) -> RobotModel:
        return RobotModel(robot.name, model, None, robot.joint_names, robot.link_frames)

    return make(base), make(plus)


def gravity_torque(robot: RobotModel, q: FloatArray, delta: FloatArray) -> FloatArray:
    """Y_g(q) delta [Nm], (N, n): the gravity torque of a change delta (n, 4) of every body's (m, m c)."""
    a, b = _gravity_models(robot, np.asarray(delta, dtype=np.float64).reshape(robot.n, 4))
    out: FloatArray = b.gravity(q) - a.gravity(q)
    return out


def gravity_regressor(robot: RobotModel, q: FloatArray, columns: Sequence[int] | None = None) -> FloatArray:
    """Y_g(q), (N, n, k): column 4 b + j is the gravity torque per unit of body b's GRAVITY_NAMES[j].

    columns: which of the 4 n columns (default all). One batched RNEA per column, plus one.
    """
    n = robot.n
    cols = list(range(4 * n)) if columns is None else list(columns)
    base = robot.model.copy()
    for b in range(n):
        base.inertias[b + 1] = pin.Inertia(1.0, np.zeros(3), 1e-3 * np.eye(3))
    g0 = RobotModel(robot.name, base, None, robot.joint_names, robot.link_frames).gravity(q)
    out = np.empty((q.shape[0], n, len(cols)))
    for k, col in enumerate(cols):
        body, j = divmod(col, 4)
        model = base.copy()
        lever = np.zeros(3)
        mass = 1.0
        if j == 0:
            mass = 2.0
        else:
            lever[j - 1] = 1.0
        model.inertias[body + 1] = pin.Inertia(mass, lever, 1e-3 * np.eye(3))
        out[:, :, k] = RobotModel(robot.name, model, None, robot.joint_names, robot.link_frames).gravity(q) - g0
    return out


@dataclass(frozen=True)
class StaticOffset:
    """tau_off(q) = constant + Y_g(q) gravity [Nm], subtracted from the torque signal `torque`.

    constant: (n,) per joint; gravity: () for the "constant" basis, else (4 n,) the gravity
    parameters' error per body (GRAVITY_NAMES each). heldout_rms: (n,) rms of the compensated
    residual on held-out samples when it was chosen (for reports; empty when not known).
    """

    constant: tuple[float, ...]
    gravity: tuple[float, ...] = ()
    torque_signal: str = "tau_m"
    source: str = field(default="", compare=False)
    heldout_rms: tuple[float, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        n = len(self.constant)
        if self.gravity and len(self.gravity) != 4 * n:
            raise ConfigError(f"static offset: gravity needs {4 * n} values (4 per joint), got {len(self.gravity)}")
        if not all(math.isfinite(v) for v in (*self.constant, *self.gravity)):
            raise ConfigError("static offset needs finite values; calibrate again")
        if self.torque_signal not in ("tau_m", "tau_J"):
            raise ConfigError(f"static offset torque must be tau_m or tau_J, got {self.torque_signal!r}")

    @property
    def n(self) -> int:
        return len(self.constant)

    @property
    def basis(self) -> str:
        return OFFSET_BASES[1] if self.gravity else OFFSET_BASES[0]

    def torque(self, robot: RobotModel, q: FloatArray) -> FloatArray:
        """tau_off(q) [Nm], (N, n).

        Raises:
            ConfigError: the robot has another number of joints.
        """
        if robot.n != self.n:
            raise ConfigError(f"static offset has {self.n} joints, the robot {robot.n}; calibrate it for this robot")
        out: FloatArray = np.broadcast_to(np.asarray(self.constant), q.shape).copy()
        if self.gravity:
            out += gravity_torque(robot, q, np.asarray(self.gravity).reshape(self.n, 4))
        return out

    def describe(self) -> str:
        c = " ".join(f"{v:+.2f}" for v in self.constant)
        return f"static offset ({self.basis}) on {self.torque_signal}: constant {c} Nm"

    def to_toml(self) -> dict[str, object]:
        out: dict[str, object] = {
            "basis": self.basis,
            "torque": self.torque_signal,
            "constant": [float(v) for v in self.constant],
        }
        if self.gravity:
            out["gravity"] = [float(v) for v in self.gravity]
        if self.heldout_rms:
            out["heldout_rms"] = [float(v) for v in self.heldout_rms]
        out["source"] = self.source
        return out

    @classmethod
    def from_toml(cls, table: Mapping[str, object], n: int) -> StaticOffset:
        """Read a [static_offset] table (to_toml).

        Raises:
            ConfigError: missing or malformed keys, or lists of the wrong length.
        """
        if not isinstance(table, Mapping):
            raise ConfigError("static_offset must be a table with constant = [...] (and gravity = [...])")
        constant = _numbers(table.get("constant"), n, "static_offset.constant")
        gravity = _numbers(table["gravity"], 4 * n, "static_offset.gravity") if "gravity" in table else ()
        torque = table.get("torque", "tau_m")
        if not isinstance(torque, str):
            raise ConfigError(f"static_offset.torque must be tau_m or tau_J, got {torque!r}")
        rms = table.get("heldout_rms")
        return cls(
            constant=constant,
            gravity=gravity,
            torque_signal=torque,
            source=str(table.get("source", "thresholds file")),
            heldout_rms=_numbers(rms, n, "static_offset.heldout_rms") if rms is not None else (),
        )


__all__ = [
    "GRAVITY_NAMES",
    "OFFSET_BASES",
    "PARAMETER_NAMES",
    "PAYLOAD_LEVELS",
    "Payload",
    "StaticOffset",
    "body_parameters",
    "gravity_regressor",
    "gravity_torque",
    "last_body",
    "physical_problems",
]
