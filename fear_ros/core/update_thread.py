"""The fear learners' gradient steps on a second thread, beside the Q update and the env steps (in process).

At every env step but the replica's sync steps, F's update and Q's are independent: the agent reads F
through a replica (SPEC §2) that only changes at a sync step, and the two losses share no parameters.
So in process F's update can run on another core while the agent makes its own and steps the env, as
fear_node does in the pipeline. Only the arithmetic moves: every random draw (the balanced batches,
:meth:`~fear_ros.core.fear.BalancedLearner.pending_batch`) stays on the caller's thread in step order,
and one update is in flight at a time, so a run learns the same, to the last bit, with the thread as
without it (``tests/test_update_thread.py``).

It pays where F's update is milliseconds of kernels that release the GIL: the Atari CNN's forward,
backward and Adam step (~22 ms per update here, BENCHMARKS.md). On CartPole's MLP (~0.3 ms) the hand-off
and the GIL cost more than they save, so ``fear_update_thread`` is off by default.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import torch

from fear_ros.core.gradient_step import PendingUpdate, apply_updates


class UpdateThread:
    """One worker thread making gradient steps in submission order, one batch of updates in flight at a time.

    Args:
        torch_threads: ``torch.set_num_threads`` for the worker (the run's ``torch_threads``).
    """

    def __init__(self, torch_threads: int) -> None:
        self._executor = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="fear-update",
            initializer=torch.set_num_threads,
            initargs=(torch_threads,),
        )
        self._in_flight: Future[None] | None = None

    def start(self, make_updates: Callable[[], Sequence[PendingUpdate]]) -> None:
        """Make ``make_updates()``'s updates (their forward passes too) on the worker, once the previous are made."""
        self.wait()
        self._in_flight = self._executor.submit(lambda: apply_updates(make_updates()))

    def wait(self) -> None:
        """Return once the updates in flight are made (before anything reads or saves the models they change);
        an exception they raised is raised here."""
        in_flight, self._in_flight = self._in_flight, None
        if in_flight is not None:
            in_flight.result()

    def close(self) -> None:
        """Finish the updates in flight and stop the worker."""
        try:
            self.wait()
        finally:
            self._executor.shutdown(wait=True)
