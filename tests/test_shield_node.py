"""shield_node over real DDS, with a hand-made F(s, u): pass-through, replacement, lifecycle, enable, fail-safes,
a rogue snapshot and rogue commands, and fuzzed input on every subscription.

F(s, u) is a real CommandFearModel whose weights are set by hand: one hidden unit
``h = relu(s + linear_x / 0.5 - 1.5)`` and a logit ``40 h - 5``. With the obstacle reading ``s = 0`` every
command is safe (F = sigmoid(-5) = 0.0067); with ``s = 1`` a command faster than 0.25 m/s is dangerous
(0.5 m/s: sigmoid(15) = 1.0; 0.375 m/s: sigmoid(5) = 0.993) and 0.25 m/s or slower is safe, so the
nearest safe candidate of a 0.5 m/s request is the request halved.
"""

from __future__ import annotations

import math
import re
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, TwistStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float32MultiArray, Int32, String, UInt8MultiArray
from std_srvs.srv import SetBool

from fear_ros import topics
from fear_ros.config import ConfigError, ShieldNodeOptions
from fear_ros.core.checkpoint import save_fear_checkpoint
from fear_ros.core.command_fear import CommandEncoding, CommandFearModel
from fear_ros.core.shield import Reason
from fear_ros.nodes.diagnostics import status_values
from fear_ros.nodes.publisher_guard import UNTRUSTED
from fear_ros.nodes.shield_node import ShieldNode, command_encoding, command_space
from fear_ros.qos import LATCHED_QOS, STEP_QOS
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters import KINDS
from msg_adapters.arrays import flat_parameters_to_msg, from_array
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg

OBSTACLE = "obstacle"
STATE_TOPICS = f'[{{"topic": "{OBSTACLE}", "type": "std_msgs/Float32MultiArray", "size": 1}}]'
ENCODING = CommandEncoding.twist(0.5, 1.0)
SAFE, DANGEROUS, HALF_DANGEROUS = 1 / (1 + math.exp(5)), 1 / (1 + math.exp(-15)), 1 / (1 + math.exp(-5))
FAST, HALF, STOP = (0.5, 0.0), (0.25, 0.0), (0.0, 0.0)


def hand_made_model(nan: bool = False) -> CommandFearModel:
    """F(s, u) of the module docstring; ``nan``: finite weights whose output is NaN for forward commands
    (the hidden unit overflows to inf for linear_x >= 0.25 m/s, and its output weight 0 makes 0 * inf)."""
    model = CommandFearModel(1, ENCODING, [2], 1e-3, 0, torch.device("cpu"))
    # Inputs [s, linear_x / 0.5, angular_z / 1.0]; parameters W1 (2x3), b1 (2), W2 (1x2), b2 (1).
    w1, b1, w2, b2 = [[1, 1, 0], [0, 0, 0]], [-1.5, 0], [[40, 0]], [-5]
    if nan:
        w1, b1, w2, b2 = [[0, 3e38, 0], [0, 0, 0]], [3e38, 0], [[0, 0]], [0]
    vector = np.concatenate([np.ravel(w1), b1, np.ravel(w2), b2]).astype(np.float32)
    model.load_flat_parameters(vector)
    return model


def test_the_hand_made_model_scores_as_the_docstring_says():
    model = hand_made_model()
    scores = model.score_candidates(np.array([1.0]), np.array([FAST, (0.375, 0.0), HALF, (0.0, 0.5)]))
    np.testing.assert_allclose(scores, [DANGEROUS, HALF_DANGEROUS, SAFE, SAFE], rtol=1e-5)
    np.testing.assert_allclose(model.score_candidates(np.array([0.0]), np.array([FAST])), [SAFE], rtol=1e-5)
    nan = hand_made_model(nan=True).score_candidates(np.array([0.0]), np.array([FAST, HALF, STOP]))
    assert np.isnan(nan[:2]).all() and nan[2] == 0.5


# --- the command space and encoding from options ------------------------------------------------


