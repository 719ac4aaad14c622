"""The race's decision: hand-computed cases, and its error rates and power by simulation.

The default suite runs a few hundred races per case; the slow suite the full 10,000.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from aesweep import race
from aesweep.race import (
    REFERENCE_ROWS,
    VERDICTS,
    Decision,
    alpha_each,
    decide,
    first_rejection,
    looks,
    simulate,
    spending,
    spent_rows,
)

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

CONFIRM_RUNS = Path(__file__).resolve().parents[1] / "docs/results/optuna/confirm_runs.jsonl"
MAX_SEEDS = 64
# Races a case in the slow suite's simulations: 2,500 keeps `make test-slow` inside CI's
# time (binomial 95 % CI ±0.0085 at α 0.05). The figures in docs/race.md are of 10,000:
# AESWEEP_SLOW_RACES=10000 .venv/bin/python -m pytest -m slow tests/test_race.py -s
SLOW_RACES = int(os.environ.get("AESWEEP_SLOW_RACES", "2500"))
ROUND_SIZES = (4, 8, 16)


def real_deltas() -> np.ndarray:
    """The committed confirmation's per-seed AUC Δ: 3 candidates × 8 seeds."""
    runs = [json.loads(line) for line in CONFIRM_RUNS.read_text().splitlines()]
    (base,) = [np.array(r["per_seed"]["auc"]) for r in runs if r["arm"] == "baseline"]
    return np.concatenate([np.array(r["per_seed"]["auc"]) - base for r in runs if r["arm"] == "ae"])


def null_draws(rng: np.random.Generator, races: int) -> dict[str, np.ndarray]:
    """Δ symmetric about 0, three ways: real Δ with random signs, a bimodal mixture
    (seeds that land against seeds that hover), and a heavy tail (Student t, 2 df)."""
    shape = (races, MAX_SEEDS)
    signs = rng.choice([-1.0, 1.0], size=shape)
    return {
        "real, random signs": rng.choice(real_deltas(), size=shape)
        * rng.choice([-1.0, 1.0], size=shape),
        "bimodal ±60 (sd 15)": (60 + 15 * rng.standard_normal(shape)) * signs,
        "heavy-tailed t(2) x 30": 30 * rng.standard_t(2, size=shape),
    }


# ---------------------------------------------------------------------------
# By hand


def test_spending_is_obrien_fleming_type_and_ends_at_alpha() -> None:
    # α(t) = 2 − 2Φ(z_{1−α/2}/√t): all of α at t = 1, next to nothing at t = 1/8.
    assert spending(1.0, 0.05) == pytest.approx(0.05)
    assert spending(0.125, 0.05) == pytest.approx(2 * stats.norm.sf(1.959964 / math.sqrt(0.125)))
    rows = spent_rows(4, 0.05)
    assert rows[-1] == int(0.05 * REFERENCE_ROWS) and list(rows) == sorted(rows)
    assert alpha_each(0.05, 5) == pytest.approx(0.01)


def test_one_look_is_the_sign_flip_test_enumerated_by_hand() -> None:
    # One look of 8 seeds at α = 0.05 is the classical sign-flip test: enumerate all
    # 2^8 sign patterns for the exact p-value and compare the verdicts.
    for x in (
        [3.0, 5.0, 1.0, 4.0, 2.0, 6.0, 7.0, 8.0],  # all positive: p = 2/256, rejected
        [3.0, -5.0, 1.0, 4.0, 2.0, 6.0, 7.0, 8.0],  # p = 8/256 = 0.031, rejected
        [3.0, -5.0, 1.0, -4.0, 2.0, 6.0, 7.0, 8.0],  # p = 36/256 = 0.14, not
    ):
        total = abs(sum(x))
        patterns = itertools.product([-1, 1], repeat=8)
        exact_p = np.mean([abs(np.dot(s, np.abs(x))) >= total - 1e-9 for s in patterns])
        first = first_rejection(np.array([x]), alpha=0.05, round_seeds=8, max_seeds=8)
        assert (first[0] == 0) == (exact_p <= 0.05), (x, exact_p)


