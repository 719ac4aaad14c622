"""Sample-efficiency metrics, exactly as DESIGN.md defines them.

For seed k, ``returns[e]`` is the return of training episode e (1-based in the text,
0-based in arrays here). Window W, threshold T:

- ``moving_avg[e]``: mean of returns[e-W+1 .. e], defined for e >= W.
- ``episodes_to_threshold``: the first e with moving_avg >= T; if none, the budget
  (right-censored, ``reached = False``).
- ``steps_to_threshold``: env steps up to and including that episode (censored likewise).
- ``auc``: mean return over all training episodes; ``final_return``: mean of the last W.
- ``eval_return``: mean greedy evaluation return.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

METRIC_NAMES = (
    "episodes_to_threshold",
    "steps_to_threshold",
    "reached",
    "auc",
    "final_return",
    "eval_return",
)
# Which direction is better, for probability of improvement and objectives.
LOWER_IS_BETTER = {"episodes_to_threshold": True, "steps_to_threshold": True}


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
    final_return: float
    eval_return: float


def seed_metrics(
    returns: Sequence[float],
    episode_steps: Sequence[int],
    eval_returns: Sequence[float],
    threshold: float,
    window: int,
    censor_episodes: int | None = None,
    censor_steps: int | None = None,
) -> SeedMetrics:
    """One seed's metrics.

    ``censor_episodes``/``censor_steps``: the values a seed that never reached T gets.
    By default the episodes and steps it ran; a trial reporting before the end of its
    budget passes the full budget, so it never looks better than it would at the end.
    """
    avg = moving_average(returns, window)
    hits = np.flatnonzero(avg >= threshold)
    steps = np.cumsum(np.asarray(episode_steps, dtype=np.int64))
    n = len(returns)
    if hits.size:
        first = int(hits[0])
        e2t, s2t, reached = first + 1, int(steps[first]), True
    else:
        e2t = censor_episodes if censor_episodes is not None else n
        s2t = censor_steps if censor_steps is not None else int(steps[-1]) if n else 0
        reached = False
    x = np.asarray(returns, dtype=np.float64)
    return SeedMetrics(
        episodes_to_threshold=int(e2t),
        steps_to_threshold=int(s2t),
        reached=reached,
        auc=float(x.mean()) if n else math.nan,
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


def aggregate(values: Sequence[float], rng: np.random.Generator) -> dict[str, Any]:
    """Across seeds: mean, IQM, and the 95 % percentile-bootstrap CI of the IQM.

    ``ci95`` is None with fewer than two finite values (a CI needs a spread to resample).
    """
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "iqm": None, "ci95": None}
    ci: list[float] | None = None
    if x.size >= 2:
        if np.all(x == x[0]):
            ci = [float(x[0]), float(x[0])]
        else:
            res = stats.bootstrap(
                (x,),
                lambda s, axis=-1: stats.trim_mean(s, 0.25, axis=axis),
                n_resamples=2000,
                confidence_level=0.95,
                method="percentile",
                rng=rng,
            )
            ci = [float(res.confidence_interval.low), float(res.confidence_interval.high)]
    return {"mean": float(x.mean()), "iqm": iqm(x), "ci95": ci}


def probability_of_improvement(
    candidate: Sequence[float], baseline: Sequence[float], lower_is_better: bool
) -> float:
    """P(candidate run beats baseline run) over all pairs; ties count a half.

    The Mann-Whitney form used by rliable (Agarwal et al., 2021).
    """
    x = np.asarray(candidate, dtype=np.float64)[:, None]
    y = np.asarray(baseline, dtype=np.float64)[None, :]
    better = (x < y) if lower_is_better else (x > y)
    return float((better + 0.5 * (x == y)).mean())


def gains(baseline_e2t: Sequence[int], augmented_e2t: Sequence[int]) -> list[float]:
    """Per seed: baseline episodes_to_threshold / augmented episodes_to_threshold."""
    return [float(b) / float(a) for b, a in zip(baseline_e2t, augmented_e2t, strict=True)]


def format_stat(stat: dict[str, Any] | None, digits: int = 1) -> str:
    """``IQM [low, high]`` of an :func:`aggregate` result, or ``-``."""
    if not stat or stat.get("iqm") is None:
        return "-"
    ci = stat.get("ci95")
    ci_text = f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""
    return f"{stat['iqm']:.{digits}f}{ci_text}"
