"""Numpy fast path for MCAP: fixed-layout sensor_msgs/msg/JointState CDR without per-message Python.

Design (../shared/docs/practical.md, "A fast path exists"):
* Walk the MCAP records by hand. Inside each (decompressed, CRC-checked) chunk, Message records
  of one length usually repeat at a fixed stride: a run of k records at stride S is recognised
  with one numpy comparison of opcodes and length fields, then viewed as a (k, S) uint8 array.
  Records that break the stride are stepped over one by one (and still gathered for numpy).
* Per (channel, record length) group, the first JointState message is parsed in Python into a
  template: the offsets of position/velocity/effort and every other byte (encapsulation header,
  frame_id, names, sequence counts, padding). A message whose non-float bytes (all but the
  stamp and the three float64 arrays) equal the template's has exactly the template's layout,
  so its floats are a strided view. Messages that differ get their own template (up to
  MAX_TEMPLATES per group), the rest go to the exact decoder (mcap_ros2).
* CDR pitfalls handled: float64 alignment counts from the payload start (after the 4-byte
  encapsulation header); records start at odd offsets (copies before .view); frame_id length 0
  or 1; a different frame_id of equal length shifts the names (caught by the byte compare);
  empty sequences have no alignment padding; other channels interleave (grouped by id);
  a 00 00 encapsulation header (big-endian) never matches a little-endian template.
Anything unexpected (truncation, CRC mismatch, odd records) raises Fallback, and the caller
uses the exact reader, which also produces the precise error message.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import numpy.typing as npt

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
MSG_HEADER = 31  # opcode 1 + length 8 + channel 2 + sequence 4 + log_time 8 + publish_time 8
MAX_TEMPLATES = 4
JOINT_STATE = "sensor_msgs/msg/JointState"
FIELDS = ("position", "velocity", "effort")

ENABLED = True  # tests switch it off to compare with the exact path

U8 = npt.NDArray[np.uint8]


class Fallback(Exception):
    """The fast scanner met something it does not handle; use the exact reader."""


@dataclass
class Template:
    """Layout of one JointState CDR message (offsets into the message data, little-endian)."""

    names: tuple[str, ...]
    arrays: tuple[tuple[int, int], ...]  # (offset, count) of position, velocity, effort
    segments: tuple[tuple[int, int], ...]  # non-float, non-stamp byte ranges to compare
    data: bytes


@dataclass
class Block:
    """k messages of one template: file-order keys, log times, header stamps, float arrays."""

    keys: npt.NDArray[np.int64]
    log_t: npt.NDArray[np.int64]
    stamp: npt.NDArray[np.int64]
    names: tuple[str, ...]
    arrays: tuple[npt.NDArray[np.float64], ...]  # (k, n_pos), (k, n_vel), (k, n_eff)


@dataclass
class ChannelScan:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    blocks: list[Block] = field(default_factory=list)
    raw: list[tuple[int, int, bytes]] = field(default_factory=list)  # (key, log_time, data)
    keep: bool | None = None

    @property
    def is_joint_state_cdr(self) -> bool:
        return self.schema_name == JOINT_STATE and self.encoding == "cdr" and self.schema_encoding == "ros2msg"


@dataclass
class FastScan:
    channels: dict[int, ChannelScan]
    metadata: dict[str, dict[str, str]]


# ---- small parsers ----


def _str(buf: bytes, p: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4
    if p + n > len(buf):
        raise Fallback("string past end")
    return bytes(buf[p : p + n]).decode("utf-8"), p + n


def _bytes(buf: bytes, p: int) -> tuple[bytes, int]:
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4
    if p + n > len(buf):
        raise Fallback("bytes past end")
    return bytes(buf[p : p + n]), p + n


def _map(buf: bytes, p: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4
    end = p + n
    out: dict[str, str] = {}
    while p < end:
        k, p = _str(buf, p)
        v, p = _str(buf, p)
        out[k] = v
    if p != end:
        raise Fallback("bad map")
    return out, end


def parse_template(data: bytes) -> Template | None:
    """Parse one little-endian JointState CDR message into a Template, None if it is not one."""
    if len(data) < 12 or data[0:2] != b"\x00\x01":
        return None
    try:
        p = 4 + 8  # after encapsulation header and stamp (sec, nanosec)

        def align(p: int, a: int) -> int:
            return p + (-(p - 4)) % a

        (flen,) = struct.unpack_from("<I", data, p)
        p += 4 + flen
        p = align(p, 4)
        (count,) = struct.unpack_from("<I", data, p)
        p += 4
        if count > len(data):
            return None
        names = []
        for _ in range(count):
            p = align(p, 4)
            (n,) = struct.unpack_from("<I", data, p)
            p += 4
            s = data[p : p + n]
            if len(s) != n:
                return None
            names.append(s[:-1].decode("utf-8") if s.endswith(b"\x00") else s.decode("utf-8"))
            p += n
        arrays = []
        for _ in FIELDS:
            p = align(p, 4)
            (cnt,) = struct.unpack_from("<I", data, p)
            p += 4
            if cnt:
                p = align(p, 8)
            arrays.append((p, cnt))
            p += 8 * cnt
        if p > len(data):
            return None
    except (struct.error, UnicodeDecodeError):
        return None
    cuts = [(4, 12)] + [(o, o + 8 * c) for o, c in arrays if c]
    segments = []
    pos = 0
    for a, b in cuts:
        if a > pos:
            segments.append((pos, a))
        pos = b
    if pos < len(data):
        segments.append((pos, len(data)))
    return Template(tuple(names), tuple(arrays), tuple(segments), bytes(data))


def _segment_equal(rows: U8, off: int, want: bytes) -> npt.NDArray[np.bool_]:
    """(k,) rows[:, off:off+len(want)] == want, compared 8 bytes at a time (rows C-contiguous)."""
    n = len(want)
    k, stride = rows.shape
    if n < 8:
        return (rows[:, off : off + n] == np.frombuffer(want, dtype=np.uint8)).all(axis=1)
    nw = n // 8
    # unaligned (k, nw) uint64 view of the rows: records start at odd offsets, numpy copes
    words = np.ndarray((k, nw), dtype="<u8", buffer=rows, offset=off, strides=(stride, 8))
    ok = (words == np.frombuffer(want[: 8 * nw], dtype="<u8")).all(axis=1)
    if n % 8:
        tail = np.ndarray((k,), dtype="<u8", buffer=rows, offset=off + n - 8, strides=(stride,))
        ok &= tail == np.frombuffer(want[n - 8 :], dtype="<u8")[0]
    return ok


def _f8(rows: U8, a: int, b: int) -> npt.NDArray[np.float64]:
    return np.ascontiguousarray(rows[:, a:b]).view("<f8").astype(np.float64, copy=False)


def _match_joint_states(ch: ChannelScan, rows: U8, keys: npt.NDArray[np.int64], log_t: npt.NDArray[np.int64]) -> None:
    """Split rows (k, S) of one JointState channel into template blocks and exact leftovers."""
    pending = np.arange(rows.shape[0])
    for _ in range(MAX_TEMPLATES):
        if pending.size == 0:
            return
        first = int(pending[0])
        tmpl = parse_template(bytes(rows[first, MSG_HEADER:]))
        if tmpl is None:
            ch.raw.append((int(keys[first]), int(log_t[first]), bytes(rows[first, MSG_HEADER:])))
            pending = pending[1:]
            continue
        sub = rows if pending.size == rows.shape[0] else rows[pending]
        sub = np.ascontiguousarray(sub)
        ok = np.ones(sub.shape[0], dtype=bool)
        for a, b in tmpl.segments:
            ok &= _segment_equal(sub, MSG_HEADER + a, tmpl.data[a:b])
        m = sub if ok.all() else sub[ok]
        idx = pending[ok]
        sec = np.ascontiguousarray(m[:, MSG_HEADER + 4 : MSG_HEADER + 8]).view("<i4")[:, 0].astype(np.int64)
        nsec = np.ascontiguousarray(m[:, MSG_HEADER + 8 : MSG_HEADER + 12]).view("<u4")[:, 0].astype(np.int64)
        arrays = tuple(
            _f8(m, MSG_HEADER + o, MSG_HEADER + o + 8 * c) if c else np.zeros((m.shape[0], 0))
            for o, c in tmpl.arrays
        )
        ch.blocks.append(Block(keys[idx], log_t[idx], sec * 1_000_000_000 + nsec, tmpl.names, arrays))
        pending = pending[~ok]
    for i in pending:
        ch.raw.append((int(keys[i]), int(log_t[i]), bytes(rows[i, MSG_HEADER:])))


class _Scanner:
    def __init__(self, keep: Callable[[str, str, str], bool]) -> None:
        self.keep = keep
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, ChannelScan] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.region = 0

    # records other than messages
    def _record(self, op: int, buf: Any, p: int, end: int) -> bool:
        """Handle one non-message record at content offset p; False at the end of the data section."""
        body = memoryview(buf)[p:end]  # no copy: chunks are parsed in place
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, q = _str(body, 2)
            enc, q = _str(body, q)
            data, q = _bytes(body, q)
            self.schemas[sid] = (name, enc, data)
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, q = _str(body, 4)
            enc, q = _str(body, q)
            if cid not in self.channels:
                name, senc, sdata = self.schemas.get(sid, ("", "", b""))
                if sid != 0 and sid not in self.schemas:
                    raise Fallback("channel before its schema")
                self.channels[cid] = ChannelScan(cid, topic, enc, name, senc, sdata)
        elif op == OP_CHUNK:
            start, end_t, usize, crc = struct.unpack_from("<QQQI", body, 0)
            comp, q = _str(body, 28)
            (n,) = struct.unpack_from("<Q", body, q)
            q += 8
            if q + n > len(body):
                raise Fallback("chunk past end")
            data = body[q : q + n]
            if usize > 64 * n + (1 << 20):  # no real chunk compresses 64:1; a damaged size field
                raise Fallback("implausible uncompressed size")
            if comp == "zstd":
                import zstandard

                data = zstandard.decompress(data, usize)
            elif comp == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(data)
            elif comp != "":
                raise Fallback(f"compression {comp}")
            if len(data) != usize or (crc != 0 and zlib.crc32(data) != crc):
                raise Fallback("chunk CRC or size")
            self.records(data, 0, len(data))
        elif op == OP_METADATA:
            name, q = _str(body, 0)
            m, q = _map(body, q)
            self.metadata[name] = m
        elif op in (OP_DATA_END, OP_FOOTER):
            return False
        return True

    def records(self, buf: bytes, start: int, end: int) -> bool:
        """Scan a record sequence; messages are grouped by record length and handled by numpy."""
        self.region += 1
        arr = np.frombuffer(buf, dtype=np.uint8)
        runs: list[tuple[int, int, int]] = []  # (offset, stride, count)
        p = start
        skip = 0
        while p < end:
            if p + 9 > end:
                raise Fallback("record header past end")
            op = buf[p]
            (length,) = struct.unpack_from("<Q", buf, p + 1)
            rec_end = p + 9 + length
            if rec_end > end:
                raise Fallback("record past end")
            if op == OP_MESSAGE:
                if length < MSG_HEADER - 9:
                    raise Fallback("short message")
                stride = 9 + length
                k = 1
                kmax = (end - p) // stride
                if skip == 0 and kmax >= 4:
                    k = _run_length(arr, p, stride, kmax)
                    skip = 0 if k > 1 else 16
                elif skip:
                    skip -= 1
                runs.append((p, stride, k))
                p += k * stride
                continue
            if not self._record(op, buf, p + 9, rec_end):
                self._messages(arr, runs)
                return False
            p = rec_end
        self._messages(arr, runs)
        return True

    def _messages(self, arr: U8, runs: list[tuple[int, int, int]]) -> None:
        by_stride: dict[int, list[tuple[int, int]]] = {}
        for p, s, k in runs:
            by_stride.setdefault(s, []).append((p, k))
        for stride, items in by_stride.items():
            if len(items) == 1:
                p, k = items[0]
                rows = arr[p : p + k * stride].reshape(k, stride)
                offs = p + stride * np.arange(k, dtype=np.int64)
            else:
                offs = np.concatenate([p + stride * np.arange(k, dtype=np.int64) for p, k in items])
                rows = arr[offs[:, None] + np.arange(stride)[None, :]]
            keys = (self.region << 40) + offs
            cid = np.ascontiguousarray(rows[:, 9:11]).view("<u2")[:, 0]
            lt = np.ascontiguousarray(rows[:, 15:23]).view("<u8")[:, 0]
            if lt.size and int(lt.max()) >= 2**63:
                raise Fallback("log time beyond int64")
            log_t = lt.astype(np.int64)
            for c in np.unique(cid):
                ch = self.channels.get(int(c))
                if ch is None:
                    raise Fallback("message on unknown channel")
                sel = cid == c
                allsel = bool(sel.all())
                t_c = log_t if allsel else log_t[sel]
                ch.count += int(t_c.size)
                lo, hi = int(t_c.min()), int(t_c.max())
                ch.first_ns = lo if ch.first_ns is None else min(ch.first_ns, lo)
                ch.last_ns = hi if ch.last_ns is None else max(ch.last_ns, hi)
                if ch.keep is None:
                    ch.keep = self.keep(ch.topic, ch.schema_name, ch.encoding)
                if not ch.keep:
                    continue
                r_c = rows if allsel else rows[sel]
                k_c = keys if allsel else keys[sel]
                if ch.is_joint_state_cdr:
                    _match_joint_states(ch, r_c, k_c, t_c)
                else:
                    for i in range(r_c.shape[0]):
                        ch.raw.append((int(k_c[i]), int(t_c[i]), bytes(r_c[i, MSG_HEADER:])))


def _run_length(arr: U8, p: int, stride: int, kmax: int) -> int:
    """How many consecutive records from p share the opcode and length of the one at p."""
    length = int(np.ndarray((1,), dtype="<u8", buffer=arr, offset=p + 1)[0])
    k = 0
    window = 64
    while k < kmax:
        n = min(window, kmax - k)
        base = p + k * stride
        ops = np.ndarray((n,), dtype=np.uint8, buffer=arr, offset=base, strides=(stride,))
        lens = np.ndarray((n,), dtype="<u8", buffer=arr, offset=base + 1, strides=(stride,))
        ok = (ops == OP_MESSAGE) & (lens == length)
        if not ok.all():
            return k + int(np.argmin(ok))
        k += n
        window *= 8
    return k


def scan(path: str, keep: Callable[[str, str, str], bool]) -> FastScan:
    """Scan an MCAP file, keeping messages of channels where keep(topic, type, encoding).

    Raises:
        Fallback: the exact reader should do it (damaged file, unusual records).
    """
    import mmap

    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < 16:
            raise Fallback("too short")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:  # read-only mapping
            buf = memoryview(mm)
            try:
                if buf[:8] != MAGIC:
                    raise Fallback("no magic")
                sc = _Scanner(keep)
                ended = not sc.records(buf, 8, size - 8)
                if not ended and buf[size - 8 :] != MAGIC:
                    raise Fallback("no footer")
            finally:
                buf.release()
    return FastScan(sc.channels, sc.metadata)
