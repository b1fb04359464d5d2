"""Shield latency: a command in on ``cmd_vel_in`` -> the shielded command out on ``cmd_vel_out``, p50 / p99.

A probe node plays robot and controller: it publishes a fixed state stream (robot_sim's 360-beam scan
and odometry of one pose, 0.35 m in front of the central box, facing it, stamped with the current time)
at 10 Hz (serialized once and restamped in the bytes: a robot's drivers build no rclpy messages in the shield's
executor) and one Twist request per ``--rate`` period, cycling forward / left / right turns, and times
each request until the shield's reply arrives (``time.perf_counter`` on both sides, same process). One
request is in flight at a time: a period whose previous reply has not arrived is skipped (counted). Every
request is scored with all its candidates in one batch (``core.shield.Shield._score``); facing the box,
the forward request is the one F(s, u) should replace.

With ``--floor``: *relay*, the floor under *composed*: a node that republishes each ``cmd_vel_in``
Twist on ``cmd_vel_out`` (the shield's QoS, nothing computed) in the probe's process and executor (and
*relay, multi-process*: in its own process, the floor under *multi-process*). This
VM is slow "cold after idle": code that runs after a 20 ms gap (the 50 Hz request period) takes several
times as long as back to back, so the relay's figures say what a do-nothing node costs here, measured
in the same run; and *decision only, at --rate*: ``Shield.step`` with a sleep of one request period
before each call (the cold-after-idle cost of the decision itself). *decision only*: ``Shield.step``
alone, no ROS, back to back.

*composed*: shield_node and the probe in one process on one executor (``node_main.run_nodes``, what
``fear-ros launch --composed`` uses: the EventsExecutor unless ``FEAR_ROS_EXECUTOR=single``).
*composed, robot in its own process*: the same, with the state published by another process (a robot's
drivers, as in a Nav2 container that composes controller and shield); the probe marks a state tick when a scan
arrives (a raw subscription: it does not decode it).
*multi-process*: shield_node in its own process (``python -m fear_ros.nodes.shield_node``, what
``ros2 run fear_ros shield_node`` runs), the probe here; both over DDS on localhost.

Each timed request also records when the last state tick before its reply came, relative to it (before or while
it was in flight: which of the two timers runs first in their shared expiry differs from run to run): the results
and the table give the requests sent on a tick (``ON_TICK_S``: the shield takes and decodes that state before the
request or before its reply reaches the probe) and the others apart, so the state's share is read from one run.

F(s, u) comes from a fear.pt (``--fear``; bench/shield.py's phase 1 writes one).

    python bench/shield_latency.py --fear bench/results/shield/phase1/fear.pt --requests 2000 --floor
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _common
import numpy as np
import yaml

_common.use_checkout()

#: The state parts of config/robot_sim_observe.yaml's fear_node (what phase 1's F(s, u) was learnt in).
BASE_CONFIG = _common.CONFIG_DIR / "robot_sim_observe.yaml"
#: The requests the probe cycles through: forward (into the box), turn left, forward, turn right.
REQUESTS = ((0.25, 0.0), (0.0, 1.5), (0.25, 0.0), (0.0, -1.5))
#: Replies before this many are start-up (discovery, first state, first model): not timed.
WARMUP_REPLIES = 50
#: A request unanswered for this long is counted lost and the next one goes out.
LOST_AFTER_S = 1.0
#: A request sent at most this long after the probe published a scan and an odometry message, or with one
#: published while it was in flight, is "on a state tick": the shield takes and decodes that state before the
#: request, or before its reply reaches the probe (10 Hz state and 50 Hz requests start together, so one request
#: in five goes out on a tick).
ON_TICK_S = 0.001
#: What one round measures, in this order; ``--floor`` adds FLOOR_DEPLOYMENTS.
DEPLOYMENTS = ("decision only", "composed", "composed, robot in its own process", "multi-process")
#: The latency targets of issue 13 (p99 ms); the Nav2 layout (the robot in its own process) is composed too.
TARGETS_P99_MS = {"composed": 2.0, "composed, robot in its own process": 2.0, "multi-process": 5.0}
FLOOR_DEPLOYMENTS = ("relay", "relay, multi-process", "decision only, at --rate")
#: A header stamp in little-endian CDR (sec int32, nanosec uint32), right after the 4-byte encapsulation.
HEADER_STAMP = struct.Struct("<iI")
CDR_LITTLE_ENDIAN = b"\x00\x01"
#: The first argument that makes this script the relay node of "relay, multi-process" (its own process).
SERVE_RELAY = "--serve-relay"
#: ... and the robot (the state publisher) of "composed, robot in its own process".
SERVE_ROBOT = "--serve-robot"


def write_params(path: Path, fear_pt: str, threshold: float) -> Path:
    """A parameter file with the common section and a shield_node section, as fear-ros launch writes it."""
    base = yaml.safe_load(BASE_CONFIG.read_text())
    fear_node = base["/**/fear_node"]["ros__parameters"]
    shield = {
        "use_sim_time": False,
        "mode": "filter",
        "command_type": "twist",
        "input_topic": "cmd_vel_in",
        "output_topic": "cmd_vel_out",
        "on_threshold": threshold,
        "off_threshold": 0.8 * threshold,
        "state_topics": fear_node["state_topics"],
        "max_linear_x": fear_node["command_max_linear_x"],
        "max_angular_z": fear_node["command_max_angular_z"],
        "cmd_timeout_s": 2.0,  # longer than LOST_AFTER_S: no timer-driven safe command is taken for a reply
        "max_state_age_s": 0.5,
        "initial_fear_checkpoint": fear_pt,
    }
    document = {"/**": base["/**"], "/**/shield_node": {"ros__parameters": shield}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def fixed_state(stamp: Any) -> dict[str, Any]:
    """The probe's state messages (topic -> message), stamped ``stamp``: the robot facing the box from 0.35 m."""
    from std_msgs.msg import Header

    from fear_ros.config import WorldConfig
    from fear_ros.robot_sim.world import Pose, World
    from msg_adapters import laser, odometry

    world = World(WorldConfig(), seed=0)
    world.reset(Pose(-0.5 - 0.35, 0.0, 0.0))  # the box's face is at x = -0.5; facing +x drives into it
    scan = laser.from_ranges(
        world.scan(),
        angle_min=world.angle_min,
        angle_increment=world.angle_increment,
        range_min=world.config.range_min,
        range_max=world.config.range_max,
        header=Header(stamp=stamp, frame_id="base_scan"),
        scan_time=0.1,
    )
    pose = world.pose
    odom = odometry.from_planar_pose(pose.x, pose.y, pose.yaw, header=Header(stamp=stamp, frame_id="odom"))
    return {"scan": scan, "odom": odom}


