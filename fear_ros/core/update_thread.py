"""The fear learners' gradient steps on a second thread, beside the Q update and the env steps (in process).

At every env step but the replica's sync steps, F's update and Q's are independent: the agent reads F
through a replica (SPEC §2) that only changes at a sync step, and the two losses share no parameters.
So in process F's update can run on another core while the agent makes its own and steps the env, as
fear_node does in the pipeline; F(s') of the Q batch (by the replica) runs there too, first, while the
target network runs here. Only the arithmetic moves: every random draw (the balanced batches,
:meth:`~fear_ros.core.fear.BalancedLearner.pending_batch`) stays on the caller's thread in step order,
and one update is in flight at a time, so a run learns the same, to the last bit, with the thread as
without it (``tests/test_update_thread.py``).

It pays where F's update is milliseconds of kernels that release the GIL: the Atari CNN's forward,
backward and Adam step (~22 ms per update here) and F(s') (~7 ms; BENCHMARKS.md). On CartPole's MLP
(~0.3 ms) the hand-off and the GIL cost more than they save, so ``fear_update_thread`` is off by default.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import torch

from fear_ros.core.fear import FearModel
from fear_ros.core.gradient_step import PendingUpdate, apply_updates


class UpdateThread:
    """One worker thread making F's updates in step order, and F(s') for the Q targets ahead of them.

    Per env step: :meth:`start` queues F's updates; the Q update's :meth:`score` hands the worker F(s')
    of its batch and then the queued updates, so the agent gets F(s') while its target network runs;
    :meth:`flush` hands over updates no score took (no Q update due). Every job runs in hand-over order.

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
        self._queued: Callable[[], Sequence[PendingUpdate]] | None = None
        self._in_flight: list[Future[None]] = []

    def start(self, make_updates: Callable[[], Sequence[PendingUpdate]]) -> None:
        """Queue ``make_updates()``'s updates (their forward passes too), once the previous ones are made."""
        self.wait()
        self._queued = make_updates

    def score(self, model: FearModel, states: torch.Tensor) -> Callable[[], torch.Tensor]:
        """``model.score(states)`` on the worker, then the queued updates; the returned call waits for the score.

        ``model`` must not be one the queued updates change (the agent's replica of F, not F).
        """
        make_updates, self._queued = self._queued, None
        scores: Future[torch.Tensor] = Future()

        def score_then_update() -> None:
            try:
                scores.set_result(model.score(states))
            except BaseException as err:  # the caller gets it from the score's result
                scores.set_exception(err)
            if make_updates is not None:
                apply_updates(make_updates())

        self._in_flight.append(self._executor.submit(score_then_update))
        return scores.result

    def flush(self) -> None:
        """Hand the queued updates to the worker now."""
        make_updates, self._queued = self._queued, None
        if make_updates is not None:
            self._in_flight.append(self._executor.submit(lambda: apply_updates(make_updates())))

    def wait(self) -> None:
        """Return once every update handed over or queued is made (before anything reads or saves the models
        they change); an exception one raised is raised here."""
        self.flush()
        in_flight, self._in_flight = self._in_flight, []
        for job in in_flight:
            job.result()

    def close(self) -> None:
        """Finish the updates and stop the worker."""
        try:
            self.wait()
        finally:
            self._executor.shutdown(wait=True)
