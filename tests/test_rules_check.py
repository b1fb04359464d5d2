"""fear_ros.rules.check: a bad rule stops the run plan before any node starts; auto's pick becomes a note."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from fear_ros.config import ConfigError, ExperimentConfig
from fear_ros.rules.check import check_rules
from fear_ros.run_plan import RunRequest, plan_run

REPO = Path(__file__).resolve().parents[1]


def test_lockstep_checks_the_env_rule_and_notes_what_auto_picked() -> None:
    experiment = ExperimentConfig()
    assert "auto picked 'info:catastrophe' for fear_ros/AdventureSeeker-v0" in check_rules(experiment)
    experiment.env.catastrophe = "info:crashed"
    assert check_rules(experiment) is None
    experiment.env.catastrophe = '{"all": ["terminated", "reward_at_most"]}'
    with pytest.raises(ConfigError, match=r"'catastrophe'.all\[1\]: kind 'reward_at_most' needs \['threshold'\]"):
        check_rules(experiment)


def test_realtime_checks_the_robot_rules() -> None:
    experiment = ExperimentConfig()
    experiment.agent_node.stepping = "realtime"
    experiment.env.catastrophe = "nonsense"  # no env node in a real-time run: not checked
    assert check_rules(experiment) is None
    experiment.agent_node.catastrophe_rule = '{"kind": "min_range_below", "topic": "scan", "radius": 0}'
    with pytest.raises(ConfigError, match=r"'catastrophe_rule' \(min_range_below\): 'radius' must be a positive"):
        check_rules(experiment)
    experiment.agent_node.catastrophe_rule = '{"kind": "bool_topic", "topic": "bumper"}'
    experiment.agent_node.reward_rule = '{"kind": "forward_speed", "topic": "odom", "scael": 2}'
    with pytest.raises(ConfigError, match=r"unknown option 'scael' \(did you mean 'scale'\?\)"):
        check_rules(experiment)


def config_with(tmp_path: Path, section: str, values: dict) -> Path:
    document = yaml.safe_load((REPO / "config" / "cartpole.yaml").read_text())
    document[section]["ros__parameters"].update(values)
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def test_the_run_plan_refuses_a_bad_rule_and_logs_autos_pick(tmp_path: Path) -> None:
    plan = plan_run(RunRequest(str(REPO / "config" / "cartpole.yaml"), str(tmp_path / "out")))
    assert any("auto picked 'terminated' for CartPole-v0" in note for note in plan.notes)
    bad = config_with(tmp_path, "/**/env_node", {"env_id": "Acrobot-v1"})
    with pytest.raises(ConfigError, match="'auto' knows .* not 'Acrobot-v1'"):
        plan_run(RunRequest(str(bad), str(tmp_path / "out")))
    bad = config_with(tmp_path, "/**/env_node", {"catastrophe": "info:"})
    with pytest.raises(ConfigError, match="'key' must be a non-empty string"):
        plan_run(RunRequest(str(bad), str(tmp_path / "out")))
