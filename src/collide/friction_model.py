"""The joint friction model tau_F(dq) = F_v dq + F_c tanh(dq / v_s), per joint (survey eq. 1).

A model type below the monitors (they subtract tau_F_hat from their input torque,
monitors.common.friction_compensated); its identification from collision-free logs runs the
momentum observer, so it sits above them, in collide.friction (whose docstring derives both).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from collide.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

# Smoothing velocities tried per joint when settings.options["friction_velocity"] is not set [rad/s].
VELOCITY_GRID: tuple[float, ...] = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
TOML_KEYS = ("viscous", "coulomb", "velocity")


@dataclass(frozen=True)
class FrictionModel:
    """Per-joint friction tau_F(dq) = viscous * dq + coulomb * tanh(dq / velocity) [Nm].

    viscous: (n,) F_v [Nm s/rad]; coulomb: (n,) F_c [Nm]; velocity: (n,) v_s > 0 [rad/s].
    source: how it was obtained, for reports. fit_rms: (n,) rms of the compensated momentum
    residual on the identification samples [Nm] (empty when not identified). unidentified:
    1-based joints whose fit did not lower the collision-free max |r| and were left at 0 (model
    errors larger than the friction). Equality compares the parameters only.
    """

    viscous: tuple[float, ...]
    coulomb: tuple[float, ...]
    velocity: tuple[float, ...]
    source: str = field(default="", compare=False)
    fit_rms: tuple[float, ...] = field(default=(), compare=False)
    unidentified: tuple[int, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        n = len(self.viscous)
        if len(self.coulomb) != n or len(self.velocity) != n:
            raise ConfigError(
                f"friction model needs viscous, coulomb and velocity of one length, got "
                f"{len(self.viscous)}, {len(self.coulomb)}, {len(self.velocity)}"
            )
        values = (*self.viscous, *self.coulomb, *self.velocity)
        if not all(math.isfinite(v) for v in values) or min(self.velocity, default=1.0) <= 0:
            raise ConfigError(
                "friction model needs finite viscous and coulomb values and velocity > 0 rad/s; "
                "re-run the identification (collide calibrate-threshold --friction)"
            )

    @property
    def n(self) -> int:
        return len(self.viscous)

    def torque(self, dq: FloatArray) -> FloatArray:
        """tau_F_hat(dq) [Nm], (N, n) from (N, n) link velocities [rad/s]; positive along dq."""
        dq = np.asarray(dq, dtype=np.float64)
        f_v = np.asarray(self.viscous, dtype=np.float64)
        f_c = np.asarray(self.coulomb, dtype=np.float64)
        v_s = np.asarray(self.velocity, dtype=np.float64)
        tau: FloatArray = f_v * dq + f_c * np.tanh(dq / v_s)
        return tau

    def to_toml(self) -> dict[str, list[float]]:
        """The model as a TOML table: viscous, coulomb, velocity, each a list of n floats."""
        return {
            "viscous": [float(v) for v in self.viscous],
            "coulomb": [float(v) for v in self.coulomb],
            "velocity": [float(v) for v in self.velocity],
        }

    @classmethod
    def from_toml(cls, table: Mapping[str, object], n: int) -> FrictionModel:
        """Read a model from a TOML table {viscous = [...], coulomb = [...], velocity = [...]}.

        velocity may be one number for every joint (omitted: 0.02 rad/s); viscous or coulomb may
        be omitted (0).

        Raises:
            ConfigError: the table lacks both viscous and coulomb, has unknown keys, or a list
                of the wrong length, non-numbers, negative friction or a velocity <= 0.
        """
        if not isinstance(table, Mapping):
            raise ConfigError(
                f"friction must be a table with {', '.join(TOML_KEYS)}, got {type(table).__name__}; "
                "write it as collide calibrate-threshold --friction does"
            )
        unknown = sorted(set(table) - set(TOML_KEYS))
        if unknown:
            raise ConfigError(f"friction table has unknown keys {unknown}; known: {', '.join(TOML_KEYS)}")
        if "viscous" not in table and "coulomb" not in table:
            raise ConfigError("friction table needs viscous = [...] and/or coulomb = [...] (n values each)")

        def column(key: str, default: float) -> tuple[float, ...]:
            raw = table.get(key, default)
            if isinstance(raw, bool) or not isinstance(raw, (int, float, list, tuple)):
                raise ConfigError(f"friction.{key}: expected {n} numbers, got {raw!r}")
            items = [raw] * n if isinstance(raw, (int, float)) else list(raw)
            if len(items) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                raise ConfigError(f"friction.{key}: expected {n} numbers, got {raw!r}")
            values = tuple(float(v) for v in items)
            if key == "velocity" and min(values) <= 0:
                raise ConfigError(f"friction.velocity: expected values > 0 rad/s, got {list(values)}")
            if key != "velocity" and min(values) < 0:
                raise ConfigError(f"friction.{key}: friction is dissipative, expected values >= 0, got {list(values)}")
            return values

        return cls(
            viscous=column("viscous", 0.0),
            coulomb=column("coulomb", 0.0),
            velocity=column("velocity", VELOCITY_GRID[2]),
            source="thresholds file",
        )


def friction_regressors(dq: FloatArray, velocity: float | FloatArray) -> FloatArray:
    """Phi = [dq, tanh(dq / v_s)] per joint, (N, n, 2): tau_F = Phi @ (F_v, F_c)."""
    return np.stack([dq, np.tanh(dq / velocity)], axis=-1)


__all__ = ["TOML_KEYS", "VELOCITY_GRID", "FrictionModel", "friction_regressors"]
