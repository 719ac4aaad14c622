"""Tiny environments with known dynamics, for tests that must catch a broken DQN fast."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class Corridor(gym.Env[np.ndarray, int]):
    """Walk right along n cells to the goal: +1 on arrival (terminated), -0.01 a step.

    Actions: 0 left, 1 right, 2 and 3 stay (four actions, like LunarLander).
    Observation: one-hot position. Optimal return: 1 - 0.01 * (n - 2).
    """

    def __init__(self, n: int = 6) -> None:
        self.n = n
        self.observation_space = gym.spaces.Box(0.0, 1.0, (n,), np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.pos = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.n, np.float32)
        obs[self.pos] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.pos = 0
        return self._obs(), {}

    def step(self, action: int):
        if action == 0:
            self.pos = max(0, self.pos - 1)
        elif action == 1:
            self.pos += 1
        if self.pos == self.n - 1:
            return self._obs(), 1.0, True, False, {}
        return self._obs(), -0.01, False, False, {}


class Endless(gym.Env[np.ndarray, int]):
    """Reward 1 every step, never terminates: only the time limit ends an episode.

    With correct bootstrapping through truncation, Q → 1 / (1 − γ) everywhere; a DQN
    that treats truncation as termination learns a smaller value.
    """

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action: int):
        return np.zeros(2, np.float32), 1.0, False, False, {}


class Cliff(Endless):
    """Reward 1 every step; the episode *terminates* after 5 steps (no time limit).

    With the same constant observation, Q's fixed point is 1 / (1 − 0.8·γ): a fifth of the
    targets are terminal. Bootstrapping through termination would give 1 / (1 − γ).
    """

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self.t = 0
        return super().reset(seed=seed, options=options)

    def step(self, action: int):
        self.t += 1
        return np.zeros(2, np.float32), 1.0, self.t >= 5, False, {}


def register() -> None:
    if "aesweep-test/Corridor-v0" not in gym.registry:
        gym.register("aesweep-test/Corridor-v0", entry_point=Corridor, max_episode_steps=24)
    if "aesweep-test/Endless-v0" not in gym.registry:
        gym.register("aesweep-test/Endless-v0", entry_point=Endless, max_episode_steps=5)
    if "aesweep-test/Cliff-v0" not in gym.registry:
        gym.register("aesweep-test/Cliff-v0", entry_point=Cliff)
