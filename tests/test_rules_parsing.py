"""fear_ros.rules.parsing: one grammar for env and robot rules, shorthands, composition, one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from fear_ros.config import ConfigError
from fear_ros.rules.parsing import (
    ENV,
    ROBOT,
    Combination,
    Condition,
    conditions,
    describe,
    parse_catastrophe,
    parse_reward,
)


def env(config: object) -> object:
    return parse_catastrophe(config, "catastrophe", ENV)


@pytest.mark.parametrize(
    ("text", "kind", "options"),
    [
        ("terminated", "terminated", {}),
        ("lives", "lives", {}),
        ("freeway_collision", "freeway_collision", {}),
        ("info:crashed", "info", {"key": "crashed"}),
        ('{"kind": "info", "key": "collision"}', "info", {"key": "collision"}),
        ({"kind": "reward_at_most", "threshold": -100}, "reward_at_most", {"threshold": -100.0}),
        ('{"kind": "state", "index": 2, "below": -0.5}', "state", {"index": 2, "above": None, "below": -0.5}),
        (["terminated"], "terminated", {}),  # a one-condition list is that condition
    ],
)
def test_shorthands_objects_and_json_give_one_condition(text: object, kind: str, options: dict) -> None:
    rule = env(text)
    assert isinstance(rule, Condition) and rule.kind == kind and dict(rule.options) == options


def test_lists_are_any_and_combinations_nest() -> None:
    rule = env('["info:crashed", {"all": ["terminated", {"kind": "reward_at_most", "threshold": -100}]}]')
    assert isinstance(rule, Combination) and rule.op == "any"
    assert [c.kind for c in conditions(rule)] == ["info", "terminated", "reward_at_most"]
    assert describe(rule) == "info:crashed or (terminated and reward_at_most(threshold=-100.0))"
    assert rule.children[1].where == "parameter 'catastrophe'[1].all"


def test_robot_rules_and_the_state_kind_shared_by_both_worlds() -> None:
    rule = parse_catastrophe(
        '{"any": [{"kind": "bool_topic", "topic": "bumper"}, {"kind": "state", "index": 0, "above": 2}]}',
        "catastrophe_rule",
        ROBOT,
    )
    assert [c.kind for c in conditions(rule)] == ["bool_topic", "state"]
    assert env({"kind": "state", "index": 0, "above": 2}).kind == "state"


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ("termnated", r"^parameter 'catastrophe': unknown catastrophe 'termnated' \(did you mean 'terminated'\?\)"),
        ("crashed", r"unknown catastrophe 'crashed' \(an info key\? write 'info:crashed'\)"),
        ("info:", r"\(info\): 'key' must be a non-empty string"),
        (
            '{"kind": "reward_at_most"}',
            r"^parameter 'catastrophe' \(reward_at_most\): missing option\(s\) \['threshold'\]$",
        ),
        ('{"kind": "reward_at_most", "treshold": 1}', r"unknown option 'treshold' \(did you mean 'threshold'\?\)"),
        ('{"kind": "reward_at_most", "threshold": "low"}', r"'threshold' must be a finite number, got 'low'"),
        ('{"kind": "state", "index": 1}', "exactly one of 'above' or 'below'"),
        ('{"kind": "state", "index": 1, "above": 0, "below": 1}', "exactly one of 'above' or 'below'"),
        ('{"kind": "state", "index": -1, "above": 0}', r"'index' must be an index >= 0"),
        ('{"kind": "terminatd"}', r"unknown catastrophe kind 'terminatd' \(did you mean 'terminated'\?\)"),
        ('{"kind": "bool_topic", "topic": "bumper"}', r"runs on robot messages \(agent_node's real-time"),
        ("bool_topic", r"kind 'bool_topic' needs \['topic'\]"),
        ('{"all": []}', r"'catastrophe'.all: a rule needs at least one condition"),
        ('{"all": "terminated"}', "must be a list of rules"),
        ('{"any": ["lives"], "all": ["lives"]}', "takes no other key"),
        ('["lives", 3]', r"'catastrophe'\[1\]: a rule is a kind object"),
        ('["auto", "lives"]', "'auto' stands alone"),
        ("auto", "'auto' stands alone"),  # resolved by fear_ros.rules.auto before parsing
        ("[terminated", "is not valid JSON"),
    ],
)
def test_mistakes_are_one_line_naming_the_place(config: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        env(config)
    assert "\n" not in str(caught.value)


def test_robot_world_refuses_env_kinds() -> None:
    with pytest.raises(ConfigError, match=r"catastrophe_rule' \(lives\): kind 'lives' runs on gymnasium env steps"):
        parse_catastrophe("lives", "catastrophe_rule", ROBOT)


def test_reward_rules() -> None:
    rule = parse_reward('{"kind": "angular_progress", "topic": "odom", "center": [1, 2]}')
    assert rule.kind == "angular_progress" and dict(rule.options) == {
        "topic": "odom",
        "center": [1.0, 2.0],
        "reward_per_lap": 1.0,
    }
    for config, message in [
        ('{"kind": "speed", "topic": "odom"}', "unknown reward kind 'speed'"),
        ('{"kind": "forward_speed", "topic": "odom", "scale": "fast"}', "'scale' must be a finite number"),
        ('{"kind": "float_topic"}', r"missing option\(s\) \['topic'\]"),
        ('[{"kind": "float_topic", "topic": "reward"}]', "must be an object"),
        ('{"kind": "terminated"}', "unknown reward kind"),
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_reward(config)


DOCS = Path(__file__).resolve().parents[1] / "docs"


def fenced(page: Path, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", page.read_text(encoding="utf-8"), re.M | re.S)


def test_every_rule_the_docs_show_parses() -> None:
    """docs/rules.md's JSON examples (an env or a robot rule) and the YAML snippets' catastrophe values."""
    rules = fenced(DOCS / "rules.md", "json")
    assert len(rules) >= 5
    for text in rules:
        errors = []
        for parse in (env, lambda t: parse_catastrophe(t, "catastrophe_rule", ROBOT), parse_reward):
            try:
                parse(text)
                break
            except ConfigError as err:
                errors.append(str(err))
        else:
            pytest.fail(f"docs/rules.md shows a rule that is none of env, robot or reward: {text}{errors}")
    snippets = [yaml.safe_load(t) for page in ("rules.md", "gymnasium_envs.md") for t in fenced(DOCS / page, "yaml")]
    shown = [s["/**/env_node"]["ros__parameters"]["catastrophe"] for s in snippets if "/**/env_node" in s]
    assert len(shown) >= 3
    for text in shown:
        env(text)
