"""Tables (CSV) -> Recording, with a column map or the auto-detected layout.

Auto-detection (no bindings): a time column (``time``, ``t``, ``timestamp``, ``stamp``, ``time_s``
in seconds; ``time_ns``/``stamp_ns`` in ns) and, for each signal name, a numbered column group
``<signal>0..<signal>{n-1}`` (or ``<signal>_1..``), e.g. ``q0..q6``, ``dq0..dq6``, ``tau_J0..tau_J6``.
Two groups get special meaning, as in franka_ros/libfranka dumps such as the franka-tactile dataset:
``tau_ext0..`` is Franka's tau_ext_hat_filtered, bound as ``tau_ext_ref`` with its sign flipped
(survey convention, see collide.io.franka); a ``label`` column (1 while in contact) becomes
ground-truth contact intervals with an unknown link (link="", link_index=0, point and force NaN).

Column maps (bindings) name columns instead of message paths: ``q=q0..q6``, ``tau_J=a,b,c``,
``tau_ext_ref=-tau_ext0..tau_ext6``.

ROS 1's ``rostopic echo -p`` tables read as they are: ``%time`` (ns) is the time, the
``field.`` prefix is dropped from the groups (``field.q0..``, ``field.tau_J0..`` of a FrankaState),
``field.position0..`` / ``field.velocity0..`` / ``field.effort0..`` of a JointState bind q / dq /
tau_m, the text columns ``field.name0..`` name their joints, other text columns
(``field.header.frame_id``) are skipped, and ``--time header`` reads ``field.header.stamp`` (ns).
A table without a header row takes its column names from ``columns`` (``--columns``).
"""

from __future__ import annotations

import csv
import re
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from collide import spill
from collide.errors import LogReadError, SignalError
from collide.io.assemble import Binding, assemble, user_bindings
from collide.io.messages import Series
from collide.io.paths import MessagePath, parse_columns
from collide.io.source import JointLimits, TopicInfo
from collide.signals import SIGNAL_NAMES, Contact, GroundTruth, Recording

TIME_COLUMNS_S = ("time", "t", "timestamp", "stamp", "time_s", "t_s")
TIME_COLUMNS_NS = ("time_ns", "stamp_ns", "t_ns", "timestamp_ns", "%time")
ECHO_PREFIX = "field."  # rostopic echo -p: every message field's column
ECHO_STAMP = "field.header.stamp"  # rostopic echo -p: the header stamp [ns]
ECHO_JOINT_STATE = {"position": "q", "velocity": "dq", "effort": "tau_m"}  # as a single JointState topic
FRANKA_TAU_EXT = "tau_ext"
LABEL = "label"
MAX_NS = 2.0**63  # stamps are int64 ns


def _cell_problem(numpy_message: str, n_columns: int) -> str:
    """numpy.loadtxt's complaint, said in the file's terms (line numbers count the header as line 1)."""
    m = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", numpy_message)
    if m:
        before, now, row = (int(g) for g in m.groups())
        return (
            f"line {row + 1} has {now} cells where the lines before it have {before} (the header names "
            f"{n_columns} columns); every row needs one cell per column: fix or remove that line"
        )
    m = re.search(r"could not convert string '(.*)' to float64 at row (\d+), column (\d+)", numpy_message)
    if m:
        text, row, col = m.group(1), int(m.group(2)), int(m.group(3))
        return f"line {row + 2}, column {col}: '{text[:40]}' is not a number; expected a numeric table after the header"
    return f"a cell is not a number ({numpy_message[:200]}); expected a numeric table after the header"


