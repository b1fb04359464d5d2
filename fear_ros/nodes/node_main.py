"""The one ``main`` shape every fear_ros node uses (ros2/demos style), and the composed runner."""

from __future__ import annotations

import contextlib
import faulthandler
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from fear_ros.config import CommonConfig, ConfigError
from fear_ros.core.checkpoint import CheckpointError, load_checkpoint
from fear_ros.nodes.parameters import declare_config, warn_unknown_parameters
from fear_ros.ros_domain import apply_training_defaults

if TYPE_CHECKING:
    import torch

    from fear_ros.run_plan import NodeSpec, RunPlan

Section = TypeVar("Section")
Options = TypeVar("Options")

#: Environment variable choosing the executor: ``events`` (default) or ``single``.
EXECUTOR_ENV = "FEAR_ROS_EXECUTOR"

#: The signal on which a node prints every thread's Python stack to stderr (faulthandler: from the signal
#: handler itself, so it works even while a thread is stuck holding the GIL). The launcher sends it to a
#: node that outlives its grace after SIGINT, just before the kill, so that a hang leaves its trace.
#: None where there is no SIGUSR1 (Windows).
STACK_DUMP_SIGNAL = getattr(signal, "SIGUSR1", None)

#: The longest a stop waits for the nodes to drain (records in flight labelled, acknowledged).
#: Well inside the launcher's grace before SIGKILL, and only reached when a peer is stuck.
DRAIN_TIMEOUT_S = 10.0

#: The longest destroying the nodes and shutting ROS down may take once every node is closed (its results
#: written). rclpy's ``destroy_node`` did not return after a finished multi-process run (once in more than 100
#: launches on 2026-12-18); the launcher killed the node after its grace and reported the finished run as failed.
TEARDOWN_TIMEOUT_S = 5.0


class FearRosNode(Node):
    """Base for fear_ros nodes: ``finished`` ends the spin loop; ``close`` saves what must survive."""

    finished: bool = False
    #: Set by :func:`spin_nodes` when the run stops: start no new work, let what is in flight drain.
    stopping: bool = False
    #: Set when restoring a checkpoint failed. Such a node writes nothing on the way out: a fresh
    #: step-0 save would replace the run it could not read (and the next resume start from scratch).
    load_failed: bool = False
    #: True if a subscription callback takes MessageInfo (the EventsExecutor cannot call those).
    needs_message_info: bool = False
    #: True while :func:`run_nodes` builds several nodes for one executor (a composed process).
    composed: bool = False

    def declare_experiment(
        self, section: type[Section], options: type[Options]
    ) -> tuple[CommonConfig, Section, Options]:
        """Declare, as ROS parameters, the values all nodes share, this node's section of the experiment
        and its own options; returns them as dataclasses."""
        return declare_config(self, CommonConfig), declare_config(self, section), declare_config(self, options)

    def torch_device(self, common: CommonConfig) -> torch.device:
        """Apply the torch thread count and pick the device a learner runs on."""
        # Imported here: env_node, robot_sim_node and the recorder start without paying torch's import.
        from fear_ros.core.device import configure_torch, select_device

        configure_torch(common.torch_threads)
        return select_device(common.device)

    @contextlib.contextmanager
    def restoring(self) -> Iterator[None]:
        """Wrap loading and applying a checkpoint: any failure marks the node ``load_failed``."""
        try:
            yield
        except Exception:
            self.load_failed = True
            raise

    def read_resume_checkpoint(self, resume: bool, path: Path, kind: str) -> dict | None:
        """With ``resume``, read and verify the checkpoint at start-up: a corrupt one fails before any waiting."""
        if not resume or not path.exists():
            return None
        with self.restoring():
            return load_checkpoint(path, kind)

    def drained(self) -> bool:
        """While stopping: True once nothing this node must still handle or see acknowledged is in flight."""
        return True

    def close(self) -> None:
        """Called once on the way out (end of run, Ctrl-C, SIGTERM): write checkpoints and results."""


