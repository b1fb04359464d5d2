"""Independent, reproducible random streams derived from one experiment seed.

Every consumer (env, networks, exploration, replay sampling, fear sampling) gets its own stream,
so the reference trainer and the separate ROS processes draw exactly the same numbers.
"""

from __future__ import annotations

import numpy as np

# Append only: a stream's index is part of its seed, so reordering would change every run.
_STREAMS = (
    "env",
    "q_network",
    "fear_network",
    "exploration",
    "replay",
    "fear_sampling",
    "holdout",
    "command_fear_network",
    "command_fear_sampling",
    "command_fear_holdout",
)


def derive_seed(seed: int, stream: str) -> int:
    """A 31-bit seed for ``stream``, independent of the other streams of the same experiment seed."""
    index = _STREAMS.index(stream)
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] & 0x7FFFFFFF)


def make_rng(seed: int, stream: str) -> np.random.Generator:
    """A numpy Generator for ``stream``."""
    return np.random.default_rng(derive_seed(seed, stream))
