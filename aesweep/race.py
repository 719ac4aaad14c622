"""Deciding a race: better, worse, equivalent or undecided, valid at every look.

A race adds fresh seeds in rounds of ``round_seeds`` up to ``max_seeds`` and looks at the
per-seed paired differences Δ (candidate − baseline, signed so that Δ > 0 is better)
after every round. Testing at every look with a fixed-size test inflates the error rate
(a t-test at each of 8 looks made false decisions in 14–18 % of null races on data shaped
like ours), so the looks share the error budget, as a group-sequential design does:

- **The test.** Under "no effect" the two arms of a seed are exchangeable, so Δ is
  symmetric about 0: flipping the signs of the Δ gives data just as likely. The test of
  "Δ symmetric about μ" compares |Σ (Δ_i − μ)| with the same sum under B − 1 random sign
  flips (a fixed, seeded set; the observed signs are the B-th). Over random flips this is
  exact for any symmetric distribution, bimodal and heavy-tailed ones included, at any
  n: no normal approximation, no bounds on Δ. With one fixed set the level is that
  set's, which the simulations measure (it is what ships).
- **The looks share α.** Lan & DeMets' O'Brien–Fleming-type spending function
  α(t) = 2 − 2 Φ(z_{1−α/2} / √t), t = n / ``max_seeds``, spends almost nothing early and
  most of α at the end. At each look the sign-flip rows not yet rejected are ranked, and
  the largest are rejected while at most ⌊α(t)·B⌋ rows in all have been; the test rejects
  when the observed row is among them. The observed row is exchangeable with the flipped
  ones, so it is rejected at some look with probability at most α (Hemerik & Goeman 2018
  on tests with random sign flips).
- **The sequence.** At look j, the values μ not rejected at any look so far: a
  confidence sequence that holds the centre of Δ's distribution at every look at once
  with probability ≥ 1 − α. Its hull [lower, upper] is what status and reports show.
- **Verdicts** (:func:`verdicts`, one rule for :func:`decide` and :func:`simulate`), at
  the first look where one holds: ``better`` when μ = 0 is rejected with the mean above
  0 (the sequence lies above 0), ``worse`` likewise below; ``equivalent`` when μ = −δ is
  rejected from above and μ = +δ from below (the sequence lies inside (−δ, δ): no effect
  larger than δ); else ``undecided`` (at ``max_seeds`` the race ends so). A verdict is
  wrong only if the test rejected the true centre, so the chance of any wrong verdict is
  at most α. Several candidates share α by Bonferroni (α / m each; :func:`alpha_each`).

What it assumes: "better" and "worse" need only the exchangeability of the arms under
no effect. "equivalent", and the bounds as bounds on a mean, take Δ − μ as symmetric
(a shift); for a skewed Δ they bound its centre of symmetry, not exactly its mean.
Validity is shown by simulation (``tests/test_race.py``: ≥ 10,000 null races per case
in the slow suite), and ``benchmarks/race_methods.py`` compares methods by error rate
and power.
"""

from __future__ import annotations

import functools
import hashlib
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import stats

Verdict = Literal["better", "worse", "equivalent", "undecided"]
VERDICTS: tuple[Verdict, ...] = ("better", "worse", "equivalent", "undecided")

DEFAULT_ALPHA = 0.05
DEFAULT_DELTA = 20.0  # AUC points (mean return per episode) on LunarLander
DEFAULT_ROUND_SEEDS = 8  # new races' (with DEFAULT_SPENDING); decide's own stays 16
DEFAULT_MAX_SEEDS = 64

