from __future__ import annotations

import math

import numpy as np
import pytest

from aesweep.config import TrialConfig
from aesweep.metrics import (
    DIRECTIONS,
    Censoring,
    aggregate,
    auc_delta,
    censoring,
    combined_bound,
    early_return,
    format_gain,
    format_number,
    format_stat,
    iqm,
    iqm_is_lower_bound,
    is_lower_better,
    moving_average,
    paired_gain,
    probability_of_improvement,
    ratio_bounds,
    seed_metrics,
)

# N = 600 episodes of LunarLander (1000 steps at most): C = 600,000.
BUDGET = Censoring(episodes=600, step_ceiling=600_000)


def test_moving_average_by_hand() -> None:
    avg = moving_average([1, 2, 3, 4, 5], window=3)
    assert np.isnan(avg[:2]).all()
    np.testing.assert_allclose(avg[2:], [2.0, 3.0, 4.0])


def test_threshold_reached() -> None:
    # W = 2, T = 10: moving averages (from e=2): 5, 10, 15 -> first hit at e = 3.
    budget = Censoring(episodes=4, step_ceiling=4000)
    m = seed_metrics([0, 10, 10, 20], [100, 200, 300, 400], [7.0, 9.0], 10, 2, budget)
    assert m.episodes_to_threshold == 3
    assert m.steps_to_threshold == 600  # up to and including episode 3
    assert m.reached
    assert m.auc == 10.0  # mean of all returns
    assert m.early_return == 0.0  # the first N/4 = 1 episode
    assert m.final_return == 15.0  # mean of the last W
    assert m.eval_return == 8.0


def test_reaching_on_the_last_episode_is_n_not_n_plus_1() -> None:
    m = seed_metrics([0, 0, 20], [5, 5, 5], [], 10, 2, Censoring(3, 3000))
    assert (m.episodes_to_threshold, m.steps_to_threshold, m.reached) == (3, 15, True)


def test_not_reached_is_censored_at_n_plus_1_and_c_plus_1() -> None:
    # 3 episodes of a 600-episode budget: N + 1 and C + 1, never "episodes so far".
    m = seed_metrics([0, 1, 2], [10, 10, 10], [], 100, 2, BUDGET)
    assert (m.episodes_to_threshold, m.steps_to_threshold, m.reached) == (601, 600_001, False)
    assert math.isnan(m.eval_return)
    # The same at the end of the budget: running and final reports agree.
    m = seed_metrics([0.0] * 600, [10] * 600, [], 100, 2, BUDGET)
    assert (m.episodes_to_threshold, m.steps_to_threshold) == (601, 600_001)


def test_window_longer_than_run_never_reaches() -> None:
    m = seed_metrics([500, 500], [1, 1], [], 200, 100, Censoring(2, 2000))
    assert not m.reached and m.episodes_to_threshold == 3
    assert m.final_return == 500.0


def test_a_never_learner_in_short_episodes_never_beats_a_learner() -> None:
    """The issue's case: 600 crashes of 100 steps against a learner at 215,000 steps."""
    never = seed_metrics([-100.0] * 600, [100] * 600, [], 200, 100, BUDGET)
    # Learner: returns 0 for 115 episodes, then 200: the window of 100 first averages
    # 200 at episode 215 (at 214 it still holds one 0: 198). 1000-step episodes.
    learner = seed_metrics([0.0] * 115 + [200.0] * 485, [1000] * 600, [], 200, 100, BUDGET)
    assert (learner.episodes_to_threshold, learner.steps_to_threshold) == (215, 215_000)
    assert never.steps_to_threshold == 600_001  # not the 60,000 steps it took
    assert never.steps_to_threshold > learner.steps_to_threshold
    for name in ("episodes_to_threshold", "steps_to_threshold"):
        cand, base = getattr(never, name), getattr(learner, name)
        assert probability_of_improvement([cand], [base], is_lower_better(name)) == 0.0
        assert probability_of_improvement([base], [cand], is_lower_better(name)) == 1.0


def test_censoring_from_config() -> None:
    # LunarLander-v3: 1000 steps per episode at most.
    assert censoring(TrialConfig()) == Censoring(1000, 1_000_000)
    capped = TrialConfig().with_overrides({"budget.episodes": 500, "budget.max_env_steps": 7000})
    assert censoring(capped) == Censoring(500, 7000)  # the cap, not N × 1000
    endless = {"budget": {"episodes": 4}, "scenario": {"env_id": "aesweep-test/Endless-v0"}}
    assert censoring(endless) == Censoring(4, 20)  # its time limit is 5 steps
    assert (Censoring(4, 20).unreached_episodes, Censoring(4, 20).unreached_steps) == (5, 21)
    with pytest.raises(ValueError, match="max_env_steps"):
        censoring({"budget": {"episodes": 4}, "scenario": {"env_id": "aesweep-test/Cliff-v0"}})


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
    # Censored (N + 1 = 601): against [601, 300] each 601 ties once, loses once.
    assert probability_of_improvement([601, 601], [601, 300], lower_is_better=True) == 0.25


def test_gain_is_the_geometric_mean_of_the_ratios() -> None:
    rng = np.random.default_rng(0)
    gain = paired_gain([600, 300], [300, 600], 600, rng)  # ratios 2 and 0.5
    assert gain["per_seed"] == [2.0, 0.5]
    assert gain["geometric_mean"] == pytest.approx(1.0)  # not the arithmetic 1.25
    # Two seeds: resampled mean logs are -ln 2, 0 or ln 2, so the CI is [0.5, 2].
    assert gain["ci95"] == pytest.approx([0.5, 2.0])
    assert gain["bound"] == "exact" and not gain["is_lower_bound"]
    assert paired_gain([800, 200], [100, 100], 900, rng)["geometric_mean"] == pytest.approx(4.0)
    assert paired_gain([300], [100], 600, rng)["ci95"] is None


