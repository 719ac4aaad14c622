"""Environments: a gymnasium task whose observations carry Gaussian noise (σ_env).

Training steps K environments in lockstep through one of two backends with one interface
(:func:`make_envs`): ``gymnasium`` (the reference, K Python environments) or ``envpool``
(optional: EnvPool's C++ port of the same task, K environments in one call).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from aesweep.config import ScenarioConfig
from aesweep.seeding import int_seed, resume_reset_seed, stream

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


# ---------------------------------------------------------------------------
# K environments in lockstep: the two backends.

# Checked against gymnasium's by the baseline's episodes to threshold (docs/benchmarks.md).
ENVPOOL_ENV_IDS = ("LunarLander-v3",)


def envpool_problem(env_id: str) -> str | None:
    """Why ``backend: envpool`` does not fit ``env_id``, or None when it does."""
    if env_id not in ENVPOOL_ENV_IDS:
        return (
            f"envpool is checked for {', '.join(ENVPOOL_ENV_IDS)} only, not {env_id!r}; "
            "use backend: gymnasium"
        )
    return None


def envpool_missing() -> str | None:
    """Why EnvPool cannot run here (not installed), or None. Checked before a run starts,
    not when a config is read: a sweep that ran on EnvPool stays readable without it."""
    if importlib.util.find_spec("envpool") is None:
        return "scenario.backend: envpool is not installed here: pip install 'aesweep[envpool]'"
    return None


class GymnasiumEnvs:
    """K gymnasium environments (with :class:`GaussianObservationNoise`), one after another.

    Agent k's noise comes from ``stream(seeds[k], noise)``; its first reset is seeded by
    ``int_seed(seeds[k], reset)``. A reset returns the new observation at once.
    """

    def __init__(self, scenario: ScenarioConfig, seeds: list[int], noise: str, reset: str):
        self.envs = [make_env(scenario, stream(s, noise)) for s in seeds]
        self.seeds, self.reset_name = seeds, reset

    def reset_all(self) -> np.ndarray:
        first = [
            env.reset(seed=int_seed(s, self.reset_name))[0]
            for env, s in zip(self.envs, self.seeds, strict=True)
        ]
        return np.stack(first).astype(np.float32)

    def step(
        self,
        actions: np.ndarray,
        active: list[int],
        next_obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
    ) -> tuple[list[int], list[int]]:
        """Step the ``active`` agents, writing their rows of the three arrays.

        Returns (agents whose episode ended, agents whose row is a reset observation and
        no transition): the second is always empty here.
        """
        ended = []
        action_ints = actions.tolist()  # Python ints: what env.step checks fastest
        for k in active:
            obs, reward, term, truncated, _ = self.envs[k].step(action_ints[k])
            next_obs[k] = obs
            rewards[k] = reward
            terminated[k] = term
            if term or truncated:
                ended.append(k)
        return ended, []

    def reset(self, agents: list[int]) -> np.ndarray | None:
        """Reset the agents' environments; their new observations (n, obs_dim)."""
        return np.stack([self.envs[k].reset()[0] for k in agents]).astype(np.float32)

    def restart(self, agents: list[int], episodes: list[int]) -> np.ndarray:
        """Resets seeded by (seed, episodes done): how a resumed trial starts again."""
        restart = [
            self.envs[k].reset(seed=resume_reset_seed(self.seeds[k], n))[0]
            for k, n in zip(agents, episodes, strict=True)
        ]
        return np.stack(restart).astype(np.float32)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def share_one_core() -> set[int] | None:
    """Pin the calling thread to the core it is on now, for EnvPool's worker thread to inherit.

    EnvPool steps the K environments on a worker thread of its own while the trial's
    thread waits. On two cores the two threads drift apart, and each step's handoff
    across cores cost more than the step: a K = 16 baseline ran 8,500-8,800 agent-steps/s
    unpinned, 20,500 pinned to one core (gymnasium unpinned: 16,100). The pin holds for
    the environments' life: returns the thread's cores before, for ``close`` to restore
    (None where there is no affinity to set).
    """
    try:  # field 39 of the thread's stat: the core it last ran on
        before = os.sched_getaffinity(0)
        stat = Path("/proc/thread-self/stat").read_text()
        os.sched_setaffinity(0, {int(stat.rsplit(")", 1)[1].split()[36])})
    except (OSError, ValueError, IndexError, AttributeError):  # not Linux: leave it be
        return None
    return before