# How the looks share α (:func:`spending`). A plan that names none began under O'Brien–
# Fleming, the only one before spending functions could be chosen, and keeps it.
OBRIEN_FLEMING = "obrien-fleming"
POCOCK = "pocock"
HSD_PREFIX = "hsd:"  # Hwang–Shih–DeCani, "hsd:<gamma>"
# New races' spending and round size, chosen by simulation (benchmarks/race_spending.py,
# docs/race.md): of the designs within 2 points of O'Brien–Fleming's power at +δ, the
# one of fewest expected seeds over true Δ in {−2δ, −δ, 0, +δ, +2δ}. The functions
# below default to O'Brien–Fleming, the rule every race before it raced under.
DEFAULT_SPENDING = "hsd:-4"
SPENDINGS_SIMULATED = (OBRIEN_FLEMING, POCOCK, "hsd:-1", "hsd:-2", "hsd:-4")

REFERENCE_ROWS = 4000  # B: the observed signs and 3,999 seeded random sign flips
_STREAM = zlib.crc32(b"aesweep.race.signs")  # the flips' entropy, fixed: decide is pure
# Sums of flipped Δ within this (relative to the data's scale) of the observed one are
# ties, never rejected above it: the same sum in another order differs in its last bits.
TIE_TOLERANCE = 1e-12
_BISECTIONS = 30  # halvings of each bound's bracket, after the grid
_GRID = 128  # grid points over a look's data range (± its spread), for the hull


@dataclass(frozen=True)
class Look:
    """The sequence after one round: ``seeds`` differences, their mean and bounds.

    ``empty``: no centre μ fits every look so far (bounds None). The set only shrinks,
    so it stays empty. Under a shift model that happens only when the true centre was
    rejected (probability ≤ α); more often it says the model fails: the rounds' Δ are
    not one distribution shifted (a skewed Δ, or rounds that disagree)."""

    seeds: int
    mean: float
    lower: float | None
    upper: float | None
    empty: bool = False


@dataclass(frozen=True)
class Decision:
    """A candidate's verdict, the sequence's bounds where it was reached, and its seeds.

    ``seeds``: how many paired differences the verdict rests on (those of the deciding
    look; for ``undecided``, every complete round's). ``lower``/``upper`` are None before
    the first look.
    """

    verdict: Verdict
    lower: float | None
    upper: float | None
    seeds: int
    mean: float | None = None
    empty: bool = False  # the sequence was empty there (:class:`Look`)

    def to_dict(self) -> dict[str, object]:
        return {
            "verdict": self.verdict,
            "lower": self.lower,
            "upper": self.upper,
            "seeds": self.seeds,
            "mean": self.mean,
            "empty": self.empty,
        }


def alpha_each(alpha: float, candidates: int) -> float:
    """Each candidate's share of the family's α (Bonferroni): α / m."""
    return alpha / max(1, candidates)


def check_spending(kind: str) -> str:
    """``kind`` in its one spelling ("hsd:-4.0" is "hsd:-4") if it names a spending
    function :func:`spending` knows, else ValueError."""
    if kind in (OBRIEN_FLEMING, POCOCK):
        return kind
    if isinstance(kind, str) and kind.startswith(HSD_PREFIX):
        try:
            gamma = float(kind.removeprefix(HSD_PREFIX))
        except ValueError:
            gamma = math.nan
        if math.isfinite(gamma) and gamma != 0:
            return f"{HSD_PREFIX}{gamma:g}"
    raise ValueError(
        f"spending must be {OBRIEN_FLEMING!r}, {POCOCK!r} or 'hsd:<gamma>' (Hwang–Shih–DeCani, "
        f"gamma a nonzero number, e.g. 'hsd:-2'), got {kind!r}"
    )


