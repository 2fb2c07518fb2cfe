"""Input files other than logs (thresholds TOML, result JSON, URDF): checked before they are opened.

A FIFO, a device or a socket is refused before it is opened: opening a FIFO blocks until some
other process writes to it, and /dev/zero never ends.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from collide.errors import CollideError, ConfigError

MAX_INPUT_BYTES = 256 << 20  # a configuration or result file larger than this is not one


def kind(mode: int) -> str:
    """What a non-regular file is, in a word a user knows."""
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_regular(path: str | Path, what: str, error: type[CollideError] = ConfigError) -> os.stat_result:
    """Stat `path` (links followed) and refuse anything but an existing regular file, without opening it.

    what: the kind of file, for the message ("thresholds file").

    Raises:
        error: missing, a folder, a FIFO / device / socket, or not stat-able (permissions).
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what} '{path}' not found; check the path") from None
    except OSError as err:
        raise error(f"{what} '{path}' cannot be read ({err.strerror}); check the path and its permissions") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{what} '{path}' cannot be read: it is a folder; pass a file")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} '{path}' is {kind(st.st_mode)}, not a file; pass a regular file (copy the data to one)")
    return st


def read_input_text(path: str | Path, what: str, error: type[CollideError] = ConfigError) -> str:
    """The UTF-8 text of a regular input file (a leading BOM dropped).

    Raises:
        error: not a regular file, unreadable, too large, or not UTF-8.
    """
    st = check_regular(path, what, error)
    if st.st_size > MAX_INPUT_BYTES:
        raise error(f"{what} '{path}' is {st.st_size / 1e6:.0f} MB, too large for one; check the path")
    try:
        with open(path, encoding="utf-8-sig") as f:
            return f.read()
    except OSError as err:
        raise error(f"{what} '{path}' cannot be read ({err.strerror}); check the path and its permissions") from None
    except UnicodeDecodeError as err:
        raise error(f"{what} '{path}' is not UTF-8 text (byte {err.start}); pass a text file") from None
