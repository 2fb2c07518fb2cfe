"""read_log: any supported log -> Recording on one uniform clock."""

from __future__ import annotations

import contextlib
import json
import os
import stat
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from collide.errors import CollideError, ConfigError, LogReadError, SignalError
from collide.infile import kind as file_kind
from collide.io import align
from collide.io.assemble import Binding, assemble, in_joint_order, rename_joints, user_bindings
from collide.io.franka import franka_bindings, iiwa_bindings
from collide.io.messages import Series
from collide.io.paths import MessagePath, parse_path
from collide.io.remote import local_copy, local_of, url_of
from collide.io.source import JointLimits, LogSource, TopicInfo
from collide.signals import SIGNAL_NAMES, Contact, GroundTruth, Recording

GT_TAU = "/collide/ground_truth/tau_ext"
GT_CONTACTS = "/collide/ground_truth/contacts"
TIME_SOURCES = ("log", "header")


def open_source(path: str | Path, table_columns: Sequence[str] | None = None) -> LogSource:
    """Open a log read-only by its kind: .mcap, .bag, a rosbag2 folder, .csv.

    Raises:
        LogReadError: the path does not exist or is of an unknown kind.
    """
    p = Path(path)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise LogReadError(
            f"{p}: no such file or folder; pass an existing .mcap, .bag, rosbag2 folder or .csv"
        ) from None
    except OSError as err:  # EACCES on a folder above it, ELOOP, ENAMETOOLONG
        raise LogReadError(f"{p}: cannot open ({err.strerror}); check the path and its permissions") from None
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):  # refused before opening: a FIFO would block forever
        raise LogReadError(
            f"{p}: is {file_kind(mode)}, not a log file; copy the data to a regular .mcap, .bag or .csv file first"
        )
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            from collide.io.bags import BagSource

            # a rosbag2 folder of one MCAP file: read it directly (fast path, collide metadata)
            mcaps = sorted(p.glob("*.mcap"))
            meta = (p / "metadata.yaml").read_text(encoding="utf-8", errors="replace")
            if len(mcaps) == 1 and "storage_identifier: mcap" in meta:
                from collide.io.mcap_reader import McapSource

                src = McapSource(str(mcaps[0]))
                src.format = "rosbag2 (mcap)"
                return src
            return BagSource(str(p))
        raise LogReadError(f"{p}: folder without metadata.yaml; expected a rosbag2 folder or a log file")
    suffix = p.suffix.lower()
    if suffix in (".csv", ".tsv", ".txt"):
        from collide.io.tables import TableSource

        return TableSource(str(p), table_columns)
    if suffix == ".db3":
        if (p.parent / "metadata.yaml").is_file():
            from collide.io.bags import BagSource

            return BagSource(str(p.parent))
        raise LogReadError(f"{p}: a .db3 without metadata.yaml beside it; pass the rosbag2 folder")
    try:
        with open(p, "rb") as f:
            head = f.read(13)
    except OSError as err:
        raise LogReadError(f"{p}: cannot open ({err.strerror}); check the path and its permissions") from None
    if p.stat().st_size == 0:
        raise LogReadError(f"{p}: empty file (0 bytes), expected a log; re-record or re-copy it")
    if head.startswith(b"#ROSBAG"):
        from collide.io.bags import BagSource

        return BagSource(str(p))
    if suffix == ".mcap" or head.startswith(b"\x89MCAP"):
        from collide.io.mcap_reader import McapSource

        return McapSource(str(p))
    if suffix == ".bag":
        raise LogReadError(f"{p}: not a ROS 1 bag (no #ROSBAG header); the file is damaged or of another kind")
    raise LogReadError(
        f"{p}: unknown log kind '{suffix or 'no suffix'}'; collide reads .mcap, .bag, rosbag2 folders and .csv"
    )


def _collide_meta(source: LogSource) -> dict[str, Any]:
    raw = source.metadata.get("collide")
    if not raw:
        return {}
    out: dict[str, Any] = dict(raw)
    if "bindings" in raw:
        try:
            b = json.loads(raw["bindings"])
        except (ValueError, TypeError, RecursionError):  # RecursionError: nested too deeply
            b = None
        if not isinstance(b, dict) or not all(isinstance(v, str) and _is_path(v) for v in b.values()):
            raise LogReadError(
                f"{source.path}: the 'collide' metadata record has invalid 'bindings' JSON "
                "(expected an object of signal -> /topic.field); pass the signals with --signal NAME=/topic.field"
            )
        out["bindings"] = {k: v for k, v in b.items() if k in SIGNAL_NAMES}
    return out