def restamped(serialized: bytearray, stamp_ns: int) -> bytes:
    """A serialized message whose first field is a std_msgs/Header (a scan, an odometry), stamped ``stamp_ns``.

    Little-endian CDR: 4 bytes of encapsulation, then the header's ``stamp.sec`` (int32) and ``stamp.nanosec``.
    """
    if bytes(serialized[:2]) != CDR_LITTLE_ENDIAN:
        raise ValueError(f"not little-endian CDR: {bytes(serialized[:4])!r}")
    HEADER_STAMP.pack_into(serialized, 4, *divmod(stamp_ns, 1_000_000_000))
    return bytes(serialized)


def state_publisher(node: Any) -> Any:
    """Publishers of the fixed state on ``scan`` and ``odom`` for ``node``, and a function that sends it once.

    Serialized once and restamped in the bytes per tick: the bench plays the robot's drivers, which do not
    build rclpy messages in the shield's executor. Building and converting them here (0.7 ms a tick) would be
    the bench's own cost, charged to every reply queued behind it in a composed run.
    """
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import LaserScan

    publishers = {
        "scan": node.create_publisher(LaserScan, "scan", qos_profile_sensor_data),
        "odom": node.create_publisher(Odometry, "odom", 10),
    }
    state = {
        topic: bytearray(serialize_message(msg)) for topic, msg in fixed_state(node.get_clock().now().to_msg()).items()
    }

    def publish() -> None:
        now_ns = node.get_clock().now().nanoseconds
        for topic, publisher in publishers.items():
            publisher.publish(restamped(state[topic], now_ns))

    return publish


