"""Numpy fast path for fixed-layout sensor_msgs/msg/JointState CDR in MCAP (work in progress)."""

from __future__ import annotations

from typing import Any, Sequence

from collide.io.messages import Series
from collide.io.paths import MessagePath


def try_read(source: Any, topic: str, paths: Sequence[MessagePath], time_source: str) -> list[Series] | None:
    """Return the series of paths on topic by the fast path, or None to use the exact path."""
    return None
