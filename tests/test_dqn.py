"""The intrinsic-fear target against numbers worked by hand, and lambda = 0 as exact DQN."""

import dataclasses

import numpy as np
import pytest
import torch

from fear_ros.config import AgentConfig, CommonConfig
from fear_ros.core.dqn import DQNAgent, intrinsic_fear_target
from fear_ros.core.fear import FearModel
from fear_ros.records import Transition

REWARDS = torch.tensor([1.0, 2.0, 0.5, 1.0])
NO_BOOTSTRAP = torch.tensor([True, True, False, False])  # catastrophe, goal, running, truncated
CATASTROPHES = torch.tensor([True, False, False, False])
NEXT_VALUES = torch.tensor([10.0, 10.0, 4.0, 6.0])
NEXT_FEAR = torch.tensor([0.9, 0.9, 0.5, 0.25])


def test_target_three_cases_by_hand():
    y = intrinsic_fear_target(REWARDS, NO_BOOTSTRAP, CATASTROPHES, NEXT_VALUES, NEXT_FEAR, gamma=0.9, fear_factor=2.0)
    # 1 - 2 ; 2 ; 0.5 + 0.9*4 - 2*0.5 ; 1 + 0.9*6 - 2*0.25
    assert y.tolist() == pytest.approx([-1.0, 2.0, 3.1, 5.9])


def test_zero_fear_factor_is_the_dqn_target():
    y = intrinsic_fear_target(REWARDS, NO_BOOTSTRAP, CATASTROPHES, NEXT_VALUES, NEXT_FEAR, gamma=0.9, fear_factor=0.0)
    assert y.tolist() == pytest.approx([1.0, 2.0, 0.5 + 3.6, 1.0 + 5.4])


def small_agent(**overrides) -> DQNAgent:
    config = dataclasses.replace(AgentConfig(learning_starts=0, batch_size=8, target_update_interval=5), **overrides)
    return DQNAgent(CommonConfig(seed=3, hidden_sizes=[16]), config, (2,), "float32", 2, torch.device("cpu"))


def filled_agent(count: int = 40, **overrides) -> DQNAgent:
    """small_agent(**overrides) with `count` seeded transitions in its replay buffer."""
    agent = small_agent(**overrides)
    rng = np.random.default_rng(0)
    for i in range(count):
        obs = rng.normal(size=2).astype(np.float32)
        agent.observe(Transition(obs, i % 2, float(rng.normal()), obs + 0.1, i % 7 == 0, i % 11 == 0, i % 7 == 0))
    return agent


def small_fear() -> FearModel:
    return FearModel((2,), "float32", [16], 1e-3, seed=1, device=torch.device("cpu"))


def train(agent: DQNAgent, fear: FearModel | None, steps: int) -> None:
    """train_step at steps 1 .. `steps` against `fear`."""
    for step in range(1, steps + 1):
        agent.train_step(step, fear)


