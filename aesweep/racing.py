"""The racing search's policy: after each round, who goes on, who stops, how many are new.

A racing search (issue 28, docs/race.md "The racing search") races configs as the
sampler proposes them. Round t is one block of ``round_seeds`` fresh seeds, shared by
every config that runs in it and by the baseline, run once on it. After the round every
config that ran in it has a verdict from :mod:`aesweep.race` on all its per-seed Δ so
far, at α / ``family`` each (``family``: ``num_samples`` times the scenarios, fixed in
advance, so the family error is at most α however many configs the search ends up
trying and whichever it stops: Bonferroni). Then, in order:

1. **Stop at a find.** With ``stop_at_better``, a config decided better ends the search:
   its question (is any config better than the baseline by this test?) is answered. A
   *marginal* better (one that other, equally valid reference sets do not give,
   :func:`aesweep.race.verdict_stability`) stops, but does not end the search.
2. **Stop the decided.** A config decided better, worse or equivalent stops.
3. **Drop the unpromising.** An undecided config whose mean Δ is below ``futility`` (by
   default δ/2: well short of the effect the search is for), or that has run
   ``max_seeds``, stops, undecided. Dropping never makes a wrong verdict (a config's
   test rejects only at its own looks, whatever stops it); it costs only the chance to
   decide that config later.
4. **Keep the promising.** Of the rest, the ``keep`` share with the largest mean Δ (at
   least one), at most ``pool``, go on to the next round.
5. **Fill the pool.** New configs from the sampler fill the round up to ``pool``, while
   fewer than ``num_samples`` have been tried.

Pure: the same standings give the same step. It knows nothing of Ray, Tune or the
sampler; ``benchmarks/racing_search.py`` measures it against search-then-race on
synthetic surfaces of true Δ with per-seed noise shaped like the real per-seed Δ.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from aesweep import race

__all__ = [
    "DEFAULT_POOL",
    "DEFAULT_ROUND_SEEDS",
    "DEFAULT_SPENDING",
    "RacingPolicy",
    "Standing",
    "Step",
    "choose",
    "next_round",
]

# Chosen by benchmarks/racing_search.py (docs/race.md, "The racing search"; its
# "decision_seeds" in docs/results/racing_search/): rounds of 4 under Pocock spending
# decide a clear +2δ config in fewer seeds than under hsd:-4 at α/m with the shipped
# reference set, and the search spends most of its seeds on such first decisions.
DEFAULT_ROUND_SEEDS = 4
DEFAULT_SPENDING = race.POCOCK
DEFAULT_POOL = 2


@dataclass(frozen=True)
class RacingPolicy:
    """A racing search's settings (docs/race.md, "The racing search")."""

    num_samples: int
    round_seeds: int
    max_seeds: int
    alpha: float
    delta: float
    pool: int = DEFAULT_POOL
    spending: str = DEFAULT_SPENDING
    keep: float = 1.0
    futility: float | None = None  # None: δ/2
    stop_at_better: bool = True
    family: int = 0  # configs α is shared over; 0: num_samples

    def __post_init__(self) -> None:
        race.check_design(self.round_seeds, self.max_seeds)
        race.check_spending(self.spending)
        if self.num_samples < 1 or self.pool < 1:
            raise ValueError("num_samples and pool must be >= 1")
        if not 0 < self.keep <= 1:
            raise ValueError(f"keep must be in (0, 1], got {self.keep}")
        if self.family and self.family < self.num_samples:
            raise ValueError(f"family must be >= num_samples, got {self.family}")

    @property
    def alpha_each(self) -> float:
        """Each config's share of α: α / ``family``."""
        return race.alpha_each(self.alpha, self.family or self.num_samples)

    @property
    def drop_below(self) -> float:
        """The mean Δ under which an undecided config is dropped."""
        return self.delta / 2 if self.futility is None else self.futility


@dataclass(frozen=True)
class Standing:
    """A config after a round it ran in: its verdict so far, mean Δ and seeds."""

    name: str
    verdict: str  # one of aesweep.race.VERDICTS, or "failed"
    mean: float
    seeds: int
    marginal: bool = False  # a decided verdict other reference sets do not all give


@dataclass(frozen=True)
class Step:
    """What follows a round: who goes on, who stopped undecided (dropped), how many new
    configs the sampler is asked for, and whether the search is over."""

    go_on: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    new: int = 0
    found: list[str] = field(default_factory=list)  # decided better (not marginal) in it

    @property
    def finished(self) -> bool:
        return not self.go_on and not self.new


def next_round(policy: RacingPolicy, standings: Sequence[Standing], tried: int) -> Step:
    """The step after a round. ``standings``: every config that ran in it; ``tried``:
    configs proposed so far, these among them."""
    found = sorted(s.name for s in standings if s.verdict == "better" and not s.marginal)
    undecided = [s for s in standings if s.verdict == "undecided"]
    if policy.stop_at_better and found:
        return Step(dropped=sorted(s.name for s in undecided), found=found)
    promising = [
        (s.mean, s.name)
        for s in undecided
        if s.seeds < policy.max_seeds and s.mean >= policy.drop_below
    ]
    go_on, dropped, new = choose(policy, promising, tried)
    unpromising = sorted({s.name for s in undecided} - {name for _, name in promising})
    return Step(go_on, sorted(dropped + unpromising), new, found)


def choose(
    policy: RacingPolicy, promising: Sequence[tuple[float, str]], tried: int
) -> tuple[list[str], list[str], int]:
    """Steps 4 and 5 of the module's policy, on the promising configs, (mean Δ, name)
    each: who goes on, who is dropped, how many new configs to ask for."""
    ranked = sorted(promising, key=lambda pair: (-pair[0], pair[1]))  # largest mean Δ first
    kept = min(len(ranked), max(1, math.ceil(policy.keep * len(ranked))), policy.pool)
    go_on = [name for _, name in ranked[:kept]]
    dropped = [name for _, name in ranked[kept:]]
    new = max(0, min(policy.pool - len(go_on), policy.num_samples - tried))
    return go_on, dropped, new
