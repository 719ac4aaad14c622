"""The racing search against search-then-race, on synthetic surfaces (issue 28, item 2).

A surface gives each point x of the unit square (think latent size × log λ) a true Δ;
each seed of a config adds noise shaped like the real per-seed AUC Δ (the study's,
centred and pooled: bimodal, sd ≈ 50). Configs are proposed uniformly at random by both
designs (no sampler learns here: that is the same handicap for both), 30 by each unless
``--num-samples`` says otherwise for the racing search.

- **search-then-race** (what the study did): 30 configs × 4 seeds at 600 episodes, the
  top 3 by mean Δ raced on fresh seeds at 1000 episodes up to 64 at α/3 each, under the
  study's rule (O'Brien–Fleming in rounds of 16) or the new default (hsd:-4, rounds of
  8), to the end or stopping at the round of its first candidate decided better.
- **racing search** (:mod:`aesweep.racing`, the shipped policy and reference set unless
  flags say otherwise): rounds of 4 fresh seeds at 1000 episodes under Pocock spending,
  each config decided after each of its rounds at α/``num_samples``, at most 2 a round,
  dropped below δ/2, the search over at its first config decided better.

Per search: whether a config of the planted region (true Δ = +2δ, or +Kδ for a surface
``planted:K``) was decided better
(found), whether any config of true Δ ≤ 0 was (a false find), and the seed-episodes
spent (every run, the baseline's once per seed block, included). Also the seeds a +2δ
config takes to be decided under each spending function at the racing search's α.

Each config's verdict at each of its looks comes from :func:`aesweep.race.verdicts` on
its whole 64-seed sequence (a look's verdict uses only the seeds up to it); which configs
go on comes from :func:`aesweep.racing.next_round`: the shipped policy, step by step.

    python benchmarks/racing_search.py --searches 2000 \\
        --out docs/results/racing_search/configs_30.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import numpy as np

from aesweep import race, racing

sys.path.insert(0, str(Path(__file__).parent))
from race_spending import study_noise  # the same real Δ as the spending table

DELTA = 27.0  # the study's margin
MAX_SEEDS = 64
BETTER = race.VERDICTS.index("better")
UNDECIDED = race.VERDICTS.index("undecided")
SEARCH_EPISODES, RACE_EPISODES = 600, 1000


def surface(name: str, points: np.ndarray) -> np.ndarray:
    """True Δ at each point (shape (..., 2) → (...)).

    ``planted`` puts a fifth of the square at +2δ; ``planted:K`` at +Kδ (``planted:1``:
    an effect of δ, what a race is powered for), the rest from 0 down to −δ either way.
    """
    x, y = points[..., 0], points[..., 1]
    if name == "null":
        return np.zeros(x.shape)
    kind, _, height = name.partition(":")
    if kind == "planted":
        inside = (x >= 0.6) & (y >= 0.5)
        return np.where(inside, float(height or 2) * DELTA, -DELTA * (1 - y))
    raise ValueError(name)


def first_verdicts(
    deltas: np.ndarray, *, alpha: float, round_seeds: int, spending: str, signs: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Per config (row), its verdict and the look it comes at, if it ran to 64 seeds."""
    verdict = np.empty(len(deltas), dtype=np.int64)
    look = np.empty(len(deltas), dtype=np.int64)
    for start in range(0, len(deltas), 250):
        part = slice(start, start + 250)
        verdict[part], look[part] = race.verdicts(
            deltas[part],
            alpha=alpha,
            delta=DELTA,
            round_seeds=round_seeds,
            max_seeds=MAX_SEEDS,
            spending=spending,
            signs=signs,
        )
    return verdict, look


