"""Which observation a lockstep action answers: a shield must judge an action in the state it was chosen in.

In lockstep, env_node publishes a record and waits; the agent answers each record that does not end an
episode with one action. Record and action reach the shield on different topics, from different nodes,
so either may arrive first. :class:`LockstepPairing` pairs them in order: an action is judged with the
newest unanswered record, and waits for that record when it came first. Judging it with the latest
observation instead would, in that race, judge it in the previous step's state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

Action = TypeVar("Action")


@dataclass
class LockstepPairing(Generic[Action]):
    """Pairs lockstep records and actions: each ``add_*`` returns (observation, action) once both are in."""

    #: The observation of the newest record no action has answered yet.
    awaiting: np.ndarray | None = None
    #: An action that arrived before the record it answers.
    early_action: Action | None = None
    #: Actions that came while another early one waited (a restarted agent): the newer one is kept.
    dropped_actions: int = 0

    def add_record(self, observation: np.ndarray, ends_episode: bool) -> tuple[np.ndarray, Action] | None:
        """A record from env_node; one that ends an episode awaits no action (a reset record follows)."""
        if ends_episode:
            self.awaiting = None
            return None
        self.awaiting = observation
        if self.early_action is None:
            return None
        return self._pair(self.early_action)

    def add_action(self, action: Action) -> tuple[np.ndarray, Action] | None:
        """An action from the agent: paired with the unanswered record, or kept until it arrives."""
        if self.awaiting is None:
            self.dropped_actions += self.early_action is not None
            self.early_action = action
            return None
        return self._pair(action)

    def _pair(self, action: Action) -> tuple[np.ndarray, Action]:
        observation = self.awaiting
        assert observation is not None
        self.awaiting, self.early_action = None, None
        return observation, action
