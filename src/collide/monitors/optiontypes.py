"""Typed, validated options: each monitor (and the friction identification) declares its own.

An owner (a monitor's registry name, or "friction") declares a frozen dataclass of MonitorOptions
whose fields are made by `choice`, `number`, `numbers` or `text`: the default, the allowed values
and a help line. `MonitorSettings.options` is the raw mapping (the command line's
`--option KEY=VALUE` and `--option NAME.KEY=VALUE`, or a dict in Python); `parse_options` checks
it once against every declaration:

- `KEY=VALUE` sets KEY for every owner that declares it (torque=tau_m: every monitor that reads
  a torque); `NAME.KEY=VALUE` for owner NAME only, and wins over the plain key;
- an unknown key, or a value of the wrong type or range, is a one-line error that lists what is
  known (ConfigError for a key no one declares, the owner's error class for a bad value).

A monitor reads its options with `settings.options_of(TheOptions, self.name)`, typed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any, ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

from collide.errors import CollideError, ConfigError, MonitorError

O = TypeVar("O", bound="MonitorOptions")


def choice(*choices: str, help: str, optional: bool = False) -> Any:
    """A text option, one of choices; the default is the first (None with optional: decided at run)."""
    return field(
        default=None if optional else choices[0],
        metadata={"kind": "choice", "choices": choices, "help": help},
    )


def number(default: float, help: str, minimum: float = 0.0, strict: bool = False, what: str = "") -> Any:
    """A finite number option, >= minimum (> with strict); what: how the error names it."""
    return field(
        default=default,
        metadata={"kind": "number", "minimum": minimum, "strict": strict, "help": help, "what": what},
    )


def numbers(help: str, minimum: float = 0.0, strict: bool = True) -> Any:
    """One number or comma-separated numbers (one per joint: the count is checked at run); None = default."""
    return field(default=None, metadata={"kind": "numbers", "minimum": minimum, "strict": strict, "help": help})


def optional_number(help: str, minimum: float = 0.0, strict: bool = True) -> Any:
    """A finite number option without default (None: decided at run, e.g. searched)."""
    return field(
        default=None, metadata={"kind": "number", "minimum": minimum, "strict": strict, "help": help, "what": ""}
    )


def text(help: str) -> Any:
    """A free text option (e.g. a frame name), None by default."""
    return field(default=None, metadata={"kind": "text", "help": help})


@dataclass(frozen=True)
class MonitorOptions:
    """Base of every owner's options: no fields. `error`: what a bad value raises."""

    error: ClassVar[type[CollideError]] = MonitorError

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def describe(cls) -> list[tuple[str, str, str]]:
        """(key, default, help) of each option, for docs and --help."""
        out = []
        for f in fields(cls):
            default = "" if f.default is MISSING or f.default is None else str(f.default)
            kind = f.metadata.get("kind")
            if kind == "choice":
                default = "|".join(f.metadata["choices"]) + (f" (default {default})" if default else "")
            out.append((f.name, default, str(f.metadata.get("help", ""))))
        return out

    @classmethod
    def parse(cls: type[O], raw: Mapping[str, object]) -> O:
        """The options from raw values (text or Python values); absent keys keep their defaults.

        Raises:
            cls.error: a value of the wrong type or out of range (keys are checked by parse_options).
        """
        values = {f.name: _convert(cls, f, raw[f.name]) for f in fields(cls) if f.name in raw}
        return cls(**values)


@dataclass(frozen=True)
class NoOptions(MonitorOptions):
    """A monitor without options."""


def _convert(cls: type[MonitorOptions], f: Field[Any], value: object) -> object:
    kind = f.metadata.get("kind")
    key = f.name
    if kind == "choice":
        choices = f.metadata["choices"]
        if str(value) not in choices:
            raise cls.error(f"option {key}={value!r} must be one of {', '.join(choices)}")
        return str(value)
    if kind == "text":
        if not isinstance(value, str) or not value.strip():
            raise cls.error(f"option {key}={value!r} must be a name")
        return value.strip()
    minimum, strict = float(f.metadata["minimum"]), bool(f.metadata["strict"])
    relation = f"{'>' if strict else '>='} {minimum:g}"
    if kind == "number":
        what = f.metadata.get("what") or f"a finite number {relation}"
        x = _float(value)
        if x is None or not math.isfinite(x) or (x <= minimum if strict else x < minimum):
            raise cls.error(f"option {key}={value!r} must be {what}")
        return x
    if kind == "numbers":
        parts: list[object]
        if isinstance(value, str):
            parts = [s for s in value.replace(" ", "").split(",") if s]
        elif isinstance(value, (list, tuple)):
            parts = list(value)
        else:
            parts = [value]
        xs = [_float(p) for p in parts]
        if not xs or any(x is None or not math.isfinite(x) or (x <= minimum if strict else x < minimum) for x in xs):
            raise cls.error(f"option {key}={value!r} must be one number or comma-separated numbers, each {relation}")
        return tuple(float(x) for x in xs if x is not None)
    raise ConfigError(f"option {key}: unknown kind {kind!r} in {cls.__name__}")


