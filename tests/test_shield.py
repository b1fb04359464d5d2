"""The run-time shield's rule with hand-made F(s, u): pass, nearest safe, least dangerous, hysteresis, fail-safes."""

from dataclasses import replace

import numpy as np
import pytest

from fear_ros.core.shield import Reason, Shield, ShieldOptions, twist_commands
from fear_ros.core.shield_commands import DiscreteActions, is_escape_motion

# Thresholds 0.5 on / 0.3 off; twists divided by 0.5 m/s and 1.0 rad/s; one slower candidate (x 0.5).
OPTIONS = ShieldOptions(
    on_threshold=0.5,
    off_threshold=0.3,
    max_state_age_s=0.2,
    cmd_timeout_s=0.5,
    max_linear_x=0.5,
    max_angular_z=1.0,
    scale_factors=[0.5],
    rotation_speed=0.5,
    reverse_speed=0.1,
)
STATE = np.array([1.0], np.float32)
MS = 1_000_000  # ns
# The request (0.4 m/s, 0.2 rad/s) and its candidates, in the order the shield generates them.
FORWARD = (0.4, 0.2)
SLOWER, LEFT, RIGHT, REVERSE, STOP = (0.2, 0.1), (0.0, 0.5), (0.0, -0.5), (-0.1, 0.0), (0.0, 0.0)


def scorer(dangers: dict, default: float = 0.0):
    """F(s, u) from a table keyed by the command: a (linear_x, angular_z) tuple or an action index."""

    def score(state: np.ndarray, commands: np.ndarray) -> np.ndarray:
        keys = [int(c) if c.ndim == 0 else tuple(round(float(v), 9) for v in c) for c in commands]
        return np.array([dangers.get(key, default) for key in keys])

    return score


def twist_shield(**changes) -> Shield:
    options = replace(OPTIONS, **changes)
    return Shield(options, twist_commands(options))


def fresh_step(shield: Shield, dangers: dict, command=FORWARD, now_ns: int = 0):
    """A request, state and model that are all fresh at ``now_ns``."""
    return shield.step(now_ns, command, now_ns, STATE, now_ns, scorer(dangers))


def sent(outcome) -> tuple:
    return tuple(float(v) for v in np.atleast_1d(outcome.command))


def test_twist_candidates_are_slower_rotations_reverse_stop_with_an_escape():
    space = twist_commands(OPTIONS)
    candidates = space.candidates(np.array(FORWARD))
    assert [tuple(c) for c in candidates] == [SLOWER, LEFT, RIGHT, REVERSE, STOP]
    assert any(is_escape_motion(*c) for c in candidates)
    # Stopped: the slower request and stop equal the request and are dropped; the escapes remain.
    assert [tuple(c) for c in space.candidates(np.zeros(2))] == [LEFT, RIGHT, REVERSE]


def test_twist_distance_is_euclidean_after_dividing_by_the_limits():
    space = twist_commands(OPTIONS)
    commands = np.array([FORWARD, SLOWER, LEFT, RIGHT, REVERSE, STOP])
    # FORWARD is (0.8, 0.2) normalised; e.g. LEFT (0, 0.5): sqrt(0.8^2 + 0.3^2) = sqrt(0.73).
    expected = np.sqrt([0.0, 0.17, 0.73, 1.13, 1.04, 0.68])
    np.testing.assert_allclose(space.distances(np.array(FORWARD), commands), expected)


def test_scored_rows_are_the_request_its_candidates_and_their_distances_bit_for_bit():
    space = twist_commands(replace(OPTIONS, scale_factors=[0.75, 0.5, 0.25]))
    rng = np.random.default_rng(0)
    # Random requests, and those whose candidates repeat: stopped, a rotation or the reverse asked for.
    requests = [*rng.uniform(-1.0, 1.0, size=(50, 2)), (0.0, 0.0), LEFT, RIGHT, REVERSE, (-0.0, 0.5)]
    for request in map(np.array, requests):
        commands, distances = space.scored_rows(request)
        candidates = space.candidates(request)
        assert np.array_equal(commands, np.concatenate([request[np.newaxis], candidates]))
        assert np.array_equal(distances, np.linalg.norm((commands - request) / space.limits, axis=1))
        assert len({tuple(row) for row in commands.tolist()}) == len(commands)  # no repeats
    discrete = DiscreteActions.from_twist_table([[0.5, 0.0], [0.0, 1.0], [0.0, 0.0]])
    commands, distances = discrete.scored_rows(np.int64(1))
    assert commands.tolist() == [1, 0, 2] and np.array_equal(distances, discrete.distances(np.int64(1), commands))


