"""How a shield and an observed fleet are wired into a run plan, decided once for every entry point.

:func:`shield_parameters` completes a ``shield_node`` section from the experiment (the state and
command encoding F(s, u) was learnt with), :func:`agent_behind_shield` routes agent_node's commands
through the shield and back, :func:`fleet_shield_parameters` / :func:`fleet_robot_parameters` give each
robot of a fleet its shield's trust and its own seeds, and :func:`shield_wiring_note` says when a
configuration would shield nothing. :mod:`fear_ros.run_plan` calls them; nothing here starts a node.
"""

from __future__ import annotations

from typing import Any

from fear_ros import topics
from fear_ros.config import ConfigError, ExperimentConfig, ParameterFile, ShieldNodeOptions, coerce, node_section


def shield_wiring_note(parameters: ParameterFile) -> str | None:
    """A line when the controller does not publish where the shield listens (it would shield nothing), or, in
    observe mode, when fear_node learns from the commands before the shield instead of the executed ones, or
    does not hear the requests that tell it which commands the shield replaced."""
    if "shield_node" not in parameters.other_nodes:
        return None
    values = parameters.other_nodes["shield_node"]
    if values.get("command_type", "twist") == "action":
        return None
    listens = values.get("input_topic") or "cmd_vel_in"
    experiment = parameters.experiment
    if experiment.fear_node.learn_from == "observe":
        sends = values.get("output_topic") or "cmd_vel_out"
        if experiment.fear_node.command_topic != sends:
            return (
                f"fear_node observes '{experiment.fear_node.command_topic}' but shield_node sends on '{sends}': "
                "F(s, u) would not learn the commands the robot executes"
            )
        if experiment.fear_node.request_topic != listens:
            return (
                f"fear_node's request_topic is '{experiment.fear_node.request_topic}', not shield_node's input "
                f"'{listens}': it cannot tell which commands the shield replaced, and F(s, u) would learn what the "
                "shield let through as safe because the shield acted next"
            )
        if "wander_node" not in parameters.other_nodes:
            return None
        controller, publishes = "wander_node", parameters.other_nodes["wander_node"].get("command_topic", "cmd_vel")
    elif experiment.agent_node.stepping == "realtime":
        controller, publishes = "agent_node", experiment.agent_node.command_topic
    else:
        return None
    if publishes == listens:
        return None
    return (
        f"{controller} publishes on '{publishes}' but shield_node listens on '{listens}': nothing it sends is shielded"
    )


def shield_parameters(experiment: ExperimentConfig, values: dict[str, Any]) -> dict[str, Any]:
    """The shield_node section completed from the experiment, decided once: ConfigError if they disagree.

    The shield must judge commands in the state F(s, u) was learnt in and encode them as fear_node does
    (else every snapshot is refused by its fingerprint): ``state_topics`` and ``stamp_source`` default to
    the fear learner's (agent_node's real-time ones, or fear_node's in observe mode), the twist limits to
    fear_node's ``command_max_linear_x`` / ``command_max_angular_z``. And it needs an F(s, u) at all:
    fear_node's ``command_fear``, or an ``initial_fear_checkpoint``.
    """
    section = node_section("shield_node")
    values = dict(values)
    fear, fear_node, agent_node = experiment.fear, experiment.fear_node, experiment.agent_node
    observing = getattr(fear_node, "learn_from", "records") == "observe"
    learner = fear_node if observing else agent_node
    if agent_node.stepping == "realtime" or observing:
        for name in ("state_topics", "stamp_source"):
            values.setdefault(name, getattr(learner, name))
    options = coerce(ShieldNodeOptions, values, section)
    if options.state_topics.strip() in ("", "[]"):
        raise ConfigError(f"{section}: state_topics is empty; give the state parts F(s, u) was learnt from")
    if not fear.command_fear and not options.initial_fear_checkpoint:
        raise ConfigError(
            f"{section}: no F(s, u) to shield with: set command_fear: true for fear_node, or initial_fear_checkpoint"
        )
    wanted = "discrete" if options.command_type == "action" else "twist"
    if fear.command_fear and fear.command_encoding != wanted:
        raise ConfigError(
            f"{section}: command_type {options.command_type} needs fear_node's command_encoding {wanted}, "
            f"not {fear.command_encoding}"
        )
    if fear.command_fear and wanted == "twist":
        for own, theirs in (("max_linear_x", "command_max_linear_x"), ("max_angular_z", "command_max_angular_z")):
            limit = getattr(fear, theirs)
            if own in values and float(values[own]) != limit:
                raise ConfigError(
                    f"{section}: {own} {values[own]} differs from fear_node's {theirs} {limit}; F(s, u) "
                    "encodes commands by these limits, so they must agree"
                )
            values[own] = limit
    return values


