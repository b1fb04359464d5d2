"""The throughput peer: Stable-Baselines3's DQN on CartPole-v0 or an Atari game, timed the way fear_ros times itself.

Standalone on purpose (imports only gymnasium, torch and stable_baselines3, never fear_ros), so it can
run in a separate benchmark virtual environment (``bench/requirements.txt``)::

    /tmp/benchvenv/bin/python bench/sb3_dqn.py --steps 5000 --out summary.json

Settings mirror ``config/cartpole.yaml`` without the fear model: MLP [128], Adam, batch 32, one
gradient step per env step (train_freq 1, gradient_steps 1), the same learning starts, target sync,
replay size, epsilon schedule and gradient clip. ``steps_per_second_after_learning_starts`` counts
env steps from the first step at which ``num_timesteps >= learning_starts`` to the end, as
``fear_ros.core.metrics.StepTimer`` does; ``cpu_ms_per_step_after_learning_starts`` is this process's CPU
time over the same steps.

``--preprocessing atari`` (``bench/atari_throughput.py``) builds the chain of ``fear_ros/envs/atari.py`` from
gymnasium's own wrappers (ALE with ``frameskip=1`` -> ``AtariPreprocessing``: no-op starts, frame skip 4
with max-pooling, 84x84 grey -> ``FrameStackObservation(4)``), so SB3's ``CnnPolicy`` sees the same uint8
``(4, 84, 84)`` stacks as fear_ros's Nature CNN (SB3's NatureCNN with no extra layers: the same net);
``--train-freq 4 --optimizer rmsprop`` then match ``config/seaquest.yaml``.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass
class Args:
    """Command-line settings (defaults: config/cartpole.yaml's agent section)."""

    steps: int = 5000
    env_id: str = "CartPole-v0"
    seed: int = 0
    hidden: int = 128
    batch_size: int = 32
    learning_rate: float = 1e-3
    gamma: float = 0.99
    replay_capacity: int = 100_000
    learning_starts: int = 1000
    target_update_interval: int = 500
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 5000
    max_grad_norm: float = 10.0
    torch_threads: int = 1
    #: "none": ``gym.make(env_id)`` as is; "atari": fear_ros's Atari chain (see the module docstring).
    preprocessing: str = "none"
    noop_max: int = 30
    repeat_action_probability: float = 0.25
    #: Env steps between gradient steps (one gradient step each time).
    train_freq: int = 1
    #: "adam" (SB3's default) or "rmsprop" with fear_ros's Atari settings (alpha 0.95, eps 0.01).
    optimizer: str = "adam"
    out: str = "sb3_summary.json"


#: The fields that take one of a few words.
CHOICES = {"preprocessing": ("none", "atari"), "optimizer": ("adam", "rmsprop")}


def parse_args(argv: list[str] | None = None) -> Args:
    """Every :class:`Args` field as a ``--flag`` with the same default."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name, default in asdict(Args()).items():
        parser.add_argument(
            "--" + name.replace("_", "-"), type=type(default), default=default, choices=CHOICES.get(name)
        )
    return Args(**vars(parser.parse_args(argv)))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        import gymnasium as gym
        import stable_baselines3
        import torch
        from stable_baselines3 import DQN
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import configure
    except ImportError as err:
        print(f"stable-baselines3 is not importable here ({err}); install bench/requirements.txt", file=sys.stderr)
        return 3

    torch.set_num_threads(args.torch_threads)

    class Timing(BaseCallback):
        """Wall clock at learning starts and at the end, plus the catastrophe count (early terminations)."""

        def __init__(self) -> None:
            super().__init__()
            self.learning_step: int | None = None
            self.learning_time = 0.0
            self.learning_cpu = 0.0
            self.episodes = 0
            self.catastrophes = 0

        def _on_step(self) -> bool:
            if self.learning_step is None and self.num_timesteps >= args.learning_starts:
                self.learning_step, self.learning_time = self.num_timesteps, time.perf_counter()
                self.learning_cpu = time.process_time()
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    self.episodes += 1
                    self.catastrophes += int(not info.get("TimeLimit.truncated", False))
            return True

    if args.preprocessing == "atari":
        import ale_py
        from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

        gym.register_envs(ale_py)
        env = gym.make(args.env_id, frameskip=1, repeat_action_probability=args.repeat_action_probability)
        env = FrameStackObservation(AtariPreprocessing(env, noop_max=args.noop_max, frame_skip=4, screen_size=84), 4)
        # SB3's CnnPolicy default for DQN: NatureCNN (its 512-unit layer included) straight into the Q head.
        policy, policy_kwargs = "CnnPolicy", {}
    else:
        env = gym.make(args.env_id)
        policy, policy_kwargs = "MlpPolicy", {"net_arch": [args.hidden]}
    if args.optimizer == "rmsprop":
        policy_kwargs.update(optimizer_class=torch.optim.RMSprop, optimizer_kwargs={"alpha": 0.95, "eps": 0.01})
    model = DQN(
        policy,
        env,
        learning_rate=args.learning_rate,
        buffer_size=args.replay_capacity,
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        gamma=args.gamma,
        train_freq=args.train_freq,
        gradient_steps=1,
        target_update_interval=args.target_update_interval,
        exploration_fraction=min(1.0, args.epsilon_decay_steps / args.steps),
        exploration_initial_eps=1.0,
        exploration_final_eps=args.epsilon_end,
        max_grad_norm=args.max_grad_norm,
        policy_kwargs=policy_kwargs,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    # SB3's default logger leaves an empty SB3-<date> folder in the system's temp dir per run; this one logs nothing.
    model.set_logger(configure(str(Path(args.out).parent), []))
    timing = Timing()
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=timing, progress_bar=False)
    end, end_cpu = time.perf_counter(), time.process_time()
    after = cpu_ms = None
    if timing.learning_step is not None and args.steps > timing.learning_step:
        after = (args.steps - timing.learning_step) / max(end - timing.learning_time, 1e-9)
        cpu_ms = 1000 * (end_cpu - timing.learning_cpu) / (args.steps - timing.learning_step)
    summary = {
        "source": "stable-baselines3",
        "sb3_version": stable_baselines3.__version__,
        "torch": torch.__version__,
        "steps": args.steps,
        "episodes": timing.episodes,
        "catastrophes": timing.catastrophes,
        "steps_per_second": args.steps / (end - start),
        "steps_per_second_after_learning_starts": after,
        "cpu_ms_per_step_after_learning_starts": cpu_ms,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "settings": asdict(args),
    }
    Path(args.out).write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
