"""Where a CartPole step's CPU goes: the same functions timed in the trainer and in the composed pipeline.

Issue 14 asks the composed pipeline (env_node, fear_node and agent_node on one executor) for 0.9x the
in-process trainer's steps/s. Both make the same learning per env step (one Q update, one fear update),
so the question is what else a composed step pays. Each function below is wrapped to count its calls and
their CPU time (``time.thread_time``: every one runs on the main thread) in three modes:

``in-process``             ``python -m fear_ros.train``'s trainer;
``in-process+publishes``   the same trainer, also publishing ``--publishes`` std_msgs/Int32 messages per env
                           step on an rclpy node nobody subscribes to, and no executor: what running the ROS
                           publish path beside the learning costs the learning;
``composed``               ``fear-ros launch --composed``.

Each (mode, round) is its own child process, the modes interleaved round by round (``--repeats``); the table
has the medians over rounds of calls per env step and CPU µs per call, and steps/s after learning starts.
The wrapper adds ~0.5 µs to every call it times, alike in every mode. A call with nothing to do (the Q update
before learning starts returns None) is not counted, so µs per call is per update made.

Usage::

    python bench/step_costs.py                 # 8,000 steps, 3 rounds
    python bench/step_costs.py --quick         # 400 steps, learning starts 150, 1 round

Writes ``results.json`` and ``step_costs.md`` into ``--out`` (default ``bench/results/step_costs``).
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import _common  # bench/ is sys.path[0] when this file runs as a script

_common.use_checkout()

MODES = ("in-process", "in-process+publishes", "composed")
COSTS_FILE = "costs.json"


class Timed(NamedTuple):
    """A function to time. Module functions are patched where they are called from (a name imported there)."""

    module: str
    owner: str | None  # the class, or None for a module function
    attribute: str
    label: str
    #: The function returns None after doing its work. For the others a None result means there was nothing to do
    #: (the Q update before learning starts): such calls are not counted, so µs per call is per update made.
    returns_none: bool = False


#: Leaves only, so that no time is counted twice.
TIMED = (
    Timed("fear_ros.core.dqn", "DQNAgent", "pending_update", "Q update: batch, targets, loss and gradients"),
    Timed("fear_ros.core.fear", "BalancedLearner", "pending_batch", "F update: danger and safe batch"),
    Timed("fear_ros.core.fear", "FearModel", "pending_update", "F update: loss and gradients"),
    Timed("fear_ros.core.gradient_step", None, "clip_gradients", "gradient clip (torch)", returns_none=True),
    Timed("fear_ros.core.gradient_step", None, "step_optimizers", "fused Adam step (torch)", returns_none=True),
    Timed("fear_ros.core.dqn", "DQNAgent", "act", "act on one state"),
    Timed("fear_ros.core.fear", "FearModel", "score_inputs", "F of one record / of a batch's s'"),
    Timed("rclpy.publisher", "Publisher", "publish", "rclpy publish", returns_none=True),
    Timed("fear_ros.nodes.record_publisher", None, "record_to_msg", "step_record encode"),
    Timed("fear_ros.nodes.record_subscriber", None, "msg_to_record", "step_record decode"),
)
#: Per mode, the modules it never imports: their functions are not timed there (importing them would change the
#: process being measured).
NOT_IMPORTED = {
    "in-process": ("rclpy.", "fear_ros.nodes."),
    "in-process+publishes": ("fear_ros.nodes.",),
    "composed": (),
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=_common.CONFIG_DIR / "cartpole.yaml")
    parser.add_argument("--steps", type=int, default=None, help="env steps per run (default 8000; 400 with --quick)")
    parser.add_argument("--learning-starts", type=int, default=None, help="default: the config's; 150 with --quick")
    parser.add_argument("--repeats", type=int, default=None, help="rounds (default 3; 1 with --quick)")
    parser.add_argument("--publishes", type=int, default=7, help="messages per step in in-process+publishes")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--out", type=Path, default=_common.RESULTS_DIR / "step_costs")
    parser.add_argument("--quick", action="store_true", help="tiny run (smoke test)")
    parser.add_argument("--timeout-s", type=float, default=600.0, help="limit per run")
    parser.add_argument("--worker", choices=MODES, help=argparse.SUPPRESS)
    parser.add_argument("--run-dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    quick = args.quick
    args.steps = args.steps or (400 if quick else 8000)
    args.learning_starts = args.learning_starts if args.learning_starts is not None else (150 if quick else None)
    args.repeats = args.repeats or (1 if quick else 3)
    return args


# --------------------------------------------------------------------------------------------- worker


class CallCosts:
    """Counts the calls of the :data:`TIMED` functions and the CPU seconds they take."""

    def __init__(self) -> None:
        self.calls: collections.Counter[str] = collections.Counter()
        self.cpu_s: collections.Counter[str] = collections.Counter()

    def wrap(self, owner: Any, timed_function: Timed) -> None:
        attribute, label, returns_none = timed_function.attribute, timed_function.label, timed_function.returns_none
        function = getattr(owner, attribute)

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.thread_time()
            result = function(*args, **kwargs)
            if result is not None or returns_none:
                self.cpu_s[label] += time.thread_time() - started
                self.calls[label] += 1
            return result

        setattr(owner, attribute, timed)

    def wrap_all(self, mode: str) -> None:
        """Wrap every :data:`TIMED` function ``mode`` uses (before anything imports them by name)."""
        for timed_function in TIMED:
            if timed_function.module.startswith(NOT_IMPORTED[mode]):
                continue
            module = importlib.import_module(timed_function.module)
            owner = getattr(module, timed_function.owner) if timed_function.owner else module
            self.wrap(owner, timed_function)

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {label: {"calls": self.calls[label], "cpu_s": self.cpu_s[label]} for label in self.calls}


def publish_beside(trainer: Any, publishes: int) -> None:
    """Make ``trainer`` publish ``publishes`` Int32 messages per env step on a node nobody subscribes to."""
    import rclpy
    from std_msgs.msg import Int32

    from fear_ros.qos import STEP_QOS

    rclpy.init()
    node = rclpy.create_node("fear_ros_bench_step_costs")
    publishers = [node.create_publisher(Int32, f"step_costs_{i}", STEP_QOS) for i in range(publishes)]
    advance: Callable[[Any], Any] = trainer.advance

    def advance_and_publish(observation: Any) -> Any:
        for publisher in publishers:
            publisher.publish(Int32(data=1))
        return advance(observation)

    trainer.advance = advance_and_publish


def worker_main(mode: str, config_path: Path, run_dir: Path, publishes: int) -> int:
    """One run of ``mode``; the call costs land in ``run_dir/costs.json`` beside the run's summary.json."""
    costs = CallCosts()
    costs.wrap_all(mode)
    from fear_ros.config import load_experiment

    if mode == "composed":
        from fear_ros.launcher import launch
        from fear_ros.run_plan import RunRequest

        launch(RunRequest(str(config_path), str(run_dir), composed=True), progress=False)
    else:
        from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods
        from fear_ros.core.trainer import Trainer

        skip_dynamo_in_optimizer_methods()  # as `python -m fear_ros.train` does
        trainer = Trainer(load_experiment(config_path), run_dir, source=mode)
        if mode == "in-process+publishes":
            publish_beside(trainer, publishes)
        trainer.run(progress=False)
    (run_dir / COSTS_FILE).write_text(json.dumps(costs.as_dict(), indent=2) + "\n")
    return 0


