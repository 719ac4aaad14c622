"""The optional EnvPool backend: next-step resets kept out of the replay, seeds, noise."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from aesweep.config import ConfigError, ScenarioConfig, TrialConfig
from aesweep.dqn import train_dqn
from aesweep.env import EnvPoolEnvs, NoiseRows, make_envs
from aesweep.seeding import stream

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def lander(**overrides: object) -> TrialConfig:
    base = {
        "seeds": 3,
        "arm": "baseline",
        "scenario": {"backend": "envpool"},
        "budget": {"episodes": 12},
        "metrics": {"window": 5, "eval_episodes": 2},
    }
    config = TrialConfig.from_dict(base)
    return config.with_overrides(overrides) if overrides else config


def test_reset_step_after_an_episode_end_is_reported_apart() -> None:
    seeds = lander().seed_list
    envs = make_envs(ScenarioConfig(backend="envpool"), seeds, "obs_noise", "env_reset")
    assert isinstance(envs, EnvPoolEnvs)
    obs = envs.reset_all()
    assert obs.shape == (3, 8) and obs.dtype == np.float32
    next_obs = np.zeros((3, 8), np.float32)
    rewards, terminated = np.zeros(3), np.zeros(3)
    ended_at: dict[int, int] = {}
    for t in range(400):
        ended, fresh = envs.step(np.zeros(3, np.int64), [0, 1, 2], next_obs, rewards, terminated)
        for k in fresh:  # a reset step comes exactly one step after that agent's end
            assert ended_at.pop(k) == t - 1
        for k in ended:
            ended_at[k] = t
        assert envs.reset(ended) is None
        if t > 300:
            break
    assert not ended_at or max(ended_at.values()) == t  # none left without its reset step
    envs.close()


def test_the_pools_own_send_and_receive_give_its_steps_numbers() -> None:
    """EnvPoolEnvs steps through the pool's own send and receive (its Python `step`
    costs more than the C++ underneath): every observation, reward, end and reset step
    as the pool's public `step` gives them, with agents retiring part-way."""
    from aesweep.seeding import int_seed

    seeds = lander(seeds=4).seed_list
    envs = make_envs(
        ScenarioConfig(backend="envpool", obs_noise_std=0.0), seeds, "obs_noise", "env_reset"
    )
    assert isinstance(envs, EnvPoolEnvs)
    public = envs._make([int_seed(s, "env_reset") for s in seeds])  # a twin pool, stepped publicly
    np.testing.assert_array_equal(envs.reset_all(), public.reset()[0])
    rng = np.random.default_rng(7)
    next_obs = np.zeros((4, 8), np.float32)
    rewards, terminated = np.zeros(4), np.zeros(4)
    active = [0, 1, 2, 3]
    for t in range(600):
        if t == 300:
            active = [0, 2, 3]  # agent 1 retired: the others step on their own
        actions = rng.integers(0, 4, size=4)
        ended, fresh = envs.step(actions, active, next_obs, rewards, terminated)
        ids = np.asarray(active, np.int32)
        obs, reward, term, trunc, info = public.step(actions[ids].astype(np.int32), ids)
        agents = info["env_id"]
        np.testing.assert_array_equal(next_obs[agents], obs)
        np.testing.assert_array_equal(rewards[agents], reward)
        np.testing.assert_array_equal(terminated[agents], term)
        starts = info["elapsed_step"] == 0
        assert fresh == agents[starts].tolist()
        assert ended == agents[(term | trunc) & ~starts].tolist()
    public.close()
    envs.close()


def test_noise_rows_follow_each_agents_own_stream() -> None:
    """Agent 0's noise is the same beside one other agent or two, and has the σ asked."""
    two = NoiseRows(0.1, [stream(5, "obs_noise"), stream(6, "obs_noise")], 8)
    three = NoiseRows(0.1, [stream(s, "obs_noise") for s in (5, 7, 8)], 8)
    rows_two = np.stack([two.next() for _ in range(3000)])
    rows_three = np.stack([three.next() for _ in range(3000)])
    np.testing.assert_array_equal(rows_two[:, 0], rows_three[:, 0])
    assert not np.array_equal(rows_two[:, 1], rows_three[:, 1])
    assert abs(rows_two.std() - 0.1) < 0.005 and abs(rows_two.mean()) < 0.005


def test_envpool_trial_counts_no_reset_step_and_is_reproducible() -> None:
    config = lander()
    states: list[dict] = []
    run = train_dqn(config, checkpoint_every=6, on_checkpoint=lambda s, p: states.append(s))
    assert [len(r) for r in run.returns] == [12, 12, 12]
    # Every env step is a transition of a logged episode; reset steps are neither.
    assert run.env_steps == [sum(s) for s in run.episode_steps]
    (state,) = states
    done = [sum(s) for s in state["episode_steps"]]
    assert state["size"] == [d + p for d, p in zip(done, state["partial_steps"], strict=True)]
    assert train_dqn(config).returns == run.returns
    other = train_dqn(config.with_overrides({"seed": 1}))
    assert all(a != b for a, b in zip(other.returns, run.returns, strict=True))
    # Agents within a trial differ too (EnvPool seeds env i with base + i).
    assert len({tuple(r) for r in run.returns}) == 3
    assert all(len(e) == 2 for e in run.eval_returns)


def test_envpool_trial_resumes_from_a_checkpoint(tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = lander(**{"scenario.obs_noise_std": 0.01})
    states: list[dict] = []
    full = train_dqn(config, checkpoint_every=6, on_checkpoint=lambda s, p: states.append(s))
    torch.save(states[0], tmp_path / "state.pt")
    resumed = train_dqn(config, resume=torch.load(tmp_path / "state.pt", weights_only=True))
    again = train_dqn(config, resume=torch.load(tmp_path / "state.pt", weights_only=True))
    assert resumed.returns == again.returns
    for k in range(3):
        done = len(states[0]["returns"][k])
        assert resumed.returns[k][:done] == full.returns[k][:done]
        assert len(resumed.returns[k]) == 12
        partial = states[0]["partial_steps"][k]
        assert resumed.env_steps[k] == sum(resumed.episode_steps[k]) + partial


def test_envpool_backend_is_refused_for_an_env_it_was_not_checked_on() -> None:
    with pytest.raises(ConfigError, match=r"scenario\.backend: envpool is checked for"):
        TrialConfig.from_dict({"scenario": {"env_id": "CartPole-v1", "backend": "envpool"}})
    with pytest.raises(ConfigError, match="must be one of 'gymnasium', 'envpool'"):
        TrialConfig.from_dict({"scenario": {"backend": "jax"}})


def test_the_pool_shares_the_trials_core_while_open() -> None:
    """EnvPool's worker thread inherits the trial thread's one core (env.share_one_core);
    closing gives the thread back every core it had."""
    before = os.sched_getaffinity(0)
    envs = make_envs(ScenarioConfig(backend="envpool"), [1, 2], "obs_noise", "env_reset")
    assert len(os.sched_getaffinity(0)) == 1
    assert os.sched_getaffinity(0) <= before
    envs.close()
    assert os.sched_getaffinity(0) == before
