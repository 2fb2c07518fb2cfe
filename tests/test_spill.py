"""Long logs: the read and the analysis with every per-sample array spilled to memory-mapped files
and processed in small blocks (collide.spill) equal the in-memory run bit for bit."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide import spill
from collide.cli import app
from collide.io import align, fastpath, read_log
from collide.sim.scenario import ContactSpec
from collide.simulate import PRESETS, simulate, write_log

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
TIMING = ("compute_s", "seconds", "read_s", "elapsed_s")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A rigid log and a flexible one, 1 s at 500 Hz, a 40 N hit on link 4 at 0.4-0.44 s."""
    d = tmp_path_factory.mktemp("spill")
    hit = ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.4, duration_s=0.04, profile="half-sine")
    out = {}
    for name, preset in (("rigid", "link4-impact"), ("flexible", "flexible-ideal")):
        sc = replace(PRESETS[preset], duration_s=1.0, rate_hz=500.0, contacts=(hit,))
        out[name] = write_log(simulate(sc), d / f"{name}.mcap")
    return out


@pytest.fixture
def spilled(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every array spills, and blocks are 37 samples (boundaries everywhere, also inside the hit)."""
    monkeypatch.setattr(spill, "SPILL_BYTES", 0)
    monkeypatch.setattr(spill, "BLOCK", 37)


def _analyze_json(log: Path, out: Path, *extra: str) -> dict:
    r = CliRunner().invoke(app, ["analyze", str(log), "--json", str(out), *extra], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    _drop_timing(doc)
    return doc


def _drop_timing(doc: object) -> None:
    if isinstance(doc, dict):
        for k in TIMING:
            doc.pop(k, None)
        for v in doc.values():
            _drop_timing(v)
    elif isinstance(doc, list):
        for v in doc:
            _drop_timing(v)


@pytest.mark.parametrize("log", ["rigid", "flexible"])
def test_spilled_read_is_the_in_memory_read_bit_for_bit(logs: dict[str, Path], log: str, spilled: None) -> None:
    with pytest.MonkeyPatch.context() as m:
        m.setattr(spill, "SPILL_BYTES", 16 << 20)
        m.setattr(spill, "BLOCK", 1 << 16)
        whole = read_log(logs[log])
    rec = read_log(logs[log])
    assert rec.meta["read_path"] == whole.meta["read_path"] == "MCAP fast path"
    assert rec.signals.keys() == whole.signals.keys() and len(rec.signals) >= 3
    assert np.array_equal(rec.t_ns, whole.t_ns) and spill.is_spilled(rec.t_ns)
    for name, v in whole.signals.items():
        assert spill.is_spilled(rec[name]), name  # in a mapped file, not in anonymous memory
        assert rec[name].tobytes() == v.tobytes(), name
    assert rec.ground_truth is not None and whole.ground_truth is not None
    assert rec.ground_truth.tau_ext.tobytes() == whole.ground_truth.tau_ext.tobytes()
    assert rec.ground_truth.contacts == whole.ground_truth.contacts
    assert rec.warnings == whole.warnings and np.array_equal(rec.t_s, whole.t_s)


@pytest.mark.parametrize("log", ["rigid", "flexible"])
def test_spilled_analysis_json_is_the_in_memory_one(logs: dict[str, Path], log: str, tmp_path: Path) -> None:
    whole = _analyze_json(logs[log], tmp_path / "whole.json")
    events = [e for m in whole["monitors"] for e in m["events"]]
    assert any(e["link_index"] == 4 and e["isolation"]["series"] for e in events)  # isolated on link 4, its estimates
    with pytest.MonkeyPatch.context() as m:
        m.setattr(spill, "SPILL_BYTES", 0)
        m.setattr(spill, "BLOCK", 37)  # 0.074 s: the hit at 0.4 s crosses blocks 10/11
        assert spill.is_spilled(read_log(logs[log]).signals["q"])
        got = _analyze_json(logs[log], tmp_path / "spilled.json")
    assert got == whole


def test_sample_log_json_identical_with_spilling(tmp_path: Path) -> None:
    logs = sorted(SAMPLES.glob("*.mcap"))[:2]
    assert logs
    for log in logs:
        whole = _analyze_json(log, tmp_path / "w.json")
        with pytest.MonkeyPatch.context() as m:
            m.setattr(spill, "SPILL_BYTES", 0)
            m.setattr(spill, "BLOCK", 1000)
            assert _analyze_json(log, tmp_path / "s.json") == whole


def _nanmedian(x: np.ndarray) -> float:
    col = x.copy()
    col[~np.isfinite(col)] = np.nan
    return float(np.nanmedian(col))


def test_exact_median_and_mad_of_a_column_are_numpys() -> None:
    rng = np.random.default_rng(3)
    for n in (1000, 1001):
        x = rng.normal(size=n)
        x[::97] = np.nan
        x[5], x[6], x[7], x[8] = np.inf, -np.inf, -0.0, 0.0
        q = np.round(x * 2)  # many equal values
        z = np.where(rng.random(n) < 0.7, -0.0, 0.0)  # a zero median, zeros of both signs
        z[::89] = np.nan
        for long in (False, True):
            with pytest.MonkeyPatch.context() as m:
                if long:
                    m.setattr(spill, "BLOCK", 10)  # 32 * BLOCK < n: the blockwise copy to one buffer
                    m.setattr(spill, "SPILL_BYTES", 0)  # and the buffer spilled to a file
                for v in (x, q, z):
                    med, mad = spill.median_mad(lambda a, b, v=v: v[a:b], n)
                    want = _nanmedian(v)
                    assert med == want and np.signbit(med) == np.signbit(want)
                    assert mad == _nanmedian(np.abs(v - want))
                t = np.cumsum(rng.integers(990, 1010, size=n)).astype(np.int64)
                assert spill.median_diff(t) == float(np.median(np.diff(t)))
    assert np.isnan(spill.median_mad(lambda a, b: np.full(b - a, np.nan), 5000)).all()


def test_median_and_mad_of_kept_rows_are_those_of_the_rows_left_as_nan() -> None:
    """median_mad(get, n, keep) equals median_mad of a column with NaN outside keep (also a zero median, spilled)."""
    rng = np.random.default_rng(5)
    n = 1001
    for v in (rng.normal(size=n), np.where(rng.random(n) < 0.6, -0.0, 0.0)):
        v[::97] = np.nan
        keep = rng.random(n) < 0.8
        for long in (False, True):
            with pytest.MonkeyPatch.context() as m:
                if long:
                    m.setattr(spill, "BLOCK", 10)
                    m.setattr(spill, "SPILL_BYTES", 0)
                got = spill.median_mad(lambda a, b, v=v: v[a:b], n, keep)
                want = spill.median_mad(lambda a, b, v=v, keep=keep: np.where(keep[a:b], v[a:b], np.nan), n)
                assert got == want and np.signbit(got[0]) == np.signbit(want[0])


def test_median_and_mad_of_columns_in_one_pass_are_each_columns() -> None:
    """median_mad_columns (one pass over the rows, also with kept rows, a zero median, a column of
    NaN, and blockwise past 2M rows) equals median_mad of each column."""
    rng = np.random.default_rng(7)
    n = 1001
    x = np.column_stack([rng.normal(size=n), np.round(rng.normal(size=n)), np.where(rng.random(n) < 0.6, -0.0, 0.0),
                         np.full(n, np.nan)])  # fmt: skip
    x[::97, 0] = np.inf
    wholes = []  # get(0, n) calls: the one pass reads blocks, a zero median the whole series

    def get(a: int, b: int) -> np.ndarray:
        wholes.append((a, b) == (0, n))
        return x[a:b]

    for keep in (None, rng.random(n) < 0.8):
        for long, spilled in ((False, False), (False, True), (True, False)):
            with pytest.MonkeyPatch.context() as m:
                m.setattr(spill, "BLOCK", 10 if long else 64)  # more than 32 blocks: a column at a time
                if spilled:  # the (m, n) buffer of the one pass in a temporary file, the columns still short
                    m.setattr(spill, "SPILL_BYTES", 8 * n)
                wholes.clear()
                med, mad = spill.median_mad_columns(get, n, x.shape[1], keep)
                if not long:  # two columns with a zero median (1 and 2), the series fetched once for both
                    assert med[1] == 0 and med[2] == 0 and sum(wholes) == 1
                for j in range(x.shape[1]):
                    want = spill.median_mad(lambda a, b, j=j: x[a:b, j], n, keep)
                    assert np.array_equal([med[j], mad[j]], want, equal_nan=True)
                    assert np.signbit(med[j]) == np.signbit(want[0])


def test_row_ops_and_column_ranges_are_numpys() -> None:
    """rows_op (rows side by side against a tiled row) and col_range (also leaving NaN out) give numpy's values."""
    rng = np.random.default_rng(6)
    for k in (5, 1024, 65536 + 37):
        x = rng.normal(size=(k, 7))
        x[::13, 2] = np.nan
        row = rng.normal(size=7)
        for op in (np.subtract, np.greater):
            got, want = spill.rows_op(op, x, row), op(x, row)
            assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=got.dtype.kind == "f")
        assert np.array_equal(spill.rows_op(np.greater, x, x[::-1]), x > x[::-1])  # a (k, m) operand: numpy's
        low, high = spill.col_range(x, ignore_nan=True)
        assert np.array_equal(low, np.nanmin(x, axis=0)) and np.array_equal(high, np.nanmax(x, axis=0))
        low, high = spill.col_range(x)
        assert np.array_equal(low, x.min(axis=0), equal_nan=True) and np.array_equal(
            high, x.max(axis=0), equal_nan=True
        )


