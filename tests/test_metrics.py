from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from aesweep import results
from aesweep.config import TrialConfig
from aesweep.metrics import (
    METRIC_NAMES,
    ArmSeeds,
    Censoring,
    Comparison,
    Delta,
    Gain,
    aggregate,
    censoring,
    combined_bound,
    compare_arms,
    compare_results,
    early_return,
    format_gain,
    format_number,
    format_stat,
    iqm,
    iqm_is_lower_bound,
    moving_average,
    probability_of_improvement,
    ratio_bounds,
    seed_metrics,
)
from aesweep.registry import DIRECTIONS, is_lower_better

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

# N = 600 episodes of LunarLander (1000 steps at most): C = 600,000.
BUDGET = Censoring(episodes=600, step_ceiling=600_000)


def gain_of(
    baseline_e2t: list[int],
    augmented_e2t: list[int],
    episodes: int,
    baseline_ran: list[int] | None = None,
    augmented_ran: list[int] | None = None,
) -> Gain:
    """The gain of :func:`compare_arms` from e2t alone; ``*_ran``: episodes per seed
    (default: all N)."""
    base = ArmSeeds(tuple(baseline_ran or [episodes] * len(baseline_e2t)), tuple(baseline_e2t))
    aug = ArmSeeds(tuple(augmented_ran or [episodes] * len(augmented_e2t)), tuple(augmented_e2t))
    return compare_arms(base, aug, episodes, seed=0).gain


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
    gain = gain_of([600, 300], [300, 600], 600)  # ratios 2 and 0.5
    assert gain.ratio == (2.0, 0.5)
    assert gain.geometric_mean == pytest.approx(1.0)  # not the arithmetic 1.25
    # Two seeds: resampled mean logs are -ln 2, 0 or ln 2, so the CI is [0.5, 2].
    assert gain.ci95 == pytest.approx((0.5, 2.0))
    assert gain.bound == "exact" and not gain.is_lower_bound
    assert gain_of([800, 200], [100, 100], 900).geometric_mean == pytest.approx(4.0)
    assert gain_of([300], [100], 600).ci95 is None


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
    # N = 600: the baseline misses on seed 0 (601); the augmented agent reaches at 300/200.
    gain = gain_of([601, 400], [300, 200], 600)
    assert gain.ratio_bound == ("lower", "exact")
    assert gain.bound == "lower" and gain.is_lower_bound
    assert gain.censored_baseline_seeds == 1
    assert gain.geometric_mean == pytest.approx(math.sqrt(601 / 300 * 2))
    # Both missing on one seed: that ratio (1) says nothing; the aggregate is undetermined.
    both = gain_of([601, 400], [601, 200], 600)
    assert both.ratio_bound == ("unknown", "exact")
    assert both.bound == "unknown" and not both.is_lower_bound
    assert both.censored_baseline_seeds == 1
    # The augmented agent misses where the baseline reached: an upper bound.
    assert gain_of([300, 400], [601, 200], 600).bound == "upper"


def test_auc_delta_by_hand() -> None:
    base = ArmSeeds((4,) * 4, (5,) * 4, auc=(0.0, 0.0, 0.0, 100.0))
    aug = ArmSeeds((4,) * 4, (5,) * 4, auc=(10.0, 20.0, 30.0, 40.0))
    delta = compare_arms(base, aug, 4, seed=0).auc_delta
    assert delta is not None
    assert delta.per_seed == (10.0, 20.0, 30.0, -60.0)
    assert delta.mean == 0.0
    assert delta.iqm == pytest.approx(15.0)  # the middle half of -60, 10, 20, 30
    # Without a per-seed auc on either side (an older report): no AUC Δ.
    assert compare_arms(replace(base, auc=None), aug, 4, seed=0).auc_delta is None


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
    full = gain_of([500, 400], [601, 200], 600)
    assert full.ratio_bound == ("upper", "exact")
    stopped = gain_of([500, 400], [601, 200], 600, None, [200, 600])
    assert stopped.ratio_bound == ("unknown", "exact") and stopped.bound == "unknown"
    capped_baseline = gain_of([601, 400], [300, 200], 600, [200, 600], None)
    assert capped_baseline.ratio_bound[0] == "unknown"


def test_an_iqm_over_censored_seeds_is_marked_as_a_lower_bound() -> None:
    """[300, 400, 500, 600, 1001 x 4] with N = 1000: half the seeds never reached."""
    values = [300, 400, 500, 600, 1001, 1001, 1001, 1001]
    assert iqm_is_lower_bound(values, 1000)
    assert not iqm_is_lower_bound([300, 400, 500, 600, 650, 700, 800, 1001], 1000)
    stat = {**aggregate(values, np.random.default_rng(0)), "lower_bound": True}
    assert format_stat(stat, 1, 1000).startswith("≥ 775.5")
    assert format_stat({"iqm": 1001.0, "ci95": None, "lower_bound": True}, 1, 1000) == "> 1000"


