"""The agent behind the shield learns what was executed: the replay rule, the executed twist, the run plan's
wiring, and the discrete shield between agent_node and env_node in a lockstep run through ``fear-ros launch``.

The end-to-end runs use a hand-made F(s, u) in a fear.pt that fires on one kind of command in every state
(the shield reads no fear_node snapshots there, so it keeps it), so every such request is replaced and
the run's files show what the agent, the replay and fear_node's F(s, u) learnt from.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from torch import nn

from fear_ros.config import AgentNodeOptions, ConfigError
from fear_ros.core.checkpoint import AGENT_FORMAT, FEAR_FORMAT, load_checkpoint, save_fear_checkpoint
from fear_ros.core.command_fear import CommandEncoding, CommandFearModel
from fear_ros.core.learning_step import (
    REPLACED_COMMAND_LEARNING,
    STORE_EXECUTED,
    STORE_PROPOSED,
    LearningStep,
    replay_transitions,
)
from fear_ros.core.realtime import executed_action, table_action
from fear_ros.records import Transition
from fear_ros.run_plan import RunRequest, plan_run

REPO = Path(__file__).resolve().parents[1]
TABLE = [[0.25, 1.5], [0.25, 0.75], [0.25, 0.0], [0.25, -0.75], [0.25, -1.5]]
STEP = Transition(np.array([0.5], np.float32), 1, 2.0, np.array([0.6], np.float32), False, False, False)


# --- what the replay stores -----------------------------------------------------------------------


def test_a_step_the_shield_did_not_touch_is_stored_as_it_happened_whatever_the_rule():
    for store in REPLACED_COMMAND_LEARNING:
        assert replay_transitions(STEP, 1, False, store, 5.0) == [STEP]


def test_a_replaced_step_stores_the_executed_action_or_nothing_when_no_action_of_the_set_ran():
    (stored,) = replay_transitions(STEP, 0, True, STORE_EXECUTED, 0.0)
    assert (stored.action, stored.reward, stored.next_observation) == (0, 2.0, STEP.next_observation)
    assert replay_transitions(STEP, None, True, STORE_EXECUTED, 0.0) == []


def test_hirls_penalty_adds_the_proposed_action_with_the_reward_minus_the_penalty():
    executed, penalised = replay_transitions(STEP, 0, True, STORE_EXECUTED, 5.0)
    assert (executed.action, executed.reward) == (0, 2.0)
    assert (penalised.action, penalised.reward, penalised.terminated) == (1, -3.0, False)
    (only,) = replay_transitions(STEP, None, True, STORE_EXECUTED, 5.0)  # off the table: the penalty only
    assert (only.action, only.reward) == (1, -3.0)


def test_stored_proposed_is_the_unaware_agents_transition_with_the_penalty_on_it_if_any():
    assert replay_transitions(STEP, 0, True, STORE_PROPOSED, 0.0) == [STEP]
    (penalised,) = replay_transitions(STEP, 0, True, STORE_PROPOSED, 0.5)
    assert (penalised.action, penalised.reward) == (1, 1.5)
    with pytest.raises(ValueError, match="unknown replaced_command_learning"):
        replay_transitions(STEP, 0, True, "both", 0.0)


def test_the_option_offers_exactly_the_rules_the_core_knows():
    field = AgentNodeOptions.__dataclass_fields__["replaced_command_learning"]
    assert tuple(field.metadata["choices"]) == REPLACED_COMMAND_LEARNING
    assert AgentNodeOptions().replaced_command_learning == STORE_EXECUTED


class _Agent:
    def __init__(self) -> None:
        self.stored: list[Transition] = []

    def observe(self, transition: Transition) -> None:
        self.stored.append(transition)

    def fear_factor(self, step: int) -> float:
        return 0.0

    def epsilon(self, step: int) -> float:
        return 1.0


class _Recorder:
    def __init__(self) -> None:
        self.rewards: list[float] = []

    def on_step(self, step, reward, catastrophe, ends_episode, fear_factor, epsilon, source) -> None:
        self.rewards.append(reward)


def test_the_learning_step_counts_and_accounts_the_step_once_and_stores_what_it_is_given():
    agent, recorder = _Agent(), _Recorder()
    learning = LearningStep(agent, recorder, _config(), lambda: None)
    learning.record(STEP, "", replay_transitions(STEP, 0, True, STORE_EXECUTED, 5.0))
    learning.record(STEP, "", [])
    learning.record(STEP)
    assert learning.step == 3 and recorder.rewards == [2.0, 2.0, 2.0]  # the metrics see what happened
    assert [(t.action, t.reward) for t in agent.stored] == [(0, 2.0), (1, -3.0), (1, 2.0)]


def _config():
    from fear_ros.config import AgentConfig

    return AgentConfig(total_steps=10, learning_starts=5)


# --- the executed twist -------------------------------------------------------------------------


def test_an_executed_twist_is_the_table_action_it_is_within_the_tolerance_else_none():
    assert table_action(TABLE, (0.25, 0.75), 0.05) == 1
    assert table_action(TABLE, (0.245, 0.76), 0.05) == 1  # 2 % of 0.25 m/s and 0.7 % of 1.5 rad/s away
    assert table_action(TABLE, (0.125, 0.75), 0.05) is None  # the shield's halved request: 0.5 away
    assert table_action(TABLE, (0.0, 0.0), 0.05) is None  # stop
    assert table_action(TABLE, (0.125, 0.75), 0.5) == 1  # a loose tolerance maps it to the nearest entry


def test_what_the_shield_sent_decides_replaced_and_nothing_heard_is_unknown_not_the_command_sent():
    assert executed_action(TABLE, 2, (0.25, 0.0), 0.05) == (2, False)
    assert executed_action(TABLE, 2, (0.25, 0.75), 0.05) == (1, True)  # another entry of the table
    assert executed_action(TABLE, 2, (0.0, 1.0), 0.05) == (None, True)  # a rotation in place
    assert executed_action(TABLE, 2, None, 0.05) == (None, False)


# --- the run plan -------------------------------------------------------------------------------


def edited(tmp_path: Path, config: str, **sections: dict) -> Path:
    """``config`` with some sections' parameters changed (``None`` deletes one), in ``tmp_path``."""
    document = yaml.safe_load((REPO / "config" / config).read_text())
    for name, values in sections.items():
        parameters = document.setdefault(f"/**/{name}", {"ros__parameters": {}})["ros__parameters"]
        for key, value in values.items():
            if value is None:
                parameters.pop(key, None)
            else:
                parameters[key] = value
    path = tmp_path / config
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.mark.parametrize("config", ["cartpole_shield.yaml", "adventure_seeker_shield.yaml"])
def test_the_plan_puts_the_discrete_shield_between_the_agent_and_the_env(config, tmp_path):
    plan = plan_run(RunRequest(str(REPO / "config" / config), str(tmp_path / "run")))
    assert [spec.executable for spec in plan.nodes] == ["env_node", "fear_node", "shield_node", "agent_node"]
    assert plan.experiment.agent_node.action_topic == "action_in"
    assert plan.parameters.other_nodes["shield_node"]["output_topic"] == "action"
    # Left to the defaults, the shield still listens where the agent publishes and sends where env_node steps.
    path = edited(tmp_path, config, shield_node={"input_topic": None, "output_topic": None})
    plan = plan_run(RunRequest(str(path), str(tmp_path / "run2")))
    assert plan.experiment.agent_node.action_topic == "action_in"
    assert plan.parameters.other_nodes["shield_node"]["output_topic"] == "action"


