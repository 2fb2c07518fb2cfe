"""ROS 1 .bag files and rosbag2 folders (sqlite3 or mcap storage), through rosbags' AnyReader.

Custom message types (franka_msgs, iiwa_msgs, ...) are decoded from the definitions the bag
embeds; a rosbag2 bag without embedded definitions falls back to the standard ROS 2 types.
"""

from __future__ import annotations

import contextlib
from collections.abc import Generator, Sequence
from pathlib import Path
from typing import Any

from collide import spill
from collide.errors import LogReadError
from collide.io import messages
from collide.io.damage import bag_errors
from collide.io.messages import Series, extract_blocks, read_per_topic, restamp
from collide.io.paths import MessagePath
from collide.io.source import TopicInfo, describe


def _ros1_name(msgtype: str) -> str:
    """rosbags names ROS 1 types pkg/msg/Name; show them as the bag does (pkg/Name)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 and parts[1] == "msg" else msgtype


class BagSource:
    """A ROS 1 bag or a rosbag2 folder, opened read-only."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.metadata: dict[str, dict[str, str]] = {}
        self.warnings: list[str] = []
        p = Path(path)
        self.is_ros1 = p.is_file()
        self.format = "bag" if self.is_ros1 else "rosbag2"
        if self.is_ros1 and p.stat().st_size == 0:
            raise LogReadError(f"{path}: empty file (0 bytes), expected a ROS 1 bag; re-record or re-copy it")
        self._topics: dict[str, TopicInfo] | None = None
        self._cache: dict[str, list[tuple[int, Any]]] = {}

    def _repair_hint(self) -> str:
        if self.is_ros1:
            return "re-copy it (`rosbag reindex` may repair a ROS 1 bag)"
        return "re-copy the folder (`ros2 bag reindex` rebuilds a rosbag2 folder's metadata.yaml)"

    def _reader(self) -> Any:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([Path(self.path)], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except bag_errors() as err:
            fix = self._repair_hint()
            raise LogReadError(
                f"{self.path}: cannot open the {'ROS 1 bag' if self.is_ros1 else 'rosbag2 folder'} "
                f"({describe(err)}); it is damaged or incomplete: {fix}"
            ) from None
        return reader

    def topics(self) -> dict[str, TopicInfo]:
        if self._topics is None:
            reader = self._reader()
            try:
                out: dict[str, TopicInfo] = {}
                for c in reader.connections:
                    count = int(getattr(c, "msgcount", 0) or 0)
                    typ = _ros1_name(c.msgtype) if self.is_ros1 else c.msgtype
                    prev = out.get(c.topic)
                    out[c.topic] = TopicInfo(
                        c.topic,
                        typ,
                        "ros1" if self.is_ros1 else "cdr",
                        count + (prev.count if prev else 0),
                        None,
                        None,
                    )
                # first/last stamps per topic: one pass without deserializing
                firsts: dict[str, int] = {}
                lasts: dict[str, int] = {}
                for conn, t, _ in reader.messages():
                    firsts.setdefault(conn.topic, t)
                    lasts[conn.topic] = max(t, lasts.get(conn.topic, t))
                for name, ti in out.items():
                    out[name] = TopicInfo(ti.name, ti.type, ti.encoding, ti.count, firsts.get(name), lasts.get(name))
            except LogReadError:
                raise
            except bag_errors() as err:
                raise LogReadError(
                    f"{self.path}: cannot read the bag's messages ({describe(err)}); "
                    f"it is damaged: {self._repair_hint()}"
                ) from None
            finally:
                reader.close()
            self._topics = out
        return self._topics

    def _decoded(self, topic: str) -> Generator[tuple[int, Any], None, None]:
        """(log_time_ns, decoded message) of one topic in file order, one at a time; the reader
        is closed when the generator ends or is closed, and a bag's error is a LogReadError."""
        reader = self._reader()
        try:
            conns = [c for c in reader.connections if c.topic == topic]
            for conn, t, raw in reader.messages(connections=conns):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except bag_errors() as err:
                    raise LogReadError(
                        f"{self.path}: a message on '{topic}' ({conn.msgtype}) does not decode "
                        f"({describe(err)}); the bag is damaged or its definition is missing"
                    ) from None
                yield t, msg
        except LogReadError:
            raise
        except bag_errors() as err:
            raise LogReadError(f"{self.path}: cannot read '{topic}' ({describe(err)}); the bag is damaged") from None
        finally:
            reader.close()

    def read_raw(self, topic: str) -> list[tuple[int, Any]]:
        """(log_time_ns, decoded message) of one topic, in file order."""
        if topic not in self._cache:
            self._cache[topic] = list(self._decoded(topic))
        return self._cache[topic]

    def batches(self, topic: str, time_source: str) -> Generator[list[tuple[int, Any]], None, None]:
        """(stamp_ns, decoded message) of one topic in file order, MESSAGE_BLOCK messages at a time.

        Only one block is decoded at a time (a long bag's decoded messages are ~1 kB each), so a
        read's memory is that of one block plus the extracted rows (collide.spill.Rows).
        """
        if topic in self._cache:
            msgs = restamp(self.path, topic, self._cache[topic], time_source)
            yield from (msgs[a:b] for a, b in spill.blocks(len(msgs), messages.MESSAGE_BLOCK))
            return
        with contextlib.closing(self._decoded(topic)) as decoded:  # the reader closes when the caller stops early
            block: list[tuple[int, Any]] = []
            for item in decoded:
                block.append(item)
                if len(block) >= messages.MESSAGE_BLOCK:
                    yield restamp(self.path, topic, block, time_source)
                    block = []
            if block:
                yield restamp(self.path, topic, block, time_source)

    def read(self, paths: Sequence[MessagePath], time_source: str) -> list[Series]:
        def read_topic(topic: str, tpaths: list[MessagePath]) -> list[Series]:
            with contextlib.closing(self.batches(topic, time_source)) as blocks:
                return extract_blocks(self.path, topic, tpaths, blocks)

        return read_per_topic(paths, read_topic)
