"""The thresholds file (calibrate-threshold writes it, analyze and compare read it): one owner.

A `ThresholdsFile` is read once (`ThresholdsFile.load`) and written once (`ThresholdsFile.dumps`);
nothing else parses or formats the TOML. It holds

- per monitor, the thresholds of eq. 54 (`threshold`, optional `center` and `settle_s`, read
  back by `thresholds`) and what the calibration recorded beside them (mu_max, margin, peaks...);
- a top-level `threshold` for every monitor not listed (hand-written files);
- the settings the thresholds were calibrated with (`robot` and the keys of RECORDED: k_o,
  beta_method, variant), which `resolve` applies when the user passes none and which an option
  that contradicts them turns into a one-line error: thresholds calibrated at one K_O are wrong
  at another (the residual's noise and its response to a contact, eq. 48, both change);
- an optional [friction] table (calibrate-threshold --friction), the compensation calibrated with;
- optional [payload] and [static_offset] tables (calibrate-threshold --payload / --static-offset,
  collide.model_error): the measured model error the thresholds were calibrated without;
- optionally, per monitor, the two levels and the levels per motion phase (issue 13 item 7):
  `phase_threshold` and `phase_center` (rows rest, moving, accelerating: collide.phases),
  `collision_threshold` (one per column) and `phase_collision_threshold` (per phase), with the
  rule that set them (`collision_rule`: "gumbel", the extreme-value fit of calibration.collision_levels
  whose numbers are recorded beside it, or "factor") for the record. A file without them has one
  level in every phase, and its collision level is detect.COLLISION_FACTOR times the contact level.

- optionally, per monitor, its own `k_o` (calibrate-threshold's operating point, chosen per
  monitor on labelled logs: k_o_of): analyze and compare run that monitor at it; the top-level
  k_o (the first monitor's) applies to the others, and an explicit --k-o must agree with both.

Old files (no settings, `epsilon_safe` a number, `[monitors.name]` without quotes, a flat
`threshold = 2.0`) load as before. A new recorded setting is one more `Recorded` in RECORDED:
the calibration writes it, analyze and compare apply and check it.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from collide.detect import Thresholds, auto_thresholds_for, with_startup
from collide.errors import ConfigError
from collide.infile import read_input_text
from collide.phases import PHASES

FloatArray = npt.NDArray[np.float64]
# a settle_s (the start-up left out) above this is a mistake, not a settling time
MAX_SETTLE_S = 3600.0
TomlValue = str | int | float | bool | Sequence[str] | Sequence[float] | Sequence[int]


@dataclass(frozen=True)
class Recorded:
    """A monitor setting the file records: its top-level key, the option that sets it, its default."""

    key: str
    option: str
    default: float | str


# The settings a calibration depends on, written at the top of the file and applied on reading.
RECORDED: tuple[Recorded, ...] = (
    Recorded("k_o", "--k-o", 50.0),
    Recorded("beta_method", "--beta-method", "rnea"),
    Recorded("variant", "--variant", "raw"),
)


@dataclass(frozen=True)
class MonitorEntry:
    """One `[monitors."<name>"]` section: its keys in file order, and the comment lines above it.

    Keys read back: threshold (one number or one per column), center, settle_s; the others are
    the calibration's record (mu_max, epsilon_safe, margin, bias, unit, peak_*, samples).
    """

    values: Mapping[str, object]
    comments: tuple[str, ...] = ()


@dataclass(frozen=True)
class ThresholdsFile:
    """A thresholds file, parsed: robot, recorded settings, per-monitor thresholds, friction.

    path: where it was read (None for one built in memory); it names the file in messages and
    in Thresholds.source. settings: RECORDED keys present in the file (absent in old files).
    default: a top-level `threshold` for monitors without a section (None: none).
    """

    path: Path | None = None
    robot: str | None = None
    settings: Mapping[str, float | str] = field(default_factory=dict)
    monitors: Mapping[str, MonitorEntry] = field(default_factory=dict)
    default: object | None = None
    friction: Mapping[str, object] | None = None
    header: tuple[str, ...] = ()
    payload: Mapping[str, object] | None = None
    static_offset: Mapping[str, object] | None = None

    # ---- reading ----

    @classmethod
    def load(cls, path: str | Path) -> ThresholdsFile:
        """Read and check a thresholds file.

        Raises:
            ConfigError: missing, unreadable, not TOML, or a section / setting of the wrong type.
        """
        path = Path(path)
        text = read_input_text(path, "thresholds file")  # a FIFO or a device is refused unopened
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"thresholds file '{path}' is not valid TOML: {err}") from None
        except RecursionError:
            raise ConfigError(f"thresholds file '{path}' is nested too deeply to be a thresholds file") from None
        except ValueError as err:  # an integer of more than 4300 digits
            raise ConfigError(f"thresholds file '{path}' holds a number out of range ({err})") from None
        return cls.from_dict(doc, path)

    @classmethod
    def from_dict(cls, doc: Mapping[str, object], path: Path | None = None) -> ThresholdsFile:
        """The file from its parsed TOML (see load)."""
        where = f"thresholds file '{path}'"
        tables = doc.get("monitors", {})
        if not isinstance(tables, dict):
            raise ConfigError(
                f"{where}: 'monitors' must be a table of [monitors.<name>] sections; "
                "write it as collide calibrate-threshold does"
            )
        monitors: dict[str, MonitorEntry] = {}
        for name, section in tables.items():
            if not isinstance(section, dict):
                raise ConfigError(
                    f"{where}: 'monitors.{name}' is not a table; write [monitors.{name}] threshold = [...]"
                )
            monitors[name] = MonitorEntry(dict(section))
        friction = doc.get("friction")
        if friction is not None and not isinstance(friction, dict):
            raise ConfigError(
                f"{where}: 'friction' must be a [friction] table of viscous / coulomb / velocity "
                "lists; write it with collide calibrate-threshold --friction"
            )
        tables_of: dict[str, dict[str, object] | None] = {}
        for key, how in (("payload", "--payload"), ("static_offset", "--static-offset")):
            table = doc.get(key)
            if table is not None and not isinstance(table, dict):
                raise ConfigError(
                    f"{where}: '{key}' must be a [{key}] table; write it with collide calibrate-threshold {how}"
                )
            tables_of[key] = dict(table) if table is not None else None
        robot = doc.get("robot")
        if robot is not None and not isinstance(robot, str):
            raise ConfigError(f'{where}: robot must be a name in quotes, e.g. robot = "panda", got {robot!r}')
        settings: dict[str, float | str] = {}
        for rec in RECORDED:
            value = doc.get(rec.key)
            if value is None:
                continue
            if isinstance(rec.default, float) and isinstance(value, str):  # per-joint K_O: "k_1,...,k_n"
                settings[rec.key] = _numbers_text(value, rec.key, where)
            elif isinstance(rec.default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise ConfigError(f"{where}: {rec.key} must be a number, got {value!r}")
                settings[rec.key] = float(value)
            elif isinstance(value, str):
                settings[rec.key] = value
            else:
                raise ConfigError(f"{where}: {rec.key} must be a name in quotes, got {value!r}")
        return cls(
            path=path,
            robot=robot,
            settings=settings,
            monitors=monitors,
            default=doc.get("threshold"),
            friction=dict(friction) if friction is not None else None,
            payload=tables_of["payload"],
            static_offset=tables_of["static_offset"],
        )

    @property
    def name(self) -> str:
        """How messages name the file."""
        return f"thresholds file '{self.path}'" if self.path is not None else "thresholds file"

    def has(self, monitor: str) -> bool:
        """Whether the file gives thresholds for this monitor (a section, or a top-level threshold)."""
        return self.default is not None or monitor in self.monitors

    def thresholds(self, monitor: str, n_columns: int) -> Thresholds:
        """The monitor's thresholds for a residual of n_columns: its section, else the top-level one.

        A single number applies to every column.

        Raises:
            ConfigError: no threshold for this monitor, or values of the wrong size or sign.
        """
        where = f"thresholds file '{self.path}'"
        entry = self.monitors.get(monitor)
        section = entry.values if entry is not None else {}
        raw = section.get("threshold", self.default)
        if raw is None:
            raise ConfigError(
                f"{where} has no threshold for monitor '{monitor}'; add "
                f"[monitors.{monitor}] threshold = [...] (collide calibrate-threshold writes one)"
            )
        expected = f"expected {n_columns} positive values"
        try:
            values = np.atleast_1d(np.asarray(raw, dtype=np.float64))
        except (TypeError, ValueError):
            raise ConfigError(f"{where}, monitor '{monitor}': {expected}, got {raw!r}") from None
        if values.size == 1:
            values = np.full(n_columns, float(values.flat[0]))
        if values.shape != (n_columns,) or not np.all(values > 0):
            raise ConfigError(f"{where}, monitor '{monitor}': {expected}, got {values.tolist()}")
        if not np.all(np.isfinite(values)):  # inf never fires, nan never compares: both silently "no event"
            raise ConfigError(f"{where}, monitor '{monitor}': thresholds must be finite, got {values.tolist()}")
        center = self._center(monitor, section.get("center"), n_columns)
        settle = section.get("settle_s", 0.0)
        if isinstance(settle, bool) or not isinstance(settle, (int, float)) or not 0 <= settle <= MAX_SETTLE_S:
            raise ConfigError(
                f"{where}, monitor '{monitor}': settle_s must be a number of seconds in [0, {MAX_SETTLE_S:g}], "
                f"got {settle!r}"
            )
        phase_values = self._matrix(monitor, section, "phase_threshold", n_columns, positive=True)
        phase_center = self._matrix(monitor, section, "phase_center", n_columns, positive=False)
        phase_collision = self._matrix(monitor, section, "phase_collision_threshold", n_columns, positive=True)
        collision = self._matrix(monitor, section, "collision_threshold", n_columns, positive=True, rows=None)
        return Thresholds(
            values=values,
            source=f"file: {self.path}" + (", per motion phase" if phase_values is not None else ""),
            center=center,
            settle_s=float(settle),
            phase_values=phase_values,
            phase_center=phase_center if phase_values is not None else None,
            collision_values=collision,
            phase_collision=phase_collision if phase_values is not None else None,
        )

    def _matrix(
        self,
        monitor: str,
        section: Mapping[str, object],
        key: str,
        n_columns: int,
        positive: bool,
        rows: int | None = len(PHASES),
    ) -> FloatArray | None:
        """The optional per-phase levels `key = [[...], ...]` (rows x n_columns), or (rows None) one
        per column; None when absent.

        Raises:
            ConfigError: values of the wrong shape, not finite, or (positive) not > 0.
        """
        raw = section.get(key)
        if raw is None:
            return None
        where = f"thresholds file '{self.path}', monitor '{monitor}'"
        shape = (n_columns,) if rows is None else (rows, n_columns)
        what = f"{n_columns} values" if rows is None else f"{rows} rows ({', '.join(PHASES)}) of {n_columns} values"
        expected = f"{key} must be {what}{', each > 0' if positive else ''}"
        try:
            out = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {expected}, got {raw!r}") from None
        if out.shape != shape or not np.all(np.isfinite(out)) or (positive and not np.all(out > 0)):
            raise ConfigError(f"{where}: {expected}, got {out.tolist()}")
        return out

    def _center(self, monitor: str, raw: object, n_columns: int) -> FloatArray | None:
        """The optional ``center = [...]`` (static bias) of a monitor's section, (m,) or None."""
        if raw is None:
            return None
        where = f"thresholds file '{self.path}'"
        expected = f"center must be {n_columns} finite values"
        try:
            center = np.atleast_1d(np.asarray(raw, dtype=np.float64))
        except (TypeError, ValueError):
            raise ConfigError(f"{where}, monitor '{monitor}': {expected}, got {raw!r}") from None
        if center.size == 1:
            center = np.full(n_columns, float(center.flat[0]))
        if center.shape != (n_columns,) or not np.all(np.isfinite(center)):
            raise ConfigError(f"{where}, monitor '{monitor}': {expected}, got {center.tolist()}")
        return center

    def thresholds_for(
        self,
        name: str,
        mu: FloatArray,
        unit: str,
        floor: float,
        effort_limit: FloatArray | None = None,
        required: bool = True,
        t_s: FloatArray | None = None,
        k_o: float = 0.0,
        gaps_s: Sequence[tuple[float, float]] = (),
        phases: npt.NDArray[np.int64] | None = None,
    ) -> Thresholds:
        """The file's thresholds for monitor `name`, else the automatic rule (detect.auto_thresholds_for).

        required: a file that does not list this monitor is a ConfigError (what analyze asks
        for); otherwise the automatic rule fills in (compare, and the robot's own estimate).
        With the log's clock t_s and the gain k_o, at least the observer's start-up
        (detect.startup_s) is left out either way, and each gap of gaps_s with the start-up after it.
        phases: the log's motion phases, for the automatic rule's levels per phase.
        """
        if required or self.has(name):
            th = self.thresholds(name, mu.shape[1])
            return with_startup(th, t_s, k_o, gaps_s) if t_s is not None else th
        return auto_thresholds_for(mu, unit, floor, effort_limit, t_s=t_s, k_o=k_o, gaps_s=gaps_s, phases=phases)

    # ---- the recorded settings ----

    def k_o_of(self, monitor: str) -> float | None:
        """The K_O [1/s] chosen for this monitor (its section's `k_o`, calibrate-threshold's choice per
        monitor), or None: the file's top-level k_o (or the default) applies.

        Raises:
            ConfigError: a section k_o that is not a number > 0.
        """
        entry = self.monitors.get(monitor)
        value = entry.values.get("k_o") if entry is not None else None
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
            raise ConfigError(f"{self.name}, monitor '{monitor}': k_o must be a gain > 0 in 1/s, got {value!r}")
        return float(value)

    def monitor_gains(self, monitors: Sequence[str]) -> dict[str, float]:
        """The monitors of `monitors` that the file gives a K_O of their own, and that K_O."""
        return {name: k for name in monitors for k in [self.k_o_of(name)] if k is not None}

    def check_k_o(self, given: float | str | None) -> None:
        """ConfigError when an explicit --k-o contradicts the K_O a monitor of the file was calibrated at."""
        if given is None:
            return
        for name in self.monitors:
            k = self.k_o_of(name)
            if k is not None and not _same(given, k):
                raise ConfigError(
                    f"--k-o {_text(given)} contradicts {self.name}, monitor '{name}' calibrated at k_o = {k:g}: "
                    f"drop --k-o (each monitor runs at the K_O it was calibrated at), or calibrate again with "
                    f"--k-o {_text(given)}"
                )

    def resolve(self, key: str, given: float | str | None) -> float | str:
        """The value of RECORDED setting `key`: the option given, else the file's, else the default.

        Raises:
            ConfigError: the option given contradicts the value the file was calibrated with.
        """
        rec = next(r for r in RECORDED if r.key == key)
        recorded = self.settings.get(key)
        if given is None:
            return recorded if recorded is not None else rec.default
        if recorded is not None and not _same(given, recorded):
            raise ConfigError(
                f"{rec.option} {_text(given)} contradicts {self.name}, calibrated at {key} = {_text(recorded)}: "
                f"drop {rec.option} to use {_text(recorded)}, or calibrate again with {rec.option} {_text(given)}"
            )
        return given

    def check_robot(self, model_name: str) -> None:
        """ConfigError when the file was calibrated on another robot than model_name."""
        if self.robot is not None and self.robot != model_name:
            raise ConfigError(
                f"{self.name} was calibrated on robot '{self.robot}', the model is '{model_name}': "
                f"pass --robot {self.robot} (or its --urdf), or calibrate again for '{model_name}'"
            )

    # ---- writing ----

    def dumps(self) -> str:
        """The file as TOML text; ThresholdsFile.load reads it back (comments aside)."""
        lines = list(self.header)
        if self.robot is not None:
            lines.append(f"robot = {_toml_str(self.robot)}")
        for key, setting in self.settings.items():
            lines.append(f"{key} = {_toml_str(setting) if isinstance(setting, str) else repr(setting)}")
        if self.default is not None:
            lines.append(f"threshold = {_toml_value(self.default)}")
        lines.append("")
        for name, entry in self.monitors.items():
            lines += entry.comments
            lines.append(f"[monitors.{_toml_str(name)}]")
            unit = entry.values.get("unit")
            for key, item in entry.values.items():
                tail = f"  # {unit}" if key == "threshold" and isinstance(unit, str) else ""
                lines.append(f"{key} = {_toml_value(item)}{tail}")
            lines.append("")
        if self.friction:
            lines += ["# friction compensation the thresholds were calibrated with (collide.friction)", "[friction]"]
            lines += [f"{key} = {_toml_value(values)}" for key, values in self.friction.items()]
            lines.append("")
        for key, table, what in (
            ("payload", self.payload, "the last link as identified (collide.payload): analyze puts it into the model"),
            ("static_offset", self.static_offset, "tau_off(q) = constant + Y_g(q) gravity, subtracted from the torque"),
        ):
            if table:
                lines += [f"# {what}", f"[{key}]"]
                lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
                lines.append("")
        return "\n".join(lines)