def test_decisions_by_hand() -> None:
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(64)
    # A clear +60 with sd 10: better at the first look at which a sign-flip test can.
    better = decide(60 + 10 * noise, alpha=0.05, delta=20, round_seeds=8)
    assert better.verdict == "better" and better.lower is not None and better.lower > 0
    assert better.seeds < 64 and better.mean == pytest.approx(
        np.mean(60 + 10 * noise[: better.seeds])
    )
    worse = decide(-60 + 10 * noise, alpha=0.05, delta=20, round_seeds=8)
    assert worse.verdict == "worse" and worse.upper is not None and worse.upper < 0
    # Centred on 0 with a small spread: no effect larger than δ = 20.
    same = decide(2 * noise, alpha=0.05, delta=20, round_seeds=8)
    assert same.verdict == "equivalent" and -20 < same.lower < same.upper < 20  # type: ignore[operator]
    # A wide spread around 0: nothing can be said at 64 seeds.
    wide = decide(200 * noise, alpha=0.05, delta=20, round_seeds=8)
    assert wide.verdict == "undecided" and wide.seeds == 64
    # Before the first complete round there is no look.
    assert decide([1.0, 2.0, 3.0], alpha=0.05, delta=20, round_seeds=8) == Decision(
        "undecided", None, None, 0, None
    )


def test_the_sequence_holds_the_mean_only_shrinks_and_later_seeds_are_ignored() -> None:
    rng = np.random.default_rng(2)
    x = 15 + 50 * rng.standard_normal(64)
    sequence = looks(x, alpha=0.05, round_seeds=8)
    assert [look.seeds for look in sequence] == list(range(8, 65, 8))
    for previous, look in itertools.pairwise(sequence):
        assert previous.lower <= look.lower and look.upper <= previous.upper
    for look in sequence:
        if math.isfinite(look.lower):
            assert look.lower < look.mean < look.upper
    # Early looks spend next to nothing: unbounded at 8 seeds.
    assert sequence[0].lower == -math.inf and sequence[0].upper == math.inf
    decision = decide(x, alpha=0.05, delta=20, round_seeds=8)
    if decision.verdict != "undecided":
        tail = np.concatenate([x[: decision.seeds], rng.standard_normal(64 - decision.seeds)])
        assert decide(tail, alpha=0.05, delta=20, round_seeds=8) == decision
    # Pure: the same input, the same output.
    assert decide(x, alpha=0.05, delta=20, round_seeds=8) == decision


def test_decide_defaults_suit_an_auc_race() -> None:
    decision = decide(
        list(30 + 10 * np.random.default_rng(3).standard_normal(64)), alpha=0.05, delta=20
    )
    assert decision.verdict == "better"


def test_bad_designs_are_refused() -> None:
    with pytest.raises(ValueError, match="round_seeds"):
        decide([1.0, 2.0], alpha=0.05, delta=20, round_seeds=1)
    with pytest.raises(ValueError, match="multiple"):
        decide([1.0, 2.0], alpha=0.05, delta=20, round_seeds=8, max_seeds=60)
    with pytest.raises(ValueError, match="delta"):
        decide([1.0, 2.0], alpha=0.05, delta=0, round_seeds=2)
    with pytest.raises(ValueError, match="finite"):
        decide([1.0, math.nan], alpha=0.05, delta=20, round_seeds=2)


def test_decide_is_the_rule_simulate_measures_and_its_bounds_agree() -> None:
    rng = np.random.default_rng(4)
    rows = [
        # A review's cases: a later mean outside an earlier look's interval.
        30 * np.random.default_rng(0).standard_t(2, size=(500, 64))[224],
        np.concatenate(
            [15 + 70 * np.random.default_rng(0).standard_normal(48), [-400.0] * 8, [0.0] * 8]
        ),
        *(30 * rng.standard_t(2, size=(8, 64))),
        *(25 + 40 * rng.standard_normal((5, 64))),
        *(3 * rng.standard_normal((3, 64))),
    ]
    draws = np.array(rows)
    out = simulate(draws, alpha=0.05, delta=20, round_seeds=8, max_seeds=64)
    for row, verdict, seeds in zip(draws, out["verdict"], out["seeds"], strict=True):
        decision = decide(row, alpha=0.05, delta=20, round_seeds=8)
        assert (VERDICTS[verdict], int(seeds)) == (decision.verdict, decision.seeds)
        assert decision.lower is not None and decision.upper is not None
        assert decision.lower <= decision.upper
        if decision.verdict == "better":
            assert decision.lower > 0
        elif decision.verdict == "worse":
            assert decision.upper < 0
        elif decision.verdict == "equivalent":
            assert decision.lower > -20 and decision.upper < 20
        else:
            assert decision.lower <= 0 <= decision.upper
            assert not (decision.lower > -20 and decision.upper < 20)
    # The second case: the last round pulls the mean to −40, but the sequence keeps what
    # the earlier looks rejected (a grid scan puts it near [−2.8, 13.3]): equivalent.
    assert decide(rows[1], alpha=0.05, delta=20, round_seeds=8).verdict == "equivalent"


# ---------------------------------------------------------------------------
# Error rates and power, by simulation