# ---------------------------------------------------------------------------
# One paired comparison, from full results and from a trial's report alike

# N = 4 episodes, W = 2, T = 10, budget.max_env_steps = 300 (C = 300). The cap ends every
# agent at lockstep step 300: a seed of 100-step episodes has then run 3 of its 4.
CAPPED = {"seeds": 5, "budget": {"episodes": 4, "max_env_steps": 300}}
CAPPED_METRICS = {"window": 2, "threshold": 10.0}
# Per seed: returns, steps per episode. e2t baseline 2, 5 (3 episodes), 3, 5, 3;
# augmented 5 (3 episodes), 2, 2, 3, 5.
CAPPED_BASE = [([10.0] * 4, 50), ([0.0] * 3, 100), ([0.0] + [10.0] * 3, 50), ([0.0] * 4, 50)]
CAPPED_BASE.append(([0.0] + [10.0] * 3, 50))
CAPPED_AUG = [([0.0] * 3, 100), ([10.0] * 4, 50), ([10.0] * 4, 50), ([0.0] + [10.0] * 3, 50)]
CAPPED_AUG.append(([0.0] * 4, 50))


def _capped_result(arm: str, seeds: list[tuple[list[float], int]]) -> dict[str, Any]:
    """An arm's full result (its per_seed section as pipeline.score_arm makes it)."""
    config = TrialConfig.from_dict({**CAPPED, "metrics": CAPPED_METRICS, "arm": arm})
    censor = censoring(config)
    assert censor == Censoring(4, 300)
    steps = [[n] * len(r) for r, n in seeds]
    scored = [seed_metrics(r, [n] * len(r), [], 10.0, 2, censor) for r, n in seeds]
    per_seed: dict[str, Any] = {"returns": [r for r, _ in seeds], "episode_steps": steps}
    for name in METRIC_NAMES:
        per_seed[name] = [getattr(m, name) for m in scored]
    return {"config": config.to_dict(), "seeds": config.seed_list, "per_seed": per_seed}


def test_a_seed_a_step_cap_ended_before_n_bounds_nothing() -> None:
    base = _capped_result("baseline", CAPPED_BASE)
    aug = _capped_result("ae", CAPPED_AUG)
    assert base["per_seed"]["episodes_to_threshold"] == [2, 5, 3, 5, 3]
    assert aug["per_seed"]["episodes_to_threshold"] == [5, 2, 2, 3, 5]
    comparison = compare_results(aug, base, seed=0)
    gain = comparison.gain
    assert gain.ratio == pytest.approx((2 / 5, 5 / 2, 3 / 2, 5 / 3, 3 / 5))
    # Seed 0: the augmented agent stopped at 3 of 4 episodes without reaching T: it could
    # have reached it at episode 4, so 2/5 bounds nothing ("≤" would be false). Seed 1:
    # the same for the baseline ("≥" would be false). Seeds 2-4 ran all 4 episodes.
    assert gain.ratio_bound == ("unknown", "unknown", "exact", "lower", "upper")
    assert gain.bound == "unknown" and not gain.is_lower_bound
    assert gain.censored_baseline_seeds == 2
    # 0.4 · 2.5 = 1 and 5/3 · 0.6 = 1: the geometric mean is 1.5^(1/5).
    assert gain.geometric_mean == pytest.approx(1.5**0.2)
    assert comparison.baseline_complete == (True, False, True, True, True)
    assert comparison.augmented_complete == (False, True, True, True, True)
    # auc: augmented 0, 10, 10, 7.5, 0 against 10, 0, 7.5, 0, 7.5.
    delta = comparison.auc_delta
    assert delta is not None and delta.per_seed == (-10.0, 10.0, 2.5, 7.5, -7.5)
    assert delta.mean == pytest.approx(0.5)
    assert delta.iqm == pytest.approx(2.5 / 3)  # the middle three: -7.5, 2.5, 7.5
    # e2t pairs, lower is better: each 5 ties twice (1), each 2 ties once and wins four
    # times (4.5), the 3 wins twice and ties twice (3): (2 + 9 + 3) / 25.
    p = comparison.probability_of_improvement
    assert p["episodes_to_threshold"] == pytest.approx(14 / 25)
    assert set(p) == {
        "episodes_to_threshold",
        "steps_to_threshold",
        "auc",
        "early_return",
        "final_return",
    }
    data = comparison.to_dict()
    assert data["gain"]["ratio_bound"] == ["unknown", "unknown", "exact", "lower", "upper"]
    assert data["complete"]["augmented"] == [False, True, True, True, True]
    assert data["auc_delta"]["per_seed"] == [-10.0, 10.0, 2.5, 7.5, -7.5]


