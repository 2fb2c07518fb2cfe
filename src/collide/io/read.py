"""read_log: any supported log -> Recording on one uniform clock."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from collide.errors import CollideError, ConfigError, JointMismatchError, LogReadError, SignalError
from collide.io import align
from collide.io.franka import franka_bindings, iiwa_bindings
from collide.io.messages import Series
from collide.io.paths import MessagePath, parse_path
from collide.io.remote import local_copy, local_of, url_of
from collide.io.source import JointLimits, LogSource, TopicInfo
from collide.robot import robots_matching
from collide.signals import SIGNAL_NAMES, Contact, GroundTruth, Recording

GT_TAU = "/collide/ground_truth/tau_ext"
GT_CONTACTS = "/collide/ground_truth/contacts"
HOLD_SIGNALS = ("collision_ref",)
ZERO_CHECKED = ("tau_m", "tau_J")  # torque signals that are dropped when zero in every sample
SLOW_RATE_HZ = 100.0
TIME_SOURCES = ("log", "header")


@dataclass(frozen=True)
class Binding:
    """One signal bound to a message path (or table columns), and how it was chosen.

    how: "--signal" (the caller), "metadata" (collide's own log), "auto" (a message type collide knows).
    """

    signal: str
    path: str
    how: str
    detail: str = ""


def open_source(path: str | Path) -> LogSource:
    """Open a log read-only by its kind: .mcap, .bag, a rosbag2 folder, .csv.

    Raises:
        LogReadError: the path does not exist or is of an unknown kind.
    """
    p = Path(path)
    if not p.exists():
        raise LogReadError(f"{p}: no such file or folder; pass an existing .mcap, .bag, rosbag2 folder or .csv")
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

        return TableSource(str(p))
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
        except (ValueError, TypeError):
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


def user_bindings(bindings: Mapping[str, str] | None) -> list[Binding]:
    """The caller's bindings (signal -> path or columns).

    Raises:
        SignalError: a signal name not in SIGNAL_NAMES.
    """
    for name in bindings or {}:
        if name not in SIGNAL_NAMES:
            raise SignalError(f"unknown signal '{name}' (known: {', '.join(SIGNAL_NAMES)}); fix --signal")
    return [Binding(s, p, "--signal") for s, p in (bindings or {}).items()]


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


def _order(file: str, signal: str, s: Series, target: tuple[str, ...] | None, n: int | None) -> np.ndarray:
    """(M, n) values of s in the target joint order.

    Raises:
        ModelError: names missing from the log, or a nameless array of the wrong length.
    """
    v = s.values
    if s.names is not None and target is not None:
        missing = [j for j in target if j not in s.names]
        if missing:
            matching = robots_matching(s.names)
            hint = (
                f"these are the joints of {' / '.join(matching)}: pass --robot {matching[0]}"
                if matching
                else "pass the matching --robot/--urdf, or name the log's joints with --joint-names NAME,..."
            )
            raise JointMismatchError(
                f"{file}: joints {missing} of the robot model are not in '{s.path}' "
                f"(log joint names: {list(s.names)}); {hint}",
                log_names=tuple(s.names),
                n_values=v.shape[1],
            )
        idx = [s.names.index(j) for j in target]
        if idx == list(range(v.shape[1])):
            return v
        return v[:, idx]
    if n is not None and v.shape[1] != n:
        names = f" {list(target)}" if target else ""
        if s.topic == "table":  # a table binding names columns (paths.parse_columns), not a message path
            per, fix = "row", f"bind {n} columns, e.g. --signal {signal}={signal}0..{signal}{n - 1}"
        else:
            per, fix = "message", f"bind a slice such as {s.path}[0:{n}]"
        raise JointMismatchError(
            f"{file}: '{s.path}' ({signal}) has {v.shape[1]} values per {per} but the robot has "
            f"{n} joints{names}; {fix} or pass the matching --robot",
            n_values=v.shape[1],
        )
    return v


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
            vv = _order(source.path, "ground_truth.tau_ext", named, target, len(target))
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


def degrees_warnings(rec_signals: Mapping[str, np.ndarray], limits: JointLimits | None) -> list[str]:
    """Warn when positions exceed the joint limits by far (0.5 rad), and say if they look like degrees."""
    if limits is None:
        return []
    lower = np.asarray(limits[0], dtype=np.float64)
    upper = np.asarray(limits[1], dtype=np.float64)
    out = []
    for name in ("q", "theta", "q_d"):
        v = rec_signals.get(name)
        if v is None or v.shape[1] != lower.shape[0]:
            continue
        over = (v < lower - 0.5) | (v > upper + 0.5)
        if not over.any():
            continue
        joints = [int(j) + 1 for j in np.flatnonzero(over.any(axis=0))]
        rad = np.deg2rad(v)
        looks_deg = bool(((rad >= lower - 0.05) & (rad <= upper + 0.05)).all())
        hint = (
            "they look like degrees: convert the log to radians" if looks_deg else "check the units and the joint order"
        )
        out.append(
            f"signal '{name}' exceeds the joint limits by more than 0.5 rad on joints {joints} "
            f"(max |{name}| = {np.abs(v).max():.3g}); {hint}"
        )
    return out


def read_log(
    path: str | Path,
    bindings: Mapping[str, str] | None = None,
    joint_names: Sequence[str] | None = None,
    time_source: str = "log",
    rate_hz: float | None = None,
    joint_limits: JointLimits | None = None,
    log_joint_names: Sequence[str] | None = None,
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

    Raises:
        LogReadError: the file cannot be read or lacks what was asked.
        SignalError: a signal is malformed (NaN/inf, too short, no overlap).
        ModelError: joint names or counts do not match joint_names.
    """
    url = url_of(path)
    if url is None:
        with one_line_errors():
            return read_source(
                open_source(local_of(path)), bindings, joint_names, time_source, rate_hz, joint_limits, log_joint_names
            )
    with one_line_errors(), local_copy(url) as local:  # a URL: read a local copy with the same readers
        try:
            rec = read_source(
                open_source(local), bindings, joint_names, time_source, rate_hz, joint_limits, log_joint_names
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
        meta=_collide_meta(source),
        log_joint_names=log_joint_names,
    )


def prefix_map(log_names: Sequence[str], model_names: Sequence[str]) -> dict[str, str] | None:
    """{log name: model name} when the names differ only by a common prefix (fr3_joint1 ->
    panda_joint1, joint_1 -> ur_joint_1), else None. Every model joint must be matched."""
    logs = list(log_names)
    first = model_names[0]
    for cand in logs:
        k = 0  # length of the common suffix of cand and the model's first joint
        while k < min(len(cand), len(first)) and cand[-1 - k] == first[-1 - k]:
            k += 1
        if k == 0 or not any(ch.isalpha() for ch in cand[len(cand) - k :] + first[: len(first) - k]):
            continue  # a shared digit alone, or identical names, is no prefix rule
        p_log, p_model = cand[: len(cand) - k], first[: len(first) - k]
        if p_log == p_model or not all(m.startswith(p_model) for m in model_names):
            continue
        out = {p_log + m[len(p_model) :]: m for m in model_names}
        if all(name in logs for name in out):
            return out
    return None


def rename_joints(
    file: str,
    raw: Mapping[str, Series],
    model_names: Sequence[str] | None,
    log_joint_names: Sequence[str] | None,
    warnings: list[str],
) -> dict[str, Series]:
    """The series with the log's joint names replaced: by --joint-names (in the log's order), or,
    when the model's names are missing but differ only by a common prefix, by the model's (a warning).

    Raises:
        ConfigError: --joint-names of another length than a named series.
    """
    out = dict(raw)
    if log_joint_names:
        given = tuple(log_joint_names)
        for s, r in raw.items():
            k = r.values.shape[1]
            if r.names is not None and len(r.names) != len(given):
                raise ConfigError(
                    f"{file}: --joint-names gives {len(given)} names but '{r.path}' has {len(r.names)} joints "
                    f"{list(r.names)}; give one name per joint of the log, in the log's order"
                )
            if r.names is not None or k == len(given):
                out[s] = Series(r.path, r.topic, r.t_ns, r.values, given, r.notes)
        return out
    if not model_names:
        return out
    target = tuple(model_names)
    named = [r for r in raw.values() if r.names is not None]
    if not named or all(j in named[0].names for j in target):  # type: ignore[operator]
        return out
    mapping = prefix_map(named[0].names or (), target)
    if mapping is None:
        return out
    for s, r in raw.items():
        if r.names is not None:
            out[s] = Series(r.path, r.topic, r.t_ns, r.values, tuple(mapping.get(j, j) for j in r.names), r.notes)
    pairs = [f"{a} -> {b}" for a, b in mapping.items()]
    shown = ", ".join(pairs) if len(pairs) <= 2 else f"{pairs[0]}, ..., {pairs[-1]}"
    warnings.append(
        f"the log's joint names differ from the model's by a prefix: mapped {shown}; "
        "pass --joint-names NAME,... if that is not the order"
    )
    return out


def assemble(
    file: str,
    raw: Mapping[str, Series],
    how: Mapping[str, Binding],
    joint_names: Sequence[str] | None,
    time_source: str,
    rate_hz: float | None,
    joint_limits: JointLimits | None,
    warnings: list[str],
    gt: Any = None,
    meta: Mapping[str, Any] | None = None,
    log_joint_names: Sequence[str] | None = None,
) -> Recording:
    """Clean, order, and align raw series into a Recording (shared by every reader)."""
    raw = rename_joints(file, raw, joint_names, log_joint_names, warnings)
    # a torque read-out that is zero in every sample (fake hardware, a driver without torque sensing)
    # would read as a collision-free 0 Nm log, or as collisions of g(q): it is dropped, with a warning
    zero = {s: raw[s].path for s in ZERO_CHECKED if s in raw and raw[s].values.size and not raw[s].values.any()}
    for s, path in zero.items():
        warnings.append(
            f"signal '{s}' ({path}) is zero in every sample (fake hardware, or a driver without a torque "
            "read-out): not used, so no monitor reads collisions from it; bind a torque field that is filled"
        )
    raw = {s: r for s, r in raw.items() if s not in zero}
    if not raw:
        raise SignalError(f"{file}: every bound signal is zero in every sample ({', '.join(zero)}); nothing to analyse")
    order = [s for s in SIGNAL_NAMES if s in raw]
    primary = "q" if "q" in raw else order[0]
    cleaned: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    grouped: dict[tuple[str, str, str], list[str]] = {}  # (kind, topic or signal, note) -> signals
    for s in order:
        r = raw[s]
        notes: list[tuple[str, str]] = []
        cleaned[s] = align.clean(file, s, r.path, r.t_ns, r.values, notes)
        for kind, note in notes:
            # stamp problems are per topic: say them once for all its signals
            grouped.setdefault((kind, r.topic if kind == "stamps" else s, note), []).append(s)
    for (kind, where, note), sigs in grouped.items():
        if kind == "stamps":
            label = "table rows" if where == "table" else f"topic {where}"
            warnings.append(f"{label} ({', '.join(sigs)}): {note}")
        else:
            warnings.append(f"signal '{where}' ({raw[where].path}): {note}")
    # Joint order: the model's, else the primary's names, else the first named signal's.
    target: tuple[str, ...] | None = tuple(joint_names) if joint_names else None
    if target is None:
        named = [raw[s].names for s in [primary] + order if raw[s].names is not None]
        target = named[0] if named else None
    n = len(target) if target is not None else cleaned[primary][1].shape[1]
    values: dict[str, np.ndarray] = {}
    for s in order:
        r = raw[s]
        t, v = cleaned[s]
        values[s] = _order(file, s, Series(r.path, r.topic, t, v, r.names), target, n)
    t0 = min(int(cleaned[s][0][0]) for s in order)
    for s in order:
        warnings.extend(align.gap_warnings(s, raw[s].path, cleaned[s][0], t0))
    spans = [(s, int(cleaned[s][0][0]), int(cleaned[s][0][-1])) for s in order]
    t_ns = align.uniform_clock(file, cleaned[primary][0], spans, rate_hz)
    signals = {s: align.interpolate(cleaned[s][0], values[s], t_ns, hold=s in HOLD_SIGNALS) for s in order}
    names = target if target is not None else tuple(f"joint{i + 1}" for i in range(n))
    rate = 1e9 * (len(t_ns) - 1) / float(t_ns[-1] - t_ns[0])
    if rate < SLOW_RATE_HZ:
        warnings.append(
            f"the log runs at {rate:.3g} Hz (below {SLOW_RATE_HZ:g} Hz): detection delays cannot be judged from it"
        )
    warnings.extend(degrees_warnings(signals, joint_limits))
    ground_truth, gt_meta = gt(t_ns, names) if gt is not None else (None, {})
    full_meta: dict[str, Any] = {}
    for k, v in (meta or {}).items():
        if k != "bindings":
            full_meta[k] = v
    full_meta.update(gt_meta)
    full_meta["bindings_how"] = {s: how[s].how for s in order}
    if zero:
        full_meta["zero_signals"] = zero
    return Recording(
        t_ns=t_ns,
        signals=signals,
        joint_names=tuple(names),
        path=str(file),
        sources={s: raw[s].path for s in order},
        time_source=time_source,
        ground_truth=ground_truth,
        warnings=tuple(dict.fromkeys(warnings)),
        meta=full_meta,
    )