class TableSource:
    """One CSV file, opened read-only."""

    format = "csv"

    def __init__(self, path: str, columns: Sequence[str] | None = None) -> None:
        self.path = path
        self.metadata: dict[str, dict[str, str]] = {}
        self.warnings: list[str] = []
        p = Path(path)
        if p.stat().st_size == 0:
            raise LogReadError(f"{path}: empty file (0 bytes), expected a CSV table with a header row")
        try:
            with open(p, newline="", encoding="utf-8-sig") as f:  # -sig: a leading BOM is not the header's
                sample = f.read(65536)
                f.seek(0)
                try:
                    dialect: Any = csv.Sniffer().sniff(sample.splitlines()[0], delimiters=",;\t ")
                    self.delimiter = dialect.delimiter
                except csv.Error:
                    self.delimiter = ","
                reader = csv.reader(f, delimiter=self.delimiter)
                header = next(reader)
                first = next(reader, None)
        except (UnicodeDecodeError, StopIteration, csv.Error) as err:
            raise LogReadError(
                f"{path}: not a text table ({type(err).__name__}); expected CSV with a header row"
            ) from None
        self.skip_rows = 1
        if columns:
            if _is_header(header, first):
                raise LogReadError(
                    f"{path}: --columns names the columns of a table without a header, but the first row "
                    f"is a header ({', '.join(h.strip() for h in header[:6])}, ...); drop --columns"
                )
            if len(columns) != len(header):
                raise LogReadError(
                    f"{path}: --columns gives {len(columns)} names but the rows have {len(header)} cells; "
                    "give one name per column"
                )
            self.columns = [c.strip() for c in columns]
            self.skip_rows, first = 0, header
        else:
            self.columns = [h.strip() for h in header]
        looks_like_data = not columns and first is not None and not _is_header(header, first)
        if not self.columns or all(_is_number(c) for c in self.columns) or looks_like_data:
            raise LogReadError(
                f"{path}: the first row is not a header; expected column names like time,q0,..,q6, "
                "or name the columns with --columns NAME,..."
            )
        # text columns (joint names, frame ids of rostopic echo -p) are told by the first data row
        cells = [c.strip() for c in first] if first is not None else []
        self.text_columns = {c for c, v in zip(self.columns, cells) if not _is_number(v)}
        self.text_row = dict(zip(self.columns, cells))
        self._data: np.ndarray | None = None

    def _load_blocks(self, dtype: Any, usecols: list[int] | None, ndmin: Literal[1, 2]) -> Iterator[np.ndarray]:
        """np.loadtxt of the rows, spill.BLOCK lines at a time, gathered in spill.Rows (a long table
        goes to a temporary file); the same parser on the same lines, so the same values. Returns
        the blocks' arrays (an iterator), or raises ValueError / OverflowError as np.loadtxt does."""
        import itertools

        with open(self.path, newline=None) as f:  # np.loadtxt(path) opens it so too (text mode, locale encoding)
            for _ in itertools.islice(f, self.skip_rows):
                pass
            while True:
                lines = list(itertools.islice(f, spill.BLOCK))
                if not lines:
                    return
                with warnings.catch_warnings():  # a block of blank or comment lines only
                    warnings.simplefilter("ignore", UserWarning)
                    arr = np.loadtxt(lines, delimiter=self.delimiter, dtype=dtype, ndmin=ndmin, usecols=usecols)
                if arr.shape[0]:
                    yield arr

    def data(self) -> np.ndarray:
        """(rows, columns) float64; non-numeric cells are an error naming the row."""
        if self._data is None:
            numeric = [j for j, c in enumerate(self.columns) if c not in self.text_columns]
            usecols = numeric if self.text_columns else None
            rows = spill.Rows((len(self.columns),), np.float64)
            try:
                width = None
                for arr in self._load_blocks(np.float64, usecols, 2):
                    if width is None:
                        width = arr.shape[1]
                    if arr.shape[1] != width or width != len(numeric):
                        raise ValueError("cells per row vary")
                    full = np.full((arr.shape[0], len(self.columns)), np.nan)
                    full[:, numeric] = arr
                    rows.append(full)
                self._data = rows.array()
            except ValueError:  # the whole file read at once words the error (row numbers and all)
                rows.array()
                self._data = self._data_whole(numeric)
            if self._data.shape[0] == 0:
                raise LogReadError(f"{self.path}: the table has a header but no rows")
        return self._data

    def _data_whole(self, numeric: list[int]) -> np.ndarray:
        try:
            with warnings.catch_warnings():  # "input contained no data": said below, in collide's words
                warnings.simplefilter("ignore", UserWarning)
                arr = np.loadtxt(
                    self.path,
                    delimiter=self.delimiter,
                    skiprows=self.skip_rows,
                    dtype=np.float64,
                    ndmin=2,
                    usecols=numeric if self.text_columns else None,
                )
        except ValueError as err:
            raise LogReadError(f"{self.path}: {_cell_problem(str(err), len(self.columns))}") from None
        if arr.shape[0] == 0:
            raise LogReadError(f"{self.path}: the table has a header but no rows")
        if arr.shape[1] != len(numeric):
            raise LogReadError(
                f"{self.path}: rows have {arr.shape[1]} cells but the header names {len(self.columns)} columns"
            )
        full = np.full((arr.shape[0], len(self.columns)), np.nan)
        full[:, numeric] = arr
        return full

    def int_column(self, name: str) -> np.ndarray | None:
        """A column of integers (ns stamps) as int64, exactly; None when its cells are not all integers."""
        rows = spill.Rows((), np.int64)
        try:
            j = self.columns.index(name)
            for arr in self._load_blocks(np.int64, [j], 1):
                rows.append(arr)
        except (ValueError, OverflowError):
            rows.array()
            return None
        out: np.ndarray = rows.array()
        return out

    def column(self, name: str) -> np.ndarray:
        if name in self.text_columns:
            raise LogReadError(
                f"{self.path}: column '{name}' holds text ('{self.text_row.get(name, '')}'), not numbers; "
                "bind numeric columns"
            )
        try:
            j = self.columns.index(name)
        except ValueError:
            raise LogReadError(
                f"{self.path}: no column '{name}' (columns: {', '.join(self.columns[:12])}"
                f"{', ...' if len(self.columns) > 12 else ''}); fix the column map, e.g. --signal q=q0..q6"
            ) from None
        return self.data()[:, j]

    def time_column(self) -> tuple[str, float] | None:
        for c in self.columns:
            if c.lower() in TIME_COLUMNS_NS:
                return c, 1.0
        for c in self.columns:
            if c.lower() in TIME_COLUMNS_S:
                return c, 1e9
        return None

    def joint_names(self, columns: Sequence[str]) -> tuple[str, ...] | None:
        """The joint names of a rostopic echo -p group (field.position0.. -> field.name0..), else None."""
        stem = re.match(r"^(?P<stem>.*?)\d+$", columns[0]) if columns else None
        if stem is None or not stem.group("stem").startswith(ECHO_PREFIX):
            return None
        parent = stem.group("stem").rsplit(".", 1)[0]  # field.position -> field; field.js.position -> field.js
        names = self.groups().get(f"{parent}.name")
        if names is None or len(names) != len(columns) or not set(names) <= self.text_columns:
            return None
        return tuple(self.text_row[c] for c in names)

    def groups(self) -> dict[str, tuple[str, ...]]:
        """Numbered column groups: stem -> columns in index order (consecutive indices only)."""
        found: dict[str, dict[int, str]] = {}
        for c in self.columns:
            m = re.match(r"^(?P<stem>[A-Za-z_][A-Za-z0-9_.]*?)_?(?P<i>\d+)$", c)
            if m:
                found.setdefault(m.group("stem"), {})[int(m.group("i"))] = c
        out: dict[str, tuple[str, ...]] = {}
        for stem, idx in found.items():
            keys = sorted(idx)
            if keys == list(range(keys[0], keys[0] + len(keys))):
                out[stem] = tuple(idx[k] for k in keys)
        return out

    def topics(self) -> dict[str, TopicInfo]:
        tc = self.time_column()
        first = last = None
        n = self.data().shape[0]
        if tc is not None:
            t = self.column(tc[0])
            t = t[np.abs(t) < MAX_NS / tc[1]] * tc[1]  # NaN and stamps beyond int64 ns: read_table's errors
            if t.size:
                first, last = int(t.min()), int(t.max())
        return {"table": TopicInfo("table", f"csv ({len(self.columns)} columns)", "csv", n, first, last)}

    def read(self, paths: Sequence[MessagePath], time_source: str) -> list[Series]:
        """A table has no message paths: its signals are read by columns (read_table)."""
        given = ", ".join(p.text for p in paths) or "none"
        raise LogReadError(
            f"{self.path}: a CSV table has columns, not message paths ({given}); "
            "bind columns instead, e.g. --signal q=q0..q6"
        )

    def read_raw(self, topic: str) -> list[tuple[int, Any]]:
        return []


