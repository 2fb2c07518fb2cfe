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


class JointMismatchError(ModelError):
    """The log's joints do not cover the model's: model joints missing from the log's names, or a
    nameless array with another number of values than the model has joints.

    log_names: the log's joint names (None for nameless arrays); n_values: values per sample.
    A caller with a URDF may lock the joints the log lacks and read again (collide.batch).
    """

    def __init__(self, message: str, log_names: tuple[str, ...] | None = None, n_values: int = 0) -> None:
        super().__init__(message)
        self.log_names = log_names
        self.n_values = n_values