def test_rows_any_and_all_are_numpys() -> None:
    x = np.random.default_rng(4).random((1000, 7)) > 0.8
    assert np.array_equal(spill.any_row(x), x.any(axis=1)) and np.array_equal(spill.all_row(~x), (~x).all(axis=1))
    assert spill.any_row(x[:, :0]).shape == (1000,) and spill.all_row(x[:, :0]).all()


def test_one_pass_checks_are_the_elementwise_rules(spilled: None) -> None:
    """clean's finiteness by block sums (also where finite values sum past the float range), the
    per-joint range and the degrees rule from it equal the elementwise numpy rules."""
    from collide.io.assemble import degrees_warnings

    rng = np.random.default_rng(5)
    t = np.arange(300, dtype=np.int64) * 1000
    huge = np.full((300, 2), 1e308)  # finite, but every block sum overflows to inf
    assert align.clean("f", "q", "p", t, huge, []) == (t, huge)
    for bad in (np.nan, np.inf, -np.inf):
        v = huge.copy()
        v[123, 1] = bad
        notes: list[tuple[str, str]] = []
        tt, vv = align.clean("f", "q", "p", t, v, notes)
        assert tt.shape == (299,) and np.isfinite(vv).all() and "dropped 1 of 300" in notes[0][1]
    lower, upper = -np.ones(3), np.ones(3)
    for scale in (0.5, 1.2, 50.0, 180 / np.pi * 1.04, 200.0):  # within, over, degrees or not
        v = rng.uniform(-scale, scale, size=(300, 3))
        mn, mx = spill.col_range(v)
        assert mn.tobytes() == v.min(axis=0).tobytes() and mx.tobytes() == v.max(axis=0).tobytes()
        over = ((v < lower - 0.5) | (v > upper + 0.5)).any(axis=0)
        rad = np.deg2rad(v)
        deg = bool(((rad >= lower - 0.05) & (rad <= upper + 0.05)).all())
        got = degrees_warnings({"q": v}, (lower, upper))
        assert bool(got) == bool(over.any())
        if got:
            joints = [int(j) + 1 for j in np.flatnonzero(over)]
            assert f"joints {joints}" in got[0] and f"{float(np.abs(v).max()):.3g})" in got[0]
            assert ("look like degrees" in got[0]) == deg


