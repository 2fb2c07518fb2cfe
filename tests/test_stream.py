"""Streaming: monitors run in time chunks with their state carried equal the whole-log run (monitors.base.run_monitor)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from collide.analysis import run_analysis
from collide.io import read_log
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.base import ChunkState, can_stream, first_order_observer, first_order_observer_chunk, run_monitor
from collide.report import event_dict
from collide.sim.scenario import ContactSpec
from collide.simulate import PRESETS, simulate, write_log


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A rigid log (tau_m) and a flexible one (tau_J), 1 s at 500 Hz, a 40 N hit on link 4 at 0.4-0.44 s."""
    d = tmp_path_factory.mktemp("stream")
    hit = ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.4, duration_s=0.04, profile="half-sine")
    out = {}
    for name, preset in (("rigid", "link4-impact"), ("flexible", "flexible-ideal")):
        sc = replace(PRESETS[preset], duration_s=1.0, rate_hz=500.0, contacts=(hit,))
        out[name] = write_log(simulate(sc), d / f"{name}.mcap")
    return out


def test_the_observer_continued_across_chunks_is_the_whole_recursion() -> None:
    rng = np.random.default_rng(1)
    p, u = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    whole = first_order_observer(p, u, 1e-3, 50.0)
    state = ChunkState(dt=1e-3)
    parts = [first_order_observer_chunk(p[a:b], u[a:b], 50.0, state) for a, b in ((0, 1), (1, 2), (2, 170), (170, 500))]
    np.testing.assert_allclose(np.concatenate(parts), whole, rtol=0, atol=1e-12)
    assert np.abs(whole).max() > 1.0  # not a vacuous comparison


@pytest.mark.parametrize(("log", "monitor"), [("rigid", "momentum"), ("flexible", "link-momentum")])
def test_chunked_analysis_equals_whole_with_events_and_isolation_across_a_chunk_boundary(
    logs: dict[str, Path], log: str, monitor: str, panda
) -> None:  # type: ignore[no-untyped-def]
    rec = read_log(logs[log])
    settings = MonitorSettings()
    assert can_stream(get_monitor(monitor), rec, settings)
    whole = run_analysis(rec, panda, [monitor], settings, chunk_samples=None)
    (w,) = [m for m in whole.monitors if m.name == monitor]
    (event,) = w.events
    assert event.event.link_index == 4 and event.contact is not None  # the hit, isolated on link 4
    # boundaries at 0.402 s (inside the hit's detection) and every 37 samples through its decay
    for chunk in (37, 201, 64):
        chunked = run_analysis(rec, panda, [monitor], settings, chunk_samples=chunk)
        (c,) = [m for m in chunked.monitors if m.name == monitor]
        np.testing.assert_allclose(c.result.residual, w.result.residual, rtol=0, atol=1e-9)
        assert c.result.residual.shape == w.result.residual.shape == (501, 7)
        assert np.array_equal(c.thresholds.values, w.thresholds.values) or np.allclose(
            c.thresholds.values, w.thresholds.values, rtol=0, atol=1e-9
        )
        assert [e.event.i_detect for e in c.events] == [e.event.i_detect for e in w.events]
        assert [e.event.i_end for e in c.events] == [e.event.i_end for e in w.events]
        for ce, we in zip(c.events, w.events):  # times, joints, link, peak, isolation: contact point and force
            _close(event_dict(ce), event_dict(we))
        assert c.score == w.score and c.result.notes == w.result.notes


def _close(a: object, b: object, where: str = "event") -> None:
    """a equals b, floats to 1e-9 (relative above 1), recursively through dicts and lists."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and a.keys() == b.keys(), where
        for k in b:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list | tuple):
        assert isinstance(a, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(b, float) and not isinstance(a, bool):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9, nan_ok=True), where
    else:
        assert a == b, where


def test_monitors_that_cannot_stream_run_whole(logs: dict[str, Path], panda) -> None:  # type: ignore[no-untyped-def]
    rec = read_log(logs["rigid"])
    hp = MonitorSettings(variant="highpass")
    assert not can_stream(get_monitor("momentum"), rec, hp)  # mu' differences mu across samples
    assert not can_stream(get_monitor("energy"), rec, MonitorSettings())  # no chunk protocol
    assert not can_stream(get_monitor("momentum"), rec, MonitorSettings(beta_method="ne-fd"))
    a = run_monitor(get_monitor("momentum"), rec, panda, hp, chunk_samples=37)
    np.testing.assert_array_equal(a.residual, get_monitor("momentum").run(rec, panda, hp).residual)


def test_a_topic_read_again_after_its_blocks_were_released_gives_the_same_series(logs: dict[str, Path]) -> None:
    from collide.io.mcap_reader import McapSource
    from collide.io.paths import parse_path

    src = McapSource(str(logs["flexible"]))
    topic = next(t for t, info in src.topics().items() if info.is_joint_state)
    assert all(c.blocks for c in src._ensure({topic}).values() if c.topic == topic)  # the fast path's arrays
    both = src.read([parse_path(f"{topic}.position"), parse_path(f"{topic}.velocity")], "log")
    assert all(c.blocks == [] for c in src._channels.values() if c.topic == topic)  # released
    again = src.read([parse_path(f"{topic}.velocity")], "log")  # scans the file again
    assert again[0].values.shape == both[1].values.shape and np.array_equal(again[0].values, both[1].values)
    assert np.array_equal(again[0].t_ns, both[1].t_ns) and np.abs(both[1].values).max() > 0


def test_the_link_surfaces_built_in_the_background_are_the_ones_isolation_uses(panda) -> None:  # type: ignore[no-untyped-def]
    from collide.isolate import meshes

    join = meshes.prefetch_surfaces(panda)
    join()
    key = meshes._geometry_key(panda)
    assert key in meshes._SURFACES and {1, 2, 3, 4, 5, 6, 7} <= set(
        meshes._SURFACES[key]
    )  # every link/joint of the Panda
    assert meshes.link_surface(panda, 4) is meshes._SURFACES[key][meshes.link_surface(panda, 4).joint_id]
    assert meshes.prefetch_surfaces(panda)() is None  # built already: nothing started
