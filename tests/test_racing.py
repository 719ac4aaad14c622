"""The racing search's policy (aesweep.racing): decide, keep the promising, fill the pool."""

from __future__ import annotations

import pytest

from aesweep import racing


def test_a_round_decides_keeps_the_promising_half_and_fills_the_pool() -> None:
    policy = racing.RacingPolicy(
        num_samples=5, pool=3, round_seeds=4, max_seeds=8, alpha=0.45, delta=20.0, keep=0.5
    )
    assert policy.alpha_each == pytest.approx(0.09)
    # Round 1: 4 seeds cannot decide at 0.09 (2 of 2^4 sign patterns tie with any data).
    first = racing.next_round(
        policy,
        {"a": [50, 60, 70, 80], "b": [0, 40, -40, 30], "c": [-5, 5, 0, 2]},
        tried=3,
    )
    assert first.decided == {}
    assert (first.go_on, first.dropped, first.new) == (["a", "b"], ["c"], 1)
    # Round 2: a's 8 seeds all ahead: better; b, wide, at max_seeds: undecided for good.
    second = racing.next_round(
        policy,
        {
            "a": [50, 60, 70, 80, 55, 65, 75, 85],
            "b": [0, 40, -40, 30, 35, -45, 38, -36],
            "d": [1, 2, 3, 4],
        },
        tried=4,
    )
    assert second.decided["a"].verdict == "better" and second.decided["a"].seeds == 8
    assert second.decided["b"].verdict == "undecided" and second.decided["b"].seeds == 8
    assert (second.go_on, second.dropped, second.new) == (["d"], [], 1)  # 5 tried in all
    third = racing.next_round(
        policy, {"d": [1, 2, 3, 4, -1, -2, -3, -4], "e": [0, 0, 1, -1]}, tried=5
    )
    assert third.new == 0 and third.go_on == ["e"]  # nothing left to try


def test_bad_policies_are_refused() -> None:
    with pytest.raises(ValueError, match="keep"):
        racing.RacingPolicy(
            num_samples=4, pool=2, round_seeds=4, max_seeds=8, alpha=0.05, delta=20, keep=0
        )
    with pytest.raises(ValueError, match="spending"):
        racing.RacingPolicy(
            num_samples=4, pool=2, round_seeds=4, max_seeds=8, alpha=0.05, delta=20, spending="x"
        )
