"""first_order_observer_chunk: chunks with the state carried equal the whole-log recursion (eq. 46),
also for a slow gain (the carried r_prev decays over many chunks) and a NaN that must propagate."""

from __future__ import annotations

import numpy as np
import pytest

from collide.monitors.base import ChunkState, first_order_observer, first_order_observer_chunk


@pytest.mark.parametrize("k_o", [50.0, 0.05, np.array([0.05, 5.0, 50.0, 500.0])])
def test_chunks_equal_whole(k_o):
    rng = np.random.default_rng(0)
    n = 20_000
    p, u = rng.normal(size=(n, 4)), rng.normal(size=(n, 4))
    u[7_000, 2] = np.nan  # a gap: NaN from there on, in every later chunk as over the whole log
    whole = first_order_observer(p, u, 1e-3, k_o)
    state = ChunkState(dt=1e-3)
    parts = [first_order_observer_chunk(p[i : i + 3_000], u[i : i + 3_000], k_o, state) for i in range(0, n, 3_000)]
    chunked = np.concatenate(parts)
    assert np.array_equal(np.isnan(chunked), np.isnan(whole))
    assert np.isnan(chunked[-1, 2]) and np.isfinite(chunked[-1, 0])
    ok = np.isfinite(whole)
    assert np.abs(chunked[ok] - whole[ok]).max() <= 1e-9 * np.abs(whole[ok]).max()
