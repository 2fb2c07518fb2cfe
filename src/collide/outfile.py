"""Output files that are complete or absent: written to a temporary file beside them, then renamed."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

from collide.errors import ConfigError


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[BinaryIO]:
    """A binary stream whose content replaces `path` only when the block ends without an error.

    The temporary file sits in the same folder (so the rename is atomic) and gets the usual
    file mode (umask applied) rather than mkstemp's 0600. On any error it is removed, so no
    half-written output is ever left behind.

    path may be an fsspec URL (s3://bucket/report.json): the content is written to a local
    temporary file and uploaded when the block ends.

    Raises:
        ConfigError: the folder does not exist or is not writable, or path is a folder; an upload failed.
    """
    from collide.io.remote import upload, url_of

    url = url_of(path)
    if url is not None:
        fd, tmp = tempfile.mkstemp(prefix="collide-out-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as stream:
                yield stream
            upload(Path(tmp), url)
        finally:
            Path(tmp).unlink(missing_ok=True)
        return
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ConfigError(f"cannot write '{path}': folder '{folder}' does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise ConfigError(f"cannot write '{path}': {err.strerror}") from err
    try:
        with os.fdopen(fd, "wb") as stream:
            yield stream
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as err:  # e.g. path is a folder, or the disk is full
        raise ConfigError(f"cannot write '{path}': {err.strerror}; pass a file path in a writable folder") from err
    finally:
        Path(tmp).unlink(missing_ok=True)  # gone already after the rename


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def numbered(names: Sequence[str]) -> list[str]:
    """names with '-<k>' appended where a name occurs more than once (k: its 1-based position)."""
    counts = Counter(names)
    return [f"{name}-{k + 1}" if counts[name] > 1 else name for k, name in enumerate(names)]
