"""A robot's topics as one agent interface, by configuration: state vector, catastrophe, reward, actions.

The four JSON parameters of agent_node's real-time mode, each read by its own module:

* ``state_topics``: :class:`msg_adapters.composite.CompositeState` (messages -> one state vector);
* ``catastrophe_rule``: :class:`.robot_catastrophe.CatastropheRule` (the rule language, docs/rules.md);
* ``reward_rule``: :func:`.robot_reward.reward_rule_from_config`;
* ``twist_table``: :class:`msg_adapters.twist.TwistTable` (action index -> Twist).

Configuration mistakes raise ``ValueError`` (:class:`~fear_ros.config.fields.ConfigError` for the
rules) at construction; bad messages raise :class:`~msg_adapters.errors.MessageRejected` from ``update``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fear_ros.rules.robot_catastrophe import CatastropheRule
from fear_ros.rules.robot_reward import RewardRule, reward_rule_from_config
from msg_adapters.composite import CompositeState, merged_topics
from msg_adapters.errors import MessageRejected
from msg_adapters.twist import TwistTable


@dataclass
class RobotInterface:
    """State, catastrophe, reward and actions of one robot, built from the four JSON parameters."""

    state: CompositeState
    catastrophe: CatastropheRule
    reward: RewardRule
    actions: TwistTable
    topics: dict[str, type] = field(init=False)

    def __post_init__(self) -> None:
        self.topics = merged_topics([self.state.topics, self.catastrophe.topics, self.reward.topics])

    @classmethod
    def from_json(
        cls,
        state_topics: str,
        catastrophe_rule: str,
        reward_rule: str,
        twist_table: str,
        stamp_source: str = "receive",
    ) -> RobotInterface:
        """From the ROS string parameters of the same names; ``ValueError`` names the faulty one."""
        state = CompositeState.from_config(state_topics, stamp_source)
        return cls(
            state,
            CatastropheRule.from_config(catastrophe_rule, state),
            reward_rule_from_config(reward_rule),
            TwistTable.from_json(twist_table),
        )

    def update(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Give ``msg`` to the state, the catastrophe rule and the reward rule.

        Each consumer that accepts it is updated even if another rejects it; the first
        :class:`MessageRejected` is raised afterwards, for the node to count.
        """
        first_error: MessageRejected | None = None
        for consumer in (self.catastrophe, self.reward, self.state):
            try:
                consumer.update(topic, msg, stamp_ns)
            except MessageRejected as error:
                first_error = first_error or error
        if first_error is not None:
            raise first_error

    def clear(self) -> None:
        """Forget readings, latched catastrophes and accumulated reward (at an episode reset)."""
        self.state.clear()
        self.catastrophe.clear()
        self.reward.clear()
