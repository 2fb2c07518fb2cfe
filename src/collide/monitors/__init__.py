"""Collision monitors (Tables I and II of the survey), each registered by name."""

from __future__ import annotations

from collide.monitors import direct as _direct  # noqa: F401
from collide.monitors import disturbance as _disturbance  # noqa: F401
from collide.monitors import energy as _energy  # noqa: F401

# Importing the families registers them.
from collide.monitors import filtered as _filtered  # noqa: F401
from collide.monitors import flexible as _flexible  # noqa: F401
from collide.monitors import kalman as _kalman  # noqa: F401
from collide.monitors import momentum as _momentum  # noqa: F401
from collide.monitors import sliding as _sliding  # noqa: F401
from collide.monitors import torque as _torque  # noqa: F401
from collide.monitors import velocity as _velocity  # noqa: F401
from collide.monitors.base import (
    MONITORS,
    Monitor,
    MonitorResult,
    MonitorSettings,
    get_monitor,
    register,
)

__all__ = ["MONITORS", "Monitor", "MonitorResult", "MonitorSettings", "get_monitor", "register"]
