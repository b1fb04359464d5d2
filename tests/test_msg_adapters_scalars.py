"""msg_adapters.scalars: reward, catastrophe flag, action and step event, validated both ways."""

from __future__ import annotations

import numpy as np
import pytest
from std_msgs.msg import Bool, Float32, Int32, Int64, UInt8

from msg_adapters.scalars import (
    StepEvent,
    action_from_msg,
    action_to_msg,
    event_from_msg,
    event_to_msg,
    flag_from_msg,
    flag_to_msg,
    reward_from_msg,
    reward_to_msg,
)
from tests.messages import rejected_kind, through_rclpy


@pytest.mark.parametrize("reward", [1.5, -0.25, 0, np.float32(2.0), np.float64(-1.0)])
def test_reward_round_trip(reward: float) -> None:
    msg = reward_to_msg(reward)
    assert type(msg.data) is float
    assert reward_from_msg(through_rclpy(msg)) == float(reward)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_rewards_are_refused_both_ways(bad: float) -> None:
    assert rejected_kind(reward_to_msg, bad) == "nan"
    assert rejected_kind(reward_from_msg, Float32(data=bad)) == "nan"


def test_reward_beyond_float32_or_not_a_number_is_refused() -> None:
    assert rejected_kind(reward_to_msg, 1e39) == "range"
    assert rejected_kind(reward_to_msg, "1.0") == "dtype"
    assert rejected_kind(reward_to_msg, True) == "dtype"
    assert rejected_kind(reward_from_msg, Bool()) == "type"


@pytest.mark.parametrize("flag", [True, False, np.bool_(True)])
def test_flag_round_trip(flag: bool) -> None:
    msg = flag_to_msg(flag)
    assert type(msg.data) is bool
    assert flag_from_msg(through_rclpy(msg)) is bool(flag)


def test_flag_refuses_numbers_and_other_messages() -> None:
    assert rejected_kind(flag_to_msg, 1) == "dtype"
    assert rejected_kind(flag_from_msg, Float32()) == "type"


@pytest.mark.parametrize("msg_type", [Int32, Int64])
def test_action_round_trip(msg_type: type) -> None:
    msg = action_to_msg(np.int64(3), num_actions=4, msg_type=msg_type)
    assert type(msg) is msg_type
    assert type(msg.data) is int
    assert action_from_msg(through_rclpy(msg), num_actions=4) == 3
    assert type(action_to_msg(0, 2)) is Int32  # the action topic's type (fear_ros.topics)


@pytest.mark.parametrize("action", [-1, 4, 100])
def test_out_of_range_actions_are_refused_both_ways(action: int) -> None:
    assert rejected_kind(action_to_msg, action, 4) == "range"
    assert rejected_kind(action_from_msg, Int64(data=action), 4) == "range"
    assert rejected_kind(action_from_msg, Int32(data=action), 4) == "range"


def test_action_type_errors_are_message_rejected() -> None:
    assert rejected_kind(action_to_msg, 1.0, 4) == "dtype"
    assert rejected_kind(action_to_msg, True, 4) == "dtype"
    assert rejected_kind(action_to_msg, 0, 0) == "range"
    assert rejected_kind(action_to_msg, 0, 4, msg_type=UInt8) == "type"
    assert rejected_kind(action_from_msg, UInt8(data=1), 4) == "type"


@pytest.mark.parametrize("event", list(StepEvent))
def test_event_round_trip(event: StepEvent) -> None:
    received = event_from_msg(through_rclpy(event_to_msg(event)))
    assert received is event
    assert event_from_msg(event_to_msg(int(event))) is event


def test_event_values_are_fixed() -> None:
    assert [(e.name, e.value) for e in StepEvent] == [("STEP", 0), ("RESET", 1), ("TERMINATED", 2), ("TRUNCATED", 3)]


@pytest.mark.parametrize("value", [4, 255])
def test_unknown_events_are_refused_both_ways(value: int) -> None:
    assert rejected_kind(event_to_msg, value) == "range"
    assert rejected_kind(event_from_msg, UInt8(data=value)) == "range"


def test_event_type_errors_are_message_rejected() -> None:
    assert rejected_kind(event_to_msg, -1) == "range"
    assert rejected_kind(event_to_msg, "RESET") == "dtype"
    assert rejected_kind(event_from_msg, Int32(data=1)) == "type"
