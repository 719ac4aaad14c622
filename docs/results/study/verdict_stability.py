"""How much does each of the race's verdicts owe to the one set of sign flips that ships?

The race's test compares the observed Δ with B = 4,000 seeded random sign flips
(aesweep.race.reference_signs), fixed before the race began: its error rate is that
set's, which the simulations in tests/test_race.py measure. Another equally valid set
would give a verdict near a boundary the other way. This script decides every candidate
again, on the same Δ, under S other seeded sets, and counts how often each verdict comes
out at the same look as the race's. A verdict that a minority of sets give is one to
quote with that caveat.

    python docs/results/study/verdict_stability.py > docs/results/study/verdict_stability.txt
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from aesweep import race

HERE = Path(__file__).resolve().parent
SETS = 1000
STREAM = 20_261_218  # this script's own: not the race's reference stream


def main() -> None:
    confirmation = json.loads((HERE / "race" / "confirm.json").read_text())
    s = confirmation["settings"]
    alpha, delta = confirmation["alpha_each"], s["delta"]
    round_seeds, max_seeds = s["round_seeds"], s["max_seeds"]
    rows = confirmation["candidates"]
    counts = {row["trial_id"]: Counter() for row in rows}
    for k in range(SETS):
        signs = race.seeded_signs([STREAM, k], max_seeds)
        for row in rows:
            data = np.asarray(row["deltas"], dtype=float)[None, :]
            verdict, look = race.verdicts(
                data,
                alpha=alpha,
                delta=delta,
                round_seeds=round_seeds,
                max_seeds=max_seeds,
                signs=signs,
                spending=race.OBRIEN_FLEMING,  # the study's plan names none: it raced so
            )
            name = race.VERDICTS[int(verdict[0])]
            at = int(look[0])
            seeds = (at + 1) * round_seeds if at >= 0 else len(row["deltas"])
            counts[row["trial_id"]][f"{name} at {seeds}"] += 1
    print(
        f"{SETS} other reference sets of {race.REFERENCE_ROWS} sign flips; α {alpha:.4g} "
        f"each, δ {delta:g}, rounds of {round_seeds} up to {max_seeds}. "
        "'undecided at n' for a candidate the race stopped at n: under that set it would "
        "have raced on, on seeds never run."
    )
    for row in rows:
        decided = row["decision"]["verdict"]
        ours = f"{decided} at {row['decision']['seeds']}"
        share = counts[row["trial_id"]][ours] / SETS
        others = ", ".join(
            f"{key} {n / SETS:.1%}"
            for key, n in counts[row["trial_id"]].most_common()
            if key != ours
        )
        print(
            f"{row['trial_id']:<16} race: {ours:<17} same under {share:6.1%} of sets"
            + (f"; else {others}" if others else "")
        )


if __name__ == "__main__":
    main()
