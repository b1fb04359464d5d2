"""The executor every node spins: EventsExecutor by default, the classic one on request or when needed."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from fear_ros.config import ConfigError
from fear_ros.nodes.node_main import EXECUTOR_ENV, FearRosNode, make_executor


class PlainNode(FearRosNode):
    def __init__(self) -> None:
        super().__init__("plain_node")


class InfoNode(FearRosNode):
    needs_message_info = True

    def __init__(self) -> None:
        super().__init__("info_node")


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def test_events_by_default_single_on_request_or_for_a_node_that_needs_message_info(ros, monkeypatch):
    node, info_node = PlainNode(), InfoNode()
    try:
        monkeypatch.delenv(EXECUTOR_ENV, raising=False)
        assert not isinstance(make_executor([node]), SingleThreadedExecutor)
        assert isinstance(make_executor([node, info_node]), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "single")
        assert isinstance(make_executor([node]), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "multi")
        with pytest.raises(ConfigError, match=EXECUTOR_ENV):
            make_executor([node])
    finally:
        node.destroy_node()
        info_node.destroy_node()
