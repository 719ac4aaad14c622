from __future__ import annotations

import math

import numpy as np
import pytest

from aesweep.metrics import (
    aggregate,
    early_return,
    gains,
    iqm,
    moving_average,
    probability_of_improvement,
    seed_metrics,
)


def test_moving_average_by_hand() -> None:
    avg = moving_average([1, 2, 3, 4, 5], window=3)
    assert np.isnan(avg[:2]).all()
    np.testing.assert_allclose(avg[2:], [2.0, 3.0, 4.0])


def test_threshold_reached() -> None:
    # W = 2, T = 10: moving averages (from e=2): 5, 10, 15 -> first hit at e = 3.
    m = seed_metrics([0, 10, 10, 20], [100, 200, 300, 400], [7.0, 9.0], threshold=10, window=2)
    assert m.episodes_to_threshold == 3
    assert m.steps_to_threshold == 600  # up to and including episode 3
    assert m.reached
    assert m.auc == 10.0  # mean of all returns
    assert m.final_return == 15.0  # mean of the last W
    assert m.eval_return == 8.0


def test_threshold_not_reached_is_censored_at_the_budget() -> None:
    m = seed_metrics([0, 1, 2], [10, 10, 10], [], threshold=100, window=2)
    assert (m.episodes_to_threshold, m.steps_to_threshold, m.reached) == (3, 30, False)
    assert math.isnan(m.eval_return)
    # A trial reporting mid-budget censors at the full budget, never at "episodes so far".
    m = seed_metrics([0, 1, 2], [10, 10, 10], [], 100, 2, censor_episodes=600, censor_steps=9999)
    assert (m.episodes_to_threshold, m.steps_to_threshold) == (600, 9999)


def test_window_longer_than_run_never_reaches() -> None:
    m = seed_metrics([500, 500], [1, 1], [], threshold=200, window=100)
    assert not m.reached and m.episodes_to_threshold == 2
    assert m.final_return == 500.0


def test_iqm_and_aggregate() -> None:
    values = [1.0, 2.0, 3.0, 4.0, 100.0, 5.0, 6.0, 7.0]
    assert iqm(values) == pytest.approx(4.5)  # mean of the middle half: 3, 4, 5, 6
    agg = aggregate(values, np.random.default_rng(0))
    assert agg["mean"] == pytest.approx(16.0)
    assert agg["iqm"] == pytest.approx(4.5)
    low, high = agg["ci95"]
    assert low <= 4.5 <= high and low < high
    assert aggregate([3.0], np.random.default_rng(0))["ci95"] is None
    assert aggregate([2.0, 2.0], np.random.default_rng(0))["ci95"] == [2.0, 2.0]
    assert aggregate([math.nan], np.random.default_rng(0))["mean"] is None


def test_bootstrap_is_reproducible_from_its_stream() -> None:
    values = [1.0, 5.0, 2.0, 8.0]
    a = aggregate(values, np.random.default_rng(3))["ci95"]
    assert a == aggregate(values, np.random.default_rng(3))["ci95"]


def test_probability_of_improvement_by_hand() -> None:
    # Lower is better: pairs (1,2) win, (1,1) tie, (3,2) loss, (3,1) loss -> (1 + .5) / 4.
    assert probability_of_improvement([1, 3], [2, 1], lower_is_better=True) == 0.375
    assert probability_of_improvement([5, 6], [1, 2], lower_is_better=False) == 1.0


def test_gains() -> None:
    assert gains([600, 300], [300, 600]) == [2.0, 0.5]


def test_early_return_by_hand() -> None:
    assert early_return([-100.0, 0.0, 100.0, 250.0], 2) == -50.0
    assert early_return([10.0], 5) == 10.0  # fewer episodes than asked: all of them
    assert math.isnan(early_return([], 3))
