"""Message decoders for MCAP channels, chosen per channel from its message and schema encodings.

- ``cdr`` with a non-empty ``ros2msg`` schema: ``mcap-ros2-support``'s dynamic decoder (custom
  messages defined in the embedded schema included); when it cannot parse the schema, the
  ``rosbags`` typestore parses the same text;
- ``cdr`` with an empty schema, or an ``ros2idl`` schema: the ``rosbags`` typestore (its ROS 2
  Humble types for an empty schema; the IDL's own types otherwise);
- ``json``: ``json.loads`` (Foxglove JSON images carry their data as base64).

Decoded messages are attribute objects (ROS) or dicts (JSON); :func:`field` reads a dotted path
from either.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable
from typing import Any

from mcap.records import Channel, Schema

Decoder = Callable[[bytes | memoryview], Any]


class Unsupported(Exception):
    """No decoder for a channel; the message says why."""


def field(msg: Any, path: str, default: Any = None) -> Any:
    """``msg.a.b`` / ``msg["a"]["b"]`` for ``path = "a.b"``; ``default`` when a part is missing."""
    cur = msg
    for part in path.split("."):
        if isinstance(cur, dict):
            if part not in cur:
                return default
            cur = cur[part]
        else:
            if not hasattr(cur, part):
                return default
            cur = getattr(cur, part)
    return cur


def stamp_ns(stamp: Any) -> int | None:
    """Nanoseconds of a ROS ``Time`` (sec, nanosec) or a Foxglove JSON timestamp (sec, nsec)."""
    if stamp is None:
        return None
    if isinstance(stamp, (int, float)) and not isinstance(stamp, bool):
        return int(stamp)
    sec = field(stamp, "sec")
    nsec = field(stamp, "nanosec", field(stamp, "nsec"))
    if sec is None or nsec is None:
        return None
    return int(sec) * 1_000_000_000 + int(nsec)


def cdr_leading_stamp(data: bytes | memoryview) -> int | None:
    """The time a CDR message starts with (a ``std_msgs/Header`` or a ``builtin_interfaces/Time``),
    read without decoding the rest: the cheap way to time image messages."""
    if len(data) < 12:
        return None
    endian = "<" if data[1] == 1 else ">"
    sec, nsec = struct.unpack_from(endian + "iI", data, 4)
    return sec * 1_000_000_000 + nsec


_STD_STORE: Any = None


def _std_store() -> Any:
    global _STD_STORE
    if _STD_STORE is None:
        from rosbags.typesys import Stores, get_typestore

        _STD_STORE = get_typestore(Stores.ROS2_HUMBLE)
    return _STD_STORE


def _rosbags_decoder(schema: Schema) -> Decoder:
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    if not schema.data:
        store = _std_store()
        if schema.name not in store.types:
            raise Unsupported(f"empty schema and {schema.name!r} is not a standard ROS 2 message")
    else:
        store = get_typestore(Stores.EMPTY)
        text = schema.data.decode()
        if schema.encoding == "ros2idl":
            types = get_types_from_idl(text)
        else:
            types = {}
            # a ros2msg schema: the main definition, then "=== MSG: pkg/Name" sections
            parts = text.split("\n" + "=" * 80 + "\n")
            types.update(get_types_from_msg(parts[0], schema.name))
            for part in parts[1:]:
                head, _, body = part.partition("\n")
                name = head.removeprefix("MSG: ").strip()
                if "/msg/" not in name and name.count("/") == 1:
                    name = name.replace("/", "/msg/")
                types.update(get_types_from_msg(body, name))
        store.register(types)
        if schema.name not in store.types:
            raise Unsupported(f"the schema does not define {schema.name!r}")
    name = schema.name

    def decode(data: bytes | memoryview) -> Any:
        return store.deserialize_cdr(bytes(data), name)

    return decode


def decoder_for(channel: Channel, schema: Schema | None) -> Decoder:
    """The decoder of a channel, or :class:`Unsupported`."""
    enc = channel.message_encoding
    if enc == "json":
        return lambda data: json.loads(bytes(data))
    if enc != "cdr":
        raise Unsupported(f"message encoding {enc!r} (read: cdr, json)")
    if schema is None:
        raise Unsupported("a cdr channel without a schema")
    if schema.encoding == "ros2msg" and schema.data:
        from mcap_ros2._dynamic import generate_dynamic

        try:
            types = generate_dynamic(schema.name, schema.data.decode())  # type: ignore[no-untyped-call]
            dec = types[schema.name]
            return lambda data: dec(bytes(data))
        except Exception:  # mcap-ros2-support cannot parse every schema: fall back to rosbags
            pass
    if schema.encoding in ("ros2msg", "ros2idl", ""):
        try:
            return _rosbags_decoder(schema)
        except Unsupported:
            raise
        except Exception as e:
            raise Unsupported(f"schema {schema.name!r} cannot be parsed: {e}".splitlines()[0]) from e
    raise Unsupported(f"schema encoding {schema.encoding!r}")


_POSE_LEADS = {"odometry": 1, "pose_stamped": 0, "pose_with_covariance": 0}
"""Strings between the header and the pose: Odometry has child_frame_id."""


def cdr_pose(kind: str, data: bytes | memoryview) -> tuple[int, tuple[float, float, float, float]] | None:
    """(header stamp, ROS (x, y, z, yaw)) of a little-endian CDR Odometry / PoseStamped /
    PoseWithCovarianceStamped, read in place (decoding the covariances costs ~100x more); None
    when the message is not laid out as expected (the caller decodes it fully)."""

    strings = _POSE_LEADS.get(kind)
    if strings is None or len(data) < 12 or data[0] != 0 or data[1] != 1:
        return None
    try:
        sec, nsec, n = struct.unpack_from("<iII", data, 4)
        pos = 16 + n  # after frame_id (offsets from the message start; CDR aligns from byte 4)
        for _ in range(strings):
            pos += (-(pos - 4)) % 4
            (n,) = struct.unpack_from("<I", data, pos)
            pos += 4 + n
        pos += (-(pos - 4)) % 8
        x, y, z, qx, qy, qz, qw = struct.unpack_from("<7d", data, pos)
    except struct.error:
        return None
    if not all(math.isfinite(v) for v in (x, y, z, qx, qy, qz, qw)):
        return None
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return sec * 1_000_000_000 + nsec, (x, y, z, yaw)
