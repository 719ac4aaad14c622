"""The baseline's own noise sensitivity: episodes to threshold and episode length against σ_env.

    python docs/results/baseline_noise/plot.py RUNS_DIR   # RUNS_DIR/sigma_<σ>/result.json

Writes noise.png and noise.json (per seed: episodes to threshold, mean episode length)
beside this file.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).resolve().parent
runs = sorted(Path(sys.argv[1]).glob("sigma_*/result.json"))
rows = []
for path in runs:
    result = json.loads(path.read_text())
    sigma = result["config"]["scenario"]["obs_noise_std"]
    per_seed = result["per_seed"]
    rows.append(
        {
            "sigma_env": sigma,
            "episodes": result["config"]["budget"]["episodes"],
            "episodes_to_threshold": per_seed["episodes_to_threshold"],
            "reached": per_seed["reached"],
            "mean_episode_steps": [float(np.mean(s)) for s in per_seed["episode_steps"]],
            "auc": per_seed["auc"],
        }
    )
rows.sort(key=lambda r: r["sigma_env"])
(here / "noise.json").write_text(json.dumps(rows, indent=1) + "\n")

fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
x = np.arange(len(rows))
for i, row in enumerate(rows):
    e2t = np.asarray(row["episodes_to_threshold"], dtype=float)
    reached = np.asarray(row["reached"], dtype=bool)
    jitter = np.linspace(-0.12, 0.12, len(e2t))
    left.scatter(i + jitter[reached], e2t[reached], color="C0", s=24)
    left.scatter(i + jitter[~reached], e2t[~reached], color="C3", marker="x", s=30)
    right.scatter(i + jitter, row["mean_episode_steps"], color="C0", s=24)
labels = [f"{r['sigma_env']:g}" for r in rows]
for ax in (left, right):
    ax.set_xticks(x, labels)
    ax.set_xlabel("σ_env (observation noise)")
left.axhline(rows[0]["episodes"] + 1, color="grey", linestyle=":", linewidth=1)
left.set_ylabel("episodes to threshold (x: not reached, at N + 1)")
right.set_ylabel("mean episode length (env steps)")
left.set_title("baseline DQN: episodes to threshold per seed")
right.set_title("baseline DQN: mean episode length per seed")
fig.tight_layout()
fig.savefig(here / "noise.png", dpi=110)
print(json.dumps(rows))
