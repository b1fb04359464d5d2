"""fear_node: keeps D_D / D_S, trains the fear model once per env step, publishes danger and snapshots.

It runs the same :class:`fear_ros.core.fear.FearLearner` as the reference trainer, on the records
the env node publishes. Every ``fear_sync_interval`` env steps it publishes the fear model as a flat
parameter vector (``fear_model``, latched) for the agent's replica; every state gets a danger
score on ``danger``. The buffers are checkpointed to ``fear.pt`` every ``fear_checkpoint_interval``
steps and on exit (end, Ctrl-C, SIGTERM); each catastrophe's danger states are also appended to
``danger_log.bin`` and fsynced at once, so a SIGKILL loses no danger state (``resume`` replays them).
With ``record_sources`` one fear node learns from several env nodes (robots), each with its own
segments, so a catastrophe of one robot never labels another's states. Publishers beyond the expected
ones on its record, danger and fear_model topics are warned about (``publisher_guard``).

With ``command_fear`` it also learns F(s, u) (:mod:`fear_ros.core.command_fear`) from the command each
record says was executed from the previous state (:mod:`fear_ros.core.command_records`), publishes
its snapshots on ``command_fear_model`` (latched) for shields, keeps it in fear.pt and logs its danger
pairs durably (``command_danger_log.bin``). Every danger score also goes out stamped with the
observation's time on ``danger_stamped`` (:mod:`msg_adapters.danger`). With ``learn_from: observe``
the records come from robots that something else drives (:mod:`fear_ros.nodes.observe_sampler`)
instead of record topics: no env node, no agent_node.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float32, Float32MultiArray, UInt64

from fear_ros import topics
from fear_ros.config import ConfigError, ExperimentConfig, FearConfig, FearNodeOptions, experiment_to_dict
from fear_ros.core.checkpoint import (
    COMMAND_FEAR_KEY,
    FEAR_CHECKPOINT,
    FEAR_FORMAT,
    load_checkpoint,
    restoring_from,
    save_fear_checkpoint,
)
from fear_ros.core.command_fear import (
    TWIST,
    CommandFearLearner,
    command_encoding_from_config,
    command_state_size,
)
from fear_ros.core.command_records import CommandRecordPairing
from fear_ros.core.danger_log import DANGER_LOG, DangerLog
from fear_ros.core.fear import BalancedLearner, FearLearner
from fear_ros.core.schedules import is_due
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.observe_sampler import ObserveSampler
from fear_ros.nodes.publisher_guard import PublisherGuard
from fear_ros.nodes.record_subscriber import RecordSubscriber
from fear_ros.nodes.run_log import RunLog
from fear_ros.qos import DANGER_QOS, LATCHED_QOS
from fear_ros.records import EnvInfo, StepEvent, StepRecord
from msg_adapters.arrays import flat_parameters_to_msg
from msg_adapters.danger import stamped_danger_to_msg

#: How often the index of the last labelled record is published (``labelled_record``), when it moved.
LABELLED_PERIOD_S = 0.05
#: A stopping fear node exits once no record has arrived for this long: whatever was queued is labelled.
DRAIN_QUIET_S = 0.5
#: F(s, u)'s durable log of danger pairs, next to F(s)'s danger_log.bin.
COMMAND_DANGER_LOG = "command_danger_log.bin"
#: fear_sync pipelined: the most training steps fear_node owes. Past it the oldest owed steps are skipped
#: (counted as skipped_fear_updates): a fear model trained on time beats one that trains ever further behind.
MAX_TRAINING_DEBT = 1000


class FearNode(FearRosNode):
    """Learns F from the env's records; thin shell over FearLearner."""

    def __init__(self) -> None:
        super().__init__("fear_node")
        self.common, self.config, self.options = self.declare_experiment(FearConfig, FearNodeOptions)
        self.resume_payload = self.read_resume_checkpoint(
            self.options.resume, Path(self.options.output_dir) / FEAR_CHECKPOINT, FEAR_FORMAT
        )
        self.device = self.torch_device(self.common)
        self.rejections = RejectionCounter(self)
        self.learner: FearLearner | None = None
        #: F(s, u) and the pairing of records with their commands, with command_fear on.
        self.command_learner: CommandFearLearner | None = None
        self.command_pairing: CommandRecordPairing | None = None
        self.command_danger_log: DangerLog | None = None
        self.steps = 0
        #: The steps whose fear update has run: ``steps`` in exact mode; pipelined, up to MAX_TRAINING_DEBT behind.
        self.trained_steps = 0
        self.skipped_updates = 0
        # Pipelined: each training turn first takes every record already queued (labelled and scored at
        # once), then trains one owed step; a zero-period timer runs the turns while steps are owed.
        self.training_timer = None
        self.taking_queued = False
        if self.options.fear_sync == "pipelined":
            self.training_timer = self.create_timer(
                0.0, self._training_turn, clock=Clock(clock_type=ClockType.STEADY_TIME)
            )
            self.training_timer.cancel()
        # The agent waits, when it stops, until the last record it acted on is labelled here.
        self.labelled: dict[str, int] = {}
        #: Danger windows labelled but not yet fsynced, with their log (see _log_windows).
        self.unlogged_windows: list[tuple[DangerLog, list[np.ndarray]]] = []
        self.labelled_published: dict[str, int] = {}
        self.labelled_publishers = {
            source: self.create_publisher(UInt64, topics.in_source(source, topics.LABELLED_RECORD), LATCHED_QOS)
            for source in self.options.record_sources
        }
        self.last_record_time = time.monotonic()
        self.create_timer(LABELLED_PERIOD_S, self._publish_labelled)
        self.danger_publishers = {
            source: self.create_publisher(Float32, topics.in_source(source, topics.DANGER), DANGER_QOS)
            for source in self.options.record_sources
        }
        self.stamped_danger_publishers = {
            source: self.create_publisher(Vector3Stamped, topics.in_source(source, topics.DANGER_STAMPED), DANGER_QOS)
            for source in self.options.record_sources
        }
        self.snapshot_publisher = self.create_publisher(Float32MultiArray, topics.FEAR_MODEL, LATCHED_QOS)
        self.command_snapshot_publisher = None
        if self.config.command_fear:
            self.command_snapshot_publisher = self.create_publisher(
                Float32MultiArray, topics.COMMAND_FEAR_MODEL, LATCHED_QOS
            )
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/fear_node")
        self.env_info: EnvInfo | None = None
        observing = self.options.learn_from == "observe"
        self.publisher_guard = PublisherGuard.for_pipeline(
            self, self.options.record_sources, self.options, self.rejections, records=not observing
        )
        self.run_log = RunLog(self, self._progress)
        self.sources: list[RecordSubscriber] = []
        self.observer: ObserveSampler | None = None
        if observing:
            limits = (self.config.command_max_linear_x, self.config.command_max_angular_z)
            self.observer = ObserveSampler(self, self.options, self.rejections, self._on_record, limits)
            self._on_env_info(self.observer.env_info)
            self.observer.start()
            self.run_log.info(self.observer.describe())
        else:
            self.sources = [
                RecordSubscriber(
                    self, self.rejections, self._on_env_info, self._on_record, source, self.publisher_guard.admit
                )
                for source in self.options.record_sources
            ]
            sources = self.options.record_sources
            env_infos = [self.resolve_topic_name(topics.in_source(s, topics.ENV_INFO)) for s in sources]
            self.run_log.info(f"waiting for env_info on {env_infos}, then the records on step_record")
        self.create_timer(1.0, self._publish_diagnostics)

    @property
    def finished(self) -> bool:
        """Observe mode: ``observe_ticks`` ticks sampled (records mode runs until stopped)."""
        return self.observer is not None and self.observer.finished

    def _on_env_info(self, info: EnvInfo) -> None:
        if self.env_info is not None:
            if (info.observation_shape, info.observation_dtype) != (
                self.env_info.observation_shape,
                self.env_info.observation_dtype,
            ):
                raise ConfigError(f"record sources disagree on observations: {info} vs {self.env_info}")
            return
        self.env_info = info
        self.learner = FearLearner(
            self.common, self.config, info.observation_shape, info.observation_dtype, self.device
        )
        if self.config.command_fear:
            self._build_command_learner(info)
        run_dir = Path(self.options.output_dir)
        with self.restoring():
            self._restore(run_dir, info)
        self._publish_snapshot()  # the agent's replica (and shields) start equal to this model
        also = f" and F(s, u) ({self.command_learner.encoding.kind} commands)" if self.command_learner else ""
        self.run_log.info(
            f"env_info: observation {info.observation_shape} {info.observation_dtype}; learning F{also} from records "
            f"(k_r {self.config.fear_radius}, warm-up {self.config.fear_warmup_steps} steps), "
            f"output in {run_dir.resolve()}"
        )

    def _build_command_learner(self, info: EnvInfo) -> None:
        """F(s, u) next to F: vector states only; an observed robot's commands are twists."""
        if self.observer is not None and self.config.command_encoding != TWIST:
            raise ConfigError("observe mode learns F(s, u) of the robot's twists: set command_encoding: twist")
        state_size = command_state_size(info.observation_shape, info.observation_dtype)
        encoding = command_encoding_from_config(self.config, info.num_actions)
        self.command_learner = CommandFearLearner(self.common, self.config, state_size, encoding, self.device)
        self.command_pairing = CommandRecordPairing(self.command_learner)

    def _restore(self, run_dir: Path, info: EnvInfo) -> None:
        """The initial checkpoint, then (resuming) fear.pt, then the danger windows fear.pt does not hold yet.

        The danger log is opened last: opening cuts a torn tail off it (or, starting afresh, moves it
        aside), and a resume that fails on a checkpoint must leave the run's files as they were.
        """
        if self.options.initial_fear_checkpoint:
            path = Path(self.options.initial_fear_checkpoint)
            self._apply(path, load_checkpoint(path, FEAR_FORMAT))
        included = command_included = 0
        if self.resume_payload is not None:
            payload, self.resume_payload = self.resume_payload, None
            self._apply(run_dir / FEAR_CHECKPOINT, payload)
            self.steps = self.trained_steps = int(payload["step"])
            included = int(payload.get("danger_log_entries", 0))
            command_included = int(payload.get(COMMAND_FEAR_KEY, {}).get("danger_log_entries", 0))
        self.danger_log = DangerLog(run_dir / DANGER_LOG, info.observation_shape, info.observation_dtype)
        logged = self.danger_log.open(keep_existing=self.options.resume)
        if self.options.resume:
            self._replay(logged[included:])
        if self.command_learner is not None:
            width = (self.command_learner.model.input_size,)
            self.command_danger_log = DangerLog(run_dir / COMMAND_DANGER_LOG, width, "float32")
            command_logged = self.command_danger_log.open(keep_existing=self.options.resume)
            for rows in command_logged[command_included:] if self.options.resume else []:
                self.command_learner.buffers.restore_danger(rows)

    def _apply(self, path: Path, payload: dict) -> None:
        with restoring_from(path):
            self.learner.load_state_dict(payload["fear"])
            if self.command_learner is not None and COMMAND_FEAR_KEY in payload:
                self.command_learner.load_state_dict(payload[COMMAND_FEAR_KEY])
        if self.command_learner is not None and COMMAND_FEAR_KEY not in payload:
            self.get_logger().warning(f"{path} holds no F(s, u): it starts untrained")
        self.get_logger().info(f"loaded {path}: {len(self.learner.buffers.danger)} danger states")

    def _replay(self, replayed: list) -> None:
        """Put the logged danger windows that fear.pt lacks (caught after its last save) back into D_D."""
        for states in replayed:
            self.learner.buffers.restore_danger(states)
        if self.danger_log.torn_bytes:
            self.get_logger().warning(f"danger log: dropped a torn last entry ({self.danger_log.torn_bytes} bytes)")
        self.get_logger().info(
            f"resumed at step {self.steps}: {sum(len(s) for s in replayed)} danger states replayed from "
            f"{len(replayed)} logged catastrophes; D_D holds {len(self.learner.buffers.danger)}"
        )

    def _on_record(self, source: str, record: StepRecord) -> None:
        """Exact: label, score and train the record. Pipelined: label and score it, then a training turn."""
        self._take_record(source, record)
        if self.training_timer is not None and not self.taking_queued:
            self._training_turn()

    def _take_record(self, source: str, record: StepRecord) -> None:
        """Score and label one record; its fear update now (exact) or owed (pipelined)."""
        # The danger goes out first: labelling a catastrophe fsyncs its window to the danger log (0.2-2 ms here),
        # and the score does not depend on the labels.
        self._publish_danger(source, record)
        learner = self.learner
        if record.gap_before:
            learner.buffers.interrupt(source)
        terminated = record.event == StepEvent.TERMINATED
        truncated = record.event == StepEvent.TRUNCATED
        dangerous = learner.record(record.observation, record.catastrophe, terminated, truncated, source)
        if dangerous:
            self.unlogged_windows.append((self.danger_log, dangerous))
        if self.command_pairing is not None:
            dangerous_pairs = self.command_pairing.record(source, record)
            if dangerous_pairs:
                self.unlogged_windows.append((self.command_danger_log, dangerous_pairs))
        self.labelled[source] = record.index
        self.last_record_time = time.monotonic()
        if record.event == StepEvent.RESET:
            return
        self.steps += 1
        if self.training_timer is None:
            self._log_windows()
            self._train_step()  # exact: this record's update before the next record, as the trainer does
        else:
            self._owe_training_step()
        if is_due(self.steps, self.options.fear_checkpoint_interval):
            self.save()

    def _log_windows(self) -> None:
        """Make the danger windows labelled since the last call durable (fsynced to their danger logs).

        Called before any fear update, any checkpoint and, pipelined, once the queued records are scored: the
        record after a catastrophe (the env's reset, published at once) then gets its danger without waiting
        for the fsync (0.2-2 ms here). No update ever trains on a window that is not on disk.
        """
        for log, window in self.unlogged_windows:
            log.append(window)
        self.unlogged_windows.clear()

    def _train_step(self) -> None:
        """The next owed step's fear update (and F(s, u)'s); its snapshot when that step is a sync step."""
        self.trained_steps += 1
        step = self.trained_steps
        self.learner.train_step(step)
        if self.command_learner is not None:
            self.command_learner.train_step(step)
        if self.learner.updates:
            self.run_log.once("learning", self._learning_started)
        if is_due(step, self.common.fear_sync_interval):
            self._publish_snapshot()

    def _owe_training_step(self) -> None:
        """Pipelined: one more step to train, paid by a training turn."""
        owed = self.steps - self.trained_steps
        if owed > MAX_TRAINING_DEBT:
            self.skipped_updates += owed - MAX_TRAINING_DEBT
            self.trained_steps = self.steps - MAX_TRAINING_DEBT
            self.run_log.once(
                "training_debt",
                lambda: (
                    f"fear training is {MAX_TRAINING_DEBT} steps behind the records at step {self.steps}: "
                    "skipping the oldest owed updates (counted as skipped_fear_updates)"
                ),
                warning=True,
            )

    def _training_turn(self) -> None:
        """Take the records queued meanwhile, then train one owed step; the timer comes back while more are owed.

        With one record at a time (the env waits for the agent) the queue is empty and each record is trained
        on at once, in the trainer's order. In a burst (before learning starts the env outruns the training,
        or the process was descheduled) every queued record is scored first and the updates wait.
        """
        self.taking_queued = True
        try:
            for source in self.sources:
                source.take_queued()
        finally:
            self.taking_queued = False
        self._log_windows()
        if self.trained_steps < self.steps:
            self._train_step()
        if self.trained_steps < self.steps:
            self.training_timer.reset()
        else:
            self.training_timer.cancel()

    def _publish_danger(self, source: str, record: StepRecord) -> None:
        """F(s) of the record, plain and stamped (the record's own time, else when it arrived here).

        The plain score always goes out: its publication sequence number pairs it with the record's observation.
        The stamped one is built only while someone is subscribed. Its QoS keeps no history, so with nobody
        matched it would go nowhere, and building and sending it costs ~35 µs a record, three times the plain one.
        """
        score = float(self.learner.model.score_inputs(record.observation[None])[0])
        self.danger_publishers[source].publish(Float32(data=score))
        stamped = self.stamped_danger_publishers[source]
        if stamped.get_subscription_count():
            stamp_ns = record.stamp_ns or self.get_clock().now().nanoseconds
            stamped.publish(stamped_danger_to_msg(score, stamp_ns, source))

    def _publish_labelled(self) -> None:
        """Tell the agent how far labelling got (per source, only when it moved: cheap at any step rate)."""
        for source, index in self.labelled.items():
            if self.labelled_published.get(source) != index:
                self.labelled_publishers[source].publish(UInt64(data=index))
                self.labelled_published[source] = index

    def drained(self) -> bool:
        """Stopping: label what is still queued (records stopped coming) and acknowledge it at once."""
        self._publish_labelled()
        return time.monotonic() - self.last_record_time >= DRAIN_QUIET_S

    def _publish_snapshot(self) -> None:
        model = self.learner.model
        step = self.trained_steps  # the model as trained up to that step's update
        self.snapshot_publisher.publish(flat_parameters_to_msg(model.flat_parameters(), step, model.fingerprint))
        if self.command_learner is not None:
            command_model = self.command_learner.model
            self.command_snapshot_publisher.publish(
                flat_parameters_to_msg(command_model.flat_parameters(), step, command_model.fingerprint)
            )

    def _learning_started(self) -> str:
        buffers = self.learner.buffers
        return (
            f"learning started: fear update {self.learner.updates} at step {self.trained_steps} "
            f"(D_D {len(buffers.danger)}, D_S {len(buffers.safe)})"
        )

    def _progress(self) -> dict[str, object] | None:
        learner = self.learner
        if learner is None:
            return None
        loss = learner.last_loss
        return {
            "step": self.steps,
            "catastrophes": learner.buffers.counts.catastrophes,
            "D_D": len(learner.buffers.danger),
            "D_S": len(learner.buffers.safe),
            "fear updates": learner.updates,
            "loss": None if loss is None else f"{loss:.4g}",
            **self._command_progress(),
            **({"ticks": self.observer.ticks} if self.observer else {}),
        }

    def _command_progress(self) -> dict[str, object]:
        command = self.command_learner
        if command is None:
            return {}
        return {"F(s,u) D_D": len(command.buffers.danger), "F(s,u) updates": command.updates}

    def _publish_diagnostics(self) -> None:
        learner = self.learner
        values = {
            "steps": self.steps,
            "trained_steps": self.trained_steps,
            "skipped_fear_updates": self.skipped_updates,
            "lost_records": sum(source.assembler.stats.lost for source in self.sources),
            "duplicates": sum(source.assembler.stats.duplicates for source in self.sources),
            "rejected": self.rejections.total,
            **self.rejections.as_values(),
            **self.publisher_guard.as_values(),
        }
        if learner is not None:
            counts = learner.buffers.counts
            values.update(
                learning_values(learner),
                catastrophes=counts.catastrophes,
                unlabelled=counts.unlabelled,
                holdout_accuracy=learner.holdout_accuracy(),
            )
        if self.command_learner is not None:
            pairing = self.command_pairing.counts
            values.update(
                learning_values(self.command_learner, "command_"),
                command_pairs=pairing.pairs,
                command_unpaired=pairing.unpaired,
                command_bad=pairing.bad_commands,
            )
        if self.observer is not None:
            values.update({f"observe_{name}": value for name, value in self.observer.counts().items()})
        self.diagnostics.publish(values)

    def save(self) -> None:
        """Checkpoint the buffers and model (the danger buffer is the run's most valuable data)."""
        if self.learner is None:
            return
        self._log_windows()  # the checkpoint counts the danger log's entries: every labelled window is one
        document = experiment_to_dict(ExperimentConfig(common=self.common, fear=self.config))
        command_state = None
        if self.command_learner is not None:
            command_state = {
                **self.command_learner.state_dict(),
                "danger_log_entries": self.command_danger_log.entries,
            }
        save_fear_checkpoint(
            self.options.output_dir,
            self.steps,
            self.learner.state_dict(),
            document,
            self.danger_log.entries,
            command_fear_state=command_state,
        )

    def close(self) -> None:
        self.save()
        if self.learner is None:
            self.run_log.results("stopped before any env_info arrived", [])
            return
        self.danger_log.close()
        run_dir = Path(self.options.output_dir)
        files = [run_dir / FEAR_CHECKPOINT, run_dir / DANGER_LOG]
        also = ""
        if self.command_danger_log is not None:
            self.command_danger_log.close()
            files.append(run_dir / COMMAND_DANGER_LOG)
            also = f", F(s, u) D_D {len(self.command_learner.buffers.danger)}"
        ticks = f" after {self.observer.ticks} observed ticks" if self.observer else ""
        behind = self.steps - self.trained_steps
        if behind or self.skipped_updates:
            also += f"; fear updates {behind} steps behind at the end, {self.skipped_updates} skipped"
        self.run_log.results(
            f"stopped at step {self.steps}{ticks} with D_D {len(self.learner.buffers.danger)}{also}", files
        )


def learning_values(learner: BalancedLearner, prefix: str = "") -> dict[str, object]:
    """A learner's buffer sizes, update count and last loss, as fear_node's diagnostics name them."""
    return {
        f"{prefix}danger_size": len(learner.buffers.danger),
        f"{prefix}safe_size": len(learner.buffers.safe),
        f"{prefix}fear_updates": learner.updates,
        f"{prefix}fear_loss": learner.last_loss,
    }


def main(args: list[str] | None = None) -> int:
    return run_nodes([FearNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
