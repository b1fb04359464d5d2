"""Reference trainer CLI: ``python -m fear_ros.train --config config/<exp>.yaml --out DIR``."""

from __future__ import annotations

import argparse
import json
import sys

from fear_ros.config import ConfigError, load_experiment, with_overrides
from fear_ros.core.checkpoint import CheckpointError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m fear_ros.train", description=__doc__)
    parser.add_argument("--config", required=True, help="experiment parameter file, e.g. config/cartpole.yaml")
    parser.add_argument("--fear-factor", type=float, help="override lambda; 0 is the DQN baseline")
    parser.add_argument("--steps", type=int, help="override total_steps")
    parser.add_argument("--seed", type=int, help="override the experiment seed")
    parser.add_argument("--out", help="output directory (default: the config's output_dir)")
    parser.add_argument("--resume", metavar="DIR", help="continue from agent.pt / fear.pt in DIR")
    parser.add_argument("--no-progress", action="store_true", help="no live progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods
    from fear_ros.core.trainer import Trainer  # torch import after argument errors are reported

    skip_dynamo_in_optimizer_methods()

    try:
        config = with_overrides(load_experiment(args.config), args.steps, args.fear_factor, args.seed, args.out)
        trainer = Trainer(config, config.agent.output_dir)
        if args.resume:
            trainer.resume(args.resume)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    summary = trainer.run(progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    out = trainer.output_dir
    print(f"results: {out / 'summary.json'}, {out / 'metrics.csv'}; plot: {out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
