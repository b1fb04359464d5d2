"""StepTimer: summary.json's steps/s and the times a benchmark reads other processes' CPU between."""

from types import SimpleNamespace

from fear_ros.core import metrics
from fear_ros.core.metrics import StepTimer


def fake_clock(monkeypatch, unix_at_start: float = 1000.0) -> list[float]:
    """``metrics``' clock reads the returned list's last value (perf_counter 10.0 at start)."""
    now = [10.0]
    monkeypatch.setattr(metrics, "time", SimpleNamespace(perf_counter=lambda: now[-1], time=lambda: unix_at_start))
    return now


def test_rates_count_to_the_last_step_not_to_the_call(monkeypatch) -> None:
    """What runs after the last step (the final checkpoint, the result files) is not counted as steps' time."""
    now = fake_clock(monkeypatch)
    timer = StepTimer(0, learning_starts=2)
    for step in range(1, 5):
        now.append(10.0 + step)  # one step per second; learning starts at step 2, t = 12
        timer.tick(step)
    now.append(30.0)  # the checkpoint took 16 s
    rates = timer.rates(4)
    assert rates["steps_per_second"] == 1.0 and rates["steps_per_second_after_learning_starts"] == 1.0
    # perf_counter 10.0 was Unix 1000.0
    assert rates["learning_started_unix_s"] == 1002.0 and rates["last_step_unix_s"] == 1004.0


def test_rates_before_learning_starts_have_no_learning_figures(monkeypatch) -> None:
    now = fake_clock(monkeypatch)
    timer = StepTimer(0, learning_starts=100)
    now.append(12.0)
    timer.tick(1)
    rates = timer.rates(1)
    assert rates["steps_per_second_after_learning_starts"] is None and rates["learning_started_unix_s"] is None
    assert rates["steps_per_second"] == 0.5 and rates["last_step_unix_s"] == 1002.0


def test_a_step_not_ticked_yet_is_counted_to_now(monkeypatch) -> None:
    """An interrupted run's rates(step) for a step the timer has not seen: up to the call, as before."""
    now = fake_clock(monkeypatch)
    timer = StepTimer(0, learning_starts=0)
    now.append(14.0)
    assert timer.rates(2)["steps_per_second"] == 0.5 and timer.rates(2)["last_step_unix_s"] == 1004.0
