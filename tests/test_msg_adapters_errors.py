"""msg_adapters.errors: one exception type with a stable kind."""

from __future__ import annotations

import pytest

from msg_adapters import KINDS, MessageRejected
from msg_adapters.errors import require_type


def test_message_rejected_is_a_value_error_with_kind_and_text() -> None:
    error = MessageRejected("size", "expected 4 values, got 3")
    assert isinstance(error, ValueError)
    assert error.kind == "size"
    assert error.message == str(error) == "expected 4 values, got 3"


def test_kinds_are_a_closed_set() -> None:
    assert {"size", "dtype", "encoding", "nan", "layout", "range", "fingerprint", "type"} == KINDS
    with pytest.raises(ValueError, match="unknown MessageRejected kind"):
        MessageRejected("oops", "not a category")


def test_require_type_names_the_expected_classes() -> None:
    require_type(3, int)
    with pytest.raises(MessageRejected, match="expected int or float, got str") as caught:
        require_type("3", int, float)
    assert caught.value.kind == "type"
