"""Experiment files parse into the dataclasses; bad values name the parameter and its range."""

import dataclasses
from pathlib import Path

import pytest
import yaml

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

REPO = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO / "config"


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
        ("/**/agent_node", {"fear_factr": 1.0}, r"unknown parameter 'fear_factr'; did you mean 'fear_factor'"),
        ("/**/agent_node", {"batch_size": "32"}, r"'batch_size' .* has type str, expected int"),
        ("/**/env_node", {"env_kwargs": "{oops"}, r"'env_kwargs' is not valid JSON"),
        ("/**", {"hidden_sizes": []}, r"'hidden_sizes'"),
        ("/**/fear_node", {"record_sources": []}, r"'record_sources' must list at least one item"),
        ("/**/agent_node", {"record_sources": []}, r"'record_sources' must list at least one item"),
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


def test_a_parameter_file_survives_a_read_and_a_write_whole(tmp_path):
    """ROS built-ins (use_sim_time), other nodes' sections and bag_input are kept: no writer can drop them."""
    from fear_ros.config import read_parameter_file, write_parameter_file

    original = read_parameter_file(REPO / "config" / "robot_sim.yaml")
    assert original.uses_sim_time("agent_node") and original.uses_sim_time("fear_node")
    assert not original.uses_sim_time("env_node")
    written = write_parameter_file(original, tmp_path / "params.yaml")
    again = read_parameter_file(written)
    assert again == original
    document = yaml.safe_load(written.read_text())
    assert document["/**/agent_node"]["ros__parameters"]["use_sim_time"] is True
    assert document["/**/robot_sim_node"]["ros__parameters"]["use_sim_time"] is False
    assert "&id" not in written.read_text()  # rcl refuses YAML aliases


def test_other_node_sections_and_bag_input_are_checked_when_read():
    from fear_ros.config import parameter_file_from_dict

    with pytest.raises(ConfigError, match="did you mean 'rate_hz'"):
        parameter_file_from_dict({"/**/robot_sim_node": {"ros__parameters": {"rate_hx": 5.0}}})
    with pytest.raises(ConfigError, match="storage"):
        parameter_file_from_dict({"/**/recorder_node": {"ros__parameters": {"storage": "zip"}}})
    with pytest.raises(ConfigError, match="'topics' must list at least one item"):
        parameter_file_from_dict({"/**/recorder_node": {"ros__parameters": {"topics": []}}})
    with pytest.raises(ConfigError, match="did you mean 'observation_topic'"):
        parameter_file_from_dict({"bag_input": {"observaton_topic": "scan"}})
    kept = parameter_file_from_dict({"bag_input": {"observation_topic": "scan"}})
    assert kept.bag_input == {"observation_topic": "scan"} and "bag_input" not in kept.to_dict()
