"""The racing search's policy: after each round, which configs go on, and their verdicts.

A racing search (issue 28) races configs as the sampler proposes them. Round t is one
block of ``round_seeds`` fresh seeds, shared by every config that runs in it and by the
baseline, run once on it. After the round:

1. **Decide.** Every config that ran is decided by :mod:`aesweep.race` on all its
   per-seed Δ so far, at α / ``num_samples`` each: the family error over every config the
   search may try is at most α (Bonferroni over a number fixed in advance, so it holds
   however many it ends up trying, and whichever it stops). A config decided better,
   worse or equivalent stops.
2. **Keep the promising.** Of the undecided configs with fewer than ``max_seeds`` seeds,
   the ``keep`` share with the largest mean Δ (at least one) go on to the next round;
   the rest are dropped, undecided: the search stops spending on them. Dropping never
   makes a wrong verdict (a config's test rejects only at its own looks, whatever stops
   it), so it costs no error, only the chance to decide a dropped config later.
3. **Fill the pool.** New configs from the sampler fill the round up to ``pool``, while
   fewer than ``num_samples`` have been tried.

Pure: the same inputs give the same step. It knows nothing of Ray, Tune or the sampler;
``benchmarks/racing_search.py`` measures it against search-then-race on synthetic
surfaces of true Δ with per-seed noise shaped like the real per-seed Δ.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from aesweep import race

__all__ = ["RacingPolicy", "Step", "choose", "next_round"]


@dataclass(frozen=True)
class RacingPolicy:
    """A racing search's settings (docs/race.md, "The racing search")."""

    num_samples: int
    pool: int
    round_seeds: int
    max_seeds: int
    alpha: float
    delta: float
    spending: str = race.DEFAULT_SPENDING
    keep: float = 0.5

    def __post_init__(self) -> None:
        race.check_design(self.round_seeds, self.max_seeds)
        race.check_spending(self.spending)
        if self.num_samples < 1 or self.pool < 1:
            raise ValueError("num_samples and pool must be >= 1")
        if not 0 < self.keep <= 1:
            raise ValueError(f"keep must be in (0, 1], got {self.keep}")

    @property
    def alpha_each(self) -> float:
        """Each config's share of α: α / ``num_samples``."""
        return race.alpha_each(self.alpha, self.num_samples)


@dataclass(frozen=True)
class Step:
    """What follows a round: the verdicts reached, who goes on, who is dropped, and how
    many new configs the sampler is asked for."""

    decided: dict[str, race.Decision] = field(default_factory=dict)
    go_on: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    new: int = 0


def next_round(
    policy: RacingPolicy,
    deltas: Mapping[str, Sequence[float]],
    tried: int,
    signs: np.ndarray | None = None,
) -> Step:
    """The step after a round. ``deltas``: each config that ran in it, its per-seed Δ so
    far in seed order (Δ > 0 better); ``tried``: configs proposed so far, these among
    them. ``signs``: the reference set (:func:`aesweep.race.first_rejection`)."""
    decided: dict[str, race.Decision] = {}
    undecided: list[tuple[float, str]] = []
    for name in sorted(deltas):
        x = np.asarray(deltas[name], dtype=np.float64)
        verdict, look = race.verdicts(
            x[None, :],
            alpha=policy.alpha_each,
            delta=policy.delta,
            round_seeds=policy.round_seeds,
            max_seeds=policy.max_seeds,
            spending=policy.spending,
            signs=signs,
        )
        kind = race.VERDICTS[int(verdict[0])]
        if kind != "undecided":
            seeds = (int(look[0]) + 1) * policy.round_seeds
            decided[name] = race.Decision(kind, None, None, seeds, float(x[:seeds].mean()))
        elif len(x) < policy.max_seeds:
            undecided.append((float(x.mean()), name))
        else:
            decided[name] = race.Decision("undecided", None, None, len(x), float(x.mean()))
    go_on, dropped, new = choose(policy, undecided, tried)
    return Step(decided, go_on, dropped, new)


def choose(
    policy: RacingPolicy, undecided: Sequence[tuple[float, str]], tried: int
) -> tuple[list[str], list[str], int]:
    """Steps 2 and 3 of :func:`next_round`, on the undecided configs that may go on,
    (mean Δ, name) each: who goes on, who is dropped, how many new configs to ask for."""
    ranked = sorted(undecided, key=lambda pair: (-pair[0], pair[1]))  # largest mean Δ first
    kept = min(len(ranked), max(1, math.ceil(policy.keep * len(ranked))), policy.pool)
    go_on = [name for _, name in ranked[:kept]]
    dropped = [name for _, name in ranked[kept:]]
    new = max(0, min(policy.pool - len(go_on), policy.num_samples - tried))
    return go_on, dropped, new
