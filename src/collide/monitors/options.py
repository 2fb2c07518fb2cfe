"""Monitor options at run time: per-joint gains and scalars, broadcast to the joints.

The options are declared per monitor and checked when the settings are made (monitors.optiontypes);
each helper reads the owner's typed value (owner None: the plain KEY), fills in a default that
depends on the log (K_O, the joint count), checks the count and range, and raises MonitorError
naming the key, the value given and what is expected (one line).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from collide.errors import MonitorError
from collide.monitors.base import FloatArray, MonitorSettings, joint_gains


def observer_gains(settings: MonitorSettings, n: int) -> FloatArray:
    """K_O per joint, (n,) (base.joint_gains)."""
    return joint_gains(settings, n)


def _as_values(key: str, value: object) -> list[float]:
    if isinstance(value, bool):
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers")
    if isinstance(value, int | float):
        return [float(value)]
    if isinstance(value, str):
        parts = [s for s in value.replace(" ", "").split(",") if s]
    elif isinstance(value, Sequence):
        parts = list(value)
    else:
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers")
    try:
        return [float(v) for v in parts]
    except (TypeError, ValueError):
        raise MonitorError(f"option {key}={value!r}: expected a number or comma-separated numbers") from None


def option_gains(
    settings: MonitorSettings,
    key: str,
    default: FloatArray,
    minimum: float = 0.0,
    strict: bool = True,
    owner: str | None = None,
) -> FloatArray:
    """Per-joint option `key`: one number for every joint or n comma-separated ones; default (n,).

    Raises:
        MonitorError: not numbers, the wrong count, not finite, or not > minimum (>= when not strict).
    """
    n = default.shape[0]
    value = settings.option(owner, key)  # checked and typed by the owner's Options (monitors.optiontypes)
    if value is None:
        return default
    values = _as_values(key, value)
    if len(values) not in (1, n):
        raise MonitorError(f"option {key}={value!r}: expected 1 or {n} values (one per joint), got {len(values)}")
    out = np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)).copy()
    bad = ~np.isfinite(out) | ((out <= minimum) if strict else (out < minimum))
    if bad.any():
        relation = ">" if strict else ">="
        raise MonitorError(f"option {key}={value!r}: every value must be finite and {relation} {minimum:g}")
    return out


def option_float(
    settings: MonitorSettings,
    key: str,
    default: float,
    minimum: float = 0.0,
    strict: bool = True,
    owner: str | None = None,
) -> float:
    """Scalar option `key` (a number > minimum, >= when not strict), else default.

    Raises:
        MonitorError: not one finite number in range.
    """
    value = settings.option(owner, key)  # checked and typed by the owner's Options (monitors.optiontypes)
    if value is None:
        return default
    values = _as_values(key, value)
    if len(values) != 1:
        raise MonitorError(f"option {key}={value!r}: expected one number")
    x = values[0]
    if not np.isfinite(x) or (x <= minimum if strict else x < minimum):
        relation = ">" if strict else ">="
        raise MonitorError(f"option {key}={value!r}: must be finite and {relation} {minimum:g}")
    return x


def option_choice(settings: MonitorSettings, key: str, choices: tuple[str, ...], owner: str | None = None) -> str:
    """String option `key`, one of choices (the first is the default).

    Raises:
        MonitorError: another value.
    """
    value = settings.option(owner, key)  # checked and typed by the owner's Options (monitors.optiontypes)
    if value is None:
        return choices[0]
    if str(value) not in choices:
        raise MonitorError(f"option {key}={value!r}: expected one of {', '.join(choices)}")
    return str(value)


__all__ = ["observer_gains", "option_choice", "option_float", "option_gains"]