def false_decision_rates(
    races: int,
    seed: int,
    spending: str = race.OBRIEN_FLEMING,
    round_sizes: tuple[int, ...] = ROUND_SIZES,
) -> dict[tuple[str, int], tuple[int, int]]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, draw in null_draws(rng, races).items():
        for round_seeds in round_sizes:
            verdict = simulate(
                draw, alpha=0.05, delta=20, round_seeds=round_seeds, max_seeds=64, spending=spending
            )["verdict"]
            false = int(np.isin(verdict, [VERDICTS.index("better"), VERDICTS.index("worse")]).sum())
            out[(name, round_seeds)] = (false, races)
    return out


def assert_at_most_alpha(rates: dict[tuple[str, int], tuple[int, int]], alpha: float) -> None:
    """The false-decision rate is ≤ α within its binomial CI: the CI's low end is ≤ α."""
    for (name, round_seeds), (false, races) in rates.items():
        low = stats.binomtest(false, races).proportion_ci(0.95).low
        print(f"null {name}, rounds of {round_seeds}: {false}/{races} = {false / races:.4f}")
        assert low <= alpha, (name, round_seeds, false, races)


def test_null_races_make_false_decisions_at_most_alpha_fast() -> None:
    assert_at_most_alpha(false_decision_rates(races=300, seed=10), 0.05)
    # New races' default (hsd:-4 in rounds of 8) too.
    new = false_decision_rates(300, 12, race.DEFAULT_SPENDING, (race.DEFAULT_ROUND_SEEDS,))
    assert_at_most_alpha(new, 0.05)


@pytest.mark.slow
def test_null_races_make_false_decisions_at_most_alpha() -> None:
    assert_at_most_alpha(false_decision_rates(races=SLOW_RACES, seed=11), 0.05)


@pytest.mark.slow
def test_null_races_under_the_new_default_make_false_decisions_at_most_alpha() -> None:
    new = false_decision_rates(SLOW_RACES, 13, race.DEFAULT_SPENDING, (race.DEFAULT_ROUND_SEEDS,))
    assert_at_most_alpha(new, 0.05)


def skewed_rate(races: int, seed: int) -> float:
    """Mean zero but skewed (arms that differ, but not in mean): Exp(50) − 50."""
    rng = np.random.default_rng(seed)
    draw = rng.exponential(50, size=(races, 64)) - 50
    verdict = simulate(draw, alpha=0.05, delta=20, round_seeds=8, max_seeds=64)["verdict"]
    return float(np.isin(verdict, [VERDICTS.index("better"), VERDICTS.index("worse")]).mean())


def test_a_skewed_mean_zero_delta_is_decided_at_a_stated_rate() -> None:
    # Not the null the test is exact for (the arms are not exchangeable): measured
    # 0.07–0.09 at α = 0.05 (docs/race.md); a centre of symmetry is not a mean.
    rate = skewed_rate(races=300, seed=12)
    print(f"skewed mean-zero Δ, rounds of 8: false decisions {rate:.3f}")
    assert rate <= 2 * 0.05


def power(races: int, seed: int, alpha: float, round_seeds: int) -> tuple[float, float]:
    """A true Δ of +20 with the real spread (the real Δ, centred, plus 20)."""
    rng = np.random.default_rng(seed)
    real = real_deltas()
    draw = rng.choice(real - real.mean(), size=(races, 64)) + 20
    out = simulate(draw, alpha=alpha, delta=20, round_seeds=round_seeds, max_seeds=64)
    better = out["verdict"] == VERDICTS.index("better")
    return float(better.mean()), float(np.median(out["seeds"][better]))


# (α, round size, least share decided better, most median seeds to it), measured at
# 10,000 races: 0.818 / 40, 0.819 / 48; one of seven candidates: 0.585 / 56, 0.590 / 64.
POWER_CASES: list[tuple[float, int, float, int]] = [(0.05, 8, 0.75, 48), (0.05, 16, 0.75, 48)]


@pytest.mark.parametrize(("alpha", "round_seeds", "at_least", "median_at_most"), POWER_CASES)
def test_power_against_a_true_plus_20_fast(
    alpha: float, round_seeds: int, at_least: float, median_at_most: int
) -> None:
    share, median = power(races=300, seed=13, alpha=alpha, round_seeds=round_seeds)
    print(f"power, rounds of {round_seeds}: {share:.3f} decided better, median {median} seeds")
    assert share >= at_least and median <= median_at_most


