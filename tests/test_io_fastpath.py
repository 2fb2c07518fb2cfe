"""The numpy fast path and the exact path (mcap's StreamReader + mcap_ros2) agree, on irregular files too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collide.errors import CollideError
from collide.io import fastpath, read_log
from collide.io.mcap_reader import McapSource
from test_io_helpers import PANDA_JOINTS, cdr_joint_state, write_raw_cdr_mcap

FLOAT64_DEF = "float64 data\n"
JS = {"q": "/joint_states.position", "dq": "/joint_states.velocity", "tau_m": "/joint_states.effort"}


def _both(monkeypatch: pytest.MonkeyPatch, path: Path, **kw: object) -> tuple[object, object]:
    out = []
    for enabled in (True, False):
        monkeypatch.setattr(fastpath, "ENABLED", enabled)
        try:
            out.append(read_log(path, **kw))  # type: ignore[arg-type]
        except CollideError as err:
            out.append(f"{type(err).__name__}: {err}")
    monkeypatch.setattr(fastpath, "ENABLED", True)
    return out[0], out[1]


def _assert_same(a: object, b: object) -> None:
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
        return
    assert np.array_equal(a.t_ns, b.t_ns)  # type: ignore[attr-defined]
    assert a.signals.keys() == b.signals.keys()  # type: ignore[attr-defined]
    for k in a.signals:  # type: ignore[attr-defined]
        assert np.array_equal(a.signals[k], b.signals[k]), k  # type: ignore[attr-defined]
    assert a.warnings == b.warnings and a.joint_names == b.joint_names  # type: ignore[attr-defined]


def _decoded_same(path: Path, topic: str, monkeypatch: pytest.MonkeyPatch) -> int:
    """Message by message, fast rows equal mcap_ros2's decode (stamps, names, floats)."""
    monkeypatch.setattr(fastpath, "ENABLED", True)
    fast = McapSource(str(path))._decoded(topic)
    monkeypatch.setattr(fastpath, "ENABLED", False)
    exact = McapSource(str(path))._decoded(topic)
    monkeypatch.setattr(fastpath, "ENABLED", True)
    assert len(fast) == len(exact)
    get = lambda m, f: m[f] if isinstance(m, dict) else getattr(m, f)  # noqa: E731
    for (t1, m1), (t2, m2) in zip(fast, exact):
        assert t1 == t2
        s1, s2 = get(get(m1, "header"), "stamp"), get(get(m2, "header"), "stamp")
        assert (get(s1, "sec"), get(s1, "nanosec")) == (get(s2, "sec"), get(s2, "nanosec"))
        assert list(get(m1, "name")) == list(get(m2, "name"))
        for f in ("position", "velocity", "effort"):
            assert np.array_equal(np.asarray(get(m1, f), float), np.asarray(get(m2, f), float)), f
    return len(fast)


def _regular(i: int, t: int, **kw: object) -> bytes:
    x = np.sin(0.01 * i + np.arange(7))
    return cdr_joint_state(t, PANDA_JOINTS, x, 2 * x, 3 * x, **kw)  # type: ignore[arg-type]


def _count_fast(path: Path, topic: str) -> tuple[int, int]:
    chans = [c for c in McapSource(str(path))._ensure(set()).values() if c.topic == topic]
    return sum(int(b.keys.size) for c in chans for b in c.blocks), sum(len(c.raw) for c in chans)


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_regular_file_goes_fast_and_agrees(tmp_path: Path, compression: str, monkeypatch: pytest.MonkeyPatch) -> None:
    ev = [("/joint_states", 10**9 + i * 10**6, _regular(i, 10**9 + i * 10**6)) for i in range(3000)]
    p = write_raw_cdr_mcap(tmp_path / "r.mcap", ev, compression=compression, chunk_size=64 * 1024)
    assert _count_fast(p, "/joint_states") == (3000, 0)
    a, b = _both(monkeypatch, p, joint_names=PANDA_JOINTS)
    _assert_same(a, b)
    _assert_same(*_both(monkeypatch, p, time_source="header", bindings={"tau_J": "-/joint_states.effort[2:5]"}))
    assert _decoded_same(p, "/joint_states", monkeypatch) == 3000


def test_unchunked_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ev = [("/joint_states", 10**9 + i * 10**6, _regular(i, 10**9 + i * 10**6)) for i in range(500)]
    p = write_raw_cdr_mcap(tmp_path / "u.mcap", ev, use_chunking=False)
    assert _count_fast(p, "/joint_states") == (500, 0)
    _assert_same(*_both(monkeypatch, p))


