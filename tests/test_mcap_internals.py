"""The private parts of mcap / mcap_ros2 that collide.mcap_internals owns still do their job.

When one of these fails after an upgrade of mcap or mcap-ros2-support, the dependency moved a
private API: fix collide/mcap_internals.py (the only module that uses them), or pin the version.
"""

from __future__ import annotations

import io
import struct

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Header
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from collide.mcap_internals import parse_record, raw_writer, ros2_encoder
from collide.sim.writer import JOINT_STATE, JOINT_STATE_DEFINITION

MOVED = "mcap / mcap_ros2 changed a private API that collide/mcap_internals.py uses"


def test_ros2_encoder_writes_what_mcap_ros2_decodes_and_its_writer_writes():
    msg = {
        "header": {"stamp": {"sec": 3, "nanosec": 25}, "frame_id": "base"},
        "name": ["a", "b"],
        "position": [0.5, -1.0],
        "velocity": [0.0, 2.0],
        "effort": [1.5, 3.0],
    }
    data = ros2_encoder(JOINT_STATE, JOINT_STATE_DEFINITION)(msg)
    assert isinstance(data, bytes), MOVED
    # the same bytes as mcap_ros2's public Writer.write_message puts in a file
    buf = io.BytesIO()
    w = Ros2Writer(buf)
    w.write_message("/js", w.register_msgdef(JOINT_STATE, JOINT_STATE_DEFINITION), msg, log_time=1, publish_time=1)
    w.finish()
    buf.seek(0)
    (schema, _, written), *_ = ((s, c, m) for s, c, m in make_reader(buf).iter_messages())
    assert written.data == data, MOVED
    decoded = DecoderFactory().decoder_for("cdr", schema)(data)
    assert list(decoded.name) == ["a", "b"] and list(decoded.effort) == [1.5, 3.0], MOVED
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (3, 25), MOVED


def test_raw_writer_is_the_mcap_writer_under_mcap_ros2s():
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Ros2Writer(buf)
    raw = raw_writer(w)
    assert isinstance(raw, Writer), MOVED
    channel = raw.register_channel(topic="/j", message_encoding="json", schema_id=0)
    raw.add_message(channel_id=channel, log_time=5, publish_time=5, data=b"{}")
    w.finish()
    buf.seek(0)
    (_, ch, m), *_ = list(make_reader(buf).iter_messages())
    assert (ch.topic, ch.message_encoding, m.log_time, m.data) == ("/j", "json", 5, b"{}"), MOVED


def test_parse_record_reads_one_body_and_says_how_much():
    body = struct.pack("<I", 4) + b"ros2" + struct.pack("<I", 7) + b"collide"
    record, count = parse_record(Header, body + b"trailing bytes")
    assert (record.profile, record.library) == ("ros2", "collide"), MOVED
    assert count == len(body), MOVED
    with pytest.raises(EndOfFile):  # a body cut short
        parse_record(Header, body[:6])