def test_blockwise_interpolation_is_np_interp(spilled: None) -> None:
    rng = np.random.default_rng(4)
    t_src = np.cumsum(rng.integers(1, 2000, size=400)).astype(np.int64)
    v = rng.normal(size=(400, 3))
    t_dst = np.linspace(t_src[0], t_src[-1], 1000).astype(np.int64)
    got = align.interpolate(t_src, v, t_dst)
    x, xd = (t_src - t_src[0]).astype(np.float64), (t_dst - t_src[0]).astype(np.float64)
    want = np.stack([np.interp(xd, x, v[:, j]) for j in range(3)], axis=1)
    assert got.tobytes() == want.tobytes() and spill.is_spilled(got)
    held = align.interpolate(t_src, v, t_dst, hold=True)
    idx = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, 399)
    assert held.tobytes() == v[idx].tobytes()


def test_the_scanner_spills_chunk_by_chunk(logs: dict[str, Path], spilled: None) -> None:
    fs = fastpath.scan(str(logs["rigid"]), lambda topic, typ, enc: True, spill=True)
    joints = [c for c in fs.channels.values() if c.topic == "/joint_states"]
    assert len(joints) == 1 and len(joints[0].blocks) == 1  # one block of mapped arrays, file order
    (b,) = joints[0].blocks
    assert spill.is_spilled(b.arrays[0]) and b.keys.shape == (501,) and bool((np.diff(b.keys) > 0).all())


