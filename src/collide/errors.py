"""Errors collide raises on purpose. Each message is one line a user can act on.

Only the CLI catches these (and only these); it prints ``error: <message>`` and exits 1.
"""

from __future__ import annotations


class CollideError(Exception):
    """Base of every error collide raises on purpose."""


class LogReadError(CollideError):
    """A log cannot be opened, decoded, or lacks what was asked of it."""


class SignalError(CollideError):
    """Signals are missing, malformed or inconsistent (lengths, NaNs, stamps)."""


class ModelError(CollideError):
    """The robot model cannot be loaded or does not match the log (joint names, sizes)."""


class ConfigError(CollideError):
    """An option or a configuration file (thresholds TOML, scenario) is invalid."""


class MonitorError(CollideError):
    """A monitor cannot run on the signals it was given."""