def spending(t: np.ndarray | float, alpha: float, kind: str = OBRIEN_FLEMING) -> np.ndarray:
    """Two-sided α spent by information fraction t (α(1) = α), Lan–DeMets style.

    - ``obrien-fleming``: α(t) = 2 − 2Φ(z_{1−α/2} / √t): almost nothing early.
    - ``pocock``: α(t) = α·ln(1 + (e − 1)·t): evenly, so clear cases stop early.
    - ``hsd:γ`` (Hwang, Shih & DeCani 1990): α(t) = α·(1 − e^{−γt}) / (1 − e^{−γ}):
      γ = 1 is near Pocock, γ = −4 near O'Brien–Fleming.
    """
    kind = check_spending(kind)
    t = np.asarray(t, dtype=np.float64)
    if kind == OBRIEN_FLEMING:  # as before other functions could be chosen, to the bit
        z = stats.norm.ppf(1 - alpha / 2)
        return np.asarray(2 - 2 * stats.norm.cdf(z / np.sqrt(np.maximum(t, 1e-300))))
    if kind == POCOCK:
        return np.asarray(alpha * np.log1p((math.e - 1) * t))
    gamma = float(kind.removeprefix(HSD_PREFIX))
    return np.asarray(alpha * np.expm1(-gamma * t) / math.expm1(-gamma))


@functools.lru_cache(maxsize=16)
def reference_signs(max_seeds: int) -> np.ndarray:
    """(B, max_seeds) signs: row 0 all +1 (the data as observed), then seeded flips."""
    signs = seeded_signs([_STREAM, max_seeds], max_seeds)
    signs.setflags(write=False)
    return signs


def seeded_signs(entropy: Sequence[int], max_seeds: int, rows: int = REFERENCE_ROWS) -> np.ndarray:
    """A reference set of B (``rows``) rows from ``entropy``: row 0 all +1, then random
    flips. The shipped one is :func:`reference_signs`; others, from other entropy, are
    as valid."""
    rng = np.random.default_rng(np.random.SeedSequence(list(entropy)))
    signs = rng.choice(np.array([-1.0, 1.0]), size=(rows, max_seeds))
    signs[0] = 1.0
    return signs


@functools.lru_cache(maxsize=256)
def spent_rows(
    looks: int, alpha: float, kind: str = OBRIEN_FLEMING, rows: int = REFERENCE_ROWS
) -> tuple[int, ...]:
    """How many of the B (``rows``) reference rows may be rejected by each look: ⌊α(t)·B⌋."""
    if looks < 1:
        raise ValueError("a race needs at least one look")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    fractions = np.arange(1, looks + 1) / looks
    spent = spending(fractions, alpha, kind)
    return tuple(int(v) for v in np.floor(spent * rows + 1e-9))


def first_rejection(
    data: np.ndarray,
    *,
    alpha: float,
    round_seeds: int,
    max_seeds: int,
    signs: np.ndarray | None = None,
    spending: str = OBRIEN_FLEMING,
) -> np.ndarray:
    """Per row of ``data`` (shape (R, n), each a race's Δ − μ in seed order), the first
    look (0-based) at which "symmetric about 0" is rejected; −1 if at none of the
    complete looks. Vectorised over rows: R races, or R values of μ for one race.

    ``signs``: another (B, max_seeds) reference set than :func:`reference_signs`' (to
    see how much a verdict owes to the one set that ships, or a finer one for a small
    α: any B ≥ 2, :func:`seeded_signs`); row 0 must be all +1.
    ``spending``: how the looks share α (:func:`spending`)."""
    first, _ = _rejections(
        data,
        alpha=alpha,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        signs=signs,
        spending=spending,
    )
    return first