def _is_path(text: str) -> bool:
    try:
        parse_path(text)
    except ConfigError:
        return False
    return True


def default_bindings(source: LogSource, topics: Mapping[str, TopicInfo]) -> list[Binding]:
    """Bindings collide chooses without --signal (metadata, then Franka/iiwa types, then one JointState)."""
    meta = _collide_meta(source)
    if meta.get("bindings"):
        return [Binding(s, p, "metadata", "collide simulator log") for s, p in meta["bindings"].items()]
    for robot_bindings in (franka_bindings, iiwa_bindings):
        found = [Binding(s, p, "auto", t.type) for t in topics.values() for s, p in robot_bindings(t).items()]
        if found:
            return found
    js = [t for t in topics.values() if t.is_joint_state and not t.name.startswith("/collide/")]
    if len(js) == 1:
        name = js[0].name
        return [
            Binding("q", f"{name}.position", "auto", "single JointState topic"),
            Binding("dq", f"{name}.velocity", "auto", "single JointState topic"),
            Binding("tau_m", f"{name}.effort", "auto", "single JointState topic"),
        ]
    return []


def resolve_bindings(
    source: LogSource, topics: Mapping[str, TopicInfo], bindings: Mapping[str, str] | None
) -> list[Binding]:
    """The caller's bindings, completed by the defaults for signals (and fields) not yet bound."""
    out = user_bindings(bindings)
    user = {b.signal for b in out}
    used_paths = {b.path.lstrip("-").strip() for b in out}
    for b in default_bindings(source, topics):
        if b.signal in user or b.path.lstrip("-") in used_paths:
            continue
        out.append(b)
    return out


def _no_bindings_error(source: LogSource, topics: Mapping[str, TopicInfo]) -> LogReadError:
    listing = ", ".join(f"{t.name} ({t.type or t.encoding})" for t in topics.values()) or "none"
    return LogReadError(
        f"{source.path}: cannot tell which fields hold the robot's signals (topics: {listing}); "
        "bind them, e.g. --signal q=/joint_states.position --signal tau_J=/joint_states.effort"
    )


def _check_topics(source: LogSource, topics: Mapping[str, TopicInfo], paths: Sequence[MessagePath]) -> None:
    for p in paths:
        if p.topic not in topics:
            listing = ", ".join(sorted(topics)) or "none"
            raise LogReadError(
                f"{source.path}: topic '{p.topic}' (from '{p.text}') not in the log (topics: {listing}); "
                "fix the --signal path"
            )


def read_series(
    source: LogSource, bindings: Sequence[Binding], time_source: str, warnings: list[str]
) -> dict[str, Series]:
    """Read the raw series of each binding. Defaults that fail (field missing or empty) are dropped
    with a warning; the caller's own bindings must succeed."""
    topics = source.topics()
    parsed = {b.signal: parse_path(b.path) for b in bindings}
    explicit = [b for b in bindings if b.how == "--signal"]
    _check_topics(source, topics, [parsed[b.signal] for b in explicit])
    out: dict[str, Series] = {}
    # Read all paths of a topic together (one decode per topic); the caller's topics were checked.
    todo = [b for b in bindings if parsed[b.signal].topic in topics]
    warnings.extend(
        f"default binding {b.signal}={b.path} skipped: topic not in the log" for b in bindings if b not in todo
    )
    try:
        series = source.read([parsed[b.signal] for b in todo], time_source)
        results: list[Series | LogReadError] = list(series)
    except LogReadError:
        # Fall back to one path at a time, to tell which default failed.
        results = []
        for b in todo:
            try:
                results.extend(source.read([parsed[b.signal]], time_source))
            except LogReadError as err:
                # a default that fails (field missing, lengths varying) is dropped with a warning;
                # if none survives, its error is raised below
                if b.how == "--signal":
                    raise
                results.append(err)
    errors = [r for r in results if isinstance(r, LogReadError)]
    for b, res in zip(todo, results):
        if isinstance(res, LogReadError):
            warnings.append(f"default binding {b.signal}={b.path} skipped: {res}")
            continue
        warnings.extend(res.notes)
        if res.values.shape[0] == 0 or res.values.shape[1] == 0:
            what = "no messages" if res.values.shape[0] == 0 else "empty arrays"
            if b.how == "--signal":
                raise LogReadError(
                    f"{source.path}: '{b.path}' holds {what}; expected numbers for signal '{b.signal}': "
                    "bind a field that is filled"
                )
            if res.values.shape[0] > 0:  # an empty JointState field is normal: say so quietly
                warnings.append(f"signal '{b.signal}' not read: {b.path} holds {what}")
            continue
        out[b.signal] = res
    if not out and errors:
        raise errors[0]
    return out


