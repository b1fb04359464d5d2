"""F's updates on a second thread (``fear_update_thread``): the same learning, to the last bit, as in one call."""

import dataclasses
import threading
from pathlib import Path

import pytest
import torch

from fear_ros.config import ExperimentConfig, load_experiment
from fear_ros.core.checkpoint import AGENT_CHECKPOINT, AGENT_FORMAT, FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint
from fear_ros.core.trainer import Trainer
from fear_ros.core.update_thread import UpdateThread
from tests.configs import CONFIG_DIR, small_atari_config


def with_thread(config: ExperimentConfig, on: bool) -> ExperimentConfig:
    return dataclasses.replace(config, fear=dataclasses.replace(config.fear, fear_update_thread=on))


def run_both(config: ExperimentConfig, tmp_path: Path) -> tuple[Path, Path]:
    """The same config trained with F's updates in one call with Q's, and on the update thread."""
    runs = []
    for on in (False, True):
        out = tmp_path / ("thread" if on else "inline")
        Trainer(with_thread(config, on), out).run(progress=False)
        runs.append(out)
    return runs[0], runs[1]


def assert_equal_tensors(left, right, where: str = "") -> None:
    """Nested checkpoint contents equal, tensors bit for bit."""
    if isinstance(left, torch.Tensor):
        assert torch.equal(left, right), where
    elif isinstance(left, dict):
        assert left.keys() == right.keys(), where
        for key in left:
            assert_equal_tensors(left[key], right[key], f"{where}/{key}")
    elif isinstance(left, (list, tuple)):
        assert len(left) == len(right), where
        for index, (a, b) in enumerate(zip(left, right, strict=True)):
            assert_equal_tensors(a, b, f"{where}/{index}")
    else:
        assert left == right, where


def assert_same_learning(inline: Path, thread: Path) -> None:
    assert (inline / "metrics.csv").read_bytes() == (thread / "metrics.csv").read_bytes()
    fear = [load_checkpoint(run / FEAR_CHECKPOINT, FEAR_FORMAT) for run in (inline, thread)]
    agent = [load_checkpoint(run / AGENT_CHECKPOINT, AGENT_FORMAT) for run in (inline, thread)]
    assert fear[0].keys() == fear[1].keys()
    assert_equal_tensors(fear[0]["fear"], fear[1]["fear"], "fear")
    if "command_fear" in fear[0]:
        assert_equal_tensors(fear[0]["command_fear"], fear[1]["command_fear"], "command_fear")
    assert_equal_tensors(agent[0]["agent"]["q_network"], agent[1]["agent"]["q_network"], "q")
    assert_equal_tensors(agent[0]["fear_replica"], agent[1]["fear_replica"], "replica")


def test_cartpole_learns_bit_for_bit_the_same_with_the_update_thread(tmp_path):
    """F(s) and F(s, u) on the thread, 1,230 steps: the last F update (off a sync step) is in flight when the
    run ends (whether a save waits for it is pinned down by the checkpoint test below)."""
    config = load_experiment(CONFIG_DIR / "cartpole.yaml")
    config = dataclasses.replace(
        config,
        agent=dataclasses.replace(config.agent, total_steps=1230, learning_starts=200, checkpoint_interval=500),
        fear=dataclasses.replace(config.fear, command_fear=True, command_encoding="discrete"),
    )
    inline, thread = run_both(config, tmp_path)
    assert_same_learning(inline, thread)
    fear = load_checkpoint(thread / FEAR_CHECKPOINT, FEAR_FORMAT)
    assert fear["fear"]["updates"] > 1000 and fear["command_fear"]["updates"] > 1000  # from the first catastrophe on