# --------------------------------------------------------------------------------------------- parent


def run_mode(mode: str, args: argparse.Namespace, config_path: Path, run_dir: Path) -> dict[str, Any]:
    """One child run of ``mode``: steps/s after learning starts, and per timed function calls/step and µs/call."""
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", mode, "--config", str(config_path)]
    command += ["--run-dir", str(run_dir), "--publishes", str(args.publishes)]
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir.parent / f"{run_dir.name}.log").open("w") as log:
        completed = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, timeout=args.timeout_s, check=False)
    if completed.returncode:
        raise SystemExit(f"{mode} exited with {completed.returncode}: see {log.name}")
    summary = json.loads((run_dir / "summary.json").read_text())
    steps = int(summary["steps"])
    costs = json.loads((run_dir / COSTS_FILE).read_text())
    return {
        "steps": steps,
        "steps_per_second_after_learning_starts": summary["steps_per_second_after_learning_starts"],
        "functions": {
            label: {"calls_per_step": c["calls"] / steps, "cpu_us_per_call": 1e6 * c["cpu_s"] / max(c["calls"], 1)}
            for label, c in costs.items()
        },
    }


def median_row(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over rounds of the rate and of each function's figures."""
    labels = sorted({label for r in rounds for label in r["functions"]})
    return {
        "steps_per_second_after_learning_starts": statistics.median(
            r["steps_per_second_after_learning_starts"] for r in rounds
        ),
        "steps_per_second_rounds": [r["steps_per_second_after_learning_starts"] for r in rounds],
        "functions": {
            label: {
                key: statistics.median(r["functions"][label][key] for r in rounds if label in r["functions"])
                for key in ("calls_per_step", "cpu_us_per_call")
            }
            for label in labels
        },
    }


def timed_us_per_step(row: dict[str, Any]) -> float:
    """CPU µs per env step in the timed functions (over the whole run, learning or not)."""
    return sum(f["calls_per_step"] * f["cpu_us_per_call"] for f in row["functions"].values())


def table(rows: dict[str, dict[str, Any]]) -> str:
    """Function rows, per mode calls per step and µs per call; the composed / in-process ratio of µs per call."""
    modes = list(rows)
    header = ["function", *(f"{mode}: calls/step, µs/call" for mode in modes)]
    if "in-process" in rows and "composed" in rows:
        header.append("µs/call composed / in-process")
    body = []
    for label in (timed_function.label for timed_function in TIMED):
        cells = []
        for mode in modes:
            entry = rows[mode]["functions"].get(label)
            cells.append("–" if entry is None else f"{entry['calls_per_step']:.2f}, {entry['cpu_us_per_call']:.1f}")
        if len(header) > len(modes) + 1:
            base, composed = (rows[m]["functions"].get(label) for m in ("in-process", "composed"))
            cells.append(f"{composed['cpu_us_per_call'] / base['cpu_us_per_call']:.2f}" if base and composed else "–")
        body.append([label, *cells])
    pad = [""] if len(header) > len(modes) + 1 else []
    timed = [f"{timed_us_per_step(rows[mode]):.0f}" for mode in modes]
    step = [f"{1e6 / rows[mode]['steps_per_second_after_learning_starts']:.0f}" for mode in modes]
    rates = [f"{rows[mode]['steps_per_second_after_learning_starts']:,.0f}" for mode in modes]
    body.append(["**timed functions: CPU µs per env step, whole run**", *timed, *pad])
    body.append(["**whole step: wall µs after learning starts**", *step, *pad])
    body.append(["**steps/s after learning starts**", *rates, *pad])
    return _common.markdown_table(header, body)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        return worker_main(args.worker, args.config, args.run_dir, args.publishes)
    from fear_ros.ros_domain import isolate_this_process

    config, config_path = _common.write_timed_config(args.config, args.steps, args.learning_starts, args.out)
    isolate_this_process()
    rounds: dict[str, list[dict[str, Any]]] = {mode: [] for mode in args.modes}
    for repeat in range(args.repeats):
        for mode in args.modes:
            row = run_mode(mode, args, config_path, args.out / f"{mode}-r{repeat}")
            rounds[mode].append(row)
            print(
                f"{mode} (round {repeat + 1}): {row['steps_per_second_after_learning_starts']:,.0f} steps/s", flush=True
            )
    rows = {mode: median_row(r) for mode, r in rounds.items()}
    document = {
        "benchmark": "step_costs",
        "machine": _common.machine_info(),
        "command": "python bench/step_costs.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "config": str(args.config),
        "steps": args.steps,
        "learning_starts": config.agent.learning_starts,
        "publishes": args.publishes,
        "repeats": args.repeats,
        "quick": args.quick,
        "modes": rows,
        "rounds": rounds,
        "table": table(rows),
    }
    (args.out / "results.json").write_text(json.dumps(document, indent=2) + "\n")
    (args.out / "step_costs.md").write_text(document["table"] + "\n")
    print(document["table"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