def make_robot():
    """The robot of "composed, robot in its own process" (built after rclpy.init): the state at 10 Hz."""
    from fear_ros.nodes.node_main import FearRosNode

    class Robot(FearRosNode):
        """What a robot's drivers do for the shield: a scan and an odometry every 100 ms, from their own process."""

        def __init__(self) -> None:
            super().__init__("latency_robot")
            self.create_timer(0.1, state_publisher(self))

    return Robot


def make_relay():
    """The relay node (built after rclpy.init): cmd_vel_in -> cmd_vel_out, unchanged, with the shield's QoS."""
    from geometry_msgs.msg import Twist

    from fear_ros.nodes.node_main import FearRosNode
    from fear_ros.nodes.shield_node import TWIST_IN_QOS, TWIST_OUT_QOS

    class Relay(FearRosNode):
        """Republishes every request as it came: what any node between controller and robot costs at least."""

        def __init__(self) -> None:
            super().__init__("relay")
            self.output = self.create_publisher(Twist, "cmd_vel_out", TWIST_OUT_QOS)
            self.create_subscription(Twist, "cmd_vel_in", self.output.publish, TWIST_IN_QOS)

    return Relay


def make_probe(requests: int, rate_hz: float, robot_apart: bool = False):
    """The probe node (built after rclpy.init: imports rclpy types); with ``robot_apart`` another process
    publishes the state (:func:`make_robot`) and the probe marks a state tick when a scan arrives."""
    from geometry_msgs.msg import Twist
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from fear_ros.nodes.node_main import FearRosNode
    from fear_ros.nodes.shield_node import TWIST_OUT_QOS

    class LatencyProbe(FearRosNode):
        """Publishes the fixed state and the requests; times each request until the shield's reply."""

        def __init__(self) -> None:
            super().__init__("latency_probe")
            self.request_publisher = self.create_publisher(Twist, "cmd_vel_in", 10)
            self.create_subscription(Twist, "cmd_vel_out", self._on_reply, TWIST_OUT_QOS)
            self.latencies_s: list[float] = []
            self.replaced = 0
            self.replies = 0
            self.sent = 0
            self.skipped = 0
            self.lost = 0
            self.pending: tuple[float, tuple[float, float]] | None = None
            #: Per timed request: seconds from it to the last state tick before its reply (negative: before it).
            self.state_offsets_s: list[float] = []
            self.state_tick_at = -math.inf
            if robot_apart:  # raw: the probe only notes the arrival, it does not decode the scan
                self.create_subscription(LaserScan, "scan", self._mark_state_tick, qos_profile_sensor_data, raw=True)
            else:
                self.publish_state = state_publisher(self)
                self.create_timer(0.1, self._publish_state)
            self.create_timer(1.0 / rate_hz, self._publish_request)

        def _publish_state(self) -> None:
            self._mark_state_tick()
            self.publish_state()

        def _mark_state_tick(self, _raw: bytes | None = None) -> None:
            self.state_tick_at = time.perf_counter()

        def _publish_request(self) -> None:
            # One request in flight at a time, so each reply is its request's: a late reply is never
            # credited to a newer request (which would understate the latency).
            if self.pending is not None:
                if time.perf_counter() - self.pending[0] < LOST_AFTER_S:
                    self.skipped += 1  # still waiting for the reply: skip this period
                    return
                self.lost += 1
            linear, angular = REQUESTS[self.sent % len(REQUESTS)]
            msg = Twist()
            msg.linear.x, msg.angular.z = linear, angular
            self.sent += 1
            self.pending = (time.perf_counter(), (linear, angular))
            self.request_publisher.publish(msg)

        def _on_reply(self, msg: Twist) -> None:
            arrived = time.perf_counter()
            if self.pending is None:
                return  # a timer-driven safe command, not a reply
            sent_at, requested = self.pending
            self.pending = None
            self.replies += 1
            if self.replies <= WARMUP_REPLIES or self.state_tick_at == -math.inf:
                return  # start-up, or no state yet (the shield's reply is then its missing-state fail-safe)
            self.latencies_s.append(arrived - sent_at)
            self.state_offsets_s.append(self.state_tick_at - sent_at)
            self.replaced += (msg.linear.x, msg.angular.z) != requested
            if len(self.latencies_s) >= requests:
                self.finished = True

    return LatencyProbe