@pytest.mark.slow
def test_atari_learns_bit_for_bit_the_same_with_the_update_thread(tmp_path):
    """The configuration the thread is for: the Nature CNN, F every 4 steps, RMSProp for Q."""
    config = load_experiment(small_atari_config(tmp_path, "freeway", 230))
    assert config.fear.fear_update_thread  # the shipped Atari configs turn it on
    inline, thread = run_both(config, tmp_path)
    assert_same_learning(inline, thread)
    assert load_checkpoint(thread / FEAR_CHECKPOINT, FEAR_FORMAT)["fear"]["updates"] >= 20


def test_updates_run_on_the_worker_in_order_after_the_score_that_needs_them_first(tmp_path):
    worker = UpdateThread(torch_threads=1)
    seen: list[tuple[str, str]] = []
    release = threading.Event()

    def updates(name: str, hold: bool = False):
        def make():
            if hold:
                release.wait(5.0)
            seen.append((name, threading.current_thread().name))
            return []

        return make

    class Replica:
        def score(self, states):
            seen.append(("score", threading.current_thread().name))
            return states * 2

    worker.start(updates("first", hold=True))
    assert seen == []  # queued: it goes with the next score, or a flush
    scores = worker.score(Replica(), torch.ones(3))
    assert torch.equal(scores(), torch.full((3,), 2.0))  # the score does not wait for the (held) update
    # start() waits for the update in flight: release it from another thread; the second runs after it.
    threading.Timer(0.05, release.set).start()
    worker.start(updates("second"))
    worker.flush()
    worker.wait()
    assert [name for name, _ in seen] == ["score", "first", "second"]
    assert all(thread.startswith("fear-update") for _, thread in seen)

    def broken():
        raise RuntimeError("NaN in F's loss")

    worker.start(broken)
    with pytest.raises(RuntimeError, match="NaN in F's loss"):
        worker.wait()
    worker.wait()  # the error is raised once
    worker.close()
    worker.start(updates("late"))
    with pytest.raises(RuntimeError):  # no worker after close
        worker.flush()


def test_a_checkpoint_waits_for_the_update_in_flight(tmp_path, monkeypatch):
    """Saving while F's update is on the thread writes F after that update, never before it."""
    import fear_ros.core.trainer as trainer_module
    from fear_ros.core.fear import FearLearner

    config = load_experiment(CONFIG_DIR / "cartpole.yaml")
    config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, learning_starts=10))
    trainer = Trainer(with_thread(config, True), tmp_path)
    events: list[str] = []
    saving = threading.Event()
    update_on, save_fear_checkpoint = FearLearner.update_on, trainer_module.save_fear_checkpoint

    def held_update_on(self, batch):
        saving.wait(2.0)  # held until a save starts writing, or 2 s (when the save waits, as it must)
        events.append("update")
        return update_on(self, batch)

    def save_and_note(*args, **kwargs):
        events.append("save")
        saving.set()
        return save_fear_checkpoint(*args, **kwargs)

    monkeypatch.setattr(FearLearner, "update_on", held_update_on)
    monkeypatch.setattr(trainer_module, "save_fear_checkpoint", save_and_note)
    observation = trainer.start_episodes()
    while trainer.learners.fear.updates == 0:
        observation = trainer.advance(observation)
    trainer.learners.save()
    trainer.learners.close()
    assert events == ["update", "save"]


def test_the_vector_trainer_learns_the_same_with_the_update_thread(tmp_path):
    """Atari's GPU mode runs the vector trainer with the Atari configs, so with the thread on; CartPole, 3 envs."""
    from fear_ros.core.vector_trainer import VectorTrainer

    config = load_experiment(CONFIG_DIR / "cartpole.yaml")
    config = dataclasses.replace(
        config, agent=dataclasses.replace(config.agent, total_steps=900, learning_starts=150, checkpoint_interval=0)
    )
    runs = []
    for on in (False, True):
        out = tmp_path / ("thread" if on else "inline")
        summary = VectorTrainer(with_thread(config, on), out, num_envs=3).run(progress=False)
        assert summary["fear_updates"] > 500
        runs.append(out)
    assert_same_learning(*runs)
