"""The pure pairing logic: records assembled from parts in any cross-topic order."""

import random

from fear_ros.core.stepping import RECORD_PARTS, StepAssembler
from fear_ros.records import StepEvent


def parts_of(index: int) -> list[tuple[str, int, object]]:
    values = {
        "observation": f"obs{index}",
        "reward": float(index),
        "catastrophe": index % 5 == 0,
        "event": StepEvent.STEP,
    }
    return [(part, index, values[part]) for part in RECORD_PARTS]


def feed(assembler: StepAssembler, messages) -> list:
    released = []
    for part, index, value in messages:
        released += assembler.add(part, index, value)
    return released


def test_cross_topic_reordering_pairs_exactly():
    messages = [m for i in range(1, 51) for m in parts_of(i)]
    # shuffle parts across topics within a sliding window, keeping each topic's own order
    rng = random.Random(0)
    by_topic = {part: [m for m in messages if m[0] == part] for part in RECORD_PARTS}
    interleaved = []
    while any(by_topic.values()):
        part = rng.choice([p for p, queue in by_topic.items() if queue])
        interleaved.append(by_topic[part].pop(0))
    records = feed(StepAssembler(), interleaved)
    assert [r.index for r in records] == list(range(1, 51))
    assert all(r.observation == f"obs{r.index}" and r.reward == float(r.index) for r in records)
    assert not any(r.gap_before for r in records[1:])


def test_duplicates_are_dropped_and_counted():
    assembler = StepAssembler()
    messages = parts_of(1) + parts_of(2) + [parts_of(2)[1], parts_of(1)[0]] + parts_of(3)
    records = feed(assembler, messages)
    assert [r.index for r in records] == [1, 2, 3]
    assert assembler.stats.duplicates == 2


def test_lost_message_loses_its_record_only():
    assembler = StepAssembler()
    messages = parts_of(1) + [m for m in parts_of(2) if m[0] != "reward"] + parts_of(3) + parts_of(4)
    records = feed(assembler, messages)
    assert [r.index for r in records] == [1, 3, 4]
    assert records[1].gap_before and not records[2].gap_before
    assert assembler.stats.lost == 1
    assert records[1].reward == 3.0  # never the lost record's parts mixed in


def test_late_joiner_starts_at_its_first_complete_record():
    assembler = StepAssembler()
    # joined while record 7 was being published: only its last two parts arrive
    records = feed(assembler, parts_of(7)[2:] + parts_of(8) + parts_of(9))
    assert [r.index for r in records] == [8, 9]
    assert records[0].gap_before
    assert assembler.stats.first_index == 8


def test_pending_parts_are_bounded():
    assembler = StepAssembler(max_pending=10)
    for i in range(1, 100):
        assembler.add("observation", i, "x")
    assert len(assembler.pending) <= 10


def whole(index: int) -> dict:
    return {part: value for part, _, value in parts_of(index)}


def test_packed_records_release_at_once_and_a_repeat_counts_one_duplicate():
    assembler = StepAssembler()
    released = [r for i in (1, 2, 2, 4, 3) for r in assembler.add_record(i, whole(i))]
    assert [r.index for r in released] == [1, 2, 4]
    assert released[2].gap_before and assembler.stats.duplicates == 2 and assembler.stats.lost == 1


def test_a_packed_record_must_have_every_part():
    assembler = StepAssembler()
    incomplete = whole(1)
    del incomplete["reward"]
    try:
        assembler.add_record(1, incomplete)
    except ValueError as error:
        assert "reward" in str(error)
    else:
        raise AssertionError("an incomplete packed record was accepted")


def test_after_a_restart_the_new_publishers_early_packed_records_are_replayed():
    assembler = StepAssembler()
    for i in range(1, 11):
        assembler.add_record(i, whole(i))
    # the restarted publisher's records 1 and 2 arrive before the news of the restart: dropped...
    assert assembler.add_record(1, whole(1)) == [] and assembler.add_record(2, whole(2)) == []
    replayed = assembler.restart()  # ...and replayed once it is known
    assert [r.index for r in replayed] == [1, 2] and replayed[0].gap_before and not replayed[1].gap_before
    assert assembler.stats.duplicates == 0 and assembler.stats.restarts == 1