def test_plot_and_out_mcap_written_block_by_block_are_the_same_files(logs: dict[str, Path], tmp_path: Path) -> None:
    def outputs(tag: str) -> tuple[bytes, bytes]:
        png, mcap = tmp_path / f"{tag}.png", tmp_path / f"{tag}.mcap"
        r = CliRunner().invoke(
            app, ["analyze", str(logs["rigid"]), "--plot", str(png), "--out-mcap", str(mcap)], catch_exceptions=False
        )
        assert r.exit_code == 0, r.output
        return png.read_bytes(), mcap.read_bytes()

    whole = outputs("whole")
    with pytest.MonkeyPatch.context() as m:
        m.setattr(spill, "SPILL_BYTES", 0)
        m.setattr(spill, "BLOCK", 37)  # also the plot's buckets (2 samples each here) come 18 per block
        got = outputs("blocks")
    assert got[1] == whole[1] and len(whole[1]) > 10_000  # --out-mcap: the same bytes
    assert got[0] == whole[0]


def test_envelope_by_blocks_is_the_whole_envelope() -> None:
    from collide.plot import _envelope

    rng = np.random.default_rng(5)
    t = np.arange(100_003) * 1e-3
    y = rng.normal(size=t.size)
    y[500:510] = np.nan
    y[77_777] = 40.0  # a one-sample peak survives
    whole = _envelope(t, y)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(spill, "BLOCK", 1000)
        parts = _envelope(t, y)
    assert whole[0].tobytes() == parts[0].tobytes() and whole[1].tobytes() == parts[1].tobytes()
    assert 40.0 in whole[1] and whole[0].size < 4100


def test_a_chunk_packed_130_to_1_stays_on_the_fast_path(tmp_path: Path) -> None:
    """A 10-hour log's contacts JSON (2.5 MB) packs 130:1 in its chunk: not a damaged size field."""
    from mcap_ros2.writer import Writer

    from collide.io.mcap_reader import McapSource
    from collide.sim import writer as sw

    path = tmp_path / "long-notes.mcap"
    note = {"t_start_s": 1.0, "t_end_s": 1.05, "link": "panda_link4", "link_index": 4, "profile": "half-sine"}
    text = json.dumps({"contacts": [note] * 25_000}).encode()
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(sw.JOINT_STATE, sw.JOINT_STATE_DEFINITION)
        ch = w._writer.register_channel(topic=sw.TOPIC_CONTACTS, message_encoding="json", schema_id=0)
        w._writer.add_message(channel_id=ch, log_time=0, publish_time=0, data=text)
        for k in range(200):
            msg = {"header": {"stamp": {"sec": 0, "nanosec": k * 1_000_000}, "frame_id": ""}, "name": ["j1"],
                   "position": [0.1 * k], "velocity": [0.0], "effort": [1.0]}  # fmt: skip
            w.write_message("/joint_states", schema, msg, log_time=k * 1_000_000, publish_time=k * 1_000_000)
        w.finish()
    src = McapSource(str(path))
    assert "/joint_states" in src.topics() and len(text) > 64 * 20_000
    assert src.read_path == "MCAP fast path"


