"""sensor_msgs/JointState <-> numpy, by joint *name*: publishers may order, add or drop joints freely.

Layout
    :meth:`JointStateAdapter.to_array` returns ``len(fields) * len(names)`` float32 values, field
    by field: with ``names=("left", "right")`` and ``fields=("position", "velocity")`` it is
    ``[pos_left, pos_right, vel_left, vel_right]``. Joints the message carries beyond ``names`` are
    ignored. :meth:`JointStateAdapter.from_array` is the inverse.

Validation
    JointState says its arrays have the length of ``name`` or are empty (field not provided). A
    requested field that is empty, or any length other than ``len(name)``, is ``"size"``; configured
    joints missing from the message, or a message naming a joint twice, is ``"layout"`` (naming them);
    NaN/inf is ``"nan"``.

Speed
    The name -> index lookup is cached for the last name list seen (publishers keep their order),
    and the float64 arrays are read with ``np.frombuffer``.
"""

from __future__ import annotations

import array
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from msg_adapters.arrays import number_view, numeric_array, require_finite
from msg_adapters.errors import MessageRejected, require_type
from msg_adapters.odometry import check_fields

#: The per-joint arrays of a JointState message.
FIELDS = ("position", "velocity", "effort")


class JointStateAdapter:
    """Picks ``fields`` of the joints ``names`` (in that order) from JointState messages."""

    msg_type = JointState

    def __init__(self, names: Sequence[str], fields: Sequence[str] = ("position", "velocity")) -> None:
        if isinstance(names, str) or not isinstance(names, Sequence) or not names:
            raise ValueError(f"joint names must be a non-empty list of strings, got {names!r}")
        if not all(isinstance(name, str) and name for name in names):
            raise ValueError(f"joint names must be non-empty strings, got {list(names)}")
        if len(set(names)) != len(names):
            raise ValueError(f"joint names repeat: {list(names)}")
        self.names = tuple(names)
        self.fields = check_fields(fields, FIELDS, "JointState")
        self._cached_order: tuple[str, ...] | None = None
        self._cached_index = np.empty(0, dtype=np.intp)

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return len(self.names) * len(self.fields)

    def to_array(self, msg: JointState) -> np.ndarray:
        """The configured fields of the configured joints as float32 (layout and rejections: module docstring)."""
        require_type(msg, JointState)
        index = self._index(tuple(msg.name))
        out = np.empty((len(self.fields), len(self.names)), dtype=np.float32)
        for row, field in enumerate(self.fields):
            data = number_view(getattr(msg, field), "d", f"JointState.{field}")
            if len(data) != len(msg.name):
                what = "empty (not provided)" if len(data) == 0 else f"{len(data)} long"
                raise MessageRejected("size", f"JointState.{field} is {what}, but {len(msg.name)} joints are named")
            out[row] = data[index]
        require_finite(out, "JointState")
        return out.reshape(-1)

    def from_array(self, values: npt.ArrayLike, header: Header | None = None) -> JointState:
        """A JointState with the configured joints and fields (others empty), inverse of :meth:`to_array`.

        Rejects a length other than :attr:`size` (``"size"``) and NaN/inf (``"nan"``).
        """
        if header is not None and not isinstance(header, Header):
            raise MessageRejected("type", f"header must be a std_msgs/Header, got {type(header).__name__}")
        flat = numeric_array(values).astype(np.float64).reshape(-1)
        if flat.size != self.size:
            raise MessageRejected("size", f"expected {self.size} values, got {flat.size}")
        require_finite(flat, "joint values")
        msg = JointState(header=Header() if header is None else header, name=list(self.names))
        for row, field in enumerate(self.fields):
            setattr(msg, field, array.array("d", flat[row * len(self.names) : (row + 1) * len(self.names)].tobytes()))
        return msg

    def _index(self, order: tuple[str, ...]) -> np.ndarray:
        if order == self._cached_order:
            return self._cached_index
        if len(set(order)) != len(order):
            repeated = sorted({name for name in order if order.count(name) > 1})
            raise MessageRejected("layout", f"JointState names joint(s) {repeated} more than once")
        position = {name: i for i, name in enumerate(order)}
        missing = [name for name in self.names if name not in position]
        if missing:
            raise MessageRejected("layout", f"JointState lacks joint(s) {missing} (it has {list(order)})")
        self._cached_index = np.array([position[name] for name in self.names], dtype=np.intp)
        self._cached_order = order
        return self._cached_index
