"""Logs and outputs behind fsspec URLs (s3://, gs://, http(s)://, ...), beside local paths.

A URL log is copied to a local temporary file (or folder, for a rosbag2 folder) and read from
there with the same fast readers as a local log (they memory-map or seek the file); the copy is
removed when the reading is done. Credentials and the endpoint come from each filesystem's
standard environment (for S3: AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY,
AWS_DEFAULT_REGION, AWS_PROFILE; for GCS: GOOGLE_APPLICATION_CREDENTIALS), never from collide's
options. Remote filesystems beyond the local one come with `pip install "collide[cluster]"` (s3fs)
or their fsspec package (gcsfs, ...).
"""

from __future__ import annotations

import contextlib
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

from collide.errors import ConfigError, LogReadError

if TYPE_CHECKING:
    from fsspec import AbstractFileSystem

LOG_SUFFIXES = (".mcap", ".bag", ".csv")  # what a folder or a glob yields, besides rosbag2 folders
ROSBAG2_MARKER = "metadata.yaml"
_GLOB_CHARS = frozenset("*?[")
# scheme://rest, or the scheme:/rest a pathlib.Path makes of it (it collapses '//'); one-letter
# schemes are Windows drive letters, file:// is a local path
_URL = re.compile(r"^(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]+):/+(?P<rest>.*)$")
_PACKAGES = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs", "abfs": "adlfs"}
MAX_DEPTH = 64  # a folder walk deeper than this is a loop (an HTML index linking to itself, ...)


def url_of(path: str | Path) -> str | None:
    """The URL path names (s3://b/k, also as the 's3:/b/k' a Path makes of it), or None for a local path."""
    text = str(path)
    m = _URL.match(text)
    if m is None or m.group("scheme").lower() == "file":
        return None
    scheme = m.group("scheme")
    rest = m.group("rest")
    if text.startswith(f"{scheme}://") or text.startswith(f"{scheme}:/"):
        return f"{scheme}://{rest}"
    return None


def local_of(path: str | Path) -> Path:
    """A local path, with a file:// prefix dropped."""
    text = str(path)
    return Path(text[len("file://") :]) if text.startswith("file://") else Path(text)


def filesystem(url: str) -> tuple[AbstractFileSystem, str]:
    """The fsspec filesystem for url and the path inside it.

    Raises:
        ConfigError: fsspec, or the package for this kind of URL, is not installed.
    """
    scheme = url.partition("://")[0].lower()
    try:
        from fsspec.core import url_to_fs

        fs, inner = url_to_fs(url)
    except ImportError as err:
        package = _PACKAGES.get(scheme, f"the fsspec package for {scheme}://")
        raise ConfigError(f"'{url}': reading {scheme}:// URLs needs {package}; "
                          f"pip install \"collide[cluster]\" (or {package})") from err  # fmt: skip
    except ValueError as err:  # unknown protocol
        raise ConfigError(f"'{url}': unknown URL scheme '{scheme}' ({err})") from err
    return fs, str(inner)


def _join(url: str, fs: AbstractFileSystem, inner: str) -> str:
    """url's scheme with another path inside the same filesystem."""
    return str(fs.unstrip_protocol(inner)) if "://" not in inner else inner


def _suffix(inner: str) -> str:
    return PurePosixPath(inner.rstrip("/")).suffix.lower()


def _remote_error(url: str, err: Exception) -> LogReadError:
    if isinstance(err, FileNotFoundError):
        return LogReadError(f"{url}: no such object or folder; check the URL (and AWS_ENDPOINT_URL for S3)")
    if isinstance(err, PermissionError):
        return LogReadError(f"{url}: access denied; check the credentials in the environment (AWS_ACCESS_KEY_ID, ...)")
    return LogReadError(f"{url}: cannot read ({type(err).__name__}: {err}); check the URL and the credentials")


def _is_rosbag2(fs: AbstractFileSystem, inner: str) -> bool:
    return bool(fs.isfile(f"{inner.rstrip('/')}/{ROSBAG2_MARKER}"))


