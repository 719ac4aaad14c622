"""Environments: a gymnasium task whose observations carry Gaussian noise (σ_env)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from aesweep.config import ScenarioConfig

NOISE_BLOCK = 1024


class GaussianObservationNoise(
    gym.ObservationWrapper[np.ndarray, Any, np.ndarray], gym.utils.RecordConstructorArgs
):
    """Adds zero-mean Gaussian noise of std ``std`` to every observation.

    The noise comes from its own generator, drawn a block at a time so the per-step
    cost is one slice. ``reset(seed=s)`` reseeds the noise too, from ``(entropy of rng,
    s)``, so a seeded reset is fully reproducible (gymnasium's ``check_env`` relies on
    that) and the noise still comes from the stream the wrapper was given. Gaussian noise
    is unbounded, so the observation space becomes unbounded too.
    """

    def __init__(self, env: gym.Env[np.ndarray, Any], std: float, rng: np.random.Generator):
        gym.utils.RecordConstructorArgs.__init__(self, std=std, rng=rng)
        gym.ObservationWrapper.__init__(self, env)
        base = env.observation_space
        assert isinstance(base, gym.spaces.Box), "observation noise needs a Box space"
        self.std = float(std)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, base.shape, np.float32)
        self._rng = rng
        self._entropy = int(rng.integers(2**63))
        self._block = np.empty((0, *base.shape), np.float32)
        self._cursor = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng([self._entropy, seed])
            self._cursor = len(self._block)
        return super().reset(seed=seed, options=options)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        if self.std == 0.0:
            return np.asarray(observation, dtype=np.float32)
        if self._cursor == len(self._block):
            noise = self._rng.normal(0.0, self.std, (NOISE_BLOCK, *np.shape(observation)))
            self._block = noise.astype(np.float32)
            self._cursor = 0
        self._cursor += 1
        # float32 noise keeps a float32 observation float32.
        return observation + self._block[self._cursor - 1]


class FastDiscrete(gym.spaces.Discrete):
    """Discrete, with a fast path in ``contains`` for Python ints.

    LunarLander asserts ``action_space.contains(action)`` on every step, and gymnasium's
    ``Discrete.contains`` builds ``np.iinfo`` each call: about 7 µs, a tenth of a step.
    A Python int is checked against the range directly; anything else takes the original
    path, so the answer is the same for every input.
    """

    def contains(self, x: Any) -> bool:
        if type(x) is int:
            return bool(self.start <= x < self.start + self.n)
        return super().contains(x)


def make_env(scenario: ScenarioConfig, noise_rng: np.random.Generator) -> gym.Env[np.ndarray, Any]:
    """The scenario's environment with σ_env observation noise from ``noise_rng``."""
    # The passive checker only inspects the first steps; the wrapped env passes check_env
    # in the tests, so skip it here rather than pay for it in every trial.
    env = gym.make(scenario.env_id, disable_env_checker=True)
    base = env.unwrapped
    space = base.action_space
    if type(space) is gym.spaces.Discrete:  # exactly Discrete: a subclass may mean more
        base.action_space = FastDiscrete(int(space.n), start=int(space.start), dtype=space.dtype)
    return GaussianObservationNoise(env, scenario.obs_noise_std, noise_rng)


def observation_bounds(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """The (low, high) bounds of the environment's own observation space."""
    env = gym.make(env_id, disable_env_checker=True)
    space = env.observation_space
    env.close()
    assert isinstance(space, gym.spaces.Box)
    return space.low.astype(np.float64), space.high.astype(np.float64)


def env_dims(env_id: str) -> tuple[int, int]:
    """(observation size, number of discrete actions)."""
    env = gym.make(env_id, disable_env_checker=True)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"{env_id}: DQN here needs a flat Box observation space")
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f"{env_id}: DQN needs a Discrete action space")
    return int(obs_space.shape[0]), int(act_space.n)