def thresholds_for(
    tfile: ThresholdsFile | None,
    name: str,
    mu: FloatArray,
    unit: str,
    floor: float,
    effort_limit: FloatArray | None = None,
    required: bool = True,
    t_s: FloatArray | None = None,
    k_o: float = 0.0,
    gaps_s: Sequence[tuple[float, float]] = (),
    phases: npt.NDArray[np.int64] | None = None,
) -> Thresholds:
    """A monitor's thresholds: the file's (ThresholdsFile.thresholds_for; required: it must list the
    monitor), or without a file the automatic rule (detect.auto_thresholds_for), the start-up and
    each gap's restart left out either way. The one place analyze and compare get them."""
    if tfile is None:
        return auto_thresholds_for(mu, unit, floor, effort_limit, t_s=t_s, k_o=k_o, gaps_s=gaps_s, phases=phases)
    return tfile.thresholds_for(
        name, mu, unit, floor, effort_limit, required=required, t_s=t_s, k_o=k_o, gaps_s=gaps_s, phases=phases
    )


def load_thresholds_file(path: str | Path | ThresholdsFile | None) -> ThresholdsFile | None:
    """A ThresholdsFile from a path (read), or the file itself, or None."""
    if path is None or isinstance(path, ThresholdsFile):
        return path
    return ThresholdsFile.load(path)


