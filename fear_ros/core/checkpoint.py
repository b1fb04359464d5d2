"""Atomic checkpoint files, read back without unpickling arbitrary objects."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupt or from an incompatible configuration."""


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically: a crash mid-write never destroys the previous checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            torch.save(payload, stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; any failure becomes a clear :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for truncated or foreign files
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path} does not hold a dict")
    return payload


#: File names inside a run directory. The trainer and the ROS nodes write the same two files, so a
#: run started in-process can be resumed by the pipeline and the other way round.
AGENT_CHECKPOINT = "agent.pt"
FEAR_CHECKPOINT = "fear.pt"

#: Payload formats of the two files (checked on load by whoever needs to tell them apart).
AGENT_FORMAT = "fear_ros.agent/1"
FEAR_FORMAT = "fear_ros.fear/1"


def save_fear_checkpoint(run_dir: str | Path, step: int, fear_state: dict, config_document: dict) -> Path:
    """``run_dir/fear.pt``: the danger and safe buffers and the fear model after env step ``step``."""
    payload = {"format": FEAR_FORMAT, "step": step, "fear": fear_state, "config": config_document}
    return save_checkpoint(Path(run_dir) / FEAR_CHECKPOINT, payload)


def save_agent_checkpoint(
    run_dir: str | Path,
    step: int,
    agent_state: dict,
    replica_network_state: dict,
    recorder_state: dict,
    config_document: dict,
) -> Path:
    """``run_dir/agent.pt``: Q-networks, optimiser, replay, the fear replica and the episode metrics."""
    payload = {
        "format": AGENT_FORMAT,
        "step": step,
        "agent": agent_state,
        "fear_replica": replica_network_state,
        "recorder": recorder_state,
        "config": config_document,
    }
    return save_checkpoint(Path(run_dir) / AGENT_CHECKPOINT, payload)
