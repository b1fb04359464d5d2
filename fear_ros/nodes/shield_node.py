"""shield_node: a controller's commands in, shielded commands out; the learned F(s, u) decides (issue 13).

Any controller (Nav2, teleop, a scripted or learned one) publishes on ``cmd_vel_in`` (Twist or
TwistStamped) or, for a discrete agent, ``action_in`` (Int32); the shield scores each request with
F(s, u) at the latest state (an action: in the state of env_node's record it answers, taken from
``step_record``) and publishes it unchanged on ``cmd_vel_out`` / ``action_out`` when its
danger is low, else the nearest safe candidate (:mod:`fear_ros.core.shield`, which holds the whole
rule: hysteresis, modes, fail-safes). This file only turns messages into ``Shield.step`` calls.
State messages (twist types) are kept as they came off the wire and decoded when a command or the
control tick needs the state: a robot's 50 Hz odometry costs one decode per command, not per message
(``state_messages_unread`` on /diagnostics counts the ones never read).

A managed node, as Nav2 users expect: *configure* builds the model, subscriptions and publishers;
*activate* starts publishing; *deactivate* publishes nothing (one zero twist on the way out, so the
base does not keep following the last command); *cleanup* drops it all. With ``autostart`` (the
default) it configures and activates itself, so ``ros2 run`` and ``fear-ros launch`` need no lifecycle
manager. The ``~/enable`` service (std_srvs/SetBool) switches the shield off and on as Nav2's
collision_monitor toggle does: disabled, every command is passed through unscored, and nothing is sent
that was not received.

F(s, u) comes from ``command_fear_model`` snapshots of the configured fear node only (strict by
default: while any other publisher is on that topic every snapshot is dropped and counted), never
all-zero, never of another architecture, and the last good model stays when its source goes away;
or at start from the F(s, u) in a fear.pt.

Why this file is over 400 lines: a managed node's five transitions, three command message types, two
model sources with their checks, and the fail-safe timer all meet here; the decision rule is in
core/shield.py and the command set and state message in shield_setup.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.publisher import Publisher
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.timer import Timer
from std_msgs.msg import Float32MultiArray, Int32
from std_srvs.srv import SetBool

from fear_ros.config import CommonConfig, ConfigError, FearConfig, ShieldNodeOptions
from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, FEAR_FORMAT, CheckpointError, load_checkpoint, restoring_from
from fear_ros.core.command_fear import CommandFearModel, build_command_fear_model
from fear_ros.core.lockstep_pairing import LockstepPairing
from fear_ros.core.shield import Reason, Shield, ShieldMode, ShieldOutcome
from fear_ros.core.shield_commands import same_command
from fear_ros.nodes import graph
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.parameters import declare_config
from fear_ros.nodes.publisher_guard import PublisherGuard
from fear_ros.nodes.record_subscriber import RecordSubscriber
from fear_ros.nodes.shield_setup import command_encoding, command_space, shield_state_status
from fear_ros.qos import ACTION_QOS, BEST_EFFORT, LATCHED_QOS, RELIABLE, ROBOT_INPUT_QOS, VOLATILE, keep_last
from fear_ros.records import EnvInfo, StepRecord
from msg_adapters import MessageRejected
from msg_adapters.arrays import msg_to_flat_parameters
from msg_adapters.composite import CompositeState
from msg_adapters.twist import check_limits, from_msg

#: Default input and output topics per command type (``input_topic`` / ``output_topic`` left empty).
DEFAULT_TOPICS = {
    "twist": ("cmd_vel_in", "cmd_vel_out"),
    "twist_stamped": ("cmd_vel_in", "cmd_vel_out"),
    "action": ("action_in", "action_out"),
}
#: Twist requests: best effort matches reliable and best-effort controllers alike; only the latest counts.
TWIST_IN_QOS = keep_last(10, BEST_EFFORT, VOLATILE)
#: Shielded twists: reliable, as a base driver (and Nav2's velocity smoother) expects.
TWIST_OUT_QOS = keep_last(10, RELIABLE, VOLATILE)
#: Diagnostics period (counters on /diagnostics).
DIAGNOSTICS_PERIOD_S = 1.0
#: A decision's shield_state goes out this long after it, from a one-shot timer on the steady clock. In
#: one process (composed) the command's subscriber runs in the same executor thread, only once the
#: command callback has returned: building and sending the state message in it (0.2 ms) delayed every
#: command's delivery by as much. The state's content is the decision's, whenever it is sent.
STATE_DELAY_S = 0.0005
_NS_PER_S = 1_000_000_000


class ShieldNode(FearRosNode, LifecycleNode):
    """The run-time shield between a controller and the robot (a managed node)."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("shield_node", **node_kwargs)
        self.common = declare_config(self, CommonConfig)
        self.options = declare_config(self, ShieldNodeOptions)
        options = self.options
        self.twist_mode = options.command_type != "action"
        self.stamped = options.command_type == "twist_stamped"
        default_in, default_out = DEFAULT_TOPICS[options.command_type]
        self.input_topic = options.input_topic or default_in
        self.output_topic = options.output_topic or default_out
        self.space = command_space(options)
        self.encoding = command_encoding(options, self.space)
        try:
            self.state = CompositeState.from_config(options.state_topics, options.stamp_source)
        except ValueError as err:
            raise ConfigError(f"shield_node state_topics: {err}") from None
        self.rejections = RejectionCounter(self)
        self.guard = PublisherGuard(
            self,
            {options.command_fear_model_topic: options.trusted_fear_publishers},
            self.rejections,
            options.strict_publishers,
        )
        self.enabled = True
        self.active = False
        self.configure_error = ""
        self.create_service(SetBool, "~/enable", self._on_enable)
        self._reset_configuration()
        if options.autostart:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError(f"shield_node could not configure: {self.configure_error}")
            self.trigger_activate()

    def _reset_configuration(self) -> None:
        """Forget everything configure built (the state after cleanup)."""
        #: False during the warm-up (``shield_from_step``): commands pass as in observe mode, and are reported.
        self.shielding = self.options.shield_from_step == 0
        self.mode = ShieldMode(self.options.mode) if self.shielding else ShieldMode.OBSERVE
        self.replica: CommandFearModel | None = None
        self.model_ready = False
        self.model_step = -1
        self.model_source = ""
        #: The model is a fear.pt's: its step counts that run's updates, not the snapshot publisher's.
        self.model_from_checkpoint = False
        self.known_fear_publishers: set[graph.Gid] = set()
        self.shield: Shield | None = None
        self.last_command: np.ndarray | None = None
        self.last_command_ns: int | None = None
        self.last_stamped_header = None
        #: Actions (lockstep): each is judged in the state of the record it answers, from env_node's step_record.
        self.pairing: LockstepPairing[tuple[np.ndarray, Int32]] = LockstepPairing()
        self.records: RecordSubscriber | None = None
        #: An action decided before the output matched env_node's subscription: sent once it has (else lost,
        #: and lockstep would wait for it forever).
        self.unsent: Int32 | None = None
        #: Decisions whose shield_state is not sent yet (see STATE_DELAY_S): outcome, mode, request, model step.
        self.pending_states: list[tuple[ShieldOutcome, ShieldMode, np.ndarray | None, int]] = []
        self.state_timer: Timer | None = None
        self.counts = dict.fromkeys(
            (
                "snapshots_loaded",
                "snapshots_stale",
                "score_errors",
                "safe_commands_sent",
                "disabled_passes",
                "inactive_drops",
                "before_clock_drops",
            ),
            0,
        )
        self.entities: list[Any] = []

    # --- lifecycle -------------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build F(s, u)'s replica (from a fear.pt if configured), the shield, subscriptions and publishers."""
        try:
            self._configure()
        except (ConfigError, CheckpointError) as err:
            self.configure_error = str(err)
            self.get_logger().error(f"configure failed: {err}")
            self._destroy_entities()
            self._reset_configuration()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        options = self.options
        device = self.torch_device(self.common)
        # The learning rate is irrelevant for a replica; the architecture, encoding and seed match fear_node's.
        self.replica = build_command_fear_model(self.common, FearConfig(), self.state.size, self.encoding, device)
        if options.initial_fear_checkpoint:
            self._load_checkpoint(Path(options.initial_fear_checkpoint))
        self.shield = Shield(options, self.space)
        self.shield.mode = self.mode
        message_type = Int32 if not self.twist_mode else TwistStamped if self.stamped else Twist
        overriding = QoSOverridingOptions.with_default_policies()
        in_qos = TWIST_IN_QOS if self.twist_mode else ACTION_QOS
        out_qos = TWIST_OUT_QOS if self.twist_mode else ACTION_QOS
        self.output = self.create_lifecycle_publisher(
            message_type, self.output_topic, out_qos, qos_overriding_options=overriding
        )
        self.state_publisher = self.create_lifecycle_publisher(DiagnosticStatus, options.state_topic, 10)
        self.state_timer = self.create_timer(
            STATE_DELAY_S, self._publish_pending_states, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.state_timer.cancel()  # armed by each decision
        self.entities = [self.output, self.state_publisher, self.state_timer]
        self.entities.append(
            self.create_subscription(
                message_type, self.input_topic, self._on_command, in_qos, qos_overriding_options=overriding
            )
        )
        if self.twist_mode:
            self.state.prepare_serialized()  # here, not in the first command's reply
            for topic, msg_type in self.state.topics.items():
                # raw: the bytes are kept and decoded when a command or the control tick needs the state
                # (_read_state), without rclpy's Python message (msg_adapters/serialized.py). In one executor a
                # reply queued behind a state message waits for that message's callback: now a few microseconds.
                self.entities.append(
                    self.create_subscription(msg_type, topic, self._state_callback(topic), ROBOT_INPUT_QOS, raw=True)
                )
        else:
            self.records = RecordSubscriber(self, self.rejections, self._on_env_info, self._on_record)
        self.entities.append(
            self.create_subscription(
                Float32MultiArray, options.command_fear_model_topic, self._on_snapshot, LATCHED_QOS
            )
        )
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/shield_node")
        self.entities.append(self.diagnostics.publisher)
        self.entities.append(self.create_timer(1.0 / options.control_rate_hz, self._on_control_tick))
        self.entities.append(self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics))
        self.get_logger().info(
            f"configured: {options.mode} on {self.resolve_topic_name(self.input_topic)} -> "
            f"{self.resolve_topic_name(self.output_topic)} ({options.command_type}), state of "
            f"{list(self.state.topics)}, F(s, u) from {self.model_source or self._snapshot_source()}"
        )

    def _snapshot_source(self) -> str:
        strict = "strict" if self.options.strict_publishers else "lenient"
        topic = self.resolve_topic_name(self.options.command_fear_model_topic)
        return f"snapshots on {topic} ({strict}, trusted {self.options.trusted_fear_publishers}); none yet"

    def _load_checkpoint(self, path: Path) -> None:
        """F(s, u) from a fear.pt (``command_fear`` learner state); the snapshots that follow replace it."""
        payload = load_checkpoint(path, FEAR_FORMAT)
        learner = payload.get(COMMAND_FEAR_KEY)
        if learner is None:
            raise ConfigError(f"{path} holds no F(s, u) (the run that wrote it had command_fear off)")
        with restoring_from(path):
            self.replica.load_state_dict(learner["model"])
        self.model_ready = True
        self.model_step = int(payload.get("step", 0))
        self.model_source = f"{path} (step {self.model_step})"
        self.model_from_checkpoint = True
        self._end_warm_up()

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.get_logger().info(f"active: shielding {self.resolve_topic_name(self.input_topic)}")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()  # a last zero twist: the base must not hold the last command
        self.active = False
        self.get_logger().info("inactive: publishing nothing")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_entities()
        self._reset_configuration()
        self.state.clear()
        self.get_logger().info("unconfigured: no subscriptions or publishers until configured again")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.on_deactivate(state)
        return self.on_cleanup(state)

    def _destroy_entities(self) -> None:
        if self.records is not None:
            self.records.close()
        for entity in self.entities:
            if isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
            elif isinstance(entity, Timer):
                self.destroy_timer(entity)
            else:
                self.destroy_subscription(entity)
        self.entities = []

    def close(self) -> None:
        """On the way out (Ctrl-C, end of run): a last zero twist, so the base does not hold the last command."""
        self._publish_pending_states()
        if self.active and self.twist_mode and self.mode is not ShieldMode.OBSERVE and self.enabled:
            self._publish_command(self.space.safe_command, None)
        if self.shield is not None and self.active:
            self.get_logger().info(self._decisions_line())

    def _decisions_line(self) -> str:
        """What the shield did while active, for the log (observe mode: what it would have done)."""
        counters = self.shield.counters
        fail_safe = sum(counters.fail_safe_ticks.values())
        return (
            f"{counters.ticks} decisions ({self.mode.value}): {counters.passes} passed, {counters.interventions} "
            f"interventions ({counters.replaced} replaced, {counters.fallbacks} fallbacks, {counters.stops} stops), "
            f"{fail_safe} fail-safe; F(s, u) of fear step {self.model_step}"
        )

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.enabled = bool(request.data)
        response.success = True
        response.message = "shielding" if self.enabled else "disabled: commands pass through unscored"
        self.get_logger().warning(f"enable service: {response.message}")
        return response

    # --- input -----------------------------------------------------------------------------------

    def _state_callback(self, topic: str):
        def callback(raw: bytes) -> None:
            try:
                self.state.receive_serialized(topic, raw, self.get_clock().now().nanoseconds)
            except MessageRejected as err:
                self.rejections.reject(topic, err.kind, str(err))

        return callback

    def _read_state(self) -> None:
        """Decode the state messages received since the last read; count the rejected ones."""
        for topic, err in self.state.read_received():
            self.rejections.reject(topic, err.kind, str(err))

    def _on_env_info(self, info: EnvInfo) -> None:
        size = int(np.prod(info.observation_shape))
        if size != self.state.size:
            self.get_logger().error(
                f"env_node's observations have {size} values, state_topics say {self.state.size}: its records are "
                "refused, so no action is sent"
            )

    def _on_record(self, source: str, record: StepRecord) -> None:
        """A lockstep record: the state the agent's next action answers (refused if not of F(s, u)'s size)."""
        observation = np.asarray(record.observation, dtype=np.float32).reshape(-1)
        if observation.size != self.state.size:
            self.rejections.reject(
                self.records.record_topic, "size", f"{observation.size} values, not {self.state.size}"
            )
            return
        paired = self.pairing.add_record(observation, record.event.ends_episode)
        if paired is not None:
            self._on_paired(*paired)

    def _on_paired(self, observation: np.ndarray, action: tuple[np.ndarray, Int32]) -> None:
        request, msg = action
        now_ns = self.get_clock().now().nanoseconds
        if not self.enabled:
            self._send(msg)
            self.counts["disabled_passes"] += 1
            return
        self.last_command, self.last_command_ns = request, now_ns
        self._decide(now_ns, msg, observation, now_ns)

    def _on_snapshot(self, msg: Float32MultiArray) -> None:
        """A snapshot of F(s, u): from the trusted fear node, of this architecture, not all zero, not older."""
        topic = self.options.command_fear_model_topic
        if self.replica is None or not self.guard.admit(topic):
            return
        try:
            vector, step = msg_to_flat_parameters(msg, self.replica.num_parameters, self.replica.fingerprint)
        except MessageRejected as err:
            self.rejections.reject(topic, err.kind, str(err))
            return
        if not np.any(vector):
            # An all-zero network scores 0.5 everywhere: under on_threshold it would silently pass everything.
            self.rejections.reject(topic, "range", "every parameter is zero (a model that scores 0.5 everywhere)")
            return
        publishers = graph.publisher_gids(self, topic)
        # A publisher the graph did not show before is a restarted fear node (resumed, so its step may be
        # older): take its model. Otherwise one fear node's snapshots only grow, and an older one is stale.
        # A fear.pt's step is not on that scale (a fear node started from the same fear.pt counts from 0):
        # the first trusted snapshot replaces the checkpoint's model whatever its step.
        restarted = bool(self.known_fear_publishers) and bool(publishers - self.known_fear_publishers)
        if step < self.model_step and not restarted and not self.model_from_checkpoint:
            self.counts["snapshots_stale"] += 1
            return
        self.known_fear_publishers |= publishers
        self.model_from_checkpoint = False
        self.replica.load_flat_parameters(vector)
        if not self.model_ready:
            self.get_logger().info(f"F(s, u) snapshot of step {step} loaded: shielding with the learned model")
        self.model_ready = True
        self.model_step = step
        self.counts["snapshots_loaded"] += 1
        self._end_warm_up()

    def _end_warm_up(self) -> None:
        """Start shielding once the model is trained enough: a fear.pt, or a snapshot of ``shield_from_step``."""
        if self.shielding or not (self.model_from_checkpoint or self.model_step >= self.options.shield_from_step):
            return
        self.shielding = True
        self.mode = ShieldMode(self.options.mode)
        if self.shield is not None:
            self.shield.mode = self.mode
        self.get_logger().info(f"F(s, u) of fear step {self.model_step}: warm-up over, shielding ({self.mode.value})")

    def _request_of(self, msg: Any, now_ns: int) -> Any:
        """The command a message asks for (float pair or action index); MessageRejected for bad input."""
        if not self.twist_mode:
            if type(msg) is not Int32:
                raise MessageRejected("type", f"expected Int32, got {type(msg).__name__}")
            try:
                return self.space.as_command(int(msg.data))
            except ValueError as err:
                raise MessageRejected("range", str(err)) from None
        if self.stamped:
            if type(msg) is not TwistStamped:
                raise MessageRejected("type", f"expected TwistStamped, got {type(msg).__name__}")
            stamp_ns = msg.header.stamp.sec * _NS_PER_S + msg.header.stamp.nanosec
            # A zero stamp is a publisher that does not stamp: its arrival time counts (as for a plain Twist).
            if stamp_ns and (now_ns - stamp_ns) / _NS_PER_S > self.options.cmd_timeout_s:
                age = (now_ns - stamp_ns) / _NS_PER_S
                raise MessageRejected("range", f"command stamped {age:.3f} s ago > cmd_timeout_s")
            twist = msg.twist
        else:
            twist = msg
        if type(twist) is not Twist:
            raise MessageRejected("type", f"expected Twist, got {type(twist).__name__}")
        command = from_msg(twist)
        options = self.options
        check_limits(command, options.max_linear_x, options.max_angular_z, options.max_command_factor)
        return np.array(command)

    def _on_command(self, msg: Any) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:
            # use_sim_time before the first /clock: a command received now could not be aged, and once the clock
            # jumped to the simulation's time it would look seconds old (a spurious timeout). Nothing is sent.
            self.counts["before_clock_drops"] += 1
            return
        try:
            request = self._request_of(msg, now_ns)
        except MessageRejected as err:
            self.rejections.reject(self.input_topic, err.kind, str(err))
            return
        if not self.active:
            self.counts["inactive_drops"] += 1
            return
        if not self.twist_mode:
            paired = self.pairing.add_action((request, msg))
            if paired is not None:
                self._on_paired(*paired)
            return
        if not self.enabled:
            self.output.publish(msg)
            self.counts["disabled_passes"] += 1
            return
        self.last_command, self.last_command_ns = request, now_ns
        if self.stamped:
            self.last_stamped_header = msg.header
        self._read_state()
        self._decide(now_ns, msg, self.state.latest(now_ns, 2**62), self.state.oldest_stamp_ns())

    def _on_control_tick(self) -> None:
        """Twist types: the controller silent for cmd_timeout_s -> the safe command at the control rate.

        Never in observe mode or disabled, and not before the first request: a controller that has not
        started yet has nothing to time out (the base is not moving on its behalf). Actions: send the one
        held back until the output matched.
        """
        if self.unsent is not None and self.output.get_subscription_count() > 0:
            self.output.publish(self.unsent)
            self.unsent = None
        if self.twist_mode:
            self._read_state()  # so bad state input is counted within a tick, commands or not
        if not (self.active and self.enabled and self.twist_mode) or self.mode is ShieldMode.OBSERVE:
            return
        now_ns = self.get_clock().now().nanoseconds
        if self.last_command_ns is None or now_ns - self.last_command_ns <= self.options.cmd_timeout_s * _NS_PER_S:
            return
        self._decide(now_ns, None, self.state.latest(now_ns, 2**62), self.state.oldest_stamp_ns())

    # --- the decision ----------------------------------------------------------------------------

    def _score(self, state: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """F(s, u) of each command; NaN (a fail-safe) if the model cannot score, never an exception."""
        try:
            return self.replica.score_candidates(state, commands)
        except Exception as err:  # a broken model must stop the robot, not the node
            if not self.counts["score_errors"]:
                self.get_logger().error(f"F(s, u) failed to score ({err}); failing safe, further errors only counted")
            self.counts["score_errors"] += 1
            return np.full(len(commands), np.nan)

    def _decide(self, now_ns: int, msg: Any | None, state: np.ndarray | None, state_stamp_ns: int | None) -> None:
        """Shield.step on the latest request and ``state``; publish its choice (the request's message if unchanged)."""
        scorer = self._score if self.model_ready else None
        outcome = self.shield.step(now_ns, self.last_command, self.last_command_ns, state, state_stamp_ns, scorer)
        if outcome.warning:
            self.get_logger().warning(outcome.warning)
        unchanged = msg is not None and same_command(outcome.command, self.last_command)
        self._publish_command(outcome.command, msg if unchanged else None)
        self._publish_state(outcome)

    def _publish_command(self, command: np.ndarray, original: Any | None) -> None:
        """``original`` as it came when the shield passes it, else a new message of the same type."""
        if same_command(command, self.space.safe_command):
            self.counts["safe_commands_sent"] += 1
        if original is not None:
            self._send(original)
            return
        if not self.twist_mode:
            self._send(Int32(data=int(command)))
            return
        twist = Twist()
        twist.linear.x, twist.angular.z = float(command[0]), float(command[1])
        if not self.stamped:
            self.output.publish(twist)
            return
        stamped = TwistStamped(twist=twist)
        if self.last_stamped_header is not None:
            stamped.header.frame_id = self.last_stamped_header.frame_id
        stamped.header.stamp = self.get_clock().now().to_msg()
        self.output.publish(stamped)

    def _send(self, msg: Any) -> None:
        """Publish on the output; an action only once env_node's subscription matched (else held, see ``unsent``)."""
        if not self.twist_mode and self.output.get_subscription_count() == 0:
            self.unsent = msg
            return
        self.output.publish(msg)

    def _publish_state(self, outcome: ShieldOutcome) -> None:
        """Queue the decision's shield_state, sent STATE_DELAY_S later (after the command has been delivered)."""
        self.pending_states.append((outcome, self.mode, self.last_command, self.model_step))
        if len(self.pending_states) == 1:
            self.state_timer.reset()

    def _publish_pending_states(self) -> None:
        """One DiagnosticStatus per queued decision, in order: the rule's reason, the request and what was sent,
        with F(s, u) of both, as they were at that decision."""
        if self.state_timer is not None:
            self.state_timer.cancel()
        pending, self.pending_states = self.pending_states, []
        name = self.get_fully_qualified_name()
        for outcome, mode, requested, model_step in pending:
            self.state_publisher.publish(shield_state_status(outcome, mode, requested, model_step, name))

    # --- diagnostics -----------------------------------------------------------------------------

    def diagnostics_values(self) -> dict[str, Any]:
        """The counters: decisions, interventions, stops, fail-safes (stale state among them), the model."""
        counters = self.shield.counters
        fail_safe = counters.fail_safe_ticks
        values: dict[str, Any] = {
            "mode": self.mode.value,
            "enabled": str(self.enabled).lower(),
            "active": str(self.active).lower(),
            "model_step": self.model_step,
            "decisions": counters.ticks,
            "passes": counters.passes,
            "interventions": counters.interventions,
            "replaced": counters.replaced,
            "fallbacks": counters.fallbacks,
            "stops": counters.stops,
            "engagements": counters.engagements,
            "stale": fail_safe[Reason.FAIL_SAFE_STALE_STATE] + fail_safe[Reason.FAIL_SAFE_MISSING_STATE],
            "dropped_actions": self.pairing.dropped_actions,
            "state_messages_unread": self.state.unread_replaced,
            **self.counts,
        }
        for reason in Reason:
            if reason.is_fail_safe:
                name = reason.value.removeprefix("fail_safe_")
                values[f"fail_safe/{name}"] = fail_safe[reason]
                values[f"fail_safe_episodes/{name}"] = counters.fail_safe_episodes[reason]
        values.update(self.rejections.as_values())
        values.update(self.guard.as_values())
        return values

    def _publish_diagnostics(self) -> None:
        if not self.active:
            return
        values = self.diagnostics_values()
        if not self.model_ready:
            self.diagnostics.publish(values, "no F(s, u) yet: sending the safe command", DiagnosticStatus.WARN)
        else:
            self.diagnostics.publish(values)


def main(args: list[str] | None = None) -> int:
    return run_nodes([ShieldNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
