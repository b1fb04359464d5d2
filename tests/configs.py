"""The shipped experiment configs, and copies of them cut to a test's budget."""

from __future__ import annotations

from pathlib import Path

import yaml

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"

# An Atari run that trains (fear model, Q updates, a target sync) within a few hundred CPU steps.
SMALL_ATARI_BUDGET: dict[str, dict[str, int]] = {
    "/**": {"fear_sync_interval": 50},
    "/**/fear_node": {"fear_warmup_steps": 20, "danger_capacity": 2000, "safe_capacity": 2000},
    "/**/agent_node": {
        "learning_starts": 50,
        "replay_capacity": 2000,
        "phase_in_steps": 100,
        "epsilon_decay_steps": 100,
        "target_update_interval": 100,
        "checkpoint_interval": 0,
    },
}


def config_copy(directory: Path, name: str, changes: dict[str, dict]) -> Path:
    """``config/<name>.yaml`` written to ``directory`` with ``changes`` ({section: {parameter: value}}) applied."""
    document = yaml.safe_load((CONFIG_DIR / f"{name}.yaml").read_text())
    for section, values in changes.items():
        document[section]["ros__parameters"].update(values)
    path = directory / f"{name}.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def small_atari_config(directory: Path, game: str, total_steps: int) -> Path:
    """A copy of the shipped ``game`` config on the small Atari budget, ``total_steps`` env steps long."""
    agent = {**SMALL_ATARI_BUDGET["/**/agent_node"], "total_steps": total_steps}
    return config_copy(directory, game, {**SMALL_ATARI_BUDGET, "/**/agent_node": agent})


def ros_arguments(program: str, parameters: dict[str, object]) -> list[str]:
    """``rclpy.init`` arguments setting each parameter with ``-p name:=value``."""
    arguments = [program, "--ros-args"]
    for name, value in parameters.items():
        arguments += ["-p", f"{name}:={value}"]
    return arguments
