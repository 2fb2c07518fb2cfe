"""Property test: mutated MCAP bytes make read_log either succeed or raise collide's own errors."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from collide.errors import CollideError
from collide.io import inspect_log, read_log
from test_io_helpers import uniform_js, write_ros2_mcap

_CACHE: dict[str, bytes] = {}


def _seed_log(tmp: Path, compression: str) -> bytes:
    if compression not in _CACHE:
        # "nocrc": chunks without CRCs, so that mutations reach the record parser and the CDR decoder
        p = write_ros2_mcap(
            tmp / f"seed-{compression}.mcap",
            {"/joint_states": uniform_js("/joint_states", 60, 1000.0)},
            compression="none" if compression == "nocrc" else compression,
            chunk_size=2048,
            enable_crcs=compression != "nocrc",
        )
        _CACHE[compression] = p.read_bytes()
    return _CACHE[compression]


mutation = st.tuples(
    st.sampled_from(["none", "zstd", "nocrc", "nocrc"]),
    st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=8),
    st.one_of(st.none(), st.floats(0.05, 1.0)),
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(m=mutation)
@pytest.mark.slow
def test_mutated_mcap_only_collide_errors(tmp_path: Path, m: tuple) -> None:
    compression, flips, cut = m
    data = bytearray(_seed_log(tmp_path, compression))
    for pos, byte in flips:
        data[int(pos * len(data))] = byte
    if cut is not None:
        data = data[: int(cut * len(data))]
    p = tmp_path / "fuzz.mcap"
    p.write_bytes(bytes(data))
    try:
        rec = read_log(p)
    except CollideError as err:
        assert "\n" not in str(err)
    else:
        assert rec.n_samples >= 2
        assert np.all(np.diff(rec.t_ns) > 0)
        for v in rec.signals.values():
            assert np.isfinite(v).all()
    with contextlib.suppress(CollideError):
        inspect_log(p)


def test_seed_log_reads(tmp_path: Path) -> None:
    for c in ("none", "zstd", "nocrc"):
        p = tmp_path / f"s-{c}.mcap"
        p.write_bytes(_seed_log(tmp_path, c))
        assert read_log(p).n_samples == 60
