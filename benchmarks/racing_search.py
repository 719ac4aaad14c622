"""The racing search against search-then-race, on synthetic surfaces (issue 28, item 2).

A surface gives each point x of the unit square (think latent size × log λ) a true Δ;
each seed of a config adds noise shaped like the real per-seed AUC Δ (the study's,
centred and pooled: bimodal, sd ≈ 50). Configs are proposed uniformly at random by both
designs (no sampler learns here: that is the same handicap for both).

- **search-then-race** (what the study did): 30 configs × 4 seeds at 600 episodes, the
  top 3 by mean Δ raced on fresh seeds at 1000 episodes, O'Brien–Fleming in rounds of 16
  up to 64 at α/3 each (the shipped rule of the study), or the new default (hsd:-4,
  rounds of 8).
- **racing search** (:mod:`aesweep.racing`): rounds of 8 fresh seeds at 1000 episodes,
  each config decided after each of its rounds at α/``num_samples``, the promising half
  of the undecided going on, new configs filling the pool.

Per search: whether a config of the planted region (true Δ = +2δ) was decided better
(found), whether any config of true Δ ≤ 0 was (a false find), and the seed-episodes
spent (every run, the baseline's once per seed block, included).

Each config's verdict at each of its looks comes from :func:`aesweep.race.verdicts` on
its whole 64-seed sequence (a look's verdict uses only the seeds up to it); which configs
go on comes from :func:`aesweep.racing.choose`: the shipped policy, step by step.

    python benchmarks/racing_search.py --searches 2000 --out docs/results/racing_search.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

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
    """True Δ at each point (shape (..., 2) → (...))."""
    x, y = points[..., 0], points[..., 1]
    if name == "null":
        return np.zeros(x.shape)
    if name == "planted":  # a fifth of the square at +2δ, the rest from 0 down to −δ
        inside = (x >= 0.6) & (y >= 0.5)
        return np.where(inside, 2 * DELTA, -DELTA * (1 - y))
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
    """Every search: (S, N) true Δ of its configs in proposal order, (S, N, 64) Δ."""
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
        go_on: list[str] = []
        new = min(policy.pool, policy.num_samples)
        while go_on or new:
            running = [int(n) for n in go_on] + list(range(tried, tried + new))
            tried += new
            spent += (len(running) + 1) * r * RACE_EPISODES  # the baseline once a block
            undecided = []
            for c in running:
                seeds[c] += r
                at = seeds[c] // r - 1  # this look, 0-based
                if look[s, c] >= 0 and look[s, c] <= at and verdict[s, c] != UNDECIDED:
                    if verdict[s, c] == BETTER:
                        found |= bool(truth[s, c] > 0)
                        false |= bool(truth[s, c] <= 0)
                elif seeds[c] < MAX_SEEDS:
                    undecided.append((float(means[s, c, seeds[c] - 1]), str(c)))
            go_on, _, new = racing.choose(policy, undecided, tried)
        out.append({"found": found, "false": false, "seed_episodes": spent})
    return out


def search_then_race(
    truth: np.ndarray,
    search_deltas: np.ndarray,
    race_deltas: np.ndarray,
    *,
    round_seeds: int,
    spending: str,
) -> list[dict[str, float]]:
    """(S, 30) true Δ, (S, 30, 4) the search's Δ, (S, 30, 64) fresh Δ for the race."""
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
        race_cost = sum(
            (int((used[s] > b * round_seeds).sum()) + 1) * round_seeds * RACE_EPISODES
            for b in range(blocks)
        )
        better = verdict[s] == BETTER
        out.append(
            {
                "found": bool(np.any(better & (chosen_truth[s] > 0))),
                "false": bool(np.any(better & (chosen_truth[s] <= 0))),
                "seed_episodes": search_cost + race_cost,
            }
        )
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
    parser.add_argument("--num-samples", type=int, default=24)
    parser.add_argument("--pool", type=int, default=6)
    parser.add_argument("--keep", type=float, default=0.5)
    parser.add_argument("--round-seeds", type=int, default=8)
    parser.add_argument("--rows", type=int, default=40_000, help="the racing search's B")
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
    )
    signs = race.seeded_signs([args.seed, 1], MAX_SEEDS, rows=args.rows)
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
        for label, rounds, spending in (
            (
                "search-then-race, O'Brien–Fleming rounds of 16 (the study's)",
                16,
                race.OBRIEN_FLEMING,
            ),
            ("search-then-race, hsd:-4 rounds of 8", 8, race.DEFAULT_SPENDING),
        ):
            results[label] = summary(
                search_then_race(truth30, searched, raced, round_seeds=rounds, spending=spending)
            )
        record["results"][name] = results  # type: ignore[index]
        for label, figures in results.items():
            print(
                f"{name:8s} {label:62s} P(found) {figures['P(found)']:.3f}  P(false better) "
                f"{figures['P(false better)']:.4f}  seed-episodes mean "
                f"{figures['seed_episodes_mean'] / 1000:.0f}k (p90 "
                f"{figures['seed_episodes_p90'] / 1000:.0f}k)",
                flush=True,
            )
        print(f"  ({time.monotonic() - start:.0f} s)", flush=True)
    if args.out:
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