def test_discrete_options_give_the_action_set_with_the_tables_stop_as_safe_action():
    table = "[[0.25, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 0.0]]"
    space = command_space(ShieldNodeOptions(command_type="action", twist_table=table))
    assert space.num_actions == 4 and int(space.safe_command) == 3 and space.escape_actions() == (1, 2)
    assert command_encoding(ShieldNodeOptions(), command_space(ShieldNodeOptions())) == CommandEncoding.twist(0.5, 1)
    assert command_encoding(ShieldNodeOptions(command_type="action"), space) == CommandEncoding.discrete(4)
    plain = command_space(ShieldNodeOptions(command_type="action", num_actions=2, safe_action=0))
    assert plain.num_actions == 2 and plain.twists is None


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"num_actions": 0}, "needs num_actions or a twist_table"),
        ({"num_actions": 3, "twist_table": "[[0.0, 0.0], [0.1, 0.0]]"}, "disagrees with the twist table"),
        ({"num_actions": 2}, "there is no twist_table"),
        ({"twist_table": "[[0.1, 0.0]]"}, "no [0, 0] entry"),
        ({"num_actions": 2, "safe_action": 2}, "outside [0, 2)"),
    ],
)
def test_unusable_discrete_options_are_one_clear_config_error(changes, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        command_space(ShieldNodeOptions(command_type="action", **changes))


# --- the node over real DDS ---------------------------------------------------------------------


def write_params(path: Path, **shield) -> Path:
    values = {
        "hidden_sizes": [2],
        "state_topics": STATE_TOPICS,
        "stamp_source": "receive",
        "max_linear_x": 0.5,
        "max_angular_z": 1.0,
        "on_threshold": 0.5,
        "off_threshold": 0.4,
        "max_state_age_s": 30.0,
        "cmd_timeout_s": 30.0,
        "control_rate_hz": 20.0,
        **shield,
    }
    path.write_text(yaml.safe_dump({"/**/shield_node": {"ros__parameters": values}}))
    return path


class Ros:
    """One rclpy context and executor per test: the shield, a stand-in fear node, a controller, a robot."""

    def __init__(self, params: Path) -> None:
        rclpy.init(args=["test", "--ros-args", "--params-file", str(params)])
        self.executor = SingleThreadedExecutor()
        self.shield: ShieldNode | None = None
        self.outputs: list = []
        self.states: list[dict[str, str]] = []
        self.diagnostics: list[dict[str, str]] = []

    def start(self, output_type: type = Twist, output_topic: str = "cmd_vel_out") -> ShieldNode:
        self.shield = ShieldNode()
        self.executor.add_node(self.shield)
        self.fear = self.node("fear_node")
        self.snapshots = self.fear.create_publisher(Float32MultiArray, topics.COMMAND_FEAR_MODEL, LATCHED_QOS)
        self.controller = self.node("controller")
        self.robot = self.node("robot")
        self.sensor = self.robot.create_publisher(Float32MultiArray, OBSTACLE, 10)
        self.robot.create_subscription(output_type, output_topic, self.outputs.append, 10)
        self.robot.create_subscription(DiagnosticStatus, "shield_state", self._on_state, 10)
        self.robot.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, 10)
        return self.shield

    def _on_state(self, msg: DiagnosticStatus) -> None:
        self.states.append({"message": msg.message, "level": msg.level, **status_values(msg)})

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics += [status_values(s) for s in msg.status if s.name == "fear_ros/shield_node"]

    def node(self, name: str):
        node = rclpy.create_node(name)
        self.executor.add_node(node)
        return node

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "timed out"
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        for node in self.executor.get_nodes():
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()

    # --- what the test does ---

    def publish_model(self, model: CommandFearModel, step: int = 100, publisher=None) -> None:
        publisher = publisher or self.snapshots
        self.spin_until(lambda: publisher.get_subscription_count() >= 1)
        publisher.publish(flat_parameters_to_msg(model.flat_parameters(), step, model.fingerprint))

    def obstacle(self, value: float) -> None:
        self.spin_until(lambda: self.sensor.get_subscription_count() >= 1)
        self.sensor.publish(from_array(np.array([value], np.float32)))
        stored = self.shield.state._readings
        before = stored[OBSTACLE].stamp_ns if OBSTACLE in stored else -1
        self.spin_until(lambda: OBSTACLE in stored and stored[OBSTACLE].stamp_ns > before)

    def command_publisher(self, node=None, msg_type: type = Twist, topic: str = "cmd_vel_in"):
        publisher = (node or self.controller).create_publisher(msg_type, topic, 10)
        self.spin_until(lambda: publisher.get_subscription_count() >= 1)
        # The robot hears the shield before the first command goes out (nothing is lost to discovery).
        self.spin_until(lambda: self.shield.output.get_subscription_count() >= 1)
        return publisher

    def request(self, publisher, linear_x: float, angular_z: float = 0.0, **extra) -> Twist:
        """Publish a command and return what the shield sent for it."""
        msg = twist(linear_x, angular_z, **extra)
        count = len(self.outputs)
        publisher.publish(msg)
        self.spin_until(lambda: len(self.outputs) > count)
        return self.outputs[-1]


def twist(linear_x: float, angular_z: float = 0.0, linear_y: float = 0.0) -> Twist:
    msg = Twist()
    msg.linear.x, msg.angular.z, msg.linear.y = float(linear_x), float(angular_z), float(linear_y)
    return msg


def pair(msg: Twist) -> tuple[float, float]:
    return (round(msg.linear.x, 6), round(msg.angular.z, 6))


@pytest.fixture
def make_ros(tmp_path) -> Iterator[Callable[..., Ros]]:
    made: list[Ros] = []

    def make(**shield) -> Ros:
        ros = Ros(write_params(tmp_path / "params.yaml", **shield))
        made.append(ros)
        return ros

    yield make
    for ros in made:
        ros.close()


@pytest.fixture
def make_shielding(make_ros) -> Callable[..., Ros]:
    """``make_shielding(**shield)``: make_ros(**shield), started, the hand-made model loaded, a controller on."""

    def make(**shield_options) -> Ros:
        ros = make_ros(**shield_options)
        shield = ros.start()
        ros.publish_model(hand_made_model())
        ros.spin_until(lambda: shield.model_ready)
        ros.cmd = ros.command_publisher()
        return ros

    return make


@pytest.fixture
def shielding(make_shielding) -> Ros:
    """A configured, active shield with the hand-made model loaded and a controller connected."""
    return make_shielding()


