"""Sample-efficiency metrics, exactly as DESIGN.md defines them.

For seed k, ``returns[e]`` is the return of training episode e (1-based in the text,
0-based in arrays here). Budget: N episodes; step ceiling C = ``budget.max_env_steps``
if set, else N × the env's ``max_episode_steps`` (:class:`Censoring`). Window W,
threshold T:

- ``moving_avg[e]``: mean of returns[e-W+1 .. e], defined for e >= W.
- ``episodes_to_threshold``: the first e with moving_avg >= T (``reached``); if none,
  **N + 1** (right-censored: worse than reaching it in the last episode; shown "> N").
- ``steps_to_threshold``: env steps up to and including that episode; if none,
  **C + 1**, the same for every seed and arm, in running and final reports alike.
- ``auc``: mean return over all training episodes; ``early_return``: over the first
  N/4; ``final_return``: over the last W; ``eval_return``: mean greedy evaluation return.
- Paired with the baseline on the same seeds, per seed: ``ratio`` = baseline e2t /
  augmented e2t and ``auc_delta`` = augmented auc − baseline auc. ``gain`` = the
  geometric mean of the ratios (exp of the mean log ratio) with a 95 % percentile
  bootstrap CI; ``auc_delta`` as IQM with its CI.
- A ratio against a censored e2t is a bound (:func:`ratio_bounds`): baseline censored →
  the true ratio is at least the computed one ("lower"); augmented censored → at most
  ("upper"); both → undetermined ("unknown").
- Across seeds: mean, IQM (25 % trimmed mean) and a 95 % percentile-bootstrap CI;
  probability of improvement over all pairs, ties counting a half.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

if TYPE_CHECKING:
    from aesweep.config import TrialConfig

METRIC_NAMES = (
    "episodes_to_threshold",
    "steps_to_threshold",
    "reached",
    "auc",
    "early_return",
    "final_return",
    "eval_return",
)
# Which direction is better, for every metric a trial reports: objectives and schedulers
# take their mode from here, probability of improvement its comparison.
DIRECTIONS = {
    "episodes_to_threshold": "min",
    "steps_to_threshold": "min",
    "reached": "max",
    "auc": "max",
    "early_return": "max",
    "final_return": "max",
    "eval_return": "max",
    "moving_avg": "max",
    "gain": "max",
    "auc_delta": "max",
    "probability_of_improvement": "max",
}
# How a ratio (or the gain) relates to the true one, and its mark in tables.
BOUND_MARKS = {"exact": "", "lower": "≥ ", "upper": "≤ ", "unknown": "? "}
BOUND_NOTES = {
    "lower": "≥: a lower bound (on some seeds the baseline never reached the threshold)",
    "upper": "≤: an upper bound (on some seeds the augmented agent never reached it)",
    "unknown": "?: undetermined (on some seeds neither arm reached it, or bounds disagree)",
}
N_RESAMPLES = 2000


def is_lower_better(metric: str) -> bool:
    return DIRECTIONS[metric] == "min"


@dataclass(frozen=True)
class Censoring:
    """The full budget a seed is censored at: N episodes, a ceiling of C env steps."""

    episodes: int  # N
    step_ceiling: int  # C

    @property
    def unreached_episodes(self) -> int:
        """episodes_to_threshold of a seed that never reached T: N + 1."""
        return self.episodes + 1

    @property
    def unreached_steps(self) -> int:
        """steps_to_threshold of a seed that never reached T: C + 1."""
        return self.step_ceiling + 1

    def to_dict(self) -> dict[str, int]:
        return {"episodes": self.episodes, "step_ceiling": self.step_ceiling}


@functools.lru_cache(maxsize=64)
def max_episode_steps(env_id: str) -> int:
    """The env's time limit from gymnasium's registry."""
    import gymnasium as gym

    steps = gym.spec(env_id).max_episode_steps
    if steps is None:
        raise ValueError(
            f"{env_id} has no max_episode_steps, so the step ceiling is undefined: "
            "set budget.max_env_steps"
        )
    return int(steps)


def censoring(config: TrialConfig | Mapping[str, Any]) -> Censoring:
    """The censoring of a trial config (or its ``to_dict()``)."""
    if isinstance(config, Mapping):
        budget, env_id = config["budget"], config["scenario"]["env_id"]
        episodes, cap = int(budget["episodes"]), budget.get("max_env_steps")
    else:
        env_id = config.scenario.env_id
        episodes, cap = config.budget.episodes, config.budget.max_env_steps
    ceiling = int(cap) if cap is not None else episodes * max_episode_steps(env_id)
    return Censoring(episodes, ceiling)


def moving_average(returns: Sequence[float] | np.ndarray, window: int) -> np.ndarray:
    """moving_avg per episode; NaN where fewer than ``window`` episodes exist."""
    x = np.asarray(returns, dtype=np.float64)
    out = np.full(len(x), np.nan)
    if len(x) >= window:
        csum = np.concatenate([[0.0], np.cumsum(x)])
        out[window - 1 :] = (csum[window:] - csum[:-window]) / window
    return out


@dataclass(frozen=True)
class SeedMetrics:
    episodes_to_threshold: int
    steps_to_threshold: int
    reached: bool
    auc: float
    early_return: float
    final_return: float
    eval_return: float


def seed_metrics(
    returns: Sequence[float],
    episode_steps: Sequence[int],
    eval_returns: Sequence[float],
    threshold: float,
    window: int,
    censor: Censoring,
) -> SeedMetrics:
    """One seed's metrics; a seed that never reached T is censored at the full budget.

    The same ``censor`` serves a finished trial and one reporting mid-budget, so a trial
    stopped early never looks better than it would at the end of its budget.
    """
    avg = moving_average(returns, window)
    hits = np.flatnonzero(avg >= threshold)
    if hits.size:
        first = int(hits[0])
        e2t, reached = first + 1, True
        s2t = int(np.sum(np.asarray(episode_steps[: first + 1], dtype=np.int64)))
    else:
        e2t, s2t, reached = censor.unreached_episodes, censor.unreached_steps, False
    x = np.asarray(returns, dtype=np.float64)
    n = len(x)
    return SeedMetrics(
        episodes_to_threshold=e2t,
        steps_to_threshold=s2t,
        reached=reached,
        auc=float(x.mean()) if n else math.nan,
        early_return=early_return(returns, max(1, censor.episodes // 4)),
        final_return=float(x[-window:].mean()) if n else math.nan,
        eval_return=float(np.mean(eval_returns)) if len(eval_returns) else math.nan,
    )


def early_return(returns: Sequence[float], episodes: int) -> float:
    """Mean return over the first ``episodes`` episodes: how good the early curve is."""
    x = np.asarray(returns[:episodes], dtype=np.float64)
    return float(x.mean()) if x.size else math.nan


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the 25 % trimmed mean."""
    return float(stats.trim_mean(np.asarray(values, dtype=np.float64), 0.25))


