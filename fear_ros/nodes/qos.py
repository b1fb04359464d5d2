"""QoS profiles, chosen per kind of data."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Per-step training data: nothing may be dropped; transient-local history lets a subscriber that
#: matched a moment late still receive the first records.
STEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Actions in lockstep: reliable, one per record.
ACTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: "Latest value" topics (env description, fear-model snapshots): a late subscriber gets the newest.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Danger scores for dashboards and safety controllers: reliable, no history for late joiners.
DANGER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Diagnostics follow the ROS convention (default QoS, depth 10).
DIAGNOSTICS_QOS = QoSProfile(depth=10)

#: What a real-time agent reads from a robot stack. Best effort matches reliable and best-effort
#: publishers alike (a reliable subscription would not hear a best-effort sensor); the deeper queue
#: keeps reward and bumper messages from being dropped between executor turns.
ROBOT_INPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
