"""Null races on normal noise (sd 50.3), 10,000: the chosen design and the one before.

python docs/results/race_spending/null_normal.py
"""

import json
from pathlib import Path

import numpy as np

from aesweep import race

alpha = 0.05 / 7
rng = np.random.default_rng(2028)
draw = rng.normal(0, 50.3, size=(10000, 64))
out = {}
for round_seeds, spending in ((8, "hsd:-4"), (16, "obrien-fleming")):
    races = race.simulate(
        draw, alpha=alpha, delta=27.0, round_seeds=round_seeds, max_seeds=64, spending=spending
    )
    wrong = float(np.isin(races["verdict"], [0, 1]).mean())  # better or worse: both wrong
    out[f"{spending} rounds {round_seeds}"] = wrong
    print(spending, round_seeds, wrong, flush=True)
Path(__file__).with_name("null_normal.json").write_text(json.dumps(out, indent=1) + "\n")
