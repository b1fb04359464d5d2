"""The rule language: which steps or messages are catastrophes, and a robot's reward (docs/rules.md).

One grammar (:mod:`.parsing`) for gymnasium envs and robot stacks; each world evaluates it its own way:

- :mod:`.parsing`: configuration text -> a validated rule tree; one-line errors naming the key.
- :mod:`.auto`: ``catastrophe: auto``, the rule for an env this project knows (refuses the others).
- :mod:`.env_catastrophe`: a rule evaluated on each env step (obs, reward, terminated, truncated, info).
- :mod:`.robot_catastrophe`: a rule evaluated on each robot message, latched between agent ticks.
- :mod:`.robot_reward`: a robot's reward from its messages, one value per agent tick.
- :mod:`.robot`: state + catastrophe + reward + twist table, the real-time agent's robot interface.
- :mod:`.check`: every rule of an experiment, checked at plan time (before any node starts).

This package imports ``msg_adapters`` and ``fear_ros.config`` only; ``fear_ros.envs`` applies its
env rules (``info["catastrophe"]``), agent_node's real-time driver its robot interface.
"""
