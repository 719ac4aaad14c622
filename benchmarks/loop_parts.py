"""Where a K = 16 lockstep goes: the env alone, the loop without learning, the whole loop.

Run on one core, torch with one thread, on an idle machine:

    .venv/bin/python benchmarks/loop_parts.py --rounds 3 --json parts.json

Each row is timed in the same process, the rows interleaved round by round, and given
as microseconds per lockstep step (K agents each step once) and as agent-steps/s. Only
the loops are timed: creating the envs, and a trial's replay and networks, are left out
(``train_dqn``'s own clock, as a trial's reported rate):

- ``raw``: one gymnasium LunarLander-v3 (``gym.make``), random actions, times K;
- ``envs``: aesweep's K gymnasium environments (σ_env noise), random actions;
- ``loop, explore only``: ``train_dqn`` with ε = 1 and no learning: acting draws,
  env steps, the encoder's latent, replay writes, episode bookkeeping;
- ``loop, greedy acting``: the same with ε = 0 (a Q forward every step), no learning;
- ``whole loop``: ``train_dqn`` as a trial runs it (ε decays per episode, learning
  every 4 steps);
- ``whole loop, parts timed``: the whole loop again, with a timer around each of
  :data:`PARTS` (what each costs in place; the timers add about a microsecond a call).

The differences between rows say what each part costs in place, where caches are
shared with the rest of the loop (a learn step timed alone runs warmer).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import gymnasium as gym
import numpy as np
import torch

from aesweep.autoencoder import pretrain
from aesweep.config import TrialConfig
from aesweep.dqn import train_dqn
from aesweep.env import GymnasiumEnvs, make_envs
from aesweep.learner import QLearner
from aesweep.nets import StackedMLP

sys.path.insert(0, str(Path(__file__).parent))
from throughput import idle_check

PARTS = {
    "learn step (QLearner.step)": (QLearner, "step"),
    "env steps (GymnasiumEnvs.step)": (GymnasiumEnvs, "step"),
    "env resets (GymnasiumEnvs.reset)": (GymnasiumEnvs, "reset"),
    "Q forward and latent (forward_rows)": (StackedMLP, "forward_rows"),
}


@contextmanager
def part_timers() -> Iterator[dict[str, float]]:
    """Wall seconds spent in each of :data:`PARTS` while inside; the methods restored after."""
    spent = dict.fromkeys(PARTS, 0.0)
    originals = {name: owner.__dict__[attr] for name, (owner, attr) in PARTS.items()}

    def timer(name: str, fn: Any) -> Any:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start

        return wrapped

    for name, (owner, attr) in PARTS.items():
        original = originals[name]
        if isinstance(original, staticmethod):
            setattr(owner, attr, staticmethod(timer(name, original.__func__)))
        else:
            setattr(owner, attr, timer(name, original))
    try:
        yield spent
    finally:
        for name, (owner, attr) in PARTS.items():
            setattr(owner, attr, originals[name])


def raw(k: int, steps: int) -> float:
    """Seconds of ``steps × k`` random steps of one ``gym.make`` env (its creation apart)."""
    env = gym.make("LunarLander-v3")
    actions = np.random.default_rng(0).integers(0, 4, steps * k).tolist()
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def envs_only(config: TrialConfig, steps: int) -> float:
    """Seconds of ``steps`` random lockstep steps of aesweep's K envs (their creation apart)."""
    k = config.seeds
    envs = make_envs(config.scenario, config.seed_list, noise="obs_noise", reset="env_reset")
    envs.reset_all()
    actions = np.random.default_rng(0).integers(0, 4, (steps, k))
    next_obs = np.zeros((k, 8), np.float32)
    rewards, terminated = np.zeros(k, np.float32), np.zeros(k, np.float32)
    active = list(range(k))
    start = time.perf_counter()
    for a in actions:
        ended, _ = envs.step(a, active, next_obs, rewards, terminated)
        if ended:
            envs.reset(ended)
    spent = time.perf_counter() - start
    envs.close()
    return spent


def trial_config(k: int, steps: int, dqn: dict[str, Any]) -> TrialConfig:
    return TrialConfig.from_dict(
        {
            "seeds": k,
            "arm": "ae",
            "ae": {"latent_dim": 12, "max_steps": 300},
            "dqn": dqn,
            "budget": {"episodes": 100_000, "max_env_steps": steps},
            "metrics": {"eval_episodes": 0},
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--steps", type=int, default=6000, help="lockstep steps per row")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--cpu", type=int, default=None, help="core to pin to (default: last)")
    parser.add_argument("--json", help="also write the figures here")
    parser.add_argument("--allow-busy", action="store_true", help="measure on a busy machine")
    args = parser.parse_args()
    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    busy = idle_check(cpu, args.allow_busy)
    os.sched_setaffinity(0, {cpu})
    torch.set_num_threads(1)

    k, steps = args.k, args.steps
    no_learning = {"learn_every": 10**9}
    configs = {
        "loop, explore only": trial_config(
            k, steps, {**no_learning, "eps_start": 1.0, "eps_end": 1.0}
        ),
        "loop, greedy acting": trial_config(
            k, steps, {**no_learning, "eps_start": 0.0, "eps_end": 0.0}
        ),
        "whole loop": trial_config(k, steps, {}),
    }
    base = configs["whole loop"]
    encoder = pretrain(base.ae, "LunarLander-v3", 8, base.seed_list).encoder

    # train_dqn's own clock (DQNRun.wall_s) times its loop only: the envs' creation, the
    # replay's allocation and fill (275 MB at K 16) and the networks' init are left out,
    # as a trial's reported rate leaves them out.
    def loop(name: str) -> float:
        return train_dqn(configs[name], encoder).wall_s

    def whole_loop_in_parts() -> float:
        with part_timers() as parts:
            wall = train_dqn(configs["whole loop"], encoder).wall_s
        for name, seconds in parts.items():
            in_place[name].append(seconds)
        return wall

    rows: dict[str, Any] = {
        "raw": lambda: raw(k, steps),
        "envs": lambda: envs_only(base, steps),
        **{name: (lambda n=name: loop(n)) for name in configs},
        "whole loop, parts timed": whole_loop_in_parts,
    }
    in_place: dict[str, list[float]] = {name: [] for name in PARTS}
    times: dict[str, list[float]] = {name: [] for name in rows}
    for _ in range(args.rounds):
        for name, fn in rows.items():
            times[name].append(fn())

    out: dict[str, Any] = {"k": k, "steps": steps, "rounds": args.rounds, "busy": busy, "rows": {}}
    print(f"K {k}, {steps} lockstep steps a row, {args.rounds} rounds (medians; loops only)")
    print(f"{'row':<26} {'µs/step':>9} {'agent-steps/s':>14}")
    for name, walls in times.items():
        wall = statistics.median(walls) / steps * 1e6
        rate = k / wall * 1e6
        out["rows"][name] = {
            "us_per_step": wall,
            "agent_steps_per_s": rate,
            "rounds_s": walls,
        }
        print(f"{name:<26} {wall:>9.0f} {rate:>14,.0f}")
    print("whole loop, each part's time in place (µs per lockstep step):")
    out["in_place_us_per_step"] = {}
    for name, values in in_place.items():
        us = statistics.median(values) / steps * 1e6
        out["in_place_us_per_step"][name] = us
        print(f"  {name:<40} {us:>7.0f}")
    if busy:
        print(f"warning: {busy}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
