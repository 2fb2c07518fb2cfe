"""Message decoders built from a channel's embedded definition: rosbags' first, mcap_ros2 /
mcap_ros1's as the fallback. The MCAP reader decodes with them, and the fast path checks its
template layouts against the same decoders (one module, so neither imports the other).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from collide.io.damage import rosbags_types_errors


class Definition(Protocol):
    """What a decoder is built from: a channel's schema (collide.io.fastpath.ChannelScan has it)."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes


def make_decoder(enc: str, ch: Definition, schema: Any) -> Callable[[bytes], Any] | None:
    """rosbags' decoder, with mcap_ros2 / mcap_ros1's as the fallback (their parsers print on bad
    schemas: muted). mcap_ros2 refuses upper-case field names (Franka's tau_J, O_T_EE), which
    ROS 1 allows and rosbags parses: there rosbags alone decodes, and the refusal is raised only
    when rosbags cannot parse the definition either."""
    fast = rosbags_decoder(enc, ch)
    exact: Callable[[bytes], Any] | None = None
    try:
        if enc == "cdr" and ch.schema_encoding == "ros2msg":
            from mcap_ros2.decoder import DecoderFactory as Ros2Factory

            exact = Ros2Factory().decoder_for(enc, schema)
        elif enc == "ros1" and ch.schema_encoding == "ros1msg":
            from mcap_ros1.decoder import DecoderFactory as Ros1Factory

            exact = Ros1Factory().decoder_for(enc, schema)
    except Exception:  # mcap_ros2 raises NameError, ValueError, ...: rosbags decides (re-raised without it)
        if fast is None:
            raise
        return fast
    if fast is None or exact is None:
        return exact

    def decode(data: bytes) -> Any:
        try:
            return fast(data)
        except rosbags_types_errors():  # rosbags is stricter (e.g. a 0-length empty string): ask mcap's decoder
            return exact(data)

    return decode


def rosbags_decoder(enc: str, ch: Definition) -> Callable[[bytes], Any] | None:
    """rosbags' deserializer for the embedded definition (2-3x faster than mcap_ros2/ros1),
    None when rosbags cannot parse the definition (mcap's decoders are tried then)."""
    if (enc, ch.schema_encoding) not in (("cdr", "ros2msg"), ("ros1", "ros1msg")):
        return None
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    parts = ch.schema_name.split("/")
    if len(parts) == 2:
        typename = f"{parts[0]}/msg/{parts[1]}"
    elif len(parts) == 3:
        typename = ch.schema_name
    else:
        return None
    try:
        ts = get_typestore(Stores.EMPTY)
        ts.register(get_types_from_msg(ch.schema_data.decode("utf-8"), typename))
        if typename not in ts.types:
            return None
    except rosbags_types_errors():  # rosbags refuses the text: let mcap's own parsers decide
        return None
    if enc == "cdr":
        return lambda data: ts.deserialize_cdr(data, typename)
    return lambda data: ts.deserialize_ros1(data, typename)


__all__ = ["Definition", "make_decoder", "rosbags_decoder"]
