"""What one core does to the other: kernels on core 0 with a neighbour on core 1 on or off.

    .venv/bin/python benchmarks/interference.py [--cycles 30] [--json interference.json]

For the two-trials-at-once figure (``throughput.py --concurrent``): when a pair of trials
runs slower than one alone, is it our code's memory traffic or the host? Each victim
kernel runs on core 0 in short chunks while a neighbour process on core 1 is alternately
running and SIGSTOPped, so the host's drift falls on both sides alike; a kernel's
slowdown is the median chunk time with the neighbour running over the median without.

Victims: a Python integer loop (core-bound), a (16, 64, 64) batched matmul (the learning
step's size), a random row gather from a 275 MB array (an AE-arm replay's size), a
K = 16 baseline learning step on a full 122 MB replay (identical work each chunk), and
300 gymnasium steps of 16 envs (the same actions each chunk; the envs go on). Neighbours:
a Python spin loop, the matmul, the gather, a streaming copy of 128 MB, and a real
K = 16 baseline trial a few seconds in (its replay a few per cent full). Each victim
gets cycles / 2 chunks with the neighbour running and as many without. Last,
``learn_series`` times the identical learning chunk (weights reset before each) over
and over with core 1 idle: the host's own spread.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import numpy as np
import torch

from aesweep.config import TrialConfig
from aesweep.env import make_envs
from aesweep.learner import QLearner
from aesweep.nets import StackedAdam, StackedMLP, detached

NEIGHBOURS = {
    "spin": "while True: pass",
    "matmul": "import torch\ntorch.set_num_threads(1)\n"
    "a, b, o = torch.randn(16, 64, 64), torch.randn(16, 64, 64), torch.empty(16, 64, 64)\n"
    "while True: torch.bmm(a, b, out=o)",
    "gather": "import torch\ntorch.set_num_threads(1)\n"
    "buf, o = torch.randn(1_600_000, 43), torch.empty(1024, 43)\n"
    "while True: torch.index_select(buf, 0, torch.randint(0, 1_600_000, (1024,)), out=o)",
    "stream": "import torch\ntorch.set_num_threads(1)\n"
    "a = torch.randn(32_000_000); b = torch.empty_like(a)\nwhile True: b.copy_(a)",
    "trial": "import torch\ntorch.set_num_threads(1)\n"
    "from aesweep.config import TrialConfig\nfrom aesweep.dqn import train_dqn\n"
    "train_dqn(TrialConfig.from_dict({'seeds': 16, 'arm': 'baseline', "
    "'budget': {'episodes': 100_000}, 'metrics': {'eval_episodes': 0}}))",
}


def victims() -> dict[str, Callable[[], None]]:
    """The victim kernels, each a chunk of identical work (state reset where it learns)."""
    gen = torch.Generator().manual_seed(0)
    a, b, o = torch.randn(16, 64, 64), torch.randn(16, 64, 64), torch.empty(16, 64, 64)
    buf, gathered = torch.randn(1_600_000, 43), torch.empty(1024, 43)

    k, capacity, width = 16, 100_000, 19  # a K = 16 baseline trial's replay
    config = TrialConfig.from_dict({"seeds": k, "arm": "baseline"})
    online = StackedMLP((8, 64, 64, 4)).init(
        [torch.Generator().manual_seed(s) for s in config.seed_list]
    )
    target, adam = detached(online), StackedAdam(online, 1e-3)
    replay = torch.rand(k, capacity, width, generator=gen) * 2 - 1
    replay[..., 8] = torch.randint(0, 4, (k, capacity), generator=gen).float()
    replay[..., 9] *= 0.1
    replay[..., 10] = 0.0
    learner = QLearner(online, target, adam, replay.view(-1, width), 8, 64, 0.99, 0.005)
    offsets = (torch.arange(k) * capacity).unsqueeze(1)
    rows = torch.randint(0, capacity, (200, k, 64), generator=gen) + offsets
    state = online + target + adam.exp_avg + adam.exp_avg_sq
    start = [t.clone() for t in state]

    envs = make_envs(config.scenario, config.seed_list, noise="obs_noise", reset="env_reset")
    envs.reset_all()
    next_obs = np.zeros((k, 8), np.float32)
    rewards, terminated = np.zeros(k, np.float32), np.zeros(k, np.float32)
    actions = np.random.default_rng(0).integers(0, 4, (300, k))

    def pyloop() -> None:
        total = 0
        for i in range(1_000_000):
            total += i * i

    def matmul() -> None:
        for _ in range(1500):
            torch.bmm(a, b, out=o)

    def gather() -> None:
        for _ in range(500):
            index = torch.randint(0, 1_600_000, (1024,), generator=gen)
            torch.index_select(buf, 0, index, out=gathered)

    def learn() -> None:  # 200 learning steps from the same weights every time
        for dst, src in zip(state, start, strict=True):
            dst.copy_(src)
        adam.step_count.zero_()
        for i in range(200):
            learner.step(rows[i])

    def env() -> None:
        for step_actions in actions:
            ended, _ = envs.step(step_actions, list(range(k)), next_obs, rewards, terminated)
            if ended:
                envs.reset(ended)

    return {"pyloop": pyloop, "matmul": matmul, "gather": gather, "learn": learn, "env": env}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=30, help="chunks per victim and neighbour")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    if not {0, 1} <= os.sched_getaffinity(0) or os.getloadavg()[0] >= 0.8:
        raise SystemExit("interference.py: needs cores 0 and 1 idle (1-minute load below 0.8)")
    torch.set_num_threads(1)
    os.sched_setaffinity(0, {0})
    kernels = victims()
    for kernel in kernels.values():
        kernel()  # warm-up
    figures: dict[str, object] = {}
    for name, code in NEIGHBOURS.items():
        neighbour = subprocess.Popen([sys.executable, "-c", code])
        os.sched_setaffinity(neighbour.pid, {1})
        time.sleep(8 if name == "trial" else 3)  # imports, and the trial a few seconds in
        chunks: dict[str, dict[str, list[float]]] = {v: {"on": [], "off": []} for v in kernels}
        for cycle in range(args.cycles):
            on = cycle % 2 == 1
            os.kill(neighbour.pid, signal.SIGCONT if on else signal.SIGSTOP)
            time.sleep(0.1)
            for victim, kernel in kernels.items():
                start = time.perf_counter()
                kernel()
                chunks[victim]["on" if on else "off"].append(time.perf_counter() - start)
        os.kill(neighbour.pid, signal.SIGCONT)
        if neighbour.poll() is not None:
            raise SystemExit(f"interference.py: the {name} neighbour died; its row is void")
        neighbour.kill()
        neighbour.wait()
        slowdown = {v: float(np.median(c["on"]) / np.median(c["off"])) for v, c in chunks.items()}
        figures[name] = {"slowdown": slowdown, "chunks_s": chunks}
        print(
            f"neighbour {name:<7} slowdown: "
            + ", ".join(f"{v} {x:.2f}x" for v, x in slowdown.items()),
            flush=True,
        )
    series = []
    for _ in range(2 * args.cycles):
        start = time.perf_counter()
        kernels["learn"]()
        series.append(time.perf_counter() - start)
    figures["learn_series_s"] = series
    print(
        f"the same 200 learning steps, core 1 idle, {len(series)} times: "
        f"{min(series):.3f} to {max(series):.3f} s (median {np.median(series):.3f} s)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