def racing_search(
    truth: np.ndarray,
    deltas: np.ndarray,
    policy: racing.RacingPolicy,
    signs: np.ndarray | None,
) -> list[dict[str, float]]:
    """Every search: (S, N) true Δ of its configs in proposal order, (S, N, 64) Δ. Which
    configs go on after each round is :func:`aesweep.racing.next_round`'s, step by step."""
    searches, configs, _ = deltas.shape
    verdict, look = first_verdicts(
        deltas.reshape(searches * configs, MAX_SEEDS),
        alpha=policy.alpha_each,
        round_seeds=policy.round_seeds,
        spending=policy.spending,
        signs=signs,
    )
    verdict, look = verdict.reshape(searches, configs), look.reshape(searches, configs)
    means = np.cumsum(deltas, axis=2) / np.arange(1, MAX_SEEDS + 1)
    out = []
    r = policy.round_seeds
    for s in range(searches):
        seeds = np.zeros(configs, dtype=np.int64)
        found = false = False
        tried, spent = 0, 0
        step = racing.Step(new=min(policy.pool, policy.num_samples))
        while not step.finished:
            running = [int(n) for n in step.go_on] + list(range(tried, tried + step.new))
            tried += step.new
            spent += (len(running) + 1) * r * RACE_EPISODES  # the baseline once a block
            standings = []
            for c in running:
                seeds[c] += r
                at = seeds[c] // r - 1  # this look, 0-based
                decided = 0 <= look[s, c] <= at
                kind = race.VERDICTS[int(verdict[s, c])] if decided else "undecided"
                if kind == "better":
                    found |= bool(truth[s, c] > 0)
                    false |= bool(truth[s, c] <= 0)
                mean = float(means[s, c, seeds[c] - 1])
                standings.append(racing.Standing(str(c), kind, mean, int(seeds[c])))
            step = racing.next_round(policy, standings, tried)
        out.append({"found": found, "false": false, "seed_episodes": spent})
    return out


def search_then_race(
    truth: np.ndarray,
    search_deltas: np.ndarray,
    race_deltas: np.ndarray,
    *,
    round_seeds: int,
    spending: str,
    stop_at_better: bool = False,
) -> list[dict[str, float]]:
    """(S, 30) true Δ, (S, 30, 4) the search's Δ, (S, 30, 64) fresh Δ for the race;
    ``stop_at_better``: the race ends with the round of its first candidate decided
    better (those decided in that round count; later ones are never reached)."""
    searches, configs, search_seeds = search_deltas.shape
    top = np.argsort(-search_deltas.mean(axis=2), axis=1, kind="stable")[:, :3]
    rows = np.take_along_axis(race_deltas, top[:, :, None], axis=1)  # (S, 3, 64)
    verdict, look = first_verdicts(
        rows.reshape(searches * 3, MAX_SEEDS),
        alpha=race.alpha_each(0.05, 3),
        round_seeds=round_seeds,
        spending=spending,
        signs=None,
    )
    verdict, look = verdict.reshape(searches, 3), look.reshape(searches, 3)
    used = np.where(look >= 0, (look + 1) * round_seeds, MAX_SEEDS)  # (S, 3)
    chosen_truth = np.take_along_axis(truth, top, axis=1)
    out = []
    for s in range(searches):
        search_cost = (configs + 1) * search_seeds * SEARCH_EPISODES
        # The race's rounds: every live candidate and the baseline on each block.
        blocks = int(used[s].max()) // round_seeds
        better = verdict[s] == BETTER
        if stop_at_better and better.any():
            blocks = int(used[s][better].min()) // round_seeds
            better &= used[s] <= blocks * round_seeds
        race_cost = sum(
            (int((used[s] > b * round_seeds).sum()) + 1) * round_seeds * RACE_EPISODES
            for b in range(blocks)
        )
        out.append(
            {
                "found": bool(np.any(better & (chosen_truth[s] > 0))),
                "false": bool(np.any(better & (chosen_truth[s] <= 0))),
                "seed_episodes": search_cost + race_cost,
            }
        )
    return out


