"""Serialized messages (CDR bytes, as a ``raw=True`` subscription hands them) -> messages the adapters read.

Why: a typed subscription makes rclpy build its Python message from the bytes through every generated
setter. After an idle gap that costs 0.55 ms for an Odometry and 0.35 ms for a 360-beam LaserScan on
these machines; rosbags' generated deserializer builds its own dataclasses of the same fields in 0.20
and 0.17 ms, number arrays as numpy views of the bytes (BENCHMARKS, "A raw state path"). The shield
takes its state this way, because every state message queued ahead of a command delays that
command's reply by its decode.

A decoded message is rosbags' dataclass of the ROS type: the same field names as rclpy's class, with
1-D numpy arrays where rclpy has ``array.array``. The adapters accept both
(:func:`msg_adapters.errors.is_message_of`, :func:`msg_adapters.arrays.number_view`) and give the same
arrays and the same rejections for the same message.
"""

from __future__ import annotations

import functools
from typing import Any

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from msg_adapters.errors import MessageRejected, ros_type_name

#: CDR encapsulation headers rosbags decodes: plain CDR, big- and little-endian.
_ENCAPSULATIONS = {b"\x00\x00": False, b"\x00\x01": True}


@functools.cache
def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions (built once: it parses every definition)."""
    return get_typestore(Stores.ROS2_JAZZY)


def prepare(msg_type: type) -> None:
    """Build the typestore and ``msg_type``'s generated deserializer now: the first :func:`decode` of a type
    otherwise pays both (~120 ms for the typestore, 10-20 ms per type on these machines)."""
    jazzy_typestore().get_msgdef(ros_type_name(msg_type))


def decode(raw: Any, msg_type: type) -> Any:
    """``raw`` CDR bytes as a message of ``msg_type`` (rosbags' dataclass); bytes that do not decode are ``"layout"``.

    Bytes after the message are ignored, as rclpy's own ``deserialize_message`` ignores them:
    ``serialize_message`` sizes its buffer by an estimate (a JointState comes out 8 bytes longer than
    the message), and rosbags' ``deserialize_cdr`` refuses such bytes.
    """
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise MessageRejected("type", f"expected serialized bytes, got {type(raw).__name__}")
    name = ros_type_name(msg_type)
    little_endian = _ENCAPSULATIONS.get(bytes(raw[:2]))
    if little_endian is None or len(raw) < 4:
        raise MessageRejected("layout", f"not a CDR-encapsulated {name} ({len(raw)} bytes)")
    store = jazzy_typestore()
    msgdef = store.get_msgdef(name)
    deserialize = msgdef.deserialize_cdr_le if little_endian else msgdef.deserialize_cdr_be
    try:
        message, _ = deserialize(bytes(raw[4:]), 0, msgdef.cls, store)
    except Exception as err:  # truncated or corrupt bytes: struct, Unicode, index or value errors
        raise MessageRejected("layout", f"bytes are not a valid {name}: {err}") from None
    return message
