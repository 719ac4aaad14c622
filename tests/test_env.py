from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from aesweep.config import ScenarioConfig
from aesweep.env import FastDiscrete, GaussianObservationNoise, make_env

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def test_noisy_lunar_lander_passes_check_env() -> None:
    env = make_env(ScenarioConfig(obs_noise_std=0.05), np.random.default_rng(0))
    check_env(env, skip_render_check=True)


def test_noise_has_the_configured_std_and_its_own_stream() -> None:
    std = 0.1
    noisy = make_env(ScenarioConfig(obs_noise_std=std), np.random.default_rng(1))
    clean = gym.make("LunarLander-v3")
    obs_n, _ = noisy.reset(seed=7)
    obs_c, _ = clean.reset(seed=7)
    diffs = [obs_n - obs_c]
    for t in range(400):
        action = t % 4
        obs_n, _, term, trunc, _ = noisy.step(action)
        obs_c, _, term_c, trunc_c, _ = clean.step(action)
        assert (term, trunc) == (term_c, trunc_c)  # noise never changes the dynamics
        diffs.append(obs_n - obs_c)
        if term or trunc:
            break
    diffs_arr = np.stack(diffs)
    assert abs(diffs_arr.std() - std) < 0.02
    assert abs(diffs_arr.mean()) < 0.02


def test_zero_noise_is_the_clean_env() -> None:
    noisy = make_env(ScenarioConfig(obs_noise_std=0.0), np.random.default_rng(1))
    clean = gym.make("LunarLander-v3")
    np.testing.assert_array_equal(noisy.reset(seed=3)[0], clean.reset(seed=3)[0])
    np.testing.assert_array_equal(noisy.step(2)[0], clean.step(2)[0])


def test_fast_discrete_answers_as_discrete() -> None:
    fast, ref = FastDiscrete(4, start=1), gym.spaces.Discrete(4, start=1)
    probes = [0, 1, 4, 5, -1, 2**70, True, 2.0, np.int64(2), np.int32(9), np.array(3), "2"]
    assert [fast.contains(x) for x in probes] == [ref.contains(x) for x in probes]
    env = make_env(ScenarioConfig(), np.random.default_rng(0))
    assert type(env.unwrapped.action_space) is FastDiscrete and env.action_space == ref.__class__(4)


def test_truncation_and_termination_stay_apart() -> None:
    env = make_env(ScenarioConfig(env_id="aesweep-test/Endless-v0"), np.random.default_rng(0))
    env.reset(seed=0)
    flags = [env.step(0)[2:4] for _ in range(5)]
    assert flags[-1] == (False, True)  # the time limit truncates; nothing terminated
    assert all(f == (False, False) for f in flags[:-1])
    corridor = make_env(ScenarioConfig(env_id="aesweep-test/Corridor-v0"), np.random.default_rng(0))
    corridor.reset(seed=0)
    results = [corridor.step(1) for _ in range(5)]
    assert results[-1][2:4] == (True, False)


def test_wrapper_reseeds_noise_on_seeded_reset() -> None:
    base = gym.make("LunarLander-v3")
    env = GaussianObservationNoise(base, 0.1, np.random.default_rng(0))
    first = env.reset(seed=5)[0]
    env.step(0)
    np.testing.assert_array_equal(env.reset(seed=5)[0], first)
    assert not np.array_equal(env.reset(seed=6)[0], first)
