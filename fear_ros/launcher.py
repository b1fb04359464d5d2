"""Start a run plan's nodes — as separate processes (default) or composed in one — and see the run through.

The nodes and their parameter file come from :func:`fear_ros.run_plan.plan_run`, as for
``launch/fear_pipeline.launch.py``. With ``record`` set, recorder_node runs too and writes the run
to a rosbag2 bag; env_node then also waits for the recorder's subscriptions before the first
episode, and the recorder is stopped last, so the bag holds the whole run.

For machines without ``ros2 launch``; users with a full ROS 2 install can use the launch file.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from fear_ros.run_plan import RunPlan, RunRequest, plan_run

#: How long nodes get after SIGINT before they are killed. Their checkpoints take well under a second;
#: the rest is Python tearing torch and DDS down, ~2-4 s per process when 10 of them share 2 cores.
STOP_GRACE_S = 20.0
#: The grace is for this many processes; a larger run (a fleet: 3 per robot + fear_node) gets it scaled
#: up, since they all finalise at once on the same cores (2 shields of a 2-robot fleet took over 20 s
#: at load 13 on 2 cores, one alone 5-9 s).
STOP_GRACE_PROCESSES = 4

#: How long a node that outlived its grace gets to print its stacks before it is killed.
STACK_DUMP_WAIT_S = 1.0

#: A node's exit code for a fatal configuration or checkpoint error (node_main): respawning cannot help.
FATAL_EXIT_CODE = 2

#: Linux's prctl option that signals a child when its parent dies (linux/prctl.h).
_PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True) if sys.platform == "linux" else None


def _prepare_node_process(launcher_pid: int) -> None:
    """In the child, before exec: the stop signals at their defaults, and SIGTERM when the launcher dies.

    An ignored signal stays ignored through exec, so a launcher started with SIGINT ignored (``nohup``, a
    script's ``fear-ros launch … &``) would hand that on: a node still importing when the run stopped never
    heard the SIGINT, ran on and was killed at the end of the grace. The death signal (Linux), even when the
    launcher is SIGKILLed (a timeout, the OOM killer): otherwise its nodes would go on as orphans, training
    and publishing into the next run's graph.
    """
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, signal.SIG_DFL)
    if _LIBC is None:
        return
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != launcher_pid:  # it died between fork and prctl: no signal will come
        os._exit(128 + signal.SIGTERM)


def start_node(command: list[str]) -> subprocess.Popen:
    """One node process, in the launcher's environment, that hears the launcher's stop signals and does
    not outlive it (on Linux)."""
    prepare = functools.partial(_prepare_node_process, os.getpid()) if os.name == "posix" else None  # Windows: none
    return subprocess.Popen(command, env=os.environ.copy(), preexec_fn=prepare)


class Interrupted(RuntimeError):
    """The run was stopped by SIGINT or SIGTERM before the agent finished; ``exit_code`` is 128 + signal."""

    def __init__(self, signum: int, summary: dict[str, Any] | None) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.exit_code = 128 + signum
        self.summary = summary


def launch(request: RunRequest, progress: bool = True) -> dict[str, Any]:
    """Run the plan to completion; return the agent's summary (:class:`Interrupted` on Ctrl-C / SIGTERM)."""
    plan = plan_run(request)
    plan.write()
    for note in plan.notes:
        print(f"[fear_ros] {note}", file=sys.stderr)
    if request.composed:
        signum = _run_composed(plan, progress)
    else:
        signum = _run_processes(plan, progress)
    if plan.observing and not signum:
        write_observe_summary(plan)
    summary = read_summary(plan)
    if signum:
        raise Interrupted(signum, summary)
    if summary is None:
        raise RuntimeError(f"the agent wrote no {plan.output_dir / 'summary.json'}; see the node logs above")
    return summary


def write_observe_summary(plan: RunPlan) -> None:
    """An observe run has no agent to write summary.json: write what fear_node's fear.pt says it learnt."""
    from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint

    path = plan.output_dir / FEAR_CHECKPOINT
    if not path.exists():
        return
    payload = load_checkpoint(path, FEAR_FORMAT)
    summary = {
        "mode": "observe",
        "observe_ticks": plan.experiment.fear_node.observe_ticks,
        "steps": int(payload["step"]),
        "command_fear": COMMAND_FEAR_KEY in payload,
        "fear_checkpoint": str(path),
    }
    (plan.output_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def read_summary(plan: RunPlan) -> dict[str, Any] | None:
    """The agent's summary.json with the run's folder and bag, or None when it wrote none."""
    path = plan.output_dir / "summary.json"
    if not path.exists():
        return None
    summary = json.loads(path.read_text())
    summary["output_dir"] = str(plan.output_dir)
    if plan.bag_path is not None:
        summary["bag"] = str(plan.bag_path)
    return summary


def _run_composed(plan: RunPlan, progress: bool) -> int:
    """The plan's nodes in this process on one executor (``node_main.make_executor``); returns the stop signal."""
    from fear_ros.core.progress import PROGRESS_INTERVAL, TrainingProgress
    from fear_ros.nodes.node_main import StopRequest, run_composed

    bar = TrainingProgress(
        plan.experiment.agent.total_steps, enabled=progress and not plan.observing, description="composed"
    )
    nodes: dict[str, Any] = {}
    reported_step = 0

    def report(final: bool = False) -> bool:
        # stop_when runs between every two callbacks: refresh the bar only as often as the trainer does.
        nonlocal reported_step
        agent = nodes.get("agent_node")
        if agent is not None and agent.agent is not None and (final or agent.step - reported_step >= PROGRESS_INTERVAL):
            reported_step = agent.step
            bar.update(
                agent.step,
                len(agent.recorder.catastrophe_steps),
                agent.agent.fear_factor(agent.step),
                agent.recorder.recent_return(),
            )
        return False

    try:
        code, _ = run_composed(plan, "fear_ros", stop_when=report, built=nodes)
    finally:  # run_nodes turns SIGTERM and Ctrl-C into a clean stop
        report(final=True)
        bar.close()
    if code:
        raise RuntimeError(f"composed pipeline failed with exit code {code}")
    final = nodes.get(plan.final_node)
    finished = final is not None and final.finished
    return 0 if finished or not StopRequest.requested else (StopRequest.signum or signal.SIGINT)


def node_commands(plan: RunPlan) -> dict[str, list[str]]:
    """The process of every node of the plan, by label (``env_node@robot1``)."""
    return {spec.label: spec.command() for spec in plan.nodes}


class _ProgressListener:
    """A small node of the launcher's own that feeds the progress bar from the agent's diagnostics."""

    def __init__(self, total_steps: int, progress: bool) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        from fear_ros import topics
        from fear_ros.core.progress import TrainingProgress
        from fear_ros.nodes.diagnostics import status_values
        from fear_ros.qos import DIAGNOSTICS_QOS

        self.bar = TrainingProgress(total_steps, enabled=progress, description="multi-process")
        rclpy.init(args=["fear_ros_launcher"], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fear_ros_launcher")

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                if status.name == "fear_ros/agent_node":
                    values = status_values(status)
                    recent = values.get("recent_return")
                    self.bar.update(
                        int(values["step"]),
                        int(values["catastrophes"]),
                        float(values["fear_factor"]),
                        float(recent) if recent else None,
                    )

        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, DIAGNOSTICS_QOS)

    def spin_once(self, timeout_s: float) -> None:
        import rclpy

        rclpy.spin_once(self.node, timeout_sec=timeout_s)

    def close(self) -> None:
        import rclpy

        self.bar.close()
        self.node.destroy_node()
        rclpy.try_shutdown()


def _run_processes(plan: RunPlan, progress: bool) -> int:
    """One process per node; returns the signal that stopped the run early (0: the agent finished).

    With ``respawn`` > 0 a node that crashes (any exit but 0, SIGINT, SIGTERM or the fatal-error
    code 2) is started again, up to ``respawn`` times, with the resume parameter file on top:
    fear_node and agent_node resume from their checkpoints (and fear_node from its danger log),
    env_node starts a new episode. A node that exits with 2 failed to load its configuration or
    checkpoint: starting it again would fail the same way (or, worse, start from scratch).
    The recorder never takes training down: when it dies, training goes on without it, loudly.
    """
    from rclpy.executors import ExternalShutdownException

    from fear_ros.ros_domain import apply_training_defaults

    apply_training_defaults()  # before the children start: they inherit the domain and discovery range
    commands = node_commands(plan)
    processes = {name: start_node(command) for name, command in commands.items()}
    stop_signal = 0

    def request_stop(signum, frame) -> None:
        nonlocal stop_signal
        stop_signal = signum

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    listener = _ProgressListener(plan.experiment.agent.total_steps, progress and not plan.observing)
    respawn = plan.request.respawn
    respawns = dict.fromkeys(processes, 0)
    recorder_lost = False
    try:
        while not stop_signal and not _finished(processes[plan.final_node]):
            crashed = [name for name, p in processes.items() if p.poll() not in (None, 0)]
            if "recorder_node" in crashed and not recorder_lost:
                recorder_lost = True
                print(
                    f"[fear_ros] WARNING: recorder_node exited with {processes['recorder_node'].returncode}; "
                    f"training goes on WITHOUT recording. The bag so far is {plan.bag_path} "
                    f"(after a crash: fear-ros bag-recover {plan.bag_path})",
                    file=sys.stderr,
                )
            crashed = [name for name in crashed if name != "recorder_node"]
            if any(respawns[name] >= respawn or processes[name].returncode == FATAL_EXIT_CODE for name in crashed):
                break  # a node failed for good: stop the others
            for name in crashed:
                respawns[name] += 1
                print(
                    f"[fear_ros] {name} exited with {processes[name].returncode}: respawn {respawns[name]}/{respawn}",
                    file=sys.stderr,
                )
                processes[name] = start_node(plan.node(name).command(plan.resume_params_path))
            listener.spin_once(0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        stop_signal = stop_signal or signal.SIGINT
    finally:
        listener.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        nodes = {name: process for name, process in processes.items() if name != "recorder_node"}
        codes = stop_processes(nodes)
        if "recorder_node" in processes:  # after the others, so it has received everything they published
            codes.update(stop_processes({"recorder_node": processes["recorder_node"]}))
    failed = {name: code for name, code in codes.items() if code not in (0, -signal.SIGINT, -signal.SIGTERM)}
    if recorder_lost:
        failed.pop("recorder_node", None)
    if failed:
        raise RuntimeError(f"node(s) exited with errors: {failed}")
    return stop_signal


def _finished(node: subprocess.Popen) -> bool:
    """The run's final node (agent_node, or fear_node in observe mode) finished (exit 0); a crashed one is
    not done (it may be respawned)."""
    return node.poll() == 0


def stop_processes(processes: dict[str, subprocess.Popen], grace_s: float | None = None) -> dict[str, int]:
    """SIGINT every live node (they checkpoint on the way out), then kill whatever outlives the grace
    (default :data:`STOP_GRACE_S`, scaled up for more than :data:`STOP_GRACE_PROCESSES` live processes).

    A node about to be killed is first asked for its threads' stacks (:data:`STACK_DUMP_SIGNAL`): they
    go to its stderr, the run's output, so that a node hung on the way out says where."""
    live = [process for process in processes.values() if process.poll() is None]
    for process in live:
        process.send_signal(signal.SIGINT)
    if grace_s is None:
        grace_s = STOP_GRACE_S * max(1.0, len(live) / STOP_GRACE_PROCESSES)
    deadline = time.monotonic() + grace_s
    for name, process in processes.items():
        try:
            process.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            _kill_with_stacks(name, process, grace_s)
    return {name: process.returncode for name, process in processes.items()}


def _kill_with_stacks(name: str, process: subprocess.Popen, grace_s: float) -> None:
    """Kill a node that outlived its grace, after it printed its threads' stacks (if it got as far as
    :func:`~fear_ros.nodes.node_main.run_nodes`, which registers the dump: before that the signal would kill it)."""
    from fear_ros.nodes.node_main import STACK_DUMP_SIGNAL

    dumps = STACK_DUMP_SIGNAL is not None and _catches(process.pid, STACK_DUMP_SIGNAL)
    then = "its stacks follow, then it is killed" if dumps else "killed"
    print(f"[fear_ros] {name} did not stop within {grace_s:.0f} s of SIGINT: {then}", file=sys.stderr, flush=True)
    if dumps:
        process.send_signal(STACK_DUMP_SIGNAL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=STACK_DUMP_WAIT_S)  # written from the signal handler: well under this
    process.kill()
    process.wait()


def _catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (Linux: its /proc status; elsewhere False)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next((line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), "0")
    return bool(int(caught, 16) >> (signum - 1) & 1)
