"""What the third-party readers raise on a damaged log, in one place.

The readers catch these types (and raise a one-line LogReadError naming the damage) instead of
``Exception``, so that a bug in collide's own code (an AttributeError, a TypeError) surfaces as
itself, not as "the file is damaged". The lists were measured by mutating real MCAP files, ROS 1
bags and rosbag2 folders (sqlite3 and mcap storage) written by mcap, mcap_ros2 and rosbags:
tests/test_fuzz_io.py holds the MCAP property test.

Built lazily (importing rosbags costs ~0.25 s, which a run on MCAP files does not pay).
"""

from __future__ import annotations

import functools
import struct

ErrorTypes = tuple[type[Exception], ...]

# Python's own, raised by the parsers on short or garbled bytes: struct.error (a record shorter
# than its length field), ValueError (bad UTF-8, mcap's CRCValidationError, a JSON payload),
# OverflowError, EOFError and MemoryError (a garbled length: mcap allocates what it says),
# KeyError / IndexError / AssertionError (rosbags' lookups and consistency checks on a garbled
# bag), OSError (reading the file, a bz2 stream)
BUILTIN: ErrorTypes = (
    struct.error,
    ValueError,
    OverflowError,
    EOFError,
    MemoryError,
    KeyError,
    IndexError,
    AssertionError,
    OSError,
)


@functools.cache
def mcap_errors() -> ErrorTypes:
    """Record parsing and decompression (mcap's StreamReader, zstandard, lz4)."""
    import zstandard
    from mcap.exceptions import McapError

    # lz4.frame raises a plain RuntimeError on a corrupt frame
    return (*BUILTIN, McapError, zstandard.ZstdError, RuntimeError)


@functools.cache
def bag_errors() -> ErrorTypes:
    """rosbags' readers: AnyReader, ROS 1 bags, rosbag2 (sqlite3 through apsw, mcap), its serde."""
    import apsw
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Bag1Error
    from rosbags.rosbag2 import ReaderError as Bag2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    # TypeError / AttributeError: a garbled metadata.yaml (a field of the wrong YAML type, e.g. a
    # number where rosbags expects a mapping) or an odd connection record (tools/fuzz.py found both)
    return (*mcap_errors(), AnyReaderError, Bag1Error, Bag2Error, SerdeError, TypesysError, apsw.Error, TypeError,
            AttributeError)  # fmt: skip


@functools.cache
def rosbags_types_errors() -> ErrorTypes:
    """rosbags' definition parser (get_types_from_msg, Typestore.register) and its deserializers."""
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (*BUILTIN, TypesysError, SerdeError)  # ValueError: a definition that is not UTF-8


__all__ = ["BUILTIN", "bag_errors", "mcap_errors", "rosbags_types_errors"]
