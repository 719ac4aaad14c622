"""One trial, top to bottom: pretrain the autoencoders, train the DQN agents, score them.

Plain Python, no Ray: the CLI, the Ray trainable and the tests all call these functions.
Results come back as data (JSON-able dicts), never as logging side effects.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import aesweep
from aesweep.autoencoder import pretrain
from aesweep.config import TrialConfig
from aesweep.dqn import Progress, train_dqn
from aesweep.env import env_dims
from aesweep.metrics import (
    LOWER_IS_BETTER,
    METRIC_NAMES,
    aggregate,
    gains,
    probability_of_improvement,
    seed_metrics,
)
from aesweep.seeding import stream

ProgressFn = Callable[[Progress], None]


def run_arm(
    config: TrialConfig,
    progress: ProgressFn | None = None,
    checkpoint_every: int | None = None,
    on_checkpoint: Callable[[dict[str, Any], Progress], None] | None = None,
    resume: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run ``config.arm`` on K seeds; the ``result.json`` structure for one arm.

    The checkpoint arguments go to :func:`aesweep.dqn.train_dqn`. On resume the
    autoencoders are pretrained again: that is deterministic, so they come out the same.
    """
    start = time.perf_counter()
    obs_dim, _ = env_dims(config.scenario.env_id)

    ae_section: dict[str, Any] | None = None
    encoder = None
    ae_wall_s = 0.0
    if config.arm == "ae":
        ae = pretrain(config.ae, config.scenario.env_id, obs_dim, config.seed_list)
        encoder = ae.encoder
        ae_wall_s = ae.wall_s
        ae_section = {
            "eval_steps": ae.eval_steps,
            "train_loss": ae.train_loss,
            "val_loss": ae.val_loss,
            "best_step": ae.best_step,
            "steps": ae.steps,
        }

    run = train_dqn(config, encoder, progress, checkpoint_every, on_checkpoint, resume)
    per_seed_metrics = [
        seed_metrics(r, s, e, config.metrics.threshold, config.metrics.window)
        for r, s, e in zip(run.returns, run.episode_steps, run.eval_returns, strict=True)
    ]
    per_seed: dict[str, Any] = {
        "returns": run.returns,
        "episode_steps": run.episode_steps,
        "losses": run.losses,
        "eval_returns": run.eval_returns,
    }
    for name in METRIC_NAMES:
        per_seed[name] = [getattr(m, name) for m in per_seed_metrics]
    boot = stream(config.seed, "bootstrap")
    env_steps = sum(run.env_steps)
    return {
        "version": aesweep.__version__,
        "config": config.to_dict(),
        "arm": config.arm,
        "seeds": config.seed_list,
        "per_seed": per_seed,
        "aggregate": {name: aggregate(per_seed[name], boot) for name in METRIC_NAMES},
        "ae": ae_section,
        "timing": {
            "wall_s": time.perf_counter() - start,
            "ae_wall_s": ae_wall_s,
            "dqn_wall_s": run.wall_s,
            "eval_wall_s": run.eval_wall_s,
            "env_steps": env_steps,
            "agent_steps_per_s": env_steps / run.wall_s if run.wall_s > 0 else None,
        },
    }


def compare(result: dict[str, Any], baseline: dict[str, Any], seed: int) -> dict[str, Any]:
    """Gain of an AE arm over its paired baseline (same seeds and scenario)."""
    if result["seeds"] != baseline["seeds"]:
        raise ValueError("paired arms must run on the same seeds")
    aug, base = result["per_seed"], baseline["per_seed"]
    per_seed = gains(base["episodes_to_threshold"], aug["episodes_to_threshold"])
    boot = stream(seed, "bootstrap")
    improvement = {
        name: probability_of_improvement(aug[name], base[name], LOWER_IS_BETTER.get(name, False))
        for name in ("episodes_to_threshold", "steps_to_threshold", "auc", "final_return")
    }
    return {
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed, boot),
        "probability_of_improvement": improvement,
    }


def run_trial(
    config: TrialConfig,
    with_baseline: bool = False,
    progress: ProgressFn | None = None,
    on_arm_start: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The full trial: the configured arm, and optionally its paired baseline and gain."""
    if on_arm_start:
        on_arm_start(config.arm)
    result = run_arm(config, progress)
    if with_baseline and config.arm == "ae":
        if on_arm_start:
            on_arm_start("baseline")
        baseline = run_arm(replace(config, arm="baseline"), progress)
        result["baseline"] = baseline
        result["gain"] = compare(result, baseline, config.seed)
    return result