def test_scoring_many_events_against_many_contacts_keeps_the_pairwise_rule() -> None:
    """score_events matches events and contacts as arrays: the same as the pairwise definition."""
    from collide.detect import LATE_TOLERANCE_S, ONSET_TOLERANCE_S, Event, score_events
    from collide.signals import Contact, GroundTruth

    rng = np.random.default_rng(7)
    nan3 = (float("nan"),) * 3
    starts = np.sort(rng.uniform(0, 300, 120))
    contacts = tuple(
        Contact(float(s), float(s + rng.uniform(0.02, 1.5)), f"l{k}", int(k), nan3, nan3, nan3)
        for s, k in zip(starts, rng.integers(1, 8, 120))
    )
    t0 = np.sort(rng.uniform(0, 300, 150))
    events = [
        Event(float(t), None if i == 149 else float(t + rng.uniform(0.01, 2.0)), i, i, (1,), int(k), (0.0,))
        for i, (t, k) in enumerate(zip(t0, rng.integers(1, 8, 150)))
    ]
    score = score_events(events, GroundTruth(contacts=contacts))

    def covers(ev: Event, c: Contact) -> bool:
        end = ev.t_end_s if ev.t_end_s is not None else np.inf
        return ev.t_detect_s <= c.t_end_s + LATE_TOLERANCE_S and end >= c.t_start_s - ONSET_TOLERANCE_S

    def starts_in(ev: Event, c: Contact) -> bool:
        return c.t_start_s - ONSET_TOLERANCE_S <= ev.t_detect_s <= c.t_end_s + LATE_TOLERANCE_S

    is_true = [any(starts_in(ev, c) for c in contacts if covers(ev, c)) for ev in events]
    first = [next((k for k, ev in enumerate(events) if is_true[k] and covers(ev, c)), None) for c in contacts]
    assert score.false == sum(not t for t in is_true) and 0 < score.false < len(events)
    assert score.detected == sum(k is not None for k in first) and 0 < score.detected < len(contacts)
    for cs, k in zip(score.contacts, first):
        assert cs.detected == (k is not None)
        if k is not None:
            assert cs.link_index == events[k].link_index


def test_the_json_written_as_it_is_encoded_is_analyses_json(logs: dict[str, Path], tmp_path: Path, panda) -> None:  # type: ignore[no-untyped-def]
    from collide import report
    from collide.analysis import run_analysis
    from collide.monitors import MonitorSettings

    analysis = run_analysis(read_log(logs["rigid"]), panda, ["momentum"], MonitorSettings())
    assert analysis.monitors[0].events
    for several, failed in ((None, ()), (True, (("bad.mcap", "error: x"),))):
        out = tmp_path / "a.json"
        report.write_analyses_json(out, [analysis], failed, several=several)
        assert out.read_bytes() == report.analyses_json([analysis], failed, several=several).encode()
    # the events made as they are written are analysis_dict's
    assert json.loads(out.read_bytes())["logs"][0] == json.loads(json.dumps(report.analysis_dict(analysis)))


def test_motion_phases_by_blocks_are_the_whole_log_rules(spilled: None) -> None:
    """phases.classify continues its low-pass and ddq across blocks: the whole-array result."""
    from scipy.signal import lfilter

    from collide import phases

    t = np.arange(3000) * 1e-3
    rng = np.random.default_rng(8)
    dq = np.where((t > 1.0) & (t < 2.2), np.sin(4 * t), 0.0)[:, None] * np.ones(7) + 1e-3 * rng.normal(size=(3000, 7))
    dq[700] = np.nan
    a = np.exp(-2 * np.pi * phases.PHASE_FILTER_HZ * 1e-3)
    x = np.nan_to_num(dq)
    v = lfilter([1.0 - a], [1.0, -a], x, axis=0, zi=(a * x[0])[None, :])[0]  # the module's recursion, whole log
    acc = np.zeros_like(v)
    acc[1:] = np.diff(v, axis=0) / 1e-3
    want = np.full(3000, phases.MOVING)
    want[np.all(np.abs(v) < phases.REST_SPEED_RAD_S, axis=1)] = phases.REST
    want[np.any(np.abs(acc) > phases.ACCEL_RAD_S2, axis=1)] = phases.ACCELERATING
    got = phases.classify(dq, 1e-3)
    assert 0 < a < 1 and spill.is_spilled(got) and np.array_equal(got, want)
    assert set(np.unique(got)) == {phases.REST, phases.MOVING, phases.ACCELERATING}
