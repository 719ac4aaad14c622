from __future__ import annotations

import math

from aesweep.config import TrialConfig
from aesweep.metrics import METRIC_NAMES
from aesweep.pipeline import run_trial

TINY = {
    "seeds": 2,
    "ae": {"latent_dim": 3, "max_steps": 200, "dataset_size": 1000, "validation_size": 200},
    "budget": {"episodes": 6},
    "metrics": {"window": 3, "eval_episodes": 1, "threshold": -1000.0},
}


def without_timing(result: dict) -> dict:
    result = dict(result)
    result.pop("timing")
    if "baseline" in result:
        result["baseline"] = without_timing(result["baseline"])
    return result


def test_paired_trial_is_reproducible_and_complete() -> None:
    config = TrialConfig.from_dict(TINY)
    a = run_trial(config, with_baseline=True)
    b = run_trial(config, with_baseline=True)
    assert without_timing(a) == without_timing(b)

    assert a["arm"] == "ae" and a["seeds"] == [0, 1]
    assert a["baseline"]["arm"] == "baseline" and a["baseline"]["ae"] is None
    for name in METRIC_NAMES:
        assert len(a["per_seed"][name]) == 2
        assert set(a["aggregate"][name]) == {"mean", "iqm", "ci95"}
    # A threshold of -1000 is reached as soon as the window fills: episode W = 3.
    assert a["per_seed"]["episodes_to_threshold"] == [3, 3]
    assert a["per_seed"]["reached"] == [True, True]
    steps = a["per_seed"]["episode_steps"]
    assert a["per_seed"]["steps_to_threshold"] == [sum(s[:3]) for s in steps]
    assert a["gain"]["per_seed"] == [1.0, 1.0]
    assert 0.0 <= a["gain"]["probability_of_improvement"]["auc"] <= 1.0
    timing = a["timing"]
    assert timing["env_steps"] == sum(sum(s) for s in steps)
    assert timing["ae_wall_s"] > 0 and timing["agent_steps_per_s"] > 0
    ae = a["ae"]
    assert len(ae["train_loss"]) == 2 and ae["val_loss"][0][-1] < ae["val_loss"][0][0]


def test_different_seed_gives_different_curves() -> None:
    config = TrialConfig.from_dict(TINY)
    a = run_trial(config)
    b = run_trial(config.with_overrides({"seed": 10}))
    assert a["per_seed"]["returns"] != b["per_seed"]["returns"]
    assert a["ae"]["val_loss"] != b["ae"]["val_loss"]
    assert all(math.isfinite(r) for rs in a["per_seed"]["returns"] for r in rs)
