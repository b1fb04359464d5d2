"""Which DDS domain a fear_ros process talks on, and how far discovery reaches.

Training defaults to localhost-only discovery on a project-specific domain id, so a run on a shared
network neither hears nor disturbs other ROS 2 graphs (and a stray publisher elsewhere cannot feed
it fake catastrophes). Whatever the user has set in the environment wins: a robot on another host
needs ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and its domain id, set explicitly. With Fast DDS, fear_ros
processes also announce themselves every 0.5 s (:data:`FASTDDS_PROFILE`), so that nodes started together
find each other at once.

Parallel runs on one machine (benchmark seeds, test sessions) each claim a private domain id with
:func:`claim_private_domain_id`, so their identically named topics never cross.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import MutableMapping
from pathlib import Path
from typing import IO

#: The domain a fear_ros run uses when ``ROS_DOMAIN_ID`` is unset (ROS's own default is 0).
DEFAULT_DOMAIN_ID = 73

#: Ids handed out to parallel runs. Fast DDS derives its ports from the id; 1..100 stays well inside
#: the valid range (0..232).
PRIVATE_DOMAIN_IDS = range(1, 101)

#: Fast DDS participant defaults for fear_ros processes: see the comment in the file.
FASTDDS_PROFILE = Path(__file__).with_name("fastdds_discovery.xml")

#: Where Fast DDS looks for a profiles file: Jazzy's Fast DDS 2.x reads the first, Fast DDS 3 the second.
FASTDDS_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")

_held_locks: list[IO[str]] = []  # open lock files: a claimed id stays reserved until this process exits


def apply_training_defaults(environ: MutableMapping[str, str] = os.environ) -> None:
    """Default to localhost-only discovery and :data:`DEFAULT_DOMAIN_ID` where the user set neither, and to
    :data:`FASTDDS_PROFILE` (:func:`use_fast_announcements`)."""
    if "ROS_LOCALHOST_ONLY" not in environ:  # the deprecated switch, when set, is the user's choice
        environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    environ.setdefault("ROS_DOMAIN_ID", str(DEFAULT_DOMAIN_ID))
    use_fast_announcements(environ)


def use_fast_announcements(environ: MutableMapping[str, str] = os.environ) -> None:
    """Point Fast DDS at :data:`FASTDDS_PROFILE` (participants announce every 0.5 s, not 3 s), unless the user
    has a profiles file of their own or another middleware is chosen. Read when a process creates its first
    participant, so it must be set before ``rclpy.init``; children inherit it."""
    if any(environ.get(name) for name in FASTDDS_PROFILE_VARIABLES):
        return
    if not environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp").startswith("rmw_fastrtps"):
        return
    if not FASTDDS_PROFILE.is_file():  # an install without its package data: Fast DDS's own defaults
        return
    environ[FASTDDS_PROFILE_VARIABLES[0]] = str(FASTDDS_PROFILE)


def claim_private_domain_id(prefix: str = "fear_ros-domain") -> int:
    """A domain id no other process on this machine holds (first free one from the pid, via a file lock).

    The lock is held until this process exits; children started with the id in their environment
    share it. When every id is taken, one is shared rather than failing.
    """
    start = os.getpid() % len(PRIVATE_DOMAIN_IDS)
    for offset in range(len(PRIVATE_DOMAIN_IDS)):
        domain_id = PRIVATE_DOMAIN_IDS[(start + offset) % len(PRIVATE_DOMAIN_IDS)]
        lock = open(Path(tempfile.gettempdir()) / f"{prefix}-{domain_id}.lock", "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        _held_locks.append(lock)
        return domain_id
    return PRIVATE_DOMAIN_IDS[start]


def isolate_this_process(environ: MutableMapping[str, str] = os.environ) -> int:
    """Put this process (and children inheriting ``environ``) on a private, localhost-only domain."""
    domain_id = claim_private_domain_id()
    environ["ROS_DOMAIN_ID"] = str(domain_id)
    environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    environ["ROS_STATIC_PEERS"] = ""
    environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; when set it overrides the range
    use_fast_announcements(environ)
    return domain_id
