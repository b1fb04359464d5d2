"""Step schedules: exploration rate epsilon and the phased-in fear factor lambda_t."""

from __future__ import annotations


def linear_schedule(step: int, start: float, end: float, duration: int) -> float:
    """Interpolate linearly from ``start`` at step 0 to ``end`` at ``duration``, constant after."""
    if duration <= 0:
        return end
    fraction = min(max(step, 0) / duration, 1.0)
    return start + fraction * (end - start)


def phased_fear_factor(step: int, fear_factor: float, phase_in_steps: int) -> float:
    """lambda_t = min(lambda, lambda * t / k_lambda) (Algorithm 1, line 11)."""
    if phase_in_steps <= 0:
        return fear_factor
    return min(fear_factor, fear_factor * max(step, 0) / phase_in_steps)


def is_due(step: int, interval: int) -> bool:
    """True on steps that are positive multiples of ``interval`` (periodic work: syncs, snapshots)."""
    return interval > 0 and step > 0 and step % interval == 0