@pytest.mark.slow
@pytest.mark.parametrize(
    ("alpha", "round_seeds", "at_least", "median_at_most"),
    [*POWER_CASES, (0.05 / 7, 8, 0.55, 56), (0.05 / 7, 16, 0.55, 64)],
)
def test_power_against_a_true_plus_20(
    alpha: float, round_seeds: int, at_least: float, median_at_most: int
) -> None:
    share, median = power(races=SLOW_RACES, seed=14, alpha=alpha, round_seeds=round_seeds)
    print(f"power at α {alpha:.4f}, rounds of {round_seeds}: {share:.3f}, median {median} seeds")
    assert share >= at_least and median <= median_at_most


def test_another_reference_set_can_be_given_and_the_shipped_one_is_the_default() -> None:
    rng = np.random.default_rng(np.random.SeedSequence([5, 5]))
    data = rng.normal(0.0, 30.0, size=(400, 64))
    settings = {"alpha": 0.05, "round_seeds": 16, "max_seeds": 64}
    shipped = race.first_rejection(data, **settings)
    given = race.first_rejection(data, **settings, signs=race.reference_signs(64))
    assert np.array_equal(shipped, given)
    other = np.where(rng.random((race.REFERENCE_ROWS, 64)) < 0.5, -1.0, 1.0)
    other[0] = 1.0
    elsewhere = race.first_rejection(data, **settings, signs=other)
    # Null data: each set rejects about α of the races, not exactly the same ones.
    assert 0 < (shipped >= 0).sum() < 40 and 0 < (elsewhere >= 0).sum() < 40
    assert not np.array_equal(shipped, elsewhere)
    verdict, _ = race.verdicts(data[:5], **settings, delta=27.0, signs=other)
    assert verdict.shape == (5,)
    with pytest.raises(ValueError, match="row 0 all"):
        race.first_rejection(data, **settings, signs=-other)


# ---------------------------------------------------------------------------
# Spending functions, decidable designs, the rule's fingerprint, empty sets (issue 28)


def test_each_spending_function_by_hand() -> None:
    alpha, t = 0.05, np.array([0.25, 0.5, 1.0])
    pocock = spending(t, alpha, race.POCOCK)
    assert pocock == pytest.approx(alpha * np.log(1 + (math.e - 1) * t))
    for gamma in (-1.0, -2.0, -4.0, 1.0):
        hsd = spending(t, alpha, f"hsd:{gamma:g}")
        assert hsd == pytest.approx(alpha * (1 - np.exp(-gamma * t)) / (1 - math.exp(-gamma)))
    for kind in race.SPENDINGS_SIMULATED:  # each rises to all of α at the last look
        spent = spending(np.linspace(0.05, 1, 20), alpha, kind)
        assert np.all(np.diff(spent) > 0) and spent[-1] == pytest.approx(alpha)
    # Early looks: Pocock spends most, O'Brien–Fleming least, HSD in between by γ.
    early = {k: float(spending(0.25, alpha, k)) for k in race.SPENDINGS_SIMULATED}
    assert early["pocock"] > early["hsd:-1"] > early["hsd:-2"] > early["hsd:-4"]
    assert early["hsd:-4"] > early["obrien-fleming"]
    for bad in ("obf", "hsd:0", "hsd:x", "hsd:nan", ""):
        with pytest.raises(ValueError, match="spending must be"):
            race.check_spending(bad)


def test_the_study_keeps_its_rule_and_other_spending_decides_otherwise() -> None:
    """O'Brien–Fleming is computed as before to the bit: the committed study's rule
    (α 0.05/7, δ 27, rounds of 16 up to 64, battery 1) has the fingerprint it had."""
    study = {"alpha": 0.05 / 7, "delta": 27.0, "round_seeds": 16, "max_seeds": 64}
    assert race.rule_fingerprint(**study).startswith("0afa327c1f62")
    assert race.rule_fingerprint(**study, spending=race.POCOCK) != race.rule_fingerprint(**study)


