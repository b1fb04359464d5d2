"""agent_node's real-time mode: drive a robot stack at a control rate instead of stepping an env node.

The robot publishes whatever it publishes (LaserScan, Odometry, a bumper Bool, ...) and listens on
``cmd_vel``; the configured :class:`fear_ros.rules.robot.RobotInterface` turns that into a state
vector, a catastrophe signal, a reward and a discrete action table. Each tick on ROS time
(``use_sim_time`` honoured) runs :class:`fear_ros.core.realtime.RealtimeStepper`; its records are
published on the pipeline's record topics, so fear_node labels robot data with no change at all
(segments counted in agent ticks). Each record carries its tick's time and the command executed since
the tick before (the action and its twist), which fear_node pairs with that tick's state for F(s, u).

Behind a shield (``executed_command_topic``: the shield's output, what the robot obeys) the executed
command is the twist heard there after the agent's, not the one the agent sent: the record carries that
twist (and the table action it is, if any), and the replay stores what
:func:`~fear_ros.core.learning_step.replay_transitions` says for it.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import Twist
from std_msgs.msg import Empty
from std_srvs.srv import Empty as EmptyService

from fear_ros.config import AgentNodeOptions, ConfigError
from fear_ros.core.fear import FearModel
from fear_ros.core.learning_step import LearningStep, replay_transitions
from fear_ros.core.realtime import RealtimeStepper, TickAction, TickOutcome, UnheardStreak, executed_action
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.nodes.node_main import FearRosNode
from fear_ros.nodes.record_publisher import RecordPublisher
from fear_ros.nodes.run_log import RunLog
from fear_ros.qos import ACTION_QOS, ROBOT_INPUT_QOS
from fear_ros.records import EnvInfo, ExecutedCommand, StepEvent
from fear_ros.rules.robot import RobotInterface
from msg_adapters import MessageRejected
from msg_adapters.twist import from_msg, safe_command


class RealtimeDriver:
    """Subscribes to the robot, ticks the learning step, publishes commands and fear records.

    Built in two steps, because the learner is sized from the robot interface: the constructor
    parses the interface (:attr:`env_info`), :meth:`start` hands over the learning step and the
    agent's fear replica and starts ticking.

    Args:
        node: The node the subscriptions, publishers and timer belong to (its ``stopping`` halts ticks).
        options: The agent node's options (robot interface, control rate, reset, staleness).
        rejections: Where rejected sensor messages are counted.
        run_log: The node's progress log.
    """

    def __init__(
        self, node: FearRosNode, options: AgentNodeOptions, rejections: RejectionCounter, run_log: RunLog
    ) -> None:
        self.node = node
        self.options = options
        self.rejections = rejections
        self.run_log = run_log
        try:
            self.robot = RobotInterface.from_json(
                options.state_topics,
                options.catastrophe_rule,
                options.reward_rule,
                options.twist_table,
                options.stamp_source,
            )
        except ValueError as err:
            raise ConfigError(f"real-time robot interface: {err}") from None
        self.env_info = EnvInfo("robot", (self.robot.state.size,), "float32", self.robot.actions.num_actions)
        self.max_age_ns = int(options.max_state_age_s * 1e9)
        self.stepper = RealtimeStepper(options.max_episode_ticks)
        self.learning: LearningStep | None = None
        self.fear_model: FearModel | None = None
        self.warned_stale = False
        self.awaiting_first_state = True
        #: The command sent at the last tick if it acted (None after a safe command): the next record carries it.
        self.sent_command: ExecutedCommand | None = None
        #: The latest twist heard on executed_command_topic since the agent last sent one.
        self.heard_twist: tuple[float, float] | None = None
        #: Executed commands behind a shield: replaced (known and not the one sent), off the table, not heard.
        self.command_counts = {"replaced_commands": 0, "unmatched_commands": 0, "unheard_commands": 0}
        self.unheard_streak = UnheardStreak()
        self.retry_timer = None
        #: Behind a shield: True once it hears this agent's commands and publishes what it sends (see _routed).
        self.shield_routed = not options.executed_command_topic

    def start(self, learning: LearningStep, fear_model: FearModel) -> None:
        """Subscribe to the robot and tick at the control rate, learning through ``learning`` with F ``fear_model``."""
        node, options = self.node, self.options
        self.learning, self.fear_model = learning, fear_model
        for topic, msg_type in self.robot.topics.items():
            node.create_subscription(msg_type, topic, self._sensor_callback(topic), ROBOT_INPUT_QOS)
        self.command_publisher = node.create_publisher(Twist, options.command_topic, ACTION_QOS)
        if options.executed_command_topic:
            node.create_subscription(Twist, options.executed_command_topic, self._on_executed, ROBOT_INPUT_QOS)
        self.records = RecordPublisher(node, self.env_info, options.tick_record_source)
        self.reset_client = node.create_client(EmptyService, options.reset_service) if options.reset_service else None
        if options.reset_signal_topic:
            node.create_subscription(Empty, options.reset_signal_topic, lambda _: self._reset_done(), 10)
        node.create_timer(1.0 / options.control_rate_hz, self.tick)
        time_source = "/clock (use_sim_time)" if node.get_parameter("use_sim_time").value else "wall time"
        sensors = [node.resolve_topic_name(topic) for topic in self.robot.topics]
        self.run_log.info(
            f"real time: ticking at {options.control_rate_hz} Hz on {time_source}; waiting for sensor data on "
            f"{sensors}, commands on {node.resolve_topic_name(options.command_topic)}"
        )

    def _sensor_callback(self, topic: str):
        def callback(msg: Any) -> None:
            try:
                self.robot.update(topic, msg, self.node.get_clock().now().nanoseconds)
            except MessageRejected as err:
                self.rejections.reject(topic, err.kind, str(err))

        return callback

    def _on_executed(self, msg: Any) -> None:
        try:
            twist = from_msg(msg)
        except MessageRejected as err:
            self.rejections.reject(self.options.executed_command_topic, err.kind, str(err))
            return
        # The latest wins: what the robot holds now. Twist has no id, so an answer later than the next tick
        # is taken for the next command (only when the node is overloaded; unheard_commands shows it).
        self.heard_twist = twist

    def _executed_command(self) -> tuple[ExecutedCommand | None, int | None, bool]:
        """What ran since the last tick: (the record's command, the table action it is or None, replaced?).

        Without ``executed_command_topic`` that is what the agent sent. Behind a shield it is the twist heard
        on that topic: the same entry (within ``executed_action_tolerance``) is no replacement; nothing heard
        is an unknown command (no record command, no replay transition), never assumed to be the one sent.
        """
        sent, options = self.sent_command, self.options
        if sent is None or not options.executed_command_topic:
            return sent, None if sent is None else sent.action, False
        heard = self.heard_twist
        if heard is None:
            self.command_counts["unheard_commands"] += 1
            if self.unheard_streak.unheard():
                topic = self.node.resolve_topic_name(options.executed_command_topic)
                self.node.get_logger().warning(
                    f"no executed command heard on {topic} after {self.unheard_streak.streak} ticks' commands in a "
                    "row: those ticks are not learnt (is the shield running and active?); further ones only "
                    "counted (unheard_commands)"
                )
            return None, None, False
        self.unheard_streak.heard()
        action, replaced = executed_action(
            self.robot.actions.actions, sent.action, heard, options.executed_action_tolerance
        )
        self.command_counts["replaced_commands"] += replaced
        self.command_counts["unmatched_commands"] += action is None
        return ExecutedCommand(action=action, twist=heard, replaced=replaced), action, replaced

    def tick(self) -> None:
        """One control tick: never an action on stale data, never a missed catastrophe."""
        node, learning, options = self.node, self.learning, self.options
        if learning.finished or node.stopping:
            return
        if self.robot.catastrophe.take():
            self.stepper.latch_catastrophe()
        state = self.robot.state.latest(node.get_clock().now().nanoseconds, self.max_age_ns)
        if state is not None and not self._routed():
            state = None  # as before the first reading: a command now would be lost, and go unheard
        outcome = self.stepper.tick(state, self.robot.reward.take())
        executed, executed_action, replaced = self._executed_command()
        self._publish_record(outcome, node.get_clock().now().nanoseconds, executed)
        self.sent_command = None
        if outcome.transition is not None:
            replay = replay_transitions(
                outcome.transition,
                executed_action,
                replaced,
                options.replaced_command_learning,
                options.replaced_command_penalty,
            )
            learning.record(outcome.transition, "", replay)
            learning.train(self.fear_model)
        if outcome.action is TickAction.ACT and not learning.finished:
            action = learning.agent.act(state, learning.step)
            self.heard_twist = None  # what the shield sends for this command is heard from now on
            self.command_publisher.publish(self.robot.actions.to_msg(action))
            self.stepper.acted(state, action)
            self.sent_command = ExecutedCommand(action=int(action), twist=self.robot.actions.actions[action])
            self.run_log.once("acting", self._first_action)
            self.warned_stale = self.awaiting_first_state = False
            return
        self.command_publisher.publish(safe_command())
        # Right after a reset the readings were cleared: waiting for fresh ones is expected, not a fault.
        if outcome.action is TickAction.SAFE_STALE and not (self.warned_stale or self.awaiting_first_state):
            stale = self.robot.state.stale_topics(node.get_clock().now().nanoseconds, self.max_age_ns)
            node.get_logger().warning(f"stale or missing sensor data on {stale}: sending the safe command")
            self.warned_stale = True
        if outcome.action is TickAction.RESET:
            self._request_reset()

    def _routed(self) -> bool:
        """Behind a shield, act only once it is up: subscribed to the commands, publishing the executed ones.

        Started beside it, the agent can be ticking before the shield is: those first commands were lost and
        counted as unheard. Checked until it holds once.
        """
        if not self.shield_routed:
            executed_topic = self.options.executed_command_topic
            self.shield_routed = (
                self.command_publisher.get_subscription_count() > 0 and self.node.count_publishers(executed_topic) > 0
            )
            if not self.shield_routed:
                self.run_log.once(
                    "shield_route",
                    lambda: (
                        f"waiting for the shield: a subscriber on {self.command_publisher.topic_name} and a "
                        f"publisher on {self.node.resolve_topic_name(executed_topic)}"
                    ),
                )
        return self.shield_routed

    def _first_action(self) -> str:
        return f"sensor data fresh: first action at tick {self.stepper.counters.ticks}"

    def _publish_record(self, outcome: TickOutcome, stamp_ns: int, executed: ExecutedCommand | None) -> None:
        record = outcome.record
        if record is not None:
            command = executed if record.event != StepEvent.RESET else None
            self.records.publish(record.observation, record.reward, record.catastrophe, record.event, command, stamp_ns)

    def _request_reset(self) -> None:
        if self.reset_client is None:
            if not self.options.reset_signal_topic:
                self._reset_done()  # the robot resets itself (or nothing to reset)
            return
        if not self.reset_client.service_is_ready():
            self.node.get_logger().warning(f"reset service '{self.options.reset_service}' not available yet")
            if self.retry_timer is None:
                self.retry_timer = self.node.create_timer(0.5, self._retry_reset)
            return
        future = self.reset_client.call_async(EmptyService.Request())
        future.add_done_callback(lambda _: self._reset_done())

    def _retry_reset(self) -> None:
        self.node.destroy_timer(self.retry_timer)
        self.retry_timer = None
        self._request_reset()

    def _reset_done(self) -> None:
        self.robot.clear()
        self.stepper.reset_done()
        self.awaiting_first_state = True