def _percentiles(latencies_s: list[float]) -> dict[str, float]:
    ms = np.asarray(latencies_s) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "mean_ms": float(ms.mean()),
    }


def by_state_tick(latencies_s: list[float], state_offsets_s: list[float]) -> dict[str, Any]:
    """The requests sent on a state tick (see ON_TICK_S) and the others, apart: their share and percentiles
    (the slow ones are the first kind: the state is taken and decoded on the way)."""
    latencies, offsets = np.asarray(latencies_s), np.asarray(state_offsets_s)
    on_tick = offsets > -ON_TICK_S
    split: dict[str, Any] = {"on_tick_share": float(on_tick.mean())}
    for name, chosen in (("on_tick", on_tick), ("between_ticks", ~on_tick)):
        split[name] = _percentiles(latencies[chosen].tolist()) if chosen.any() else None
    return split


def measure(deployment: str, params: Path, requests: int, rate_hz: float) -> dict[str, Any]:
    """One deployment's latencies (run in a fresh process: rclpy inits once per process)."""
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()
    from fear_ros.nodes.node_main import EXECUTOR_ENV, run_nodes

    robot_apart = deployment == "composed, robot in its own process"
    probe_class = make_probe(requests, rate_hz, robot_apart)
    built: dict[str, Any] = {}

    def probe() -> Any:
        built["probe"] = probe_class()
        return built["probe"]

    args = ["shield_latency", "--ros-args", "--params-file", str(params)]
    # The node in a process of its own: the shield, the relay, or the robot (the shield then composed with the probe).
    apart = None
    if deployment in ("composed", "composed, robot in its own process"):
        from fear_ros.nodes.shield_node import ShieldNode

        factories = [ShieldNode, probe]
        apart = [__file__, SERVE_ROBOT] if robot_apart else None
    elif deployment == "relay":
        factories = [make_relay(), probe]
    else:
        apart = ["-m", "fear_ros.nodes.shield_node"] if deployment == "multi-process" else [__file__, SERVE_RELAY]
        factories = [probe]
    process = None
    if apart is not None:
        command = [sys.executable, *apart, "--ros-args", "--params-file", str(params)]
        process = subprocess.Popen(command, env=dict(os.environ), stdout=subprocess.DEVNULL)
    started = time.monotonic()
    load_before = os.getloadavg()
    try:
        code = run_nodes(factories, args)
    finally:
        if process is not None:
            process.terminate()
            process.wait(timeout=30)
    node = built["probe"]
    if code or len(node.latencies_s) < requests:
        raise RuntimeError(f"{deployment}: {len(node.latencies_s)} of {requests} replies timed (exit {code})")
    return {
        "deployment": deployment,
        "executor": os.environ.get(EXECUTOR_ENV, "events"),
        "requests_timed": len(node.latencies_s),
        "sent": node.sent,
        "periods_skipped_waiting": node.skipped,
        "requests_lost": node.lost,
        "replaced_share": node.replaced / len(node.latencies_s),
        "rate_hz": rate_hz,
        "wall_s": time.monotonic() - started,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        **_percentiles(node.latencies_s),
        "by_state_tick": by_state_tick(node.latencies_s, node.state_offsets_s),
        "latencies_ms": np.round(np.asarray(node.latencies_s) * 1e3, 4).tolist(),
        "state_offset_ms": np.round(np.asarray(node.state_offsets_s) * 1e3, 4).tolist(),
    }


