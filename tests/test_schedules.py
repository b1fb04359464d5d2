import pytest

from fear_ros.core.schedules import is_due, linear_schedule, phased_fear_factor


@pytest.mark.parametrize(("step", "expected"), [(0, 0.0), (500, 20.0), (1000, 40.0), (2000, 40.0)])
def test_fear_factor_phase_in(step, expected):
    assert phased_fear_factor(step, fear_factor=40.0, phase_in_steps=1000) == pytest.approx(expected)


def test_epsilon_schedule():
    assert linear_schedule(0, 1.0, 0.1, 100) == 1.0
    assert linear_schedule(50, 1.0, 0.1, 100) == pytest.approx(0.55)
    assert linear_schedule(1000, 1.0, 0.1, 100) == pytest.approx(0.1)


def test_is_due():
    assert [s for s in range(0, 10) if is_due(s, 3)] == [3, 6, 9]
    assert not is_due(5, 0)