def _numbers_text(value: str, key: str, where: str) -> str:
    """A recorded per-joint setting "k_1,...,k_n", normalized to %g (how the CLI writes and compares it)."""
    try:
        numbers = [float(v) for v in value.split(",")]
    except ValueError:
        numbers = []
    if not numbers or not all(math.isfinite(v) for v in numbers):
        raise ConfigError(f"{where}: {key} must be a number or comma-separated numbers in quotes, got {value!r}")
    return ",".join(f"{v:g}" for v in numbers)


def _same(a: float | str, b: float | str) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)


def _text(value: float | str) -> str:
    return value if isinstance(value, str) else f"{value:g}"


def _toml_str(text: str) -> str:
    return json.dumps(text)  # a JSON string is a valid TOML basic string (ASCII, same escapes)


def _toml_key(key: str) -> str:
    """A bare key when it is one (letters, digits, _ and -), else a quoted one."""
    return key if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key) else _toml_str(key)


def _toml_value(value: object) -> str:
    """One value in the file's style: numbers to 6 significant digits, strings quoted."""
    if isinstance(value, str):
        return _toml_str(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    if isinstance(value, Mapping):  # an inline table, e.g. one row of operating_point_table
        return "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, Mapping) for v in value):
        return "[\n" + "".join(f"  {_toml_value(v)},\n" for v in value) + "]"  # a table of rows: one a line
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"thresholds file: cannot write {value!r} ({type(value).__name__})")


__all__ = ["RECORDED", "MonitorEntry", "Recorded", "ThresholdsFile", "load_thresholds_file", "thresholds_for"]
