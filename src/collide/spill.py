"""Per-sample arrays of long logs in memory-mapped temporary files, and blockwise operations on them.

A log of hours holds GBs of samples. Arrays larger than SPILL_BYTES live in an unlinked
temporary file mapped into memory (np.memmap): their pages are file pages (RssFile, written
back under memory pressure), not anonymous memory (RssAnon), so the peak anonymous memory of
a read and an analysis stays that of one block of samples however long the log is. The
operations the readers and the analysis apply to whole series (checks, reductions, medians,
resampling) run here block by block, BLOCK samples at a time; each gives exactly the value of
the whole-array numpy call it replaces (the tests compare them bit for bit with spilling forced).

The temporary files go to the standard temporary folder (TMPDIR), which must hold them: about
the size of the analysed signals, e.g. 8 GB for a 10-hour 1 kHz log of q, dq and tau_m.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import numpy.typing as npt

SPILL_BYTES = 16 << 20  # an array larger than this is memory-mapped from a temporary file
BLOCK = 1 << 16  # rows per block of a blockwise operation

FloatArray = npt.NDArray[np.float64]


def empty(shape: tuple[int, ...], dtype: Any = np.float64) -> npt.NDArray[Any]:
    """An uninitialised array: in memory, or above SPILL_BYTES in an unlinked temporary file."""
    dt = np.dtype(dtype)
    size = int(np.prod(shape)) * dt.itemsize
    if size <= SPILL_BYTES:
        return np.empty(shape, dtype=dt)
    with tempfile.TemporaryFile(prefix="collide-spill-") as f:
        f.truncate(max(size, 1))
        mm = np.memmap(f, dtype=dt, mode="w+", shape=shape)
    out: npt.NDArray[Any] = mm.view(np.ndarray)  # a plain ndarray over the mapping (it keeps the mapping alive)
    return out


class Appender:
    """Rows appended to an unlinked temporary file; array() maps them as one (n, *row) array."""

    def __init__(self, row: tuple[int, ...], dtype: Any) -> None:
        self.row = row
        self.dtype = np.dtype(dtype)
        self.n = 0
        self._f: Any = tempfile.TemporaryFile(prefix="collide-spill-")  # noqa: SIM115 - open until array()

    def append(self, a: npt.NDArray[Any]) -> None:
        self._f.write(np.ascontiguousarray(a, dtype=self.dtype).data)  # the array's own bytes, no copy
        self.n += int(a.shape[0])

    def array(self) -> npt.NDArray[Any]:
        """The rows appended so far (the file is closed: append no more)."""
        self._f.flush()
        try:
            if self.n * int(np.prod(self.row)) == 0:
                return np.zeros((self.n, *self.row), dtype=self.dtype)
            mm = np.memmap(self._f, dtype=self.dtype, mode="r+", shape=(self.n, *self.row))
            out: npt.NDArray[Any] = mm.view(np.ndarray)
            return out
        finally:
            self._f.close()


class Rows:
    """Blocks of rows gathered in order: in memory up to SPILL_BYTES, then in an Appender's file.

    array() is the rows as one (n, *row) array, the same values as np.concatenate of the blocks;
    a short series stays an ordinary array, a long one is mapped from its temporary file.
    """

    def __init__(self, row: tuple[int, ...], dtype: Any) -> None:
        self.row = row
        self.dtype = np.dtype(dtype)
        self._parts: list[npt.NDArray[Any]] = []
        self._bytes = 0
        self._file: Appender | None = None

    def append(self, a: npt.NDArray[Any]) -> None:
        if self._file is not None:
            self._file.append(a)
            return
        self._parts.append(a)
        self._bytes += int(a.nbytes)
        if self._bytes > SPILL_BYTES:  # from here on the rows go to a temporary file
            self._file = Appender(self.row, self.dtype)
            for p in self._parts:
                self._file.append(p)
            self._parts = []

    def array(self) -> npt.NDArray[Any]:
        """The rows appended so far (append no more)."""
        if self._file is not None:
            return self._file.array()
        if not self._parts:
            return np.zeros((0, *self.row), dtype=self.dtype)
        out = np.concatenate(self._parts) if len(self._parts) > 1 else self._parts[0]
        self._parts = []
        return np.ascontiguousarray(out, dtype=self.dtype)


def is_spilled(a: npt.NDArray[Any]) -> bool:
    """Does a (or the array it views) live in a memory-mapped file?"""
    base: Any = a
    while base is not None:
        if isinstance(base, (np.memmap, memoryview)) or type(base).__name__ == "mmap":
            return True
        base = getattr(base, "base", None)
    return False


def blocks(n: int, size: int = 0) -> Iterator[tuple[int, int]]:
    """(a, b) ranges covering 0..n-1 in blocks of size (BLOCK by default) rows."""
    step = size or BLOCK
    for a in range(0, n, step):
        yield a, min(n, a + step)


def fill(
    shape: tuple[int, ...], fn: Callable[[int, int], npt.NDArray[Any]], dtype: Any = np.float64
) -> npt.NDArray[Any]:
    """An array of shape whose rows a..b-1 are fn(a, b), computed block by block (spilled when large)."""
    out = empty(shape, dtype)
    for a, b in blocks(shape[0]):
        out[a:b] = fn(a, b)
    return out


def copy(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """A contiguous copy of a, block by block (spilled when large)."""
    return fill(a.shape, lambda i, j: a[i:j], a.dtype)


def any_nonzero(a: npt.NDArray[Any]) -> bool:
    """a.any(), block by block."""
    return any(bool(a[i:j].any()) for i, j in blocks(a.shape[0]))


ROWS_SIDE_BY_SIDE = 64  # rows an elementwise row op (rows_op) and col_range lay side by side
ROWS_OP_MIN = 1024  # below this many rows rows_op is the plain numpy call (its setup would cost more)


def col_range(a: npt.NDArray[Any], ignore_nan: bool = False) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """(a.min(axis=0), a.max(axis=0)) of a non-empty (M, k) array, block by block; ignore_nan: of
    the values that are not NaN (np.fmin / np.fmax; a column of NaN only gives inf, -inf)."""
    lower, upper = (np.fmin, np.fmax) if ignore_nan else (np.minimum, np.maximum)
    k = int(np.prod(a.shape[1:]))
    mn, mx = np.full(a.shape[1:], np.inf), np.full(a.shape[1:], -np.inf)
    side = ROWS_SIDE_BY_SIDE
    for i, j in blocks(a.shape[0]):
        part = a[i:j]
        wide = (j - i) // side * side
        if wide and k and part.flags.c_contiguous:
            # 64 rows side by side: numpy reduces over axis 0 one row at a time, and 7 values a
            # row leave its inner loop short (5x slower than this); min and max are exact in any order
            rows = part[:wide].reshape(wide // side, side * k)
            mn = lower(mn, lower.reduce(lower.reduce(rows, axis=0).reshape(side, *a.shape[1:]), axis=0))
            mx = upper(mx, upper.reduce(upper.reduce(rows, axis=0).reshape(side, *a.shape[1:]), axis=0))
            part = part[wide:]
        if part.shape[0]:
            mn = lower(mn, lower.reduce(part, axis=0))
            mx = upper(mx, upper.reduce(part, axis=0))
    return mn, mx


def rows_op(
    op: np.ufunc, x: npt.NDArray[Any], row: npt.NDArray[Any], out: npt.NDArray[Any] | None = None
) -> npt.NDArray[Any]:
    """op(x, row) of a (k, m) array and an (m,) row broadcast over its rows: the same values.

    numpy's inner loop runs along the last axis, m values long for a robot's few joints (~3x
    slower than a long one): here ROWS_SIDE_BY_SIDE rows side by side against the row tiled as
    often, the last k % ROWS_SIDE_BY_SIDE rows as they are. An elementwise op is exact in any
    order. out: where to write (x itself allowed), as numpy's out.
    """
    x = np.asarray(x)
    k = x.shape[0]
    contiguous = x.flags.c_contiguous and (out is None or out.flags.c_contiguous)
    if x.ndim != 2 or np.shape(row) != x.shape[1:] or k < ROWS_OP_MIN or not contiguous:
        plain: npt.NDArray[Any] = op(x, row) if out is None else op(x, row, out=out)
        return plain
    wide = k - k % ROWS_SIDE_BY_SIDE
    width = ROWS_SIDE_BY_SIDE * x.shape[1]
    tail = op(x[wide:], row)  # also gives the result's dtype
    if out is None:
        out = np.empty(x.shape, dtype=tail.dtype)
    op(x[:wide].reshape(-1, width), np.tile(row, ROWS_SIDE_BY_SIDE), out=out[:wide].reshape(-1, width))
    out[wide:] = tail
    return out


def median_of_columns(x: FloatArray) -> FloatArray:
    """np.nanmedian(x, axis=0) of a short (k, m) window, the same values: np.median when x has no NaN
    (its sum is not NaN), as np.nanmedian's small-array path is a masked array (~10x slower below 600 rows)."""
    out: FloatArray = np.median(x, axis=0) if not np.isnan(x.sum()) else np.nanmedian(x, axis=0)
    return out


