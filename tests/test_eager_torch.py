"""fear_ros's own processes build, train and checkpoint their optimizers without importing torch._dynamo.

Each case runs in a fresh interpreter: the test session itself may have imported torch._dynamo already.
That the learning is unchanged is shown elsewhere: the pipeline tests compare nodes (which skip the
import) with the reference trainer run in the test process (which does not), bit for bit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CARTPOLE = Path(__file__).resolve().parents[1] / "config" / "cartpole.yaml"

#: A short in-process run past learning_starts (Q and F updates, an agent and a fear checkpoint), then
#: a checkpoint load into fresh optimizers; prints whether torch._dynamo got imported.
TRAIN_THEN_CHECK = """
import sys
from pathlib import Path
import torch
from fear_ros.train import main as train
out = Path(sys.argv[1])
code = train(["--config", sys.argv[2], "--steps", "1100", "--out", str(out), "--no-progress"])
assert code == 0
model = torch.nn.Linear(2, 2)
optimizer = torch.optim.Adam(model.parameters())
optimizer.load_state_dict(optimizer.state_dict())
optimizer.zero_grad()
print("dynamo imported:", "torch._dynamo" in sys.modules)
"""


def test_the_trainer_builds_trains_and_checkpoints_without_importing_dynamo(tmp_path):
    command = [sys.executable, "-c", TRAIN_THEN_CHECK, str(tmp_path / "run"), str(CARTPOLE)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "dynamo imported: False" in result.stdout


@pytest.mark.slow
def test_launched_nodes_learn_without_importing_dynamo(tmp_path, ros_env):
    """``fear-ros launch`` as processes: fear_node and agent_node import torch, train, and never torch._dynamo."""
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(CARTPOLE), "--steps", "1100"]
    command += ["--out", str(tmp_path / "run"), "--no-progress"]
    env = {**ros_env, "PYTHONPROFILEIMPORTTIME": "1"}  # every process lists its imports on stderr
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    imported = [
        line.rsplit("|", 1)[-1].strip() for line in result.stderr.splitlines() if line.startswith("import time:")
    ]
    assert imported.count("torch") == 2, "fear_node and agent_node each import torch; env_node does not"
    assert "torch._dynamo" not in imported
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["q_updates"] > 0 and summary["steps"] == 1100


def test_without_the_skip_the_first_optimizer_imports_dynamo():
    """What the skip is for: torch.optim imports torch._dynamo on an optimizer's construction."""
    script = (
        "import sys, torch; torch.optim.Adam(torch.nn.Linear(2, 2).parameters()); print('torch._dynamo' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.stdout.strip() == "True", result.stderr[-2000:]


def test_the_skip_leaves_a_process_that_compiles_alone():
    script = (
        "import torch, torch._dynamo\n"
        "from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods as skip\n"
        "plain = torch.optim.Optimizer.zero_grad.__wrapped__\n"
        "print(skip(), hasattr(plain, '__dynamo_disable'))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.stdout.split() == ["False", "False"], result.stderr[-2000:]
