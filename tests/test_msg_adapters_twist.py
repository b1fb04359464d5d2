"""msg_adapters.twist: discrete actions -> cmd_vel through a configured table, and the robot's side."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import MessageRejected
from msg_adapters.twist import TwistTable, from_msg, safe_command


def test_table_maps_indices_to_planar_commands() -> None:
    table = TwistTable.from_json("[[0.25, 0.0], [0.1, 1.5], [0, -1]]")
    assert table.num_actions == 3
    msg = deserialize_message(serialize_message(table.to_msg(np.int64(1))), Twist)
    assert (msg.linear.x, msg.angular.z) == (0.1, 1.5)
    assert (msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y) == (0.0, 0.0, 0.0, 0.0)
    assert from_msg(msg) == (0.1, 1.5)
    assert from_msg(safe_command()) == (0.0, 0.0)


@pytest.mark.parametrize(("index", "kind"), [(3, "range"), (-1, "range"), (1.0, "dtype"), (True, "dtype")])
def test_bad_indices_are_rejected(index: object, kind: str) -> None:
    with pytest.raises(MessageRejected) as caught:
        TwistTable([[0.1, 0.0], [0.0, 1.0], [0.0, -1.0]]).to_msg(index)
    assert caught.value.kind == kind


@pytest.mark.parametrize("actions", [[], [[0.1]], [[0.1, "a"]], [[0.1, math.nan]], "[[0, 0]]", [[True, 0.0]]])
def test_bad_tables_fail_at_construction(actions: object) -> None:
    with pytest.raises(ValueError, match="twist table"):
        TwistTable(actions)
    with pytest.raises(ValueError, match="not valid JSON"):
        TwistTable.from_json("[[0, 0]")


def test_non_finite_commands_are_refused_by_the_robot() -> None:
    msg = Twist()
    msg.angular.z = math.inf
    with pytest.raises(MessageRejected) as caught:
        from_msg(msg)
    assert caught.value.kind == "nan"