def test_a_safe_command_passes_unchanged_and_a_dangerous_one_becomes_the_nearest_safe_candidate(shielding):
    ros = shielding
    ros.obstacle(0.0)
    sent = ros.request(ros.cmd, *FAST, linear_y=0.2)
    assert pair(sent) == FAST and sent.linear.y == pytest.approx(0.2), "passed as it came, every field"
    ros.obstacle(1.0)
    sent = ros.request(ros.cmd, *FAST, linear_y=0.2)
    assert pair(sent) == HALF and sent.linear.y == 0.0
    ros.spin_until(lambda: len(ros.states) >= 2)
    passed, replaced = ros.states[-2:]
    assert passed["reason"] == "pass" and passed["level"] == DiagnosticStatus.OK
    assert float(passed["requested_danger"]) == pytest.approx(SAFE, abs=1e-4)
    assert replaced["reason"] == "replaced" and replaced["intervened"] == "true"
    assert replaced["level"] == DiagnosticStatus.WARN and replaced["sent"] == "0.2500 0.0000"
    assert float(replaced["requested_danger"]) == pytest.approx(DANGEROUS, abs=1e-4)
    assert float(replaced["sent_danger"]) == pytest.approx(SAFE, abs=1e-4)
    counters = ros.shield.shield.counters
    assert (counters.passes, counters.replaced, counters.interventions) == (1, 1, 1)


def test_each_decisions_state_is_sent_after_its_command_with_the_values_of_that_decision(shielding):
    """shield_state goes out a moment after the command (a composed subscriber of the command is not held
    up by it): one per decision, in order, as it was when decided, and none is lost to a deactivation."""
    ros, shield = shielding, shielding.shield
    ros.obstacle(1.0)
    # Two decisions with no spin between them: their states wait, the commands do not.
    shield._on_command(twist(*FAST))
    shield._on_command(twist(0.375, 0.0))
    assert len(shield.pending_states) == 2
    shield.model_step = 7  # what changes after a decision must not show in its state
    shield.trigger_deactivate()
    ros.spin_until(lambda: len(ros.states) >= 2)
    ros.spin_for(0.1)
    assert [state["requested"] for state in ros.states] == ["0.5000 0.0000", "0.3750 0.0000"]
    assert [state["model_step"] for state in ros.states] == ["100", "100"]
    assert [state["reason"] for state in ros.states] == ["replaced", "replaced"]
    assert [state["sent"] for state in ros.states] == ["0.2500 0.0000", "0.2812 0.0000"]  # HALF; 0.375 x 0.75
    assert not shield.pending_states


def test_observe_mode_passes_everything_and_reports_what_filter_would_send(make_shielding):
    ros = make_shielding(mode="observe")
    cmd = ros.cmd
    ros.obstacle(1.0)
    assert pair(ros.request(cmd, *FAST)) == FAST
    ros.spin_until(lambda: ros.states)
    state = ros.states[-1]
    assert state["message"] == "observe: would replaced" and state["chosen"] == "0.2500 0.0000"
    assert state["would_intervene"] == "true" and state["intervened"] == "false" and state["sent"] == "0.5000 0.0000"
    assert float(state["sent_danger"]) == pytest.approx(DANGEROUS, abs=1e-4)


def test_during_the_warm_up_commands_pass_until_a_snapshot_of_shield_from_step(make_ros):
    """An untrained F(s, u) must not pick the data it learns from: pass (and report) until fear step 500."""
    ros = make_ros(shield_from_step=500)
    shield = ros.start()
    ros.publish_model(hand_made_model(), step=100)
    ros.spin_until(lambda: shield.model_ready)
    cmd = ros.command_publisher()
    ros.obstacle(1.0)
    assert pair(ros.request(cmd, *FAST)) == FAST, "warm-up: a dangerous command still passes"
    ros.spin_until(lambda: ros.states)
    assert ros.states[-1]["message"] == "observe: would replaced"
    ros.publish_model(hand_made_model(), step=500)
    ros.spin_until(lambda: shield.model_step == 500)
    assert pair(ros.request(cmd, *FAST)) == HALF, "shielding once the model is of step 500"


def test_stop_only_mode_stops_instead_of_a_dangerous_command(make_shielding):
    ros = make_shielding(mode="stop_only")
    cmd = ros.cmd
    ros.obstacle(1.0)
    assert pair(ros.request(cmd, *FAST)) == STOP
    assert pair(ros.request(cmd, *HALF)) == HALF  # at F = 0.0067 it passes, hysteresis released (<= off)


def test_without_a_model_the_shield_sends_the_safe_command(make_ros):
    ros = make_ros()
    ros.start()
    cmd = ros.command_publisher()
    ros.obstacle(0.0)
    assert pair(ros.request(cmd, *HALF)) == STOP
    assert ros.shield.shield.counters.fail_safe_ticks[Reason.FAIL_SAFE_NO_MODEL] == 1
    ros.spin_until(lambda: ros.states)
    assert ros.states[-1]["reason"] == "fail_safe_no_model" and ros.states[-1]["level"] == DiagnosticStatus.ERROR


def test_missing_and_stale_state_and_a_nan_score_each_send_the_safe_command(make_shielding):
    ros = make_shielding(max_state_age_s=0.3)
    shield, cmd = ros.shield, ros.cmd
    assert pair(ros.request(cmd, *HALF)) == STOP  # no state yet
    ros.obstacle(0.0)
    assert pair(ros.request(cmd, *HALF)) == HALF  # fresh: passes
    ros.spin_for(0.4)
    assert pair(ros.request(cmd, *HALF)) == STOP  # the reading is 0.4 s old > 0.3 s
    ros.obstacle(0.0)
    nan = hand_made_model(nan=True)
    ros.publish_model(nan, step=200)
    ros.spin_until(lambda: shield.model_step == 200)
    assert pair(ros.request(cmd, *HALF)) == STOP
    ticks = shield.shield.counters.fail_safe_ticks
    assert ticks[Reason.FAIL_SAFE_MISSING_STATE] == ticks[Reason.FAIL_SAFE_STALE_STATE] == 1
    assert ticks[Reason.FAIL_SAFE_NAN_SCORE] == 1
    assert shield.diagnostics_values()["stale"] == 2


