"""Contracts mypy found broken: every reader has the whole LogSource protocol; monitor options
that must be numbers fail with a one-line MonitorError instead of a traceback."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collide.errors import LogReadError, MonitorError
from collide.io.bags import BagSource
from collide.io.mcap_reader import McapSource
from collide.io.paths import parse_path
from collide.io.read import open_source
from collide.io.source import LogSource
from collide.io.tables import TableSource
from collide.monitors import MonitorSettings, get_monitor
from collide.robot import RobotModel
from collide.signals import Recording

PROTOCOL_METHODS = ("topics", "read", "read_raw")


@pytest.mark.parametrize("cls", [McapSource, BagSource, TableSource])
def test_every_reader_has_the_log_source_methods(cls: type) -> None:
    # TableSource once lacked read(): open_source(...).read(...) was an AttributeError
    assert set(PROTOCOL_METHODS) <= {m for m in vars(LogSource) if not m.startswith("_")}
    for name in PROTOCOL_METHODS:
        assert callable(getattr(cls, name, None)), f"{cls.__name__} lacks LogSource.{name}"


def test_table_read_by_message_path_is_a_log_read_error(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    t = np.arange(5) / 100.0
    np.savetxt(
        p,
        np.column_stack([t, np.zeros((5, 7))]),
        delimiter=",",
        header=",".join(["time"] + [f"q{k}" for k in range(7)]),
        comments="",
    )
    source = open_source(p)
    assert source.topics()["table"].count == 5
    with pytest.raises(LogReadError, match=r"not message paths \(/table\.q\); bind columns instead"):
        source.read([parse_path("/table.q")], "log")


def _ramp(joint_names: tuple[str, ...]) -> Recording:
    n = 400
    t = np.arange(n) * 1e-3
    tau = np.zeros((n, 7))
    tau[:, 0] = 5.0 * t  # a 5 Nm/s ramp
    return Recording(t_ns=(t * 1e9).round().astype(np.int64), signals={"tau_m": tau}, joint_names=joint_names)


def test_torque_change_cutoff_option_must_be_a_number(panda: RobotModel) -> None:
    rec = _ramp(panda.joint_names)
    monitor = get_monitor("torque-change")
    with pytest.raises(MonitorError, match=r"torque_change_cutoff_hz='fast' must be a number in Hz"):
        monitor.run(rec, panda, MonitorSettings(options={"torque_change_cutoff_hz": "fast"}))
    # numbers still work, as text too: 0 disables the low-pass, so the ramp's slope is exact at once
    for value in (0.0, "0"):
        raw = monitor.run(rec, panda, MonitorSettings(options={"torque_change_cutoff_hz": value}))
        assert raw.residual[1:, 0] == pytest.approx(5.0, rel=1e-9)
        assert "unfiltered" in raw.notes[-1]
    filtered = monitor.run(rec, panda, MonitorSettings()).residual  # default 50 Hz: lags the step
    assert filtered[1, 0] < 2.0 and filtered[-1, 0] == pytest.approx(5.0, rel=1e-3)
