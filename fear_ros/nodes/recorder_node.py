"""recorder_node: writes chosen topics to a rosbag2 bag (MCAP by default), as serialized bytes.

Subscriptions are ``raw=True``: the CDR bytes DDS delivered go to the bag unchanged, with no
Python message conversion. Each message's log time is its receive time; its DDS publication
sequence number is kept in the bag's metadata (``fear_ros.bag.storage``), so the env's per-step
records can be re-paired from the bag exactly as the live subscribers pair them.

Types. The pipeline's fixed-type topics are subscribed at once with the pipeline's QoS, so a
volatile topic such as ``action`` is recorded from its first message. Any other topic (the
``observation``, whose type depends on the env, or a robot stack's topics) is subscribed once
discovery shows a publisher, with a QoS that matches every publisher (reliable only if all are,
transient-local only if all are, so history published before the recorder started still arrives).
A topic with several types, or a type the ROS 2 Jazzy typestore lacks, is reported and skipped.

Writing happens on a thread of its own, fed by a bounded queue: Ctrl-C raises KeyboardInterrupt
on the main thread wherever it happens to be, and a message half-written into the storage file
would leave a bag no reader opens. The subscription callbacks only enqueue (a put either happens
or does not); the writer thread is never interrupted. :meth:`close`, which ``run_nodes`` calls on
every way out (end, Ctrl-C, SIGTERM), first takes the messages that already arrived (a composed
pipeline stops spinning the moment the agent is done), then drains the queue and closes the bag,
so the bag and its ``metadata.yaml`` are complete afterwards.

What a crash costs. A recorder killed outright (SIGKILL, an OOM kill) cannot close the bag. The
writer flushes (``fear_ros.bag.storage``: closes the MCAP chunk or commits the sqlite3 transaction)
once ``chunk_size_kb`` (512 KiB) of messages are pending or ``flush_interval_s`` (1 s) has passed,
also while no message arrives. The kill therefore loses at most the pending chunk, i.e. at most
512 KiB of messages and the last second of recording, plus what is still queued for the writer
thread (normally nothing; ``queued`` in its diagnostics). ``fear-ros bag-recover BAG`` rebuilds a
complete bag, sequence numbers included, from the rest.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fear_ros import topics
from fear_ros.bag.adapters import message_class
from fear_ros.bag.storage import BagError, BagWriter, qos_to_rosbags
from fear_ros.config import ConfigError, RecorderOptions
from fear_ros.nodes.diagnostics import DiagnosticsPublisher
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.parameters import declare_config
from fear_ros.qos import ACTION_QOS, DANGER_QOS, DIAGNOSTICS_QOS, LATCHED_QOS, STEP_QOS
from msg_adapters import MessageRejected

#: Pipeline topics whose type and QoS are fixed (``observation`` depends on the env).
PIPELINE_TOPICS: dict[str, tuple[str, QoSProfile]] = {
    topics.REWARD: ("std_msgs/msg/Float32", STEP_QOS),
    topics.CATASTROPHE: ("std_msgs/msg/Bool", STEP_QOS),
    topics.EPISODE_EVENT: ("std_msgs/msg/UInt8", STEP_QOS),
    topics.ENV_INFO: ("std_msgs/msg/String", LATCHED_QOS),
    topics.ACTION: ("std_msgs/msg/Int32", ACTION_QOS),
    topics.DANGER: ("std_msgs/msg/Float32", DANGER_QOS),
    topics.FEAR_MODEL: ("std_msgs/msg/Float32MultiArray", LATCHED_QOS),
    topics.DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS),
}

#: History the recorder asks for on discovered topics (deep enough for the pipeline's 1,000).
RECORD_DEPTH = 1000
#: Messages waiting for the writer thread at most (callbacks wait when it is full: bounded memory).
QUEUE_SIZE = 10_000


def matching_qos(publishers: list[Any]) -> QoSProfile:
    """A subscription QoS compatible with every discovered publisher, keeping as much as they offer."""
    reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
    latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class RecorderNode(FearRosNode):
    """Subscribes raw to the chosen topics and writes every message to one bag."""

    needs_message_info = True  # publication sequence numbers keep the pairing in the bag

    def __init__(self) -> None:
        super().__init__("recorder_node")
        self.options = declare_config(self, RecorderOptions)
        if not self.options.bag_path:
            raise ConfigError("parameter 'bag_path' must name the bag directory to create")
        try:
            self.bag = BagWriter(
                self.options.bag_path,
                storage=self.options.storage,
                split_bytes=int(self.options.split_size_mb * 1e6),
                split_duration_ns=int(self.options.split_duration_s * 1e9),
                chunk_bytes=self.options.chunk_size_kb * 1024,
                flush_interval_s=self.options.flush_interval_s,
            )
        except BagError as err:
            raise ConfigError(str(err)) from None
        self.wanted = {self.resolve_topic_name(name): name for name in dict.fromkeys(self.options.topics) if name}
        self.recorded: dict[str, str] = {}
        self.skipped: dict[str, str] = {}
        self._subscriptions: list[Any] = []
        self._queue: queue.Queue[tuple[str, int, bytes, int] | None] = queue.Queue(QUEUE_SIZE)
        self.write_error: BaseException | None = None
        self.received = 0
        self._writer_thread = threading.Thread(target=self._write_loop, name="bag_writer", daemon=True)
        self._writer_thread.start()
        for full_name, name in self.wanted.items():
            if name in PIPELINE_TOPICS:
                msgtype, qos = PIPELINE_TOPICS[name]
                self._subscribe(full_name, msgtype, qos, qos)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/recorder_node")
        self.create_timer(0.1, self._discover)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f"recording {sorted(self.wanted)} to {self.bag.path} ({self.options.storage})")

    def _discover(self) -> None:
        pending = [name for name in self.wanted if name not in self.recorded and name not in self.skipped]
        if not pending:
            return
        discovered = dict(self.get_topic_names_and_types())
        for full_name in pending:
            types = discovered.get(full_name)
            if not types:
                continue
            if len(types) > 1:
                self._skip(full_name, f"several types {types}")
                continue
            publishers = self.get_publishers_info_by_topic(full_name)
            if not publishers:
                continue
            offered = publishers[0].qos_profile
            self._subscribe(full_name, types[0], matching_qos(publishers), offered)

    def _subscribe(self, full_name: str, msgtype: str, qos: QoSProfile, offered: QoSProfile) -> None:
        try:
            cls = message_class(msgtype)
            self.bag.add_topic(full_name, msgtype, [qos_to_rosbags(offered)])
        except (BagError, MessageRejected) as err:
            self._skip(full_name, str(err))
            return

        def enqueue(data: bytes, info: dict) -> None:
            stamp = info.get("received_timestamp") or time.time_ns()
            self._queue.put((full_name, stamp, data, info["publication_sequence_number"]))
            self.received += 1

        self._subscriptions.append(self.create_subscription(cls, full_name, enqueue, qos, raw=True))
        self.recorded[full_name] = msgtype

    def _write_loop(self) -> None:
        """The writer thread: every queued message into the bag, in arrival order, until the sentinel.

        When nothing arrives for a flush interval it flushes what is pending, so a quiet topic's last
        messages do not wait in memory for the next one.
        """
        while True:
            try:
                item = self._queue.get(timeout=self.bag.flush_interval_s)
            except queue.Empty:
                self._write(self.bag.flush_if_due)
                continue
            if item is None:
                return
            self._write(self.bag.write, *item)

    def _write(self, operation: Callable[..., object], *args: Any) -> None:
        if self.write_error is not None:
            return
        try:
            operation(*args)
        except Exception as err:  # disk full, a bag error: stop writing, keep the node alive
            self.write_error = err
            self.get_logger().error(f"bag writing failed, recording stopped: {err}")

    def _skip(self, full_name: str, reason: str) -> None:
        self.skipped[full_name] = reason
        self.get_logger().error(f"not recording {full_name}: {reason}")

    def _publish_diagnostics(self) -> None:
        self.diagnostics.publish(
            {
                "messages": self.bag.message_count,
                "queued": self._queue.qsize(),
                "write_error": "" if self.write_error is None else str(self.write_error),
                "files": len(self.bag.files) + 1,
                "topics": len(self.recorded),
                "waiting_for": ",".join(sorted(set(self.wanted) - set(self.recorded) - set(self.skipped))),
                "skipped": ",".join(sorted(self.skipped)),
            }
        )

    def take_pending(self, idle_s: float = 0.1, limit_s: float = 1.0) -> None:
        """Take the messages that already arrived but were never handed to a callback.

        A composed pipeline stops spinning the moment the agent is done, which would leave the last
        messages (the final danger score, diagnostics) in the middleware's queues. Spins this node
        alone until nothing arrives for ``idle_s`` (at most ``limit_s``); a no-op once ROS is shut down.
        """
        if not self.context.ok():
            return
        executor = SingleThreadedExecutor(context=self.context)
        try:
            executor.add_node(self)
            deadline = time.monotonic() + limit_s
            last_arrival, count = time.monotonic(), self.received
            while time.monotonic() < deadline and time.monotonic() - last_arrival < idle_s:
                executor.spin_once(timeout_sec=idle_s / 4)  # may run a timer instead: keep going until idle
                if self.received != count:
                    last_arrival, count = time.monotonic(), self.received
        except Exception as err:  # a context shut down meanwhile: what is queued is all there is
            self.get_logger().debug(f"stopped taking pending messages: {err}")
        finally:
            executor.shutdown(timeout_sec=0.1)

    def close(self) -> None:
        """Take what already arrived, then finish the bag: the last storage file and metadata.yaml."""
        self.take_pending()
        for subscription in self._subscriptions:
            self.destroy_subscription(subscription)
        self._subscriptions.clear()
        if self._writer_thread.is_alive():
            self._queue.put(None)
            self._writer_thread.join()
        self.bag.close()
        self.get_logger().info(
            f"bag {self.bag.path}: {self.bag.message_count} messages in {len(self.bag.files)} file(s)"
        )


def main(args: list[str] | None = None) -> int:
    return run_nodes([RecorderNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
