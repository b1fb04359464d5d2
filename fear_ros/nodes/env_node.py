"""env_node: wraps a gymnasium env and steps it exactly once per action (lockstep).

Per record it publishes one message on each of ``observation``, ``reward``, ``catastrophe`` and
``episode_event`` (always all four, so publication sequence numbers pair them), and ``env_info``
once, latched. After a terminal step it resets at once and publishes the reset record.

A restarted agent (a new publisher on ``action``, numbering its actions from 1 again) gets a fresh
episode: the current one is truncated, so no transition spans the two agents.
"""

from __future__ import annotations

import json

import numpy as np
from std_msgs.msg import Int32

from fear_ros import topics
from fear_ros.config import EnvConfig, EnvNodeOptions
from fear_ros.core.seeding import derive_seed
from fear_ros.envs.factory import describe_env, make_env
from fear_ros.nodes import graph
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.record_publisher import RecordPublisher
from fear_ros.nodes.run_log import RunLog
from fear_ros.qos import ACTION_QOS
from fear_ros.records import ExecutedCommand, StepEvent
from fear_ros.rules.auto import resolve_env_rule
from msg_adapters import MessageRejected
from msg_adapters.scalars import action_from_msg

#: The restart watch's period, and every how many of its ticks it lists the graph's action publishers even when
#: their count has not changed (one agent gone and one come between two ticks keeps the count).
AGENT_WATCH_PERIOD_S = 0.25
AGENT_WATCH_FULL_EVERY = 8


