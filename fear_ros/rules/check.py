"""Every catastrophe and reward rule of an experiment, checked before any node starts.

Pure (no message classes), so the run plan can call it: a robot rule's ``state`` index is checked
against the state vector when agent_node builds its robot interface.
"""

from __future__ import annotations

from fear_ros.config.experiment import ExperimentConfig
from fear_ros.rules.auto import resolve_env_rule
from fear_ros.rules.parsing import ROBOT, parse_catastrophe, parse_reward


def check_rules(experiment: ExperimentConfig) -> str | None:
    """:class:`~fear_ros.config.fields.ConfigError` (one line) for a bad rule; else the note to log or ``None``.

    Lockstep runs check env_node's ``catastrophe`` (the note names what ``auto`` picked); real-time
    runs check agent_node's ``catastrophe_rule`` and ``reward_rule``.
    """
    options = experiment.agent_node
    if options.stepping != "realtime":
        return resolve_env_rule(experiment.env.catastrophe, experiment.env.env_id)[1]
    parse_catastrophe(options.catastrophe_rule, "catastrophe_rule", ROBOT)
    parse_reward(options.reward_rule, "reward_rule")
    return None
