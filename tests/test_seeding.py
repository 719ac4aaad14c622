"""Seeds split into independent agents and named streams; each stream does its job."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aesweep.config import ScenarioConfig, TrialConfig
from aesweep.env import make_env
from aesweep.seeding import STREAMS, agent_seed, stream

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def test_trials_with_neighbouring_seeds_share_no_agent_and_no_stream() -> None:
    first = TrialConfig(seed=0, seeds=8).seed_list
    second = TrialConfig(seed=1, seeds=8).seed_list
    agents = first + second
    assert len(set(agents)) == 16  # under seed + k, 7 of the 8 would be shared
    for name in STREAMS:
        draws = [tuple(stream(s, name).integers(2**62, size=4)) for s in agents]
        assert len(set(draws)) == 16, name
    # Different names of one agent differ too.
    heads = {stream(agents[0], n).integers(2**62) for n in STREAMS}
    assert len(heads) == len(STREAMS)


def test_agent_seed_is_a_pure_function_of_seed_and_index() -> None:
    assert agent_seed(3, 2) == agent_seed(3, 2)
    pairs = list(itertools.product(range(4), range(4)))
    assert len({agent_seed(s, k) for s, k in pairs}) == len(pairs)
    assert all(0 <= agent_seed(s, k) < 2**63 for s, k in pairs)
    # Agent k's seed does not depend on how many agents run beside it.
    assert TrialConfig(seed=5, seeds=2).seed_list == TrialConfig(seed=5, seeds=6).seed_list[:2]


def test_observation_noise_comes_from_the_obs_noise_stream() -> None:
    """Seeded resets stay reproducible, and the noise still depends on the given stream."""
    scenario = ScenarioConfig(obs_noise_std=0.1)

    def first_obs(noise_seed: int) -> np.ndarray:
        env = make_env(scenario, stream(noise_seed, "obs_noise"))
        return env.reset(seed=11)[0]

    np.testing.assert_array_equal(first_obs(1), first_obs(1))
    assert not np.array_equal(first_obs(1), first_obs(2))  # same reset seed, other stream
