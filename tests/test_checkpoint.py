import pytest
import torch

from fear_ros.core.checkpoint import (
    AGENT_FORMAT,
    FEAR_FORMAT,
    MAGIC,
    CheckpointError,
    checkpoint_counts,
    load_checkpoint,
    restoring_from,
    save_agent_checkpoint,
    save_checkpoint,
)


def test_round_trip_is_atomic(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"step": 3, "weights": torch.ones(2)})
    assert load_checkpoint(path)["step"] == 3
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary left behind


def test_a_checkpoint_gets_the_mode_of_any_new_file(tmp_path):
    import os

    umask = os.umask(0o027)
    try:
        path = save_checkpoint(tmp_path / "c.pt", {"step": 1})
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o640  # not mkstemp's 0600: a shield under another account reads it


def test_temporaries_of_killed_writers_do_not_pile_up(tmp_path):
    for name in (".c.pt.dead1.tmp", ".c.pt.dead2.tmp"):  # left by writers SIGKILLed mid-write
        (tmp_path / name).write_bytes(b"half a checkpoint")
    (tmp_path / ".other.pt.x.tmp").write_bytes(b"another file's")
    save_checkpoint(tmp_path / "c.pt", {"step": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.pt.x.tmp", "c.pt"]


@pytest.mark.parametrize("content", [b"", b"not a checkpoint", None])
def test_corrupt_or_missing_checkpoint_is_a_clear_error(tmp_path, content):
    path = tmp_path / "c.pt"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(CheckpointError, match="c.pt"):
        load_checkpoint(path)


def test_truncated_checkpoint_is_rejected(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"x": torch.arange(10000)})
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(path)


class Arbitrary:
    """A class a weights-only load must refuse to instantiate."""


def test_pickled_objects_are_refused(tmp_path):
    import hashlib
    import io

    body = io.BytesIO()
    torch.save({"x": Arbitrary()}, body)  # a well-formed container around a pickled object
    path = tmp_path / "evil.pt"
    path.write_bytes(MAGIC + hashlib.sha256(body.getvalue()).digest() + body.getvalue())
    with pytest.raises(CheckpointError):
        load_checkpoint(path)


def test_flipped_byte_fails_the_checksum(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"x": torch.arange(1000)})
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(path)


def test_other_container_version_is_named(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"x": 1})
    data = bytearray(path.read_bytes())
    data[len(MAGIC) - 1] = 9
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="container version 9"):
        load_checkpoint(path)


def test_wrong_payload_format_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "agent.pt", {"format": AGENT_FORMAT})
    with pytest.raises(CheckpointError, match="expected 'fear_ros.fear/1'"):
        load_checkpoint(path, FEAR_FORMAT)


def test_checkpoint_of_another_configuration_is_a_clear_error(tmp_path):
    small, large = torch.nn.Linear(2, 3), torch.nn.Linear(4, 3)
    path = save_checkpoint(tmp_path / "c.pt", {"net": small.state_dict()})
    with pytest.raises(CheckpointError, match="does not fit this configuration"), restoring_from(path):
        large.load_state_dict(load_checkpoint(path)["net"])


def test_agent_checkpoint_carries_the_run_counters(tmp_path):
    counts = {"lost_records": 14, "stale_syncs": 1, "fear_resyncs": 1}
    path = save_agent_checkpoint(tmp_path, 700, {}, {}, {}, {}, counts)
    payload = load_checkpoint(path, AGENT_FORMAT)
    assert checkpoint_counts(payload, path) == counts
    del payload["counts"]  # a file written before counters were saved
    assert checkpoint_counts(payload, path) == {}


@pytest.mark.parametrize("counts", [[1, 2], {"lost_records": -1}, {"lost_records": 1.5}, {"stale": True}, {3: 1}])
def test_malformed_run_counters_are_a_clear_error(tmp_path, counts):
    with pytest.raises(CheckpointError, match="'counts' must map counter names to non-negative integers"):
        checkpoint_counts({"counts": counts}, tmp_path / "agent.pt")


def test_the_file_is_the_magic_the_bodys_sha256_and_a_torch_archive(tmp_path):
    import hashlib
    import io

    path = save_checkpoint(tmp_path / "c.pt", {"step": 5, "x": torch.arange(3)})
    data = path.read_bytes()
    header = len(MAGIC) + hashlib.sha256().digest_size
    assert data[: len(MAGIC)] == MAGIC and data[len(MAGIC) : header] == hashlib.sha256(data[header:]).digest()
    assert torch.load(io.BytesIO(data[header:]), weights_only=True)["step"] == 5
    # A file written whole, as before the body was streamed, reads the same.
    body = io.BytesIO()
    torch.save({"step": 6}, body)
    (tmp_path / "old.pt").write_bytes(MAGIC + hashlib.sha256(body.getvalue()).digest() + body.getvalue())
    assert load_checkpoint(tmp_path / "old.pt")["step"] == 6


def test_save_and_load_never_hold_the_checkpoint_as_bytes(tmp_path):
    """The body streams from the tensors to the file and back (a full Atari replay is 2.7 GiB)."""
    import tracemalloc

    frames = torch.zeros(64 * 2**20, dtype=torch.uint8)  # torch's own memory: not traced
    tracemalloc.start()
    try:
        path = save_checkpoint(tmp_path / "c.pt", {"frames": frames})
        _, save_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        loaded = load_checkpoint(path)
        _, load_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert torch.equal(loaded["frames"], frames)
    # Python-side memory stays far below the 64 MiB file: a chunk buffer, not a copy of the body.
    assert save_peak < 8 * 2**20 and load_peak < 8 * 2**20, (save_peak, load_peak)


def test_a_save_that_fails_midway_keeps_the_previous_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"step": 1, "x": torch.ones(1000)})
    with pytest.raises(Exception):  # noqa: B017 - whatever torch.save raises for an unpicklable value
        save_checkpoint(path, {"step": 2, "x": torch.ones(1000), "bad": lambda: None})
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]