def _float(value: object) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def per_joint(values: tuple[float, ...], n: int, key: str) -> npt.NDArray[np.float64]:
    """A `numbers` option as (n,): one value for every joint, or n values.

    Raises:
        MonitorError: another count.
    """
    if len(values) not in (1, n):
        raise MonitorError(f"option {key}: expected 1 or {n} values (one per joint), got {len(values)}")
    return np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)).copy()


# ---- the registry: owner -> its options type ----

OPTION_TYPES: dict[str, type[MonitorOptions]] = {}


def register_options(owner: str, cls: type[MonitorOptions]) -> None:
    """Declare owner's options (monitors.base.register does it for every monitor)."""
    OPTION_TYPES[owner] = cls


def known_keys() -> list[str]:
    """Every plain key some owner declares, sorted."""
    return sorted({k for cls in OPTION_TYPES.values() for k in cls.names()})


def parse_options(raw: Mapping[str, object]) -> dict[str, MonitorOptions]:
    """Every owner's typed options from the raw mapping (plain and NAME.KEY keys); owners not set are left out.

    Raises:
        ConfigError: a key that no owner declares, or NAME.KEY with an unknown NAME or KEY.
        MonitorError (or the owner's error): a bad value.
    """
    plain: dict[str, object] = {}
    scoped: dict[str, dict[str, object]] = {}
    for key, value in raw.items():
        owner, dot, sub = key.rpartition(".")
        if dot:
            cls = OPTION_TYPES.get(owner)
            if cls is None:
                raise ConfigError(
                    f"option '{key}': no monitor '{owner}' has options (known: {', '.join(sorted(OPTION_TYPES))})"
                )
            if sub not in cls.names():
                own = ", ".join(cls.names()) or "none"
                raise ConfigError(f"option '{key}': '{owner}' has no option '{sub}' (its options: {own})")
            scoped.setdefault(owner, {})[sub] = value
        else:
            if key not in known_keys():
                raise ConfigError(
                    f"unknown option '{key}' (known: {', '.join(known_keys())}; NAME.KEY=VALUE sets it for one monitor)"
                )
            plain[key] = value
    out: dict[str, MonitorOptions] = {}
    for owner, cls in OPTION_TYPES.items():
        mine = {k: v for k, v in plain.items() if k in cls.names()} | scoped.get(owner, {})
        if mine:
            out[owner] = cls.parse(mine)
    return out


# ---- options shared by families of monitors ----


@dataclass(frozen=True)
class VariantOptions(MonitorOptions):
    """The option of every monitor with the band-pass variant (--variant bandpass, Section IV-A)."""

    bandpass_hz: float | None = optional_number("lower corner f_1 [Hz] of --variant bandpass (default 2)")


# ---- owners that are not monitors ----


@dataclass(frozen=True)
class FrictionOptions(MonitorOptions):
    """calibrate-threshold --friction (collide.friction.identify_friction)."""

    error: ClassVar[type[CollideError]] = ConfigError
    friction_highpass_hz: float = number(
        0.0, "F_c fitted on high-passed signals above this cutoff [Hz] (0 = one unfiltered fit; 8 recommended "
        "for payload / model errors on briskly reversing motion)", what="a number >= 0 (0 = off)"
    )  # fmt: skip
    friction_velocity: float | None = optional_number(
        "smoothing velocity v_s [rad/s] for every joint (default: searched)"
    )
    torque: str | None = choice(
        "tau_J", "tau_m", help="torque to fit against (default: tau_J if logged)", optional=True
    )


register_options("friction", FrictionOptions)


__all__ = [
    "OPTION_TYPES",
    "FrictionOptions",
    "MonitorOptions",
    "NoOptions",
    "VariantOptions",
    "choice",
    "known_keys",
    "number",
    "numbers",
    "optional_number",
    "parse_options",
    "per_joint",
    "register_options",
    "text",
]
