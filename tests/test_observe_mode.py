"""Observe mode: fear learns F(s) and F(s, u) from a robot that something else drives.

Unit level, :class:`ObserveStepper` by hand: records carry the command executed since the previous
tick, stale ticks are never labelled and close the segment, a catastrophe between ticks ends the
segment and nothing is recorded until its signal clears. End to end (slow): robot_sim_node driven by
wander_node, fear_node in observe mode from config/robot_sim_observe.yaml, no agent: after the run
D_D holds the windows before the wander controller's crashes, and F(s, u) at those states ranks
driving on above turning in place.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
from fear_ros.core.command_fear import CommandEncoding, CommandFearModel, split_inputs
from fear_ros.core.observe import ObserveStepper, is_replaced
from fear_ros.records import ExecutedCommand, StepEvent

CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim_observe.yaml"
FORWARD, LEFT = (0.25, 0.0), (0.0, 1.5)


def state(value: float) -> np.ndarray:
    return np.array([value], np.float32)


def test_fresh_ticks_make_records_carrying_the_command_executed_since_the_previous_tick():
    stepper = ObserveStepper()
    first = stepper.tick(state(1.0), FORWARD, False, True)
    second = stepper.tick(state(2.0), LEFT, False, True)
    assert (first.event, first.command) == (StepEvent.RESET, None)  # a segment starts: nothing executed yet
    assert (second.event, second.command) == (StepEvent.STEP, ExecutedCommand(twist=LEFT))
    assert second.observation[0] == 2.0 and stepper.counters.recorded_ticks == 2


def test_a_tick_whose_command_a_shield_replaced_says_so_in_its_record():
    stepper = ObserveStepper()
    stepper.tick(state(1.0), FORWARD, False, True)
    record = stepper.tick(state(2.0), (0.0, 0.0), False, True, replaced=True)
    assert record.command == ExecutedCommand(twist=(0.0, 0.0), replaced=True)
    crash = stepper.tick(state(3.0), (-0.1, 0.0), True, False, replaced=True)
    assert crash.command == ExecutedCommand(twist=(-0.1, 0.0), replaced=True) and crash.catastrophe
    assert stepper.counters.replaced_ticks == 1  # the crash tick is counted as a catastrophe, not a recorded tick


@pytest.mark.parametrize(
    ("executed", "requests", "age_ns", "replaced"),
    [
        (FORWARD, [LEFT, FORWARD], 0, False),  # the newest request, passed through
        (FORWARD, [FORWARD, LEFT], 0, False),  # the one before: the filter's output lags its input
        ((0.125, 0.0), [FORWARD, FORWARD], 0, True),  # slowed down
        ((0.0, 0.0), [FORWARD], 0, True),  # stopped
        ((0.0, 0.0), [FORWARD], 10**9, False),  # the controller went quiet: a stop is what it asks for now
        (FORWARD, [FORWARD], 10**9, True),  # ... and anything else is the filter's (or nobody's) doing
        (FORWARD, [], 0, False),  # no request ever heard: no filter known
    ],
)
def test_a_command_is_replaced_when_it_is_not_what_the_controller_asked_for(executed, requests, age_ns, replaced):
    assert is_replaced(executed, requests, age_ns, timeout_ns=500_000_000) is replaced


def test_ticks_before_the_first_state_wait_and_label_nothing():
    stepper = ObserveStepper()
    assert stepper.tick(None, FORWARD, False, True) is None
    assert stepper.counters.waiting_ticks == 1 and stepper.counters.stale_ticks == 0


def test_a_stale_tick_closes_the_segment_unlabelled_and_the_next_fresh_tick_starts_anew():
    stepper = ObserveStepper()
    stepper.tick(state(1.0), FORWARD, False, True)
    stepper.tick(state(2.0), FORWARD, False, True)
    closed = stepper.tick(None, FORWARD, False, True)
    assert closed.event == StepEvent.TRUNCATED and closed.observation[0] == 2.0  # the last fresh state, never a new one
    assert stepper.tick(None, FORWARD, False, True) is None  # still stale: nothing more
    restarted = stepper.tick(state(3.0), LEFT, False, True)
    assert (restarted.event, restarted.command) == (StepEvent.RESET, None)  # no pair spans the gap
    assert stepper.counters.broken_chains == 1 and stepper.counters.stale_ticks == 2


def test_a_catastrophe_ends_the_segment_and_nothing_is_recorded_until_its_signal_clears():
    stepper = ObserveStepper()
    stepper.tick(state(1.0), FORWARD, False, True)
    crash = stepper.tick(state(1.5), FORWARD, True, False)
    assert (crash.event, crash.catastrophe) == (StepEvent.TERMINATED, True)
    assert crash.command == ExecutedCommand(twist=FORWARD)
    assert stepper.tick(state(1.5), (0.0, 0.0), False, False) is None  # the robot sits in the wall
    assert stepper.tick(state(1.5), (0.0, 0.0), False, False) is None
    reset = stepper.tick(state(7.0), FORWARD, False, True)  # the bumper cleared: the robot was reset
    assert reset.event == StepEvent.RESET and reset.observation[0] == 7.0
    assert stepper.counters.resetting_ticks == 2 and stepper.counters.catastrophes == 1


def test_a_catastrophe_latched_during_a_stale_tick_is_reported_with_the_last_fresh_state():
    stepper = ObserveStepper()
    stepper.tick(state(1.0), FORWARD, False, True)
    crash = stepper.tick(None, FORWARD, True, False)
    assert crash.catastrophe and crash.observation[0] == 1.0 and crash.command == ExecutedCommand(twist=FORWARD)


# --- end to end: robot_sim_node + wander_node + fear_node, no agent --------------------------------

#: Observed ticks (10 Hz of sim time): 400 s of wandering, about a dozen crashes for seed 0.
TICKS = 4000
#: robot_sim_node's speed-up: 100 sim steps per wall second.
REAL_TIME_FACTOR = 10.0


def observe_params(tmp_path: Path) -> Path:
    document = yaml.safe_load(CONFIG.read_text())
    document["/**/robot_sim_node"]["ros__parameters"]["real_time_factor"] = REAL_TIME_FACTOR
    fear = document["/**/fear_node"]["ros__parameters"]
    fear.update(observe_ticks=TICKS, output_dir=str(tmp_path / "run"), fear_checkpoint_interval=0)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.mark.slow
def test_fear_learns_from_a_controller_that_knows_nothing_about_fear(tmp_path, processes):
    params = observe_params(tmp_path)
    args = ["--ros-args", "--params-file", str(params)]
    for node in ("robot_sim_node", "wander_node"):
        processes([sys.executable, "-m", f"fear_ros.nodes.{node}", *args], stdout=subprocess.DEVNULL)
    fear = processes(
        [sys.executable, "-m", "fear_ros.nodes.fear_node", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output, _ = fear.communicate(timeout=300)  # it exits by itself after TICKS observed ticks
    assert fear.returncode == 0, output[-3000:]
    assert f"after {TICKS} observed ticks" in output, output[-3000:]

    payload = load_checkpoint(tmp_path / "run" / FEAR_CHECKPOINT)
    fear_counts = payload["fear"]["buffers"]["counts"]
    command = payload["command_fear"]
    catastrophes = command["buffers"]["counts"]["catastrophes"]
    assert catastrophes >= 5, fear_counts  # the wander controller does crash
    # F(s) counts every crash; F(s, u) those with a pair before them, not a crash right after a stale gap
    # (on a loaded machine ticks go stale more often: 70 of 104 paired at load 9 on 2 cores).
    unpaired = fear_counts["catastrophes"] - catastrophes
    assert 0 <= unpaired <= fear_counts["catastrophes"] / 2
    # k_r = 10 pairs before each crash (fewer only when a segment was shorter), all labelled dangerous.
    danger_labelled = command["buffers"]["counts"]["danger"]
    assert 5 * catastrophes <= danger_labelled <= 10 * catastrophes
    assert danger_labelled <= fear_counts["danger"] <= danger_labelled + 10 * unpaired + 30
    assert command["updates"] > 1000

    encoding = CommandEncoding.twist(0.5, 2.0)
    model = CommandFearModel(30, encoding, [128], 1e-3, 0, torch.device("cpu"))
    model.load_state_dict(command["model"])
    danger_rows = command["buffers"]["danger"]["states"].numpy()
    states, encoded = split_inputs(danger_rows, 30)
    # The pre-crash pairs are the wander controller's: mostly driving forward into the obstacle.
    assert np.mean(encoded[:, 0] > 0) > 0.5
    forward = model.score(states, np.tile(FORWARD, (len(states), 1)))
    turn = model.score(states, np.tile(LEFT, (len(states), 1)))
    # At the states right before crashes, driving on is judged more dangerous than turning in place, at a
    # clear majority of them: a sign test, since both scores saturate near 1 on the last ticks before a crash
    # and squeeze the means together (one CI run: means 0.918 vs 0.871, yet forward ranked above turning at
    # 76 % of 583 states, 12 standard deviations above a coin's 50 %; other runs 86 %, 99.5 % and 69 %: the
    # three processes' timing decides which ticks are sampled). The gap is modest: wander rarely turns near an
    # obstacle without driving into it within k_r ticks, so few near-wall turns are labelled safe.
    ranked_above = float(np.mean(forward > turn))
    assert ranked_above >= 0.6, (ranked_above, len(states), forward.mean(), turn.mean())
    assert forward.mean() > turn.mean(), (forward.mean(), turn.mean())
    assert np.mean(forward > turn) > 0.6
    # And F(s, u) tells those states from held-out safe ones (never trained on): 0.90 vs 0.11 for seed 0.
    safe_states, _ = split_inputs(command["buffers"]["safe_holdout"]["states"].numpy(), 30)
    assert forward.mean() > model.score(safe_states, np.tile(FORWARD, (len(safe_states), 1))).mean() + 0.5
