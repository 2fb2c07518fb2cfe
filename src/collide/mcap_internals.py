"""The one module that uses private parts of mcap and mcap_ros2 (issue 12, item 8).

Each has no public counterpart in mcap 1.x / mcap-ros2-support 0.5-0.6:

- ros2_encoder: mcap_ros2's CDR encoder for a message definition (mcap_ros2._dynamic.
  serialize_dynamic, what its own Writer.write_message calls). The public API encodes only
  inside Writer.write_message, one message at a time; collide.export_mcap encodes its channels
  itself and writes them with mcap's public Writer.
- raw_writer: the mcap Writer inside mcap_ros2's Writer (its ``_writer``), for a JSON channel
  beside the CDR ones in a simulated log: mcap_ros2's Writer has no public way to add one.
- parse_record: mcap's parser of one record body (``Record.read`` on a
  ``mcap.data_stream.ReadDataStream``), and how many bytes it read; the fast path checks with it
  that records it does not parse itself parse as the exact reader will parse them.

tests/test_mcap_internals.py fails, naming this module, when a release of mcap or mcap_ros2
moves or changes any of them.
"""

from __future__ import annotations

from collections.abc import Callable
from io import BytesIO
from typing import Any


def ros2_encoder(datatype: str, definition: str) -> Callable[[Any], bytes]:
    """The CDR encoder of datatype (a dict or object -> message bytes) from its full definition."""
    from mcap_ros2._dynamic import serialize_dynamic

    encoder: Callable[[Any], bytes] = serialize_dynamic(datatype, definition)[datatype]
    return encoder


def raw_writer(ros2_writer: Any) -> Any:
    """The mcap.writer.Writer that an mcap_ros2.writer.Writer writes through."""
    return ros2_writer._writer


def parse_record(record_class: Any, data: bytes) -> tuple[Any, int]:
    """(record, bytes read) of one record body parsed by mcap's record_class (mcap.records.*).

    Raises:
        whatever mcap raises on a malformed body (struct.error, UnicodeDecodeError, ...).
    """
    from mcap.data_stream import ReadDataStream

    stream = ReadDataStream(BytesIO(data))
    record = record_class.read(stream)
    return record, int(stream.count)


__all__ = ["parse_record", "raw_writer", "ros2_encoder"]