def _walk(fs: AbstractFileSystem, top: str) -> Iterator[str]:
    """Logs under a remote folder (inner paths): rosbag2 folders whole, hidden entries skipped.

    Never follows a link loop: each folder is listed once, a folder that lists exactly as one of
    its ancestors (an HTTP index served through a symlink to itself: loop/ -> .) is not entered,
    and depth is capped at MAX_DEPTH. Object stores (S3, GCS) have no links: their keys nest.
    """
    seen: set[str] = set()
    stack: list[tuple[str, tuple[frozenset[tuple[str, str, object]], ...]]] = [(top.rstrip("/"), ())]
    while stack:
        folder, ancestors = stack.pop()
        if folder in seen or len(ancestors) > MAX_DEPTH:
            continue
        seen.add(folder)
        entries: list[dict[str, Any]] = [e for e in fs.ls(folder, detail=True) if str(e["name"]).rstrip("/") != folder]
        listing = frozenset(
            (str(e["name"]).rstrip("/").rsplit("/", 1)[-1], str(e.get("type")), e.get("size")) for e in entries
        )
        if listing in ancestors:
            continue  # the same folder again, through a link
        for e in sorted(entries, key=lambda e: str(e["name"])):
            name = str(e["name"]).rstrip("/")
            if name.rsplit("/", 1)[-1].startswith("."):
                continue
            if e.get("type") == "directory":
                if _is_rosbag2(fs, name):
                    yield name
                else:
                    stack.append((name, (*ancestors, listing)))
            elif _suffix(name) in LOG_SUFFIXES:
                yield name


def expand_url(url: str) -> list[str]:
    """One URL argument as log URLs: a file as is, a folder (a prefix ending in '/', or one that
    lists as a folder) searched recursively, a glob matched; sorted.

    Raises:
        LogReadError: the folder or glob holds no logs, or the listing fails.
        ConfigError: the filesystem's package is missing.
    """
    fs, inner = filesystem(url)
    searched = f"{', '.join(LOG_SUFFIXES)} files and rosbag2 folders (with {ROSBAG2_MARKER})"
    try:
        if _GLOB_CHARS.intersection(inner):
            found: set[str] = set()
            named = set(inner.split("/"))
            for m in fs.glob(inner):
                m = str(m).rstrip("/")
                if any(part.startswith(".") and part not in named for part in m.split("/")):
                    continue  # hidden, as a local glob skips them
                if fs.isdir(m):
                    found.update([m] if _is_rosbag2(fs, m) else _walk(fs, m))
                elif m.rsplit("/", 1)[-1] == ROSBAG2_MARKER or (
                    _suffix(m) in (".mcap", ".db3") and _is_rosbag2(fs, m.rsplit("/", 1)[0])
                ):
                    found.add(m.rsplit("/", 1)[0])
                elif _suffix(m) in LOG_SUFFIXES:
                    found.add(m)
            if not found:
                raise LogReadError(f"no logs match '{url}' (searched for {searched}); check the pattern")
            return [_join(url, fs, f) for f in sorted(found)]
        if url.endswith("/") or (_suffix(inner) not in LOG_SUFFIXES and fs.isdir(inner)):
            if _is_rosbag2(fs, inner):
                return [url.rstrip("/")]
            logs = sorted(set(_walk(fs, inner)))
            if not logs:
                raise LogReadError(f"folder '{url}' holds no logs (searched it recursively for {searched})")
            return [_join(url, fs, f) for f in logs]
    except (OSError, ValueError) as err:
        raise _remote_error(url, err) from err
    return [url]


@contextlib.contextmanager
def local_copy(url: str) -> Iterator[Path]:
    """A local copy of the log at url (a file, or a rosbag2 folder), removed when the block ends.

    Raises:
        LogReadError: the object does not exist or cannot be read.
        ConfigError: the filesystem's package is missing.
    """
    fs, inner = filesystem(url)
    tmp = Path(tempfile.mkdtemp(prefix="collide-"))
    try:
        name = PurePosixPath(inner.rstrip("/")).name or "log"
        target = tmp / name
        try:
            if fs.isdir(inner):
                target.mkdir()
                for entry in fs.ls(inner, detail=False):
                    entry = str(entry).rstrip("/")
                    if fs.isfile(entry):
                        fs.get_file(entry, str(target / entry.rsplit("/", 1)[-1]))
            else:
                fs.get_file(inner, str(target))
        except (OSError, ValueError) as err:
            raise _remote_error(url, err) from err
        yield target
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def upload(local: Path, url: str) -> None:
    """Copy a finished local file to url (an output: --json, --plot, --out-mcap, ...).

    Raises:
        ConfigError: the upload fails or the filesystem's package is missing.
    """
    fs, inner = filesystem(url)
    try:
        fs.put_file(str(local), inner)
    except (OSError, ValueError) as err:
        raise ConfigError(
            f"cannot write '{url}': {type(err).__name__}: {err}; check the URL and the credentials"
        ) from err


def url_stem(url: str) -> str:
    """The file stem of a URL's last path part (s3://b/run/a.mcap -> 'a')."""
    return PurePosixPath(url.partition("://")[2].rstrip("/")).stem


def url_child(folder: str, name: str) -> str:
    """folder (a URL prefix) / name."""
    return f"{folder.rstrip('/')}/{name}"
