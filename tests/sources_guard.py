"""Whether collide's source files changed on disk since this test process imported them.

Tests that compare this process's results with those of worker processes (--jobs, a Dask
LocalCluster) depend on both running the same code; workers are spawned later and import collide
from disk then. When the tree under test changes meanwhile (a rebase, or a landing that
fast-forwards it), they run other code and the comparison fails for that reason alone: one such
failure was seen once in tests/test_cluster.py, and reproduced by rebasing during the run.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import collide

_ROOT = Path(collide.__file__).resolve().parent


def fingerprint() -> str:
    """A hash of every collide .py file's path, size and modification time."""
    h = hashlib.sha1()
    for path in sorted(_ROOT.rglob("*.py")):
        st = path.stat()
        h.update(f"{path.relative_to(_ROOT)} {st.st_size} {st.st_mtime_ns}\n".encode())
    return h.hexdigest()


AT_IMPORT = fingerprint()  # imported by the test modules at collection, with collide itself


def check_unchanged() -> None:
    """Fail with the reason when collide's sources changed since this process imported them."""
    assert fingerprint() == AT_IMPORT, (
        f"collide's sources under {_ROOT} changed on disk during this test run (a rebase or a landing "
        "on the tree under test?): the worker processes imported other code than this process; "
        "run the suite on a tree that nobody changes meanwhile"
    )
