"""The confirmation's learning curves: the 3 confirmed configs against the baseline.

.venv/bin/python docs/results/optuna/plot_confirm.py   # writes confirm_returns.png here
"""

from __future__ import annotations

import json
from pathlib import Path

from aesweep import report, results

here = Path(__file__).resolve().parent
runs = [json.loads(line) for line in (here / "confirm_runs.jsonl").read_text().splitlines()]
spec = results.load_experiment_spec(here)  # spec.yaml of the sweep, copied here
arms = []
for run in sorted(runs, key=lambda r: r["arm"] == "baseline"):
    ae = run["config"]["ae"]
    label = (
        "baseline"
        if run["arm"] == "baseline"
        else f"latent {ae['latent_dim']}, λ {ae['contractive_lambda']:.1e}, "
        f"σ_AE {ae['noise_std']:.4f}"
    )
    arms.append((label, {"per_seed": run["per_seed"]}))
report._curve_plot(arms, "returns", 0.01, spec, here / "confirm_returns.png")
print(here / "confirm_returns.png")