def test_the_plan_makes_a_real_time_agent_hear_what_the_shield_sends(tmp_path):
    plan = plan_run(RunRequest(str(REPO / "config" / "robot_sim_shield.yaml"), str(tmp_path / "run")))
    assert plan.experiment.agent_node.executed_command_topic == "cmd_vel"  # the shield's output, the robot's input
    path = edited(tmp_path, "robot_sim_shield.yaml", agent_node={"executed_command_topic": "elsewhere"})
    assert plan_run(RunRequest(str(path), str(tmp_path / "run2"))).experiment.agent_node.executed_command_topic == (
        "elsewhere"
    )


@pytest.mark.parametrize(
    "config, sections, message",
    [
        ("cartpole_shield.yaml", {"shield_node": {"output_topic": "action_out"}}, "env_node steps on 'action'"),
        ("cartpole_shield.yaml", {"shield_node": {"input_topic": "action"}}, "env_node steps on 'action'"),
        ("cartpole_shield.yaml", {"agent_node": {"action_topic": "mine"}}, "is not the shield's input_topic"),
        (
            "cartpole_shield.yaml",
            {"shield_node": {"command_type": "twist"}, "fear_node": {"command_fear": False}},
            "use command_type action",
        ),
        (
            "robot_sim_shield.yaml",
            {
                "shield_node": {"command_type": "action", "twist_table": "[[0.0, 0.0]]"},
                "fear_node": {"command_fear": False},
            },
            "use command_type twist",
        ),
    ],
)
def test_the_plan_refuses_a_shield_the_agent_cannot_be_behind(config, sections, message, tmp_path):
    if "initial_fear_checkpoint" not in sections.get("shield_node", {}):
        sections.setdefault("shield_node", {})["initial_fear_checkpoint"] = "fear.pt"
    with pytest.raises(ConfigError, match=re.escape(message)):
        plan_run(RunRequest(str(edited(tmp_path, config, **sections)), str(tmp_path / "run")))


# --- end to end through fear-ros launch ---------------------------------------------------------


