"""The live progress bar of a training run (steps, catastrophes so far, lambda_t, recent return)."""

from __future__ import annotations

import sys

from tqdm import tqdm

#: Env steps between two refreshes of the bar's numbers (the recent return is a mean over episodes).
PROGRESS_INTERVAL = 200


class TrainingProgress:
    """A tqdm bar over env steps; silent when disabled (tests, benchmarks)."""

    def __init__(self, total_steps: int, initial: int = 0, enabled: bool = True, description: str = "train") -> None:
        self.bar = tqdm(
            total=total_steps,
            initial=initial,
            desc=description,
            unit="step",
            disable=not enabled,
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=0.5,
        )
        self.position = initial

    def update(self, step: int, catastrophes: int, fear_factor: float, recent_return: float | None) -> None:
        """Move the bar to ``step`` and refresh its numbers."""
        if step > self.position:
            self.bar.update(step - self.position)
            self.position = step
        recent = "n/a" if recent_return is None else f"{recent_return:.3g}"
        self.bar.set_postfix_str(f"catastrophes={catastrophes} λ_t={fear_factor:.3g} return={recent}", refresh=False)

    def close(self) -> None:
        self.bar.close()