def fleet_shield_parameters(namespace: str, values: dict[str, Any]) -> dict[str, Any]:
    """What a shield in ``robot<i>/`` needs to use the fleet's one F(s, u): fear_node's snapshots by their
    absolute name, from that fear node only (its fully qualified name), unless the section says otherwise."""
    fear_namespace = topics.join_namespace(namespace)
    filled = {}
    if "command_fear_model_topic" not in values:
        filled["command_fear_model_topic"] = f"{fear_namespace}/{topics.COMMAND_FEAR_MODEL}"
    if "trusted_fear_publishers" not in values:
        filled["trusted_fear_publishers"] = [f"{fear_namespace}/fear_node"]
    return filled


def fleet_robot_parameters(parameters: ParameterFile, index: int) -> dict[str, Any]:
    """The parameter file of robot ``index`` (0-based) of an observed fleet: its own seeds, one /clock.

    The simulator and the controller of robot k draw from seed + k (else every robot would start at the
    same pose and wander the same way); only robot1's simulator publishes /clock, the one time of the run.
    """
    document = parameters.to_dict()
    common_seed = parameters.experiment.common.seed
    for name in ("robot_sim_node", "wander_node"):
        if name in parameters.other_nodes:
            values = document[node_section(name)]["ros__parameters"]
            values["seed"] = int(values.get("seed", common_seed)) + index
    if "robot_sim_node" in parameters.other_nodes:
        values = document[node_section("robot_sim_node")]["ros__parameters"]
        values["publish_clock"] = bool(values.get("publish_clock", True)) and index == 0
    return document


def agent_behind_shield(experiment: ExperimentConfig, shield: dict[str, Any]) -> None:
    """Put agent_node behind the shield (in place), decided once; ConfigError where it cannot be.

    Lockstep, ``command_type: action``: the agent publishes on the shield's input (``action_in``), the
    shield on ``action``, where env_node steps, so each record carries the executed action; env_node waits
    for one more record subscriber, the shield. Real time,
    ``twist``: the agent hears what the shield sends (``executed_command_topic``), so its records and replay
    hold the executed command, not the one it asked for. Observe mode has no agent.
    """
    agent = experiment.agent_node
    if experiment.fear_node.learn_from == "observe":
        return
    section, command_type = node_section("shield_node"), shield.get("command_type", "twist")
    if agent.stepping == "realtime":
        if command_type == "action":
            raise ConfigError(f"{section}: a real-time agent_node sends geometry_msgs/Twist; use command_type twist")
        if command_type == "twist" and not agent.executed_command_topic:
            agent.executed_command_topic = shield.get("output_topic") or "cmd_vel_out"
        return
    if command_type != "action":
        raise ConfigError(f"{section}: a lockstep agent_node sends std_msgs/Int32 actions; use command_type action")
    listens = shield.get("input_topic") or "action_in"
    shield["output_topic"] = sends = shield.get("output_topic") or topics.ACTION
    if sends != topics.ACTION or listens == topics.ACTION:
        raise ConfigError(
            f"{section}: env_node steps on '{topics.ACTION}', so the shield sends there (output_topic) and listens "
            f"elsewhere (input_topic, e.g. action_in); got input '{listens}', output '{sends}'"
        )
    # The shield judges each action in the state of the record it answers (it takes step_record too), so the
    # first record waits for its subscription as well.
    experiment.env_node.wait_for_subscribers += 1
    if agent.action_topic == topics.ACTION:
        agent.action_topic = listens
    elif agent.action_topic != listens:
        raise ConfigError(f"agent_node action_topic '{agent.action_topic}' is not the shield's input_topic '{listens}'")
