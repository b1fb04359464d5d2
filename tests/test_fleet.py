"""A fleet teaches one model (issue 13): N observed robots, one fear node, one shield per robot.

Plan tests (fast): ``--robots N`` on an observe config starts every robot's simulator, controller and
shield in ``robot<i>/`` on its own parameter file (seed + i - 1, one /clock) and one fear_node sampling
all of them; the shields read the fleet's F(s, u) by its absolute name from that fear node only; what
still cannot run is refused in one line. End to end (slow): two robots through ``fear-ros launch``
(processes and ``--composed``): both robots' crashes reach the one fear node's D_D as windows of their
own robot, and both shields judge with the same, updated snapshots.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

# The launch file imported against launch's stand-ins, as tests/test_launch_file.py runs it.
from test_launch_file import Node, launch_file, params_of, run_launch  # noqa: F401

from fear_ros.config import ConfigError
from fear_ros.run_plan import RunRequest, plan_run

REPO = Path(__file__).resolve().parents[1]
FLEET = REPO / "config" / "robot_sim_fleet.yaml"
OBSERVE = REPO / "config" / "robot_sim_observe.yaml"
#: The state layout of the robot_sim configs: 24 scan sectors, then odom x, y, cos, sin, vx, vyaw.
X, Y = 24, 25


def fleet_config(tmp_path: Path, **sections: dict) -> Path:
    """config/robot_sim_fleet.yaml with some keys of some sections changed."""
    document = yaml.safe_load(FLEET.read_text())
    for name, values in sections.items():
        document[f"/**/{name}"]["ros__parameters"].update(values)
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def robot_values(plan, robot: str, name: str) -> dict:
    return plan.files[plan.output_dir / f"params_{robot}.yaml"][f"/**/{name}"]["ros__parameters"]


@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
def test_a_fleet_plan_has_every_robots_nodes_in_its_namespace_and_one_fear_node(tmp_path, composed):
    plan = plan_run(RunRequest(str(FLEET), str(tmp_path / "run"), robots=3, composed=composed))
    labels = [spec.label for spec in plan.nodes]
    assert labels == [
        *(f"robot_sim_node@robot{k}" for k in (1, 2, 3)),
        "fear_node",
        *(f"shield_node@robot{k}" for k in (1, 2, 3)),
        *(f"wander_node@robot{k}" for k in (1, 2, 3)),
    ]
    assert plan.node("fear_node").namespace == "" and plan.node("fear_node").params_file == plan.params_path
    for k in (1, 2, 3):
        robot = f"robot{k}"
        for name in ("robot_sim_node", "shield_node", "wander_node"):
            spec = plan.node(f"{name}@{robot}")
            assert spec.namespace == f"/{robot}" and spec.params_file == plan.output_dir / f"params_{robot}.yaml"
        # Each robot starts elsewhere and wanders its own way; only robot1's simulator is the clock.
        assert robot_values(plan, robot, "robot_sim_node")["seed"] == k - 1
        assert robot_values(plan, robot, "wander_node")["seed"] == k - 1
        assert robot_values(plan, robot, "robot_sim_node")["publish_clock"] is (k == 1)
    fear_node = plan.experiment.fear_node
    assert fear_node.record_sources == ["robot1", "robot2", "robot3"] and plan.final_node == "fear_node"
    assert fear_node.stamp_source == "receive"  # three simulators, three sim clocks: ages count from arrival
    shield = plan.parameters.other_nodes["shield_node"]
    assert shield["command_fear_model_topic"] == "/command_fear_model"
    assert shield["trusted_fear_publishers"] == ["/fear_node"]
    assert shield["stamp_source"] == "receive" and shield["state_topics"] == fear_node.state_topics
    assert any("3 simulated robots" in note for note in plan.notes)
    assert not any("shielded" in note or "would not learn" in note for note in plan.notes)


def test_a_fleet_in_a_namespace_trusts_the_fear_node_of_that_namespace(tmp_path):
    plan = plan_run(RunRequest(str(FLEET), str(tmp_path / "run"), robots=2, namespace="site_a"))
    assert plan.node("fear_node@site_a").namespace == "/site_a"
    assert plan.node("shield_node@site_a/robot2").namespace == "/site_a/robot2"
    shield = plan.parameters.other_nodes["shield_node"]
    assert shield["command_fear_model_topic"] == "/site_a/command_fear_model"
    assert shield["trusted_fear_publishers"] == ["/site_a/fear_node"]


def test_the_shield_sections_own_snapshot_source_and_clock_are_kept_or_overridden_as_documented(tmp_path):
    config = fleet_config(tmp_path, shield_node={"trusted_fear_publishers": ["/teacher/fear_node"]})
    shield = plan_run(RunRequest(str(config), str(tmp_path / "run"), robots=2)).parameters.other_nodes["shield_node"]
    assert shield["trusted_fear_publishers"] == ["/teacher/fear_node"]  # the user's choice stands
    config = fleet_config(tmp_path, shield_node={"stamp_source": "header"})
    shield = plan_run(RunRequest(str(config), str(tmp_path / "run"), robots=2)).parameters.other_nodes["shield_node"]
    assert shield["stamp_source"] == "receive"  # header stamps of robot2's own sim clock would all be stale
    alone = plan_run(RunRequest(str(FLEET), str(tmp_path / "run")))
    assert [spec.executable for spec in alone.nodes] == ["robot_sim_node", "fear_node", "shield_node", "wander_node"]
    assert "command_fear_model_topic" not in alone.parameters.other_nodes["shield_node"]


def test_the_observe_config_runs_a_fleet_without_shields(tmp_path):
    plan = plan_run(RunRequest(str(OBSERVE), str(tmp_path / "run"), robots=2, steps=50))
    assert [spec.label for spec in plan.nodes] == [
        "robot_sim_node@robot1",
        "robot_sim_node@robot2",
        "fear_node",
        "wander_node@robot1",
        "wander_node@robot2",
    ]
    assert plan.experiment.fear_node.observe_ticks == 50


@pytest.mark.parametrize("name", ["robot_sim_observe.yaml", "robot_sim_fleet.yaml"])
def test_an_observe_config_runs_in_its_fear_nodes_folder_numbered_when_it_holds_a_run(name, tmp_path, monkeypatch):
    """No agent_node section: the config's folder is fear_node's output_dir (it was agent_node's default)."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "runs" / name.removesuffix(".yaml")
    plan = plan_run(RunRequest(str(REPO / "config" / name)))
    assert plan.output_dir == folder and plan.experiment.fear_node.output_dir == str(folder)
    plan.write()
    (folder / "fear.pt").write_bytes(b"stands for a checkpoint")
    again = plan_run(RunRequest(str(REPO / "config" / name)))
    assert again.output_dir == folder.with_name(folder.name + "_2")
    assert f"runs/{folder.name} holds a run already: this one goes to {again.output_dir}" in again.notes


@pytest.mark.parametrize(
    "config, request_fields, message",
    [
        ("robot_sim_shield.yaml", {}, "--robots with a real-time agent is not supported"),
        ("robot_sim.yaml", {}, "--robots with a real-time agent is not supported"),
        ("cartpole.yaml", {"composed": True}, "lockstep env nodes runs them as separate processes"),
        ("robot_sim_fleet.yaml", {"composed": True, "namespace": "x"}, "no --namespace with it"),
    ],
)
def test_what_a_fleet_cannot_run_is_refused_in_one_line(tmp_path, config, request_fields, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        plan_run(RunRequest(str(REPO / "config" / config), str(tmp_path / "run"), robots=2, **request_fields))


def test_a_shield_that_the_controller_bypasses_or_fear_node_cannot_see_is_named(tmp_path):
    config = fleet_config(tmp_path, wander_node={"command_topic": "cmd_vel"})
    notes = plan_run(RunRequest(str(config), str(tmp_path / "run"), robots=2)).notes
    assert any("wander_node publishes on 'cmd_vel' but shield_node listens on 'cmd_vel_in'" in n for n in notes)
    config = fleet_config(tmp_path, fear_node={"command_topic": "cmd_vel_in"})
    notes = plan_run(RunRequest(str(config), str(tmp_path / "run"), robots=2)).notes
    assert any("F(s, u) would not learn the commands the robot executes" in n for n in notes)
    config = fleet_config(tmp_path, fear_node={"request_topic": ""})
    notes = plan_run(RunRequest(str(config), str(tmp_path / "run"), robots=2)).notes
    assert any("it cannot tell which commands the shield replaced" in n for n in notes)


class FleetWatcher:
    """A node of the test's own: every robot's odometry poses, its collisions (rising bumper edges) and the
    model step of every decision its shield publishes on shield_state."""

    def __init__(self, robots: list[str]) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from nav_msgs.msg import Odometry
        from std_msgs.msg import Bool

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("fleet_watcher", context=self.context)
        self.poses: dict[str, list[tuple[float, float]]] = {robot: [] for robot in robots}
        self.bumped = dict.fromkeys(robots, False)
        self.collisions = dict.fromkeys(robots, 0)
        self.model_steps: dict[str, set[int]] = {robot: set() for robot in robots}
        for robot in robots:
            self.node.create_subscription(Odometry, f"/{robot}/odom", self._odom(robot), 50)
            self.node.create_subscription(Bool, f"/{robot}/bumper", self._bumper(robot), 50)
            self.node.create_subscription(DiagnosticStatus, f"/{robot}/shield_state", self._state(robot), 50)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.running = True
        self.thread.start()

    def _spin(self) -> None:
        while self.running:
            self.executor.spin_once(timeout_sec=0.05)

    def _odom(self, robot):
        def callback(msg) -> None:
            self.poses[robot].append((msg.pose.pose.position.x, msg.pose.pose.position.y))

        return callback

    def _bumper(self, robot):
        def callback(msg) -> None:
            self.collisions[robot] += bool(msg.data and not self.bumped[robot])
            self.bumped[robot] = msg.data

        return callback

    def _state(self, robot):
        def callback(msg) -> None:
            values = {kv.key: kv.value for kv in msg.values}
            self.model_steps[robot].add(int(values["model_step"]))

        return callback

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


#: Ticks of the end-to-end runs: at 0.5 m/s each robot crosses the 4 m room every ~8 s of sim time.
FLEET_TICKS = 600


@pytest.mark.slow
@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
def test_two_robots_teach_one_fear_node_and_both_shields_use_its_snapshots(tmp_path, ros_env, composed):
    from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
    from fear_ros.core.danger_log import DangerLog

    # Faster, longer straight stretches: both robots crash within a few hundred ticks. The shields report
    # only (observe mode) so that they judge every command but prevent no crash this test needs.
    config = fleet_config(
        tmp_path,
        robot_sim_node={"real_time_factor": 3.0},
        wander_node={"forward_speed": 0.5, "mean_forward_ticks": 40.0},
        fear_node={"fear_checkpoint_interval": 0},
        shield_node={"mode": "observe"},
    )
    out = tmp_path / "run"
    watcher = FleetWatcher(["robot1", "robot2"])
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--robots", "2"]
    command += ["--steps", str(FLEET_TICKS), "--out", str(out), "--no-progress", *(["--composed"] if composed else [])]
    try:
        result = subprocess.run(command, capture_output=True, text=True, env=ros_env, timeout=300, cwd=tmp_path)
    finally:
        watcher.close()
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert f"after {FLEET_TICKS} observed ticks" in output, output[-3000:]
    for k in (1, 2):  # every robot's nodes ran in its namespace (rclpy logs robot2.shield_node)
        for name in ("robot_sim_node", "shield_node", "wander_node"):
            assert f"[robot{k}.{name}]" in output, output[-3000:]

    collisions = watcher.collisions
    assert min(collisions.values()) >= 1, collisions  # both robots crashed
    payload = load_checkpoint(out / FEAR_CHECKPOINT)
    windows = DangerLog(out / "danger_log.bin", (30,), "float32").read()
    caught = payload["fear"]["buffers"]["counts"]["catastrophes"]
    # The watcher also sees crashes before fear_node's first tick and after its last one.
    assert 2 <= caught <= sum(collisions.values()), (caught, collisions)
    # A crash right after a stale gap has no window (under load there are more gaps: 37 of 40 at load 13).
    assert 0.8 * caught <= len(windows) <= caught, (len(windows), caught)
    driven = {robot: np.array(poses) for robot, poses in watcher.poses.items()}
    owners = []
    for window in windows:
        path = window[:, [X, Y]]
        # Every state of the window is a pose its robot's odometry went through (float32 of the same numbers),
        # and no state is another robot's. The watcher misses odometry under load (robot_sim_node keeps 10
        # messages for a slow reader): a pose it never saw matches no robot, so a window is attributed when at
        # least two thirds of its states are seen, and most windows must be.
        seen = [
            {robot for robot, poses in driven.items() if np.abs(poses - point).sum(axis=1).min() < 1e-4}
            for point in path
        ]
        on_path = set().union(*seen)
        assert len(on_path) <= 1, (path, seen)  # never two robots' states in one window
        if on_path and sum(not robots for robots in seen) <= len(path) // 3:
            owners.append(on_path.pop())
    assert len(owners) >= 0.8 * len(windows), (len(owners), len(windows))
    assert set(owners) == {"robot1", "robot2"}, owners  # both robots' crashes reached the one D_D

    # One model, shared and updated: both shields judged with the same snapshots of fear_node's steps
    # (its step counts both robots' records), several of them, each due at fear_sync_interval.
    steps = {robot: {step for step in seen if step >= 0} for robot, seen in watcher.model_steps.items()}  # -1: none yet
    assert steps["robot1"] and steps["robot2"], steps
    # Between the later shield's first decision and the earlier one's last, both judged with every snapshot:
    # only the first (before one shield was up, under load) and the newest may have reached one shield alone.
    both = steps["robot1"] & steps["robot2"]
    assert both, steps
    differing = steps["robot1"] ^ steps["robot2"]
    assert all(step < min(both) or step == max(steps["robot1"] | steps["robot2"]) for step in differing), steps
    learned = sorted(step for step in steps["robot1"] & steps["robot2"] if step > 0)
    assert len(learned) >= 3 and all(step % 100 == 0 for step in learned), learned
    # F(s, u) learns every crash F(s) has a window for: the pair before a crash after a stale gap is missing too
    # (at load 12 here: 37 of 41 caught, 37 windows, 37 F(s, u) crashes).
    command_fear = payload["command_fear"]["buffers"]["counts"]
    assert command_fear["catastrophes"] == len(windows), (command_fear, len(windows), caught)
    assert command_fear["danger"] >= 5 * len(windows), command_fear


@pytest.mark.slow
def test_what_the_shields_replaced_is_no_safe_label_for_the_fleets_f_su(tmp_path, ros_env):
    """The fleet config, filtering, with command_fear_safe_under_shield off (as for shields started from a trained
    fear.pt): fear_node hears each robot's requests on the shield's input, and the pairs before a replaced command
    never reach F(s, u)'s D_S (F(s) labels as the paper does)."""
    from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint

    fear_node = {"fear_checkpoint_interval": 0, "command_fear_safe_under_shield": False}
    config = fleet_config(tmp_path, robot_sim_node={"real_time_factor": 3.0}, fear_node=fear_node)
    out = tmp_path / "run"
    # Composed: one process, so that it leaves a core to the test beside it (CI runs two at once).
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--robots", "2", "--composed"]
    command += ["--steps", "300", "--out", str(out), "--no-progress"]
    result = subprocess.run(command, capture_output=True, text=True, env=ros_env, timeout=300, cwd=tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    assert "the controller's requests on 'cmd_vel_in'" in output, output[-3000:]
    payload = load_checkpoint(out / FEAR_CHECKPOINT)
    command_counts = payload["command_fear"]["buffers"]["counts"]
    # The shields start on fear_node's untrained F(s, u) (scores near the 0.5 threshold): they replace often.
    assert command_counts["withheld"] > 0, command_counts
    assert command_counts["safe"] > 0, command_counts  # what the controller drove unaided is still learnt
    assert payload["fear"]["buffers"]["counts"]["withheld"] == 0  # F(s), the paper's target, is untouched


def test_the_fleet_bench_counts_collisions_per_robot_by_its_own_ticks():
    sys.path.insert(0, str(REPO / "bench"))
    import fleet

    assert fleet.cumulative([30, 5, 90], np.array([0, 5, 29, 30, 100])).tolist() == [0, 1, 1, 2, 3]

    def run(condition, seed, *collisions):
        robots = {
            f"robot{k + 1}": {"collisions": list(c), "distance_m": 10.0 * (k + 1)} for k, c in enumerate(collisions)
        }
        for robot in robots.values():
            robot["shield"] = {"interventions": 4, "stops": 1, "stale": 0}
        return {"condition": condition, "seed": seed, "wall_s": 1.0, "per_robot": robots}

    # 100 ticks: quarters (0, 25], (25, 50], (50, 75], (75, 100]; a crash after tick 100 is not counted.
    results = [
        run("alone", 0, [10, 20, 60]),
        run("alone", 1, [30]),
        run("fleet", 0, [10], [20, 80, 120]),  # per robot: Q1 1.0, Q4 0.5, total 1.5
    ]
    summary = fleet.summarise(results, 100)
    assert summary["alone"]["collisions_q1"] == {"mean": 1.0, "std": pytest.approx(np.sqrt(2)), "n": 2}
    assert summary["alone"]["collisions"]["mean"] == 2.0 and summary["alone"]["collisions_q3"]["mean"] == 0.5
    fleet_row = summary["fleet"]
    assert (fleet_row["collisions_q1"]["mean"], fleet_row["collisions_q4"]["mean"]) == (1.0, 0.5)
    assert fleet_row["collisions"]["mean"] == 1.5 and fleet_row["distance_m"]["mean"] == 15.0
    assert "unshielded" not in summary
    curves = fleet.robot_curves(results, "fleet", np.array([0.0, 50.0, 100.0]))
    assert curves.tolist() == [[0.0, 1.0, 1.5]]  # mean over the run's robots, per seed
    assert "| 4 robots, one fear node | 1.5 ± 0.0 |" in fleet.table(summary)


def test_the_launch_file_starts_every_robots_nodes_on_its_own_file(launch_file, tmp_path):  # noqa: F811
    _, actions = run_launch(launch_file, config=str(FLEET), robots="2", output_dir=str(tmp_path / "run"))
    nodes = {(n.kwargs["executable"], n.kwargs["namespace"]): n for n in actions if isinstance(n, Node)}
    assert set(nodes) == {("fear_node", "")} | {
        (name, f"/robot{k}") for name in ("robot_sim_node", "shield_node", "wander_node") for k in (1, 2)
    }
    assert params_of(nodes["fear_node", ""])["/**/fear_node"]["ros__parameters"]["record_sources"] == [
        "robot1",
        "robot2",
    ]
    robot2 = params_of(nodes["robot_sim_node", "/robot2"])["/**/robot_sim_node"]["ros__parameters"]
    assert robot2["publish_clock"] is False and robot2["seed"] == 1
    shield = params_of(nodes["shield_node", "/robot2"])["/**/shield_node"]["ros__parameters"]
    assert shield["trusted_fear_publishers"] == ["/fear_node"]