def test_no_command_for_cmd_timeout_s_sends_the_safe_command_at_the_control_rate(make_shielding):
    ros = make_shielding(cmd_timeout_s=0.2, control_rate_hz=20.0)
    shield, cmd = ros.shield, ros.cmd
    ros.obstacle(0.0)
    assert pair(ros.request(cmd, *HALF)) == HALF
    count = len(ros.outputs)
    ros.spin_until(lambda: len(ros.outputs) >= count + 3)
    assert all(pair(msg) == STOP for msg in ros.outputs[count:])
    assert shield.shield.counters.fail_safe_episodes[Reason.FAIL_SAFE_COMMAND_TIMEOUT] >= 1
    # A fresh request is shielded again at once (timer stops may still be on their way: wait for it).
    cmd.publish(twist(*HALF))
    ros.spin_until(lambda: pair(ros.outputs[-1]) == HALF)


def test_on_sim_time_a_command_before_the_first_clock_is_dropped_not_aged(make_ros):
    """A fleet's shield can hear its controller before /clock runs. Stamped at time 0, that command looked seconds
    old once the clock jumped to the simulation's time, and the first control tick sent a spurious timeout stop."""
    ros = make_ros(use_sim_time=True, cmd_timeout_s=0.5, control_rate_hz=20.0)
    shield = ros.start()
    ros.publish_model(hand_made_model())
    ros.spin_until(lambda: shield.model_ready)
    cmd = ros.command_publisher()
    cmd.publish(twist(*HALF))
    ros.spin_until(lambda: shield.counts["before_clock_drops"] == 1)
    clock = ros.node("simulator").create_publisher(Clock, "/clock", 10)
    ros.spin_until(lambda: clock.get_subscription_count() >= 1)

    def advance(seconds: float) -> None:  # the shield's 20 Hz control timer fires on each step of the clock
        clock.publish(Clock(clock=Time(seconds=seconds).to_msg()))
        ros.spin_until(lambda: shield.get_clock().now().nanoseconds >= round(seconds * 1e9))

    for tick in range(5):  # the simulation has run for 5 s when its clock reaches the shield
        advance(5.0 + 0.05 * tick)
    ros.spin_for(0.2)
    assert not ros.outputs  # nothing was judged or sent for the command before the clock
    assert shield.shield.counters.fail_safe_episodes[Reason.FAIL_SAFE_COMMAND_TIMEOUT] == 0
    ros.spin_until(lambda: ros.sensor.get_subscription_count() >= 1)
    ros.sensor.publish(from_array(np.array([0.0], np.float32)))  # a safe state, read on the next control tick
    ticks = iter(range(5, 200))
    ros.spin_until(lambda: OBSTACLE in shield.state._readings or advance(5.0 + 0.05 * next(ticks)))
    assert pair(ros.request(cmd, *HALF)) == HALF  # on the clock, commands are shielded as ever


def change_state(ros: Ros, client, transition: int) -> None:
    future = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
    ros.spin_until(future.done)
    assert future.result().success


def lifecycle_state(ros: Ros, client) -> str:
    future = client.call_async(GetState.Request())
    ros.spin_until(future.done)
    return future.result().current_state.label


def test_lifecycle_transitions_over_dds_inactive_publishes_nothing(shielding):
    ros = shielding
    manager = ros.node("lifecycle_manager")
    changer = manager.create_client(ChangeState, "/shield_node/change_state")
    getter = manager.create_client(GetState, "/shield_node/get_state")
    ros.spin_until(lambda: changer.service_is_ready() and getter.service_is_ready())
    assert lifecycle_state(ros, getter) == "active"
    ros.obstacle(0.0)
    assert pair(ros.request(ros.cmd, *HALF)) == HALF

    change_state(ros, changer, Transition.TRANSITION_DEACTIVATE)
    assert lifecycle_state(ros, getter) == "inactive"
    ros.spin_until(lambda: pair(ros.outputs[-1]) == STOP)  # the one zero twist on the way out
    count, states = len(ros.outputs), len(ros.states)
    for _ in range(5):
        ros.cmd.publish(twist(*HALF))
    ros.spin_until(lambda: ros.shield.counts["inactive_drops"] == 5)
    ros.spin_for(0.3)
    assert len(ros.outputs) == count and len(ros.states) == states

    change_state(ros, changer, Transition.TRANSITION_ACTIVATE)
    assert pair(ros.request(ros.cmd, *HALF)) == HALF

    change_state(ros, changer, Transition.TRANSITION_DEACTIVATE)
    change_state(ros, changer, Transition.TRANSITION_CLEANUP)
    assert lifecycle_state(ros, getter) == "unconfigured"
    ros.spin_until(lambda: ros.cmd.get_subscription_count() == 0)
    assert ros.shield.replica is None and not ros.shield.model_ready

    change_state(ros, changer, Transition.TRANSITION_CONFIGURE)
    change_state(ros, changer, Transition.TRANSITION_ACTIVATE)
    # Configured afresh: the latched snapshot arrives again, the state has to be read again.
    ros.spin_until(lambda: ros.shield.model_ready and ros.cmd.get_subscription_count() >= 1)
    ros.obstacle(1.0)
    assert pair(ros.request(ros.cmd, *FAST)) == HALF