def default_columns(source: TableSource) -> dict[str, str]:
    """Signal -> column spec from the column names (see the module docstring)."""
    groups = {stem: cols for stem, cols in source.groups().items() if not set(cols) & source.text_columns}
    # rostopic echo -p: field.q0.. as q0.., and a JointState's position / velocity / effort
    for stem, cols in list(groups.items()):
        if stem.startswith(ECHO_PREFIX):
            leaf = stem[len(ECHO_PREFIX) :]
            groups.setdefault(ECHO_JOINT_STATE.get(leaf, leaf), cols)
    out: dict[str, str] = {}
    for s in SIGNAL_NAMES:
        if s in groups:
            cols = groups[s]
            out[s] = f"{cols[0]}..{cols[-1]}" if len(cols) > 1 else cols[0]
    if "tau_ext_ref" not in out and FRANKA_TAU_EXT in groups:
        cols = groups[FRANKA_TAU_EXT]
        out["tau_ext_ref"] = f"-{cols[0]}..{cols[-1]}"
    return out


def read_table(
    source: TableSource,
    bindings: Mapping[str, str] | None,
    joint_names: Sequence[str] | None,
    time_source: str,
    rate_hz: float | None,
    joint_limits: JointLimits | None,
    log_joint_names: Sequence[str] | None = None,
) -> Recording:
    """A CSV table -> Recording; same cleaning and alignment as the message readers."""
    header_stamps = time_source == "header" and ECHO_STAMP in source.columns
    if time_source != "log" and not header_stamps:
        raise SignalError(
            f"{source.path}: a table has one time column, so --time {time_source} does not apply; use --time log"
        )
    tc = (ECHO_STAMP, 1.0) if header_stamps else source.time_column()
    if tc is None:
        raise LogReadError(
            f"{source.path}: no time column (expected one of {', '.join(TIME_COLUMNS_S + TIME_COLUMNS_NS)}); "
            "rename the time column"
        )
    t_col = source.column(tc[0])
    if not np.isfinite(t_col).all():
        raise SignalError(f"{source.path}: time column '{tc[0]}' has NaN or inf; expected finite times")
    if not (np.abs(t_col) < MAX_NS / tc[1]).all():
        raise SignalError(
            f"{source.path}: time column '{tc[0]}' holds {np.abs(t_col).max():.3g} {'ns' if tc[1] == 1 else 's'}, "
            "beyond the int64 ns range (year 2262); expected seconds, or ns in a column named time_ns"
        )
    t_ns = spill.fill(t_col.shape, lambda a, b: np.round(t_col[a:b] * tc[1]).astype(np.int64), np.int64)
    if tc[1] == 1.0:  # ns stamps (~1.7e18) have 256 ns steps as float64: read the digits as integers
        exact = source.int_column(tc[0])
        if exact is not None:
            t_ns = exact
    chosen = {b.signal: b for b in user_bindings(bindings)}
    used = {c for b in chosen.values() for c in parse_columns(b.path).columns}
    for s, spec in default_columns(source).items():
        if s not in chosen and not (set(parse_columns(spec).columns) & used):
            chosen[s] = Binding(s, spec, "auto", "column names")
    if not chosen:
        raise LogReadError(
            f"{source.path}: no signal columns recognised (columns: {', '.join(source.columns[:12])}); "
            "map them, e.g. --signal q=q0..q6 --signal tau_J=tau_J0..tau_J6"
        )
    raw: dict[str, Series] = {}
    for s, b in chosen.items():
        cols = parse_columns(b.path)
        picked = [source.column(c) for c in cols.columns]
        sign = -1.0 if cols.negate else 1.0

        def part(a: int, b: int, picked: list[np.ndarray] = picked, sign: float = sign) -> np.ndarray:
            v = np.column_stack([c[a:b] for c in picked])
            return -v if sign < 0 else v

        values = spill.fill((picked[0].shape[0], len(picked)), part)
        raw[s] = Series(path=b.path, topic="table", t_ns=t_ns, values=values, names=source.joint_names(cols.columns))
    warnings: list[str] = []
    label = source.column(LABEL) if LABEL in source.columns else None

    def gt(clock: np.ndarray, names: tuple[str, ...]) -> tuple[GroundTruth | None, dict[str, Any]]:
        if label is None:
            return None, {}
        return _label_contacts(t_ns, label, clock), {"ground_truth": "label column (link unknown)"}

    return assemble(
        source.path,
        raw,
        chosen,
        joint_names,
        time_source,
        rate_hz,
        joint_limits,
        warnings,
        gt=gt,
        log_joint_names=log_joint_names,
    )


