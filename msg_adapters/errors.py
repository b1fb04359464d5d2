"""The one exception every adapter raises for input it refuses, and the checks shared by adapters.

Nodes catch :class:`MessageRejected` around a conversion, count it under ``kind`` and drop the
message; anything else escaping an adapter is a bug in the adapter, not in the sender.
"""

from __future__ import annotations

#: Stable categories for :attr:`MessageRejected.kind`; nodes may count rejections by these names.
KINDS = frozenset(
    {
        "type",  # not the message class (or Python type) the adapter expects
        "dtype",  # element type wrong, or a value that does not fit the declared type
        "size",  # shape, length, step or count differs from what is expected
        "layout",  # a message's own metadata (dims, strides, labels) is inconsistent
        "encoding",  # an image encoding this package does not read or that contradicts the data
        "nan",  # NaN or infinity where only finite numbers are allowed
        "range",  # a number outside its allowed interval (actions, events, integer casts)
        "fingerprint",  # a parameter snapshot for a different architecture
    }
)


class MessageRejected(ValueError):
    """A message, or a value about to become one, failed validation.

    ``kind`` is one of :data:`KINDS` (short and stable, for counters and tests); ``message`` is the
    human-readable reason, also returned by ``str(error)``.
    """

    def __init__(self, kind: str, message: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown MessageRejected kind {kind!r}; expected one of {sorted(KINDS)}")
        super().__init__(message)
        self.kind = kind
        self.message = message

    def __repr__(self) -> str:
        return f"MessageRejected(kind={self.kind!r}, message={self.message!r})"


def ros_type_name(msg_type: type) -> str:
    """``pkg/msg/Name`` of a generated rclpy message class, or of rosbags' dataclass for that type."""
    decoded = getattr(msg_type, "__msgtype__", None)  # rosbags' classes carry their ROS name
    if decoded is not None:
        return decoded
    return f"{msg_type.__module__.partition('.')[0]}/msg/{msg_type.__name__}"


def is_message_of(msg: object, *expected: type) -> bool:
    """``msg`` is an instance of one of ``expected``, or :mod:`msg_adapters.serialized` decoded it as one.

    The adapters read both alike: a decoded message has the generated class's field names, with numpy
    arrays where rclpy has ``array.array`` (:func:`msg_adapters.arrays.number_view`).
    """
    if isinstance(msg, expected):
        return True
    decoded = getattr(type(msg), "__msgtype__", None)
    return decoded is not None and any(decoded == ros_type_name(cls) for cls in expected)


def require_type(msg: object, *expected: type) -> None:
    """Reject ``msg`` unless :func:`is_message_of` one of ``expected`` (kind ``"type"``)."""
    if not is_message_of(msg, *expected):
        names = " or ".join(cls.__name__ for cls in expected)
        raise MessageRejected("type", f"expected {names}, got {type(msg).__name__}")
