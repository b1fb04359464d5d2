"""``fear-ros``: the command-line entry point.

``launch`` runs the pipeline (``--record DIR`` bags it), ``train`` the in-process trainer,
``record`` a standalone recorder, ``replay`` evaluates a fear model on a bag (offline, or through
bag_env_node and fear_node), ``fear-from-bag`` teaches the fear model from recorded catastrophes,
``bag-recover`` rebuilds a bag whose recording was cut short, ``shield-threshold`` calibrates a danger
model on held-out windows and picks the shield's threshold for a target recall.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fear_ros.config import ConfigError

if TYPE_CHECKING:
    from fear_ros.run_plan import RunRequest


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fear-ros", description="Intrinsic Fear as a ROS 2 safety layer.")
    commands = parser.add_subparsers(dest="command", required=True)
    launch = commands.add_parser("launch", help="start env_node, fear_node and agent_node and run to completion")
    launch.add_argument(
        "config", nargs="?", help="experiment parameter file, e.g. config/adventure_seeker.yaml (not with --resume)"
    )
    launch.add_argument("--steps", type=int, help="override total_steps")
    launch.add_argument(
        "--out",
        help="output directory (default: the config's output_dir, numbered _2, _3, ... when it holds a run); "
        "a folder holding a run is refused unless --resume or --overwrite",
    )
    launch.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the interrupted run in DIR (fear_node and agent_node load their checkpoints; "
        "the experiment is DIR/experiment.yaml unless a config is given)",
    )
    launch.add_argument("--overwrite", action="store_true", help="start a new run in an --out that holds one")
    launch.add_argument("--namespace", default="", help="namespace of the whole pipeline, e.g. robot1")
    launch.add_argument("--fear-factor", type=float, help="override lambda; 0 is the DQN baseline")
    launch.add_argument("--seed", type=int, help="override the experiment seed")
    launch.add_argument("--composed", action="store_true", help="all nodes in one process, one executor")
    launch.add_argument("--step-log", action="store_true", help="env_node logs every record to env_steps.jsonl")
    launch.add_argument("--no-progress", action="store_true", help="no live progress bar")
    launch.add_argument("--record", metavar="DIR", help="also run recorder_node, writing the run to the bag DIR")
    launch.add_argument(
        "--robots",
        type=int,
        default=1,
        metavar="N",
        help="N robots in namespaces robot1..robotN: lockstep env nodes feeding one fear node and one learner, "
        "or with an observe config (config/robot_sim_fleet.yaml) N robots, controllers and shields, one fear node",
    )
    launch.add_argument(
        "--plan-only",
        action="store_true",
        help="write the run's parameter files and print the ros2 run command of each node; start nothing",
    )
    launch.add_argument(
        "--respawn",
        type=int,
        nargs="?",
        const=10,
        default=0,
        metavar="N",
        help="restart a crashed node up to N times (default 10); fear_node and agent_node resume from checkpoints",
    )
    commands.add_parser(
        "train", help="the in-process reference trainer (same as python -m fear_ros.train)", add_help=False
    )

    record = commands.add_parser("record", help="record topics to a rosbag2 bag until Ctrl-C or SIGTERM")
    record.add_argument("bag", help="bag directory to create (must not exist)")
    record.add_argument("--topics", nargs="+", help="topics to record (default: everything the pipeline publishes)")
    record.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="storage format")
    record.add_argument("--split-size", type=float, default=0.0, metavar="MB", help="new storage file every MB")
    record.add_argument("--split-duration", type=float, default=0.0, metavar="S", help="new storage file every S s")

    replay = commands.add_parser("replay", help="evaluate a fear model on a bag: danger over time, catastrophes marked")
    replay.add_argument("bag", help="bag directory")
    replay.add_argument("--fear-checkpoint", help="fear.pt to evaluate (required offline)")
    replay.add_argument("-o", "--out", default="runs/replay", help="output directory (danger.csv, danger.png)")
    pacing = replay.add_mutually_exclusive_group()
    pacing.add_argument("--lockstep", action="store_true", help="replay through bag_env_node and fear_node, paced")
    pacing.add_argument("--realtime", action="store_true", help="replay through the nodes at the recorded timing")
    replay.add_argument("--rate", type=float, default=1.0, help="realtime: speed relative to the recording")
    replay.add_argument("--learn", action="store_true", help="nodes: fear_node keeps training while it replays")
    replay.add_argument("--config", help="parameter file (fear settings, bag_input) when there is no checkpoint")
    _add_bag_input_options(replay)

    offline = commands.add_parser("fear-from-bag", help="train the fear model from recorded catastrophes")
    offline.add_argument("bags", nargs="+", help="bag directories")
    offline.add_argument("--config", required=True, help="experiment parameter file (fear settings, bag_input)")
    offline.add_argument("-o", "--out", required=True, help="output directory (fear.pt, report.json, reliability.png)")
    offline.add_argument("--updates", type=int, default=5000, help="fear-model updates (balanced batches)")
    offline.add_argument("--holdout", type=float, default=0.2, help="share of whole episodes held out")
    offline.add_argument("--seed", type=int, help="override the experiment seed (split, network, sampling)")
    _add_bag_input_options(offline)

    threshold = commands.add_parser(
        "shield-threshold",
        help="calibrate F(s, u) (or F(s)) on held-out danger windows; pick the shield threshold for a recall",
    )
    threshold.add_argument("--fear", metavar="FEAR_PT", help="fear.pt to calibrate (its held-out buffers, or --bag)")
    threshold.add_argument("--bag", nargs="+", metavar="BAG", help="bags whose labelled windows calibrate --fear; "
                           "without --fear, F is first learnt from them (fear-from-bag, needs --config)")  # fmt: skip
    threshold.add_argument("--config", help="parameter file (fear settings, bag_input) for --bag")
    threshold.add_argument("--recall", type=float, default=0.95, help="target recall of held-out danger windows")
    threshold.add_argument(
        "--model", choices=("auto", "command", "state"), default="auto",
        help="calibrate F(s, u) ('command', what auto picks when fear.pt holds it) or F(s) ('state')",
    )  # fmt: skip
    threshold.add_argument("--bins", type=int, default=10, help="reliability-diagram bins")
    threshold.add_argument("--plot", metavar="PNG", help="write the reliability diagram here")
    threshold.add_argument("--json", metavar="PATH", help="write the whole report as JSON here")
    threshold.add_argument("-o", "--out", help="--bag without --fear: where the learnt fear.pt goes")
    threshold.add_argument("--updates", type=int, default=5000, help="--bag without --fear: fear-model updates")
    _add_bag_input_options(threshold)

    recover = commands.add_parser("bag-recover", help="rebuild a bag whose recording was cut short (e.g. SIGKILL)")
    recover.add_argument("bag", help="bag directory; its original files are kept in BAG/before_recovery/")
    return parser


def _add_bag_input_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("bag topics (override the config's bag_input section)")
    group.add_argument("--observation-topic")
    group.add_argument("--observation-options", help="JSON adapter options, e.g. '{\"num_beams\": 24}'")
    group.add_argument("--catastrophe-topic")
    group.add_argument("--episode-topic", help="'' when the bag has none")
    group.add_argument("--reward-topic")
    group.add_argument("--command-topic", help="executed commands (Twist, TwistStamped, Int32): F(s, u) is learnt")
    group.add_argument("--pairing", choices=("auto", "sequence", "order", "timestamp"))
    group.add_argument("--flag-mode", choices=("rising", "every"))
    group.add_argument("--max-gap", type=float, dest="max_gap_s", help="timestamp pairing: truncate at longer gaps")


def _bag_input(args: argparse.Namespace) -> Any:
    from fear_ros.config import load_bag_input

    names = (
        "observation_topic",
        "observation_options",
        "catastrophe_topic",
        "episode_topic",
        "reward_topic",
        "command_topic",
    )
    overrides = {name: getattr(args, name) for name in (*names, "pairing", "flag_mode", "max_gap_s")}
    return load_bag_input(args.config, overrides)


def _launch(args: argparse.Namespace) -> int:
    from fear_ros.launcher import Interrupted, launch
    from fear_ros.run_plan import RunRequest

    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise ConfigError("--resume DIR is the run's folder: leave out --out")
    request = RunRequest(
        config_path=args.config,
        output_dir=args.resume or args.out,
        steps=args.steps,
        fear_factor=args.fear_factor,
        seed=args.seed,
        composed=args.composed,
        step_log=args.step_log,
        record=args.record,
        robots=args.robots,
        respawn=args.respawn,
        resume=bool(args.resume),
        overwrite=args.overwrite,
        namespace=args.namespace,
    )
    if args.plan_only:
        return _print_plan(request)
    try:
        summary = launch(request, progress=not args.no_progress)
    except Interrupted as stop:
        print(f"[fear_ros] {stop}: the run is incomplete", file=sys.stderr)
        if stop.summary is not None:
            _print_results(stop.summary)
            print(f"continue it with: fear-ros launch --resume {stop.summary['output_dir']}", file=sys.stderr)
        return stop.exit_code
    print(json.dumps(summary, indent=2))
    _print_results(summary)
    return 0


def _print_plan(request: RunRequest) -> int:
    """The run's parameter files written, and one ``ros2 run`` line per node: the run, started by hand."""
    from fear_ros.run_plan import PACKAGE, plan_run

    if request.composed or request.respawn:
        raise ConfigError("--plan-only prints the nodes' ros2 run commands: not with --composed or --respawn")
    plan = plan_run(dataclasses.replace(request, source="ros2 run"))
    plan.write()
    for note in plan.notes:
        print(f"[fear_ros] {note}", file=sys.stderr)
    for spec in plan.nodes:
        print(shlex.join(["ros2", "run", PACKAGE, spec.executable, *spec.ros_args()]))
    print(f"# {plan.final_node} ends the run; results in {plan.output_dir}", file=sys.stderr)
    return 0