def _trimmed(sample: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.asarray(stats.trim_mean(sample, 0.25, axis=axis))


def _mean(sample: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.asarray(np.mean(sample, axis=axis))


def bootstrap_ci(
    x: np.ndarray, statistic: Callable[..., np.ndarray], rng: np.random.Generator
) -> list[float] | None:
    """95 % percentile-bootstrap CI of ``statistic`` over seeds; None below two values."""
    if x.size < 2:
        return None
    if np.all(x == x[0]):
        value = float(statistic(x))
        return [value, value]
    res = stats.bootstrap(
        (x,),
        statistic,
        n_resamples=N_RESAMPLES,
        confidence_level=0.95,
        method="percentile",
        rng=rng,
    )
    return [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def iqm_is_lower_bound(values: Sequence[float] | np.ndarray, censored_above: float) -> bool:
    """True when a censored value (> ``censored_above``) is inside the IQM's middle half:
    the IQM of the true values is then at least the one computed."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    cut = int(0.25 * x.size)  # what scipy's trim_mean(0.25) drops from each end
    return bool(np.any(x[cut : x.size - cut] > censored_above))


def aggregate(values: Sequence[float] | np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """Across seeds: mean, IQM, and the 95 % percentile-bootstrap CI of the IQM.

    ``ci95`` is None with fewer than two finite values (a CI needs a spread to resample).
    """
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "iqm": None, "ci95": None}
    return {"mean": float(x.mean()), "iqm": iqm(x), "ci95": bootstrap_ci(x, _trimmed, rng)}


def probability_of_improvement(
    candidate: Sequence[float], baseline: Sequence[float], lower_is_better: bool
) -> float:
    """P(candidate run beats baseline run) over all pairs; ties count a half.

    The Mann-Whitney form used by rliable (Agarwal et al., 2021). Censored values
    compare correctly: N + 1 loses to every reached value and ties with N + 1.
    """
    x = np.asarray(candidate, dtype=np.float64)[:, None]
    y = np.asarray(baseline, dtype=np.float64)[None, :]
    better = (x < y) if lower_is_better else (x > y)
    return float((better + 0.5 * (x == y)).mean())


def ratio_bounds(
    baseline_reached: np.ndarray,
    augmented_reached: np.ndarray,
    baseline_complete: np.ndarray | None = None,
    augmented_complete: np.ndarray | None = None,
) -> list[str]:
    """Per seed, how the computed ratio relates to the true one under censoring.

    A seed that did not reach T is only known to need more than N episodes if it ran all
    N (``*_complete``); one stopped early (ASHA, a step cap) could still have reached T
    before N, so its ratio's bound is unknown.
    """
    base = np.asarray(baseline_reached, dtype=bool)
    aug = np.asarray(augmented_reached, dtype=bool)
    base_known = base | (True if baseline_complete is None else np.asarray(baseline_complete))
    aug_known = aug | (True if augmented_complete is None else np.asarray(augmented_complete))
    kinds = np.select(
        [base & aug, ~base & aug & base_known, base & ~aug & aug_known],
        ["exact", "lower", "upper"],
        "unknown",
    )
    return [str(k) for k in kinds]


def combined_bound(bounds: Sequence[str]) -> str:
    """The bound of an aggregate of ratios: one direction, or ``unknown``."""
    kinds = set(bounds) - {"exact"}
    if not kinds:
        return "exact"
    return kinds.pop() if len(kinds) == 1 and "unknown" not in kinds else "unknown"


def paired_gain(
    baseline_e2t: Sequence[float],
    augmented_e2t: Sequence[float],
    budget_episodes: int,
    rng: np.random.Generator,
    baseline_complete: Sequence[bool] | None = None,
    augmented_complete: Sequence[bool] | None = None,
) -> dict[str, Any]:
    """The gain: geometric mean of per-seed e2t ratios, its bootstrap CI and its bound.

    A seed reached T iff its e2t <= N (``budget_episodes``). ``bound`` (and
    ``is_lower_bound``) say whether the figure is exact or only a bound on the truth;
    ``*_complete``: per seed, whether it ran all N episodes (default: yes).
    """
    base = np.asarray(baseline_e2t, dtype=np.float64)
    aug = np.asarray(augmented_e2t, dtype=np.float64)
    if base.shape != aug.shape:
        raise ValueError("paired arms must have one e2t per seed each")
    ratio = base / aug
    log = np.log(ratio)
    ci = bootstrap_ci(log, _mean, rng)
    bounds = ratio_bounds(
        base <= budget_episodes,
        aug <= budget_episodes,
        None if baseline_complete is None else np.asarray(baseline_complete, dtype=bool),
        None if augmented_complete is None else np.asarray(augmented_complete, dtype=bool),
    )
    bound = combined_bound(bounds)
    return {
        "per_seed": ratio.tolist(),
        "ratio_bound": bounds,
        "geometric_mean": float(np.exp(log.mean())) if log.size else None,
        "ci95": [math.exp(ci[0]), math.exp(ci[1])] if ci else None,
        "bound": bound,
        "is_lower_bound": bound == "lower",
        "censored_baseline_seeds": int(np.sum(base > budget_episodes)),
    }


def auc_delta(
    baseline_auc: Sequence[float], augmented_auc: Sequence[float], rng: np.random.Generator
) -> dict[str, Any]:
    """Per seed augmented auc − baseline auc, with its mean, IQM and CI."""
    delta = np.asarray(augmented_auc, dtype=np.float64) - np.asarray(baseline_auc, np.float64)
    return {"per_seed": delta.tolist(), **aggregate(delta, rng)}


def format_number(value: Any, digits: int = 1, censored_above: float | None = None) -> str:
    """A number, ``> N`` above a censoring level, or ``-``."""
    if value is None or not math.isfinite(float(value)):
        return "-"
    if censored_above is not None and value > censored_above:
        return f"> {censored_above:.0f}"
    return f"{value:.{digits}f}"


def format_stat(
    stat: Mapping[str, Any] | None, digits: int = 1, censored_above: float | None = None
) -> str:
    """``IQM [low, high]`` of an :func:`aggregate` result, or ``-``."""
    if not stat or stat.get("iqm") is None:
        return "-"
    ci = stat.get("ci95")
    text = format_number(stat["iqm"], digits, censored_above)
    if stat.get("lower_bound") and not text.startswith(">"):
        text = "≥ " + text  # censored seeds inside the IQM: the truth is at least this
    if ci:
        low, high = (format_number(v, digits, censored_above) for v in ci)
        text += f" [{low}, {high}]"
    return text


def format_gain(gain: Mapping[str, Any] | None, digits: int = 2, ci: bool = True) -> str:
    """``≥ value [low, high]`` of a :func:`paired_gain` result (mark: its bound), or ``-``."""
    if not gain or gain.get("geometric_mean") is None:
        return "-"
    text = BOUND_MARKS[gain.get("bound", "exact")] + f"{gain['geometric_mean']:.{digits}f}"
    interval = gain.get("ci95")
    if ci and interval:
        text += f" [{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"
    return text
