"""shield_node's parts that are not the node: its command set and encoding from its options, and its state message.

Kept apart so shield_node.py holds only the lifecycle, the subscriptions and the calls into
:class:`fear_ros.core.shield.Shield`.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from fear_ros.config import ConfigError, ShieldNodeOptions
from fear_ros.core.command_fear import CommandEncoding
from fear_ros.core.shield import Reason, ShieldMode, ShieldOutcome, twist_commands
from fear_ros.core.shield_commands import CommandSpace, DiscreteActions
from msg_adapters.twist import TwistTable

_STATE_LEVEL = {"pass": DiagnosticStatus.OK, "intervened": DiagnosticStatus.WARN, "fail_safe": DiagnosticStatus.ERROR}


def command_space(options: ShieldNodeOptions) -> CommandSpace:
    """The commands the shield chooses among: the twist candidates, or the action set; ConfigError if unusable."""
    if options.command_type != "action":
        return twist_commands(options)
    try:
        table = TwistTable.from_json(options.twist_table).actions if options.twist_table else None
        num_actions = options.num_actions or (len(table) if table else 0)
        if num_actions < 1:
            raise ValueError("command_type action needs num_actions or a twist_table")
        if options.safe_action < 0:
            if table is None:
                raise ValueError("safe_action -1 means the twist table's [0, 0] entry, but there is no twist_table")
            if num_actions != len(table):
                raise ValueError(f"num_actions {num_actions} disagrees with the twist table's {len(table)} entries")
            return DiscreteActions.from_twist_table(table)
        return DiscreteActions(num_actions, options.safe_action, table)
    except ValueError as err:
        raise ConfigError(f"shield_node: {err}") from None


def command_encoding(options: ShieldNodeOptions, space: CommandSpace) -> CommandEncoding:
    """How the fear node encodes commands for F(s, u): the action set one-hot, or twists over the speed limits."""
    if isinstance(space, DiscreteActions):
        return CommandEncoding.discrete(space.num_actions)
    return CommandEncoding.twist(options.max_linear_x, options.max_angular_z)


def _number(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.4f}"


def _command_text(command: np.ndarray | None) -> str:
    if command is None:
        return ""
    return " ".join(f"{float(v):.4f}" for v in np.atleast_1d(command)) if command.ndim else str(int(command))


def shield_state_status(
    outcome: ShieldOutcome, mode: ShieldMode, requested: np.ndarray | None, model_step: int, node_name: str
) -> DiagnosticStatus:
    """The ``shield_state`` message of one decision: level OK (passed), WARN (intervened), ERROR (fail-safe)."""
    decision = outcome.decision
    if decision.reason.is_fail_safe:
        kind = "fail_safe"
    else:
        kind = "pass" if decision.reason is Reason.PASS else "intervened"
    observing = mode is ShieldMode.OBSERVE
    sent_danger = outcome.requested_danger if observing and not decision.reason.is_fail_safe else decision.danger
    values = {
        "mode": mode.value,
        "reason": decision.reason.value,
        "intervened": str(kind == "intervened" and not observing).lower(),
        "would_intervene": str(kind == "intervened").lower(),
        "requested": _command_text(requested),
        "requested_danger": _number(outcome.requested_danger),
        "chosen": _command_text(decision.command),
        "chosen_danger": _number(decision.danger),
        "sent": _command_text(outcome.command),
        "sent_danger": _number(sent_danger),
        "engaged": str(outcome.engaged).lower(),
        "model_step": str(model_step),
    }
    return DiagnosticStatus(
        level=_STATE_LEVEL[kind],
        name="fear_ros/shield_node",
        message=f"observe: would {decision.reason.value}" if observing else decision.reason.value,
        hardware_id=node_name,
        values=[KeyValue(key=key, value=value) for key, value in values.items()],
    )