class NoiseRows:
    """σ_env noise for K agents stepped in lockstep, from each agent's own stream.

    Every call takes the next row of every agent's block, used or not (a retired agent's
    rows go unused), so agent k's j-th pool step gets row j of its own stream whatever
    the other agents do, and a call costs one slice.
    """

    def __init__(self, std: float, generators: list[np.random.Generator], obs_dim: int):
        self.std, self.obs_dim = float(std), obs_dim
        self.generators = generators
        self.entropy = [int(g.integers(2**63)) for g in generators]
        self.blocks = np.zeros((len(generators), NOISE_BLOCK, obs_dim), np.float32)
        self.cursor = NOISE_BLOCK

    def reseed(self, seeds: list[int]) -> None:
        """New streams from (each agent's entropy, its seed), as a seeded reset does."""
        self.generators = [
            np.random.default_rng([e, s]) for e, s in zip(self.entropy, seeds, strict=True)
        ]
        self.cursor = NOISE_BLOCK

    def next(self) -> np.ndarray:
        """The next noise row of every agent, (K, obs_dim)."""
        if self.cursor == NOISE_BLOCK:
            for k, gen in enumerate(self.generators):
                self.blocks[k] = gen.normal(0.0, self.std, (NOISE_BLOCK, self.obs_dim))
            self.cursor = 0
        self.cursor += 1
        return self.blocks[:, self.cursor - 1]


class EnvPoolEnvs:
    """K EnvPool environments stepped in one call (synchronous, one thread).

    Agent k's environment is seeded by ``int_seed(seeds[k], reset)`` (EnvPool takes one
    seed per environment) and its noise comes from its own ``noise`` stream, as in
    gymnasium. An episode that ends is reset by the environment's *next* step, whose
    action is ignored and whose row is the reset observation, not a transition: ``step``
    reports those agents apart, so they enter no replay and count no env step. (The
    lockstep counter that schedules learning and ``budget.max_env_steps`` counts that
    step, so under a step cap an EnvPool agent gets one real step fewer per episode.)
    """

    def __init__(self, scenario: ScenarioConfig, seeds: list[int], noise: str, reset: str):
        try:
            import envpool
        except ImportError:  # a cluster node without it: say so in the trial's error
            raise RuntimeError(envpool_missing()) from None

        self._cores_before = share_one_core()
        self._make = lambda seed: envpool.make(
            scenario.env_id,
            env_type="gymnasium",
            num_envs=len(seeds),
            batch_size=len(seeds),
            num_threads=1,
            seed=seed,
        )
        self.seeds, self.reset_name = seeds, reset
        self.k = len(seeds)
        self.pool = self._make([int_seed(s, reset) for s in seeds])
        obs_dim = int(self.pool.observation_space.shape[0])
        self.noise = NoiseRows(scenario.obs_noise_std, [stream(s, noise) for s in seeds], obs_dim)
        self.all_agents = np.arange(self.k, dtype=np.int32)

    def _noisy(self, obs: np.ndarray, agents: np.ndarray) -> np.ndarray:
        if self.noise.std == 0.0:
            return obs
        return obs + self.noise.next()[agents]  # drawn for every agent at every pool call

    def reset_all(self) -> np.ndarray:
        obs, info = self.pool.reset()
        agents = info["env_id"]
        out = np.empty_like(obs)
        out[agents] = self._noisy(obs, agents)
        return out

    def step(
        self,
        actions: np.ndarray,
        active: list[int],
        next_obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
    ) -> tuple[list[int], list[int]]:
        ids = self.all_agents if len(active) == self.k else np.asarray(active, np.int32)
        obs, reward, term, truncated, info = self.pool.step(actions[ids].astype(np.int32), ids)
        agents = info["env_id"]
        next_obs[agents] = self._noisy(obs, agents)
        rewards[agents] = reward
        terminated[agents] = term
        fresh = info["elapsed_step"] == 0  # EnvPool's reset step after an episode ended
        ended = agents[(term | truncated) & ~fresh]
        return ended.tolist(), agents[fresh].tolist()

    def reset(self, agents: list[int]) -> np.ndarray | None:
        return None  # EnvPool resets them on their next step

    def restart(self, agents: list[int], episodes: list[int]) -> np.ndarray:
        """Resets seeded by (seed, episodes done), per agent, as gymnasium's restart.

        EnvPool cannot reseed one environment, so this makes a new pool (an agent not
        restarting gets its first seed again; it is retired and never steps)."""
        done = dict(zip(agents, episodes, strict=True))
        seeds = [
            resume_reset_seed(s, done[k]) if k in done else int_seed(s, self.reset_name)
            for k, s in enumerate(self.seeds)
        ]
        self.pool.close()
        self.pool = self._make(seeds)
        self.noise.reseed(seeds)
        return self.reset_all()[agents]

    def close(self) -> None:
        self.pool.close()
        if self._cores_before is not None:
            os.sched_setaffinity(0, self._cores_before)


def make_envs(
    scenario: ScenarioConfig, seeds: list[int], noise: str, reset: str
) -> GymnasiumEnvs | EnvPoolEnvs:
    """The K agents' environments on the scenario's backend (see the two classes)."""
    if scenario.backend == "envpool":
        return EnvPoolEnvs(scenario, seeds, noise, reset)
    return GymnasiumEnvs(scenario, seeds, noise, reset)
