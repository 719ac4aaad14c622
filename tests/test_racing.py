"""The racing search's policy (aesweep.racing): stop at a find, drop the unpromising,
keep the promising up to the pool, fill the pool."""

from __future__ import annotations

import pytest

from aesweep import racing
from aesweep.racing import Standing

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def policy(**kw: object) -> racing.RacingPolicy:
    settings: dict[str, object] = dict(
        num_samples=5, round_seeds=4, max_seeds=8, alpha=0.45, delta=20.0, pool=2
    )
    return racing.RacingPolicy(**(settings | kw))  # type: ignore[arg-type]


def test_defaults_share_alpha_over_the_family_and_drop_below_half_delta() -> None:
    p = policy()
    assert p.alpha_each == pytest.approx(0.09)  # α / num_samples
    assert policy(family=10).alpha_each == pytest.approx(0.045)  # two scenarios of 5
    assert p.drop_below == 10.0 and policy(futility=-3.0).drop_below == -3.0


def test_the_promising_go_on_up_to_the_pool_the_unpromising_are_dropped() -> None:
    step = racing.next_round(
        policy(pool=2),
        [
            Standing("a", "undecided", 30.0, 4),
            Standing("b", "undecided", 12.0, 4),
            Standing("c", "undecided", 25.0, 4),
            Standing("d", "undecided", 9.9, 4),  # below δ/2: dropped
            Standing("e", "worse", -50.0, 4),  # decided: stops, neither kept nor dropped
        ],
        tried=5,
    )
    assert step.go_on == ["a", "c"]  # the largest means, at most the pool
    assert step.dropped == ["b", "d"]
    assert step.new == 0 and not step.found and not step.finished


def test_the_pool_is_filled_while_configs_are_left_to_try() -> None:
    p = policy(pool=3, num_samples=5)
    step = racing.next_round(p, [Standing("a", "undecided", 30.0, 4)], tried=3)
    assert (step.go_on, step.new) == (["a"], 2)
    step = racing.next_round(p, [Standing("a", "undecided", 30.0, 4)], tried=4)
    assert (step.go_on, step.new) == (["a"], 1)  # only 5 may be tried
    # Everything stopped and nothing left to try: the search is over.
    done = racing.next_round(p, [Standing("a", "equivalent", 1.0, 8)], tried=5)
    assert done.finished and done.go_on == [] and done.new == 0


def test_a_config_at_max_seeds_stops_undecided() -> None:
    step = racing.next_round(policy(), [Standing("a", "undecided", 90.0, 8)], tried=1)
    assert step.go_on == [] and step.dropped == ["a"] and step.new == 2


def test_a_find_ends_the_search_unless_told_to_go_on() -> None:
    standings = [Standing("a", "better", 60.0, 8), Standing("b", "undecided", 40.0, 4)]
    step = racing.next_round(policy(), standings, tried=2)
    assert step.found == ["a"] and step.finished and step.dropped == ["b"]
    going = racing.next_round(policy(stop_at_better=False), standings, tried=2)
    assert going.found == ["a"] and going.go_on == ["b"] and going.new == 1


def test_failed_configs_stop() -> None:
    step = racing.next_round(policy(), [Standing("a", "failed", -1e9, 0)], tried=1)
    assert step.go_on == [] and step.dropped == [] and step.new == 2


def test_bad_policies_are_refused() -> None:
    with pytest.raises(ValueError, match="keep"):
        policy(keep=0)
    with pytest.raises(ValueError, match="spending"):
        policy(spending="x")
    with pytest.raises(ValueError, match="family"):
        policy(family=3)
    with pytest.raises(ValueError, match="multiple"):
        policy(round_seeds=3)


def test_a_marginal_find_stops_but_does_not_end_the_search() -> None:
    standings = [
        Standing("a", "better", 60.0, 8, marginal=True),
        Standing("b", "undecided", 40.0, 4),
    ]
    step = racing.next_round(policy(), standings, tried=2)
    assert step.found == [] and step.go_on == ["b"] and step.new == 1


@pytest.mark.slow
@pytest.mark.parametrize(("name", "searches"), [("null", 500), ("planted", 400)])
def test_simulated_searches_hold_alpha_and_find_a_planted_region(name: str, searches: int) -> None:
    """The shipped policy and reference set, by benchmarks/racing_search.py's simulation
    (the study's own per-seed noise): on a null surface, a false "better" in at most α
    of 500 searches; on a planted one (+2δ on a fifth of the space), found in ≥ 80 %
    (docs/race.md's figures are of 2,000 searches a cell, by the benchmark)."""
    import numpy as np

    from benchmarks.race_spending import study_noise
    from benchmarks.racing_search import DELTA, MAX_SEEDS, racing_search, surface

    noise = study_noise()
    shipped = racing.RacingPolicy(
        num_samples=30,
        round_seeds=racing.DEFAULT_ROUND_SEEDS,
        max_seeds=MAX_SEEDS,
        alpha=0.05,
        delta=DELTA,
    )
    rng = np.random.default_rng([28, len(name)])
    truth = surface(name, rng.random((searches, 30, 2)))
    deltas = truth[..., None] + rng.choice(noise, size=(searches, 30, MAX_SEEDS))
    rows = racing_search(truth, deltas, shipped, signs=None)
    false = sum(bool(r["false"]) for r in rows) / searches
    if name == "null":
        assert false <= 0.05  # (about 0.016: Bonferroni over 30 is loose)
    else:
        assert false <= 0.05 and np.mean([r["found"] for r in rows]) >= 0.8
