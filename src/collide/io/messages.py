"""Pull numbers out of decoded messages (objects from mcap_ros1/ros2 or rosbags, or JSON dicts).

This is the exact, general path: one Python step per message. The numpy fast path for
fixed-layout JointState CDR lives in fastpath.py and must agree with this one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from collide import spill
from collide.errors import LogReadError
from collide.io.paths import MessagePath

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Leaves of these names get their joint names from a sibling ``name`` field (sensor_msgs/JointState).
NAMED_LEAVES = ("position", "velocity", "effort")


@dataclass(frozen=True)
class Series:
    """Raw samples of one message path, in the order the log holds them.

    t_ns: (M,) int64 stamps (log time or header stamp).
    values: (M, k) float64; rows whose length differed were dropped (see reasons).
    names: joint names of the k columns when the message carries them (JointState), else None.
    """

    path: str
    topic: str
    t_ns: IntArray
    values: FloatArray
    names: tuple[str, ...] | None
    notes: tuple[str, ...] = ()


class MissingFieldError(LogReadError):
    """A message path names a field the message does not have."""


def get_field(msg: Any, name: str) -> Any:
    """Return one field of a decoded message (attribute or dict key); KeyError if absent."""
    if isinstance(msg, dict):
        return msg[name]
    try:
        return getattr(msg, name)
    except AttributeError:
        raise KeyError(name) from None


def field_names(msg: Any) -> list[str]:
    """Field names of a decoded message, for error messages."""
    if isinstance(msg, dict):
        return list(msg)
    slots = getattr(msg, "__slots__", None)
    if slots:
        return [s for s in slots if not s.startswith("_")]
    fields = getattr(msg, "__dataclass_fields__", None)
    if fields:
        return [k for k in fields if not k.startswith("_")]
    return [k for k in vars(msg) if not k.startswith("_")] if hasattr(msg, "__dict__") else []


def walk(msg: Any, fields: Sequence[str]) -> Any:
    """Follow fields from the message root; KeyError(name) names the first missing one."""
    value = msg
    for name in fields:
        value = get_field(value, name)
    return value


def to_row(value: Any) -> Any:
    """Turn a leaf into a list of floats: arrays, scalars, bools, or a struct of numeric scalars
    (e.g. iiwa_msgs/JointQuantity a1..a7). None when it is not numeric."""
    if isinstance(value, np.ndarray):
        return value.astype(np.float64).ravel() if value.dtype.kind in "biuf" else None
    if isinstance(value, (bool, int, float, np.number, np.bool_)):
        return [float(value)]
    if isinstance(value, (bytes, bytearray)):
        return [float(x) for x in value]
    if isinstance(value, (list, tuple)):
        out: list[float] = []
        for x in value:
            if isinstance(x, (bool, int, float, np.number, np.bool_)):
                out.append(float(x))
            else:
                return None
        return out
    if isinstance(value, (str, dict)) or value is None:
        return None
    names = field_names(value)
    if names:
        out = []
        for n in names:
            x = getattr(value, n, None)
            if isinstance(x, (bool, int, float, np.number, np.bool_)):
                out.append(float(x))
            else:
                return None
        return out
    return None


def stamp_ns(msg: Any) -> int | None:
    """header.stamp of a message in ns (ROS 2 sec/nanosec, ROS 1 secs/nsecs), None if absent."""
    try:
        stamp = walk(msg, ("header", "stamp"))
    except KeyError:
        return None
    for s, n in (("sec", "nanosec"), ("secs", "nsecs")):
        try:
            return int(get_field(stamp, s)) * 1_000_000_000 + int(get_field(stamp, n))
        except KeyError:
            continue
    to_nsec = getattr(stamp, "to_nsec", None)
    return int(to_nsec()) if callable(to_nsec) else None


def names_for(msg: Any, path: MessagePath) -> tuple[str, ...] | None:
    """Joint names of a path's leaf from its sibling ``name`` field, if it has one."""
    if path.fields[-1] not in NAMED_LEAVES:
        return None
    try:
        names = walk(msg, path.fields[:-1] + ("name",))
    except KeyError:
        return None
    if isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names):
        return tuple(names)
    return None