def measure_decision(params: Path, requests: int, gap_s: float = 0.0) -> dict[str, Any]:
    """The decision alone, no ROS: ``Shield.step`` (request and candidates scored in one batch) per request,
    each call ``gap_s`` after the previous one ended (0: back to back)."""
    from builtin_interfaces.msg import Time

    from fear_ros.bag.threshold import load_learners
    from fear_ros.config import ShieldNodeOptions, coerce
    from fear_ros.core.device import configure_torch
    from fear_ros.core.shield import Shield
    from fear_ros.nodes.shield_node import command_space
    from msg_adapters.composite import CompositeState

    section = yaml.safe_load(params.read_text())["/**/shield_node"]["ros__parameters"]
    options = coerce(ShieldNodeOptions, {k: v for k, v in section.items() if k != "use_sim_time"}, "shield_node")
    configure_torch(1)
    _, _, learner = load_learners(options.initial_fear_checkpoint)
    shield = Shield(options, command_space(options))
    state = CompositeState.from_config(options.state_topics, options.stamp_source)
    for topic, msg in fixed_state(Time(sec=1)).items():
        state.update(topic, msg, 1_000_000_000)
    vector = state.latest(1_000_000_000, 2**62)
    latencies, replaced = [], 0
    for index in range(WARMUP_REPLIES + requests):
        if gap_s:
            time.sleep(gap_s)
        request = np.array(REQUESTS[index % len(REQUESTS)])
        now_ns = time.monotonic_ns()
        started = time.perf_counter()
        outcome = shield.step(now_ns, request, now_ns, vector, now_ns, learner.model.score_candidates)
        if index >= WARMUP_REPLIES:
            latencies.append(time.perf_counter() - started)
            replaced += not np.array_equal(outcome.command, request)
    return {
        "deployment": "decision only" + (", at --rate" if gap_s else ""),
        "executor": "none (Shield.step in a loop)",
        "requests_timed": requests,
        "candidates_per_request": 1 + len(shield.space.candidates(np.array(REQUESTS[0]))),
        "replaced_share": replaced / requests,
        "load_average_before": list(os.getloadavg()),
        **_percentiles(latencies),
        "latencies_ms": np.round(np.asarray(latencies) * 1e3, 4).tolist(),
    }


def _worker(job: tuple) -> dict[str, Any]:
    deployment, params, requests, rate_hz = job
    if deployment == "decision only":
        return measure_decision(params, requests)
    if deployment == "decision only, at --rate":
        return measure_decision(params, requests, 1.0 / rate_hz)
    return measure(*job)


def _tick_columns(result: dict[str, Any]) -> tuple[str, str]:
    """The table's on-tick and between-ticks cells ("–" for the decision alone, which has no state ticks)."""
    split = result.get("by_state_tick")
    if split is None:
        return "–", "–"

    def cell(part: dict[str, float] | None) -> str:
        return "–" if part is None else f"{part['p50_ms']:.2f} / {part['p99_ms']:.2f}"

    return f"{split['on_tick_share']:.2f}: {cell(split['on_tick'])}", cell(split["between_ticks"])