def test_irregular_file_agrees(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ev = []
    names_rev = list(reversed(PANDA_JOINTS))
    for i in range(2400):
        t = 10**9 + i * 10**6
        x = np.sin(0.01 * i + np.arange(7))
        kind = i % 12
        if kind == 1:  # another frame_id of the same total length (shifts nothing but the bytes)
            data = cdr_joint_state(t, PANDA_JOINTS, x, 2 * x, 3 * x, frame="a")
        elif kind == 2:  # a longer frame_id: names shift, padding absorbs
            data = cdr_joint_state(t, PANDA_JOINTS, x, 2 * x, 3 * x, frame="base_link")
        elif kind == 3:  # empty frame_id written with length 0
            data = cdr_joint_state(t, PANDA_JOINTS, x, 2 * x, 3 * x, empty_frame_len0=True)
        elif kind == 4:  # big-endian
            data = cdr_joint_state(t, PANDA_JOINTS, x, 2 * x, 3 * x, big_endian=True)
        elif kind == 5:  # names in another order (values follow the names)
            data = cdr_joint_state(t, names_rev, x[::-1], 2 * x[::-1], 3 * x[::-1])
        else:
            data = _regular(i, t)
        ev.append(("/joint_states", t, data))
        if i % 3 == 0:  # an interleaved channel: another JointState with empty arrays and other names
            ev.append(("/gripper", t, cdr_joint_state(t, ["finger"], [0.01 * i], [], [])))
        if i % 5 == 0:  # a non-JointState channel
            ev.append(("/scalar", t, b"\x00\x01\x00\x00" + np.float64(i).tobytes()))
    p = write_raw_cdr_mcap(tmp_path / "irr.mcap", ev, chunk_size=16 * 1024,
                           other_types={"/scalar": ("std_msgs/msg/Float64", FLOAT64_DEF)})
    fast, exact = _count_fast(p, "/joint_states")
    assert fast + exact == 2400 and fast > 1500  # the regular majority stays on the fast path
    for kw in (
        {"joint_names": PANDA_JOINTS, "bindings": JS},
        {"bindings": {"q": "/joint_states.position"}, "time_source": "header"},
        {"bindings": {"q": "/joint_states.position", "tau_J": "/gripper.position", "tau_m": "/scalar.data"}},
    ):
        a, b = _both(monkeypatch, p, **kw)
        _assert_same(a, b)
    rec = read_log(p, joint_names=PANDA_JOINTS, bindings=JS)
    np.testing.assert_allclose(rec["q"], np.sin(0.01 * np.arange(2400)[:, None] + np.arange(7)), atol=1e-12)
    assert _decoded_same(p, "/joint_states", monkeypatch) == 2400
    assert _decoded_same(p, "/gripper", monkeypatch) == 800


def test_lengths_vary_agrees(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ev = []
    for i in range(1000):
        t = 10**9 + i * 10**6
        x = np.cos(0.01 * i + np.arange(7))
        if i % 10 == 0:  # wrong array length in 10% of messages: an error on both paths
            data = cdr_joint_state(t, PANDA_JOINTS[:6], x[:6], x[:6], x[:6])
        elif i % 7 == 0:  # effort missing now and then
            data = cdr_joint_state(t, PANDA_JOINTS, x, x, [])
        else:
            data = cdr_joint_state(t, PANDA_JOINTS, x, x, x)
        ev.append(("/js", t, data))
    p = write_raw_cdr_mcap(tmp_path / "len.mcap", ev)
    a, b = _both(monkeypatch, p)
    assert isinstance(a, str) and "varying length" in a
    _assert_same(a, b)
    _assert_same(*_both(monkeypatch, p, bindings={"q": "/js.position[0:6]"}))


def test_damaged_file_same_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ev = [("/joint_states", 10**9 + i * 10**6, _regular(i, 10**9 + i * 10**6)) for i in range(2000)]
    p = write_raw_cdr_mcap(tmp_path / "d.mcap", ev, compression="none", chunk_size=8192)
    data = bytearray(p.read_bytes())
    data[data.index(np.float64(np.sin(0.01 * 1000 + 3)).tobytes()) + 2] ^= 0xFF  # inside a chunk
    q = tmp_path / "crc.mcap"
    q.write_bytes(bytes(data))
    a, b = _both(monkeypatch, q)
    assert isinstance(a, str) and "CRC" in a
    _assert_same(a, b)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[: int(0.7 * len(data))])
    _assert_same(*_both(monkeypatch, cut))