def test_ratio_bounds_under_censoring() -> None:
    base_reached = np.array([True, False, True, False])
    aug_reached = np.array([True, True, False, False])
    assert ratio_bounds(base_reached, aug_reached) == ["exact", "lower", "upper", "unknown"]
    assert combined_bound(["exact", "exact"]) == "exact"
    assert combined_bound(["exact", "lower", "lower"]) == "lower"
    assert combined_bound(["upper", "exact"]) == "upper"
    assert combined_bound(["lower", "upper"]) == "unknown"  # bounds pointing both ways
    assert combined_bound(["exact", "unknown"]) == "unknown"


def test_gain_against_a_censored_baseline_is_a_lower_bound() -> None:
    rng = np.random.default_rng(0)
    # N = 600: the baseline misses on seed 0 (601); the augmented agent reaches at 300/200.
    gain = paired_gain([601, 400], [300, 200], 600, rng)
    assert gain["ratio_bound"] == ["lower", "exact"]
    assert gain["bound"] == "lower" and gain["is_lower_bound"]
    assert gain["censored_baseline_seeds"] == 1
    assert gain["geometric_mean"] == pytest.approx(math.sqrt(601 / 300 * 2))
    # Both missing on one seed: that ratio (1) says nothing; the aggregate is undetermined.
    both = paired_gain([601, 400], [601, 200], 600, rng)
    assert both["ratio_bound"] == ["unknown", "exact"]
    assert both["bound"] == "unknown" and not both["is_lower_bound"]
    assert both["censored_baseline_seeds"] == 1
    # The augmented agent misses where the baseline reached: an upper bound.
    assert paired_gain([300, 400], [601, 200], 600, rng)["bound"] == "upper"


def test_auc_delta_by_hand() -> None:
    delta = auc_delta([0.0, 0.0, 0.0, 100.0], [10.0, 20.0, 30.0, 40.0], np.random.default_rng(0))
    assert delta["per_seed"] == [10.0, 20.0, 30.0, -60.0]
    assert delta["mean"] == 0.0
    assert delta["iqm"] == pytest.approx(15.0)  # the middle half of -60, 10, 20, 30


def test_directions_table() -> None:
    assert {m for m, d in DIRECTIONS.items() if d == "min"} == {
        "episodes_to_threshold",
        "steps_to_threshold",
    }
    for name in ("auc", "final_return", "eval_return", "early_return", "gain", "auc_delta"):
        assert DIRECTIONS[name] == "max"
    assert DIRECTIONS["probability_of_improvement"] == "max"


def test_censored_values_are_shown_as_more_than_n() -> None:
    assert format_number(601, 1, 600) == "> 600"
    assert format_number(600, 1, 600) == "600.0"
    assert format_number(None) == "-" and format_number(math.nan) == "-"
    stat = {"iqm": 601.0, "ci95": [420.5, 601.0]}
    assert format_stat(stat, 1, 600) == "> 600 [420.5, > 600]"
    assert format_stat({"iqm": 12.25, "ci95": None}) == "12.2"
    gain = {"geometric_mean": 1.234, "ci95": [1.0, 1.5], "bound": "lower"}
    assert format_gain(gain) == "≥ 1.23 [1.00, 1.50]"
    assert format_gain({**gain, "bound": "exact"}, ci=False) == "1.23"
    assert format_gain({**gain, "bound": "unknown"}, ci=False) == "? 1.23"
    assert format_gain(None) == "-"


def test_early_return_by_hand() -> None:
    assert early_return([-100.0, 0.0, 100.0, 250.0], 2) == -50.0
    assert early_return([10.0], 5) == 10.0  # fewer episodes than asked: all of them
    assert math.isnan(early_return([], 3))


def test_a_seed_stopped_before_its_budget_bounds_nothing() -> None:
    """Not reached in 200 of 600 episodes says nothing about the rest: no '≤' mark."""
    rng = np.random.default_rng(0)
    full = paired_gain([500, 400], [601, 200], 600, rng)
    assert full["ratio_bound"] == ["upper", "exact"]
    stopped = paired_gain([500, 400], [601, 200], 600, rng, None, [False, True])
    assert stopped["ratio_bound"] == ["unknown", "exact"] and stopped["bound"] == "unknown"
    capped_baseline = paired_gain([601, 400], [300, 200], 600, rng, [False, True], None)
    assert capped_baseline["ratio_bound"][0] == "unknown"


def test_an_iqm_over_censored_seeds_is_marked_as_a_lower_bound() -> None:
    """[300, 400, 500, 600, 1001 x 4] with N = 1000: half the seeds never reached."""
    values = [300, 400, 500, 600, 1001, 1001, 1001, 1001]
    assert iqm_is_lower_bound(values, 1000)
    assert not iqm_is_lower_bound([300, 400, 500, 600, 650, 700, 800, 1001], 1000)
    stat = {**aggregate(values, np.random.default_rng(0)), "lower_bound": True}
    assert format_stat(stat, 1, 1000).startswith("≥ 775.5")
    assert format_stat({"iqm": 1001.0, "ci95": None, "lower_bound": True}, 1, 1000) == "> 1000"
