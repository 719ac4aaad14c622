from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from aesweep.config import TrialConfig
from aesweep.dqn import HUGE_PAGE, DQNRun, advise_huge_pages, huge_page_span, train_dqn
from aesweep.nets import StackedMLP

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def corridor_config(**overrides: object) -> TrialConfig:
    base = {
        "seeds": 3,
        "arm": "baseline",
        "scenario": {"env_id": "aesweep-test/Corridor-v0", "obs_noise_std": 0.0},
        "dqn": {"eps_decay": 0.95, "lr": 1e-3, "tau": 0.01, "buffer_size": 5000},
        "budget": {"episodes": 150},
        "metrics": {"window": 20, "threshold": 0.9, "eval_episodes": 3},
    }
    config = TrialConfig.from_dict(base)
    return config.with_overrides(overrides) if overrides else config


def test_dqn_learns_a_tiny_task() -> None:
    """Catches a broken update in seconds: every agent must walk the corridor greedily."""
    run = train_dqn(corridor_config())
    optimal = 1 - 0.01 * 4
    for k in range(3):
        assert len(run.returns[k]) == 150
        assert np.mean(run.returns[k][-20:]) > 0.85
        # Greedy and optimal on held-out episodes; an untrained greedy policy walks right
        # in all five cells with probability about 4^-5.
        np.testing.assert_allclose(run.eval_returns[k], [optimal] * 3, rtol=1e-6)


@pytest.mark.parametrize(
    ("env_id", "expected"),
    [
        # Reward 1 forever, cut by a 5-step time limit: bootstrap through it, Q -> 1/(1-γ).
        # (Treating truncation as termination would give 1/(1-0.8γ) = 1.67.)
        ("aesweep-test/Endless-v0", 2.0),
        # Reward 1, terminated after 5 steps: a fifth of the targets do not bootstrap.
        # (Bootstrapping through termination would give 2.)
        ("aesweep-test/Cliff-v0", 1 / (1 - 0.8 * 0.5)),
    ],
)
def test_bootstraps_through_truncation_not_termination(env_id: str, expected: float) -> None:
    config = TrialConfig.from_dict(
        {
            "seeds": 4,
            "arm": "baseline",
            "scenario": {"env_id": env_id, "obs_noise_std": 0.0},
            "dqn": {"gamma": 0.5, "lr": 3e-3, "tau": 0.05, "batch_size": 32, "learn_every": 1},
            # Cliff has no time limit: a cap (never reached, 300 x 5 steps) sets the ceiling.
            "budget": {"episodes": 300, "max_env_steps": 10_000},
            "metrics": {"eval_episodes": 0, "window": 10},
        }
    )
    run = train_dqn(config)
    q = StackedMLP.forward(run.q_layers, torch.zeros(4, 1, 2))
    # Each agent's estimate is noisy (about ±0.12 on Cliff); the wrong targets are 0.33 away.
    torch.testing.assert_close(q, torch.full_like(q, expected), atol=0.2, rtol=0)
    assert abs(float(q.mean()) - expected) < 0.06


def test_same_seed_same_result_different_seed_different_result() -> None:
    config = corridor_config(**{"budget.episodes": 30, "seeds": 2})
    a, b = train_dqn(config), train_dqn(config)
    assert a.returns == b.returns and a.losses == b.losses
    assert all(torch.equal(x, y) for x, y in zip(a.q_layers, b.q_layers, strict=True))
    c = train_dqn(config.with_overrides({"seed": 5}))
    assert c.returns != a.returns
    # Within a trial, agents differ too (the PureJaxRL seeding bug made them identical).
    assert a.returns[0] != a.returns[1]


def test_agent_results_do_not_depend_on_batch_size() -> None:
    config = corridor_config(**{"budget.episodes": 20, "seeds": 3, "dqn.learn_every": 2})
    batched = train_dqn(config)
    for fewer in (1, 2):
        alone = train_dqn(config.with_overrides({"seeds": fewer}))
        assert alone.returns == batched.returns[:fewer]
        assert alone.episode_steps == batched.episode_steps[:fewer]


def test_env_step_cap_drops_the_unfinished_episode() -> None:
    config = corridor_config(**{"budget.max_env_steps": 100, "seeds": 2})
    run = train_dqn(config)
    for k in range(2):
        assert run.env_steps[k] == 100
        assert sum(run.episode_steps[k]) <= 100
        assert len(run.returns[k]) == len(run.episode_steps[k]) == len(run.losses[k])


