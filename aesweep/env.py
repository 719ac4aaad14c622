"""Environments: a gymnasium task whose observations carry Gaussian noise (σ_env).

Training steps K environments in lockstep through one of two backends with one interface
(:func:`make_envs`): ``gymnasium`` (the reference, K Python environments) or ``envpool``
(optional: EnvPool's C++ port of the same task, K environments in one call).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from aesweep.config import ScenarioConfig
from aesweep.registry import backend_missing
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
        self.last_raw: np.ndarray | None = None  # the last observation before noise

    def noise_state(self) -> dict[str, Any]:
        """Where the noise stream stands (torch.load weights_only-safe)."""
        import torch

        return {
            "rng": self._rng.bit_generator.state,
            "block": torch.from_numpy(self._block.copy()),
            "cursor": self._cursor,
        }

    def load_noise_state(self, state: dict[str, Any]) -> None:
        self._rng = _generator_at(state["rng"])
        self._block = state["block"].numpy().copy()
        self._cursor = int(state["cursor"])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng([self._entropy, seed])
            self._cursor = len(self._block)
        return super().reset(seed=seed, options=options)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        self.last_raw = observation
        if self.std == 0.0:
            return np.asarray(observation, dtype=np.float32)
        if self._cursor == len(self._block):
            noise = self._rng.normal(0.0, self.std, (NOISE_BLOCK, *np.shape(observation)))
            self._block = noise.astype(np.float32)
            self._cursor = 0
        self._cursor += 1
        # float32 noise keeps a float32 observation float32.
        return observation + self._block[self._cursor - 1]


def _generator_at(state: dict[str, Any]) -> np.random.Generator:
    """A numpy generator in the saved ``bit_generator.state``."""
    bit_generator = getattr(np.random, state["bit_generator"])(0)
    bit_generator.state = state
    return np.random.Generator(bit_generator)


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


def make_env(scenario: ScenarioConfig, noise_rng: np.random.Generator) -> GaussianObservationNoise:
    """The scenario's environment with σ_env observation noise from ``noise_rng``."""
    # The passive checker only inspects the first steps; the wrapped env passes check_env
    # in the tests, so skip it here rather than pay for it in every trial.
    env = gym.make(scenario.env_id, disable_env_checker=True)
    base = env.unwrapped
    space = base.action_space
    if type(space) is gym.spaces.Discrete:  # exactly Discrete: a subclass may mean more
        base.action_space = FastDiscrete(int(space.n), start=int(space.start), dtype=space.dtype)
    return GaussianObservationNoise(env, scenario.obs_noise_std, noise_rng)


# ---------------------------------------------------------------------------
# K environments in lockstep: the interface, and the two backends.


class Envs(Protocol):
    """K environments stepped in lockstep, one per agent, each with its own noise and
    reset streams (``stream(seeds[k], noise)``, ``int_seed(seeds[k], reset)``).

    A backend implements this and is registered in :data:`BACKEND_CLASSES`; its facts
    (checked env ids, libraries) go in :data:`aesweep.registry.BACKENDS`.
    """

    def reset_all(self) -> np.ndarray:
        """Every agent's first observation, (K, obs_dim) float32."""
        ...

    def step(
        self,
        actions: np.ndarray,
        active: list[int],
        next_obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
    ) -> tuple[list[int], list[int]]:
        """Step the ``active`` agents, writing their rows of the three arrays. Returns
        (agents whose episode ended, agents whose row is a reset observation and no
        transition)."""
        ...

    def reset(self, agents: list[int]) -> np.ndarray | None:
        """Reset the agents' environments; their new observations (n, obs_dim), or None
        when the backend resets on the next step instead."""
        ...

    def restart(self, agents: list[int], episodes: list[int]) -> np.ndarray:
        """Resets seeded by (seed, episodes done): how a trial resumes where its
        environments cannot be rebuilt mid-episode (:meth:`state_dict` gave None)."""
        ...

    def state_dict(self) -> dict[str, Any] | None:
        """What rebuilds every environment where it stands now, mid-episode included
        (torch.load weights_only-safe); None when the backend cannot."""
        ...

    def load_state_dict(self, state: dict[str, Any], agents: list[int]) -> bool:
        """Rebuild the ``agents``' environments from :meth:`state_dict`'s ``state``;
        False (and the environments in no defined state) when a rebuild came out other
        than the saved one."""
        ...

    def close(self) -> None: ...


