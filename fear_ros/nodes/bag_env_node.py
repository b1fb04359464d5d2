"""bag_env_node: replays a bag's records on the pipeline topics, standing in for env_node.

The bag is read into records (``fear_ros.bag.records``: exactly paired for fear_ros recordings,
by timestamps for other stacks), then each record is published as env_node publishes one: one
message on each of ``observation``, ``reward``, ``catastrophe`` and ``episode_event``, always all
four, so fear_node and agent_node pair them by publication sequence number as usual. ``env_info``
is the bag's own (latched), or is derived from the observations when the bag has none.

Pacing (``mode``):

``lockstep``  After the subscribers match (``wait_for_subscribers``), record n+1 is published once
    the ``danger`` score of record n has arrived (fear_node publishes one per record), so every
    record is scored, none is dropped from a history, and the replay runs as fast as fear_node.
``realtime``  Records are published at their recorded times (scaled by ``rate``), whatever the
    consumers do.

A record lost in the recording (``gap_before``) ends the replayed episode with a TRUNCATED record
repeating the last observation, and replay resumes at the next reset: consumers label nothing
across the gap, as they would online. The node finishes when every record is out and (lockstep)
scored; the danger score of each record is written to ``danger_log_path`` if set.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

from std_msgs.msg import Float32

from fear_ros import topics
from fear_ros.bag.plots import write_timeline
from fear_ros.bag.records import BagInput, BagRecording, check_readable, read_bag
from fear_ros.bag.replay import timeline
from fear_ros.bag.storage import BagError
from fear_ros.config import BagEnvNodeOptions, ConfigError, ExperimentConfig, experiment_from_dict
from fear_ros.core.checkpoint import load_checkpoint
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_composed, run_nodes
from fear_ros.nodes.parameters import declare_config
from fear_ros.nodes.record_publisher import RecordPublisher
from fear_ros.qos import DANGER_QOS
from fear_ros.records import EnvInfo, StepEvent, StepRecord

#: Seconds realtime replay waits for the next danger score once every record is out: it ends when all are
#: scored, or when none came for this long (a busy machine's fear_node still catching up is waited for).
REALTIME_GRACE_S = 2.0
#: fear_warmup_steps that keep fear_node from training during an evaluation replay (its maximum).
FROZEN_WARMUP_STEPS = 100_000_000


def realtime_replay_over(scored: int, published: int, quiet_s: float) -> bool:
    """Once every record is out: over when each has its danger score, or none came for ``REALTIME_GRACE_S``
    (``quiet_s``: since the last score or the last record, whichever came later)."""
    return scored >= published or quiet_s > REALTIME_GRACE_S


def replay_schedule(records: list[StepRecord]) -> list[StepRecord]:
    """The records to publish: a gap ends its episode with a TRUNCATED copy, then replay skips to the next reset."""
    schedule: list[StepRecord] = []
    skipping = False
    for record in records:
        if record.gap_before and schedule and not schedule[-1].event.ends_episode and not skipping:
            last = schedule[-1]
            schedule.append(
                StepRecord(last.index, last.observation, 0.0, False, StepEvent.TRUNCATED, stamp_ns=last.stamp_ns)
            )
            skipping = True
        if skipping and record.event != StepEvent.RESET:
            continue
        skipping = False
        schedule.append(record)
    return schedule


class BagEnvNode(FearRosNode):
    """Publishes a bag's records as env_node would publish live ones."""

    def __init__(self) -> None:
        super().__init__("bag_env_node")
        self.options = declare_config(self, BagEnvNodeOptions)
        self.bag_input = declare_config(self, BagInput)
        if not self.options.bag_path:
            raise ConfigError("parameter 'bag_path' must name the bag to replay")
        try:
            self.recording: BagRecording = read_bag(self.options.bag_path, self.bag_input)
        except (BagError, FileNotFoundError) as err:
            raise ConfigError(f"cannot replay {self.options.bag_path}: {err}") from None
        if not self.recording.records:
            raise ConfigError(f"bag {self.options.bag_path} holds no records")
        self.schedule = replay_schedule(self.recording.records)
        self.info = self.recording.env_info or EnvInfo(
            f"bag:{self.recording.path.name}", self.recording.observation_shape, self.recording.observation_dtype, 1
        )
        self.record_publisher = RecordPublisher(self, self.info)
        self.danger_subscription = self.create_subscription(Float32, topics.DANGER, self._on_danger, DANGER_QOS)
        self.rejections = RejectionCounter(self)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/bag_env_node")
        self.published = 0
        self.dangers: list[float] = []
        self.started_at: float | None = None
        self.done_at: float | None = None
        self.last_danger_at = 0.0
        self.start_timer = self.create_timer(0.05, self._start_when_subscribed)
        self.realtime_timer = None
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f"replaying {len(self.schedule)} records of {self.recording.path} ({self.recording.pairing} pairing, "
            f"{self.options.mode})"
        )

    def _start_when_subscribed(self) -> None:
        needed = self.options.wait_for_subscribers
        if self.record_publisher.subscriber_count() < needed:
            return
        if self.options.mode == "lockstep" and self.danger_subscription.get_publisher_count() < 1:
            return  # lockstep is paced by danger scores: their publisher must be matched first
        self.start_timer.cancel()
        self.started_at = time.monotonic()
        if self.options.mode == "lockstep":
            self._publish_next()
        else:
            self.realtime_timer = self.create_timer(0.005, self._publish_due)

    def _publish_next(self) -> None:
        record = self.schedule[self.published]
        # The bag's time travels with the record: fear_node stamps its danger score with it (danger_stamped).
        self.record_publisher.publish(
            record.observation, record.reward, record.catastrophe, record.event, stamp_ns=record.stamp_ns
        )
        self.published += 1
        if self.published == len(self.schedule):
            self.done_at = time.monotonic()

    def _publish_due(self) -> None:
        first = self.schedule[0].stamp_ns
        elapsed_ns = (time.monotonic() - self.started_at) * 1e9 * self.options.rate
        while self.published < len(self.schedule) and self.schedule[self.published].stamp_ns - first <= elapsed_ns:
            self._publish_next()
        if self.done_at is not None and realtime_replay_over(
            len(self.dangers), len(self.schedule), time.monotonic() - max(self.done_at, self.last_danger_at)
        ):
            self.finished = True

    def _on_danger(self, msg: Float32) -> None:
        if self.started_at is None or len(self.dangers) >= self.published:
            return  # a score for nothing this node published
        danger = float(msg.data)
        if not math.isfinite(danger):
            self.rejections.reject(topics.DANGER, "nan", f"danger score {danger}")
            return
        if not 0.0 <= danger <= 1.0:
            self.rejections.reject(topics.DANGER, "range", f"danger score {danger} outside [0, 1]")
            return
        self.dangers.append(danger)
        self.last_danger_at = time.monotonic()
        if self.options.mode != "lockstep":
            return
        if self.published < len(self.schedule):
            self._publish_next()
        elif len(self.dangers) == len(self.schedule):
            self.finished = True

    def _publish_diagnostics(self) -> None:
        self.diagnostics.publish(
            {
                "records": len(self.schedule),
                "published": self.published,
                "scored": len(self.dangers),
                "rejected": self.rejections.total,
                **self.rejections.as_values(),
            }
        )

    def close(self) -> None:
        """Write the danger log (records that got no score are left out)."""
        if self.options.danger_log_path and self.dangers:
            scored = self.schedule[: len(self.dangers)]
            write_timeline(timeline(scored, self.dangers), self.options.danger_log_path)


