"""What an observation space is, decided from its shape and dtype alone (no torch, no ROS)."""

from __future__ import annotations

from collections.abc import Sequence


def is_image_observation(observation_shape: Sequence[int], observation_dtype: str) -> bool:
    """Image stacks are uint8 arrays of shape (C, H, W)."""
    return len(observation_shape) == 3 and observation_dtype == "uint8"
