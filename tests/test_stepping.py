"""The pure pairing logic: records assembled from parts in any cross-topic order."""

import random

from fear_ros.core.stepping import RECORD_PARTS, StepAssembler, StepEvent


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
