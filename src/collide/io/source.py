"""What every reader provides: topic listing, metadata, and raw series for message paths."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from collide.io.messages import Series
from collide.io.paths import MessagePath

# what a reader's exception means when it carries no message of its own
_MEANINGS = {
    "EndOfFile": "the file ends inside a record",
    "AssertionError": "a record's fields contradict each other",
    "IndexError": "a length or offset points outside the data",
    "KeyError": "a record refers to a missing id",
    "StopIteration": "the data ends early",
    "RecursionError": "the data is nested too deeply",
    "MemoryError": "a length field asks for more memory than there is",
}
_DETAIL_CHARS = 200


def describe(err: BaseException) -> str:
    """An exception of a reader library as 'Kind: detail' on one line, never with an empty detail."""
    kind = type(err).__name__
    text = " ".join(str(err).split())
    if len(text) > _DETAIL_CHARS:
        text = text[:_DETAIL_CHARS] + "..."
    if not text or text in ("None", "''"):
        text = _MEANINGS.get(kind, "no detail given")
    return f"{kind}: {text}"


JOINT_STATE_TYPES = ("sensor_msgs/msg/JointState", "sensor_msgs/JointState")

# (lower, upper) joint limits, each (n,) radians in model order (RobotModel.lower_limit/upper_limit)
JointLimits = tuple[Sequence[float] | npt.NDArray[np.float64], Sequence[float] | npt.NDArray[np.float64]]


@dataclass(frozen=True)
class TopicInfo:
    """One topic (channel) of a log. Stamps are log times in ns; rate_hz = (count-1)/span."""

    name: str
    type: str
    encoding: str
    count: int
    first_ns: int | None
    last_ns: int | None

    @property
    def rate_hz(self) -> float:
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return 0.0
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.count - 1) / span if span > 0 else 0.0

    @property
    def is_joint_state(self) -> bool:
        return self.type in JOINT_STATE_TYPES


class LogSource(Protocol):
    """A readable log. Implementations: McapSource, BagSource, TableSource."""

    path: str
    format: str
    metadata: dict[str, dict[str, str]]
    warnings: list[str]

    def topics(self) -> dict[str, TopicInfo]: ...

    def read(self, paths: Sequence[MessagePath], time_source: str) -> list[Series]: ...

    def read_raw(self, topic: str) -> list[tuple[int, Any]]: ...