def _label_contacts(t_ns: np.ndarray, label: np.ndarray, clock: np.ndarray) -> GroundTruth:
    """Contact intervals from runs of label == 1 (times in s from the clock's first sample)."""
    order = np.argsort(t_ns, kind="stable")
    t, lab = t_ns[order], np.nan_to_num(label[order]) > 0.5
    edges = np.diff(np.concatenate(([0], lab.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    nan3 = (float("nan"),) * 3
    contacts = []
    for a, b in zip(starts, ends):
        t0 = (int(t[a]) - int(clock[0])) * 1e-9
        t1 = (int(t[b]) - int(clock[0])) * 1e-9
        if t1 < 0 or t0 > (int(clock[-1]) - int(clock[0])) * 1e-9:
            continue
        contacts.append(Contact(t0, t1, "", 0, nan3, nan3, nan3, profile="label"))
    return GroundTruth(contacts=tuple(contacts), tau_ext=None, meta={"source": "label column"})


def _is_header(row: Sequence[str], below: Sequence[str] | None) -> bool:
    """A header names columns that hold numbers below it: some cell is text where the next row has a number.
    A first row shaped like the next (text where it has text: joint names, frame ids) is data."""
    if below is None:
        return not all(_is_number(c) for c in row)
    return any(not _is_number(h.strip()) and _is_number(v.strip()) for h, v in zip(row, below))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