def test_steer_rates_add_the_request_turning_more_and_less_at_its_own_speed():
    """Steered candidates come first, keep the request's speed and clip the turn rate to max_angular_z."""
    space = twist_commands(replace(OPTIONS, steer_rates=[0.5, 1.0]))
    steered = [(0.4, 0.7), (0.4, -0.3), (0.4, 1.0), (0.4, -0.8)]  # 0.2 + 1.0 clipped to the 1.0 rad/s limit
    candidates = space.candidates(np.array(FORWARD))
    np.testing.assert_allclose(candidates, [*steered, SLOWER, LEFT, RIGHT, REVERSE, STOP], atol=1e-12)
    # With the slowed request unsafe, steering away at full speed is nearer than turning in place or stopping.
    dangers = {FORWARD: 0.9, SLOWER: 0.9, (0.4, 0.7): 0.9, (0.4, -0.3): 0.1, (0.4, 1.0): 0.0, (0.4, -0.8): 0.0}
    shield = Shield(replace(OPTIONS, steer_rates=[0.5, 1.0]), space)
    outcome = fresh_step(shield, dangers)
    assert outcome.decision.reason is Reason.REPLACED
    np.testing.assert_allclose(sent(outcome), (0.4, -0.3), atol=1e-12)


def test_candidate_twists_replace_the_scaled_and_steered_copies_and_keep_the_escapes():
    """A table agent's twists as candidates: a replacement is a command the agent can store, or an escape."""
    table = [[0.25, 0.75], [0.25, 0.0], [0.25, -0.75]]
    options = replace(OPTIONS, steer_rates=[0.5], candidate_twists=str(table))
    space = twist_commands(options)
    request = (0.25, 0.0)  # the table's own forward entry: dropped from its candidates as a repeat
    candidates = [tuple(c) for c in space.candidates(np.array(request))]
    assert candidates == [(0.25, 0.75), (0.25, -0.75), LEFT, RIGHT, REVERSE, STOP]
    shield = Shield(options, space)
    dangers = {request: 0.9, (0.25, 0.75): 0.8, (0.25, -0.75): 0.1}
    outcome = fresh_step(shield, dangers, command=request)
    assert outcome.decision.reason is Reason.REPLACED and sent(outcome) == STOP  # safe and nearer (0.5 < 0.75)
    outcome = shield.step(1, request, 1, STATE, 1, scorer(dangers, default=0.9))  # every escape dangerous
    assert outcome.decision.reason is Reason.REPLACED and sent(outcome) == (0.25, -0.75)


def test_at_or_under_the_threshold_the_command_passes_unchanged():
    shield = twist_shield()
    for danger in (0.1, 0.5):  # 0.5 is the on threshold itself: "at or under" passes
        outcome = fresh_step(shield, {FORWARD: danger}, command=[0.4, 0.2])
        assert outcome.decision.reason is Reason.PASS and sent(outcome) == FORWARD
        assert outcome.requested_danger == danger and not outcome.engaged
    assert (shield.counters.passes, shield.counters.interventions) == (2, 0)


def test_a_dangerous_command_is_replaced_by_the_nearest_safe_candidate():
    outcome = fresh_step(twist_shield(), {FORWARD: 0.9, SLOWER: 0.25, LEFT: 0.1, STOP: 0.0})
    assert outcome.decision.reason is Reason.REPLACED and sent(outcome) == SLOWER  # distance 0.41, safe
    # Slower unsafe (0.4 > off 0.3), stop unsafe: LEFT (0.85) is nearer than the safer REVERSE (1.02).
    dangers = {FORWARD: 0.9, SLOWER: 0.4, LEFT: 0.2, RIGHT: 0.2, REVERSE: 0.05, STOP: 0.35}
    outcome = fresh_step(twist_shield(), dangers)
    assert outcome.decision.reason is Reason.REPLACED and sent(outcome) == LEFT
    assert outcome.decision.danger == 0.2 and outcome.requested_danger == 0.9


