"""fear_ros.rules.auto: ``catastrophe: auto`` picks by registered entry point, says so, and refuses the rest."""

from __future__ import annotations

import pytest

import fear_ros.envs  # noqa: F401  (registers Adventure Seeker and the ALE ids)
from fear_ros.config import ConfigError
from fear_ros.rules.auto import auto_rule, resolve_env_rule


@pytest.mark.parametrize(
    ("env_id", "rule"),
    [
        ("fear_ros/AdventureSeeker-v0", "info:catastrophe"),
        ("CartPole-v0", "terminated"),
        ("CartPole-v1", "terminated"),
        ("ALE/Freeway-v5", "freeway_collision"),
        ("Freeway-v4", "freeway_collision"),  # another id of the same game
        ("ALE/Seaquest-v5", "lives"),
    ],
)
def test_known_envs(env_id: str, rule: str) -> None:
    picked, note = auto_rule(env_id)
    assert picked == rule
    assert note.startswith(f"catastrophe: auto picked {rule!r} for {env_id} (")


@pytest.mark.parametrize("env_id", ["Acrobot-v1", "LunarLander-v3", "MountainCar-v0", "NoSuchEnv-v0"])
def test_unknown_envs_are_refused_with_the_rules_to_write(env_id: str) -> None:
    with pytest.raises(ConfigError, match=rf"'auto' knows .* not '{env_id}': write its rule, e.g. 'info:<key>'"):
        auto_rule(env_id)


def test_resolve_parses_a_written_rule_and_notes_only_auto() -> None:
    rule, note = resolve_env_rule("info:crashed", "LunarLander-v3")
    assert rule.kind == "info" and note is None
    rule, note = resolve_env_rule("auto", "CartPole-v0")
    assert rule.kind == "terminated" and "CartPole" in note
