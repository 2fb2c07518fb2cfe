"""Bad input: each case a real file, one clear CollideError line (never a traceback), file untouched."""

from __future__ import annotations

import hashlib
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from collide.cli import app
from collide.errors import CollideError, LogReadError, SignalError
from collide.io import read_log
from test_io_helpers import (
    JOINT_STATE_DEF,
    PANDA_JOINTS,
    js_msg,
    rosbags_js,
    typestore,
    uniform_js,
    write_bag,
    write_ros2_mcap,
)


def _valid(tmp_path: Path, n: int = 400, chunk_size: int = 1 << 20, compression: str = "zstd") -> Path:
    return write_ros2_mcap(
        tmp_path / "ok.mcap",
        {"/joint_states": uniform_js("/joint_states", n, 1000.0)},
        chunk_size=chunk_size,
        compression=compression,
    )


def _one_line_cli(path: Path) -> str:
    """`collide info` prints one error line and exits 1 (the CLI error boundary)."""
    r = CliRunner().invoke(app, ["info", str(path)])
    assert r.exit_code == 1, r.output
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), r.exception
    assert "Traceback" not in r.output
    return r.output


def test_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    with pytest.raises(LogReadError, match=r"empty\.mcap: empty file \(0 bytes\)"):
        read_log(p)
    out = _one_line_cli(p)
    assert "empty file" in out and len(out.strip().splitlines()) == 1
    (tmp_path / "empty.bag").write_bytes(b"")
    with pytest.raises(LogReadError, match="empty file"):
        read_log(tmp_path / "empty.bag")


def test_not_a_log(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello, this is text\n" * 10)
    with pytest.raises(LogReadError, match="not an MCAP file"):
        read_log(p)
    with pytest.raises(LogReadError, match="no such file"):
        read_log(tmp_path / "missing.mcap")
    with pytest.raises(LogReadError, match="unknown log kind"):
        (tmp_path / "a.xyz").write_bytes(b"123")
        read_log(tmp_path / "a.xyz")


def test_truncated_file_single_chunk_is_an_error(tmp_path: Path) -> None:
    p = _valid(tmp_path)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogReadError, match="truncated before its first complete message"):
        read_log(cut)
    assert "truncated" in _one_line_cli(cut)


def test_truncated_file_keeps_complete_chunks_with_warning(tmp_path: Path) -> None:
    p = _valid(tmp_path, n=2000, chunk_size=8192)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = read_log(cut)
    assert 500 < rec.n_samples < 2000
    assert any("file ends early (truncated)" in w for w in rec.warnings)
    np.testing.assert_allclose(rec["q"], np.sin(rec.t_s[:, None] + np.arange(7)), atol=1e-12)


def test_corrupt_chunk_crc(tmp_path: Path) -> None:
    p = _valid(tmp_path, compression="none")
    data = bytearray(p.read_bytes())
    # flip a byte inside a float64 of a message in the (uncompressed) chunk: records still parse,
    # only the chunk CRC can tell
    i = data.index(np.float64(np.sin(1.0)).tobytes())
    data[i + 3] ^= 0x5A
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogReadError, match=r"corrupt chunk \(CRC mismatch"):
        read_log(bad)
    assert "CRC" in _one_line_cli(bad)


