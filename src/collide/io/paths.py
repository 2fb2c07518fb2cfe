"""Message paths: which field of which topic feeds a signal.

Syntax (Foxglove-style, a subset):

    [-]/topic/name.field[.nested ...][index]

* ``/joint_states.position``            the whole array, one column per element
* ``/franka_states.q[0:7]``             a slice (Python semantics, no step)
* ``/wrench.wrench.force.x``            a nested scalar, one column
* ``/robot.state.measured.position[3]`` one element
* ``-/franka_states.tau_ext_hat_filtered``  a leading ``-`` negates the values (sign conventions)

The topic is everything before the first ``.`` (ROS topic names contain no dots).
For tables (CSV), a binding names columns instead: ``q0..q6`` (a numbered range) or
``a,b,c`` (a list), with the same optional leading ``-``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TypeVar

from collide.errors import ConfigError
from collide.signals import SIGNAL_NAMES

_FIELD = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INDEX = re.compile(r"^(?P<field>[A-Za-z_][A-Za-z0-9_]*)\[(?P<a>-?\d*)(?::(?P<b>-?\d*))?\]$")
# a numbered column range: q0..q6, or with dotted names as rostopic echo -p writes them,
# field.position0..field.position6
_RANGE = re.compile(r"^(?P<stem>[A-Za-z_%][A-Za-z0-9_.]*?)(?P<a>\d+)\.\.(?P=stem)?(?P<b>\d+)$")

T = TypeVar("T")  # a leaf element: float values, or str joint names of a sibling ``name`` field


@dataclass(frozen=True)
class MessagePath:
    """A parsed message path.

    fields: attribute names from the message root to the leaf, e.g. ("measured_joint_state", "position").
    index: None (the whole leaf), an int (one element) or a (start, stop) slice.
    """

    text: str
    topic: str
    fields: tuple[str, ...]
    index: int | tuple[int | None, int | None] | None = None
    negate: bool = False

    def select(self, row: list[T]) -> list[T]:
        """Apply the index to one message's leaf values."""
        if self.index is None:
            return row
        if isinstance(self.index, int):
            return [row[self.index]]
        return row[self.index[0] : self.index[1]]


def parse_path(text: str) -> MessagePath:
    """Parse ``[-]/topic.field[.nested][index]``.

    Raises:
        ConfigError: the text is not a message path.
    """
    raw = text.strip()
    negate = raw.startswith("-")
    body = raw[1:].strip() if negate else raw
    hint = "expected /topic.field, /topic.field[i] or /topic.nested.field, e.g. /joint_states.position"
    if not body.startswith("/") or "." not in body:
        raise ConfigError(f"message path '{text}' is not valid: {hint}")
    topic, _, rest = body.partition(".")
    if topic in ("", "/") or "//" in topic or topic.endswith("/"):
        raise ConfigError(f"message path '{text}' has no valid topic name: {hint}")
    parts = rest.split(".")
    index: int | tuple[int | None, int | None] | None = None
    fields: list[str] = []
    for k, part in enumerate(parts):
        m = _INDEX.match(part)
        if m and k == len(parts) - 1:
            fields.append(m.group("field"))
            a, b = m.group("a"), m.group("b")
            if b is None and ":" not in part:
                if a in ("", "-"):
                    raise ConfigError(f"message path '{text}' has an empty index: {hint}")
                index = int(a)
            else:
                index = (int(a) if a not in ("", None) else None, int(b) if b not in ("", None) else None)
        elif _FIELD.match(part):
            fields.append(part)
        else:
            raise ConfigError(f"message path '{text}': bad field '{part}': {hint}")
    return MessagePath(text=raw, topic=topic, fields=tuple(fields), index=index, negate=negate)


@dataclass(frozen=True)
class ColumnSpec:
    """Columns of a table bound to one signal, e.g. q0..q6 -> ("q0", ..., "q6")."""

    text: str
    columns: tuple[str, ...]
    negate: bool = False


def parse_columns(text: str) -> ColumnSpec:
    """Parse a table binding: ``q0..q6``, ``a,b,c`` or one column name, optional leading ``-``.

    Raises:
        ConfigError: the text names no columns.
    """
    raw = text.strip()
    negate = raw.startswith("-")
    body = raw[1:].strip() if negate else raw
    m = _RANGE.match(body)
    if m:
        a, b = int(m.group("a")), int(m.group("b"))
        if b < a:
            raise ConfigError(f"column range '{text}' runs backwards; write e.g. q0..q6")
        cols = tuple(f"{m.group('stem')}{i}" for i in range(a, b + 1))
    else:
        cols = tuple(c.strip() for c in body.split(",") if c.strip())
    if not cols:
        raise ConfigError(f"column binding '{text}' names no columns; write e.g. q=q0..q6 or q=a,b,c")
    return ColumnSpec(text=raw, columns=cols, negate=negate)


def parse_bindings(items: list[str] | tuple[str, ...]) -> dict[str, str]:
    """Turn CLI ``--signal NAME=PATH`` items into a bindings mapping.

    Raises:
        ConfigError: an item lacks ``=`` or names an unknown signal.
    """
    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path:
            raise ConfigError(f"--signal '{item}': expected NAME=/topic.field, e.g. tau_J=/joint_states.effort")
        if name not in SIGNAL_NAMES:
            raise ConfigError(f"--signal '{item}': unknown signal '{name}' (known: {', '.join(SIGNAL_NAMES)})")
        out[name] = path
    return out