def decision_seeds(noise: np.ndarray, alpha_each: float, rng: np.random.Generator) -> dict:
    """Mean seeds (and quartiles) to decide a +2δ config, per design, with the shipped
    reference set: why the racing search's spending is Pocock in rounds of 4."""
    x = 2 * DELTA + rng.choice(noise, size=(2000, MAX_SEEDS))
    out = {}
    for label, rounds, spending in (
        ("pocock, rounds of 4", 4, race.POCOCK),
        ("hsd:-4, rounds of 4", 4, race.DEFAULT_SPENDING),
        ("hsd:-4, rounds of 8", 8, race.DEFAULT_SPENDING),
    ):
        verdict, look = first_verdicts(
            x, alpha=alpha_each, round_seeds=rounds, spending=spending, signs=None
        )
        seeds = np.where(look >= 0, (look + 1) * rounds, MAX_SEEDS)
        out[label] = {
            "P(better)": float(np.mean(verdict == BETTER)),
            "seeds_mean": float(seeds.mean()),
            "seeds_quartiles": [float(q) for q in np.quantile(seeds, [0.25, 0.5, 0.75])],
        }
    return out


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    cost = np.array([r["seed_episodes"] for r in rows], dtype=float)
    return {
        "P(found)": float(np.mean([r["found"] for r in rows])),
        "P(false better)": float(np.mean([r["false"] for r in rows])),
        "seed_episodes_mean": float(cost.mean()),
        "seed_episodes_p90": float(np.quantile(cost, 0.9)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--searches", type=int, default=2000)
    parser.add_argument("--num-samples", type=int, default=30)  # as search-then-race tries
    parser.add_argument("--pool", type=int, default=racing.DEFAULT_POOL)
    parser.add_argument("--keep", type=float, default=1.0)
    parser.add_argument("--round-seeds", type=int, default=racing.DEFAULT_ROUND_SEEDS)
    parser.add_argument("--spending", default=racing.DEFAULT_SPENDING)
    parser.add_argument("--futility", type=float, default=None, help="default: δ/2")
    parser.add_argument("--no-stop", action="store_true", help="go on after a find")
    parser.add_argument(
        "--rows", type=int, default=0, help="the racing search's B; 0: the shipped set"
    )
    parser.add_argument("--surfaces", nargs="+", default=["null", "planted"])
    parser.add_argument("--seed", type=int, default=2812)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    noise = study_noise()
    policy = racing.RacingPolicy(
        num_samples=args.num_samples,
        pool=args.pool,
        round_seeds=args.round_seeds,
        max_seeds=MAX_SEEDS,
        alpha=0.05,
        delta=DELTA,
        keep=args.keep,
        spending=args.spending,
        futility=args.futility,
        stop_at_better=not args.no_stop,
    )
    signs = race.seeded_signs([args.seed, 1], MAX_SEEDS, rows=args.rows) if args.rows else None
    record: dict[str, object] = {"settings": {**vars(args), "out": None}, "results": {}}
    for name in args.surfaces:
        rng = np.random.default_rng([args.seed, len(name)])
        n = args.num_samples
        points = rng.random((args.searches, n, 2))
        truth = surface(name, points)
        deltas = truth[..., None] + rng.choice(noise, size=(args.searches, n, MAX_SEEDS))
        start = time.monotonic()
        results = {"racing search": summary(racing_search(truth, deltas, policy, signs))}
        points30 = rng.random((args.searches, 30, 2))
        truth30 = surface(name, points30)
        searched = truth30[..., None] + rng.choice(noise, size=(args.searches, 30, 4))
        raced = truth30[..., None] + rng.choice(noise, size=(args.searches, 30, MAX_SEEDS))
        for label, rounds, spending, stop in (
            (
                "search-then-race, O'Brien–Fleming rounds of 16 (the study's)",
                16,
                race.OBRIEN_FLEMING,
                False,
            ),
            ("search-then-race, hsd:-4 rounds of 8", 8, race.DEFAULT_SPENDING, False),
            (
                "search-then-race, hsd:-4 rounds of 8, stop at the first better",
                8,
                race.DEFAULT_SPENDING,
                True,
            ),
        ):
            results[label] = summary(
                search_then_race(
                    truth30,
                    searched,
                    raced,
                    round_seeds=rounds,
                    spending=spending,
                    stop_at_better=stop,
                )
            )
        record["results"][name] = results  # type: ignore[index]
        for label, figures in results.items():
            print(
                f"{name:8s} {label:66s} P(found) {figures['P(found)']:.3f}  P(false better) "
                f"{figures['P(false better)']:.4f}  seed-episodes mean "
                f"{figures['seed_episodes_mean'] / 1000:.0f}k (p90 "
                f"{figures['seed_episodes_p90'] / 1000:.0f}k)",
                flush=True,
            )
        print(f"  ({time.monotonic() - start:.0f} s)", flush=True)
    record["decision_seeds"] = decision_seeds(
        noise, policy.alpha_each, np.random.default_rng([args.seed, 99])
    )
    for label, figures in record["decision_seeds"].items():
        print(f"a +2δ config, {label}: decided in {figures['seeds_mean']:.1f} seeds on average")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
