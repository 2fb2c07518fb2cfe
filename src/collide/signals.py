"""Recording: what a log holds once read, on one uniform clock.

Signal names (all arrays are (N, n) float64, one column per robot joint in model order):
  q, dq            link position [rad] / velocity [rad/s]
  theta, dtheta    motor position / velocity, reflected through the gear [rad], [rad/s]
  tau_m            motor torque [Nm] (K_i * current, or the commanded torque)
  tau_J            joint torque sensor [Nm]
  q_d, dq_d, ddq_d desired trajectory
  tau_ext_ref      the robot's own external-torque estimate [Nm], survey sign convention
  collision_ref    the robot's own collision flags (0/1)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from collide.errors import SignalError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SIGNAL_NAMES: tuple[str, ...] = (
    "q",
    "dq",
    "theta",
    "dtheta",
    "tau_m",
    "tau_J",
    "q_d",
    "dq_d",
    "ddq_d",
    "tau_ext_ref",
    "collision_ref",
)


@dataclass(frozen=True)
class Contact:
    """One simulated contact: a pure force at a point of a link, over an interval.

    Times are seconds from the log's first sample; link_index is 1-based (link i moves with joint i).
    force_world_n is the peak force, world frame; the force at time t is profile(t) * force_world_n.
    """

    t_start_s: float
    t_end_s: float
    link: str
    link_index: int
    point_world_m: tuple[float, float, float]
    point_link_m: tuple[float, float, float]
    force_world_n: tuple[float, float, float]
    profile: str = "ramp-hold-release"


@dataclass(frozen=True)
class GroundTruth:
    """What really happened in a simulated log.

    tau_ext: (N, n) true external joint torque on the recording's clock (J_c^T f, eq. 6).
    """

    contacts: tuple[Contact, ...]
    tau_ext: FloatArray | None = None
    meta: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class Recording:
    """Signals of one log on one uniform clock.

    t_ns: (N,) int64 nanoseconds, strictly increasing, uniform spacing (see io alignment).
    signals: name -> (N, n) float64, columns in the order of joint_names.
    sources: name -> where it came from, e.g. "/joint_states.position".
    gaps_ns: gaps in the recorded stamps (io.align.find_gaps), each (last stamp before, first
    stamp after) in the clock's nanoseconds: the clock runs on uniformly across them, its samples
    there are interpolated, and the monitors restart at the first sample after each.
    """

    t_ns: IntArray
    signals: Mapping[str, FloatArray]
    joint_names: tuple[str, ...]
    path: str = ""
    sources: Mapping[str, str] = field(default_factory=dict)
    time_source: str = "log"
    ground_truth: GroundTruth | None = None
    warnings: tuple[str, ...] = ()
    meta: Mapping[str, object] = field(default_factory=dict)
    gaps_ns: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        n_samples = self.t_ns.shape[0]
        for name, values in self.signals.items():
            if values.ndim != 2 or values.shape[0] != n_samples:
                raise SignalError(f"signal '{name}' has shape {values.shape}, expected ({n_samples}, n)")

    def has(self, *names: str) -> bool:
        """Return True when every named signal is present."""
        return all(name in self.signals for name in names)

    def __getitem__(self, name: str) -> FloatArray:
        try:
            return self.signals[name]
        except KeyError:
            found = ", ".join(sorted(self.signals)) or "none"
            raise SignalError(
                f"signal '{name}' not in {self.path or 'recording'} (found: {found}); "
                f"bind it with --signal {name}=/topic.field"
            ) from None

    @property
    def n_samples(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def t_s(self) -> FloatArray:
        """(N,) seconds from the first sample."""
        from collide import spill

        t0 = self.t_ns[0] if self.t_ns.shape[0] else 0
        # int64 difference first: exact; block by block (a long log's clock is spilled, collide.spill)
        t: FloatArray = spill.fill(self.t_ns.shape, lambda a, b: (self.t_ns[a:b] - t0).astype(np.float64) * 1e-9)
        return t

    @property
    def dt_s(self) -> float:
        """Sample period [s] (the clock is uniform)."""
        if self.n_samples < 2:
            return 0.0
        return float(self.t_ns[-1] - self.t_ns[0]) * 1e-9 / (self.n_samples - 1)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt_s if self.dt_s > 0 else 0.0

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) * 1e-9 if self.n_samples else 0.0

    @property
    def gap_spans_s(self) -> tuple[tuple[float, float], ...]:
        """The gaps inside the clock's span, (start, end) in seconds from the first sample."""
        if not self.gaps_ns or self.n_samples < 2:
            return ()
        t0, t1 = int(self.t_ns[0]), int(self.t_ns[-1])
        return tuple(((a - t0) * 1e-9, (b - t0) * 1e-9) for a, b in self.gaps_ns if b > t0 and a < t1)

    @property
    def restart_indices(self) -> tuple[int, ...]:
        """Sample indices where the observers restart: the first sample at or after each gap's end."""
        if not self.gaps_ns or self.n_samples < 2:
            return ()
        ends = np.asarray([b for _, b in self.gaps_ns], dtype=np.int64)
        idx = np.searchsorted(self.t_ns, ends, side="left")
        return tuple(sorted({int(i) for i in idx if 0 < i < self.n_samples}))

    def with_signals(self, **signals: FloatArray) -> Recording:
        """Return a copy with signals added or replaced."""
        merged = dict(self.signals)
        merged.update(signals)
        return replace(self, signals=merged)
