"""Collision monitors (Tables I and II of the survey), each registered by name."""

from __future__ import annotations

from collide.monitors.base import (
    MONITORS,
    Monitor,
    MonitorResult,
    MonitorSettings,
    get_monitor,
    register,
)

# Importing the families registers them.
from collide.monitors import momentum as _momentum  # noqa: F401

__all__ = ["MONITORS", "Monitor", "MonitorResult", "MonitorSettings", "get_monitor", "register"]