def plot(results: list[dict[str, Any]], path: Path) -> None:
    """Latency histograms of each deployment, with p99 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    top = max(r["p99_ms"] for r in results) * 1.5
    bins = np.linspace(0.0, top, 60)
    colors = ("tab:gray", "tab:green", "tab:olive", "tab:blue", "tab:orange")
    for result, color in zip(results, colors * len(results), strict=False):
        ms = np.clip(result["latencies_ms"], 0.0, top)
        label = f"{result['deployment']}: p50 {result['p50_ms']:.2f} ms, p99 {result['p99_ms']:.2f} ms"
        ax.hist(ms, bins=bins, alpha=0.6, color=color, label=label)
        ax.axvline(result["p99_ms"], color=color, linestyle="--", linewidth=1)
    ax.set(xlabel="cmd_vel_in -> cmd_vel_out (ms; last bin: at least)", ylabel="requests", title="shield latency")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    import multiprocessing

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] in ([SERVE_RELAY], [SERVE_ROBOT]):
        from fear_ros.nodes.node_main import run_nodes

        node = make_relay() if argv[0] == SERVE_RELAY else make_robot()
        return run_nodes([node], [argv[0].removeprefix("--serve-"), *argv[1:]])

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fear", default=str(_common.RESULTS_DIR / "shield" / "phase1" / "fear.pt"))
    parser.add_argument("--threshold", type=float, default=0.3, help="the shield's on_threshold")
    parser.add_argument("--requests", type=int, default=2000, help="timed requests per deployment")
    parser.add_argument("--rate", type=float, default=50.0, help="requests per second")
    parser.add_argument("--rounds", type=int, default=1, help="run every deployment this many times, in turn")
    parser.add_argument(
        "--floor", action="store_true", help="also the relay (the floor under composed) and the decision at --rate"
    )
    parser.add_argument("--out", default=str(_common.RESULTS_DIR / "shield_latency"))
    parser.add_argument("--figures", action="store_true", help="also copy the plot and results to bench/figures/")
    args = parser.parse_args(argv)
    out = Path(args.out).resolve()
    params = write_params(out / "params.yaml", str(Path(args.fear).resolve()), args.threshold)
    context = multiprocessing.get_context("spawn")
    results = []
    # One at a time (they must not share the cores), in turn per round: the machine's load drifts.
    deployments = (*FLOOR_DEPLOYMENTS, *DEPLOYMENTS) if args.floor else DEPLOYMENTS
    for round_index in range(args.rounds):
        for deployment in deployments:
            with context.Pool(1) as pool:
                result = pool.apply(_worker, ((deployment, params, args.requests, args.rate),))
            results.append({"round": round_index + 1, **result})
    rows = [
        (
            r["round"],
            r["deployment"],
            r["executor"],
            r["requests_timed"],
            f"{r['p50_ms']:.2f}",
            f"{r['p90_ms']:.2f}",
            f"{r['p99_ms']:.2f}",
            f"{r['max_ms']:.2f}",
            *_tick_columns(r),
            f"{r['replaced_share']:.2f}",
            " / ".join(f"{v:.1f}" for v in r["load_average_before"]),
        )
        for r in results
    ]
    header = (
        "round",
        "deployment",
        "executor",
        "requests",
        "p50 ms",
        "p90 ms",
        "p99 ms",
        "max ms",
        "on a state tick: share, p50 / p99 ms",
        "between ticks: p50 / p99 ms",
        "replaced",
        "load 1/5/15",
    )
    markdown = _common.markdown_table(header, rows)
    targets = TARGETS_P99_MS
    met = {name: [r["p99_ms"] <= limit for r in results if r["deployment"] == name] for name, limit in targets.items()}
    document = {
        "machine": _common.machine_info(),
        "arguments": vars(args),
        "targets_p99_ms": targets,
        "targets_met": met,
        "results": results,
        "table": markdown,
    }
    copies = {"shield_latency.png": "shield_latency.png", "results.json": "shield_latency_results.json"}
    draw = functools.partial(plot, [r for r in results if r["round"] == args.rounds])
    _common.publish(
        out, document, draw, "shield_latency.png", f"p99 targets met: {met}", copies if args.figures else None
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
