import pytest
import torch

from fear_ros.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


def test_round_trip_is_atomic(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"step": 3, "weights": torch.ones(2)})
    assert load_checkpoint(path)["step"] == 3
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary left behind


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
    path = tmp_path / "evil.pt"
    torch.save({"x": Arbitrary()}, path)
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