def test_message_type_without_definition(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "nodef.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        ch = w.register_channel("/joint_states", "cdr", 0)  # schema id 0: no definition
        for i in range(10):
            w.add_message(ch, i * 1_000_000, b"\x00\x01\x00\x00" + bytes(40), i * 1_000_000)
        w.finish()
    with pytest.raises(LogReadError, match=r"'/joint_states' \(no type\) has no message definition"):
        read_log(p, bindings={"q": "/joint_states.position"})


def test_undecodable_message(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer

    p = tmp_path / "junk.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_DEF)
        w._writer.add_message(1, 0, b"\x00\x01\x00\x00\xff\xff", 0)  # before the channel exists
        w.finish()
    with pytest.raises(LogReadError, match="unknown channel|damaged"):
        read_log(p)
    del s


def test_truncated_ros1_bag(tmp_path: Path) -> None:
    ts = typestore(True)
    items = [
        (
            i * 1_000_000 + 1,
            rosbags_js(ts, i * 1_000_000 + 1, PANDA_JOINTS, [0.0] * 7, [0.0] * 7, [0.0] * 7, True),
            "sensor_msgs/msg/JointState",
        )
        for i in range(500)
    ]
    p = write_bag(tmp_path / "a.bag", {"/joint_states": items}, ts)
    data = p.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogReadError, match=r"cut\.bag: cannot open the ROS 1 bag"):
        read_log(cut)
    _one_line_cli(cut)


def test_rosbag2_folder_without_metadata(tmp_path: Path) -> None:
    d = tmp_path / "notabag"
    d.mkdir()
    with pytest.raises(LogReadError, match="folder without metadata.yaml"):
        read_log(d)


def test_rosbag2_folder_with_broken_metadata_is_one_readable_line(tmp_path: Path) -> None:
    """The YAML parser's multi-line message becomes one line with spaces, not '?' for each break."""
    d = tmp_path / "broken"
    d.mkdir()
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    out = _one_line_cli(d)
    assert "cannot open the rosbag2 folder" in out and "?" not in out


def test_unknown_joint_names_cli_line(tmp_path: Path) -> None:
    msgs = uniform_js("/joint_states", 50, 1000.0, names=[f"j{i}" for i in range(7)])
    p = write_ros2_mcap(tmp_path / "u.mcap", {"/joint_states": msgs})
    r = CliRunner().invoke(app, ["analyze", str(p)])
    assert r.exit_code == 1
    assert "Traceback" not in r.output
    assert re.search(r"joints \['panda_joint1'.*not in '/joint_states.position'", r.output.replace("\n", ""))


def test_input_files_are_opened_read_only(tmp_path: Path) -> None:
    p = _valid(tmp_path)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    mtime = p.stat().st_mtime_ns
    os.chmod(p, stat.S_IRUSR)  # a read-only file must read
    try:
        read_log(p)
    finally:
        os.chmod(p, stat.S_IRUSR | stat.S_IWUSR)
    assert hashlib.sha256(p.read_bytes()).hexdigest() == digest
    assert p.stat().st_mtime_ns == mtime
    assert sorted(x.name for x in tmp_path.iterdir()) == ["ok.mcap"]  # nothing written beside it


def test_every_error_is_one_line(tmp_path: Path) -> None:
    cases = []
    p = _valid(tmp_path)
    for b in ({"q": "/nope.position"}, {"q": "/joint_states.nope"}, {"q": "/joint_states.position[12]"}):
        with pytest.raises(CollideError) as ei:
            read_log(p, bindings=b)
        cases.append(str(ei.value))
    for msg in cases:
        assert "\n" not in msg and str(p) in msg


def test_non_monotonic_header_stamps_sorted(tmp_path: Path) -> None:
    msgs = uniform_js("/js", 100, 1000.0)
    # header stamps jump back in the middle (clock reset); log time is fine
    msgs = [
        (t, js_msg(t - (5_000_000 if 40 <= i < 45 else 0), PANDA_JOINTS, m["position"], m["velocity"], m["effort"]))
        for i, (t, m) in enumerate(msgs)
    ]
    p = write_ros2_mcap(tmp_path / "h.mcap", {"/js": msgs})
    rec = read_log(p, time_source="header")
    assert any("out of order; sorted" in w for w in rec.warnings)
    assert np.all(np.diff(rec.t_ns) > 0)


def test_bags_are_read_without_writing(tmp_path: Path) -> None:
    ts = typestore(False)
    items = [
        (
            i * 1_000_000 + 1,
            rosbags_js(ts, i * 1_000_000 + 1, PANDA_JOINTS, [0.1] * 7, [0.0] * 7, [0.0] * 7, False),
            "sensor_msgs/msg/JointState",
        )
        for i in range(50)
    ]
    bag = write_bag(tmp_path / "b2", {"/joint_states": items}, ts, "sqlite3")
    before = {p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) for p in bag.iterdir()}
    for p in bag.iterdir():
        os.chmod(p, stat.S_IRUSR)
    # no journal file could be created (for a non-root user; root ignores the modes, and the
    # hashes, mtimes and file list below are what the test checks)
    os.chmod(bag, stat.S_IRUSR | stat.S_IXUSR)
    try:
        assert read_log(bag).n_samples == 50
    finally:
        os.chmod(bag, stat.S_IRWXU)
        for p in bag.iterdir():
            os.chmod(p, stat.S_IRUSR | stat.S_IWUSR)
    after = {p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) for p in bag.iterdir()}
    assert after == before


def test_table_time_beyond_int64_ns(tmp_path: Path) -> None:
    """Times of 1e300 s: `info` still lists the table, reading names the column and the range."""
    p = tmp_path / "huge.csv"
    p.write_text("time,q0\n" + "".join(f"{k * 1e300},0\n" for k in range(5)))
    with pytest.raises(SignalError, match="time column 'time' holds 4e\\+300 s, beyond the int64 ns range"):
        read_log(p)
    r = CliRunner().invoke(app, ["info", str(p)])
    assert r.exit_code == 0 and r.exception is None, r.output
    assert "beyond the int64 ns range" in r.output


@pytest.mark.parametrize(
    ("contacts", "pattern"),
    [
        ([{"t_start_s": 0.1}], "a contact in /collide/ground_truth/contacts lacks the key 't_end_s'"),
        ([{"t_start_s": "x", "t_end_s": 0.2, "link": "l", "link_index": 2}], "is malformed .*'x'"),
        (5, "is malformed"),
    ],
)
def test_malformed_ground_truth_contacts(tmp_path: Path, contacts: object, pattern: str) -> None:
    js = uniform_js("/joint_states", 50, 1000.0)
    p = write_ros2_mcap(
        tmp_path / "gt.mcap",
        {"/joint_states": js},
        json_channels={"/collide/ground_truth/contacts": [(js[0][0], {"contacts": contacts})]},
    )
    with pytest.raises(LogReadError, match=pattern):
        read_log(p)


def test_metadata_binding_that_is_not_a_message_path(tmp_path: Path) -> None:
    """A damaged 'collide' metadata record names the file and the fix, not just the bad path."""
    p = write_ros2_mcap(
        tmp_path / "m.mcap",
        {"/joint_states": uniform_js("/joint_states", 50, 1000.0)},
        metadata={"collide": {"bindings": '{"q": "nopath"}'}},
    )
    with pytest.raises(LogReadError, match=r"m.mcap: the 'collide' metadata record has invalid 'bindings'.*--signal"):
        read_log(p)
