"""Time left from env steps and the episode-length trend: a hand-checked case."""

from __future__ import annotations

import numpy as np
import pytest

from aesweep.progress import Sample, format_duration, time_left

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def trial(lengths: np.ndarray, agents: int, speed: float, every: int) -> list[Sample]:
    """The samples a trial reports every ``every`` episodes: per-agent episode lengths
    ``lengths``, all agents in lockstep, ``speed`` env steps per second."""
    steps = np.cumsum(lengths) * agents
    return [
        Sample(e, int(steps[e - 1]), steps[e - 1] / speed)
        for e in range(every, len(lengths) + 1, every)
    ]


def test_growing_episodes_are_projected_not_averaged() -> None:
    # Episodes grow from 100 to the 1000-step limit: 400 of 1000 done.
    lengths = np.minimum(100 + 0.9 * np.arange(1, 1001), 1000.0)
    samples = trial(lengths[:400], agents=16, speed=8000.0, every=25)
    truth = 16 * lengths[400:].sum() / 8000.0
    estimate = time_left(samples, budget=1000, agents=16, time_limit=1000)
    assert estimate == pytest.approx(truth, rel=0.03)
    # Episodes alone (time so far per episode) would say less than half of it.
    naive = samples[-1].seconds / 400 * 600
    assert naive < 0.5 * truth


def test_steady_episodes_and_the_edges() -> None:
    lengths = np.full(300, 200.0)
    samples = trial(lengths[:100], agents=4, speed=1000.0, every=10)
    assert time_left(samples, budget=300, agents=4, time_limit=1000) == pytest.approx(160.0)
    # Too early to say: fewer than 2 samples, or under 5 % of the budget done.
    assert time_left(samples[:1], budget=300, agents=4, time_limit=1000) is None
    few = trial(lengths[:12], agents=4, speed=1000.0, every=4)  # 3 samples, 12 of 300
    assert time_left(few, budget=300, agents=4, time_limit=1000) is None
    assert time_left(samples[:2], budget=300, agents=4, time_limit=1000) == pytest.approx(224.0)
    assert time_left([], budget=300, agents=4, time_limit=1000) is None
    done = trial(lengths, agents=4, speed=1000.0, every=10)
    assert time_left(done, budget=300, agents=4, time_limit=1000) == 0.0
    assert [format_duration(s) for s in (None, 42, 720, 3900)] == [
        "?",
        "~42 s",
        "~12 min",
        "~1 h 05 min",
    ]
