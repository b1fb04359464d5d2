"""The package installs where ROS 2 tools look for it, by colcon (ament layout) and by pip.

colcon runs ``setup.py ... install``, which honours setup.cfg's ``install_scripts``: executables land
in ``<prefix>/lib/fear_ros/``, where ``ros2 run`` looks. pip builds a wheel and ignores setup.cfg's
script options: the same console scripts land in ``<prefix>/bin/``. Both are checked here on a copy
of the checkout, so neither build writes into the working tree.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "fear_ros"
NODE_EXECUTABLES = ("env_node", "fear_node", "agent_node")
EXECUTABLES = (*NODE_EXECUTABLES, "shield_node", "fear-ros")
# Files users are told about (README, docs/, Makefile); every other config/launch file is checked by the set comparison.
SHIPPED_CONFIG = ("adventure_seeker.yaml",)
SHIPPED_LAUNCH = ("fear_pipeline.launch.py",)
PYTHON_LIB = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"

# What a clone would hold that no build needs (or that a build would pick up by mistake).
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "install", "log", "runs", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache"
)


def copy_checkout(dest: Path) -> Path:
    shutil.copytree(REPO, dest, ignore=_NOT_SOURCE, symlinks=True)
    return dest


def venv_tool(name: str) -> str:
    """A console script of the interpreter running the tests (colcon builds with the Python it runs under)."""
    beside = Path(sys.executable).with_name(name)
    found = str(beside) if beside.exists() else shutil.which(name)
    if found is None:
        pytest.fail(f"{name} not found beside {sys.executable} or on PATH (it is in requirements.txt)")
    return found


def build_env(**extra: str) -> dict[str, str]:
    """This session's environment without any sourced ROS workspace, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH")}
    env.update(extra)
    return env


def source_files(folder: str, pattern: str) -> set[str]:
    return {p.name for p in (REPO / folder).glob(pattern)}


# --- colcon: the layout `ros2 run` resolves -------------------------------------------------------