def _print_results(summary: dict[str, Any]) -> None:
    out = summary["output_dir"]
    if summary.get("mode") == "observe":  # no agent: what fear_node learnt
        print(f"results: {out}/summary.json, {summary['fear_checkpoint']}")
        return
    print(f"results: {out}/summary.json, {out}/metrics.csv; plot: {out}/curves.png")
    if summary.get("bag"):
        print(f"bag: {summary['bag']}")


def _record(args: argparse.Namespace) -> int:
    from fear_ros.nodes.recorder_node import main as recorder_main

    parameters = [f"bag_path:={Path(args.bag).resolve()}", f"storage:={args.storage}"]
    parameters += [f"split_size_mb:={float(args.split_size)}", f"split_duration_s:={float(args.split_duration)}"]
    if args.topics:
        parameters.append(f"topics:=[{','.join(args.topics)}]")
    ros_args = ["fear_ros_record", "--ros-args"]
    for parameter in parameters:
        ros_args += ["-p", parameter]
    return recorder_main(ros_args)


def _fear_from_bag(args: argparse.Namespace) -> int:
    from fear_ros.bag.offline import load_config, train_fear_from_bags

    config = load_config(args.config)
    if args.seed is not None:
        config = dataclasses.replace(config, common=dataclasses.replace(config.common, seed=args.seed))
    report = train_fear_from_bags(args.bags, config, args.out, _bag_input(args), args.updates, args.holdout)
    held = report["held_out"] or {}
    summary = {key: held.get(key) for key in ("roc_auc", "accuracy", "balanced_accuracy")}
    summary["expected_calibration_error"] = (held.get("calibration") or {}).get("expected_calibration_error")
    printed = {"episodes": report["episodes"], "buffers": report["buffers"], "held_out": summary}
    command = report.get("command_fear") or {}
    if command.get("held_out"):
        printed["command_fear"] = {"buffers": command["buffers"], "held_out_roc_auc": command["held_out"]["roc_auc"]}
    elif command.get("skipped"):
        printed["command_fear"] = {"skipped": command["skipped"]}
    print(json.dumps(printed, indent=2))
    print(f"checkpoint: {report['checkpoint']} (fear_node: -p initial_fear_checkpoint:={report['checkpoint']})")
    print(f"report: {Path(args.out) / 'report.json'}")
    return 0


def _shield_threshold(args: argparse.Namespace) -> int:
    import tempfile

    from fear_ros.bag.threshold import threshold_from_bags, threshold_from_checkpoint

    if not 0.0 < args.recall <= 1.0:
        raise ConfigError(f"--recall is in (0, 1], got {args.recall}")
    if args.fear and not args.bag:
        report = threshold_from_checkpoint(args.fear, args.recall, args.model, args.bins)
    elif args.fear:
        report = threshold_from_bags(args.bag, args.fear, args.recall, _bag_input(args), args.model, args.bins)
    elif args.bag:
        from fear_ros.bag.offline import load_config, train_fear_from_bags

        if not args.config:
            raise ConfigError("--bag without --fear learns F from the bags first: give --config (fear settings)")
        out = Path(args.out or tempfile.mkdtemp(prefix="fear_ros_threshold_"))
        train_fear_from_bags(args.bag, load_config(args.config), out, _bag_input(args), args.updates)
        print(f"learnt from the bags: {out / 'fear.pt'} (calibrated on its held-out episodes)")
        report = threshold_from_checkpoint(out / "fear.pt", args.recall, args.model, args.bins)
    else:
        raise ConfigError("give --fear FEAR_PT, --bag BAG ... (with --config), or both")
    for line in describe_threshold(report):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    if args.plot:
        from fear_ros.bag.plots import plot_calibration

        print(f"reliability diagram: {plot_calibration(report, args.plot)}")
    return 0


