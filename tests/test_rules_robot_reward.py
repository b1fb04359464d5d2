"""fear_ros.rules.robot_reward: one tick's reward from the messages since the last tick."""

from __future__ import annotations

import math

import numpy as np
import pytest
from std_msgs.msg import Float32

from fear_ros.rules.robot_reward import reward_rule_from_config
from msg_adapters import MessageRejected
from msg_adapters.odometry import from_planar_pose

MS = 1_000_000


def test_float_topic_reward_sums_the_steps_since_the_last_tick() -> None:
    reward = reward_rule_from_config('{"kind": "float_topic", "topic": "reward"}')
    for value in (0.5, 0.25, -0.125):
        assert reward.update("reward", Float32(data=value), 0)
    assert reward.take() == pytest.approx(0.625) and reward.take() == 0.0
    with pytest.raises(MessageRejected) as caught:
        reward.update("reward", Float32(data=math.nan), 0)
    assert caught.value.kind == "nan"


def test_forward_speed_reward_is_the_scaled_mean_speed() -> None:
    reward = reward_rule_from_config({"kind": "forward_speed", "topic": "odom", "scale": 2.0})
    assert reward.take() == 0.0
    reward.update("odom", from_planar_pose(0, 0, 0, 0.1), 0)
    reward.update("odom", from_planar_pose(0, 0, 0, 0.3), 0)
    assert reward.take() == pytest.approx(0.4)


def test_angular_progress_reward_counts_counter_clockwise_laps() -> None:
    reward = reward_rule_from_config(
        {"kind": "angular_progress", "topic": "odom", "center": [1.0, 0.0], "reward_per_lap": 4.0}
    )
    # A quarter lap counter-clockwise around (1, 0), passing through the ±π seam on the way.
    for angle in np.linspace(math.pi * 3 / 4, math.pi * 5 / 4, 5):
        reward.update("odom", from_planar_pose(1 + math.cos(angle), math.sin(angle), 0.0), 0)
    assert reward.take() == pytest.approx(1.0)
    reward.update("odom", from_planar_pose(1.0, -1.0, 0.0), 0)  # from 5π/4 back to -π/2 (3π/2): +π/4
    reward.update("odom", from_planar_pose(2.0, 0.0, 0.0), 0)  # to 0: +π/2, so 3/8 lap in all
    assert reward.take() == pytest.approx(1.5)
    reward.clear()
    reward.update("odom", from_planar_pose(1.0, 1.0, 0.0), 0)  # first message after a clear: nothing swept
    assert reward.take() == 0.0


@pytest.mark.parametrize(
    "config",
    [
        {"kind": "speed", "topic": "odom"},
        {"kind": "forward_speed", "topic": "odom", "scale": "fast"},
        {"kind": "angular_progress", "topic": "odom", "center": [0]},
        {"kind": "float_topic"},
        [{"kind": "float_topic", "topic": "reward"}],
    ],
)
def test_bad_reward_rules(config: object) -> None:
    with pytest.raises(ValueError):
        reward_rule_from_config(config)
