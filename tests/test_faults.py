"""Faults of issue 15: outputs that would overwrite inputs or devices, full disks, leftovers, FIFOs,
unreadable folders, link loops, bad thresholds files and options. Each a real file; one error line."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from collide.batch import expand_logs
from collide.cli import app
from collide.errors import LogReadError
from collide.io import read_log
from collide.io.read import open_source
from collide.outfile import atomic_output, remove_stale
from test_io_helpers import uniform_js, write_ros2_mcap

runner = CliRunner()
SRC = Path(__file__).resolve().parents[1] / "src"


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 0.3 s simulated Panda log written by collide's own simulator writer."""
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    r = runner.invoke(app, ["simulate", "free-motion", "--duration", "0.3", "--rate", "200", "-o", str(path), "-q"])
    assert r.exit_code == 0, r.output
    return path


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _one_error(args: list[str], *expected: str) -> str:
    r = runner.invoke(app, args)
    assert r.exit_code == 1, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    for text in expected:
        assert text in r.output, r.output
    return r.output


def _in_thread(fn: Callable[[], Any], timeout: float = 20.0) -> Any:
    """fn() in a thread; fails (instead of hanging the suite) when it does not return in time."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as err:  # noqa: BLE001 -- re-raised in the caller
            out["error"] = err

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"still running after {timeout} s"
    if "error" in out:
        raise out["error"]
    return out.get("value")


# ---- outputs ----


def test_out_mcap_naming_the_input_is_refused(log: Path, tmp_path: Path) -> None:
    p = tmp_path / "in.mcap"
    shutil.copy(log, p)
    before = _digest(p)
    _one_error(["analyze", str(p), "--out-mcap", str(p)], "would overwrite the input")
    link = tmp_path / "link.mcap"
    link.symlink_to(p)  # the same file through a link, and through a hard link
    _one_error(["analyze", str(p), "--out-mcap", str(link)], "would overwrite the input")
    os.link(p, tmp_path / "hard.mcap")
    _one_error(["analyze", str(p), "--json", str(tmp_path / "hard.mcap")], "would overwrite the input")
    assert _digest(p) == before


def test_outputs_naming_each_other_are_refused(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    _one_error(["analyze", str(log), "--json", str(out), "--csv", str(tmp_path / "." / "r.json")], "name the same file")
    assert not out.exists()
    thresholds = tmp_path / "t.toml"
    thresholds.write_text('threshold = 5.0\nrobot = "panda"\n')
    _one_error(["analyze", str(log), "--thresholds", str(thresholds), "--csv", str(thresholds)], "overwrite the input")
    assert thresholds.read_text().startswith("threshold")


def test_a_fifo_output_is_written_in_place(log: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    r = _in_thread(lambda: runner.invoke(app, ["analyze", str(log), "--json", str(fifo), "-q"]))
    assert r.exit_code == 0, r.output
    reader.join(10)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # still the FIFO, not a regular file renamed over it
    assert got and got[0].lstrip().startswith(b"{")
    assert [p.name for p in tmp_path.iterdir()] == ["out.fifo"]


@pytest.mark.skipif(os.geteuid() != 0, reason="mknod needs root")
def test_a_full_device_is_one_line_and_stays_a_device(log: Path, tmp_path: Path) -> None:
    dev = tmp_path / "full"
    os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 7))  # the kernel's /dev/full, a private node of it
    _one_error(["analyze", str(log), "--json", str(dev), "-q"], "No space left on device", "free space")
    assert stat.S_ISCHR(os.stat(dev).st_mode)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 64 kB tmpfs (root only), for a real ENOSPC."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:  # fmt: skip
        pytest.skip("cannot mount a small tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_enospc_is_one_line_and_leaves_no_temp_file(log: Path, small_disk: Path) -> None:
    (small_disk / "fill").write_bytes(b"\0" * 60_000)  # one 4 kB page left
    out = small_disk / "o.mcap"
    _one_error(["analyze", str(log), "--out-mcap", str(out), "-q"], "No space left on device", str(out))
    assert sorted(p.name for p in small_disk.iterdir()) == ["fill"]


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root and setpriv")
def test_unwritable_and_unreadable_places_as_another_user(log: Path) -> None:
    tmp_path = Path(tempfile.mkdtemp(prefix="collide-perm-"))  # pytest's own folders are 0700
    tmp_path.chmod(0o755)
    tree = tmp_path / "tree"
    (tree / "locked").mkdir(parents=True)
    shutil.copy(log, tree / "a.mcap")
    shutil.copy(log, tree / "locked" / "b.mcap")
    (tree / "locked").chmod(0)
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    for p in (tmp_path, tree):
        p.chmod(0o755)
    script = textwrap.dedent(f"""
        from collide.batch import expand_logs
        from collide.errors import CollideError
        from collide.outfile import atomic_output
        skipped = []
        print(expand_logs([{str(tree)!r}], skipped), skipped)
        try:
            with atomic_output({str(ro / "x.json")!r}) as f:
                f.write(b"{{}}")
        except CollideError as err:
            print("error:", err)
    """)
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable, "-c", script]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, cwd="/")
    assert r.returncode == 0, r.stderr
    assert "a.mcap" in r.stdout and "b.mcap" not in r.stdout and "Permission denied" in r.stdout
    assert f"error: cannot write '{ro / 'x.json'}': Permission denied" in r.stdout
    assert "Traceback" not in r.stderr
    (tree / "locked").chmod(0o755)
    shutil.rmtree(tmp_path)


# ---- leftovers ----


def test_stale_temp_files_of_the_same_output_are_removed(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    dead = tmp_path / ".r.json.999999999.abc123.tmp"  # a pid above pid_max: its writer is gone
    live = tmp_path / f".r.json.{os.getppid()}.def456.tmp"  # a running process: maybe still writing
    other = tmp_path / ".s.json.999999999.abc123.tmp"  # another output's
    old = tmp_path / ".r.json.zz9x_k.tmp"  # written before temp names held a pid, 2 h ago
    for p in (dead, live, other, old):
        p.write_text("half")
    os.utime(old, (0, 1e9))
    r = runner.invoke(app, ["analyze", str(log), "--json", str(out), "-q"])
    assert r.exit_code == 0, r.output
    assert out.exists() and not dead.exists() and not old.exists()
    assert live.exists() and other.exists()
    assert remove_stale(tmp_path / "s.json") == [other]


def test_sigterm_during_a_write_removes_the_temp_file(tmp_path: Path) -> None:
    script = textwrap.dedent(f"""
        import os, signal
        from collide.outfile import atomic_output
        with atomic_output({str(tmp_path / "x.json")!r}) as f:
            f.write(b"half of it")
            f.flush()
            os.kill(os.getpid(), signal.SIGTERM)
            f.write(b"never")
    """)
    r = subprocess.run([sys.executable, "-c", script], env={**os.environ, "PYTHONPATH": str(SRC)}, timeout=60)
    assert r.returncode == -signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_a_write_that_fails_leaves_no_temp_file(tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError), atomic_output(tmp_path / "x.json") as f:
        f.write(b"half")
        _ = 1 / 0
    assert list(tmp_path.iterdir()) == []


# ---- inputs that are not files ----


@pytest.mark.parametrize("name", ["log.mcap", "log.bag", "log"])
def test_a_fifo_log_is_refused_before_opening(tmp_path: Path, name: str) -> None:
    fifo = tmp_path / name
    os.mkfifo(fifo)
    with pytest.raises(LogReadError, match="is a FIFO"):
        _in_thread(lambda: open_source(fifo), timeout=10)
    out = _in_thread(lambda: runner.invoke(app, ["info", str(fifo)]), timeout=20)
    assert out.exit_code == 1 and "is a FIFO" in out.output


def test_a_fifo_thresholds_file_is_refused(log: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "t.toml"
    os.mkfifo(fifo)
    r = _in_thread(lambda: runner.invoke(app, ["analyze", str(log), "--thresholds", str(fifo)]))
    assert r.exit_code == 1 and "is a FIFO" in r.output, r.output


def test_dev_zero_is_a_device_not_an_empty_file() -> None:
    _one_error(["info", "/dev/zero"], "is a device")


# ---- folders and globs ----


def test_link_loops_in_folders_and_globs_end(log: Path, tmp_path: Path) -> None:
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    shutil.copy(log, sub / "x.mcap")
    (sub / "up").symlink_to("..")
    (sub / "up2").symlink_to("../..")
    (tmp_path / "a" / "self").symlink_to(".")
    found = _in_thread(lambda: expand_logs([str(tmp_path / "**" / "*.mcap")]), timeout=30)
    assert found == [sub / "x.mcap"]
    assert _in_thread(lambda: expand_logs([tmp_path]), timeout=30) == [sub / "x.mcap"]


# ---- thresholds files and options ----


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("threshold = inf\n", "thresholds must be finite"),
        ("threshold = [1, 2, 3, 4, 5, 6, nan]\n", "positive values"),
        ("threshold = 1e999\n", "thresholds must be finite"),
        ("[monitors.momentum]\nthreshold = 5.0\nsettle_s = 1e300\n", "settle_s must be"),
        ('robot = "ur5"\nthreshold = 5.0\n', "calibrated on robot 'ur5', the model is 'panda'"),
        ("threshold = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
        ("threshold = " + "9" * 5000 + "\n", "number out of range"),
        ("threshold = 5.0\n\xff\n", "not UTF-8"),
    ],
)
def test_bad_thresholds_files_are_one_line(log: Path, tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "t.toml"
    p.write_bytes(text.encode("utf-8", "surrogateescape") if "\xff" not in text else text.encode("latin-1"))
    _one_error(["analyze", str(log), "--thresholds", str(p), "--robot", "panda", "-q"], message)


def test_deeply_nested_result_json_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "r.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    _one_error(["compare", str(p)], "nested too deeply")


@pytest.mark.parametrize("value", ["1e-300", "1e308", "0", "inf"])
def test_k_o_out_of_range_names_the_option(log: Path, value: str) -> None:
    _one_error(["analyze", str(log), "--k-o", value], "--k-o", "observer gain K_O must be in")


# ---- names with markup, CSV oddities, numbers, models ----


def test_names_with_markup_are_printed_as_written(tmp_path: Path) -> None:
    names = ["[bold]j1", "j[2]", "[/]", "[red]x[/red]", "a]b[", "j6", "j7"]
    topic = "/[bold]joint_states"
    p = write_ros2_mcap(tmp_path / "m.mcap", {topic: uniform_js(topic, 50, 200.0, names=names)})
    r = runner.invoke(app, ["info", str(p)])
    assert r.exit_code == 0, r.output
    assert topic in r.output and "[red]x[/red]" in r.output and "j[2]" in r.output


def test_result_file_with_markup_names_merges(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    assert runner.invoke(app, ["analyze", str(log), "--json", str(out), "-q"]).exit_code == 0
    doc = json.loads(out.read_text())
    doc["log"], doc["robot"] = "[bold]odd[/] log.mcap", "[red]"
    for m in doc["monitors"]:
        m["name"] = "[/]" + m["name"]
    out.write_text(json.dumps(doc))
    r = runner.invoke(app, ["compare", str(out)])
    assert r.exit_code in (0, 1), r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    if r.exit_code == 0:
        assert "[/]" in r.output


def _csv(path: Path, rows: list[list[str]], bom: bool = False) -> Path:
    with open(path, "w", newline="", encoding="utf-8-sig" if bom else "utf-8") as f:
        w = csv.writer(f)
        w.writerow(["time"] + [f"q{i}" for i in range(7)] + [f"tau_J{i}" for i in range(7)])
        w.writerows(rows)
    return path


def _rows(n: int = 300) -> list[list[str]]:
    return [[f"{k * 0.005:.3f}"] + [f"{0.1 * i + 0.001 * k:.4f}" for i in range(7)] + ["1.0"] * 7 for k in range(n)]


def test_csv_with_a_bom_finds_its_time_column(tmp_path: Path) -> None:
    rec = read_log(_csv(tmp_path / "bom.csv", _rows(), bom=True))
    assert rec.n_samples == 300 and rec.signals["q"].shape == (300, 7)


def test_csv_row_with_the_wrong_number_of_cells_names_the_line(tmp_path: Path) -> None:
    rows = _rows()
    rows[9] = rows[9][:-2]
    p = _csv(tmp_path / "short.csv", rows)
    with pytest.raises(LogReadError, match=r"line 11 has 13 cells where the lines before it have 15") as err:
        read_log(p)
    assert "usecols" not in str(err.value)
    rows = _rows()
    rows[4][3] = "abc"
    with pytest.raises(LogReadError, match=r"line 6, column 4: 'abc' is not a number"):
        read_log(_csv(tmp_path / "word.csv", rows))


def test_huge_joint_values_are_an_error_not_no_event(tmp_path: Path) -> None:
    msgs = uniform_js("/joint_states", 300, 200.0)
    for _, m in msgs[100:]:
        m["position"] = [1e300] * 7
    p = write_ros2_mcap(tmp_path / "huge.mcap", {"/joint_states": msgs})
    _one_error(["analyze", str(p), "-q"], "holds values up to 1e+300, not a physical value")


def _panda_urdf_edited(tmp_path: Path, pattern: str, repl: str) -> tuple[Path, Path]:
    from collide.robot import example_robot_data_share

    share = example_robot_data_share()
    urdf = share / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"
    out = tmp_path / "edited.urdf"
    out.write_text(re.sub(pattern, repl, urdf.read_text()))
    return out, share


@pytest.mark.parametrize(
    ("pattern", "repl", "message"),
    [
        (r'<mass value="[^"]*"', '<mass value="-1"', "has mass -1 kg"),
        (r'<mass value="[^"]*"', '<mass value="1e300"', "has mass 1e+300 kg"),
        (r'<mass value="[^"]*"', '<mass value="0"', "mass matrix is singular"),
        (r'ixx="[^"]*"', 'ixx="-3"', "not positive semi-definite"),
    ],
)
def test_degenerate_urdf_inertias_are_one_line(log: Path, tmp_path: Path, pattern: str, repl: str,
                                               message: str) -> None:  # fmt: skip
    urdf, share = _panda_urdf_edited(tmp_path, pattern, repl)
    _one_error(["analyze", str(log), "--urdf", str(urdf), "--package-dir", str(share), "-q"], message)


def test_ready_pose_search_survives_degenerate_limits(panda) -> None:  # type: ignore[no-untyped-def]
    import copy

    import numpy as np

    from collide.sim.robots import search_ready_pose

    robot = copy.deepcopy(panda)
    robot.model.lowerPositionLimit[:] = np.nan
    robot.model.upperPositionLimit[2] = -5.0  # below its lower limit
    q = search_ready_pose(robot, candidates=16)
    assert q.shape == (7,) and np.all(np.isfinite(q))


def test_urdf_parser_noise_is_not_printed(log: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/></joint></robot>')
    _one_error(["analyze", str(log), "--urdf", str(bad)], "cannot parse URDF")
    assert capfd.readouterr().err == ""


@pytest.mark.parametrize("duration", ["1e300", "nan"])
def test_simulate_absurd_duration_is_one_line(tmp_path: Path, duration: str) -> None:
    out = tmp_path / "s.mcap"
    _one_error(["simulate", "flexible-ideal", "-o", str(out), "--duration", duration, "-q"], "simulate at most 3600 s")
    assert not out.exists()


def test_simulate_negative_seed_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    _one_error(
        ["simulate", "free-motion", "-o", str(out), "--seed", "-1", "--duration", "0.1", "-q"], "seed -1 invalid"
    )
    assert not out.exists()


def test_deeply_nested_mcap_metadata_json_is_one_line(tmp_path: Path) -> None:
    deep = "[" * 100_000 + "]" * 100_000
    p = write_ros2_mcap(
        tmp_path / "deep.mcap",
        {"/joint_states": uniform_js("/joint_states", 50, 200.0)},
        metadata={"collide": {"bindings": deep, "format_version": "1"}},
    )
    r = runner.invoke(app, ["info", str(p)])
    assert r.exit_code == 0 and "invalid 'bindings' JSON" in r.output, r.output  # info: a warning
    _one_error(["analyze", str(p), "-q"], "invalid 'bindings' JSON")


def test_result_file_with_a_huge_integer_is_one_line(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    assert runner.invoke(app, ["analyze", str(log), "--json", str(out), "-q"]).exit_code == 0
    doc = json.loads(out.read_text())
    doc["n_samples"] = 10**400  # json reads it; float() of it overflows
    out.write_text(json.dumps(doc))
    _one_error(["compare", str(out), "--json", str(tmp_path / "m.json")], "an integer of 401 digits, expected a count")


def test_csv_with_a_header_only_is_one_line_without_numpy_warning(tmp_path: Path) -> None:
    p = _csv(tmp_path / "header.csv", [])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's UserWarning would fail here
        with pytest.raises(LogReadError, match="header but no rows"):
            read_log(p)