def _ground_truth(
    source: LogSource,
    topics: Mapping[str, TopicInfo],
    t_ns: np.ndarray,
    target: tuple[str, ...],
    time_source: str,
    warnings: list[str],
    log_joint_names: Sequence[str] | None = None,
) -> tuple[GroundTruth | None, dict[str, Any]]:
    meta: dict[str, Any] = {}
    if GT_TAU not in topics and GT_CONTACTS not in topics:
        return None, meta
    tau = None
    if GT_TAU in topics:
        (s,) = source.read([parse_path(f"{GT_TAU}.effort")], time_source)
        if s.values.shape[0] >= 2 and s.values.shape[1] > 0:
            notes: list[tuple[str, str]] = []
            tt, vv = align.clean(source.path, "ground_truth.tau_ext", s.path, s.t_ns, s.values, notes)
            warnings.extend(f"signal 'ground_truth.tau_ext' ({s.path}): {note}" for _, note in notes)
            named = rename_joints(
                source.path, {"gt": Series(s.path, s.topic, tt, vv, s.names)}, target, log_joint_names, []
            )["gt"]  # the log's joint names as the robot signals' (--joint-names, a prefix)
            vv = in_joint_order(source.path, "ground_truth.tau_ext", named, target, len(target))
            if tt[0] > t_ns[0] or tt[-1] < t_ns[-1]:
                warnings.append("ground-truth tau_ext does not cover the whole clock; held at its ends")
            tau = align.interpolate(tt, vv, t_ns)
    contacts: list[Contact] = []
    if GT_CONTACTS in topics:
        for _, msg in source.read_raw(GT_CONTACTS):
            if not isinstance(msg, dict):
                raise LogReadError(f"{source.path}: {GT_CONTACTS} is not JSON objects; it was not written by collide")
            try:
                for c in msg.get("contacts", []):
                    contacts.append(
                        Contact(
                            t_start_s=float(c["t_start_s"]),
                            t_end_s=float(c["t_end_s"]),
                            link=str(c["link"]),
                            link_index=int(c["link_index"]),
                            point_world_m=_vec3(c.get("point_world_m")),
                            point_link_m=_vec3(c.get("point_link_m")),
                            force_world_n=_vec3(c.get("force_world_n")),
                            profile=str(c.get("profile", "ramp-hold-release")),
                        )
                    )
            except (KeyError, TypeError, ValueError) as err:
                what = f"lacks the key {err}" if isinstance(err, KeyError) else f"is malformed ({err})"
                raise LogReadError(
                    f"{source.path}: a contact in {GT_CONTACTS} {what}; expected the layout of "
                    "docs/architecture.md (t_start_s, t_end_s, link, link_index, 3-vectors)"
                ) from None
            for k in ("scenario", "seed", "robot", "flexible", "effects", "joint_stiffness", "motor_inertia"):
                if k in msg:
                    meta[k] = msg[k]
    return GroundTruth(contacts=tuple(contacts), tau_ext=tau, meta=dict(meta)), meta


def _vec3(v: Any) -> tuple[float, float, float]:
    if v is None:
        return (float("nan"),) * 3
    a, b, c = (float(x) for x in v)
    return (a, b, c)