def test_a_safe_candidate_must_be_under_the_off_threshold_not_just_the_on_threshold():
    dangers = {FORWARD: 0.9, SLOWER: 0.45, LEFT: 0.3, RIGHT: 0.6, REVERSE: 0.6, STOP: 0.6}
    outcome = fresh_step(twist_shield(), dangers)
    assert sent(outcome) == LEFT  # SLOWER is under 0.5 but over 0.3; LEFT at exactly 0.3 is safe


def test_when_nothing_is_safe_the_least_dangerous_is_sent():
    dangers = {FORWARD: 0.9, SLOWER: 0.8, LEFT: 0.6, RIGHT: 0.7, REVERSE: 0.5, STOP: 0.55}
    shield = twist_shield()
    outcome = fresh_step(shield, dangers)
    assert outcome.decision.reason is Reason.FALLBACK_LEAST_DANGEROUS and sent(outcome) == REVERSE
    assert outcome.decision.danger == 0.5
    assert (shield.counters.interventions, shield.counters.fallbacks) == (1, 1)


def test_a_nan_candidate_is_never_chosen():
    dangers = {FORWARD: 0.9, SLOWER: float("nan"), LEFT: 0.2, RIGHT: 0.2, REVERSE: 0.2, STOP: float("inf")}
    assert sent(fresh_step(twist_shield(), dangers)) == LEFT  # SLOWER and STOP are nearer, but not finite


def test_stopped_next_to_an_obstacle_the_robot_can_still_escape():
    wall = {FORWARD: 0.95, SLOWER: 0.9, STOP: 0.7, LEFT: 0.35, RIGHT: 0.45, REVERSE: 0.6}
    shield = twist_shield()
    # Forward is worst and stop is dangerous too: the least dangerous escape (LEFT), not a freeze.
    outcome = fresh_step(shield, wall, now_ns=0)
    assert outcome.decision.reason is Reason.FALLBACK_LEAST_DANGEROUS and sent(outcome) == LEFT
    # An escape the agent asks for itself passes although the state is dangerous (stop is 0.7).
    stopped_shield = twist_shield()
    assert sent(fresh_step(stopped_shield, wall, command=LEFT)) == LEFT
    assert sent(fresh_step(twist_shield(mode="stop_only"), wall, command=LEFT)) == LEFT
    # Turned away from the wall, forward is safe again and passes: the robot is not held forever.
    outcome = fresh_step(shield, {FORWARD: 0.1}, now_ns=100 * MS)
    assert outcome.decision.reason is Reason.PASS and sent(outcome) == FORWARD


def test_after_escape_after_stops_stops_a_safe_motion_beats_stopping_again_until_a_request_passes():
    # A controller that ignores the wall keeps asking for FORWARD; STOP is the nearest safe candidate.
    wall = {FORWARD: 0.9, SLOWER: 0.9, STOP: 0.0, LEFT: 0.2, RIGHT: 0.25, REVERSE: 0.2}
    shield = twist_shield(escape_after_stops=2)
    assert [sent(fresh_step(shield, wall, now_ns=i * MS)) for i in range(5)] == [STOP, STOP, LEFT, LEFT, LEFT]
    assert sent(fresh_step(shield, {FORWARD: 0.1}, now_ns=5 * MS)) == FORWARD  # turned away: passes
    assert sent(fresh_step(shield, wall, now_ns=6 * MS)) == STOP  # the count starts again
    # Nothing moving is safe: after the stops, the least dangerous way out, not stop for ever.
    boxed_in = {**wall, LEFT: 0.8, RIGHT: 0.7, REVERSE: 0.85}
    assert [sent(fresh_step(shield, boxed_in, now_ns=(7 + i) * MS)) for i in range(4)] == [STOP, RIGHT, RIGHT, RIGHT]
    # ... unless every way out is more dangerous than the request itself: then stop stays.
    shield = twist_shield(escape_after_stops=2)
    walled_in = {**boxed_in, LEFT: 0.95, RIGHT: 0.95, REVERSE: 0.95}
    assert {sent(fresh_step(shield, walled_in, now_ns=(20 + i) * MS)) for i in range(4)} == {STOP}
    # 0: always the nearest safe candidate.
    nearest = twist_shield(escape_after_stops=0)
    assert {sent(fresh_step(nearest, wall, now_ns=i * MS)) for i in range(5)} == {STOP}


