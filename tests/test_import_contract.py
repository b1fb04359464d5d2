"""The import contract (.importlinter) holds for the checkout, and breaks when a layer imports upward.

`make lint` runs the same check; this test makes a bare `pytest` catch it too.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
CONTRACT_NAMES = {
    "layers": "fear_ros layers",
    "pure-core": "pure logic never imports ROS",
    "adapters": "msg_adapters sit below nodes and bag",
    "acyclic": "no import cycles",
}


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """lint-imports on the packages under ``root``, with the checkout's contract."""
    env = dict(os.environ, PYTHONPATH=str(root))  # ahead of the editable install's finder
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-logo", "--no-cache", "--config", str(ROOT / ".importlinter")],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def contract_lines(output: str) -> dict[str, str]:
    """Contract key -> 'KEPT' or 'BROKEN', from the summary lines (long names wrap onto a second line)."""
    flat = " ".join(output.split())
    results = {}
    for key, name in CONTRACT_NAMES.items():
        start = flat.find(name)
        assert start >= 0, f"contract {key!r} missing from the report:\n{output}"
        kept, broken = flat.find(" KEPT", start), flat.find(" BROKEN", start)
        ends = [i for i in (kept, broken) if i >= 0]
        results[key] = "KEPT" if ends and min(ends) == kept else "BROKEN"
    return results


def test_the_checkout_keeps_every_contract():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert set(contract_lines(result.stdout).values()) == {"KEPT"}


def test_upward_imports_and_cycles_break_the_contract(tmp_path):
    """Plant one violation per contract in a copy of the packages: each contract names its own."""
    for package in ("fear_ros", "msg_adapters"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    planted = {
        "fear_ros/core/schedules.py": "import rclpy  # noqa\n",  # pure-core: ROS in core
        "msg_adapters/arrays.py": "from fear_ros.nodes import qos  # noqa\n",  # adapters: upward
        "fear_ros/config/fields.py": "from fear_ros.bag import records  # noqa\n",  # layers: config -> bag
        "fear_ros/robot_sim/command.py": "from fear_ros.robot_sim import world  # noqa\n",
        "fear_ros/robot_sim/world.py": "from fear_ros.robot_sim import command  # noqa\n",  # acyclic
    }
    for path, line in planted.items():
        with open(tmp_path / path, "a") as file:
            file.write(line)

    result = lint_imports(tmp_path)

    assert result.returncode != 0
    assert contract_lines(result.stdout) == dict.fromkeys(CONTRACT_NAMES, "BROKEN"), result.stdout
    assert "fear_ros.core.schedules -> rclpy" in result.stdout
    assert "msg_adapters.arrays -> fear_ros.nodes" in result.stdout
    assert "fear_ros.config is not allowed to import fear_ros.bag" in result.stdout
    assert "No cycles are allowed in fear_ros.robot_sim" in result.stdout


def test_nodes_that_learn_nothing_start_without_torch():
    """torch's import is most of a node's start-up; env, robot, recorder and controller nodes never need it."""
    modules = ["env_node", "robot_sim_node", "recorder_node", "wander_node"]
    imports = "; ".join(f"import fear_ros.nodes.{name}" for name in modules)
    code = imports + "; import sys; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False", "a node that trains nothing imports torch at start-up"
