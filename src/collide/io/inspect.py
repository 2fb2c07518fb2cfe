"""inspect_log: what a log holds and what collide would read from it (for `collide info`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from collide.errors import CollideError
from collide.io.assemble import SLOW_RATE_HZ, Binding
from collide.io.read import (
    one_line,
    one_line_errors,
    open_source,
    read_source,
    resolve_bindings,
)
from collide.io.remote import local_copy, local_of, url_of
from collide.io.source import TopicInfo

SignalInfo = Binding  # one signal collide found: where from and how it was chosen ("auto", "metadata", "--signal")


@dataclass(frozen=True)
class LogInfo:
    """Summary of a log. Times are ns (log time); rates in Hz.

    signals: what read_log binds (after reading; a default that failed is not listed).
    read_error: why read_log failed on this log with these options, or None.
    """

    path: str
    format: str
    topics: tuple[TopicInfo, ...]
    start_ns: int | None
    end_ns: int | None
    signals: tuple[SignalInfo, ...]
    joint_names: tuple[str, ...]
    clock_rate_hz: float
    n_samples: int
    time_source: str
    gaps: tuple[str, ...]
    warnings: tuple[str, ...]
    read_error: str | None = None
    metadata: Mapping[str, Mapping[str, str]] | None = None
    n_contacts: int | None = None  # ground-truth contacts (simulator log or label column), None: no ground truth

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9


def inspect_log(
    path: str | Path,
    bindings: Mapping[str, str] | None = None,
    time_source: str = "log",
    table_columns: Sequence[str] | None = None,
) -> LogInfo:
    """Describe a log: topics, counts, rates, span, the signals read_log would use, joints, gaps.

    Raises:
        LogReadError: the file cannot be opened at all (a failure to bind signals is reported in
        LogInfo.read_error instead, so the topics can still be shown).
    """
    url = url_of(path)
    if url is None:
        with one_line_errors():
            return _inspect(local_of(path), bindings, time_source, table_columns)
    with one_line_errors(), local_copy(url) as local:  # a URL: inspect a local copy
        try:
            info = _inspect(local, bindings, time_source, table_columns)
        except CollideError as err:
            raise type(err)(str(err).replace(str(local), url)) from None
    return replace(
        info,
        path=url,
        warnings=tuple(w.replace(str(local), url) for w in info.warnings),
        read_error=info.read_error.replace(str(local), url) if info.read_error else None,
    )


def _inspect(
    path: str | Path, bindings: Mapping[str, str] | None, time_source: str, table_columns: Sequence[str] | None
) -> LogInfo:
    source = open_source(path, table_columns)
    topics = source.topics()
    firsts = [t.first_ns for t in topics.values() if t.first_ns is not None]
    lasts = [t.last_ns for t in topics.values() if t.last_ns is not None]
    warnings: list[str] = list(source.warnings)
    signals: tuple[SignalInfo, ...] = ()
    joint_names: tuple[str, ...] = ()
    rate = 0.0
    n_samples = 0
    n_contacts = None
    error = None
    try:
        chosen = {b.signal: b for b in resolve_bindings(source, topics, bindings)} if source.format != "csv" else {}
        rec = read_source(source, bindings=bindings, time_source=time_source)
        how = rec.meta.get("bindings_how", {})
        signals = tuple(
            SignalInfo(
                s,
                p,
                str(how.get(s, "auto")) if isinstance(how, dict) else "auto",
                chosen[s].detail if s in chosen else "",
            )
            for s, p in rec.sources.items()
        )
        joint_names = rec.joint_names
        rate = rec.rate_hz
        n_samples = rec.n_samples
        n_contacts = len(rec.ground_truth.contacts) if rec.ground_truth is not None else None
        warnings.extend(rec.warnings)
    except CollideError as err:
        error = one_line(str(err))
    bound_topics = {p.lstrip("-").split(".", 1)[0] for p in (s.path for s in signals)}
    for t in topics.values():
        if t.name in bound_topics and 0 < t.rate_hz < SLOW_RATE_HZ:
            warnings.append(
                f"topic {t.name} is recorded at {t.rate_hz:.3g} Hz (franka_ros publishes franka_states at 30 Hz "
                "by default): detection delays cannot be judged from it; record at >= 1 kHz"
            )
    gaps = tuple(w for w in warnings if "gaps longer than" in w)
    # the span is the robot's signals': latched topics (robot_description, tf_static) recorded at
    # log time 0, or long before, would stretch it to decades
    bound = [t for t in topics.values() if t.name in bound_topics and t.first_ns is not None]
    if bound:
        firsts = [t.first_ns for t in bound if t.first_ns is not None]
        lasts = [t.last_ns for t in bound if t.last_ns is not None]
    return LogInfo(
        path=str(path),
        format=source.format,
        topics=tuple(sorted(topics.values(), key=lambda t: t.name)),
        start_ns=min(firsts) if firsts else None,
        end_ns=max(lasts) if lasts else None,
        signals=signals,
        joint_names=joint_names,
        clock_rate_hz=rate,
        n_samples=n_samples,
        time_source=time_source,
        gaps=gaps,
        warnings=tuple(dict.fromkeys(w for w in warnings if w not in gaps)),
        read_error=error,
        metadata=dict(source.metadata),
        n_contacts=n_contacts,
    )