def test_hysteresis_ignores_noise_between_the_thresholds():
    shield = twist_shield()
    rest = {SLOWER: 0.1}  # a safe replacement is always there
    reasons = []
    for tick, danger in enumerate((0.45, 0.6, 0.45, 0.35, 0.45, 0.3, 0.45, 0.5, 0.55)):
        reasons.append(fresh_step(shield, {FORWARD: danger, **rest}, now_ns=tick * MS).decision.reason)
    P, R = Reason.PASS, Reason.REPLACED
    # Off: 0.45 passes. On at 0.6, held through 0.45, 0.35, 0.45 (> 0.3); off at 0.3; 0.45, 0.5 pass; on at 0.55.
    assert reasons == [P, R, R, R, R, P, P, P, R]
    assert shield.counters.engagements == 2 and shield.counters.replaced == 5


def test_minimum_hold_in_ticks():
    shield = twist_shield(min_hold_ticks=3)
    reasons = [fresh_step(shield, {FORWARD: d, SLOWER: 0.1}).decision.reason for d in (0.6, 0.1, 0.1, 0.1)]
    assert reasons == [Reason.REPLACED] * 3 + [Reason.PASS]


def test_minimum_hold_in_time():
    shield = twist_shield(min_hold_s=0.2)
    times_ms = (0, 100, 199, 200)
    reasons = [fresh_step(shield, {FORWARD: 0.6 if t == 0 else 0.1}, now_ns=t * MS).decision.reason for t in times_ms]
    assert reasons == [Reason.REPLACED] * 3 + [Reason.PASS]


def test_observe_mode_passes_everything_and_reports_what_it_would_do():
    shield = twist_shield(mode="observe")
    outcome = fresh_step(shield, {FORWARD: 0.9, SLOWER: 0.1})
    assert sent(outcome) == FORWARD and outcome.engaged
    assert outcome.decision.reason is Reason.REPLACED and tuple(outcome.decision.command) == SLOWER
    stale = shield.step(1000 * MS, FORWARD, 1000 * MS, STATE, 0, scorer({}))
    assert sent(stale) == FORWARD and stale.decision.reason is Reason.FAIL_SAFE_STALE_STATE
    assert "observe" in stale.warning
    # A timed-out command is not passed on, even when observing.
    timed_out = shield.step(2000 * MS, FORWARD, 0, STATE, 2000 * MS, scorer({}))
    assert sent(timed_out) == STOP and timed_out.decision.reason is Reason.FAIL_SAFE_COMMAND_TIMEOUT
    assert shield.counters.interventions == 1 and shield.counters.replaced == 1


def test_stop_only_mode_sends_the_safe_command_instead_of_a_dangerous_one():
    shield = twist_shield(mode="stop_only")
    outcome = fresh_step(shield, {FORWARD: 0.9, SLOWER: 0.1, STOP: 0.4})
    assert outcome.decision.reason is Reason.STOP and sent(outcome) == STOP and outcome.decision.danger == 0.4
    assert fresh_step(shield, {FORWARD: 0.2}).decision.reason is Reason.PASS
    assert (shield.counters.stops, shield.counters.passes) == (1, 1)


