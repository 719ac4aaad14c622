"""Which spending function and round size should a race use? (issue 28, item 3)

Races with the shipped machinery (:func:`aesweep.race.simulate`: the same sign-flip test,
reference rows and verdicts as ``aesweep confirm``) under each spending function, in rounds
of 8 and 16 up to 64 seeds, at true Δ ∈ {−2δ, −δ, 0, +δ, +2δ}. Per-seed noise: the
committed study's per-seed AUC Δ (``docs/results/study/race/confirm.json``, each
candidate's Δ centred on its own mean, pooled: 400 values, sd ≈ 50, bimodal), resampled;
and a normal of the same sd. Every cell sees the same draws (common random numbers).

The rule that picks the default: of the cells whose power at +δ (P(better)) is within 2
points of O'Brien–Fleming's in rounds of the same size, the one of fewest expected seeds
averaged over the five true Δ, on the real noise.

    python benchmarks/race_spending.py --races 2000 --out docs/results/race_spending.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import numpy as np

from aesweep import race

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "docs/results/study/race/confirm.json"
MAX_SEEDS = 64
ROUND_SIZES = (8, 16)
BETTER, WORSE, EQUIVALENT = (race.VERDICTS.index(v) for v in ("better", "worse", "equivalent"))


def study_noise() -> np.ndarray:
    """The study's per-seed AUC Δ, each candidate's centred on its own mean, pooled."""
    confirmation = json.loads(STUDY.read_text())
    rows = [np.asarray(c["deltas"], dtype=float) for c in confirmation["candidates"]]
    return np.concatenate([d - d.mean() for d in rows if len(d)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--races", type=int, default=2000)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--candidates", type=int, default=7, help="α / m each (the study's 7)")
    parser.add_argument("--delta", type=float, default=27.0, help="the study's margin")
    parser.add_argument("--seed", type=int, default=28)
    parser.add_argument(
        "--noises", nargs="+", choices=("study", "normal"), default=["study", "normal"]
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    alpha = race.alpha_each(args.alpha, args.candidates)
    real = study_noise()
    sd = float(real.std(ddof=1))
    rng = np.random.default_rng(args.seed)
    draws = {
        "study Δ": rng.choice(real, size=(args.races, MAX_SEEDS)),
        "normal": rng.normal(0.0, sd, size=(args.races, MAX_SEEDS)),
    }
    noises = {name: draw for name, draw in draws.items() if name.split()[0] in args.noises}
    effects = [k * args.delta for k in (-2, -1, 0, 1, 2)]
    print(
        f"noise: the study's Δ centred ({len(real)} values, sd {sd:.1f}) and a normal of that "
        f"sd; α {args.alpha:g}/{args.candidates} = {alpha:.5f} each, δ {args.delta:g}, up to "
        f"{MAX_SEEDS} seeds; {args.races} races per cell",
        flush=True,
    )
    cells = []
    for noise_name, noise in noises.items():
        for round_seeds in ROUND_SIZES:
            for spending in race.SPENDINGS_SIMULATED:
                start = time.monotonic()
                cell: dict[str, object] = {
                    "noise": noise_name,
                    "round_seeds": round_seeds,
                    "spending": spending,
                }
                seeds = []
                for k, effect in zip((-2, -1, 0, 1, 2), effects, strict=True):
                    out = race.simulate(
                        noise + effect,
                        alpha=alpha,
                        delta=args.delta,
                        round_seeds=round_seeds,
                        max_seeds=MAX_SEEDS,
                        spending=spending,
                    )
                    verdict, used = out["verdict"], out["seeds"]
                    name = f"{k:+d}δ" if k else "0"
                    cell[f"seeds {name}"] = float(used.mean())
                    cell[f"better {name}"] = float(np.mean(verdict == BETTER))
                    cell[f"worse {name}"] = float(np.mean(verdict == WORSE))
                    cell[f"equivalent {name}"] = float(np.mean(verdict == EQUIVALENT))
                    seeds.append(float(used.mean()))
                cell["null error"] = float(cell["better 0"]) + float(cell["worse 0"])  # type: ignore[arg-type]
                cell["mean seeds"] = float(np.mean(seeds))
                cells.append(cell)
                print(
                    f"{noise_name:8s} rounds {round_seeds:2d} {spending:15s} null err "
                    f"{cell['null error']:.4f}  P(better|+δ) {cell['better +1δ']:.3f}  "
                    f"P(worse|−δ) {cell['worse -1δ']:.3f}  P(equiv|0) {cell['equivalent 0']:.3f}  "
                    "E[seeds] −2δ..+2δ "
                    + " / ".join(f"{s:.1f}" for s in seeds)
                    + f"  mean {cell['mean seeds']:.1f}  ({time.monotonic() - start:.0f} s)",
                    flush=True,
                )
    chosen = choose([c for c in cells if c["noise"] == "study Δ"])
    print(
        f"chosen (study Δ): {chosen['spending']} in rounds of {chosen['round_seeds']}: "
        f"mean E[seeds] {chosen['mean seeds']:.1f}, P(better|+δ) {chosen['better +1δ']:.3f}"
    )
    if args.out:
        settings = {**{k: v for k, v in vars(args).items() if k != "out"}, "alpha_each": alpha}
        settings |= {"noise_sd": sd, "noise_values": len(real), "max_seeds": MAX_SEEDS}
        record = {"settings": settings, "cells": cells, "chosen": chosen}
        args.out.write_text(json.dumps(record, indent=1) + "\n")


def choose(cells: list[dict[str, object]]) -> dict[str, object]:
    """Fewest mean expected seeds among cells within 2 points of O'Brien–Fleming's power
    at +δ in rounds of the same size."""
    reference = {
        c["round_seeds"]: float(c["better +1δ"])  # type: ignore[arg-type]
        for c in cells
        if c["spending"] == race.OBRIEN_FLEMING
    }
    eligible = [
        c
        for c in cells
        if float(c["better +1δ"]) >= reference[c["round_seeds"]] - 0.02  # type: ignore[arg-type]
    ]
    return min(eligible, key=lambda c: float(c["mean seeds"]))  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
