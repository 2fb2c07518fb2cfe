"""Readers: logs (MCAP, ROS 1 bags, rosbag2, CSV tables) -> Recording on one uniform clock.

Public API: read_log, inspect_log, parse_bindings. See docs/formats.md.
"""

from __future__ import annotations

from collide.io.inspect import LogInfo, SignalInfo, inspect_log
from collide.io.paths import parse_bindings, parse_path
from collide.io.read import read_log
from collide.io.source import TopicInfo

__all__ = ["LogInfo", "SignalInfo", "TopicInfo", "inspect_log", "parse_bindings", "parse_path", "read_log"]
