"""``catastrophe: auto``: the rule for an environment this project knows, by its registered entry point.

Only the paper's environments are known; any other id is refused with the rules to choose from,
because no guess is safe: "every termination" counts LunarLander's landings and Acrobot's goal as
crashes. The pick is made from the gymnasium registry (no env is built), so it runs at plan time.
"""

from __future__ import annotations

import gymnasium as gym

from fear_ros.config.fields import ConfigError
from fear_ros.rules.parsing import ENV, Rule, parse_catastrophe

#: Entry point -> (rule, why). ALE games are handled apart (the game decides).
KNOWN_ENTRY_POINTS = {
    "fear_ros.envs.adventure_seeker:AdventureSeekerEnv": (
        "info:catastrophe",
        "Adventure Seeker reports its own fall in info['catastrophe']",
    ),
    "gymnasium.envs.classic_control.cartpole:CartPoleEnv": (
        "terminated",
        "CartPole ends early only when the pole falls or the cart leaves the track",
    ),
}
ALE_ENTRY_POINT = "ale_py.env:AtariEnv"


def auto_rule(env_id: str) -> tuple[str, str]:
    """``(rule, note)`` that ``auto`` picks for ``env_id``; :class:`ConfigError` for an env it does not know.

    The note is one line for the log, naming the rule and why.
    """
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        spec = None
    entry_point = spec.entry_point if spec is not None and isinstance(spec.entry_point, str) else ""
    if entry_point == ALE_ENTRY_POINT:
        game = str(spec.kwargs.get("game", ""))
        if game == "freeway":
            rule, why = "freeway_collision", "Freeway has no lives: a car hitting the chicken, read from RAM"
        else:
            rule, why = "lives", f"ALE {game or 'game'}: a lost life"
    elif entry_point in KNOWN_ENTRY_POINTS:
        rule, why = KNOWN_ENTRY_POINTS[entry_point]
    else:
        raise ConfigError(
            f"parameter 'catastrophe' = 'auto' knows Adventure Seeker, CartPole and ALE games, not {env_id!r}: "
            "write its rule, e.g. 'info:<key>' (a bool the env reports, such as crashed), 'terminated' (every "
            "end that is not a time limit), 'lives', or a combination such as "
            '\'{"all": ["terminated", {"kind": "reward_at_most", "threshold": -100}]}\' (docs/rules.md)'
        )
    return rule, f"catastrophe: auto picked {rule!r} for {env_id} ({why})"


def resolve_env_rule(catastrophe: str, env_id: str) -> tuple[Rule, str | None]:
    """``EnvConfig.catastrophe`` parsed, ``auto`` resolved for ``env_id``: ``(rule, note)``.

    The note names what ``auto`` picked (``None`` for a rule written out). The env's modules must be
    imported first, so that a third-party id is registered.
    """
    note = None
    if catastrophe == "auto":
        catastrophe, note = auto_rule(env_id)
    return parse_catastrophe(catastrophe, "catastrophe", ENV), note
