"""Output files that are complete or absent: written to a temporary file beside them, then renamed.

A target that is not a regular file (a device such as /dev/null, a FIFO, `-` for standard output)
is written directly: renaming over it would replace the device or the link with a regular file.
Temporary files are named `.NAME.<pid>.<random>.tmp`; a run removes those of the same output left
by a process that is gone (kill -9), and SIGTERM removes the live ones before the process ends.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import stat
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import BinaryIO

from collide.errors import ConfigError

STDOUT = "-"
_STALE_UNKNOWN_S = 3600.0  # a temp file without a pid in its name is stale after an hour
_live: set[str] = set()  # temp files being written by this process (removed on SIGTERM)
_previous_handler: object = None


def _advice(err: OSError) -> str:
    """The OS's words for an OSError on an output, and what to do about it."""
    hints = {
        errno.ENOSPC: "free space on that device or write elsewhere",
        errno.EDQUOT: "free space or write elsewhere",
        errno.EACCES: "pass a path in a folder you can write to",
        errno.EPERM: "pass a path in a folder you can write to",
        errno.EROFS: "write elsewhere",
        errno.EISDIR: "pass a file path, not a folder",
        errno.EPIPE: "the reading end of the pipe closed early",
    }
    return f"{err.strerror or err}; {hints.get(err.errno or 0, 'pass a file path in a writable folder')}"


def output_error(path: str | Path, err: OSError) -> ConfigError:
    """One-line ConfigError for an OSError while writing `path`."""
    return ConfigError(f"cannot write '{path}': {_advice(err)}")


def is_folder(path: str | Path) -> bool:
    """Path.is_dir without the PermissionError of a folder above it that cannot be searched (then False)."""
    try:
        return Path(path).is_dir()
    except OSError:
        return False


def is_special(path: str | Path) -> bool:
    """True for `-` and an existing target that is neither a regular file nor a folder (device, FIFO, socket)."""
    if str(path) == STDOUT:
        return True
    try:
        mode = os.stat(path).st_mode  # follows links: /dev/stdout -> /proc/self/fd/1 -> a pipe or tty
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[BinaryIO]:
    """A binary stream whose content replaces `path` only when the block ends without an error.

    The temporary file sits in the same folder (so the rename is atomic) and gets the usual
    file mode (umask applied) rather than mkstemp's 0600. On any error (a full disk too) it is
    removed, so no half-written output is ever left behind. `-`, devices and FIFOs are written
    directly, without a temporary file.

    path may be an fsspec URL (s3://bucket/report.json): the content is written to a local
    temporary file and uploaded when the block ends.

    Raises:
        ConfigError: the folder does not exist or is not writable, path is a folder, a write failed,
        or an upload failed.
    """
    from collide.io.remote import upload, url_of

    url = url_of(path)
    if url is not None:
        fd, tmp = tempfile.mkstemp(prefix="collide-out-", suffix=".tmp")
        _track(tmp)
        try:
            with os.fdopen(fd, "wb") as stream:
                yield stream
            upload(Path(tmp), url)
        except OSError as err:
            raise output_error(path, err) from None
        finally:
            Path(tmp).unlink(missing_ok=True)
            _live.discard(tmp)
        return
    if is_special(path):
        with _direct(path) as stream:
            yield stream
        return
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        if not folder.is_dir():
            raise ConfigError(f"cannot write '{path}': folder '{folder}' does not exist")
        if path.is_dir():
            raise ConfigError(f"cannot write '{path}': it is a folder; pass a file path")
    except OSError as err:  # EACCES on a folder above it, ELOOP
        raise output_error(path, err) from None
    remove_stale(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise output_error(path, err) from None
    _track(tmp)
    try:
        with os.fdopen(fd, "wb") as stream:
            yield stream
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as err:  # e.g. the disk is full, or the folder became read-only
        raise output_error(path, err) from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)  # gone already after the rename
        _live.discard(tmp)


