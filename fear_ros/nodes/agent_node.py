"""agent_node: acts epsilon-greedily and trains DQN with the intrinsic-fear target.

Transitions are assembled from the env's records (exactly, by publication sequence number); the
fear penalty uses a replica of F that is refreshed from ``fear_model`` snapshots. With ``fear_sync:
exact`` the agent waits, at each sync step, for the snapshot fear_node publishes for that very step,
so the pipeline learns exactly as the in-process trainer does; ``pipelined`` (the default) trains on
the newest snapshot it has and never waits (a snapshot more than an interval old is a late sync).
Results (metrics.csv, summary.json, curves.png) and agent.pt are the trainer's files.

With ``stepping: realtime`` the node drives a robot stack instead (``realtime_driver``); with
``record_sources`` one learner serves several env nodes (one shared replay, a chain per robot).

Behind a discrete shield (``action_topic: action_in``, the shield's output on ``action``) the env steps
on the shield's action and its record carries it: the replay learns the executed action
(``replaced_command_learning``, optionally HIRL's penalty on the proposed one,
:func:`~fear_ros.core.learning_step.replay_transitions`).

Why this file is over 400 lines: the learning itself is :class:`~fear_ros.core.learning_step.LearningStep`;
what stays here is the lockstep protocol around it (waiting for the snapshot of a sync step, telling
a restarted fear node's snapshot from a stale one, the stop drain) and the diagnostics, which only
make sense together.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.publisher import Publisher
from std_msgs.msg import Float32MultiArray, Int32, UInt64

from fear_ros import topics
from fear_ros.config import (
    AgentConfig,
    AgentNodeOptions,
    ConfigError,
    ExperimentConfig,
    FearConfig,
    experiment_to_dict,
)
from fear_ros.core.checkpoint import (
    AGENT_CHECKPOINT,
    AGENT_FORMAT,
    checkpoint_counts,
    restoring_from,
    save_agent_checkpoint,
)
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import FearModel, build_fear_model
from fear_ros.core.learning_step import LearningStep, replay_transitions
from fear_ros.core.metrics import RunRecorder
from fear_ros.core.schedules import is_due
from fear_ros.nodes import graph
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.publisher_guard import PublisherGuard
from fear_ros.nodes.realtime_driver import RealtimeDriver
from fear_ros.nodes.record_subscriber import RecordSubscriber
from fear_ros.nodes.run_log import RunLog
from fear_ros.qos import ACTION_QOS, LATCHED_QOS
from fear_ros.records import EnvInfo, StepEvent, StepRecord, Transition
from msg_adapters import MessageRejected
from msg_adapters.arrays import msg_to_flat_parameters
from msg_adapters.scalars import action_to_msg

#: How long a direct route's graph may stay unsettled before the agent acts anyway (see AgentNode._route_ready).
ROUTE_GRACE_S = 5.0


@dataclass
class RecordStream:
    """Lockstep state of one env node (one robot): its records, the last of them and the action taken."""

    source: str
    records: RecordSubscriber
    action_publisher: Publisher
    queue: deque[StepRecord] = field(default_factory=deque)
    previous: StepRecord | None = None
    previous_action: int | None = None
    ingested_index: int = 0
    #: The env_info publishers known when this source's route was found ready (None: not yet); more since then
    #: is a restarted env node, whose action subscription is checked again.
    routed_env_publishers: int | None = None
    #: When the wait for the route began (monotonic seconds; None: not waiting).
    route_wait_since: float | None = None


class AgentNode(FearRosNode):
    """Thin shell over DQNAgent: records in, actions out (one learner for one or many env nodes)."""

    def __init__(self) -> None:
        super().__init__("agent_node")
        self.common, self.config, self.options = self.declare_experiment(AgentConfig, AgentNodeOptions)
        self.resume_payload = self.read_resume_checkpoint(
            self.options.resume, Path(self.config.output_dir) / AGENT_CHECKPOINT, AGENT_FORMAT
        )
        self.device = self.torch_device(self.common)
        self.rejections = RejectionCounter(self)
        self.agent: DQNAgent | None = None
        #: The per-step learning rule every trainer shares; built with the agent.
        self.learning: LearningStep | None = None
        self.env_info: EnvInfo | None = None
        self.replica: FearModel | None = None
        self.replica_step = -1
        self.latest_snapshot: Float32MultiArray | None = None
        self.recorder = RunRecorder(
            self.config.output_dir,
            self.config.total_steps,
            self.config.fear_factor,
            self.common.seed,
            self.options.source,
        )
        self.train_pending = False
        self.blocked_since: float | None = None
        self.stale_syncs = 0
        #: Pipelined: sync steps at which the replica was more than one interval old (fear_node behind or gone).
        self.late_syncs = 0
        self.fear_resyncs = 0
        #: Lockstep steps whose executed action (the record's) differed from the one proposed (a shield's doing).
        self.replaced_commands = 0
        #: Counters of this run's earlier incarnations (from agent.pt on resume), added to this one's.
        self.carried_counts: dict[str, int] = {}
        self.known_fear_publishers: set[graph.Gid] = set()
        self.last_snapshot_time: float | None = None
        # In real time the agent itself publishes the records fear_node learns from (under tick_record_source).
        realtime = self.options.stepping == "realtime"
        sources = [self.options.tick_record_source] if realtime else self.options.record_sources
        self.publisher_guard = PublisherGuard.for_pipeline(self, sources, self.options, self.rejections)
        #: Per source, the index of the last record fear_node has labelled (what a stop waits for).
        self.labelled: dict[str, int] = {}
        for source in sources:
            self.create_subscription(
                UInt64, topics.in_source(source, topics.LABELLED_RECORD), self._labelled_callback(source), LATCHED_QOS
            )
        self.create_subscription(Float32MultiArray, topics.FEAR_MODEL, self._on_snapshot, LATCHED_QOS)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/agent_node")
        self.run_log = RunLog(self, self._progress)  # before the real-time driver, which logs through it
        self.streams: dict[str, RecordStream] = {}
        self.realtime: RealtimeDriver | None = None
        if self.options.stepping == "realtime":
            self.realtime = RealtimeDriver(self, self.options, self.rejections, self.run_log)
            self.build_learner(self.realtime.env_info)
            self.realtime.start(self.learning, self.replica)
        else:
            self._create_streams()
            env_infos = [self.resolve_topic_name(topics.in_source(s, topics.ENV_INFO)) for s in self.streams]
            self.run_log.info(f"waiting for env_info on {env_infos}, then the records on step_record")
        # Exact equality with the trainer is defined for one env; with several, their interleaving differs.
        self.exact_sync = self.options.fear_sync == "exact" and len(self.streams) == 1
        self.create_timer(0.5, self._publish_diagnostics)
        self.create_timer(0.1, self._check_snapshot_timeout)

    def _create_streams(self) -> None:
        self.streams = {
            source: RecordStream(
                source,
                RecordSubscriber(
                    self, self.rejections, self._on_env_info, self._on_record, source, self.publisher_guard.admit
                ),
                self.create_publisher(Int32, topics.in_source(source, self.options.action_topic), ACTION_QOS),
            )
            for source in self.options.record_sources
        }

    def _on_env_info(self, info: EnvInfo) -> None:
        if self.env_info is not None:
            if not info.same_spaces(self.env_info):
                raise ConfigError(f"record sources disagree on their spaces: {info} vs {self.env_info}")
            return
        self.build_learner(info)

    def build_learner(self, info: EnvInfo) -> None:
        """Create the DQN agent and the fear replica once the observation and action spaces are known."""
        self.env_info = info
        self.recorder.env_id = info.env_id
        shape, dtype = info.observation_shape, info.observation_dtype
        self.agent = DQNAgent(self.common, self.config, shape, dtype, info.num_actions, self.device)
        # Learning rate is irrelevant for a replica; the architecture and seed make it equal to F at start.
        self.replica = build_fear_model(self.common, FearConfig(), shape, dtype, self.device)
        self.replica_step = 0
        self.learning = LearningStep(self.agent, self.recorder, self.config, self.save)
        resumed = self.options.resume and self._resume()
        self.recorder.start_file(append=resumed)
        if self.latest_snapshot is not None:
            self._on_snapshot(self.latest_snapshot)
        self.run_log.info(
            f"env {info.env_id}: observation {shape} {dtype}, {info.num_actions} actions; "
            f"{self.config.total_steps} steps from step {self.step}, "
            f"Q updates from step {self.config.learning_starts}, "
            f"fear factor {self.config.fear_factor}; results in {self.recorder.output_dir.resolve()}"
        )

    def _resume(self) -> bool:
        """Continue from output_dir's agent.pt, if there is one (after a crash, or a --respawn)."""
        path = Path(self.config.output_dir) / AGENT_CHECKPOINT
        if self.resume_payload is None:
            self.get_logger().info(f"resume: no {path} yet, starting from scratch")
            return False
        payload, self.resume_payload = self.resume_payload, None
        with self.restoring(), restoring_from(path):
            self.agent.load_state_dict(payload["agent"])
            self.replica.network.load_state_dict(payload["fear_replica"])
            self.recorder.load_state_dict(payload["recorder"])
            self.carried_counts = checkpoint_counts(payload, path)
            self.learning.resume_at(int(payload["step"]))
        self.get_logger().info(f"resumed from {path} at step {self.step}")
        return True

    def _on_snapshot(self, msg: Float32MultiArray) -> None:
        if not self.publisher_guard.admit(topics.FEAR_MODEL):
            return
        if self.replica is None:
            self.latest_snapshot = msg
            return
        try:
            vector, step = msg_to_flat_parameters(msg, self.replica.num_parameters, self.replica.fingerprint)
        except MessageRejected as err:
            self.rejections.reject(topics.FEAR_MODEL, err.kind, str(err))
            return
        publishers = graph.publisher_gids(self, topics.FEAR_MODEL)
        # A snapshot publisher the graph did not show before is a restarted fear node (resumed from its
        # checkpoint, so its steps may be older): take its model; lockstep exactness is over. Otherwise
        # snapshots of one fear node only grow, and an older step is stale. Deciding by GID rather than
        # by step also counts a restart whose first snapshot came before discovery showed its publisher.
        restarted = bool(self.known_fear_publishers) and bool(publishers - self.known_fear_publishers)
        if step < self.replica_step and not restarted:
            return
        if restarted:
            self.fear_resyncs += 1
            self.exact_sync = False
            self.get_logger().warning(f"fear_node restarted (snapshot of step {step}): replica resynchronised")
        self.known_fear_publishers |= publishers
        self.replica.load_flat_parameters(vector)
        self.replica_step = step
        self.last_snapshot_time = time.monotonic()
        self._drain()

    def _on_record(self, source: str, record: StepRecord) -> None:
        self.streams[source].queue.append(record)
        self._drain()

    def _drain(self) -> None:
        """Handle queued records of every stream; a record blocked on a snapshot is retried later."""
        for stream in self.streams.values():
            while stream.queue and not (self.finished or self.stopping):
                if not self._handle(stream, stream.queue[0]):
                    return
                stream.queue.popleft()

    def _waiting_for_snapshot(self) -> bool:
        """Lockstep exactness: at a sync step, train only with the snapshot of that very step."""
        if not self.exact_sync or self.config.fear_factor == 0:
            return False
        if not is_due(self.step, self.common.fear_sync_interval) or self.replica_step >= self.step:
            return False
        if self.blocked_since is None:
            self.blocked_since = time.monotonic()
        return time.monotonic() - self.blocked_since < self.options.snapshot_timeout_s

    def _count_late_sync(self) -> None:
        """Not waiting: at a sync step, a replica older than one interval means fear_node is behind or gone."""
        interval = self.common.fear_sync_interval
        if self.exact_sync or self.config.fear_factor == 0 or not is_due(self.step, interval):
            return
        if self.replica_step >= self.step - interval:
            return
        self.late_syncs += 1
        self.run_log.once(
            "late_sync",
            lambda: (
                f"fear replica of step {self.replica_step} at step {self.step}: fear_node is more than "
                f"{interval} steps behind or gone; training on the newest snapshot (counted as late_syncs)"
            ),
            warning=True,
        )

    def _handle(self, stream: RecordStream, record: StepRecord) -> bool:
        """Ingest, train and act for one record; False while blocked (snapshot, route: called again later).

        Exact: train, then act with the updated network (the trainer's order). Pipelined: act first, then
        train, so env_node steps while this step's Q update runs; the action comes from the network before
        that update (one update behind, as an asynchronous actor's), and the run's last record gets none.
        """
        act_first = self.options.fear_sync == "pipelined"
        if record.index != stream.ingested_index:
            self._ingest(stream, record)
        if not act_first:
            if not self._train_pending_step():
                return False
            if self.finished:
                return True
        if record.event.ends_episode:
            stream.previous, stream.previous_action = record, None
        elif not (act_first and self.learning.finished):
            if not self._route_ready(stream):
                return False  # retried by the 0.1 s timer
            action = self.agent.act(record.observation, self.step)
            stream.action_publisher.publish(action_to_msg(action, self.agent.num_actions, Int32))
            stream.previous, stream.previous_action = record, action
        if act_first:
            self._train_pending_step()
        return True

    def _train_pending_step(self) -> bool:
        """The Q update of the step just ingested, if not made yet; False while waiting for its snapshot."""
        if not self.train_pending:
            return True
        if self._waiting_for_snapshot():
            return False
        if self.blocked_since is not None and self.replica_step < self.step:
            # fear_node is gone or far behind: keep training on the last replica, stop waiting for it.
            self.stale_syncs += 1
            self.exact_sync = False
            self.get_logger().warning(
                f"no fear snapshot for step {self.step} in time: training on step {self.replica_step}'s "
                "replica from now on (resynchronised when fear_node publishes again)"
            )
        self.blocked_since = None
        self.train_pending = False
        self._count_late_sync()
        self.train()
        return True

    def _route_ready(self, stream: RecordStream) -> bool:
        """Act only once an action reaches the env node: actions are volatile, so one sent before is lost, and
        lockstep would wait for it forever. env_node starts when it has matched the agent's record subscription,
        which says nothing about the agent having discovered env_node's action subscription. Checked at the
        first record and again after an env node restart; after :data:`ROUTE_GRACE_S` a direct route whose
        graph never settles (a subscriber of incompatible QoS, an env node that subscribes under another name)
        is used as long as anyone is matched, with a warning."""
        env_publishers = len(stream.records.known_env_publishers)
        if stream.routed_env_publishers == env_publishers:
            return True
        stream.routed_env_publishers = None
        missing = self._route_missing(stream)
        if missing is not None:
            now = time.monotonic()
            if stream.route_wait_since is None:
                stream.route_wait_since = now
            direct = self.options.action_topic == topics.ACTION
            matched = stream.action_publisher.get_subscription_count() > 0
            if not (direct and matched and now - stream.route_wait_since > ROUTE_GRACE_S):
                self.run_log.once(f"route/{stream.source}", lambda: f"waiting for {missing} before acting")
                return False
            self.get_logger().warning(f"still waiting for {missing} after {ROUTE_GRACE_S:.0f} s: acting anyway")
        stream.routed_env_publishers = env_publishers
        stream.route_wait_since = None
        return True

    def _route_missing(self, stream: RecordStream) -> str | None:
        """What the route of ``stream``'s actions still lacks; None once an action sent now reaches its env node.

        Direct: every env node of the source (each incarnation) subscribed to ``action`` in the graph, and every
        subscription the graph shows matched by the agent's publisher (beside a recorder on ``action``, or a
        restarted env node's killed predecessor, one match need not be the live env node's). Behind a shield:
        the shield hears this agent, and the graph shows it publishing to env_node.
        """
        publisher = stream.action_publisher
        matched = publisher.get_subscription_count()
        if self.options.action_topic != topics.ACTION:
            env_topic = self.resolve_topic_name(topics.in_source(stream.source, topics.ACTION))
            if matched and self.count_publishers(env_topic) and self.count_subscribers(env_topic):
                return None
            return f"the shield: a subscriber on {publisher.topic_name} and a publisher to env_node on {env_topic}"
        env_nodes = graph.publishers(self, topics.in_source(stream.source, topics.ENV_INFO))
        subscriptions = graph.subscriptions(self, publisher.topic_name)
        unsubscribed = graph.unsubscribed_env_nodes(env_nodes, subscriptions)
        if unsubscribed:
            return f"a subscription of {', '.join(unsubscribed)} on {publisher.topic_name}"
        if matched < len(subscriptions):
            return f"{publisher.topic_name}'s subscribers to be matched ({matched} of {len(subscriptions)})"
        return None

    def _ingest(self, stream: RecordStream, record: StepRecord) -> None:
        """Turn (previous record, its action, this record) into a transition, if they belong together.

        The action the env executed is the one its record carries (a shield may have replaced the one this
        agent proposed); a record without one (v1) executed the proposed action.
        """
        stream.ingested_index = record.index
        previous, action = stream.previous, stream.previous_action
        if record.gap_before or previous is None or action is None or previous.event.ends_episode:
            return
        transition = Transition(
            previous.observation,
            action,
            record.reward,
            record.observation,
            record.event == StepEvent.TERMINATED,
            record.event == StepEvent.TRUNCATED,
            record.catastrophe,
        )
        executed = action if record.command is None or record.command.action is None else record.command.action
        replaced = executed != action
        self.replaced_commands += replaced
        options = self.options
        replay = replay_transitions(
            transition, executed, replaced, options.replaced_command_learning, options.replaced_command_penalty
        )
        self.learning.record(transition, stream.source, replay)
        self.train_pending = True

    def train(self) -> None:
        """The current step's Q update on the replica, with its checkpoint when due."""
        self.learning.train(self.replica)
        if self.agent.updates:
            self.run_log.once("learning", self._learning_started)

    @property
    def step(self) -> int:
        """Env steps (ticks) learned from so far."""
        return self.learning.step if self.learning is not None else 0

    @property
    def finished(self) -> bool:
        """``total_steps`` learned from (the last step trained too): the spin loop ends."""
        return self.learning is not None and self.learning.finished and not self.train_pending

    def _learning_started(self) -> str:
        return (
            f"learning started: Q update {self.agent.updates} at step {self.step} "
            f"(replay {len(self.agent.replay)}, fear replica of step {self.replica_step})"
        )

    def _progress(self) -> dict[str, object] | None:
        if self.agent is None:
            return None
        values = {
            "step": f"{self.step}/{self.config.total_steps}",
            "episodes": len(self.recorder.rows),
            "catastrophes": len(self.recorder.catastrophe_steps),
            "λ_t": f"{self.agent.fear_factor(self.step):.4g}",
            "ε": f"{self.agent.epsilon(self.step):.3f}",
            "replay": len(self.agent.replay),
            "recent return": self.recorder.recent_return(),
        }
        counts = self._realtime_counts()
        if counts:
            values.update(ticks=counts["ticks"], stale_ticks=counts["stale_ticks"])
        return values

    def _labelled_callback(self, source: str):
        def callback(msg: UInt64) -> None:
            self.labelled[source] = msg.data

        return callback

    def _records_acted_on(self) -> dict[str, int]:
        """Per source, the index of the last record this agent ingested (real time: published)."""
        if self.realtime is not None:
            return {self.options.tick_record_source: self.realtime.records.count}
        return {source: stream.ingested_index for source, stream in self.streams.items()}

    def drained(self) -> bool:
        """Stopping: True once fear_node has labelled every record this agent acted on, or no fear node is left.

        Exiting at once lost the last records (and a catastrophe among them) on their way to fear_node.
        An env node restarted right before the stop numbers its records anew; the old, higher index
        acknowledged for it then ends the wait early (the one case this cannot tell apart).
        """
        waiting = [source for source, index in self._records_acted_on().items() if self.labelled.get(source, 0) < index]
        return all(self.count_publishers(topics.in_source(s, topics.LABELLED_RECORD)) == 0 for s in waiting)

    def _check_snapshot_timeout(self) -> None:
        if self.blocked_since is not None or any(s.routed_env_publishers is None for s in self.streams.values()):
            self._drain()

    def _pairing_counts(self) -> tuple[int, int]:
        """Lost records and dropped duplicates, over every stream."""
        stats = [stream.records.assembler.stats for stream in self.streams.values()]
        return sum(s.lost for s in stats), sum(s.duplicates for s in stats)

    def _publish_diagnostics(self) -> None:
        fear_factor = self.agent.fear_factor(self.step) if self.agent else 0.0
        epsilon = self.agent.epsilon(self.step) if self.agent else 1.0
        self.diagnostics.publish(
            {
                "step": self.step,
                "total_steps": self.config.total_steps,
                "episodes": len(self.recorder.rows),
                "catastrophes": len(self.recorder.catastrophe_steps),
                "fear_factor": f"{fear_factor:.6g}",
                "epsilon": f"{epsilon:.4f}",
                "recent_return": self.recorder.recent_return(),
                **self._run_counts(),
                **self.rejections.as_values(),
                **self.publisher_guard.as_values(),
                "seconds_since_snapshot": self._seconds_since_snapshot(),
                "finished": self.finished,
            }
        )

    def _seconds_since_snapshot(self) -> str:
        if self.last_snapshot_time is None:
            return ""
        return f"{time.monotonic() - self.last_snapshot_time:.1f}"

    def save(self) -> None:
        if self.agent is None:
            return
        save_agent_checkpoint(
            self.config.output_dir,
            self.step,
            self.agent.state_dict(),
            self.replica.state_dict()["network"],
            self.recorder.state_dict(),
            experiment_to_dict(ExperimentConfig(common=self.common, agent=self.config)),
            self._run_counts(),
        )

    def close(self) -> None:
        """Final checkpoint and result files, whatever ended the run."""
        if self.agent is None:
            self.run_log.results("stopped before any env_info arrived", [])
            return
        self.save()
        rates = self.learning.rates()
        self.recorder.finish(
            rates.pop("steps_per_second"),
            {
                **rates,
                "interrupted": self.step < self.config.total_steps,
                "q_updates": self.agent.updates,
                **self._run_counts(),
            },
        )
        ended = "finished" if self.step >= self.config.total_steps else "interrupted at"
        run_dir = self.recorder.output_dir
        self.run_log.results(
            f"{ended} step {self.step}/{self.config.total_steps}: {len(self.recorder.rows)} episodes, "
            f"{len(self.recorder.catastrophe_steps)} catastrophes",
            [run_dir / "summary.json", self.recorder.metrics_path, run_dir / "curves.png", run_dir / AGENT_CHECKPOINT],
        )

    def _run_counts(self) -> dict[str, int]:
        """The run's counters: this process's plus those of the incarnations before a restart."""
        lost, duplicates = self._pairing_counts()
        counts = {
            "lost_records": lost,
            "duplicates": duplicates,
            "rejected": self.rejections.total,
            "stale_syncs": self.stale_syncs,
            "late_syncs": self.late_syncs,
            "fear_resyncs": self.fear_resyncs,
            **self._realtime_counts(),
            "replaced_commands": self.replaced_commands + self._driver_count("replaced_commands"),
        }
        return {name: value + self.carried_counts.get(name, 0) for name, value in counts.items()}

    def _realtime_counts(self) -> dict[str, int]:
        """Tick counters of real-time mode (catastrophes counted even when no transition could be formed)."""
        if self.realtime is None:
            return {}
        counters = self.realtime.stepper.counters
        return {
            "ticks": counters.ticks,
            "stale_ticks": counters.stale_ticks,
            "waiting_ticks": counters.waiting_ticks,
            "tick_catastrophes": counters.catastrophes,
            "broken_chains": counters.broken_chains,
            "unmatched_commands": self._driver_count("unmatched_commands"),
            "unheard_commands": self._driver_count("unheard_commands"),
        }

    def _driver_count(self, name: str) -> int:
        """A real-time driver's executed-command counter (0 in lockstep)."""
        return self.realtime.command_counts[name] if self.realtime is not None else 0


def main(args: list[str] | None = None) -> int:
    return run_nodes([AgentNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