def test_the_enable_service_switches_shielding_off_to_pass_through_and_back(shielding):
    ros = shielding
    client = ros.node("operator").create_client(SetBool, "/shield_node/enable")
    ros.spin_until(client.service_is_ready)
    ros.obstacle(1.0)

    def enable(value: bool) -> str:
        future = client.call_async(SetBool.Request(data=value))
        ros.spin_until(future.done)
        assert future.result().success
        return future.result().message

    assert "pass through" in enable(False)
    assert pair(ros.request(ros.cmd, *FAST)) == FAST  # dangerous, but disabled: unscored
    assert ros.shield.counts["disabled_passes"] == 1
    enable(True)
    assert pair(ros.request(ros.cmd, *FAST)) == HALF


def test_a_rogue_all_zero_snapshot_and_fake_commands_do_not_switch_the_shield_off(shielding):
    ros = shielding
    shield = ros.shield
    good = shield.replica.flat_parameters().copy()
    rogue = ros.node("rogue")
    fake_model = rogue.create_publisher(Float32MultiArray, topics.COMMAND_FEAR_MODEL, LATCHED_QOS)
    fake_commands = ros.command_publisher(rogue)
    zero = np.zeros_like(good)
    ros.spin_until(lambda: fake_model.get_subscription_count() >= 1)
    fake_model.publish(flat_parameters_to_msg(zero, 10**9, shield.replica.fingerprint))
    ros.spin_until(lambda: shield.rejections.counts[(topics.COMMAND_FEAR_MODEL, UNTRUSTED)] == 1)
    assert np.array_equal(shield.replica.flat_parameters(), good) and shield.model_step == 100
    # The real fear node's next snapshot is quarantined too while the rogue is there: the last good model stays.
    ros.publish_model(hand_made_model(), step=150)
    ros.spin_until(lambda: shield.rejections.counts[(topics.COMMAND_FEAR_MODEL, UNTRUSTED)] == 2)
    ros.obstacle(1.0)
    for publisher in (fake_commands, ros.cmd, fake_commands):
        assert pair(ros.request(publisher, *FAST)) == HALF
    ros.spin_until(lambda: shield.guard.as_values()["unexpected_publishers"] == 1)
    # The rogue gone, the fear node's snapshots are taken again.
    ros.executor.remove_node(rogue)
    rogue.destroy_node()
    ros.spin_until(lambda: shield.guard.allows(topics.COMMAND_FEAR_MODEL))
    ros.publish_model(hand_made_model(), step=300)
    ros.spin_until(lambda: shield.model_step == 300)


def test_without_strict_mode_an_all_zero_or_foreign_snapshot_is_still_rejected(make_ros):
    ros = make_ros(strict_publishers=False)
    shield = ros.start()
    ros.publish_model(hand_made_model())
    ros.spin_until(lambda: shield.model_ready)
    good = shield.replica.flat_parameters().copy()
    ros.snapshots.publish(flat_parameters_to_msg(np.zeros_like(good), 500, shield.replica.fingerprint))
    ros.spin_until(lambda: shield.rejections.counts[(topics.COMMAND_FEAR_MODEL, "range")] == 1)
    other = CommandFearModel(1, CommandEncoding.twist(1.0, 1.0), [2], 1e-3, 0, torch.device("cpu"))
    ros.publish_model(other, step=600)
    ros.spin_until(lambda: shield.rejections.counts[(topics.COMMAND_FEAR_MODEL, "fingerprint")] == 1)
    ros.publish_model(hand_made_model(), step=50)  # older than the model held: stale, ignored
    ros.spin_until(lambda: shield.counts["snapshots_stale"] == 1)
    assert np.array_equal(shield.replica.flat_parameters(), good) and shield.model_step == 100


def test_the_shield_starts_from_the_command_fear_model_of_a_fear_checkpoint(make_ros, tmp_path):
    model = hand_made_model()
    save_fear_checkpoint(tmp_path, 1234, {}, {}, command_fear_state={"model": model.state_dict()})
    ros = make_ros(initial_fear_checkpoint=str(tmp_path / "fear.pt"))
    shield = ros.start()
    assert shield.model_ready and shield.model_step == 1234
    np.testing.assert_array_equal(shield.replica.flat_parameters(), model.flat_parameters())
    cmd = ros.command_publisher()
    ros.obstacle(1.0)
    assert pair(ros.request(cmd, *FAST)) == HALF


def test_the_fear_nodes_first_snapshot_replaces_a_checkpoint_model_whatever_its_step(make_ros, tmp_path):
    # fear_node started from the same fear.pt counts its steps from 0: its snapshot of step 100 is newer.
    save_fear_checkpoint(tmp_path, 1234, {}, {}, command_fear_state={"model": hand_made_model().state_dict()})
    ros = make_ros(initial_fear_checkpoint=str(tmp_path / "fear.pt"))
    shield = ros.start()
    learnt = hand_made_model()
    with torch.no_grad():
        next(learnt.network.parameters()).add_(0.5)
    ros.publish_model(learnt, step=100)
    ros.spin_until(lambda: shield.counts["snapshots_loaded"] == 1)
    assert shield.model_step == 100 and shield.counts["snapshots_stale"] == 0
    np.testing.assert_array_equal(shield.replica.flat_parameters(), learnt.flat_parameters())
    ros.publish_model(hand_made_model(), step=50)  # from then on the fear node's own steps rule: stale
    ros.spin_until(lambda: shield.counts["snapshots_stale"] == 1)
    np.testing.assert_array_equal(shield.replica.flat_parameters(), learnt.flat_parameters())


def test_a_fear_checkpoint_without_command_fear_is_a_clear_error(make_ros, tmp_path):
    save_fear_checkpoint(tmp_path, 1, {}, {})
    ros = make_ros(initial_fear_checkpoint=str(tmp_path / "fear.pt"))
    with pytest.raises(ConfigError, match="holds no F\\(s, u\\)"):
        ros.start()