def _rejections(
    data: np.ndarray,
    *,
    alpha: float,
    round_seeds: int,
    max_seeds: int,
    signs: np.ndarray | None = None,
    spending: str = OBRIEN_FLEMING,
) -> tuple[np.ndarray, np.ndarray]:
    """What :func:`first_rejection` returns, and per row and look the reference rows
    rejected so far (``(R, looks)``: ties and the tolerance act on these first)."""
    check_design(round_seeds, max_seeds)
    rows, n = data.shape
    max_looks = max_seeds // round_seeds
    count = min(n // round_seeds, max_looks)
    if signs is None:
        signs = reference_signs(max_seeds)
    elif (
        signs.ndim != 2
        or signs.shape[0] < 2
        or signs.shape[1] != max_seeds
        or not np.all(signs[0] == 1.0)
    ):
        raise ValueError(f"signs must be (B, {max_seeds}), B >= 2, with row 0 all +1")
    reference = signs.shape[0]  # B
    allowed = spent_rows(max_looks, alpha, spending, reference)
    first = np.full(rows, -1)
    counts = np.zeros((rows, count), dtype=np.int64)  # reference rows rejected by each look
    sums = np.zeros((rows, reference))
    alive = np.ones((rows, reference), dtype=bool)
    rejected = np.zeros(rows, dtype=np.int64)
    for j in range(count):
        block = slice(j * round_seeds, (j + 1) * round_seeds)
        sums += data[:, block] @ signs[:, block].T  # every row's flipped partial sums
        room = allowed[j] - rejected  # rows this look may still reject, per race
        counts[:, j] = rejected
        if not np.any(room > 0):
            continue
        stat = np.where(alive, np.abs(sums), -np.inf)
        # Reject the rows strictly above the (room + 1)-th largest: at most ``room``.
        kth = np.clip(room, 0, reference - 1)
        top = int(kth.max()) + 1  # only the largest few matter: partition, then sort those
        order = -np.partition(-stat, top - 1, axis=1)[:, :top] if top < reference else stat
        order = -np.sort(-order, axis=1)
        cut = order[np.arange(rows), kth]
        cut = np.where(room > 0, cut, np.inf)
        # Rows equal to the observed up to rounding count as ties, never as below it.
        scale = np.max(np.abs(data[:, : block.stop]), axis=1) * (block.stop + 1) * TIE_TOLERANCE
        hit = alive & (stat > (cut + scale)[:, None])
        rejected += hit.sum(axis=1)
        counts[:, j] = rejected
        alive &= ~hit
        newly = (first < 0) & hit[:, 0]
        first[newly] = j
    return first, counts


def _means(data: np.ndarray, round_seeds: int, count: int) -> np.ndarray:
    """(R, count): each row's mean Δ at every complete look."""
    seeds = np.arange(1, count + 1) * round_seeds
    return np.cumsum(data[:, : count * round_seeds], axis=1)[:, seeds - 1] / seeds


def verdicts(
    data: np.ndarray,
    *,
    alpha: float,
    delta: float,
    round_seeds: int,
    max_seeds: int,
    signs: np.ndarray | None = None,
    spending: str = OBRIEN_FLEMING,
) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``data`` (R races, Δ in seed order): the verdict (an index into
    :data:`VERDICTS`) and the look (0-based; −1: none) it came at. The one rule that
    :func:`decide` and :func:`simulate` share.

    ``better``/``worse``: μ = 0 rejected, by the sign of the mean at that look.
    ``equivalent``: μ = −δ rejected with the mean above −δ and μ = +δ rejected with the
    mean below +δ, both by that look. The first look with a verdict decides; at one look
    with both, better or worse comes first. ``signs``, ``spending``: as for
    :func:`first_rejection`.
    """
    rows, n = data.shape
    count = min(n // round_seeds, max_seeds // round_seeds)
    verdict = np.full(rows, VERDICTS.index("undecided"))
    look = np.full(rows, -1)
    if count == 0:
        return verdict, look
    means = _means(data, round_seeds, count)
    never = np.iinfo(np.int64).max

    def rejected_at(mu: float) -> np.ndarray:
        first = first_rejection(
            data - mu,
            alpha=alpha,
            round_seeds=round_seeds,
            max_seeds=max_seeds,
            signs=signs,
            spending=spending,
        )
        return np.where(first >= 0, first, never)

    def mean_at(at: np.ndarray) -> np.ndarray:
        return means[np.arange(rows), np.minimum(at, count - 1)]

    zero, below, above = rejected_at(0.0), rejected_at(-delta), rejected_at(delta)
    below_ok = (below < never) & (mean_at(below) > -delta)
    above_ok = (above < never) & (mean_at(above) < delta)
    equivalent = np.where(below_ok & above_ok, np.maximum(below, above), never)
    first = np.minimum(zero, equivalent)
    decided = first < never
    sign = np.where(mean_at(zero) > 0, VERDICTS.index("better"), VERDICTS.index("worse"))
    kind = np.where(zero <= equivalent, sign, VERDICTS.index("equivalent"))
    verdict[decided] = kind[decided]
    look[decided] = first[decided]
    return verdict, look


def looks(
    deltas: Sequence[float] | np.ndarray,
    *,
    alpha: float,
    round_seeds: int = 16,
    max_seeds: int = DEFAULT_MAX_SEEDS,
    delta: float | None = None,
    spending: str = OBRIEN_FLEMING,
) -> list[Look]:
    """The sequence after every complete round of ``deltas`` (in seed order): its mean
    and the hull [lower, upper] of the values μ not rejected at any look so far.

    The hull holds the whole set, so it covers whenever the set does. It is found on a
    grid (over the data's range while the set is unbounded, then within the previous
    look's hull, which holds this look's set; 0 and ±``delta`` always among the points,
    so the hull agrees with :func:`verdicts`' tests there), refined by bisection at both
    ends. Bounds are ±inf while no μ can be rejected yet (early looks spend almost
    nothing; a sign-flip test on n seeds cannot reach a level below 2 / 2^n). Look j
    uses only its own seeds: later rounds never move an earlier look's bounds.
    """
    x = _checked(deltas)
    check_design(round_seeds, max_seeds)
    count = min(len(x) // round_seeds, max_seeds // round_seeds)
    if count == 0:
        return []
    x = x[: count * round_seeds]
    fixed = [0.0] if delta is None else [0.0, -delta, delta]

    def accepted_by(mu: np.ndarray, look: int) -> np.ndarray:
        head = x[: (look + 1) * round_seeds]  # later looks cannot change "rejected by j"
        first = first_rejection(
            head[None, :] - mu[:, None],
            alpha=alpha,
            round_seeds=round_seeds,
            max_seeds=max_seeds,
            spending=spending,
        )
        return np.asarray(first < 0)

    means = _means(x[None, :], round_seeds, count)[0]
    out = []
    lower, upper = -math.inf, math.inf
    empty = False
    for j in range(count):
        head = x[: (j + 1) * round_seeds]
        if empty:  # a set that only shrinks stays empty
            out.append(Look((j + 1) * round_seeds, float(means[j]), None, None, empty=True))
            continue
        if math.isfinite(lower) and math.isfinite(upper):
            span = (lower, upper)  # this look's set lies inside the last one's
        else:
            reach = float(np.ptp(head)) + 1.0
            span = (float(head.min()) - reach, float(head.max()) + reach)
        grid = np.unique(np.concatenate([np.linspace(*span, _GRID), [means[j], *fixed]]))
        if math.isfinite(lower) and math.isfinite(upper):
            grid = grid[(grid >= lower) & (grid <= upper)]
        ok = accepted_by(grid, j)
        if not ok.any():  # no centre fits every look so far: the set is empty
            empty = True
            out.append(Look((j + 1) * round_seeds, float(means[j]), None, None, empty=True))
            continue
        first_ok = int(np.argmax(ok))
        last_ok = len(ok) - 1 - int(np.argmax(ok[::-1]))
        # Bisect both ends at once between the outermost accepted point and the rejected
        # one beyond it; an end accepted at the grid's edge stays as it was (±inf, or the
        # last look's bound).
        inner = np.array([grid[first_ok], grid[last_ok]])
        outer = np.array([grid[max(first_ok - 1, 0)], grid[min(last_ok + 1, len(grid) - 1)]])
        for _ in range(_BISECTIONS):
            mid = (inner + outer) / 2
            ok_mid = accepted_by(mid, j)
            inner = np.where(ok_mid, mid, inner)
            outer = np.where(ok_mid, outer, mid)
        if first_ok > 0:
            lower = max(lower, float(inner[0]))
        elif not math.isfinite(lower):
            lower = -math.inf
        if last_ok < len(grid) - 1:
            upper = min(upper, float(inner[1]))
        out.append(Look((j + 1) * round_seeds, float(means[j]), lower, upper))
    return out


def _checked(deltas: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(deltas, dtype=np.float64)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        raise ValueError("the paired differences must be a list of finite numbers")
    return x


def decide(
    deltas: Sequence[float] | np.ndarray,
    *,
    alpha: float = DEFAULT_ALPHA,
    delta: float = DEFAULT_DELTA,
    round_seeds: int = 16,
    max_seeds: int = DEFAULT_MAX_SEEDS,
    spending: str = OBRIEN_FLEMING,
) -> Decision:
    """The verdict on per-seed paired differences ``deltas`` (seed order, Δ > 0 better).

    Looks after every complete round; the first look with a verdict decides (a decided
    candidate stops running, so later seeds, if any, are ignored), by :func:`verdicts`,
    the rule :func:`simulate` measures. ``lower``/``upper``: the sequence's hull at that
    look (:func:`looks`). ``alpha`` is this candidate's error rate (a family of m
    candidates: :func:`alpha_each`); ``delta`` the equivalence margin, in the metric's
    units; ``spending`` how the looks share α. Pure: the same inputs, the same output.
    """
    return decide_with_sequence(
        deltas,
        alpha=alpha,
        delta=delta,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        spending=spending,
    )[0]


def decide_with_sequence(
    deltas: Sequence[float] | np.ndarray,
    *,
    alpha: float = DEFAULT_ALPHA,
    delta: float = DEFAULT_DELTA,
    round_seeds: int = 16,
    max_seeds: int = DEFAULT_MAX_SEEDS,
    spending: str = OBRIEN_FLEMING,
) -> tuple[Decision, list[Look]]:
    """:func:`decide`, and the sequence after every look (for status and plots)."""
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    x = _checked(deltas)
    sequence = looks(
        x,
        alpha=alpha,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        delta=delta,
        spending=spending,
    )
    if not sequence:
        return Decision("undecided", None, None, 0, None), sequence
    verdict, at = verdicts(
        x[None, :],
        alpha=alpha,
        delta=delta,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        spending=spending,
    )
    look = sequence[int(at[0])] if at[0] >= 0 else sequence[-1]
    decision = Decision(
        VERDICTS[int(verdict[0])], look.lower, look.upper, look.seeds, look.mean, look.empty
    )
    return decision, sequence


def check_design(round_seeds: int, max_seeds: int) -> None:
    """A race needs ≥ 2 seeds a round and whole rounds up to ``max_seeds``."""
    if round_seeds < 2:
        raise ValueError(f"round_seeds must be >= 2, got {round_seeds}")
    if max_seeds < round_seeds or max_seeds % round_seeds:
        raise ValueError(
            f"max_seeds must be a multiple of round_seeds ({round_seeds}), got {max_seeds}"
        )


# How much a verdict owes to the one reference set that ships: the share of other seeded
# sets under which the same data get the same verdict. Below MARGINAL_BELOW, status,
# report and summary.json call the verdict marginal (docs/race.md).
STABILITY_SETS = 200
MARGINAL_BELOW = 0.9
_STABILITY_STREAM = zlib.crc32(b"aesweep.race.stability")


def verdict_stability(
    deltas: Sequence[float] | np.ndarray,
    *,
    alpha: float,
    delta: float,
    round_seeds: int,
    max_seeds: int,
    spending: str = OBRIEN_FLEMING,
    sets: int = STABILITY_SETS,
) -> float:
    """The share of ``sets`` other seeded reference sets (B rows each, like the shipped
    one, none of them it) under which ``deltas`` get the verdict the shipped set gives,
    at any look. Each set is as valid as the shipped one; a verdict that many of them
    do not give sits on a boundary and owes itself to the set. Pure, and cached."""
    x = _checked(deltas)
    return _stability(
        tuple(float(v) for v in x), alpha, delta, round_seeds, max_seeds, spending, sets
    )


@functools.lru_cache(maxsize=256)
def _stability(
    x: tuple[float, ...],
    alpha: float,
    delta: float,
    round_seeds: int,
    max_seeds: int,
    spending: str,
    sets: int,
) -> float:
    data = np.asarray(x)[None, :]

    def verdict(signs: np.ndarray | None) -> int:
        found, _ = verdicts(
            data,
            alpha=alpha,
            delta=delta,
            round_seeds=round_seeds,
            max_seeds=max_seeds,
            signs=signs,
            spending=spending,
        )
        return int(found[0])

    shipped = verdict(None)
    same = 0
    for k in range(sets):
        same += int(verdict(seeded_signs([_STABILITY_STREAM, max_seeds, k], max_seeds)) == shipped)
    return same / sets


def can_decide(
    *, alpha: float, round_seeds: int, max_seeds: int, spending: str, seeds: int | None = None
) -> bool:
    """Whether the design can reach any verdict: the most extreme data there are (every
    seed's Δ of one sign, magnitudes all alike but distinct) rejected at some look.

    A sign-flip test on n seeds cannot reach a level below 2 / 2^n, and the reference
    rows whose signs agree with the data's on every seed tie with it, so a small race at
    a small α can never reject anything: it would run to ``max_seeds`` for nothing.
    ``seeds``: where the race stops, when α is spent over more (``max_seeds``, the
    ceiling an extension may reach).
    """
    extreme = 1.0 + np.arange(seeds or max_seeds) * 1e-6  # all positive, no two alike
    first = first_rejection(
        extreme[None, :],
        alpha=alpha,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        spending=spending,
    )
    return bool(first[0] >= 0)


def smallest_deciding_max_seeds(
    *, alpha: float, round_seeds: int, spending: str, limit: int
) -> int | None:
    """The fewest seeds (whole rounds, up to ``limit``) with which a race in rounds of
    ``round_seeds`` at ``alpha`` can decide anything; None if none up to ``limit``."""
    for max_seeds in range(round_seeds, limit + 1, round_seeds):
        if can_decide(alpha=alpha, round_seeds=round_seeds, max_seeds=max_seeds, spending=spending):
            return max_seeds
    return None


def simulate(
    draw: np.ndarray,
    *,
    alpha: float,
    delta: float,
    round_seeds: int,
    max_seeds: int,
    chunk: int = 250,
    spending: str = OBRIEN_FLEMING,
    signs: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Many races at once, ended as :func:`decide` ends them (the same :func:`verdicts`):
    ``draw`` has shape (races, max_seeds). Per race, the verdict (an index into
    :data:`VERDICTS`) and the seeds it used (``max_seeds`` when undecided)."""
    check_design(round_seeds, max_seeds)
    verdict = np.empty(draw.shape[0], dtype=np.int64)
    used = np.empty(draw.shape[0], dtype=np.int64)
    for start in range(0, draw.shape[0], chunk):
        part = slice(start, start + chunk)
        v, at = verdicts(
            draw[part],
            alpha=alpha,
            delta=delta,
            round_seeds=round_seeds,
            max_seeds=max_seeds,
            spending=spending,
            signs=signs,
        )
        verdict[part] = v
        used[part] = np.where(at >= 0, (at + 1) * round_seeds, max_seeds)
    return {"verdict": verdict, "seeds": used}


# A fixed battery of paired differences, far below 0 to far above, at the real spread.
_RULE_BATTERY_SEED = 20261217
_RULE_BATTERY_CENTRES = (-60.0, -27.0, 0.0, 27.0, 60.0)
# Battery 2 adds rows with ties, which the five continuous rows of battery 1 almost
# surely lack, so a change in how ties or the tolerance are treated shows: two-point
# ±c rows (every flip's |sum| ties with many others), values on a coarse grid with many
# zeros (both arms censored alike), and ±c with c not a binary fraction (the same sum
# in another order differs in its last bits: the tolerance decides). A plan records its
# battery; one that records none was fingerprinted with battery 1 and keeps it.
RULE_BATTERY = 2
_TIED_CENTRES = (-27.0, 0.0, 27.0)


def _battery(version: int, max_seeds: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Battery ``version``'s rows: (continuous ones, decided with their bounds; tied ones,
    tested at fixed centres μ, which is where ties and the tolerance act, and cheap)."""
    rng = np.random.default_rng(_RULE_BATTERY_SEED)
    noise = rng.normal(0.0, 40.0, size=(len(_RULE_BATTERY_CENTRES), max_seeds))
    rows = [row + centre for centre, row in zip(_RULE_BATTERY_CENTRES, noise, strict=True)]
    if version == 1:
        return rows, []
    if version != 2:
        raise ValueError(f"unknown rule battery {version}")
    tied_rows: list[np.ndarray] = []
    tied = np.random.default_rng([_RULE_BATTERY_SEED, 2])
    for centre in _TIED_CENTRES:
        signs = tied.choice(np.array([-1.0, 1.0]), size=max_seeds)
        tied_rows.append(centre + 50.0 * signs)  # two-point: ties everywhere
        grid = 10.0 * np.round(tied.normal(0.0, 4.0, size=max_seeds))
        grid[tied.random(max_seeds) < 0.4] = 0.0  # censored alike: Δ exactly 0
        tied_rows.append(centre + grid)
        tied_rows.append(
            centre + 27.3 * signs + 0.1 * tied.choice(np.array([-1.0, 1.0]), max_seeds)
        )
    return rows, tied_rows


# The centres μ the tied rows are tested at: the verdicts' own (0, ±δ), the rows' centres
# (where their Δ − μ tie exactly) and a grid across them.
_TIED_GRID = tuple(float(v) for v in np.linspace(-60.0, 60.0, 13))


@functools.lru_cache(maxsize=16)
def rule_fingerprint(
    *,
    alpha: float,
    delta: float,
    round_seeds: int,
    max_seeds: int,
    spending: str = OBRIEN_FLEMING,
    battery: int = 1,
) -> str:
    """SHA-256 of what this code's rule decides, look by look, on a fixed battery of
    paired differences, at a race's settings.

    A race pools its looks under one rule: a continue whose rule decides otherwise (an
    edit of the test, the spending, the ties or the reference rows) must be refused,
    while an edit that leaves every decision and bound as it was need not be.
    ``battery``: the plan's (:data:`RULE_BATTERY` for new plans; 1 before ties were in).
    """
    continuous, tied = _battery(battery, max_seeds)
    out: list[object] = []
    for row in continuous:
        decision, sequence = decide_with_sequence(
            row,
            alpha=alpha,
            delta=delta,
            round_seeds=round_seeds,
            max_seeds=max_seeds,
            spending=spending,
        )
        out.append(
            [decision.verdict, decision.seeds]
            # Bounds to 6 digits: a rule that decides otherwise moves them far more than
            # another CPU's last-bit rounding, which must not refuse a continue.
            + [[look.seeds, _digits(look.lower), _digits(look.upper)] for look in sequence]
        )
    if tied:
        centres = np.unique(np.array([0.0, -delta, delta, *_TIED_CENTRES, *_TIED_GRID]))
        data = (np.array(tied)[:, None, :] - centres[None, :, None]).reshape(-1, max_seeds)
        first, counts = _rejections(
            data, alpha=alpha, round_seeds=round_seeds, max_seeds=max_seeds, spending=spending
        )
        # Each (row, μ): the look that first rejects it, and how many reference rows each
        # look has rejected in all (where ties and the tolerance act first).
        out.append([first.tolist(), counts.tolist()])
    return hashlib.sha256(repr(out).encode()).hexdigest()


def _digits(bound: float | None) -> str:
    return "none" if bound is None else f"{bound:.6g}"
