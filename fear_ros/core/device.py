"""Torch device selection and per-process thread settings."""

from __future__ import annotations

import torch


def select_device(preference: str = "auto") -> torch.device:
    """'auto' picks CUDA when present, else the CPU; 'cuda' without a GPU is an error, not a silent fallback."""
    if preference == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if preference == "cuda" and not torch.cuda.is_available():
        from fear_ros.config import ConfigError

        raise ConfigError("parameter 'device' = 'cuda' but torch.cuda.is_available() is False")
    return torch.device(preference)


def configure_torch(threads: int) -> None:
    """Fix the intra-op thread count: one thread per process is deterministic and fastest for small nets."""
    torch.set_num_threads(threads)


def fused_if_supported(device: torch.device) -> dict[str, bool]:
    """Optimizer kwargs for the fused Adam kernel (one kernel instead of a Python loop over tensors)."""
    return {"fused": True} if device.type in ("cpu", "cuda") else {}
