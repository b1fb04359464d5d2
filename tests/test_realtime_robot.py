"""Real-time ticks against jittered, delayed and dropped robot messages (the ROS-free path the driver runs).

A simulated timeline delivers scan and odometry messages with jitter, random delays and drops, and
bumper flags at random moments; the agent ticks at 10 Hz. Invariants: an action is only ever
computed from readings younger than the staleness limit, and every bumper hit between two ticks
ends the episode at the next tick.
"""

import json
import math

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool

from fear_ros.core.realtime import RealtimeStepper, TickAction
from fear_ros.rules.robot import RobotInterface

MAX_AGE_NS = 200_000_000  # 0.2 s
TICK_NS = 100_000_000  # 10 Hz


def scan(value: float) -> LaserScan:
    msg = LaserScan(
        angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / 8, range_min=0.1, range_max=5.0
    )
    msg.ranges = [value] * 8
    return msg


def odom(speed: float) -> Odometry:
    msg = Odometry()
    msg.twist.twist.linear.x = speed
    return msg


def robot() -> RobotInterface:
    return RobotInterface.from_json(
        json.dumps(
            [
                {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 4},
                {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["vx"]},
            ]
        ),
        json.dumps({"kind": "bool_topic", "topic": "bumper"}),
        json.dumps({"kind": "forward_speed", "topic": "odom"}),
        json.dumps([[0.2, 0.0], [0.0, 1.0]]),
        stamp_source="header",  # age from when the reading was taken, so a delayed message is old on arrival
    )


def timeline(rng: np.random.Generator, duration_ns: int) -> list[tuple[int, str, object, int]]:
    """(delivery time, topic, message, time the reading was taken), sorted by delivery."""
    events = []
    for topic, period, make in (("scan", 50_000_000, scan), ("odom", 40_000_000, odom)):
        t = 0
        while t < duration_ns:
            t += int(period + rng.normal(0, 10_000_000))  # jitter
            if rng.random() < 0.15:
                continue  # dropped
            delay = int(rng.exponential(30_000_000)) if rng.random() < 0.9 else int(rng.uniform(0.2e9, 0.6e9))
            msg = make(float(rng.uniform(0.5, 4.0)))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
            events.append((t + delay, topic, msg, t))
        if topic == "scan":
            outage = (int(duration_ns * 0.4), int(duration_ns * 0.5))  # the lidar stops for a while
            events = [e for e in events if not (e[1] == "scan" and outage[0] <= e[3] < outage[1])]
    # a bumper reports continuously (false) and true at the moment of a hit
    for quiet in range(0, duration_ns, 100_000_000):
        events.append((quiet + 50_000_000, "bumper", Bool(data=False), quiet + 50_000_000))
    for hit in rng.uniform(0, duration_ns, size=12).astype(int):
        events.append((int(hit), "bumper", Bool(data=True), int(hit)))
    return sorted(events, key=lambda e: e[0])


def test_no_action_on_stale_data_and_no_missed_catastrophe():
    rng = np.random.default_rng(0)
    duration = 20_000_000_000
    interface, stepper = robot(), RealtimeStepper(max_episode_ticks=0)
    events = timeline(rng, duration)
    taken_at: dict[str, int] = {}
    hits_since_tick, acted, stale, ends = 0, 0, 0, 0
    resetting = False
    armed = True  # after a reset the rule waits for one "no contact" reading before it trusts "contact"
    now = 0
    for delivery, topic, msg, sampled in events:
        while now + TICK_NS <= delivery:
            now += TICK_NS
            if interface.catastrophe.take():
                stepper.latch_catastrophe()
            state = interface.state.latest(now, MAX_AGE_NS)
            outcome = stepper.tick(state, interface.reward.take())
            if outcome.action is TickAction.ACT:
                # every reading in the state was taken (header stamp) less than the limit ago
                assert all(now - taken_at[t] <= MAX_AGE_NS for t in ("scan", "odom"))
                stepper.acted(state, 0)
                acted += 1
            elif outcome.action is TickAction.SAFE_STALE:
                stale += 1
            if hits_since_tick and not resetting:
                assert outcome.action is TickAction.RESET, "a bumper hit before this tick must end the episode"
                assert outcome.record is None or outcome.record.catastrophe
                ends += 1
                resetting = True
            elif resetting:
                stepper.reset_done()  # the robot resets within a tick
                interface.clear()
                taken_at.clear()
                resetting, armed = False, False
            hits_since_tick = 0
        if topic == "bumper":
            if msg.data and armed and not resetting:
                hits_since_tick += 1
            armed = armed or not msg.data
        else:
            taken_at[topic] = sampled
        interface.update(topic, msg, delivery)
    assert acted > 50 and stale > 5, "the timeline should exercise both fresh and stale ticks"
    assert ends >= 8  # hits that fell during a reset are, rightly, not new catastrophes
    assert stepper.counters.catastrophes == ends