def select_columns(
    path: MessagePath, values: FloatArray, names: tuple[str, ...] | None
) -> tuple[FloatArray, tuple[str, ...] | None]:
    """Apply the path's index and sign to (M, k) values and their k joint names.

    Returns (M, k') values and k' names (None when the names do not fit the columns).

    Raises:
        IndexError: an int index outside the k columns.
    """
    k = values.shape[1]
    if names is not None and len(names) != k:
        names = None
    if isinstance(path.index, int):
        if not -k <= path.index < k:
            raise IndexError(path.index)
        values = values[:, [path.index]]
    elif path.index is not None:
        values = values[:, path.index[0] : path.index[1]]
    if names is not None:
        names = tuple(path.select(list(names)))
    return (-values if path.negate else values), names


MESSAGE_BLOCK = 1 << 14  # messages decoded and extracted at a time by the streaming readers


def extract_blocks(
    file: str,
    topic: str,
    paths: Sequence[MessagePath],
    batches: Iterable[Sequence[tuple[int, Any]]],
) -> list[Series]:
    """Extract every path of one topic from blocks of (stamp_ns, decoded message) pairs, in file order.

    The rows are gathered block by block (collide.spill.Rows: a long series goes to a temporary
    file), so only one block of decoded messages is held at a time.
    Messages whose row length differs from the most common one are dropped with a note if they
    are at most 1% of the topic; more than that is an error (wrong array length).
    When joint names change between messages, each row is put in the first message's order.

    Raises:
        LogReadError: a field is missing or not numeric, or array lengths vary too much.
    """
    got = [_Rows(file, topic, p) for p in paths]
    for batch in batches:
        for g in got:
            g.add(batch)
    return [g.series() for g in got]