@pytest.mark.parametrize(
    ("now_ms", "command", "command_ms", "state", "state_ms", "has_model", "reason"),
    [
        (1000, None, None, STATE, 1000, True, Reason.FAIL_SAFE_COMMAND_TIMEOUT),  # no command yet
        (1000, FORWARD, 499, STATE, 1000, True, Reason.FAIL_SAFE_COMMAND_TIMEOUT),  # 501 ms > 500 ms
        (1000, FORWARD, 1000, STATE, 1000, False, Reason.FAIL_SAFE_NO_MODEL),
        (1000, FORWARD, 1000, None, None, True, Reason.FAIL_SAFE_MISSING_STATE),
        (1000, FORWARD, 1000, STATE, 799, True, Reason.FAIL_SAFE_STALE_STATE),  # 201 ms > 200 ms
    ],
)
def test_each_fail_safe_sends_the_safe_command(now_ms, command, command_ms, state, state_ms, has_model, reason):
    shield = twist_shield()
    score = scorer({FORWARD: 0.0}) if has_model else None
    command_ns = None if command_ms is None else command_ms * MS
    state_ns = None if state_ms is None else state_ms * MS
    outcome = shield.step(now_ms * MS, command, command_ns, state, state_ns, score)
    assert outcome.decision.reason is reason and reason.is_fail_safe and sent(outcome) == STOP
    assert shield.counters.fail_safe_ticks == {reason: 1} and outcome.warning.startswith(f"shield {reason.value}")


def test_ages_at_the_limits_and_stamps_in_the_future_are_fresh():
    shield = twist_shield()
    at_limits = shield.step(1000 * MS, FORWARD, 500 * MS, STATE, 800 * MS, scorer({}))
    future = shield.step(1000 * MS, FORWARD, 1100 * MS, STATE, 1100 * MS, scorer({}))
    assert at_limits.decision.reason is Reason.PASS and future.decision.reason is Reason.PASS


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_score_of_the_request_fails_safe(bad):
    shield = twist_shield()
    outcome = fresh_step(shield, {FORWARD: bad, SLOWER: 0.0})
    assert outcome.decision.reason is Reason.FAIL_SAFE_NAN_SCORE and sent(outcome) == STOP


def test_a_fail_safe_is_warned_once_per_episode():
    shield = twist_shield()
    stale = [shield.step(t * MS, FORWARD, t * MS, STATE, 0, scorer({})) for t in (300, 400, 500)]
    assert [o.warning is not None for o in stale] == [True, False, False]
    assert fresh_step(shield, {}, now_ns=600 * MS).decision.reason is Reason.PASS  # the episode ends
    again = shield.step(900 * MS, FORWARD, 900 * MS, STATE, 600 * MS, scorer({}))
    no_model = shield.step(900 * MS, FORWARD, 900 * MS, STATE, 900 * MS, None)  # another cause: a new episode
    assert again.warning is not None and no_model.warning is not None
    counters = shield.counters
    assert counters.fail_safe_ticks == {Reason.FAIL_SAFE_STALE_STATE: 4, Reason.FAIL_SAFE_NO_MODEL: 1}
    assert counters.fail_safe_episodes == {Reason.FAIL_SAFE_STALE_STATE: 2, Reason.FAIL_SAFE_NO_MODEL: 1}
    assert counters.ticks == 6 and counters.passes == 1


# A twist table: forward, forward-left, forward-right, rotate left, stop; divided by (0.25, 1.0) it is
# (1, 0), (0.6, 1), (0.6, -1), (0, 1), (0, 0).
TABLE = [[0.25, 0.0], [0.15, 1.0], [0.15, -1.0], [0.0, 1.0], [0.0, 0.0]]


def discrete_shield(space: DiscreteActions, **changes) -> Shield:
    return Shield(replace(OPTIONS, **changes), space)


def test_discrete_candidates_are_the_action_set_and_the_safe_action_is_the_stop_entry():
    space = DiscreteActions.from_twist_table(TABLE)
    assert int(space.safe_command) == 4 and space.escape_actions() == (3,)
    assert list(space.candidates(np.asarray(0))) == [1, 2, 3, 4]
    # From action 0: sqrt(0.4^2 + 1) = 1.077 to 1 and 2, sqrt(2) to 3, 1 to 4.
    np.testing.assert_allclose(space.distances(np.asarray(0), np.arange(5)), [0, 1.16**0.5, 1.16**0.5, 2**0.5, 1])
    with pytest.raises(ValueError, match="no \\[0, 0\\] entry"):
        DiscreteActions.from_twist_table(TABLE[:4])


