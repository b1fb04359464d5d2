"""fear_ros.rules.robot_catastrophe: conditions checked per message, latched between ticks, disarmed at a reset."""

from __future__ import annotations

import math

import pytest
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool, Float32

from fear_ros.config import ConfigError
from fear_ros.rules.robot_catastrophe import CatastropheRule
from msg_adapters import MessageRejected
from msg_adapters.composite import CompositeState
from msg_adapters.odometry import from_planar_pose
from tests.messages import scan

MS = 1_000_000


def test_catastrophes_are_latched_between_ticks() -> None:
    rule = CatastropheRule.from_config(
        [{"kind": "bool_topic", "topic": "bumper"}, {"kind": "min_range_below", "topic": "scan", "radius": 0.25}]
    )
    assert rule.topics == {"bumper": Bool, "scan": LaserScan}
    assert not rule.update("bumper", Bool(data=False), 1)
    assert rule.update("bumper", Bool(data=True), 2)
    rule.update("bumper", Bool(data=False), 3)  # the bump is over before the agent ticks
    assert rule.latched_stamp_ns == 2 and "bumper" in rule.latched_reason
    assert rule.take() and not rule.take()
    assert not rule.update("scan", scan([1.0, 0.3, math.inf]), 4)
    assert rule.update("scan", scan([1.0, 0.2, math.nan]), 5)
    assert rule.take()
    assert rule.update("bumper", Bool(data=True), 6)  # take() does not disarm: a bump right after a tick counts


def test_after_a_reset_messages_still_in_flight_cannot_end_the_new_episode() -> None:
    rule = CatastropheRule.from_config([{"kind": "bool_topic", "topic": "bumper"}])
    rule.update("bumper", Bool(data=True), 1)
    rule.clear()  # the reset service answered
    assert not rule.take()
    assert not rule.update("bumper", Bool(data=True), 2)  # published before the reset, delivered after it
    assert not rule.take()
    assert not rule.update("bumper", Bool(data=False), 3)  # the new episode's first bumper message re-arms
    assert rule.update("bumper", Bool(data=True), 4) and rule.take()
    with pytest.raises(MessageRejected) as caught:
        rule.update("bumper", Float32(), 6)
    assert caught.value.kind == "type"


@pytest.mark.parametrize(
    ("config", "match"),
    [
        (
            {"kind": "min_range_below", "topic": "scan"},
            r"'catastrophe_rule' \(min_range_below\): missing option\(s\) \['radius'\]",
        ),
        ({"kind": "min_range_below", "topic": "scan", "radius": -1}, "positive"),
        ({"kind": "bool_topic", "topic": "bumper", "radius": 1}, "unknown option 'radius'"),
        ({"kind": "sonar", "topic": "bumper"}, "unknown catastrophe kind 'sonar'"),
        ({"kind": "bool_topik", "topic": "b"}, "did you mean 'bool_topic'"),
        ("terminated", r"kind 'terminated' runs on gymnasium env steps \(env_node's 'catastrophe'\)"),
        ({"kind": "state", "index": 0, "above": 1}, "needs the robot's state_topics"),
        ([{"kind": "bool_topic", "topic": "x"}, {"kind": "min_range_below", "topic": "x", "radius": 1}], "both"),
        ([], "at least one"),
    ],
)
def test_bad_catastrophe_rules(config: object, match: str) -> None:
    with pytest.raises(ConfigError if match != "both" else ValueError, match=match):
        CatastropheRule.from_config(config)


def test_all_needs_every_condition_on_its_topics_latest_message_and_one_on_this_one() -> None:
    rule = CatastropheRule.from_config(
        {
            "all": [
                {"kind": "bool_topic", "topic": "bumper"},
                {"kind": "min_range_below", "topic": "scan", "radius": 0.25},
            ]
        }
    )
    assert not rule.update("bumper", Bool(data=True), 1)  # the scan has not shown an obstacle
    assert rule.update("scan", scan([0.2, 1.0]), 2)  # now both hold
    assert "'bumper' is true and min range of 'scan' < 0.25 m" == rule.latched_reason and rule.take()
    assert not rule.update("bumper", Bool(data=False), 3)
    assert not rule.update("scan", scan([0.2, 1.0]), 4)  # the bumper's latest says no
    assert not rule.take()
    assert rule.update("bumper", Bool(data=True), 5) and rule.take()


def test_any_counts_only_the_message_that_shows_it() -> None:
    """A condition that held on its topic's last message does not re-latch on another topic's message."""
    rule = CatastropheRule.from_config(
        [{"kind": "bool_topic", "topic": "bumper"}, {"kind": "min_range_below", "topic": "scan", "radius": 0.25}]
    )
    assert rule.update("bumper", Bool(data=True), 1) and rule.take()
    assert not rule.update("scan", scan([1.0, 1.0]), 2) and not rule.take()


def test_state_condition_reads_the_part_that_holds_its_index() -> None:
    state = CompositeState.from_config(
        [
            {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 2},
            {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["vx", "vyaw"]},
        ]
    )
    rule = CatastropheRule.from_config('{"kind": "state", "index": 3, "above": 1.5}', state)  # |vyaw| of odom
    assert rule.topics == {"odom": type(from_planar_pose(0, 0, 0))}
    assert not rule.update("odom", from_planar_pose(0, 0, 0, 0.0, 1.0), 1)
    assert rule.update("odom", from_planar_pose(0, 0, 0, 0.0, 2.0), 2)
    assert rule.latched_reason == "state[3] (value 1 of 'odom') > 1.5" and rule.take()
    rule.clear()
    assert not rule.update("odom", from_planar_pose(0, 0, 0, 0.0, 2.0), 3)  # disarmed until a calm message
    with pytest.raises(ConfigError, match="index 4 is outside the state vector"):
        CatastropheRule.from_config('{"kind": "state", "index": 4, "below": 0}', state)