def _same_run(a: DQNRun, b: DQNRun) -> bool:
    """Bit for bit: the episode log, losses, evaluation, env steps and final networks."""
    return (
        a.returns == b.returns
        and a.episode_steps == b.episode_steps
        and _nan_equal(a.losses, b.losses)
        and a.eval_returns == b.eval_returns
        and a.env_steps == b.env_steps
        and all(torch.equal(x, y) for x, y in zip(a.q_layers, b.q_layers, strict=True))
    )


def _nan_equal(a: list[list[float]], b: list[list[float]]) -> bool:
    return [[str(x) for x in row] for row in a] == [[str(x) for x in row] for row in b]


def _through_a_file(state: dict, tmp_path) -> dict:  # type: ignore[no-untyped-def]
    """As a restarted worker reads it."""
    torch.save(state, tmp_path / "state.pt")
    return torch.load(tmp_path / "state.pt", weights_only=True)


@pytest.mark.parametrize(
    "scenario",
    [
        {"env_id": "aesweep-test/Corridor-v0", "obs_noise_std": 0.1},
        {"env_id": "LunarLander-v3", "obs_noise_std": 0.05},
    ],
)
def test_resume_is_exact_from_every_checkpoint_and_twice(scenario, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Mid-episode for every agent but the slowest, yet the run goes on bit for bit."""
    config = corridor_config(**{"budget.episodes": 24, "seeds": 3}).with_overrides(
        {f"scenario.{k}": v for k, v in scenario.items()}
    )
    states: list[dict] = []
    full = train_dqn(config, checkpoint_every=6, on_checkpoint=lambda s, p: states.append(s))
    assert [min(len(r) for r in s["returns"]) for s in states] == [6, 12, 18]
    # The other agents were mid-episode at each checkpoint: the case that needs replay.
    assert any(n > 0 for s in states for n in s["partial_steps"])
    for state in states:
        resumed = train_dqn(config, resume=_through_a_file(state, tmp_path))
        assert _same_run(resumed, full)
        (record,) = resumed.resumes
        assert record["exact"] is True and record["dropped_steps"] == [0, 0, 0]
        assert record["episodes"] == [len(r) for r in state["returns"]]
        assert record["at"].endswith("Z") and full.resumes == []
    # Twice: from a checkpoint the first resume took.
    later: list[dict] = []
    first = train_dqn(
        config,
        checkpoint_every=6,
        on_checkpoint=lambda s, p: later.append(s),
        resume=_through_a_file(states[0], tmp_path),
    )
    twice = train_dqn(config, resume=_through_a_file(later[-1], tmp_path))
    assert _same_run(first, full) and _same_run(twice, full)
    assert [r["exact"] for r in twice.resumes] == [True, True]


def test_a_resume_on_kernels_that_compute_otherwise_is_not_called_exact(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A checkpoint made by kernels of other numerics: the episodes go on, unexact. One
    made under another capability's name but the same numerics: exact. One from before
    the numerics were recorded: by the capability's name."""
    config = corridor_config(**{"budget.episodes": 20, "seeds": 2})
    states: list[dict] = []
    full = train_dqn(config, checkpoint_every=10, on_checkpoint=lambda s, p: states.append(s))
    made = states[0]
    old = {k: v for k, v in made.items() if k != "numerics"}
    for state, exact in [
        (made, True),
        ({**made, "numerics": "0" * 16}, False),
        ({**made, "cpu_capability": "ANOTHER"}, True),
        (old, True),
        ({**old, "cpu_capability": "ANOTHER"}, False),
    ]:
        resumed = train_dqn(config, resume=_through_a_file(state, tmp_path))
        (record,) = resumed.resumes
        assert record["exact"] is exact and record["dropped_steps"] == [0, 0]
        assert resumed.returns == full.returns  # (this host computes alike: the same)


def test_resume_without_rebuildable_envs_drops_the_unfinished_episodes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """EnvPool's case, and a checkpoint from before exact resume (format 2)."""
    config = corridor_config(**{"budget.episodes": 40, "seeds": 2})
    states: list[dict] = []
    full = train_dqn(config, checkpoint_every=10, on_checkpoint=lambda s, p: states.append(s))
    state = _through_a_file({**states[1], "envs": None}, tmp_path)
    resumed = train_dqn(config, resume=state)
    again = train_dqn(config, resume=_through_a_file({**states[1], "envs": None}, tmp_path))
    assert resumed.returns == again.returns  # resuming is deterministic
    for k in range(2):
        done = len(state["returns"][k])
        assert len(resumed.returns[k]) == 40  # no gap, no duplicate
        assert resumed.returns[k][:done] == full.returns[k][:done]
        assert len(resumed.episode_steps[k]) == len(resumed.losses[k]) == 40
    # Every env step counts: the unfinished episode dropped on resume is in the replay.
    assert any(state["partial_steps"])
    for k in range(2):
        assert resumed.env_steps[k] == sum(resumed.episode_steps[k]) + state["partial_steps"][k]
    assert full.env_steps == [sum(x) for x in full.episode_steps]
    # The resume is on record: when, at which episode and step, and that it was not exact.
    (record,) = resumed.resumes
    assert record["episodes"] == [len(r) for r in state["returns"]]
    assert record["step"] == state["step"] and record["dropped_steps"] == state["partial_steps"]
    assert record["exact"] is False


def test_a_replay_that_comes_out_otherwise_is_not_called_exact(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A rebuilt environment is checked against the saved observation, not trusted."""
    config = corridor_config(**{"budget.episodes": 20, "seeds": 2})
    states: list[dict] = []
    train_dqn(config, checkpoint_every=10, on_checkpoint=lambda s, p: states.append(s))
    state = _through_a_file(states[0], tmp_path)
    saved = state["envs"]["agents"][1]
    saved["last_raw"] = torch.roll(saved["last_raw"], 1)  # Corridor's one-hot, one cell on
    resumed = train_dqn(config, resume=state)
    (record,) = resumed.resumes
    assert record["exact"] is False and record["dropped_steps"] == state["partial_steps"]


def test_checkpoint_is_taken_after_its_steps_learning_update() -> None:
    """A resume loses no update: the state holds the update of the step it was taken at."""
    config = corridor_config(
        **{
            "budget.episodes": 12,
            "seeds": 2,
            "dqn.learn_every": 1,
            "dqn.batch_size": 8,
            "metrics.window": 5,
        }
    )
    states: list[dict] = []
    train_dqn(config, checkpoint_every=4, on_checkpoint=lambda s, p: states.append(s))
    for state in states:
        # One update on every step from the one where the replay first held a batch.
        expected = state["step"] - config.dqn.batch_size + 1
        assert int(state["adam"]["step"]) == expected


MEMORY_CHILD = """
import sys, torch
torch.set_num_threads(1)
from aesweep.config import TrialConfig
from aesweep.dqn import DQNRun, train_dqn
config = TrialConfig.from_dict({"seeds": 16, "arm": "baseline", "metrics": {"eval_episodes": 0},
    "budget": {"episodes": 100000, "max_env_steps": int(sys.argv[1])}})
train_dqn(config)
print(open("/proc/self/status").read().split("VmHWM:")[1].split()[0])
"""


def test_memory_does_not_grow_with_the_length_of_training() -> None:
    """glibc's rising mmap threshold once made a K = 16 trial grow to 21 GB; not again."""
    import subprocess
    import sys

    def peak_mib(steps: int) -> float:
        out = subprocess.run(
            [sys.executable, "-c", MEMORY_CHILD, str(steps)],
            capture_output=True,
            text=True,
            check=True,
            timeout=300,
        )
        return int(out.stdout.split()[-1]) / 1024

    short, long = peak_mib(500), peak_mib(5000)  # 8,000 and 80,000 agent-steps
    assert long - short < 150, (short, long)  # unfixed: about +650 MiB


def test_huge_page_span_is_the_whole_pages_inside_the_block():
    mib = 1024 * 1024
    # A block from 1 MiB to 7 MiB holds the 2 MiB pages at 2 and 4 MiB, not the one at 6.
    assert huge_page_span(1 * mib, 6 * mib, 2 * mib) == (2 * mib, 6 * mib)
    # Aligned at both ends: all of it.
    assert huge_page_span(4 * mib, 4 * mib, 2 * mib) == (4 * mib, 8 * mib)
    # Smaller than a page, or straddling one boundary only: nothing.
    assert huge_page_span(1 * mib, 2 * mib, 2 * mib) == (2 * mib, 2 * mib)
    assert huge_page_span(3 * mib, 1 * mib, 2 * mib) == (4 * mib, 4 * mib)
    assert 2 * mib == HUGE_PAGE


def test_huge_pages_are_advised_before_the_first_touch_and_change_no_value():
    # As train_dqn does it: advised while untouched, then filled. Where the kernel has
    # transparent huge pages (the sysfs folder exists), the advice is taken.
    tensor = torch.empty(3 * HUGE_PAGE // 4 + 123, dtype=torch.float32)
    taken = advise_huge_pages(tensor)
    thp = sys.platform.startswith("linux") and Path("/sys/kernel/mm/transparent_hugepage").is_dir()
    assert taken == thp
    tensor.copy_(torch.arange(tensor.numel(), dtype=torch.float32))
    assert torch.equal(tensor, torch.arange(tensor.numel(), dtype=torch.float32))
    # Too small to hold a whole huge page: nothing to advise.
    assert advise_huge_pages(torch.empty(16)) is False
