"""How long a trial has left, from its env steps and the trend of its episodes' length.

Episodes get longer as the agents learn (a crash at first, a hover up to the time limit
later), so the time per episode so far underestimates the time left. The estimate here
projects each remaining episode's length from the recent trend (a line through the
recent reports, clipped to the env's time limit) and divides those steps by the recent
speed in env steps per second. ``aesweep trial``'s bar and ``aesweep status`` both use it.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# The share of the samples (the most recent) that the trend and the speed are fitted on.
RECENT = 0.5
# Nothing is said before this many samples (`status`: reports) and this share of the
# budget: the first
# episodes (crashes, at the start's speed) made `aesweep trial`'s bar say ~15 s, then
# ~3 min two seconds later. "?" until then, not a number that will not hold.
MIN_SAMPLES = 2
MIN_SHARE = 0.05


@dataclass(frozen=True)
class Sample:
    """A trial's progress at one moment: episodes every agent finished, env steps summed
    over the agents, seconds since the DQN phase began."""

    episodes: int
    env_steps: int
    seconds: float


def time_left(
    samples: Sequence[Sample], budget: int, agents: int, time_limit: int | None
) -> float | None:
    """Seconds until ``budget`` episodes are done (None: too early to say)."""
    points = sorted({s.episodes: s for s in samples if s.episodes > 0}.values(), key=_episodes)
    if not points:
        return None
    last = points[-1]
    if last.episodes >= budget:
        return 0.0
    if len(points) < MIN_SAMPLES or last.episodes < MIN_SHARE * budget:
        return None  # too early to say
    recent = points[-max(2, round(len(points) * RECENT)) :]
    first = recent[0]
    steps, seconds = last.env_steps - first.env_steps, last.seconds - first.seconds
    # Per-agent episode length over each interval, at the interval's midpoint.
    pairs = list(itertools.pairwise(recent))
    mids = np.array([(a.episodes + b.episodes) / 2 for a, b in pairs])
    lengths = np.array(
        [(b.env_steps - a.env_steps) / (agents * (b.episodes - a.episodes)) for a, b in pairs]
    )
    if steps <= 0 or seconds <= 0:
        return None
    speed = steps / seconds  # env steps (all agents) per second, recently
    remaining = np.arange(last.episodes + 1, budget + 1, dtype=np.float64)
    if len(mids) >= 2 and np.ptp(mids) > 0:
        slope, intercept = np.polyfit(mids, lengths, 1)
        projected = intercept + slope * remaining
    else:
        projected = np.full_like(remaining, lengths[-1])
    # Never shorter than the shortest recent interval, never past the time limit.
    projected = np.clip(projected, lengths.min(), time_limit or np.inf)
    return float(agents * projected.sum() / speed)


def _episodes(sample: Sample) -> int:
    return sample.episodes


def format_duration(seconds: float | None) -> str:
    """``~1 h 05 min``, ``~12 min``, ``~40 s``; ``?`` when unknown."""
    if seconds is None:
        return "?"
    if seconds < 60:
        return f"~{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"~{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"~{minutes} min"