def test_twist_stamped_commands_keep_their_header_and_stale_stamps_are_rejected(make_ros):
    ros = make_ros(command_type="twist_stamped", cmd_timeout_s=1.0)
    shield = ros.start(TwistStamped)
    ros.publish_model(hand_made_model())
    ros.spin_until(lambda: shield.model_ready)
    cmd = ros.command_publisher(msg_type=TwistStamped)
    ros.obstacle(0.0)

    def stamped(linear_x: float, age_s: float) -> TwistStamped:
        msg = TwistStamped(twist=twist(linear_x))
        msg.header.frame_id = "base_link"
        msg.header.stamp = (shield.get_clock().now() - Duration(seconds=age_s)).to_msg()
        return msg

    msg = stamped(FAST[0], 0.0)
    cmd.publish(msg)
    ros.spin_until(lambda: ros.outputs)
    assert ros.outputs[-1].header == msg.header and pair(ros.outputs[-1].twist) == FAST
    ros.obstacle(1.0)
    cmd.publish(stamped(FAST[0], 0.0))
    ros.spin_until(lambda: len(ros.outputs) == 2)
    assert pair(ros.outputs[-1].twist) == HALF and ros.outputs[-1].header.frame_id == "base_link"
    cmd.publish(stamped(FAST[0], 5.0))
    ros.spin_until(lambda: shield.rejections.counts[("cmd_vel_in", "range")] == 1)
    assert len(ros.outputs) == 2


class LockstepEnv:
    """A stand-in env_node: env_info, then packed records of a 1-value observation."""

    def __init__(self, ros: Ros) -> None:
        self.ros = ros
        node = ros.node("env_node")
        self.info = node.create_publisher(String, topics.ENV_INFO, LATCHED_QOS)
        self.records = node.create_publisher(UInt8MultiArray, topics.STEP_RECORD, STEP_QOS)
        self.info.publish(env_info_to_msg(EnvInfo("test", (1,), "float32", 4)))
        ros.spin_until(lambda: self.records.get_subscription_count() >= 1)  # subscribed once env_info is in
        self.index = 0

    def record(self, value: float, event: StepEvent = StepEvent.STEP) -> None:
        self.index += 1
        self.records.publish(record_to_msg(self.index, np.array([value], np.float32), 0.0, False, event, "float32"))


def discrete_shield(make_ros, output_topic: str = "action_out") -> tuple[Ros, ShieldNode]:
    """Actions 0: 0.5 m/s, 1: 0.25 m/s, 2: turn left, 3: stop (one-hot in F(s, u)); only action 0 at an
    obstacle (state 1.0) is dangerous: h = relu(s + onehot_0 - 1.5)."""
    table = "[[0.5, 0.0], [0.25, 0.0], [0.0, 1.0], [0.0, 0.0]]"
    ros = make_ros(command_type="action", twist_table=table)
    shield = ros.start(Int32, output_topic)
    model = CommandFearModel(1, CommandEncoding.discrete(4), [2], 1e-3, 0, torch.device("cpu"))
    vector = np.concatenate([[1, 1, 0, 0, 0], np.zeros(5), [-1.5, 0], [40, 0], [-5]]).astype(np.float32)
    model.load_flat_parameters(vector)
    ros.publish_model(model)
    ros.spin_until(lambda: shield.model_ready)
    return ros, shield


def test_discrete_actions_are_judged_in_the_state_of_the_record_they_answer(make_ros):
    ros, shield = discrete_shield(make_ros)
    env = LockstepEnv(ros)
    actions = ros.command_publisher(msg_type=Int32, topic="action_in")
    env.record(0.0, StepEvent.RESET)
    actions.publish(Int32(data=0))
    ros.spin_until(lambda: ros.outputs)
    assert ros.outputs[-1].data == 0  # far from the obstacle: passes
    # The action arrives before the record it answers: it waits, and is judged in that record's state
    # (at the obstacle), not in the previous one's (free), where it would have passed.
    actions.publish(Int32(data=0))
    ros.spin_until(lambda: shield.pairing.early_action is not None)
    assert len(ros.outputs) == 1
    env.record(1.0)
    ros.spin_until(lambda: len(ros.outputs) == 2)
    assert ros.outputs[-1].data == 1  # the nearest safe action by the twist table: slower, same heading
    # A record that ends the episode awaits no action: the next one answers the reset record.
    env.record(1.0, StepEvent.TERMINATED)
    actions.publish(Int32(data=0))
    ros.spin_until(lambda: shield.pairing.early_action is not None)
    env.record(0.0, StepEvent.RESET)
    ros.spin_until(lambda: len(ros.outputs) == 3)
    assert ros.outputs[-1].data == 0
    actions.publish(Int32(data=7))
    ros.spin_until(lambda: shield.rejections.counts[("action_in", "range")] == 1)
    ros.spin_for(0.2)
    assert len(ros.outputs) == 3, "discrete: one action out per action in, never on a timer"


def test_an_action_is_held_until_env_nodes_subscription_matches_then_sent_once(make_ros):
    ros, shield = discrete_shield(make_ros, output_topic="not_the_output")  # nobody hears action_out yet
    env = LockstepEnv(ros)
    actions = ros.controller.create_publisher(Int32, "action_in", 10)
    ros.spin_until(lambda: actions.get_subscription_count() >= 1)
    env.record(0.0, StepEvent.RESET)
    actions.publish(Int32(data=2))
    ros.spin_until(lambda: shield.unsent is not None)  # decided, but a publish now would be lost
    late = []
    ros.robot.create_subscription(Int32, "action_out", late.append, 10)
    ros.spin_until(lambda: late)
    ros.spin_for(0.2)
    assert [msg.data for msg in late] == [2] and shield.unsent is None