class _Rows:
    """The rows of one path, per row length (in the order first seen), gathered block by block."""

    def __init__(self, file: str, topic: str, path: MessagePath) -> None:
        self.file, self.topic, self.path = file, topic, path
        self.lengths: dict[int, int] = {}  # row length -> count, in the order first seen
        self.rows: dict[int, tuple[spill.Rows, spill.Rows, spill.Rows]] = {}  # values, stamps, names ids
        self.names: dict[tuple[str, ...], int] = {}  # joint names -> id (-1: none)
        self.named: dict[int, dict[int, None]] = {}  # length -> ids of names of that length, first seen first

    def add(self, batch: Sequence[tuple[int, Any]]) -> None:
        path = self.path
        groups: dict[int, tuple[list[Any], list[int], list[int]]] = {}
        for t_ns, msg in batch:
            try:
                leaf = walk(msg, path.fields)
            except KeyError as err:
                raise MissingFieldError(
                    f"{self.file}: topic '{self.topic}' has no field '{err.args[0]}' for path '{path.text}' "
                    f"(fields there: {', '.join(_fields_at(msg, path.fields, err.args[0])) or 'none'}); "
                    "fix the --signal path"
                ) from None
            row = to_row(leaf)
            if row is None:
                raise LogReadError(
                    f"{self.file}: '{path.text}' is a {type(leaf).__name__}, not numbers; "
                    "bind a numeric array or scalar field"
                )
            nm = names_for(msg, path)
            g = groups.get(len(row))
            if g is None:
                g = groups[len(row)] = ([], [], [])
            g[0].append(row)
            g[1].append(t_ns)
            g[2].append(-1 if nm is None else self.names.setdefault(nm, len(self.names)))
        ids_names = list(self.names)
        for k, (rows, t, ids) in groups.items():
            self.lengths[k] = self.lengths.get(k, 0) + len(rows)
            acc = self.rows.get(k)
            if acc is None:
                acc = self.rows[k] = (spill.Rows((k,), np.float64), spill.Rows((), np.int64), spill.Rows((), np.int32))
            acc[0].append(np.asarray(rows, dtype=np.float64).reshape(len(rows), k))
            acc[1].append(_stamps(self.file, self.topic, t))
            acc[2].append(np.asarray(ids, dtype=np.int32))
            named = self.named.setdefault(k, {})
            for i in dict.fromkeys(ids):
                if i >= 0 and len(ids_names[i]) == k:
                    named.setdefault(i)

    def series(self) -> Series:
        path, file, topic = self.path, self.file, self.topic
        if not self.lengths:
            return Series(path.text, topic, _stamps(file, topic, []), np.zeros((0, 0)), None)
        n_msgs = sum(self.lengths.values())
        k = max(self.lengths, key=lambda L: self.lengths[L])
        notes: list[str] = []
        bad = n_msgs - self.lengths[k]
        if bad:
            seen = ", ".join(f"{c}x{L}" for L, c in sorted(self.lengths.items()))
            if bad > max(1, n_msgs // 100):
                raise LogReadError(
                    f"{file}: '{path.text}' has arrays of varying length ({seen} values); "
                    "expected one length per topic: fix the recorder or bind a slice like [0:7]"
                )
            notes.append(
                f"'{path.text}': dropped {bad} of {n_msgs} messages with a wrong array length "
                f"(expected {k}, seen {seen})"
            )
        for other in [length for length in self.rows if length != k]:  # the dropped rows' files go now
            for acc in self.rows.pop(other):
                acc.array()
        values_acc, t_acc, ids_acc = self.rows[k]
        src, t_arr, ids = values_acc.array(), t_acc.array(), ids_acc.array()
        ids_names = list(self.names)
        named = list(self.named.get(k, {}))
        ref_names = ids_names[named[0]] if named else None
        perms: dict[int, list[int]] = {}  # names id -> columns in ref_names' order
        if ref_names is not None:
            ref_set = sorted(ref_names)
            for i in named[1:]:
                nm = ids_names[i]
                if sorted(nm) != ref_set:
                    raise LogReadError(
                        f"{file}: joint names on '{topic}' change from {list(ref_names)} to "
                        f"{list(nm)}; split the log or bind one joint set"
                    )
                pos = {n: j for j, n in enumerate(nm)}
                perm = [pos[n] for n in ref_names]
                if perm != list(range(k)):
                    perms[i] = perm
        try:
            sel, names = select_columns(path, src[:1], ref_names)
        except IndexError:
            raise LogReadError(
                f"{file}: index {path.index} out of range for '{path.text}' ({k} values per message); fix the index"
            ) from None
        if perms or path.index is not None or path.negate:

            def part(a: int, b: int) -> FloatArray:
                v = src[a:b]
                if perms:
                    v = v.copy()
                    for i, perm in perms.items():
                        m = ids[a:b] == i
                        if m.any():
                            v[m] = v[m][:, perm]
                return select_columns(path, v, ref_names)[0]

            values = spill.fill((src.shape[0], sel.shape[1]), part)
        else:
            values = src
        return Series(path=path.text, topic=topic, t_ns=t_arr, values=values, names=names, notes=tuple(notes))


def read_per_topic(
    paths: Sequence[MessagePath], read_topic: Callable[[str, list[MessagePath]], list[Series]]
) -> list[Series]:
    """Series of each path, in the order given; read_topic(topic, its paths) reads a topic once."""
    by_topic: dict[str, list[int]] = {}
    for i, p in enumerate(paths):
        by_topic.setdefault(p.topic, []).append(i)
    out: dict[int, Series] = {}
    for topic, idx in by_topic.items():
        out.update(zip(idx, read_topic(topic, [paths[i] for i in idx])))
    return [out[i] for i in range(len(paths))]


def restamp(path: str, topic: str, msgs: list[tuple[int, Any]], time_source: str) -> list[tuple[int, Any]]:
    """Swap log times for header stamps when asked.

    Raises:
        LogReadError: header time asked for a topic without header.
    """
    if time_source == "log":
        return msgs
    out = []
    for _, m in msgs:
        s = stamp_ns(m)
        if s is None:
            raise LogReadError(f"{path}: topic '{topic}' has no header stamp; use --time log (log receive times)")
        out.append((s, m))
    return out


def _stamps(file: str, topic: str, t: list[int]) -> IntArray:
    """(M,) int64 stamps; stamps beyond int64 ns (year 2262) are corrupt."""
    try:
        return np.asarray(t, dtype=np.int64)
    except OverflowError:
        raise LogReadError(
            f"{file}: a stamp on '{topic}' is beyond the int64 ns range; the log is damaged: re-copy it"
        ) from None


def _fields_at(msg: Any, fields: Sequence[str], missing: str) -> list[str]:
    value = msg
    for name in fields:
        if name == missing:
            break
        try:
            value = get_field(value, name)
        except KeyError:
            break
    return field_names(value)