class StopRequest:
    """Set by SIGINT / SIGTERM; the spin loop checks it between callbacks."""

    requested = False
    #: The signal that asked for the stop (a launcher exits with 128 + it).
    signum = 0

    @classmethod
    def handle_signal(cls, signum, frame) -> None:
        cls.requested = True
        cls.signum = signum


def make_executor(nodes: Sequence[FearRosNode]) -> Executor:
    """rclpy's EventsExecutor unless ``FEAR_ROS_EXECUTOR=single`` or a node's callbacks take MessageInfo.

    The EventsExecutor runs a callback per event without rebuilding a wait set each time, which
    made the pipeline 1.3-1.4x faster than with the SingleThreadedExecutor (BENCHMARKS.md §2). It
    is still ``rclpy.experimental`` and raises SystemError on callbacks that take MessageInfo (the
    recorder's, for publication sequence numbers), hence the fallback.
    """
    choice = os.environ.get(EXECUTOR_ENV, "events")
    if choice not in ("events", "single"):
        raise ConfigError(f"{EXECUTOR_ENV} must be 'events' or 'single', got {choice!r}")
    if choice == "single" or any(node.needs_message_info for node in nodes):
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


def spin_nodes(nodes: Sequence[FearRosNode], stop_when: Callable[[], bool] | None = None) -> None:
    """Spin ``nodes`` on one executor until a node finishes, a stop is requested or ROS shuts down."""
    executor = make_executor(nodes)
    for node in nodes:
        executor.add_node(node)
    try:
        while (
            rclpy.ok()
            and not StopRequest.requested
            and not any(node.finished for node in nodes)
            and not (stop_when and stop_when())
        ):
            executor.spin_once(timeout_sec=0.1)
        drain(executor, nodes)
    finally:
        executor.shutdown(timeout_sec=1.0)


def drain(executor: Executor, nodes: Sequence[FearRosNode], timeout_s: float = DRAIN_TIMEOUT_S) -> None:
    """Keep spinning, with no new work started, until every node has drained (or ``timeout_s``).

    Stopping at once lost the last records: the agent's final record (and its catastrophe) was
    still on its way to fear_node, in this process's queue or another's, when the run ended.
    """
    for node in nodes:
        node.stopping = True
    deadline = time.monotonic() + timeout_s
    while rclpy.ok() and not all(node.drained() for node in nodes) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def program_arguments(args: Sequence[str]) -> list[str]:
    """The arguments after the program's name that are not ROS's (outside ``--ros-args … --``)."""
    # Not rclpy.utilities.remove_ros_args: it parses the ROS arguments, so a missing --params-file raises there
    # before run_nodes can report it in one line (and --help would need a valid file).
    own, in_ros_args = [], False
    for arg in args[1:]:
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif not in_ros_args:
            own.append(arg)
    return own


def executable_name(node_class: type) -> str:
    """The executable a node class is installed as: ``ShieldNode`` -> ``shield_node``."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", node_class.__name__).lower()


def missing_params_files(args: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths among the ROS arguments of ``args`` that are not files.

    rcl reports a missing one as a failure to initialise, with a traceback; checking first lets
    :func:`run_nodes` say it in one line.
    """
    missing, in_ros_args = [], False
    for position, arg in enumerate(args):
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif in_ros_args and arg == "--params-file" and position + 1 < len(args):
            path = args[position + 1]
            if not Path(path).is_file():
                missing.append(path)
    return missing