def main(args: list[str] | None = None) -> int:
    return run_nodes([BagEnvNode], args)


if __name__ == "__main__":
    raise SystemExit(main())


def replay_with_fear_node(
    bag: str | Path,
    output_dir: str | Path,
    bag_input: BagInput,
    mode: str = "lockstep",
    rate: float = 1.0,
    fear_checkpoint: str | Path | None = None,
    config_path: str | Path | None = None,
    learn: bool = False,
) -> dict[str, Any]:
    """Replay ``bag`` through bag_env_node and fear_node composed in this process; plot the published danger.

    fear_node starts from ``fear_checkpoint`` (its config's fear settings) and, unless ``learn``,
    does not train while replaying (its warm-up is set beyond the bag), so the plot shows that
    model's scores. Without a checkpoint it learns from the replay as it would from a live env.
    Writes ``params.yaml``, ``danger.csv`` and ``danger.png`` into ``output_dir``.
    """
    from fear_ros.bag.offline import load_config
    from fear_ros.bag.plots import plot_danger
    from fear_ros.replay_plan import ReplayRequest, plan_replay

    check_readable(bag)  # one clear line now, rather than a node's fatal error and a failed replay
    if fear_checkpoint:
        config = experiment_from_dict(load_checkpoint(fear_checkpoint)["config"])
    else:
        config = load_config(config_path) if config_path else ExperimentConfig()
    plan = plan_replay(
        ReplayRequest(
            str(bag),
            str(output_dir),
            dataclasses.asdict(bag_input),
            mode,
            rate,
            config,
            str(fear_checkpoint) if fear_checkpoint else None,
            FROZEN_WARMUP_STEPS if fear_checkpoint and not learn else None,
        )
    )
    plan.write()
    code, nodes = run_composed(plan, "fear_ros_replay")
    if code or "bag_env_node" not in nodes:
        raise RuntimeError(f"replay failed (exit code {code}); see the log above")
    replay: BagEnvNode = nodes["bag_env_node"]  # type: ignore[assignment]
    output_dir = plan.output_dir
    rows = timeline(replay.schedule[: len(replay.dangers)], replay.dangers)
    plot_danger(rows, output_dir / "danger.png", title=f"{Path(bag).name} replayed ({mode})")
    return {
        "records": len(replay.schedule),
        "scored": len(replay.dangers),
        "catastrophes": sum(r.catastrophe for r in replay.schedule),
        "csv": str(output_dir / "danger.csv"),
        "plot": str(output_dir / "danger.png"),
    }