def any_row(x: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """x.any(axis=1) of a (k, m) array, a column at a time: numpy reduces over axis 1 a row at a
    time, its inner loop m values long, ~5x slower for the few columns of a robot's joints."""
    return _fold_columns(x, np.bitwise_or, False)


def all_row(x: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """x.all(axis=1) of a (k, m) array, a column at a time (any_row)."""
    return _fold_columns(x, np.bitwise_and, True)


def _fold_columns(x: npt.NDArray[np.bool_], op: np.ufunc, empty: bool) -> npt.NDArray[np.bool_]:
    """op (| or &) of x's columns, in place in a copy of the first; empty for a (k, 0) array."""
    if x.shape[1] == 0:
        return np.full(x.shape[0], empty, dtype=bool)
    out = x[:, 0].copy()
    for j in range(1, x.shape[1]):
        op(out, x[:, j], out=out)
    return out


def diff_counts(t: npt.NDArray[np.int64], limit: int = 1 << 20) -> dict[int, int] | None:
    """{spacing: count} of np.diff(t), block by block; None past limit distinct spacings."""
    counts: dict[int, int] = {}
    n = t.shape[0]
    for a, b in blocks(n - 1):
        vals, cnt = np.unique(np.diff(t[a : b + 1]), return_counts=True)
        for v, c in zip(vals.tolist(), cnt.tolist()):
            counts[v] = counts.get(v, 0) + c
        if len(counts) > limit:
            return None
    return counts


def median_diff(t: npt.NDArray[np.int64]) -> float:
    """float(np.median(np.diff(t))) of (M >= 2,) int64 stamps, without the (M - 1,) differences."""
    counts = diff_counts(t) if t.shape[0] > BLOCK else None
    if counts is None:
        return float(np.median(np.diff(t)))
    keys = sorted(counts)
    total = t.shape[0] - 1
    want = [(total - 1) // 2, total // 2]  # the middle one, or the middle two of an even count
    got: list[int] = []
    seen = 0
    for k in keys:
        seen += counts[k]
        while len(got) < len(want) and want[len(got)] < seen:
            got.append(k)
    # np.median: the middle element, or the mean of the two middle ones (np.mean, float64)
    return float(np.mean(np.array(got[:1] if total % 2 else got, dtype=np.int64)))


def median_mad(
    get: Callable[[int, int], FloatArray], n: int, keep: npt.NDArray[np.bool_] | None = None
) -> tuple[float, float]:
    """(np.nanmedian of a column of n values, np.nanmedian of |values - that median|), non-finite
    values left out, the column given block by block.

    get(a, b) returns values a..b-1 as float64; keep: (n,) the rows to take (None: all), as if
    get had put NaN at the others (the same results, without that pass). The finite values are
    copied once into one buffer (above 2M values block by block, spilled to disk past
    SPILL_BYTES, so no anonymous copy of a long column) and partitioned there in place, for the
    median, then turned in place into the deviations and partitioned again (middle): bit for bit
    np.nanmedian's results (the median up to 2M values; two-rank partitions above, as before).
    NaN when no value is finite.
    """
    small = _small(n)
    return _median_mad_of(_finite(get, n, small, keep), lambda: _zero_median(get, n, small, keep))


def median_mad_columns(
    get: Callable[[int, int], FloatArray], n: int, m: int, keep: npt.NDArray[np.bool_] | None = None
) -> tuple[FloatArray, FloatArray]:
    """median_mad of each column of an (n, m) series, (m,) medians and (m,) MADs: the same values.

    get(a, b) returns rows a..b-1, (b - a, m). Up to 2M rows in one pass over the rows, each
    block turned once so that its columns are contiguous (a column read with the stride of a
    row costs ~10x: every value another cache line), into m buffers of finite values at once;
    longer series a column at a time (median_mad: one spilled buffer at a time).
    """
    med, mad = np.full(m, np.nan), np.full(m, np.nan)

    def column(j: int) -> Callable[[int, int], FloatArray]:
        return lambda a, b: get(a, b)[:, j]

    if not _small(n):
        for j in range(m):
            med[j], mad[j] = median_mad(column(j), n, keep)
        return med, mad
    values = empty((m, n))  # in memory up to SPILL_BYTES, above it in a temporary file
    filled = np.zeros(m, dtype=np.int64)
    for a, b in blocks(n):
        cols = np.ascontiguousarray(np.asarray(get(a, b), dtype=np.float64).T)  # (m, b - a)
        ok = np.isfinite(cols)
        if keep is not None:
            ok &= keep[a:b]
        for j in range(m):
            v = cols[j][ok[j]]
            values[j, filled[j] : filled[j] + v.size] = v
            filled[j] += v.size
    whole: list[FloatArray] = []  # get(0, n), fetched once for all the columns whose median is zero

    def zero(j: int) -> float:
        if not whole:
            whole.append(np.asarray(get(0, n), dtype=np.float64))
        return _zero_median(lambda a, b: whole[0][a:b, j], n, True, keep)

    for j in range(m):
        med[j], mad[j] = _median_mad_of(values[j, : filled[j]], functools.partial(zero, j))
    return med, mad


def _small(n: int) -> bool:
    """Is a column of n values copied at once (up to 2M values, 16 MB), not block by block?"""
    return n <= min(32 * BLOCK, SPILL_BYTES // 8)


def _median_mad_of(values: FloatArray, zero_median: Callable[[], float]) -> tuple[float, float]:
    """(median, MAD) of finite values, partitioned in place; zero_median: np.nanmedian's sign of a zero median."""
    med = middle(values)  # the same values in another order: the deviations' median is unchanged
    if values.size == 0:
        return med, med
    if med == 0.0:
        med = zero_median()
    dev = np.abs(np.subtract(values, med, out=values), out=values)
    if not np.isfinite(dev.sum()):  # a deviation that overflowed to inf: left out, as every non-finite value here
        # (median_mad's own rule: np.nanmedian would keep an inf)
        dev = dev[np.isfinite(dev)]
    return med, middle(dev)


def _zero_median(
    get: Callable[[int, int], FloatArray], n: int, small: bool, keep: npt.NDArray[np.bool_] | None
) -> float:
    """A zero median as np.nanmedian spells it: which of -0.0 and 0.0 it returns depends on how its
    partitions order equal values (one more pass, only for an exactly zero median)."""
    if small:
        col = np.array(get(0, n), dtype=np.float64)
        col[~np.isfinite(col)] = np.nan
        if keep is not None:
            col[~keep] = np.nan
        return float(np.nanmedian(col))
    finite = _finite(get, n, small, keep)
    ranks = [(finite.size - 1) // 2] if finite.size % 2 else [finite.size // 2 - 1, finite.size // 2]
    finite.partition(ranks)
    return float(np.mean(finite[ranks]))


def _finite(
    get: Callable[[int, int], FloatArray], n: int, small: bool, keep: npt.NDArray[np.bool_] | None = None
) -> FloatArray:
    """The finite values of get(0, n) in the rows keep (None: all), in order, in a new array
    (spilled past SPILL_BYTES when not small)."""

    def taken(v: FloatArray, a: int, b: int) -> npt.NDArray[np.bool_]:
        ok = np.isfinite(v)
        return ok if keep is None else np.logical_and(ok, keep[a:b], out=ok)

    if small:
        v = np.asarray(get(0, n), dtype=np.float64)
        out: FloatArray = v[taken(v, 0, n)]  # a boolean index copies: the caller's values stay as they are
        return out
    buffer = empty((n,))  # the finite values first (one pass over the blocks)
    total = 0
    for a, b in blocks(n):
        v = get(a, b)
        v = v[taken(v, a, b)]
        buffer[total : total + v.size] = v
        total += v.size
    return buffer[:total]


def middle(values: FloatArray) -> float:
    """np.median of (k,) values without NaN, partitioning them in place; NaN when k = 0.

    np.median partitions at both middle ranks of an even count (numpy selects the two in turn,
    ~5x the time of one); here one partition at k // 2 and the largest value below it, the
    element of rank k // 2 - 1: the same two values, and their np.mean as np.median takes it.
    """
    k = values.shape[0]
    if k == 0:
        return float("nan")
    h = k // 2
    values.partition(h)  # introselect in place: O(k), and a spilled buffer's pages stay file-backed
    if k % 2:
        return float(values[h])
    return float(np.mean(np.array([values[:h].max(), values[h]])))


def usable_cpus() -> int:
    """The processors this process may run on (its affinity mask, e.g. a container's share;
    os.cpu_count() where there is none): what the reader's and the dynamics' threads are sized by."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def keep_heap_pages() -> None:
    """Let glibc's malloc reuse freed heap pages, for the whole process (elsewhere nothing).

    A process-wide setting, so the caller decides (the CLI does, for every command, and passes it
    on to its worker processes; the library never sets it by itself). By default each allocation
    above glibc's adaptive threshold is mapped afresh and the heap's free top is returned at once,
    so the arrays a long read makes batch after batch (and the analysis chunk after chunk) fault
    their pages in again each time: on the 600k-sample bench log 110k page faults and 0.3 s of
    system time in the read alone (analyze end to end: sys 0.65 -> 0.33 s, peak RssAnon 100 ->
    104 MB). mallopt: arrays up to 32 MB come from the heap (M_MMAP_THRESHOLD), up to 128 MB free
    at its top is kept (M_TRIM_THRESHOLD); one without the other made it worse (350k faults).
    collide.io.mcap_reader.give_back_memory still returns the pages when asked.
    """
    global _HEAP_KEPT
    if _HEAP_KEPT:
        return
    _HEAP_KEPT = True
    try:
        import ctypes

        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's <malloc.h>
    mallopt(m_mmap_threshold, 32 << 20)
    mallopt(m_trim_threshold, 128 << 20)


def heap_pages_kept() -> bool:
    """Did this process call keep_heap_pages (its worker processes then do too)?"""
    return _HEAP_KEPT


_HEAP_KEPT = False


__all__ = [
    "BLOCK",
    "SPILL_BYTES",
    "Appender",
    "Rows",
    "all_row",
    "any_nonzero",
    "any_row",
    "blocks",
    "col_range",
    "copy",
    "diff_counts",
    "empty",
    "fill",
    "heap_pages_kept",
    "is_spilled",
    "keep_heap_pages",
    "median_diff",
    "median_mad",
    "median_mad_columns",
    "middle",
    "rows_op",
]
