"""The env description on ``env_info``: :class:`~fear_ros.records.EnvInfo` <-> a JSON ``std_msgs/String``.

A learner allocates its networks and buffers from this message, so the subscriber side refuses
anything it could not be built from, or that would make it allocate without bound.
"""

from __future__ import annotations

import json
import math

from std_msgs.msg import String

from fear_ros.core.spaces import is_image_observation
from fear_ros.records import EnvInfo
from msg_adapters.errors import MessageRejected, require_type

KEYS = ("env_id", "observation_shape", "observation_dtype", "num_actions")
#: The observation dtypes an env_info may name (numeric dtypes the buffers and networks take).
OBSERVATION_DTYPES = frozenset(
    {"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float32", "float64"}
)
#: At most this many elements per observation (37 Atari stacks of 4x84x84): a bigger one is refused, not allocated.
MAX_OBSERVATION_ELEMENTS = 2**20
#: The Nature CNN's three convolutions need images of at least 36x36.
MIN_IMAGE_SIDE = 36
MAX_ACTIONS = 2**16


def env_info_to_msg(info: EnvInfo) -> String:
    """``info`` as the JSON object ``{"env_id", "observation_shape", "observation_dtype", "num_actions"}``."""
    document = {
        "env_id": info.env_id,
        "observation_shape": list(info.observation_shape),
        "observation_dtype": info.observation_dtype,
        "num_actions": info.num_actions,
    }
    return String(data=json.dumps(document))


def msg_to_env_info(msg: String) -> EnvInfo:
    """Parse and check an env description; anything a learner could not be built from is rejected."""
    require_type(msg, String)
    try:
        data = json.loads(msg.data)
    except (ValueError, RecursionError) as err:  # RecursionError: nesting deeper than the decoder's stack
        raise MessageRejected("layout", f"env_info is not JSON: {err}") from None
    if not isinstance(data, dict) or not set(KEYS) <= data.keys():
        raise MessageRejected("layout", f"env_info must be an object with {sorted(KEYS)}")
    env_id, shape, dtype, num_actions = (data[key] for key in KEYS)
    if not isinstance(env_id, str) or not isinstance(dtype, str):
        raise MessageRejected("layout", "env_info's env_id and observation_dtype must be strings")
    if not isinstance(shape, list) or not shape or not all(type(size) is int for size in shape):
        raise MessageRejected("layout", f"observation_shape must be a non-empty list of integers, got {shape!r}")
    if type(num_actions) is not int:
        raise MessageRejected("layout", f"num_actions must be an integer, got {num_actions!r}")
    if min(shape) < 1 or math.prod(shape) > MAX_OBSERVATION_ELEMENTS:
        raise MessageRejected("size", f"observation_shape {shape} is not 1 to {MAX_OBSERVATION_ELEMENTS} elements")
    if dtype not in OBSERVATION_DTYPES:
        raise MessageRejected("dtype", f"observation_dtype {dtype!r} is not one of {sorted(OBSERVATION_DTYPES)}")
    if is_image_observation(shape, dtype) and min(shape[1:]) < MIN_IMAGE_SIDE:
        raise MessageRejected("size", f"image observations need at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} pixels")
    if not 1 <= num_actions <= MAX_ACTIONS:
        raise MessageRejected("range", f"num_actions {num_actions} outside [1, {MAX_ACTIONS}]")
    return EnvInfo(env_id, tuple(shape), dtype, num_actions)
