"""Shared helpers of the message tests: hand-built ROS messages, a trip through rclpy, a rejection's kind, and
a stand-in env node in the graph (for tests that hand agent_node its messages directly).

The messages here are built by hand, not by msg_adapters, so that a test can also build what the
adapters would refuse to (an empty scan, say). Where a valid message is all a test needs,
``msg_adapters.laser.from_ranges`` and ``msg_adapters.odometry.from_planar_pose`` build one.
"""

from __future__ import annotations

import array
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header, Int32, String

from fear_ros import topics
from fear_ros.qos import ACTION_QOS, LATCHED_QOS
from msg_adapters import MessageRejected


def rejected_kind(call: Callable[..., object], *args: object, **kwargs: object) -> str:
    """The ``kind`` of the MessageRejected that ``call`` raises."""
    with pytest.raises(MessageRejected) as caught:
        call(*args, **kwargs)
    return caught.value.kind


def env_node_stand_in(agent: Any, name: str = "env_node") -> tuple[Node, list[int]]:
    """A stand-in for the env node of each of the agent's sources, as the graph shows one: a publisher of the
    source's ``env_info`` and a subscription to its ``action`` (matched), under one node name.

    agent_node acts only once the graph shows that and its action publisher has matched the subscription (an
    earlier action would be lost); a test that hands it its messages directly needs one. Returns the node
    (keep it alive) and the list the actions land in (while the node is spun).
    """
    stand_in = rclpy.create_node(name, context=agent.context)
    heard: list[int] = []
    for stream in agent.streams.values():
        stand_in.create_publisher(String, topics.in_source(stream.source, topics.ENV_INFO), LATCHED_QOS)
        stand_in.create_subscription(
            Int32, stream.action_publisher.topic_name, lambda m: heard.append(m.data), ACTION_QOS
        )
    publishers = [stream.action_publisher for stream in agent.streams.values()]
    deadline = time.monotonic() + 10
    while any(
        publisher.get_subscription_count() == 0
        or agent.count_subscribers(publisher.topic_name) == 0
        or agent.count_publishers(topics.in_source(stream.source, topics.ENV_INFO)) == 0
        for stream, publisher in zip(agent.streams.values(), publishers, strict=True)
    ):
        assert time.monotonic() < deadline, "the agent never saw the stand-in env node in the graph"
        time.sleep(0.01)
    return stand_in, heard


def through_rclpy(msg: Any) -> Any:
    """``msg`` after serialization and deserialization, as a subscriber receives it."""
    return deserialize_message(serialize_message(msg), type(msg))


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def scan(ranges: list[float], stamp_ns: int = 0) -> LaserScan:
    """A LaserScan of ``ranges`` (any number, none included) in [0.1 m, 4.0 m], stamped ``stamp_ns``."""
    msg = LaserScan(range_min=0.1, range_max=4.0, header=Header(stamp=stamp(stamp_ns)))
    msg.ranges = array.array("f", ranges)
    return msg


def assert_data_kept_by_checked_setter(msg: Any, typecode: str) -> None:
    """``msg.data`` is an ``array.array`` of ``typecode``, which a setter with field checks keeps as is.

    With ROS_PYTHON_CHECK_FIELDS on, the generated setter takes an array.array of its own typecode
    as is; anything else would be checked element by element (or refused).
    """
    assert type(msg.data) is array.array
    assert msg.data.typecode == typecode
    checked = type(msg)(check_fields=True)
    checked.data = msg.data
    assert checked.data is msg.data


def assert_read_only_view_unless_copied(msg: Any, to_array: Callable[..., np.ndarray], dtype: type) -> None:
    """``to_array(msg)`` is a read-only view of ``msg.data`` (as ``dtype``); ``copy=True`` an own, writeable one."""
    view = to_array(msg)
    assert np.shares_memory(view, np.frombuffer(msg.data, dtype=dtype))
    assert not view.flags.writeable
    with pytest.raises(ValueError):
        view[(0,) * view.ndim] = 9
    owned = to_array(msg, copy=True)
    assert owned.flags.writeable
    assert not np.shares_memory(owned, np.frombuffer(msg.data, dtype=dtype))