def test_discrete_replacement_uses_the_twist_distance():
    shield = discrete_shield(DiscreteActions.from_twist_table(TABLE))
    # Stop (distance 1) is unsafe; 1 and 2 tie at 1.077, and 1 is the less dangerous.
    outcome = shield.step(0, 0, 0, STATE, 0, scorer({0: 0.9, 1: 0.2, 2: 0.25, 3: 0.1, 4: 0.4}))
    assert outcome.decision.reason is Reason.REPLACED and int(outcome.command) == 1


def test_discrete_without_a_table_every_other_action_is_equally_far():
    shield = discrete_shield(DiscreteActions(num_actions=3, safe_action=0))
    outcome = shield.step(0, 1, 0, STATE, 0, scorer({0: 0.2, 1: 0.9, 2: 0.1}))
    assert int(outcome.command) == 2  # both others are at distance 1: the less dangerous wins
    tie = discrete_shield(DiscreteActions(num_actions=3, safe_action=0))
    assert int(tie.step(0, 1, 0, STATE, 0, scorer({0: 0.2, 1: 0.9, 2: 0.2})).command) == 0  # lower index
    with pytest.raises(ValueError, match="outside"):
        tie.step(0, 3, 0, STATE, 0, scorer({}))


def test_the_fallback_never_sends_something_more_dangerous_than_the_request():
    shield = discrete_shield(DiscreteActions.from_twist_table(TABLE))
    outcome = shield.step(0, 3, 0, STATE, 0, scorer({0: 0.9, 1: 0.8, 2: 0.8, 3: 0.6, 4: 0.7}))
    assert outcome.decision.reason is Reason.FALLBACK_LEAST_DANGEROUS and int(outcome.command) == 3


def test_a_discrete_shield_escapes_through_the_tables_rotation_when_nothing_moving_is_safe():
    """Stop is safe, every motion is not: after escape_after_stops stops the table's rotation (3), not stop for ever."""
    shield = discrete_shield(DiscreteActions.from_twist_table(TABLE), escape_after_stops=2)
    boxed_in = scorer({0: 0.9, 1: 0.85, 2: 0.85, 3: 0.6, 4: 0.0})
    assert [int(shield.step(i * MS, 0, i * MS, STATE, i * MS, boxed_in).command) for i in range(4)] == [4, 4, 3, 3]
    # Without a table nothing is known to be a way out: stop stays.
    plain = discrete_shield(DiscreteActions(num_actions=3, safe_action=0), escape_after_stops=2)
    stuck = scorer({0: 0.0, 1: 0.9, 2: 0.8})
    assert {int(plain.step(i * MS, 1, i * MS, STATE, i * MS, stuck).command) for i in range(4)} == {0}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"on_threshold": 0.3, "off_threshold": 0.4}, "on_threshold 0.3 is below off_threshold 0.4"),
        ({"scale_factors": [0.5, 1.0]}, "scale_factors must each be in \\(0, 1\\)"),
        ({"mode": "block"}, "'mode' = 'block' is not one of"),
        ({"rotation_speed": 0.0}, "'rotation_speed' must be positive"),
        ({"steer_rates": [0.5, 0.0]}, "steer_rates must each be positive"),
        ({"candidate_twists": "[[0.25, 0.0"}, "'candidate_twists' is not valid JSON"),
        ({"candidate_twists": "[[0.25]]"}, "each entry is \\[linear_x, angular_z\\]"),
        ({"candidate_twists": "[[0.25, NaN]]"}, "each entry is"),
        ({"candidate_twists": '{"x": 1}'}, "'candidate_twists' must be a JSON list of"),
        ({"on_threshold": 1.5}, "'on_threshold' = 1.5 is outside"),
    ],
)
def test_bad_options_are_rejected_with_one_clear_line(changes, message):
    with pytest.raises(ValueError, match=message):
        twist_shield(**changes)
