"""Throughput benchmark: raw env, aesweep at K = 1, 4, 16, and Stable-Baselines3 DQN.

Run on one core (the process pins itself), torch with one thread:

    make bench                       # or: .venv/bin/python benchmarks/throughput.py
    .venv/bin/python benchmarks/throughput.py --steps 20000 --json bench.json

Every aesweep figure is the DQN phase of a real trial (acting, env steps, replay,
learning every 4 steps, soft target updates), baseline arm unless noted, counted as
agent-steps per second: env steps summed over the K agents / wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from aesweep.autoencoder import pretrain
from aesweep.config import AEConfig, TrialConfig
from aesweep.dqn import train_dqn


def raw_env_rate(steps: int) -> float:
    env = gym.make("LunarLander-v3")
    actions = np.random.default_rng(0).integers(0, 4, steps)
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def aesweep_rate(k: int, steps: int, arm: str = "baseline", latent: int = 4) -> dict[str, Any]:
    config = TrialConfig.from_dict(
        {
            "seeds": k,
            "arm": arm,
            "ae": {"latent_dim": latent, "max_steps": 300},
            "budget": {"episodes": 100_000, "max_env_steps": steps},
            "metrics": {"eval_episodes": 0},
        }
    )
    encoder = None
    if arm == "ae":
        encoder = pretrain(config.ae, "LunarLander-v3", 8, config.seed_list).encoder
    run = train_dqn(config, encoder)
    return {"k": k, "arm": arm, "agent_steps_per_s": sum(run.env_steps) / run.wall_s}


def sb3_rate(steps: int) -> float | None:
    try:
        from stable_baselines3 import DQN
    except ImportError:
        return None
    env = gym.make("LunarLander-v3")
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=5e-4,
        buffer_size=100_000,
        learning_starts=64,
        batch_size=64,
        tau=1e-3,
        gamma=0.99,
        train_freq=4,
        gradient_steps=1,
        target_update_interval=1,
        policy_kwargs={"net_arch": [64, 64]},
        seed=0,
        device="cpu",
    )
    model.learn(1_000)  # warm-up
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def ae_pretrain_time(k: int, latent: int) -> dict[str, Any]:
    config = AEConfig(latent_dim=latent)
    result = pretrain(config, "LunarLander-v3", 8, list(range(k)))
    return {"k": k, "latent": latent, "wall_s": result.wall_s, "steps": result.steps}


MEMORY_CHILD = """
import torch
torch.set_num_threads(1)
from aesweep.config import TrialConfig
from aesweep.pipeline import run_arm
config = TrialConfig.from_dict({"seeds": 16, "ae": {"latent_dim": 12, "max_steps": 200},
    "budget": {"episodes": 100000, "max_env_steps": 2000}, "metrics": {"eval_episodes": 1}})
run_arm(config)
# VmHWM: this process's own peak RSS (ru_maxrss would include the forking parent's).
status = open("/proc/self/status").read().split("VmHWM:")[1]
print(int(status.split()[0]))
"""


def peak_rss_mib_k16_latent12() -> float:
    """Peak resident memory of a whole K = 16, latent 12 trial process.

    The replay buffer is allocated and touched up front, so a short trial shows a full one's
    memory.
    """
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_CHILD], capture_output=True, text=True, check=True
    )
    return int(out.stdout.strip().splitlines()[-1]) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=15_000, help="env steps per agent")
    parser.add_argument("--sb3-steps", type=int, default=10_000)
    parser.add_argument("--cpu", type=int, default=None, help="core to pin to (default: last)")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()

    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    torch.set_num_threads(1)
    aesweep_rate(1, 500)  # warm-up: first-use imports and allocations

    figures: dict[str, Any] = {"cpu": cpu, "steps_per_agent": args.steps}
    figures["raw_env_steps_per_s"] = raw_env_rate(30_000)
    raw = figures["raw_env_steps_per_s"]
    print(f"raw env (LunarLander-v3, random actions): {raw:,.0f} steps/s")
    figures["sb3_steps_per_s"] = sb3_rate(args.sb3_steps)
    if figures["sb3_steps_per_s"] is None:
        print("Stable-Baselines3 not installed (pip install -e '.[bench]'): skipped")
    else:
        print(f"Stable-Baselines3 DQN: {figures['sb3_steps_per_s']:,.0f} steps/s")

    rows = [aesweep_rate(k, args.steps) for k in (1, 4, 16)]
    rows.append(aesweep_rate(16, args.steps, arm="ae", latent=12))
    figures["aesweep"] = rows
    for row in rows:
        rate = row["agent_steps_per_s"]
        ratios = f"{rate / figures['raw_env_steps_per_s']:.0%} of raw env"
        if figures["sb3_steps_per_s"]:
            ratios += f", {rate / figures['sb3_steps_per_s']:.1f}x SB3"
        label = f"K={row['k']:>2} {row['arm']}" + (" latent 12" if row["arm"] == "ae" else "")
        print(f"aesweep {label:<22} {rate:>9,.0f} agent-steps/s  ({ratios})")

    figures["ae_pretrain"] = [ae_pretrain_time(4, 4), ae_pretrain_time(16, 12)]
    for row in figures["ae_pretrain"]:
        print(
            f"AE pretraining, K={row['k']}, latent {row['latent']}, default settings: "
            f"{row['wall_s']:.1f} s (steps per agent {row['steps']})"
        )
    figures["peak_rss_mib_k16_latent12"] = peak_rss_mib_k16_latent12()
    rss = figures["peak_rss_mib_k16_latent12"]
    print(f"peak resident memory, K=16 latent 12 trial: {rss:.0f} MiB")
    print(f"(this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)


if __name__ == "__main__":
    main()