class GymnasiumEnvs:
    """K gymnasium environments (with :class:`GaussianObservationNoise`), one after another.

    Agent k's noise comes from ``stream(seeds[k], noise)``; its first reset is seeded by
    ``int_seed(seeds[k], reset)``. A reset returns the new observation at once.

    For an exact resume, each environment keeps how its episode began (the reset's seed,
    or its random state before an unseeded reset) and the actions since. Replaying them
    into a new environment, under the noise wrapper so no noise is drawn, rebuilds it
    mid-episode: the episode is a function of the env's random state at its reset and
    the actions (true of gymnasium's Box2D and classic-control tasks, and checked on
    every rebuild against the last observation before noise).
    """

    def __init__(self, scenario: ScenarioConfig, seeds: list[int], noise: str, reset: str):
        self.envs = [make_env(scenario, stream(s, noise)) for s in seeds]
        self.seeds, self.reset_name = seeds, reset
        self.began: list[dict[str, Any]] = [{} for _ in seeds]  # {"seed": s} or {"rng": state}
        self.actions: list[list[int]] = [[] for _ in seeds]  # since that reset

    def _seeded_reset(self, k: int, seed: int) -> np.ndarray:
        self.began[k], self.actions[k] = {"seed": seed}, []
        return self.envs[k].reset(seed=seed)[0]

    def reset_all(self) -> np.ndarray:
        first = [
            self._seeded_reset(k, int_seed(s, self.reset_name)) for k, s in enumerate(self.seeds)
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
            self.actions[k].append(action_ints[k])
            obs, reward, term, truncated, _ = self.envs[k].step(action_ints[k])
            next_obs[k] = obs
            rewards[k] = reward
            terminated[k] = term
            if term or truncated:
                ended.append(k)
        return ended, []

    def reset(self, agents: list[int]) -> np.ndarray | None:
        """Reset the agents' environments; their new observations (n, obs_dim)."""
        for k in agents:
            self.began[k] = {"rng": self.envs[k].unwrapped.np_random.bit_generator.state}
            self.actions[k] = []
        return np.stack([self.envs[k].reset()[0] for k in agents]).astype(np.float32)

    def restart(self, agents: list[int], episodes: list[int]) -> np.ndarray:
        """Resets seeded by (seed, episodes done): a resume that cannot be exact."""
        restart = [
            self._seeded_reset(k, resume_reset_seed(self.seeds[k], n))
            for k, n in zip(agents, episodes, strict=True)
        ]
        return np.stack(restart).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        import torch

        agents = []
        for env, began, actions in zip(self.envs, self.began, self.actions, strict=True):
            raw = env.last_raw
            agents.append(
                {
                    "began": dict(began),
                    "actions": list(actions),
                    "noise": env.noise_state(),
                    "last_raw": None if raw is None else torch.from_numpy(np.array(raw)),
                }
            )
        return {"backend": "gymnasium", "agents": agents}

    def load_state_dict(self, state: dict[str, Any], agents: list[int]) -> bool:
        if state.get("backend") != "gymnasium":
            return False
        for k in agents:
            saved = state["agents"][k]
            wrapper = self.envs[k]
            inner = wrapper.env  # under the noise wrapper: the replay draws no noise
            began = saved["began"]
            if "seed" in began:
                raw = inner.reset(seed=int(began["seed"]))[0]
            else:
                inner.unwrapped.np_random = _generator_at(began["rng"])
                raw = inner.reset()[0]
            for action in saved["actions"]:
                raw = inner.step(action)[0]
            last = saved["last_raw"]
            if last is None or np.asarray(raw).tobytes() != last.numpy().tobytes():
                return False
            wrapper.load_noise_state(saved["noise"])
            wrapper.last_raw = raw
            self.began[k], self.actions[k] = dict(began), list(saved["actions"])
        return True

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


_STATE_NAMES = ("info:env_id", "elapsed_step", "done", "trunc", "reward", "obs")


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
            raise RuntimeError(backend_missing("envpool")) from None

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
        # The pool's own send and receive: its Python `step` converts the action through
        # a dict, checks it, reads the `config` property (inspect.cleandoc) and builds an
        # info dict on every call, 0.5 s of a K = 16 baseline's 4.3 s in EnvPool. Same
        # C++ calls, same numbers (tests/test_envpool.py).
        keys = self.pool._state_keys
        self._state = {name: keys.index(name) for name in _STATE_NAMES}
        self._action_order = list(self.pool._spec._action_keys)
        self._actions = np.zeros(self.k, dtype=np.int32)

    def _step(self, actions: np.ndarray, ids: np.ndarray) -> list[np.ndarray]:
        """EnvPool's step of agents ``ids`` (int32) by ``actions``, its raw state list."""
        sent = {"env_id": ids, "players.env_id": ids, "action": actions}  # one player each
        self.pool._send([sent[name] for name in self._action_order])
        return list(self.pool._recv())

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
        chosen = self._actions[: len(ids)]
        np.take(actions, ids, out=chosen, mode="clip")  # (int64 in, int32 out)
        state = self._step(chosen, ids)
        index = self._state
        agents = state[index["info:env_id"]]
        done, truncated = state[index["done"]], state[index["trunc"]]
        term = done & ~truncated  # gymnasium's terminated, as EnvPool's own step gives it
        next_obs[agents] = self._noisy(state[index["obs"]], agents)
        rewards[agents] = state[index["reward"]]
        terminated[agents] = term
        fresh = state[index["elapsed_step"]] == 0  # the reset step after an episode ended
        ended = agents[(term | truncated) & ~fresh]
        return ended.tolist(), agents[fresh].tolist()

    def reset(self, agents: list[int]) -> np.ndarray | None:
        return None  # EnvPool resets them on their next step

    def state_dict(self) -> dict[str, Any] | None:
        return None  # EnvPool's C++ environments cannot be saved or rebuilt mid-episode

    def load_state_dict(self, state: dict[str, Any], agents: list[int]) -> bool:
        return False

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


# The backends by name (their facts: aesweep.registry.BACKENDS).
BACKEND_CLASSES: dict[str, Callable[[ScenarioConfig, list[int], str, str], Envs]] = {
    "gymnasium": GymnasiumEnvs,
    "envpool": EnvPoolEnvs,
}


def make_envs(scenario: ScenarioConfig, seeds: list[int], noise: str, reset: str) -> Envs:
    """The K agents' environments on the scenario's backend."""
    return BACKEND_CLASSES[scenario.backend](scenario, seeds, noise, reset)