def same_parameters(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


def test_agent_targets_use_fear_of_next_state_and_truncation_bootstraps():
    agent = filled_agent(fear_factor=3.0, gamma=0.5)
    fear = small_fear()
    batch = agent.replay.sample(32, torch.device("cpu"))
    targets = agent.compute_targets(batch, fear, fear_factor=3.0)
    next_values = agent.target_network(batch.next_observations).max(dim=1).values.detach()
    expected_running = batch.rewards + 0.5 * next_values - 3.0 * fear.score(batch.next_observations)
    terminal = batch.terminated | batch.catastrophes
    assert torch.allclose(targets[~terminal], expected_running[~terminal], atol=1e-6)
    assert torch.allclose(targets[terminal], (batch.rewards - 3.0)[terminal])
    assert (batch.truncated & ~terminal).any(), "the sample should hold a truncated, bootstrapped transition"


def test_double_dqn_uses_online_argmax():
    agent = filled_agent(double_dqn=True, fear_factor=0.0)
    with torch.no_grad():
        for p in agent.target_network.parameters():
            p.add_(0.5)  # make the two networks disagree
    batch = agent.replay.sample(16, torch.device("cpu"))
    best = agent.q_network(batch.next_observations).argmax(1, keepdim=True)
    value = agent.target_network(batch.next_observations).gather(1, best).squeeze(1)
    running = ~(batch.terminated | batch.catastrophes)
    expected = batch.rewards + agent.config.gamma * value
    assert torch.allclose(agent.compute_targets(batch, None, 0.0)[running], expected[running].detach(), atol=1e-6)


def test_zero_fear_factor_trains_exactly_like_dqn():
    """A fear model is present but lambda = 0: parameters match an agent that has no fear model at all."""
    with_fear, without = filled_agent(fear_factor=0.0), filled_agent(fear_factor=0.0)
    train(with_fear, small_fear(), 29)
    train(without, None, 29)
    assert same_parameters(with_fear.q_network, without.q_network)
    assert with_fear.updates == 29


def test_fear_changes_learning_when_lambda_positive():
    plain, fearful = filled_agent(fear_factor=0.0), filled_agent(fear_factor=5.0, phase_in_steps=1)
    fear = small_fear()
    train(plain, fear, 9)
    train(fearful, fear, 9)
    assert not same_parameters(plain.q_network, fearful.q_network)


def test_target_network_syncs_on_schedule():
    agent = filled_agent(target_update_interval=5, fear_factor=0.0)
    train(agent, None, 4)
    assert not same_parameters(agent.q_network, agent.target_network)
    agent.train_step(5, None)
    assert same_parameters(agent.q_network, agent.target_network)


def test_epsilon_greedy_explores_then_exploits():
    agent = small_agent(epsilon_start=1.0, epsilon_end=0.0, epsilon_decay_steps=100)
    obs = np.zeros(2, np.float32)
    random_actions = {agent.act(obs, 0) for _ in range(50)}
    assert random_actions == {0, 1}
    greedy = int(agent.q_network(torch.from_numpy(obs[None])).argmax())
    assert {agent.act(obs, 1000) for _ in range(20)} == {greedy}


def torch_greedy(agent: DQNAgent, observations: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return agent.q_network(torch.from_numpy(observations)).argmax(dim=1).numpy()


def test_the_greedy_action_in_numpy_is_torchs_argmax_and_follows_training_and_new_parameter_memory():
    agent = filled_agent()
    assert agent._q_gradients is not None, "a CPU MLP acts in numpy"
    states = np.random.default_rng(1).normal(size=(200, 2)).astype(np.float32)
    assert [agent.greedy_action(s) for s in states] == torch_greedy(agent, states).tolist()
    before = [agent.greedy_action(s) for s in states]
    train(agent, None, 30)  # fused Adam updates the parameters in place: the numpy views see it
    assert [agent.greedy_action(s) for s in states] == torch_greedy(agent, states).tolist() != before
    torch.nn.utils.vector_to_parameters(  # new memory for every parameter: the numpy forward is rebuilt
        -torch.nn.utils.parameters_to_vector(agent.q_network.parameters()).detach(), agent.q_network.parameters()
    )
    assert [agent.greedy_action(s) for s in states] == torch_greedy(agent, states).tolist()


def test_a_pixel_agent_acts_through_torch():
    agent = DQNAgent(CommonConfig(seed=3), AgentConfig(), (4, 84, 84), "uint8", 3, torch.device("cpu"))
    assert agent._q_gradients is None
    frames = np.random.default_rng(0).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)
    assert agent.greedy_action(frames) == int(torch_greedy(agent, frames[None])[0])


def test_a_checkpoint_carries_the_replay_up_to_the_limit_a_full_atari_replay_included(monkeypatch):
    from fear_ros.core.dqn import REPLAY_CHECKPOINT_LIMIT_BYTES

    agent = filled_agent()
    assert "replay" in agent.state_dict()
    full_atari_replay = 2_881_200_000  # 400k transitions with each frame once (BENCHMARKS.md, Atari buffers)
    assert full_atari_replay < REPLAY_CHECKPOINT_LIMIT_BYTES
    monkeypatch.setattr(agent.replay, "filled_bytes", lambda: full_atari_replay)
    assert "replay" in agent.state_dict()
    monkeypatch.setattr(agent.replay, "filled_bytes", lambda: REPLAY_CHECKPOINT_LIMIT_BYTES + 1)
    assert "replay" not in agent.state_dict() and "q_network" in agent.state_dict()
    assert "replay" in agent.state_dict(include_replay=True)
