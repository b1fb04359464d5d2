"""QoS profiles, chosen per kind of data."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABLE, BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
TRANSIENT_LOCAL, VOLATILE = DurabilityPolicy.TRANSIENT_LOCAL, DurabilityPolicy.VOLATILE


def keep_last(depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy) -> QoSProfile:
    """A KEEP_LAST profile of ``depth`` messages."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability)


#: Per-step training data: nothing may be dropped; transient-local history lets a subscriber that
#: matched a moment late still receive the first records.
STEP_QOS = keep_last(1000, RELIABLE, TRANSIENT_LOCAL)

#: Actions in lockstep: reliable, one per record.
ACTION_QOS = keep_last(100, RELIABLE, VOLATILE)

#: "Latest value" topics (env description, fear-model snapshots): a late subscriber gets the newest.
LATCHED_QOS = keep_last(1, RELIABLE, TRANSIENT_LOCAL)

#: Danger scores for dashboards and safety controllers: reliable, no history for late joiners.
DANGER_QOS = keep_last(100, RELIABLE, VOLATILE)

#: Diagnostics follow the ROS convention (default QoS, depth 10).
DIAGNOSTICS_QOS = QoSProfile(depth=10)

#: What a real-time agent reads from a robot stack. Best effort matches reliable and best-effort
#: publishers alike (a reliable subscription would not hear a best-effort sensor); the deeper queue
#: keeps reward and bumper messages from being dropped between executor turns.
ROBOT_INPUT_QOS = keep_last(50, BEST_EFFORT, VOLATILE)