class EnvNode(FearRosNode):
    """Publishes records of a gymnasium env and applies one action per record."""

    def __init__(self) -> None:
        super().__init__("env_node")
        self.common, self.config, self.options = self.declare_experiment(EnvConfig, EnvNodeOptions)
        self.env = make_env(self.config, seed=derive_seed(self.common.seed + self.options.robot_index, "env"))
        self.info = describe_env(self.env, self.config.env_id)
        _, catastrophe_note = resolve_env_rule(self.config.catastrophe, self.config.env_id)
        if catastrophe_note:
            self.get_logger().info(catastrophe_note)  # what 'auto' chose, also under a bare ros2 run
        self.record_publisher = RecordPublisher(self, self.info)
        self.create_subscription(Int32, topics.ACTION, self._on_action, ACTION_QOS)
        self.rejections = RejectionCounter(self)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/env_node")
        self.step_log = open(self.options.step_log_path, "a") if self.options.step_log_path else None  # noqa: SIM115
        self.started = False
        self.awaiting_action = False
        self.records = 0
        self.steps = 0
        self.episodes = 0
        self.catastrophes = 0
        self.agent_publishers: set[graph.Gid] = set()
        self.record_subscribers: set[graph.Gid] = set()
        self.agent_restarts = 0
        self.watch_ticks = 0
        self.watched_action_publishers = -1  # their count when the watch last found nothing pending
        self.last_observation: np.ndarray | None = None
        self.start_timer = self.create_timer(0.05, self._start_when_subscribed)
        self.create_timer(AGENT_WATCH_PERIOD_S, self._watch_for_new_agent)
        self.create_timer(1.0, self._publish_diagnostics)
        self.run_log = RunLog(self, self._progress)
        self.run_log.info(
            f"env {self.info.env_id}: observation {self.info.observation_shape} "
            f"{self.info.observation_dtype}, {self.info.num_actions} actions; waiting for "
            f"{self.options.wait_for_subscribers} subscriber(s) on {self.resolve_topic_name(topics.STEP_RECORD)} "
            "before the first reset"
        )

    def _start_when_subscribed(self) -> None:
        needed = self.options.wait_for_subscribers
        if self.record_publisher.subscriber_count() < needed:
            return
        self.start_timer.cancel()
        self.started = True
        self.agent_publishers = graph.publisher_gids(self, topics.ACTION)
        self.record_subscribers = {e.gid for e in graph.subscriptions(self, topics.STEP_RECORD)}
        self.run_log.info(
            f"{self.record_publisher.subscriber_count()} record subscriber(s): first episode started, "
            f"one step per action on {self.resolve_topic_name(topics.ACTION)}"
        )
        observation, _ = self.env.reset()
        self._publish_record(observation, 0.0, False, StepEvent.RESET)

    def _watch_for_new_agent(self) -> None:
        """A new action publisher after the first one is a restarted agent: start it a fresh episode.

        Endpoints are told apart by GID, not counted: a SIGKILLed agent stays in the graph until its
        DDS lease expires. The new episode starts only once the new agent also subscribes to the
        records, so it hears the reset record. The endpoints are listed only when their count changed, or
        every :data:`AGENT_WATCH_FULL_EVERY` ticks: the listing (~0.2 ms) held up the records queued behind it.
        """
        if not self.started:
            return
        self.watch_ticks += 1
        count = self.count_publishers(topics.ACTION)
        if count == self.watched_action_publishers and self.watch_ticks % AGENT_WATCH_FULL_EVERY:
            return
        new = [e for e in graph.publishers(self, topics.ACTION) if e.gid not in self.agent_publishers]
        if not new:
            self.watched_action_publishers = count
            return
        if not self.agent_publishers:
            self.agent_publishers |= {e.gid for e in new}  # discovered late: the agent the run started with
            self.watched_action_publishers = count
            return
        new_nodes = {e.node for e in new}
        subscribers = graph.subscriptions(self, topics.STEP_RECORD)
        if not any(e.node in new_nodes for e in subscribers if e.gid not in self.record_subscribers):
            return  # its record subscriptions are not matched yet
        self.agent_publishers |= {e.gid for e in new}
        self.record_subscribers |= {e.gid for e in subscribers}
        self.watched_action_publishers = count
        self.agent_restarts += 1
        self.get_logger().warning("a new agent appeared on 'action': truncating the episode, starting a new one")
        if self.awaiting_action and self.last_observation is not None:
            self._publish_record(self.last_observation, 0.0, False, StepEvent.TRUNCATED)
            self.episodes += 1
        observation, _ = self.env.reset()
        self._publish_record(observation, 0.0, False, StepEvent.RESET)

    def _publish_record(
        self,
        observation: np.ndarray,
        reward: float,
        catastrophe: bool,
        event: StepEvent,
        command: ExecutedCommand | None = None,
    ) -> None:
        self.records = self.record_publisher.publish(observation, reward, catastrophe, event, command)
        self.last_observation = observation
        self.awaiting_action = not event.ends_episode
        if self.step_log is not None:
            self.step_log.write(
                json.dumps(
                    {
                        "index": self.records,
                        "observation": np.asarray(observation).tolist(),
                        "reward": reward,
                        "catastrophe": catastrophe,
                        "event": int(event),
                    }
                )
                + "\n"
            )

    def _on_action(self, msg: Int32) -> None:
        # Exactly one action per record that awaits one: reliable DDS neither loses nor repeats the
        # agent's messages, and the agent answers each record once. (No MessageInfo here: rclpy's
        # faster EventsExecutor cannot call callbacks that take it.)
        try:
            action = action_from_msg(msg, self.info.num_actions)
        except MessageRejected as err:
            self.rejections.reject(topics.ACTION, err.kind, str(err))
            return
        if not self.awaiting_action:
            self.rejections.reject(topics.ACTION, "unexpected", "an action arrived while no record awaits one")
            return
        observation, reward, terminated, truncated, step_info = self.env.step(action)
        self.steps += 1
        self.catastrophes += bool(step_info["catastrophe"])
        event = StepEvent.TERMINATED if terminated else StepEvent.TRUNCATED if truncated else StepEvent.STEP
        # The action travels with the record it led to, so fear_node pairs it with the previous state (F(s, u)).
        self._publish_record(
            observation, float(reward), bool(step_info["catastrophe"]), event, ExecutedCommand(action=action)
        )
        if event.ends_episode:
            self.episodes += 1
            observation, _ = self.env.reset()
            self._publish_record(observation, 0.0, False, StepEvent.RESET)

    def _publish_diagnostics(self) -> None:
        self.diagnostics.publish(
            {
                "started": self.started,
                "records": self.records,
                "steps": self.steps,
                "episodes": self.episodes,
                "rejected": self.rejections.total,
                "agent_restarts": self.agent_restarts,
                **self.rejections.as_values(),
            }
        )

    def _progress(self) -> dict[str, int] | None:
        if not self.started:
            return None
        return {"steps": self.steps, "episodes": self.episodes, "catastrophes": self.catastrophes}

    def close(self) -> None:
        if self.step_log is not None:
            self.step_log.close()
        self.env.close()
        self.run_log.results(
            f"stopped after {self.steps} steps, {self.episodes} episodes, {self.catastrophes} catastrophes",
            [self.options.step_log_path] if self.options.step_log_path else [],
        )


def main(args: list[str] | None = None) -> int:
    return run_nodes([EnvNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