@contextlib.contextmanager
def _direct(path: str | Path) -> Iterator[BinaryIO]:
    """Standard output, a device or a FIFO, written in place."""
    if str(path) == STDOUT:
        out = sys.stdout.buffer
        try:
            yield _Counted(out)  # type: ignore[misc]
            out.flush()
        except OSError as err:
            raise ConfigError(f"cannot write to standard output: {_advice(err)}") from None
        return
    try:
        with open(path, "wb") as stream:
            yield _Counted(stream)  # type: ignore[misc]
    except OSError as err:  # /dev/full: ENOSPC on write or on close
        raise output_error(path, err) from None


class _Counted:
    """A write-only stream that answers tell() from the bytes written: writers ask it, pipes cannot seek."""

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self._pos = 0

    def write(self, data: bytes) -> int:
        n = self._stream.write(data)
        self._pos += len(data)
        return n

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        self._stream.flush()

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readable(self) -> bool:
        return False


def remove_stale(path: str | Path) -> list[Path]:
    """Remove `.NAME.*.tmp` files of this output left by a process that no longer runs; return them."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    removed = []
    try:
        candidates = list(folder.glob(f".{_glob_escape(path.name)}.*.tmp"))
    except OSError:
        return []
    for tmp in candidates:
        if str(tmp) in _live or not _stale(tmp, path.name):
            continue
        with contextlib.suppress(OSError):
            tmp.unlink()
            removed.append(tmp)
    return removed


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _stale(tmp: Path, name: str) -> bool:
    middle = tmp.name[len(name) + 2 : -len(".tmp")]  # "<pid>.<random>" (or "<random>" before pids)
    pid_text = middle.split(".", 1)[0]
    if pid_text.isdigit() and "." in middle:
        pid = int(pid_text)
        if pid == os.getpid():
            return True  # not live in this process (checked by the caller): a leftover of an earlier one
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except OSError:
            return False  # exists, owned by another user
        return False
    try:
        return time.time() - tmp.stat().st_mtime > _STALE_UNKNOWN_S
    except OSError:
        return False


def _track(tmp: str) -> None:
    """Remember a live temp file; install the SIGTERM handler that removes them (main thread only)."""
    global _previous_handler
    _live.add(tmp)
    if _previous_handler is None and threading.current_thread() is threading.main_thread():
        with contextlib.suppress(ValueError, OSError):
            _previous_handler = signal.signal(signal.SIGTERM, _on_sigterm)


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    """Remove the live temp files, then end the way SIGTERM would have."""
    for tmp in list(_live):
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    _live.clear()
    previous = _previous_handler
    if callable(previous):
        previous(signum, frame)
        return
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_outputs(outputs: Iterable[tuple[str, str | Path | None]], inputs: Sequence[str | Path] = ()) -> None:
    """Refuse outputs that name an input, lie inside an input folder (a rosbag2 log), or name each other.

    outputs: (option, path) pairs, e.g. ("--json", Path("r.json")); None paths are skipped.
    Special targets (`-`, devices, FIFOs) may repeat: nothing is renamed over them.

    Raises:
        ConfigError: the first clash found, naming both.
    """
    ins = [(Path(p), Path(p).resolve()) for p in inputs]
    seen: list[tuple[Path, str]] = []
    for option, out in outputs:
        if out is None or is_special(out):
            continue
        resolved = Path(out).resolve()
        for given, in_path in ins:
            if _same(resolved, in_path) or in_path in resolved.parents:
                raise ConfigError(f"{option} '{out}' would overwrite the input '{given}'; write the output elsewhere")
        for other, name in seen:
            if _same(resolved, other):
                raise ConfigError(f"{option} '{out}' and {name} name the same file; give each output its own path")
        seen.append((resolved, f"{option} '{out}'"))


def _same(a: Path, b: Path) -> bool:
    """Same file: equal resolved paths, or (both existing) the same inode, e.g. hard links."""
    if a == b:
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def numbered(names: Sequence[str]) -> list[str]:
    """names with '-<k>' appended where a name occurs more than once (k: its 1-based position)."""
    counts = Counter(names)
    return [f"{name}-{k + 1}" if counts[name] > 1 else name for k, name in enumerate(names)]