def hand_made_fear(path: Path, state_size: int, encoding: CommandEncoding, unit_input: int, weight: float, bias: float):
    """A fear.pt whose F(s, u) (hidden [128]) is sigmoid(10 relu(weight x[unit_input] + bias) - 5) for input x.

    x = [state, encoded command]: with ``unit_input`` a command column, F depends on the command alone.
    """
    model = CommandFearModel(state_size, encoding, [128], 1e-3, 0, torch.device("cpu"))
    layers = [m for m in model.network.modules() if isinstance(m, nn.Linear)]
    assert len(layers) == 2 and layers[0].in_features == state_size + encoding.size
    with torch.no_grad():
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        layers[0].weight[0, unit_input] = weight
        layers[0].bias[0] = bias
        layers[1].weight[0, 0] = 10.0
        layers[1].bias[0] = -5.0
    save_fear_checkpoint(path, 1, {}, {}, command_fear_state={"model": model.state_dict()})
    return model


def launch(config: Path, out: Path, steps: int, ros_env: dict, cwd: Path) -> dict:
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--steps", str(steps)]
    command += ["--out", str(out), "--no-progress"]
    result = subprocess.run(command, capture_output=True, text=True, env=ros_env, timeout=240, cwd=cwd)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_in_lockstep_the_shield_replaces_a_dangerous_action_and_agent_and_fear_learn_the_executed_one(
    tmp_path, ros_env
):
    # F(s, u) = 1.0 for action 1 ("push right") in every state, 0.0067 for action 0: every 1 becomes 0.
    model = hand_made_fear(tmp_path / "fixed", 4, CommandEncoding.discrete(2), 4 + 1, 10.0, 0.0)
    scores = model.score_candidates(np.zeros(4), np.array([0, 1]))
    assert scores[0] < 0.01 and scores[1] > 0.99
    config = edited(
        tmp_path,
        "cartpole_shield.yaml",
        shield_node={
            "initial_fear_checkpoint": str(tmp_path / "fixed" / "fear.pt"),
            "command_fear_model_topic": "not_fear_nodes/command_fear_model",  # keep the hand-made model
        },
        agent_node={"replaced_command_penalty": 1.0},
    )
    steps = 200
    summary = launch(config, tmp_path / "run", steps, ros_env, tmp_path)
    assert summary["steps"] == steps
    replaced = summary["replaced_commands"]
    assert 0.3 * steps < replaced < 0.7 * steps, summary  # epsilon = 1: about half of the proposals are 1
    # The replay: every executed transition is action 0 (reward 1), plus one penalised (reward 0) per replacement.
    replay = load_checkpoint(tmp_path / "run" / "agent.pt", AGENT_FORMAT)["agent"]["replay"]
    actions, rewards = replay["actions"].numpy()[: replay["size"]], replay["rewards"].numpy()[: replay["size"]]
    assert replay["size"] == steps + replaced
    assert set(actions[rewards == 1.0]) == {0}
    assert np.count_nonzero((actions == 1) & (rewards == 0.0)) == replaced
    # fear_node's F(s, u) learnt from the records' executed actions: never action 1.
    command_fear = load_checkpoint(tmp_path / "run" / "fear.pt", FEAR_FORMAT)["command_fear"]["buffers"]
    pairs = np.concatenate([command_fear[name]["states"].numpy() for name in ("danger", "safe")])
    assert len(pairs) > 0.8 * steps and np.all(pairs[:, 4] == 1.0) and np.all(pairs[:, 5] == 0.0)


@pytest.mark.slow
def test_in_real_time_the_agent_hears_the_shields_twist_and_does_not_credit_it_to_its_own_action(tmp_path, ros_env):
    # F(s, u) dangerous for linear_x > 0.2 m/s: every command of the table (0.25 m/s) goes out halved, off the table.
    encoding = CommandEncoding.twist(0.5, 2.0)
    model = hand_made_fear(tmp_path / "fixed", 30, encoding, 30, 10.0, -4.0)
    scores = model.score_candidates(np.zeros(30), np.array([[0.25, 0.0], [0.125, 0.0]]))
    assert scores[0] > 0.99 and scores[1] < 0.01
    config = edited(
        tmp_path,
        "robot_sim_shield.yaml",
        shield_node={
            "initial_fear_checkpoint": str(tmp_path / "fixed" / "fear.pt"),
            "command_fear_model_topic": "not_fear_nodes/command_fear_model",
            "candidate_twists": "[]",  # the request's slowed copies, not the table: a replacement off the table
        },
        robot_sim_node={"real_time_factor": 1.0},
    )
    steps = 150
    summary = launch(config, tmp_path / "run", steps, ros_env, tmp_path)
    assert summary["steps"] == steps
    assert summary["unheard_commands"] <= 0.05 * steps, summary  # the agent hears the shield's output
    assert summary["replaced_commands"] >= 0.9 * steps and summary["unmatched_commands"] == summary["replaced_commands"]
    # Off the table, a replaced tick teaches Q nothing (replaced_command_learning: executed, no penalty).
    replay = load_checkpoint(tmp_path / "run" / "agent.pt", AGENT_FORMAT)["agent"]["replay"]
    assert replay["size"] <= steps - summary["replaced_commands"] + summary["unheard_commands"]