@pytest.fixture(scope="module")
def colcon_prefix(tmp_path_factory) -> Path:
    """Build the package once with colcon into a temporary workspace; return ``install/fear_ros``."""
    workspace = tmp_path_factory.mktemp("colcon_ws")
    copy_checkout(workspace / "src" / PACKAGE)
    command = [
        venv_tool("colcon"),
        "--log-base",
        "log",
        "build",
        "--base-paths",
        "src",
        "--build-base",
        "build",
        "--install-base",
        "install",
    ]
    # COLCON_HOME: ignore the user's ~/.colcon defaults (e.g. a symlink-install default).
    env = build_env(COLCON_HOME=str(workspace / ".colcon"))
    started = time.monotonic()
    result = subprocess.run(command, cwd=workspace, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    print(f"colcon build took {time.monotonic() - started:.1f} s")
    return workspace / "install" / PACKAGE


def ros2_run_env(prefix: Path) -> dict[str, str]:
    """What ``source install/setup.bash`` sets for an isolated colcon install."""
    return build_env(AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=str(prefix / PYTHON_LIB))


def resolve_like_ros2_run(prefix: Path) -> tuple[str, set[str]]:
    """Find the package prefix through the ament index, then list ``lib/<pkg>/`` executables, as ros2run does."""
    probe = (
        "import os, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        f"prefix = get_package_prefix({PACKAGE!r})\n"
        f"lib = os.path.join(prefix, 'lib', {PACKAGE!r})\n"
        "names = sorted(n for n in os.listdir(lib) if os.access(os.path.join(lib, n), os.X_OK))\n"
        "print(prefix)\n"
        "print(' '.join(names))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], env=ros2_run_env(prefix), cwd=prefix, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    found_prefix, names = result.stdout.splitlines()
    return found_prefix, set(names.split())


def test_ament_index_resolves_executables(colcon_prefix):
    found_prefix, executables = resolve_like_ros2_run(colcon_prefix)
    assert Path(found_prefix) == colcon_prefix
    assert set(EXECUTABLES) <= executables
    for name in EXECUTABLES:
        assert os.access(colcon_prefix / "lib" / PACKAGE / name, os.X_OK), name


def test_ament_share_files_installed(colcon_prefix):
    share = colcon_prefix / "share" / PACKAGE
    assert (colcon_prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (share / "package.xml").read_text() == (REPO / "package.xml").read_text()
    assert {p.name for p in (share / "config").glob("*.yaml")} == source_files("config", "*.yaml")
    assert {p.name for p in (share / "launch").glob("*.launch.py")} == source_files("launch", "*.launch.py")
    for name in SHIPPED_CONFIG:
        assert (share / "config" / name).is_file(), f"config/{name} is not installed"
    for name in SHIPPED_LAUNCH:
        assert (share / "launch" / name).is_file(), f"launch/{name} is not installed"


def test_installed_copy_is_what_runs(colcon_prefix):
    """With the workspace sourced, the executables import the installed package, not the checkout."""
    result = subprocess.run(
        [sys.executable, "-c", "import fear_ros, msg_adapters; print(fear_ros.__file__); print(msg_adapters.__file__)"],
        env=ros2_run_env(colcon_prefix),
        cwd=colcon_prefix,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    for path in result.stdout.split():
        assert Path(path).is_relative_to(colcon_prefix / PYTHON_LIB), path
    shebang = (colcon_prefix / "lib" / PACKAGE / "env_node").read_text().splitlines()[0]
    assert shebang.startswith("#!") and Path(shebang[2:].split()[0]).exists(), shebang
    # Package data the nodes read at start-up (fear_ros.ros_domain.FASTDDS_PROFILE) is installed beside the code.
    assert (colcon_prefix / PYTHON_LIB / PACKAGE / "fastdds_discovery.xml").is_file()


@pytest.mark.skipif(
    not (REPO / "fear_ros/nodes/env_node.py").exists(), reason="fear_ros/nodes/env_node.py not written yet"
)
@pytest.mark.slow
def test_env_node_starts_from_ament_layout(colcon_prefix, processes):
    """`ros2 run fear_ros env_node` equivalent: the node joins the graph, stays up, and exits 0 on Ctrl-C."""
    import rclpy

    _, executables = resolve_like_ros2_run(colcon_prefix)
    assert "env_node" in executables
    node = processes(
        [
            str(colcon_prefix / "lib" / PACKAGE / "env_node"),
            "--ros-args",
            "-p",
            "env_id:=fear_ros/AdventureSeeker-v0",
        ],
        env=ros2_run_env(colcon_prefix),
        cwd=colcon_prefix,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )

    def output() -> str:
        try:
            return node.communicate(timeout=15)[0]
        except subprocess.TimeoutExpired:
            return "<still running>"

    context = rclpy.Context()
    rclpy.init(context=context)
    watcher = rclpy.create_node("layout_test_watcher", context=context)
    try:
        deadline = time.monotonic() + 60
        while "env_node" not in watcher.get_node_names():
            assert node.poll() is None, f"env_node exited with {node.returncode}:\n{output()}"
            assert time.monotonic() < deadline, "env_node did not join the ROS graph within 60 s"
            time.sleep(0.2)
        time.sleep(3.0)
        assert node.poll() is None, f"env_node exited with {node.returncode} after joining the graph:\n{output()}"
    finally:
        watcher.destroy_node()
        rclpy.try_shutdown(context=context)

    os.killpg(node.pid, signal.SIGINT)
    log = output()
    assert node.returncode == 0, f"env_node exited with {node.returncode} on SIGINT:\n{log}"


# --- pip: console scripts in bin/ -----------------------------------------------------------------


@pytest.fixture(scope="module")
def pip_prefix(tmp_path_factory) -> Path:
    """``pip install .`` of a copy of the checkout into a fresh prefix (no dependencies, no network)."""
    root = tmp_path_factory.mktemp("pip")
    source = copy_checkout(root / "src")
    prefix = root / "prefix"
    command = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--quiet",
        "--no-deps",
        "--no-build-isolation",
        "--no-index",
        # Without it pip uninstalls the editable fear_ros from the running venv before installing into --prefix.
        "--ignore-installed",
        "--prefix",
        str(prefix),
        str(source),
    ]
    result = subprocess.run(command, cwd=root, env=build_env(), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, f"pip install failed:\n{result.stdout}\n{result.stderr}"
    return prefix


def test_pip_puts_console_scripts_in_bin(pip_prefix):
    for name in EXECUTABLES:
        script = pip_prefix / "bin" / name
        assert os.access(script, os.X_OK), f"{script} missing or not executable"
    # What docs/running.md warns about: pip ignores setup.cfg's install_scripts, so `ros2 run` finds no executable.
    assert not (pip_prefix / "lib" / PACKAGE).exists()


def test_pip_installs_ament_index_and_share(pip_prefix):
    """Data files do come along: the prefix is an ament prefix, but without lib/fear_ros/ executables."""
    share = pip_prefix / "share" / PACKAGE
    assert (pip_prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (share / "package.xml").is_file()
    assert {p.name for p in (share / "config").glob("*.yaml")} == source_files("config", "*.yaml")
    assert {p.name for p in (share / "launch").glob("*.launch.py")} == source_files("launch", "*.launch.py")
    assert (pip_prefix / PYTHON_LIB / PACKAGE / "fastdds_discovery.xml").is_file()


@pytest.mark.skipif(not (REPO / "fear_ros/cli.py").exists(), reason="fear_ros/cli.py not written yet")
def test_pip_fear_ros_script_runs(pip_prefix):
    env = build_env(PYTHONPATH=str(pip_prefix / PYTHON_LIB))
    result = subprocess.run(
        [str(pip_prefix / "bin" / "fear-ros"), "--help"],
        env=env,
        cwd=pip_prefix,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr
