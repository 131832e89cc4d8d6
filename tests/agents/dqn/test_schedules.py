from __future__ import annotations

import itertools

import pytest

from agents.dqn.schedules import EpsilonSchedule, linear_schedule


def test_paper_epsilon_schedule():
    eps = EpsilonSchedule(start=0.2, end=0.0001, anneal_frames=200_000, observe_frames=5_000)
    assert eps(0) == pytest.approx(0.2)
    assert eps(5_000) == pytest.approx(0.2)  # observation frames hold the start value
    assert eps(105_000) == pytest.approx((0.2 + 0.0001) / 2)
    assert eps(205_000) == pytest.approx(0.0001)
    assert eps(10**7) == pytest.approx(0.0001)
    values = [eps(t) for t in range(0, 300_000, 5_000)]
    assert all(a >= b for a, b in itertools.pairwise(values))


def test_linear_schedule_edges():
    assert linear_schedule(1.0, 0.0, 0, 5) == 0.0
    assert linear_schedule(1.0, 0.0, 10, -3) == 1.0
    assert linear_schedule(1.0, 3.0, 4, 1) == pytest.approx(1.5)


@pytest.mark.parametrize("kw", [{"start": 1.5}, {"end": -0.1}, {"anneal_frames": -1}])
def test_bad_schedule_is_refused(kw):
    with pytest.raises(ValueError):
        EpsilonSchedule(**kw)