def read_log(
    path: str | Path,
    bindings: Mapping[str, str] | None = None,
    joint_names: Sequence[str] | None = None,
    time_source: str = "log",
    rate_hz: float | None = None,
    joint_limits: JointLimits | None = None,
    log_joint_names: Sequence[str] | None = None,
    table_columns: Sequence[str] | None = None,
) -> Recording:
    """Read a log into a Recording on one uniform clock (see collide.io.align for the rule).

    Args:
        path: .mcap, .bag, rosbag2 folder or .csv; opened read-only.
        bindings: signal -> message path (``/topic.field[i]``, leading ``-`` negates) or, for
            tables, columns (``q0..q6``). Unbound signals get collide's defaults.
        joint_names: the robot model's joints in model order; named messages are reordered to it,
            nameless arrays are taken in this order (their length is checked).
        time_source: "log" (log/receive time) or "header" (header.stamp).
        rate_hz: clock rate; default the primary topic's median rate (the topic of q, else of the
            first bound signal in SIGNAL_NAMES order).
        joint_limits: (lower, upper) (n,) radians, model order, for the degrees check (a warning).
        log_joint_names: names for the log's joints, in the log's order (--joint-names): they
            replace the names the messages carry, and name nameless arrays of as many values.
        table_columns: column names of a CSV without a header row (--columns).

    Raises:
        LogReadError: the file cannot be read or lacks what was asked.
        SignalError: a signal is malformed (NaN/inf, too short, no overlap).
        ModelError: joint names or counts do not match joint_names.
    """
    url = url_of(path)
    if url is None:
        with one_line_errors():
            return read_source(
                open_source(local_of(path), table_columns),
                bindings,
                joint_names,
                time_source,
                rate_hz,
                joint_limits,
                log_joint_names,
            )
    with one_line_errors(), local_copy(url) as local:  # a URL: read a local copy with the same readers
        try:
            rec = read_source(
                open_source(local, table_columns),
                bindings,
                joint_names,
                time_source,
                rate_hz,
                joint_limits,
                log_joint_names,
            )
        except CollideError as err:
            new = type(err)(str(err).replace(str(local), url))
            new.__dict__.update(err.__dict__)  # JointMismatchError's log_names / n_values
            raise new from None
    return replace(
        rec, path=rec.path.replace(str(local), url), warnings=tuple(w.replace(str(local), url) for w in rec.warnings)
    )


def one_line(text: str) -> str:
    """text as one printable line: line breaks and blank runs become one space, other control bytes '?'."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else "?" for c in " ".join(text.split()))


@contextlib.contextmanager
def one_line_errors() -> Iterator[None]:
    """Keep error messages one printable line even when they quote bytes of a damaged file
    or a library's multi-line message (e.g. a YAML parser's)."""
    try:
        yield
    except CollideError as err:
        text = str(err)
        clean = one_line(text)
        if clean == text:
            raise
        new = type(err)(clean)
        new.__dict__.update(err.__dict__)  # JointMismatchError's log_names / n_values
        raise new from None


def read_source(
    source: LogSource,
    bindings: Mapping[str, str] | None = None,
    joint_names: Sequence[str] | None = None,
    time_source: str = "log",
    rate_hz: float | None = None,
    joint_limits: JointLimits | None = None,
    log_joint_names: Sequence[str] | None = None,
) -> Recording:
    """read_log on an opened source (see read_log)."""
    if time_source not in TIME_SOURCES:
        raise SignalError(f"time source '{time_source}' unknown; use one of {', '.join(TIME_SOURCES)}")
    from collide.io.tables import TableSource, read_table

    if isinstance(source, TableSource):
        return read_table(source, bindings, joint_names, time_source, rate_hz, joint_limits, log_joint_names)
    warnings: list[str] = []
    topics = source.topics()
    warnings.extend(source.warnings)
    chosen = resolve_bindings(source, topics, bindings)
    if not chosen:
        raise _no_bindings_error(source, topics)
    raw = read_series(source, chosen, time_source, warnings)
    if not raw:
        raise _no_bindings_error(source, topics)
    how = {b.signal: b for b in chosen}
    return assemble(
        source.path,
        raw,
        how,
        joint_names,
        time_source,
        rate_hz,
        joint_limits,
        warnings,
        gt=lambda t, target: _ground_truth(source, topics, t, target, time_source, warnings, log_joint_names),
        meta={**_collide_meta(source), "read_path": getattr(source, "read_path", "") or source.format},
        log_joint_names=log_joint_names,
    )