def run_nodes(
    factories: Sequence[Callable[[], FearRosNode]],
    args: list[str] | None = None,
    stop_when: Callable[[], bool] | None = None,
) -> int:
    """Init ROS, build the nodes, spin, and always close, destroy and shut down; returns an exit code.

    Ctrl-C and SIGTERM only set :class:`StopRequest` here, rather than going through rclpy's
    signal handler (which shuts the context down first; destroying nodes after that crashed a node
    now and then, SIGSEGV at exit) or raising KeyboardInterrupt wherever the main thread is (a
    signal in the middle of an import or a checkpoint load left a half-initialised module). The
    running callback finishes, the nodes are closed (checkpoints written) and destroyed while the
    context is alive, and only then is ROS shut down.
    """
    argv = sys.argv if args is None else args
    if len(factories) == 1 and isinstance(factories[0], type) and {"-h", "--help"} & set(program_arguments(argv)):
        from fear_ros.config.reference import node_help

        print(node_help(executable_name(factories[0])))
        return 0
    missing = missing_params_files(argv)
    if missing:
        print(f"[fear_ros] fatal: parameter file not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    apply_training_defaults()
    if STACK_DUMP_SIGNAL is not None:
        faulthandler.register(STACK_DUMP_SIGNAL, all_threads=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    StopRequest.requested = False
    StopRequest.signum = 0
    previous_sigterm = signal.signal(signal.SIGTERM, StopRequest.handle_signal)
    previous_sigint = signal.signal(signal.SIGINT, StopRequest.handle_signal)
    nodes: list[FearRosNode] = []
    code = 0
    FearRosNode.composed = len(factories) > 1
    try:
        for factory in factories:
            if StopRequest.requested:
                break
            nodes.append(factory())
            warn_unknown_parameters(nodes[-1])
        skip_dynamo_import_if_torch_loaded()
        spin_nodes(nodes, stop_when)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, CheckpointError) as err:
        print(f"[fear_ros] fatal: {err}", file=sys.stderr)
        code = 2
    finally:
        FearRosNode.composed = False
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut a checkpoint short
        for node in reversed(nodes):
            if not node.load_failed:
                node.close()
        teardown = exit_if_teardown_hangs(code if sys.exc_info()[0] is None else 1)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
        teardown.set()
        signal.signal(signal.SIGTERM, previous_sigterm)
        signal.signal(signal.SIGINT, previous_sigint)
    return code


def exit_if_teardown_hangs(code: int, timeout_s: float = TEARDOWN_TIMEOUT_S) -> threading.Event:
    """Watch ROS's teardown: unless the returned event is set within ``timeout_s``, say so and end the process
    with ``code``. Called once every node is closed, so everything the run must keep is on disk already."""
    finished = threading.Event()

    def watch() -> None:
        if not finished.wait(timeout_s):
            print(
                f"[fear_ros] ROS teardown did not finish within {timeout_s:.0f} s (results already written): "
                f"exiting with code {code}",
                file=sys.stderr,
                flush=True,
            )
            sys.stdout.flush()
            os._exit(code)

    threading.Thread(target=watch, name="teardown_watchdog", daemon=True).start()
    return finished


def skip_dynamo_import_if_torch_loaded() -> None:
    """A node that learns builds its optimizers once env_info arrives, without importing torch._dynamo
    (:mod:`fear_ros.core.eager_torch`); nodes that never import torch (env_node) are left without it."""
    if "torch" in sys.modules:
        from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods

        skip_dynamo_in_optimizer_methods()


def run_composed(
    plan: RunPlan,
    program: str,
    stop_when: Callable[[], bool] | None = None,
    built: dict[str, FearRosNode] | None = None,
) -> tuple[int, dict[str, FearRosNode]]:
    """A run plan's nodes in this process on one executor, on its one parameter file (:func:`run_nodes`).

    ``built`` (label -> node: ``fear_node``, ``robot_sim_node@robot2``) is filled as the nodes start, so
    ``stop_when`` can watch them; the plan lists the recorder first, and :func:`run_nodes` closes in
    reverse order, so it closes last. A node with a file of its own (a fleet robot's ``params_robotK.yaml``)
    gets that file and its namespace instead of the process's arguments, as its own process would.
    """
    built = {} if built is None else built

    def factory(spec: NodeSpec) -> Callable[[], FearRosNode]:
        own = {}
        if spec.params_file != plan.params_path:
            own = {
                "namespace": spec.namespace or "/",
                "cli_args": ["--ros-args", "--params-file", str(spec.params_file)],
                "use_global_arguments": False,
            }

        def build() -> FearRosNode:
            built[spec.label] = spec.node_class()(**own)
            return built[spec.label]

        return build

    ros_args = [program, "--ros-args", "--params-file", str(plan.params_path)]
    return run_nodes([factory(spec) for spec in plan.nodes], ros_args, stop_when), built
