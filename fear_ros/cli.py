"""``fear-ros``: the command-line entry point (launch the pipeline, or train in-process)."""

from __future__ import annotations

import argparse
import json
import sys

from fear_ros.config import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fear-ros", description="Intrinsic Fear as a ROS 2 safety layer.")
    commands = parser.add_subparsers(dest="command", required=True)
    launch = commands.add_parser("launch", help="start env_node, fear_node and agent_node and run to completion")
    launch.add_argument("config", help="experiment parameter file, e.g. config/adventure_seeker.yaml")
    launch.add_argument("--steps", type=int, help="override total_steps")
    launch.add_argument("--out", help="output directory (default: the config's output_dir)")
    launch.add_argument("--fear-factor", type=float, help="override lambda; 0 is the DQN baseline")
    launch.add_argument("--seed", type=int, help="override the experiment seed")
    launch.add_argument("--composed", action="store_true", help="all nodes in one process, one executor")
    launch.add_argument("--step-log", action="store_true", help="env_node logs every record to env_steps.jsonl")
    launch.add_argument("--no-progress", action="store_true", help="no live progress bar")
    commands.add_parser(
        "train", help="the in-process reference trainer (same as python -m fear_ros.train)", add_help=False
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["train"]:
        from fear_ros.train import main as train_main

        return train_main(argv[1:])
    args = build_parser().parse_args(argv)
    from fear_ros.launcher import LaunchRequest, launch

    request = LaunchRequest(
        args.config,
        args.out,
        args.steps,
        args.fear_factor,
        args.seed,
        args.composed,
        not args.no_progress,
        args.step_log,
    )
    try:
        summary = launch(request)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2))
    out = summary["output_dir"]
    print(f"results: {out}/summary.json, {out}/metrics.csv; plot: {out}/curves.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
