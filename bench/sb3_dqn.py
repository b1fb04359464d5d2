"""The throughput peer: Stable-Baselines3's DQN on CartPole-v0, timed the way fear_ros times itself.

Standalone on purpose (imports only gymnasium, torch and stable_baselines3, never fear_ros), so it can
run in a separate benchmark virtual environment (``bench/requirements.txt``)::

    /tmp/benchvenv/bin/python bench/sb3_dqn.py --steps 5000 --out summary.json

Settings mirror ``config/cartpole.yaml`` without the fear model: MLP [128], Adam, batch 32, one
gradient step per env step (train_freq 1, gradient_steps 1), the same learning starts, target sync,
replay size, epsilon schedule and gradient clip. ``steps_per_second_after_learning_starts`` counts
env steps from the first step at which ``num_timesteps >= learning_starts`` to the end, as
``fear_ros.core.metrics.StepTimer`` does; ``cpu_ms_per_step_after_learning_starts`` is this process's CPU
time over the same steps.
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
    out: str = "sb3_summary.json"


def parse_args(argv: list[str] | None = None) -> Args:
    """Every :class:`Args` field as a ``--flag`` with the same default."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name, default in asdict(Args()).items():
        parser.add_argument("--" + name.replace("_", "-"), type=type(default), default=default)
    return Args(**vars(parser.parse_args(argv)))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        import gymnasium as gym
        import stable_baselines3
        import torch
        from stable_baselines3 import DQN
        from stable_baselines3.common.callbacks import BaseCallback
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

    env = gym.make(args.env_id)
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=args.learning_rate,
        buffer_size=args.replay_capacity,
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        gamma=args.gamma,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=args.target_update_interval,
        exploration_fraction=min(1.0, args.epsilon_decay_steps / args.steps),
        exploration_initial_eps=1.0,
        exploration_final_eps=args.epsilon_end,
        max_grad_norm=args.max_grad_norm,
        policy_kwargs={"net_arch": [args.hidden]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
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