def test_fuzzed_lockstep_records_are_rejected_counted_and_never_judged_in(make_ros):
    ros, shield = discrete_shield(make_ros)
    LockstepEnv(ros)
    actions = ros.command_publisher(msg_type=Int32, topic="action_in")
    from tests.test_fuzz_subscriptions import HEADER_BYTES, LogRecorder, resized, with_bytes

    log = shield.rejections.logger = LogRecorder()
    receive = {s.topic_name: s.callback for s in shield.subscriptions if s.topic_name != "/clock"}
    assert set(receive) == {"/action_in", "/env_info", "/step_record", "/command_fear_model"}
    ros.spin_until(lambda: shield.records.env_info is not None)  # records before it are held, not judged
    good = record_to_msg(1, np.array([1.0], np.float32), 0.0, False, StepEvent.RESET, "float32")
    nan = with_bytes(good, HEADER_BYTES, np.float32(math.nan).tobytes())
    two_values = record_to_msg(1, np.array([0.0, 0.0], np.float32), 0.0, False, StepEvent.RESET, "float32")
    cut = resized(good, bytes(good.data)[:-2])
    bad = [(nan, "nan"), (two_values, "size"), (cut, "size"), (String(data="x"), "type")]
    expected: Counter = Counter()
    for msg, kind in bad * 2:
        receive["/step_record"](msg)
        expected[("step_record", kind)] += 1
    receive["/env_info"](String(data="{"))
    expected[("env_info", "layout")] += 1
    assert dict(shield.rejections.counts) == dict(expected), shield.rejections.counts
    assert len(log.warnings) == len(expected) and shield.pairing.awaiting is None
    actions.publish(Int32(data=0))
    ros.spin_until(lambda: shield.pairing.early_action is not None)
    ros.spin_for(0.2)
    assert not ros.outputs, "no action is judged in a rejected record's state"
    receive["/step_record"](good)  # at the obstacle: action 0 is replaced
    ros.spin_until(lambda: ros.outputs)
    assert [msg.data for msg in ros.outputs] == [1]


def test_counters_go_out_on_diagnostics(shielding):
    ros = shielding
    ros.obstacle(1.0)
    ros.request(ros.cmd, *FAST)
    ros.spin_until(lambda: any(d.get("interventions") == "1" for d in ros.diagnostics), timeout=5.0)
    values = next(d for d in ros.diagnostics if d.get("interventions") == "1")
    assert values["replaced"] == "1" and values["stops"] == "0" and values["stale"] == "0"
    assert values["mode"] == "filter" and values["model_step"] == "100" and values["active"] == "true"


# --- fuzzed input on every subscription ---------------------------------------------------------


def test_fuzzed_input_on_every_subscription_is_rejected_counted_and_never_acted_on(shielding):
    """Wrong types, NaN and huge twists, bad state arrays, broken snapshots: counted per (topic, kind)."""
    ros = shielding
    shield = ros.shield
    ros.obstacle(0.0)
    from tests.test_fuzz_subscriptions import LogRecorder

    log = shield.rejections.logger = LogRecorder()
    callbacks = {s.topic_name: s.callback for s in shield.subscriptions if s.topic_name != "/clock"}
    assert set(callbacks) == {"/cmd_vel_in", "/obstacle", "/command_fear_model"}
    rng = np.random.default_rng(20240607)
    expected: Counter = Counter()
    good = shield.replica.flat_parameters().copy()
    bad_commands = [
        (String(data="forward"), "type"),
        (Int32(data=1), "type"),
        (twist(math.nan), "nan"),
        (twist(0.1, math.inf), "nan"),
        (twist(1e30), "range"),
        (twist(0.0, -50.0), "range"),
    ]
    # The state topics are raw subscriptions: their callbacks get the bytes off the wire.
    nan_state = serialize_message(from_array(np.array([math.nan], np.float32)))
    bad_states = [
        (Twist(), "type"),  # not bytes at all
        (serialize_message(from_array(np.array([math.nan], np.float32))), "nan"),
        (serialize_message(from_array(np.zeros(3, np.float32))), "size"),
        (nan_state[: len(nan_state) - 6], "layout"),  # truncated
        (b"\x00\x01\x00\x00" + bytes(rng.integers(200, 256, 40, dtype=np.uint8)), "layout"),  # garbage lengths
        (b"\x07\x07" + nan_state[2:], "layout"),  # not a CDR encapsulation
    ]
    wrong_size = flat_parameters_to_msg(np.ones(good.size + 1, np.float32), 10**6, shield.replica.fingerprint)
    bad_snapshots = [
        (String(data="model"), "type"),
        (from_array(np.ones(good.size, np.float32)), "layout"),
        (wrong_size, "size"),
        (flat_parameters_to_msg(np.zeros_like(good), 10**6, shield.replica.fingerprint), "range"),
    ]
    sent_before = len(ros.outputs)
    cases = (
        [("/cmd_vel_in", "cmd_vel_in", m, k) for m, k in bad_commands]
        + [("/obstacle", OBSTACLE, m, k) for m, k in bad_states]
        + [("/command_fear_model", topics.COMMAND_FEAR_MODEL, m, k) for m, k in bad_snapshots]
    )
    for index in rng.permutation(len(cases) * 3):
        resolved, topic, msg, kind = cases[index % len(cases)]
        callbacks[resolved](msg)
        shield._read_state()  # what the next command or control tick does with the bytes received
        expected[(topic, kind)] += 1
    assert dict(shield.rejections.counts) == dict(expected)
    assert len(log.warnings) == len(expected), "one log line per (topic, kind)"
    assert {kind for _, kind in expected} <= KINDS
    ros.spin_for(0.2)
    assert len(ros.outputs) == sent_before, "nothing was published for bad input"
    assert np.array_equal(shield.replica.flat_parameters(), good) and shield.model_step == 100
    assert float(shield.state._readings[OBSTACLE].values[0]) == 0.0
    assert pair(ros.request(ros.cmd, *HALF)) == HALF, "and the shield still shields"


