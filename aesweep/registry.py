"""What aesweep knows before it runs anything: the environments, the env backends, and
which way each metric is better.

The lowest module: config, env, space and metrics read these facts from here, and it
imports no other aesweep module, so every import points one way. A config is data:
validating one asks this module, never the running code.

Adding an env backend: one entry in :data:`BACKENDS` (its facts) and one class in
``env.py`` that implements :class:`aesweep.env.Envs`, registered in ``env.BACKEND_CLASSES``.
"""

from __future__ import annotations

import difflib
import functools
import importlib.util
import math
from dataclasses import dataclass

# ---------------------------------------------------------------------------
# Metrics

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


def is_lower_better(metric: str) -> bool:
    return DIRECTIONS[metric] == "min"


# ---------------------------------------------------------------------------
# Environments (gymnasium's registry)

# The LunarLander ids, whose state the paper's bounds (``ae.bounds: paper``) describe.
LUNAR_IDS = ("LunarLander-v3", "LunarLander-v2")

# DQN settings for environments other than LunarLander, whose settings the DQN's
# defaults (config.DQNConfig) are; a config's own dqn.* keys override them. With the
# defaults CartPole-v1 learned nothing in 150 episodes (AUC at a random policy's).
# CartPole-v1: set by hand in session 16 (2026-12-21) from the PyTorch DQN tutorial's
# soft target update (τ 0.005), with one learning step per env step, a 10× larger
# learning rate and ε decaying over about 100 episodes. Measured, baseline arm, 4 seeds
# × 200 episodes, σ_env 0 (docs/results/cartpole/): AUC IQM 161.8 [136.5, 254.8], every
# seed 136–255, against a random policy's (ε fixed at 1) 22.4 [21.4, 23.1].
DQN_DEFAULTS: dict[str, dict[str, float | int]] = {
    "CartPole-v1": {
        "lr": 1e-3,
        "tau": 5e-3,
        "learn_every": 1,
        "batch_size": 64,
        "buffer_size": 50_000,
        "eps_decay": 0.97,
        "eps_end": 0.02,
    },
}


@dataclass(frozen=True)
class EnvFacts:
    """What DQN and the autoencoder need to know of an environment, without running it."""

    env_id: str
    obs_dim: int
    actions: int
    time_limit: int | None  # the registry's max_episode_steps (None: no time limit)
    obs_low: tuple[float, ...]
    obs_high: tuple[float, ...]

    @property
    def bounded(self) -> bool:
        """Every observation dimension has finite bounds (``ae.bounds: env`` samples them)."""
        return all(math.isfinite(v) for v in (*self.obs_low, *self.obs_high))


def unknown_env_problem(env_id: str) -> str | None:
    """Why ``env_id`` is not a registered gymnasium id (with a close match), or None."""
    import gymnasium as gym

    if env_id in gym.registry:
        return None
    close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown gymnasium environment id {env_id!r}{hint}"


@functools.lru_cache(maxsize=32)
def env_facts(env_id: str) -> EnvFacts:
    """The facts of a registered env (made once, then closed). Raises ValueError when DQN
    here cannot use it (not a flat Box of observations, not Discrete actions)."""
    import gymnasium as gym

    env = gym.make(env_id, disable_env_checker=True)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"{env_id}: DQN here needs a flat Box observation space")
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f"{env_id}: DQN needs a Discrete action space")
    steps = gym.spec(env_id).max_episode_steps
    return EnvFacts(
        env_id=env_id,
        obs_dim=int(obs_space.shape[0]),
        actions=int(act_space.n),
        time_limit=None if steps is None else int(steps),
        obs_low=tuple(float(v) for v in obs_space.low),
        obs_high=tuple(float(v) for v in obs_space.high),
    )


# ---------------------------------------------------------------------------
# Env backends


@dataclass(frozen=True)
class BackendFacts:
    """An env backend: the env ids it is checked for (None: every id), the libraries its
    runs depend on beyond the common ones (part of a result's fingerprint), its package."""

    name: str
    env_ids: tuple[str, ...] | None
    libraries: tuple[str, ...]
    module: str
    install: str


BACKENDS = {
    # gymnasium is the reference.
    "gymnasium": BackendFacts("gymnasium", None, (), "gymnasium", "pip install gymnasium"),
    # EnvPool (C++, optional) is a faithful port with its own random generator: same task,
    # other terrain and pushes for a seed. Checked against gymnasium's by the baseline's
    # episodes to threshold (docs/benchmarks.md).
    "envpool": BackendFacts(
        "envpool", ("LunarLander-v3",), ("envpool",), "envpool", "pip install 'aesweep[envpool]'"
    ),
}


def backend_problem(backend: str, env_id: str) -> str | None:
    """Why ``backend`` does not fit ``env_id`` (unknown, or not checked for it), or None."""
    facts = BACKENDS.get(backend)
    if facts is None:
        return f"must be one of {', '.join(BACKENDS)}, got {backend!r}"
    if facts.env_ids is not None and env_id not in facts.env_ids:
        return (
            f"{backend} is checked for {', '.join(facts.env_ids)} only, not {env_id!r}; "
            "use backend: gymnasium"
        )
    return None


def backend_missing(backend: str) -> str | None:
    """Why ``backend`` cannot run here (its package is not installed), or None. Checked
    before a run starts, not when a config is read: a sweep that ran on a backend stays
    readable without it."""
    facts = BACKENDS[backend]
    if importlib.util.find_spec(facts.module) is None:
        return f"scenario.backend: {backend} is not installed here: {facts.install}"
    return None
