"""What one ROS message costs on this machine: ``publish()`` time and the round trip between two processes.

The pipeline moves, per env step, one packed record (env_node -> agent_node and fear_node), one action
(agent_node -> env_node) and two danger scores (fear_node); this measures the price of each such hop
with the pipeline's own QoS (``fear_ros.qos.ACTION_QOS``, ``STEP_QOS``), rclpy and Fast DDS as the
nodes use them (EventsExecutor), so the throughput figures of ``bench/throughput.py`` can be read
against a floor:

- *publish*: wall time of one ``Publisher.publish`` of a ``std_msgs/Int32`` with 0, 1 and 2 matched
  subscribers in other processes (1 kHz, 3,000 calls, the first 100 dropped);
- *round trip*: an ``Int32`` to an echo process and back (one in flight, 2,000 trips).

Usage::

    python bench/ros_transport.py               # prints a markdown table, writes results.json
    python bench/ros_transport.py --out /tmp/transport
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
import numpy as np

_common.use_checkout()

#: Topics of the measurement (a private domain is claimed per run: nothing else is on it). The round trip
#: has its own request topic: a transient-local echo peer would otherwise be sent the publish phase's history.
REQUEST_TOPIC, ECHO_TOPIC, REPLY_TOPIC = "transport_request", "transport_echo", "transport_reply"
CALLS, TRIPS, WARMUP = 3000, 2000, 100


def _percentiles_us(seconds: list[float]) -> dict[str, float]:
    values = np.asarray(seconds[WARMUP:]) * 1e6
    return {f"p{q}_us": float(np.percentile(values, q)) for q in (50, 90, 99)}


def _spin_until(executor: Any, condition: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise RuntimeError("timed out waiting for the other process to match")
        executor.spin_once(timeout_sec=0.05)


def serve(qos_name: str, echo: bool, seconds: float) -> int:
    """A subscriber process (echoing on REPLY_TOPIC when ``echo``) that lives ``seconds``."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Int32

    from fear_ros import qos

    rclpy.init()
    node = rclpy.create_node("transport_peer")
    profile = getattr(qos, qos_name)
    if echo:
        reply = node.create_publisher(Int32, REPLY_TOPIC, profile)

        def on_request(msg: Int32) -> None:
            if rclpy.ok():  # not while SIGTERM shuts the context down
                reply.publish(msg)

        node.create_subscription(Int32, ECHO_TOPIC, on_request, profile)
    else:
        node.create_subscription(Int32, REQUEST_TOPIC, lambda msg: None, profile)
    executor = EventsExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # the probe's terminate(): rclpy's SIGTERM handler shuts the context down
    finally:
        rclpy.try_shutdown()
    return 0


def _peers(qos_name: str, count: int, echo: bool, seconds: float) -> list[subprocess.Popen]:
    command = [sys.executable, __file__, "--serve", qos_name, "--seconds", str(seconds)] + (["--echo"] if echo else [])
    return [subprocess.Popen(command) for _ in range(count)]


def measure(qos_name: str) -> dict[str, Any]:
    """publish() cost with 0, 1, 2 subscribers and the round trip, for one of fear_ros.qos's profiles."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Int32

    from fear_ros import qos

    profile = getattr(qos, qos_name)
    result: dict[str, Any] = {"qos": qos_name}
    rclpy.init()
    try:
        node = rclpy.create_node("transport_probe")
        executor = EventsExecutor()
        executor.add_node(node)
        publisher = node.create_publisher(Int32, REQUEST_TOPIC, profile)
        for subscribers in (0, 1, 2):
            peers = _peers(qos_name, subscribers, echo=False, seconds=60)
            try:
                _spin_until(executor, lambda n=subscribers: publisher.get_subscription_count() >= n, 30)
                times = []
                for index in range(CALLS):
                    started = time.perf_counter()
                    publisher.publish(Int32(data=index))
                    times.append(time.perf_counter() - started)
                    time.sleep(0.001)
                result[f"publish_{subscribers}_subscribers"] = _percentiles_us(times)
            finally:
                for peer in peers:
                    peer.terminate()
                    peer.wait(timeout=30)
        requests = node.create_publisher(Int32, ECHO_TOPIC, profile)
        replies: list[float] = []
        pending: dict[str, float] = {}

        def on_reply(msg: Int32) -> None:
            if "t" in pending:
                replies.append(time.perf_counter() - pending.pop("t"))

        node.create_subscription(Int32, REPLY_TOPIC, on_reply, profile)
        peers = _peers(qos_name, 1, echo=True, seconds=120)
        try:
            _spin_until(
                executor,
                lambda: requests.get_subscription_count() >= 1 and node.count_publishers(REPLY_TOPIC) >= 1,
                30,
            )
            time.sleep(0.5)  # the reply route matches on the peer's side too
            deadline = time.monotonic() + 90
            while len(replies) < TRIPS and time.monotonic() < deadline:
                if "t" not in pending:
                    pending["t"] = time.perf_counter()
                    requests.publish(Int32(data=len(replies)))
                executor.spin_once(timeout_sec=0.1)
            result["round_trip"] = _percentiles_us(replies)
        finally:
            for peer in peers:
                peer.terminate()
                peer.wait(timeout=30)
    finally:
        rclpy.try_shutdown()
    return result


def table(results: list[dict[str, Any]]) -> str:
    header = ["QoS", "publish, 0 subscribers", "publish, 1 subscriber", "publish, 2 subscribers", "round trip"]
    keys = ["publish_0_subscribers", "publish_1_subscribers", "publish_2_subscribers", "round_trip"]
    rows = [
        [r["qos"]] + [" / ".join(f"{r[k][f'p{q}_us']:.0f}" for q in (50, 90, 99)) + " µs" for k in keys]
        for r in results
    ]
    return "p50 / p90 / p99 per cell\n\n" + _common.markdown_table(header, rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=_common.RESULTS_DIR / "ros_transport")
    parser.add_argument("--serve", help=argparse.SUPPRESS)
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        return serve(args.serve, args.echo, args.seconds)
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()  # the peers inherit the private domain
    load_before = list(__import__("os").getloadavg())
    results = [measure(name) for name in ("ACTION_QOS", "STEP_QOS")]
    markdown = table(results)
    args.out.mkdir(parents=True, exist_ok=True)
    document = {
        "benchmark": "ros_transport",
        "machine": _common.machine_info(),
        "load_average_before": load_before,
        "results": results,
        "table": markdown,
    }
    (args.out / "results.json").write_text(json.dumps(document, indent=2) + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