# --- the run plan -------------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]


def shield_config(tmp_path: Path, **shield) -> Path:
    """config/robot_sim_shield.yaml with the shield section changed."""
    document = yaml.safe_load((REPO / "config" / "robot_sim_shield.yaml").read_text())
    document["/**/shield_node"]["ros__parameters"].update(shield)
    path = tmp_path / "shield.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def test_the_plan_puts_the_shield_before_the_agent_with_the_fear_learners_state_and_limits(tmp_path):
    from fear_ros.run_plan import RunRequest, plan_run

    plan = plan_run(RunRequest(str(REPO / "config" / "robot_sim_shield.yaml"), str(tmp_path / "run")))
    assert [spec.executable for spec in plan.nodes] == ["robot_sim_node", "fear_node", "shield_node", "agent_node"]
    shield = plan.parameters.other_nodes["shield_node"]
    experiment = plan.experiment
    assert shield["state_topics"] == experiment.agent_node.state_topics
    assert shield["stamp_source"] == experiment.agent_node.stamp_source
    assert (
        (shield["max_linear_x"], shield["max_angular_z"])
        == (0.5, 2.0)
        == (
            experiment.fear.command_max_linear_x,
            experiment.fear.command_max_angular_z,
        )
    )
    assert plan.final_node == "agent_node" and not plan.notes


@pytest.mark.parametrize(
    "shield, message",
    [
        ({"max_angular_z": 1.0}, "max_angular_z 1.0 differs from fear_node's command_max_angular_z 2.0"),
        ({"command_type": "action", "twist_table": "[[0.0, 0.0]]"}, "needs fear_node's command_encoding discrete"),
    ],
)
def test_the_plan_refuses_a_shield_that_disagrees_with_the_fear_learner(tmp_path, shield, message):
    from fear_ros.run_plan import RunRequest, plan_run

    with pytest.raises(ConfigError, match=re.escape(message)):
        plan_run(RunRequest(str(shield_config(tmp_path, **shield)), str(tmp_path / "run")))


def test_the_plan_refuses_a_shield_without_any_f_s_u_and_names_an_unwired_agent(tmp_path):
    from fear_ros.run_plan import RunRequest, plan_run

    document = yaml.safe_load(shield_config(tmp_path).read_text())
    document["/**/fear_node"]["ros__parameters"]["command_fear"] = False
    path = tmp_path / "no_fear.yaml"
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigError, match="no F\\(s, u\\) to shield with"):
        plan_run(RunRequest(str(path), str(tmp_path / "run")))
    plan = plan_run(RunRequest(str(shield_config(tmp_path, input_topic="elsewhere")), str(tmp_path / "run")))
    assert any("nothing it sends is shielded" in note for note in plan.notes)


def test_an_observe_plan_has_no_agent_and_ends_with_fear_node(tmp_path):
    from fear_ros.run_plan import RunRequest, plan_run

    plan = plan_run(RunRequest(str(REPO / "config" / "robot_sim_observe.yaml"), str(tmp_path / "run"), steps=77))
    assert [spec.executable for spec in plan.nodes] == ["robot_sim_node", "fear_node", "wander_node"]
    assert plan.observing and plan.final_node == "fear_node"
    assert plan.experiment.fear_node.observe_ticks == 77


@pytest.mark.slow
@pytest.mark.parametrize("safe_under_shield", [True, False], ids=["as_shipped", "withheld"])
def test_an_agent_behind_a_shield_tells_fear_node_which_commands_were_replaced(tmp_path, ros_env, safe_under_shield):
    """config/robot_sim_shield.yaml through fear-ros launch --composed: agent_node's records carry "replaced", and
    F(s, u) withholds the pairs before each replacement unless command_fear_safe_under_shield (as shipped)."""
    import json
    import subprocess
    import sys

    from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint

    document = yaml.safe_load((REPO / "config" / "robot_sim_shield.yaml").read_text())
    document["/**/robot_sim_node"]["ros__parameters"]["real_time_factor"] = 4.0
    document["/**/fear_node"]["ros__parameters"]["command_fear_safe_under_shield"] = safe_under_shield
    config = tmp_path / "shield.yaml"
    config.write_text(yaml.safe_dump(document))
    out = tmp_path / "run"
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--composed", "--steps", "200"]
    command += ["--out", str(out), "--no-progress"]
    result = subprocess.run(command, capture_output=True, text=True, env=ros_env, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    replaced = json.loads((out / "summary.json").read_text())["replaced_commands"]
    counts = load_checkpoint(out / FEAR_CHECKPOINT)["command_fear"]["buffers"]["counts"]
    # The shield starts with no F(s, u), then fear_node's untrained one: it replaces from the first ticks.
    assert replaced > 0
    if safe_under_shield:
        assert counts["withheld"] == 0 and counts["safe"] > 0, counts
    else:
        assert counts["withheld"] > 0, counts
