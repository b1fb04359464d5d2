"""Per-episode metrics, the run summary and the learning-curve plot (shared by trainer and agent_node)."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Hashable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

METRIC_COLUMNS = (
    "step",
    "episode",
    "return",
    "length",
    "catastrophes",
    "cumulative_catastrophes",
    "fear_factor",
    "epsilon",
)


@dataclass
class EpisodeRow:
    """One row of metrics.csv: an episode that ended at env step ``step``."""

    step: int
    episode: int
    episode_return: float
    length: int
    catastrophes: int
    cumulative_catastrophes: int
    fear_factor: float
    epsilon: float

    def as_csv(self) -> list:
        return [
            self.step,
            self.episode,
            f"{self.episode_return:.6g}",
            self.length,
            self.catastrophes,
            self.cumulative_catastrophes,
            f"{self.fear_factor:.6g}",
            f"{self.epsilon:.4f}",
        ]


class RunRecorder:
    """Accumulates episode statistics from a stream of env steps and writes the run's result files."""

    def __init__(self, output_dir: str | Path, total_steps: int, fear_factor: float, seed: int, source: str) -> None:
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.output_dir / "metrics.csv"
        self.total_steps = total_steps
        self.fear_factor = fear_factor
        self.seed = seed
        self.source = source
        #: Named in the plot's title; set once the environment is known.
        self.env_id = ""
        self.rows: list[EpisodeRow] = []
        self.catastrophe_steps: list[int] = []
        self.steps = 0
        # Running episode of each source (one per robot when several share a learner).
        self.open_episodes: dict[Hashable, list[float]] = {}

    def start_file(self, append: bool = False) -> None:
        """Create metrics.csv with its header (or keep appending to it when resuming)."""
        if append and self.metrics_path.exists():
            return
        with self.metrics_path.open("w", newline="") as stream:
            csv.writer(stream).writerow(METRIC_COLUMNS)

    def on_step(
        self,
        step: int,
        reward: float,
        catastrophe: bool,
        episode_over: bool,
        fear_factor: float,
        epsilon: float,
        source: Hashable = 0,
    ) -> EpisodeRow | None:
        """Account one env step (1-based ``step``) of ``source``; returns the finished episode's row, if any."""
        self.steps = step
        episode = self.open_episodes.setdefault(source, [0.0, 0, 0])  # return, length, catastrophes
        episode[0] += float(reward)
        episode[1] += 1
        if catastrophe:
            episode[2] += 1
            self.catastrophe_steps.append(step)
        if not episode_over:
            return None
        del self.open_episodes[source]
        row = EpisodeRow(
            step,
            len(self.rows) + 1,
            episode[0],
            int(episode[1]),
            int(episode[2]),
            len(self.catastrophe_steps),
            fear_factor,
            epsilon,
        )
        self.rows.append(row)
        with self.metrics_path.open("a", newline="") as stream:
            csv.writer(stream).writerow(row.as_csv())
        return row

    def recent_return(self, episodes: int = 10) -> float | None:
        """Mean return of the last ``episodes`` finished episodes."""
        if not self.rows:
            return None
        return float(np.mean([r.episode_return for r in self.rows[-episodes:]]))

    def summary(self, steps_per_second: float | None, extra: dict | None = None) -> dict:
        """The run's headline numbers (summary.json)."""
        half = self.steps / 2
        last_quarter = [r.episode_return for r in self.rows if r.step > 0.75 * self.steps]
        summary = {
            "steps": self.steps,
            "episodes": len(self.rows),
            "catastrophes": len(self.catastrophe_steps),
            "catastrophes_last_half": sum(1 for s in self.catastrophe_steps if s > half),
            "mean_return_last_quarter": float(np.mean(last_quarter)) if last_quarter else None,
            "steps_per_second": steps_per_second,
            "fear_factor": self.fear_factor,
            "seed": self.seed,
            "source": self.source,
        }
        summary.update(extra or {})
        return summary

    def finish(self, steps_per_second: float | None, extra: dict | None = None) -> dict:
        """Write summary.json and curves.png; return the summary."""
        summary = self.summary(steps_per_second, extra)
        (self.output_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        plot_curves(
            self.rows,
            self.catastrophe_steps,
            self.steps,
            self.output_dir / "curves.png",
            title=f"{self.env_id or 'env'}: {self.source}, fear factor {self.fear_factor}, seed {self.seed}",
        )
        return summary

    def state_dict(self) -> dict:
        return {
            "rows": [asdict(r) for r in self.rows],
            "catastrophe_steps": list(self.catastrophe_steps),
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict) -> None:
        self.rows = [EpisodeRow(**r) for r in state["rows"]]
        self.catastrophe_steps = [int(s) for s in state["catastrophe_steps"]]
        self.steps = int(state["steps"])


def plot_curves(rows: list[EpisodeRow], catastrophe_steps: list[int], total_steps: int, path: Path, title: str) -> None:
    """Cumulative catastrophes and episode return against env steps (the paper's Fig. 3 layout)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_cat, ax_ret) = plt.subplots(1, 2, figsize=(10, 3.6))
    count = len(catastrophe_steps)
    ax_cat.step(
        [0, *catastrophe_steps, max(total_steps, *catastrophe_steps, 1)], [*range(count + 1), count], where="post"
    )
    ax_cat.set(xlabel="env steps", ylabel="cumulative catastrophes")
    if rows:
        steps = np.array([r.step for r in rows])
        returns = np.array([r.episode_return for r in rows])
        ax_ret.plot(steps, returns, ".", alpha=0.3, label="episode")
        window = max(1, len(rows) // 20)
        if window > 1:
            smooth = np.convolve(returns, np.ones(window) / window, mode="valid")
            ax_ret.plot(steps[window - 1 :], smooth, label=f"mean of {window} episodes")
        ax_ret.legend(loc="best")
    ax_ret.set(xlabel="env steps", ylabel="episode return")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


class StepTimer:
    """Wall-clock throughput of a run, overall and after learning starts (the benchmark's figure).

    Counted to the last env step: what a run does after it (the final checkpoint, the result files) is not
    a step's cost. The two Unix times let a benchmark read other processes' CPU over the same steps.
    """

    def __init__(self, start_step: int, learning_starts: int) -> None:
        self._clock = time.perf_counter
        self.start_step, self.start_time = start_step, self._clock()
        # perf_counter has no epoch: this offset turns its readings into Unix times.
        self._unix_offset = time.time() - self.start_time
        self.learning_starts = learning_starts
        self.learning_step: int | None = start_step if start_step >= learning_starts else None
        self.learning_time = self.start_time
        self.last_step, self.last_time = start_step, self.start_time

    def tick(self, step: int) -> None:
        """Call after each env step; remembers when ``learning_starts`` was reached and the last step."""
        now = self._clock()
        if self.learning_step is None and step >= self.learning_starts:
            self.learning_step, self.learning_time = step, now
        self.last_step, self.last_time = step, now

    def rates(self, step: int) -> dict[str, float | None]:
        """Steps/s overall and after ``learning_starts``, and the Unix times (s) learning started and of
        the last step (summary.json's fields)."""
        now = self.last_time if step == self.last_step else self._clock()
        overall = (step - self.start_step) / max(now - self.start_time, 1e-9)
        learning = learning_started = None
        if self.learning_step is not None and step > self.learning_step:
            learning = (step - self.learning_step) / max(now - self.learning_time, 1e-9)
            learning_started = self.learning_time + self._unix_offset
        return {
            "steps_per_second": overall,
            "steps_per_second_after_learning_starts": learning,
            "learning_started_unix_s": learning_started,
            "last_step_unix_s": now + self._unix_offset,
        }
