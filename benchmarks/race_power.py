"""Which margin δ can a race of m candidates decide within its seeds? (issue 20)

For each δ, races of the real per-seed AUC Δ spread (``docs/results/optuna/confirm_runs.jsonl``,
centred) shifted by a true effect: at a true +δ, the share decided ``better``; at a true 0,
the share decided ``equivalent`` (no effect larger than ±δ); both by the shipped rule
(:func:`aesweep.race.simulate`), at α/m each, rounds of ``--round-seeds`` up to
``--max-seeds``.

    python benchmarks/race_power.py --candidates 7 --races 2000 --out docs/results/study/power.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import numpy as np

from aesweep import race

sys.path.insert(0, str(Path(__file__).parent))
from race_methods import real_deltas  # the same real Δ as the method comparison

BETTER, EQUIVALENT = race.VERDICTS.index("better"), race.VERDICTS.index("equivalent")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=7)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--round-seeds", type=int, default=16)
    parser.add_argument("--max-seeds", type=int, default=64)
    parser.add_argument("--races", type=int, default=2000)
    parser.add_argument("--deltas", type=float, nargs="+", default=[20, 25, 30, 35, 40])
    parser.add_argument("--seed", type=int, default=20)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    alpha = race.alpha_each(args.alpha, args.candidates)
    centred = real_deltas() - real_deltas().mean()
    rng = np.random.default_rng(args.seed)
    rows = []
    print(
        f"real Δ sd {centred.std(ddof=1):.1f}; α {args.alpha:g}/{args.candidates} = {alpha:.4f}; "
        f"rounds of {args.round_seeds} up to {args.max_seeds}; {args.races} races per cell"
    )
    for delta in args.deltas:
        row: dict[str, float] = {"delta": delta}
        for name, effect, verdict in (("better", delta, BETTER), ("equivalent", 0.0, EQUIVALENT)):
            draw = rng.choice(centred, size=(args.races, args.max_seeds)) + effect
            out = race.simulate(
                draw,
                alpha=alpha,
                delta=delta,
                round_seeds=args.round_seeds,
                max_seeds=args.max_seeds,
            )
            hit = out["verdict"] == verdict
            row[f"{name}_share"] = float(hit.mean())
            row[f"{name}_median_seeds"] = float(np.median(out["seeds"][hit])) if hit.any() else None
        rows.append(row)
        print(
            f"δ {delta:g}: better at +δ {row['better_share']:.3f} (median "
            f"{row['better_median_seeds']}), equivalent at 0 {row['equivalent_share']:.3f} "
            f"(median {row['equivalent_median_seeds']})",
            flush=True,
        )
    if args.out:
        record = {**{k: v for k, v in vars(args).items() if k != "out"}, "alpha_each": alpha}
        args.out.write_text(json.dumps({"settings": record, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
