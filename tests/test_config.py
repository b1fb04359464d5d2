"""Experiment files parse into the dataclasses; bad values name the parameter and its range."""

import dataclasses
from pathlib import Path

import pytest

from fear_ros.config import (
    AgentConfig,
    AgentNodeOptions,
    CommonConfig,
    ConfigError,
    EnvConfig,
    EnvNodeOptions,
    ExperimentConfig,
    FearConfig,
    FearNodeOptions,
    experiment_from_dict,
    experiment_to_dict,
    load_experiment,
)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


@pytest.mark.parametrize("name", ["adventure_seeker", "cartpole", "seaquest", "asteroids", "freeway", "robot_sim"])
def test_shipped_configs_load(name):
    config = load_experiment(CONFIG_DIR / f"{name}.yaml")
    assert config.agent.total_steps > 0


def test_paper_hyperparameters():
    seeker = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    assert (seeker.fear.fear_radius, seeker.agent.fear_factor, seeker.agent.phase_in_steps) == (5, 40.0, 1000)
    cartpole = load_experiment(CONFIG_DIR / "cartpole.yaml")
    assert cartpole.fear.fear_radius == 20
    for game in ("seaquest", "asteroids", "freeway"):
        atari = load_experiment(CONFIG_DIR / f"{game}.yaml")
        assert (atari.fear.fear_radius, atari.agent.fear_factor) == (5, 0.5)
        assert atari.agent.replay_capacity == 400_000 and atari.agent.optimizer == "rmsprop"


def test_round_trip():
    config = ExperimentConfig()
    assert experiment_from_dict(experiment_to_dict(config)) == config


@pytest.mark.parametrize(
    "classes",
    [(EnvConfig, EnvNodeOptions), (FearConfig, FearNodeOptions), (AgentConfig, AgentNodeOptions)],
    ids=["env_node", "fear_node", "agent_node"],
)
def test_parameter_names_are_unique_within_each_node(classes):
    names = [f.name for cls in (CommonConfig, *classes) for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names))


def test_node_options_and_ros_parameters_are_accepted():
    document = experiment_to_dict(ExperimentConfig())
    document["/**/fear_node"]["ros__parameters"].update(output_dir="runs/x", use_sim_time=True)
    document["/**/robot_sim_node"] = {"ros__parameters": {"rate_hz": 10.0}}  # validated by its own node
    assert experiment_from_dict(document).fear_node.output_dir == "runs/x"


@pytest.mark.parametrize(
    ("section", "values", "message"),
    [
        ("/**/fear_node", {"fear_radius": 0}, r"'fear_radius' = 0 is outside the allowed range \[1, 100000\]"),
        ("/**/agent_node", {"gamma": 1.5}, r"'gamma' = 1.5 is outside the allowed range"),
        ("/**/agent_node", {"optimizer": "sgd"}, r"'optimizer' = 'sgd' is not one of"),
        ("/**/agent_node", {"fear_factr": 1.0}, r"unknown parameter\(s\) \['fear_factr'\]"),
        ("/**/agent_node", {"batch_size": "32"}, r"'batch_size' .* has type str, expected int"),
        ("/**/env_node", {"env_kwargs": "{oops"}, r"'env_kwargs' is not valid JSON"),
        ("/**/env_node", {"catastrophe": "crashed"}, r"'catastrophe' = 'crashed' must be"),
        ("/**", {"hidden_sizes": []}, r"'hidden_sizes'"),
    ],
)
def test_bad_values_are_rejected_with_their_range(section, values, message):
    document = experiment_to_dict(ExperimentConfig())
    document[section]["ros__parameters"].update(values)
    with pytest.raises(ConfigError, match=message):
        experiment_from_dict(document)


def test_unknown_section_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="unknown section"):
        experiment_from_dict({"agnet_node": {"ros__parameters": {}}})
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent_node: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_experiment(bad)
