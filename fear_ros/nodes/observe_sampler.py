"""fear_node's observe mode, the ROS side: sample robots that something else drives on a control-rate clock.

For each robot (a topic prefix, ``''`` for this namespace) it subscribes to the state parts
(``state_topics``, :class:`msg_adapters.composite.CompositeState`), to the catastrophe rule's topics
(:class:`fear_ros.rules.robot_catastrophe.CatastropheRule`, latched between ticks) and to the robot's
command topic (``geometry_msgs/Twist`` or ``TwistStamped``), and ticks on ROS time (``use_sim_time``
honoured). Each tick runs the pure :class:`fear_ros.core.observe.ObserveStepper`; its records go to
fear_node's ``on_record`` exactly as an env node's records would, so both F(s) and F(s, u) learn from
them with no second labelling path. No agent_node is needed and nothing is published to the robot.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped

from fear_ros import topics
from fear_ros.config import MAX_COMMAND_FACTOR, ConfigError, FearNodeOptions
from fear_ros.core.observe import STOPPED, ObserveStepper, is_replaced
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.nodes.node_main import FearRosNode
from fear_ros.qos import ROBOT_INPUT_QOS
from fear_ros.records import EnvInfo, StepRecord
from fear_ros.rules.robot_catastrophe import CatastropheRule
from msg_adapters import MessageRejected
from msg_adapters.composite import CompositeState, merged_topics
from msg_adapters.twist import check_limits, from_msg, from_stamped_msg


@dataclass
class ObservedRobot:
    """One observed robot: its readings, its catastrophe latch, its latest command and its stepper."""

    source: str
    state: CompositeState
    catastrophe: CatastropheRule
    stepper: ObserveStepper
    command: tuple[float, float] | None = None
    command_time_ns: int = 0
    #: The controller's last two requests (request_topic): a filter's output lags its input by a callback.
    requests: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2))
    request_time_ns: int = 0
    records: int = 0
    warned_stale: bool = False


class ObserveSampler:
    """Ticks every observed robot at ``control_rate_hz`` and hands its records to ``on_record(source, record)``.

    Args:
        node: The fear node the subscriptions and the timer belong to (its ``stopping`` halts ticks).
        options: fear_node's options (the robot interface and the observe-mode settings).
        rejections: Where rejected messages are counted.
        on_record: fear_node's record handler (the same one env records go through).
        command_limits: F(s, u)'s (command_max_linear_x, command_max_angular_z): a command over
            :data:`MAX_COMMAND_FACTOR` times them is rejected, not learnt.
    """

    def __init__(
        self,
        node: FearRosNode,
        options: FearNodeOptions,
        rejections: RejectionCounter,
        on_record: Callable[[str, StepRecord], None],
        command_limits: tuple[float, float],
    ) -> None:
        self.node = node
        self.options = options
        self.command_limits = command_limits
        self.rejections = rejections
        self.on_record = on_record
        self.max_age_ns = int(options.max_state_age_s * 1e9)
        self.command_timeout_ns = int(options.command_timeout_s * 1e9)
        self.robots = [self._robot(source) for source in options.record_sources]
        self.env_info = EnvInfo("observed robot", (self.robots[0].state.size,), "float32", 0)
        self.ticks = 0

    def _robot(self, source: str) -> ObservedRobot:
        try:
            state = CompositeState.from_config(self.options.state_topics, self.options.stamp_source)
            catastrophe = CatastropheRule.from_config(self.options.catastrophe_rule, state)
            commands = {self.options.command_topic: self._command_type}
            if self.options.request_topic:
                if self.options.request_topic == self.options.command_topic:
                    raise ValueError(f"request_topic and command_topic are both '{self.options.command_topic}'")
                commands[self.options.request_topic] = self._command_type
            merged_topics([state.topics, catastrophe.topics, commands])
        except ValueError as err:
            raise ConfigError(f"observe mode robot interface: {err}") from None
        return ObservedRobot(source, state, catastrophe, ObserveStepper())

    @property
    def _command_type(self) -> type:
        return TwistStamped if self.options.command_stamped else Twist

    def start(self) -> None:
        """Subscribe to every robot and start ticking."""
        node = self.node
        for robot in self.robots:
            reading_topics = merged_topics([robot.state.topics, robot.catastrophe.topics])
            for topic, msg_type in reading_topics.items():
                name = topics.in_source(robot.source, topic)
                node.create_subscription(msg_type, name, self._reading_callback(robot, topic, name), ROBOT_INPUT_QOS)
            name = topics.in_source(robot.source, self.options.command_topic)
            node.create_subscription(self._command_type, name, self._command_callback(robot, name), ROBOT_INPUT_QOS)
            if self.options.request_topic:
                name = topics.in_source(robot.source, self.options.request_topic)
                node.create_subscription(
                    self._command_type, name, self._command_callback(robot, name, request=True), ROBOT_INPUT_QOS
                )
        node.create_timer(1.0 / self.options.control_rate_hz, self.tick)

    def describe(self) -> str:
        """One line for the run log: what is observed, where, at which rate."""
        node = self.node
        robots = [node.resolve_topic_name(topics.in_source(r.source, self.options.command_topic)) for r in self.robots]
        clock = "/clock (use_sim_time)" if node.get_parameter("use_sim_time").value else "wall time"
        limit = f", {self.options.observe_ticks} ticks" if self.options.observe_ticks else ""
        if self.options.request_topic:
            limit += (
                f"; the controller's requests on '{self.options.request_topic}' (a replaced command is no safe label)"
            )
        return (
            f"observe mode: {len(self.robots)} robot(s), commands on {robots}, state of "
            f"{self.env_info.observation_shape[0]} values; ticking at {self.options.control_rate_hz} Hz "
            f"on {clock}{limit}"
        )

    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _reading_callback(self, robot: ObservedRobot, topic: str, name: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            now = self._now_ns()
            first_error = None
            was_armed = all(robot.catastrophe.armed)
            for consumer in (robot.catastrophe, robot.state):
                try:
                    consumer.update(topic, msg, now)
                except MessageRejected as err:
                    first_error = first_error or err
            if not was_armed and all(robot.catastrophe.armed):
                # The signal cleared (the robot was reset): readings from before must not start the next segment.
                robot.state.clear()
            if first_error is not None:
                self.rejections.reject(name, first_error.kind, str(first_error))

        return callback

    def _command_callback(self, robot: ObservedRobot, name: str, request: bool = False) -> Callable[[Any], None]:
        """The robot's executed command, or (``request``) the controller's request, checked and kept with its time."""
        decode = from_stamped_msg if self.options.command_stamped else from_msg

        def callback(msg: Any) -> None:
            try:
                command = decode(msg)
                check_limits(command, *self.command_limits, MAX_COMMAND_FACTOR)
            except MessageRejected as err:
                self.rejections.reject(name, err.kind, str(err))
                return
            if request:
                robot.requests.append(command)
                robot.request_time_ns = self._now_ns()
            else:
                robot.command, robot.command_time_ns = command, self._now_ns()

        return callback

    @property
    def finished(self) -> bool:
        """``observe_ticks`` ticks done (0: never; the run stops from outside)."""
        return 0 < self.options.observe_ticks <= self.ticks

    def tick(self) -> None:
        """One control tick for every robot: never a label on stale data, never a missed catastrophe."""
        if self.node.stopping or self.finished:
            return
        self.ticks += 1
        now = self._now_ns()
        for robot in self.robots:
            self._tick(robot, now)

    def _tick(self, robot: ObservedRobot, now: int) -> None:
        catastrophe = robot.catastrophe.take()
        cleared = all(robot.catastrophe.armed)
        state = robot.state.latest(now, self.max_age_ns)
        stamp = robot.state.oldest_stamp_ns() if state is not None else None
        executed = self._executed(robot, now)
        replaced = is_replaced(executed, robot.requests, now - robot.request_time_ns, self.command_timeout_ns)
        record = robot.stepper.tick(state, executed, catastrophe, cleared, replaced)
        if catastrophe:
            # Disarm until the signal clears (the robot reset or freed): a bumper that stays true is one crash.
            robot.catastrophe.clear()
        if record is not None:
            robot.records += 1
            record.index, record.stamp_ns = robot.records, stamp or now
            self.on_record(robot.source, record)
        self._warn_stale(robot, state, now)

    def _executed(self, robot: ObservedRobot, now: int) -> tuple[float, float]:
        """The command the robot has been executing: the latest, unless none came for ``command_timeout_s``."""
        if robot.command is None or now - robot.command_time_ns > self.command_timeout_ns:
            return STOPPED
        return robot.command

    def _warn_stale(self, robot: ObservedRobot, state: Any, now: int) -> None:
        """Warn once per stretch of staleness (after the first fresh state; start-up is expected)."""
        if state is not None:
            robot.warned_stale = False
            return
        if robot.warned_stale or robot.stepper.last_fresh_state is None:
            return
        stale = robot.state.stale_topics(now, self.max_age_ns)
        where = robot.source or "/"
        self.node.get_logger().warning(f"observe {where}: stale or missing state on {stale}; not labelling")
        robot.warned_stale = True

    def counts(self) -> dict[str, int]:
        """Tick counters summed over the robots (diagnostics)."""
        totals: dict[str, int] = {}
        for robot in self.robots:
            for name, value in vars(robot.stepper.counters).items():
                totals[name] = totals.get(name, 0) + value
        return totals
