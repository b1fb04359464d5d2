"""The plan of a bag replay through the nodes (``fear-ros replay --lockstep/--realtime``): bag_env_node and fear_node.

Validated like a run (:mod:`fear_ros.run_plan`), and started the same way; nothing is written here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fear_ros.config import ExperimentConfig, ParameterFile, parameter_file_from_dict
from fear_ros.run_plan import PARAMS_FILE, NodeSpec, RunPlan, RunRequest, check_writable


@dataclass(frozen=True)
class ReplayRequest:
    """``fear-ros replay --lockstep/--realtime``: a bag through bag_env_node and fear_node."""

    bag: str
    """Bag folder to replay."""
    output_dir: str
    """Where params.yaml, danger.csv, danger.png (and fear_node's files) go."""
    bag_input: dict[str, Any]
    """The bag's topics and pairing (``BagInput`` fields)."""
    mode: str = "lockstep"
    """'lockstep' (next record once its danger arrived) or 'realtime' (recorded timing)."""
    rate: float = 1.0
    """Realtime: replay speed relative to the recording."""
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    """The fear settings (from the checkpoint, or a config)."""
    fear_checkpoint: str | None = None
    """fear_node starts from this fear.pt."""
    frozen_warmup_steps: int | None = None
    """Set: fear_node's warm-up, so it does not train while it replays (evaluation)."""


def plan_replay(request: ReplayRequest) -> RunPlan:
    """The nodes and parameter file of a replay through the nodes (validated like a run; writes nothing)."""
    output_dir = Path(request.output_dir).resolve()
    check_writable(output_dir)
    experiment = request.experiment
    fear = experiment.fear
    if request.frozen_warmup_steps is not None:
        fear = dataclasses.replace(fear, fear_warmup_steps=request.frozen_warmup_steps)
    fear_node = dataclasses.replace(
        experiment.fear_node,
        output_dir=str(output_dir / "fear_node"),
        fear_checkpoint_interval=0,
        initial_fear_checkpoint=str(Path(request.fear_checkpoint).resolve()) if request.fear_checkpoint else "",
    )
    bag_env_node = {
        "bag_path": str(Path(request.bag).resolve()),
        "mode": request.mode,
        "rate": float(request.rate),
        "danger_log_path": str(output_dir / "danger.csv"),
        **request.bag_input,
    }
    document = ParameterFile(
        dataclasses.replace(experiment, fear=fear, fear_node=fear_node), {"bag_env_node": bag_env_node}
    ).to_dict()
    parameters = parameter_file_from_dict(document)  # checks the bag_env_node section like any other
    params_path = output_dir / PARAMS_FILE
    nodes = [NodeSpec("bag_env_node", "", params_path), NodeSpec("fear_node", "", params_path)]
    return RunPlan(RunRequest(None, str(output_dir)), parameters, output_dir, nodes, {params_path: document})