def _capped_report() -> dict[str, Any]:
    """The augmented arm's final Tune report (trainable.final_metrics), by hand."""
    return {
        "episodes": 4,
        "finished_budget": True,
        "per_seed_episodes": [3, 4, 4, 4, 4],
        "per_seed_episodes_to_threshold": [5, 2, 2, 3, 5],
        "per_seed_steps_to_threshold": [301, 100, 100, 150, 301],
        "per_seed_auc": [0.0, 10.0, 10.0, 7.5, 0.0],
        "per_seed_early_return": [0.0, 10.0, 10.0, 0.0, 0.0],  # the first N/4 = 1 episode
        "per_seed_final_return": [0.0, 10.0, 10.0, 10.0, 0.0],  # the last W = 2
    }


def test_the_summary_and_the_full_result_make_one_comparison() -> None:
    base = _capped_result("baseline", CAPPED_BASE)
    aug = _capped_result("ae", CAPPED_AUG)
    report = _capped_report()
    full = compare_results(aug, base, seed=0)
    assert ArmSeeds.from_report(report, 4) == ArmSeeds.from_result(aug)
    assert ArmSeeds.from_result(aug).report_fields() == {
        k: v for k, v in report.items() if k.startswith("per_seed_")
    }
    from_report = compare_arms(
        ArmSeeds.from_result(base, episodes=4), ArmSeeds.from_report(report, 4), 4, seed=0
    )
    assert isinstance(full, Comparison) and from_report == full
    # The summary's figure is that comparison: the capped seed bounds nothing.
    summary = results.trial_gain(report, base, 4, seed=0)
    assert summary == results.gain_summary(full)
    assert summary["ratio_bound"] == ["unknown", "unknown", "exact", "lower", "upper"]
    assert summary["bound"] == "unknown"
    assert summary["geometric_mean"] == pytest.approx(1.5**0.2)
    assert summary["probability_of_improvement"] == pytest.approx(14 / 25)
    assert summary["auc_delta"]["per_seed"] == [-10.0, 10.0, 2.5, 7.5, -7.5]
    # A report from before per_seed_episodes: one flag for every seed, as before.
    old = {k: v for k, v in report.items() if k != "per_seed_episodes"}
    assert results.trial_gain(old, base, 4, seed=0)["ratio_bound"][0] == "upper"
    running = {**old, "finished_budget": False, "episodes": 2}
    bounds = results.trial_gain(running, base, 4, seed=0)["ratio_bound"]
    assert bounds == ["unknown", "unknown", "exact", "lower", "unknown"]  # seed 4 not "upper"


def test_a_running_report_is_compared_with_the_baseline_over_as_many_episodes() -> None:
    base = _capped_result("baseline", CAPPED_BASE)
    # 2 of 4 episodes: the baseline's auc, early and final return over its first 2.
    seeds = ArmSeeds.from_result(base, episodes=2)
    assert seeds.auc == (10.0, 0.0, 5.0, 0.0, 5.0)
    assert seeds.early_return == (10.0, 0.0, 0.0, 0.0, 0.0)
    assert seeds.final_return == (10.0, 0.0, 5.0, 0.0, 5.0)
    # Reaching T is censored at the full budget: the full run's, as is each completeness.
    assert seeds.episodes_to_threshold == (2, 5, 3, 5, 3)
    assert seeds.complete(4) == (True, False, True, True, True)
    assert ArmSeeds.from_result(base, episodes=4) == ArmSeeds.from_result(base)


def test_a_ci_over_few_seeds_is_marked_unreliable() -> None:
    rng = np.random.default_rng(0)
    few = aggregate([1.0, 2.0, 4.0], rng)  # 3 seeds: 10 distinct resamples
    many = aggregate([1.0, 2.0, 4.0, 3.0, 5.0, 2.5, 1.5, 4.5], rng)
    assert few["few_seeds"] and not many["few_seeds"]
    assert format_stat(few).endswith("]†") and not format_stat(many).endswith("†")
    gain = Gain((2.0, 1.0, 0.5), ("exact",) * 3, 1.0, (0.5, 2.0), "exact", 0).to_dict()
    assert gain["few_seeds"] and format_gain(gain).endswith("]†")
    delta = Delta((1.0, 2.0, 3.0), 2.0, 2.0, (1.0, 3.0)).to_dict()
    assert delta["few_seeds"] and format_stat(delta).endswith("]†")
