"""What a rosbag2 holds, read without converting a message: topics, raw messages, stamps.

A bag's messages stay the raw CDR bytes it stores; the header stamp is read from (and
:func:`restamp` writes into) the bytes right after the 4-byte encapsulation header, which is
where every message whose first field is a ``std_msgs/Header`` keeps it.
"""

from dataclasses import dataclass
import importlib
from pathlib import Path
import struct
from typing import Iterable

from sparse_enhance.errors import DataError

NS_PER_S = 1_000_000_000
LATCHED_TOPICS = ('/tf_static',)  # played latched even where the bag stores no QoS


def rclpy_message_class(msgtype: str) -> 'type | None':
    """Return the rclpy class of 'pkg/msg/Name', or None when it cannot be imported."""
    try:
        pkg, _, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        return None


def header_stamp_ns(raw: bytes) -> int:
    """Read the header stamp of a CDR-serialised message whose first field is a std_msgs/Header.

    Args:
        raw: The serialised message, with its 4-byte CDR encapsulation header.

    Returns:
        The stamp in int nanoseconds.

    Raises:
        DataError: If the buffer is too short or not CDR.
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise DataError('<message>', 'not a CDR-serialised message with a header')
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * NS_PER_S + nanosec


def restamp(raw: bytes, stamp_ns: int) -> bytes:
    """Return a copy of a CDR-serialised message with another header stamp.

    Args:
        raw: The serialised message (first field a std_msgs/Header), with its 4-byte CDR
            encapsulation header.
        stamp_ns: The new stamp, int nanoseconds (>= 0).

    Returns:
        The message bytes with the stamp replaced; every other byte unchanged.

    Raises:
        DataError: If the buffer is too short or not CDR.
    """
    header_stamp_ns(raw)
    out = bytearray(raw)
    struct.pack_into('<iI' if raw[1] == 1 else '>iI', out, 4, *divmod(int(stamp_ns), NS_PER_S))
    return bytes(out)


@dataclass
class BagTopicInfo:
    """A topic of a bag: name, type, count, durability, whether messages start with a Header."""

    name: str
    msgtype: str
    count: int
    latched: bool
    has_header: bool


def bag_topics(path: 'Path | str') -> dict[str, BagTopicInfo]:
    """List the topics of a bag.

    A topic is latched when the bag offers it transient-local, or when the bag stores no QoS
    for it and it is one of ``LATCHED_TOPICS``.

    Args:
        path: Bag folder (MCAP or sqlite3) or a bare ``.mcap`` file.

    Returns:
        Topic name -> BagTopicInfo.

    Raises:
        DataError: The bag cannot be read.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        with AnyReader([Path(path)], default_typestore=store) as reader:
            out = {}
            for c in reader.connections:
                qos = getattr(c.ext, 'offered_qos_profiles', []) or []
                # A bag without stored QoS (a bare .mcap of kitti2mcap) still latches
                # /tf_static: tf2 subscribes to it transient-local.
                latched = any('transient_local' in str(getattr(q, 'durability', '')).lower()
                              for q in qos) or (not qos and c.topic in LATCHED_TOPICS)
                fields = reader.typestore.fielddefs.get(c.msgtype, ((), ()))[1]
                has_header = bool(fields) and fields[0][0] == 'header'
                prev = out.get(c.topic)
                count = c.msgcount + (prev.count if prev else 0)
                out[c.topic] = BagTopicInfo(c.topic, c.msgtype, count, latched, has_header)
            return out
    except (AnyReaderError, OSError) as exc:
        raise DataError(path, f'cannot read bag: {exc}') from None


def iter_raw(path: 'Path | str', topics: Iterable[str], start_ns: int = 0) -> Iterable:
    """Yield (topic, msgtype, bag_time_ns, raw CDR bytes) in record order from start_ns on."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import get_typestore, Stores
    wanted = set(topics)
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
            conns = [c for c in r.connections if c.topic in wanted]
            for conn, stamp, raw in r.messages(connections=conns, start=start_ns or None):
                yield conn.topic, conn.msgtype, int(stamp), bytes(raw)
    except (AnyReaderError, OSError) as exc:
        raise DataError(path, f'cannot read bag: {exc}') from None