def describe_threshold(report: dict[str, Any]) -> list[str]:
    """The lines ``fear-ros shield-threshold`` prints."""
    base_rate = report["base_rate"]
    base = f", base rate {base_rate:.4f}" if base_rate is not None else ""
    ece = report["raw"]["expected_calibration_error"]
    corrected = report["prior_corrected"]
    lines = [
        f"model: {report['model']}; held-out windows: {report['danger']} danger, {report['safe']} safe{base}",
        f"threshold: {report['threshold']:.4f} (the shield's on_threshold: it intervenes above it)",
        f"recall: {report['recall']:.4f} of held-out danger windows (target {report['target_recall']})",
        f"false-alarm rate: {report['false_alarm_rate']:.4f} of held-out safe windows",
        f"ECE: {ece:.4f} raw"
        + (f", {corrected['expected_calibration_error']:.4f} after prior correction" if corrected else "")
        + f"; {report['balanced']['expected_calibration_error']:.4f} at the 50/50 training prior",
    ]
    if report["threshold_prior_corrected"] is not None:
        lines.append(f"the same threshold on the prior-corrected scale: {report['threshold_prior_corrected']:.4f}")
    return lines


def _bag_recover(args: argparse.Namespace) -> int:
    from fear_ros.bag.recovery import describe, recover_bag

    print("\n".join(describe(recover_bag(args.bag))))
    return 0


def _replay(args: argparse.Namespace) -> int:
    bag_input = _bag_input(args)
    if not (args.lockstep or args.realtime):
        from fear_ros.bag.replay import score_bag

        if not args.fear_checkpoint:
            raise ConfigError("offline replay needs --fear-checkpoint (or use --lockstep/--realtime with fear_node)")
        result = score_bag(args.bag, args.fear_checkpoint, args.out, bag_input)
    else:
        from fear_ros.nodes.bag_env_node import replay_with_fear_node

        result = replay_with_fear_node(
            args.bag,
            args.out,
            bag_input,
            mode="lockstep" if args.lockstep else "realtime",
            rate=args.rate,
            fear_checkpoint=args.fear_checkpoint,
            config_path=args.config,
            learn=args.learn,
        )
    print(json.dumps(result, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["train"]:
        from fear_ros.train import main as train_main

        return train_main(argv[1:])
    args = build_parser().parse_args(argv)
    handlers = {
        "launch": _launch,
        "record": _record,
        "replay": _replay,
        "fear-from-bag": _fear_from_bag,
        "bag-recover": _bag_recover,
        "shield-threshold": _shield_threshold,
    }
    try:
        return handlers[args.command](args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (RuntimeError, FileNotFoundError) as err:  # a node failed; BagError, CheckpointError are RuntimeErrors
        print(f"error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