def test_the_rule_fingerprint_sees_a_change_in_ties_or_the_tolerance(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Battery 1's five continuous rows have no ties, so a change in how ties are
    treated left its fingerprint as it was; battery 2's tied rows see it."""
    study = {"alpha": 0.05 / 7, "delta": 27.0, "round_seeds": 16, "max_seeds": 64}
    before = {b: race.rule_fingerprint(**study, battery=b) for b in (1, 2)}
    assert before[1] != before[2]
    for tolerance in (0.0, -1e-12):  # no tolerance; ties rejected as if above
        monkeypatch.setattr(race, "TIE_TOLERANCE", tolerance)
        race.rule_fingerprint.cache_clear()
        try:
            assert race.rule_fingerprint(**study, battery=2) != before[2], tolerance
            if tolerance == 0.0:  # what battery 1 could not see
                assert race.rule_fingerprint(**study, battery=1) == before[1]
        finally:
            race.rule_fingerprint.cache_clear()
    with pytest.raises(ValueError, match="unknown rule battery"):
        race.rule_fingerprint(**study, battery=3)


def test_an_empty_sequence_is_said_to_be_empty_not_a_point() -> None:
    """Round 1 near +100, round 2 near −100: no one centre fits both looks. The set is
    empty from then on, with no bounds, never [mean, mean]."""
    rng = np.random.default_rng(0)
    x = np.concatenate([100 + rng.normal(0, 1, 8), -100 + rng.normal(0, 1, 8), rng.normal(0, 1, 8)])
    sequence = looks(x, alpha=0.45, round_seeds=8, max_seeds=24, delta=20.0)
    assert not sequence[0].empty and sequence[0].lower is not None
    assert [look.empty for look in sequence[1:]] == [True, True]
    assert all(look.lower is None and look.upper is None for look in sequence[1:])
    from aesweep.confirm import bounds_text

    text = bounds_text({"mean": -0.3, "lower": None, "upper": None, "empty": True}, 20.0)
    assert text.startswith("-0.3 [empty") and "∞" not in text


def test_a_design_that_can_never_decide_is_known_and_the_fewest_seeds_named() -> None:
    # 6 seeds at α 0.025: the smallest sign-flip level is 2/2^6 = 0.031 > 0.025.
    design = {"round_seeds": 2, "spending": race.OBRIEN_FLEMING}
    assert not race.can_decide(alpha=0.025, max_seeds=6, **design)
    assert race.can_decide(alpha=0.025, max_seeds=8, **design)
    assert race.smallest_deciding_max_seeds(alpha=0.025, limit=64, **design) == 8
    assert race.smallest_deciding_max_seeds(alpha=1e-9, limit=16, **design) is None
    # What can_decide says is what the test does: the most extreme data are decided.
    extreme = 5.0 + np.arange(8.0)
    assert decide(extreme, alpha=0.025, round_seeds=2, max_seeds=8).verdict == "better"
    assert decide(extreme[:6], alpha=0.025, round_seeds=2, max_seeds=6).verdict == "undecided"


def test_a_race_extended_within_its_ceiling_keeps_its_error_rate() -> None:
    """Spent over a ceiling of 128 seeds, a race stopped at 64 and then extended to 128
    (or any stop between) is the ceiling's race cut short: its looks spend what they
    would have. Null races, real-shaped and bimodal, under new races' default (hsd:-4,
    rounds of 8): false decisions within 3 binomial standard errors of α or below."""
    rng = np.random.default_rng(np.random.SeedSequence([28, 4]))
    races, alpha = 800, 0.05
    signs = rng.choice([-1.0, 1.0], size=(races, 128))
    bimodal = (60 + 15 * rng.standard_normal((races, 128))) * signs
    real = rng.choice(real_deltas(), size=(races, 128)) * rng.choice([-1.0, 1.0], size=(races, 128))
    design = {"alpha": alpha, "delta": 20.0, "max_seeds": 128}
    for draw in (bimodal, real):
        for stop in (64, 128):
            out = simulate(draw[:, :stop], **design, round_seeds=8, spending=race.DEFAULT_SPENDING)
            wrong = np.isin(out["verdict"], [VERDICTS.index("better"), VERDICTS.index("worse")])
            # At most α, within 3 binomial standard errors of it.
            assert wrong.mean() <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / races), stop


def test_a_finer_reference_set_can_decide_where_the_shipped_one_cannot_yet() -> None:
    """At α 0.05/24 (a search of 24 configs) the shipped B = 4,000 rows allow no rejection
    before 5 rounds of 8 under hsd:-4 (⌊α(t)·B⌋ = 0); 40,000 rows allow one at round 2."""
    extreme = (1 + np.arange(64) * 1e-6)[None, :]  # every Δ of one sign: the clearest case
    design = {"alpha": 0.05 / 24, "round_seeds": 8, "max_seeds": 64, "spending": "hsd:-4"}
    assert race.spent_rows(8, 0.05 / 24, "hsd:-4")[:4] == (0, 0, 0, 0)
    assert race.first_rejection(extreme, **design)[0] == 4
    fine = race.seeded_signs([7], 64, rows=40_000)
    assert race.first_rejection(extreme, **design, signs=fine)[0] == 1
    assert race.simulate(extreme, **design, delta=27.0, signs=fine)["seeds"][0] == 16
    with pytest.raises(ValueError, match=r"B >= 2"):
        race.first_rejection(extreme, **design, signs=fine[:1])
