"""Throughput benchmark: raw env, aesweep at K = 1 to 64 (both arms), Stable-Baselines3 DQN.

Run on one core (the process pins itself), torch with one thread, on an idle machine:

    make bench                       # or: .venv/bin/python benchmarks/throughput.py
    .venv/bin/python benchmarks/throughput.py --steps 20000 --json bench.json

It first checks that the machine is idle (the other cores' busy time over a second, and
the load average): beside a running job the Python env slows more than the matmuls and
every ratio is flattered. A busy machine is refused unless ``--allow-busy``, and then the
warning goes into the output and the JSON.

Every aesweep figure is the DQN phase of a real trial (acting, env steps, replay,
learning every 4 steps, soft target updates), counted as agent-steps per second: env
steps summed over the K agents / wall time. ``--whole-trial`` adds a whole 400-episode
K = 16 baseline trial (later, longer episodes amortise the resets).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import gymnasium as gym
import numpy as np
import torch

from aesweep.autoencoder import pretrain
from aesweep.config import AEConfig, TrialConfig
from aesweep.dqn import train_dqn


def busy_fraction(cpu: int, seconds: float = 1.0) -> float:
    """How busy the cores other than ``cpu`` were over ``seconds`` (0 idle, 1 all busy)."""

    def times() -> dict[str, tuple[int, int]]:
        out = {}
        for line in Path("/proc/stat").read_text().splitlines():
            name, *fields = line.split()
            if name.startswith("cpu") and name != "cpu":
                values = [int(v) for v in fields]
                idle = values[3] + values[4]  # idle + iowait
                out[name] = (sum(values) - idle, sum(values))
        return out

    before = times()
    time.sleep(seconds)
    after = times()
    others = [n for n in after if n != f"cpu{cpu}"]
    busy = sum(after[n][0] - before[n][0] for n in others)
    total = sum(after[n][1] - before[n][1] for n in others)
    return busy / total if total else 0.0


def idle_check(cpu: int, allow_busy: bool) -> str | None:
    """None on an idle machine; else the reason (refused unless ``allow_busy``)."""
    busy = busy_fraction(cpu)
    load = os.getloadavg()[0]
    if busy < 0.10 and load < 0.8:
        return None
    reason = (
        f"the machine is not idle: other cores {busy:.0%} busy, 1-minute load {load:.2f}; "
        "figures measured beside other work flatter aesweep's ratios"
    )
    if not allow_busy:
        raise SystemExit(f"throughput.py: {reason} (stop it, or pass --allow-busy)")
    return reason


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


RAW_CHILD = """
import os, sys
os.sched_setaffinity(0, {int(sys.argv[2])})
sys.path.insert(0, sys.argv[3])
from throughput import raw_env_rate
print(raw_env_rate(int(sys.argv[1])))
"""


def raw_env_rate_fresh(steps: int, cpu: int) -> float:
    """The raw env rate in a fresh process on ``cpu``: after aesweep has run in a process,
    the same env loop there measured up to 20 % slower, which would flatter every ratio."""
    out = subprocess.run(
        [sys.executable, "-c", RAW_CHILD, str(steps), str(cpu), str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def raw_envpool_rate(steps: int, k: int = 16) -> float | None:
    """EnvPool's LunarLander-v3, K environments stepped in one call, random actions."""
    try:
        import envpool
    except ImportError:
        return None
    pool = envpool.make(
        "LunarLander-v3", env_type="gymnasium", num_envs=k, batch_size=k, num_threads=1, seed=0
    )
    pool.reset()
    actions = np.random.default_rng(0).integers(0, 4, (steps // k, k)).astype(np.int32)
    start = time.perf_counter()
    for a in actions:
        pool.step(a)
    return actions.size / (time.perf_counter() - start)


def aesweep_rate(
    k: int, steps: int, arm: str = "baseline", latent: int = 4, backend: str = "gymnasium"
) -> dict[str, Any]:
    config = TrialConfig.from_dict(
        {
            "seeds": k,
            "arm": arm,
            "scenario": {"backend": backend},
            "ae": {"latent_dim": latent, "max_steps": 300},
            "budget": {"episodes": 100_000, "max_env_steps": steps},
            "metrics": {"eval_episodes": 0},
        }
    )
    encoder = None
    if arm == "ae":
        encoder = pretrain(config.ae, "LunarLander-v3", 8, config.seed_list).encoder
    run = train_dqn(config, encoder)
    rate = sum(run.env_steps) / run.wall_s
    return {"k": k, "arm": arm, "backend": backend, "agent_steps_per_s": rate}


def whole_trial_rate(k: int = 16, episodes: int = 400) -> dict[str, Any]:
    config = TrialConfig.from_dict(
        {
            "seeds": k,
            "arm": "baseline",
            "budget": {"episodes": episodes},
            "metrics": {"eval_episodes": 0},
        }
    )
    run = train_dqn(config)
    steps = sum(run.env_steps)
    return {
        "k": k,
        "episodes": episodes,
        "env_steps": steps,
        "agent_steps_per_s": steps / run.wall_s,
    }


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


TRIAL_CHILD = """
import json, os, sys, time
import torch
os.sched_setaffinity(0, range(os.cpu_count()))  # not the parent's pinning: as Ray runs trials
torch.set_num_threads(1)
from aesweep.config import TrialConfig
from aesweep.pipeline import run_arm
config = TrialConfig.from_dict(json.loads(sys.argv[1]))
time.sleep(max(0.0, float(sys.argv[2]) - time.time()))  # start together, imports done
result = run_arm(config)
status = open("/proc/self/status").read().split("VmHWM:")[1]
print(json.dumps({"timing": result["timing"], "peak_rss_mib": int(status.split()[0]) / 1024}))
"""

WINDOW_CHILD = """
import json, os, sys, time
import torch
os.sched_setaffinity(0, range(os.cpu_count()))  # not the parent's pinning: as Ray runs trials
torch.set_num_threads(1)
from aesweep.config import TrialConfig
from aesweep.pipeline import run_arm
config = TrialConfig.from_dict(json.loads(sys.argv[1]))
start_at, first, last = float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
marks, me, n = sys.argv[5], sys.argv[6], int(sys.argv[7])
trace, cores = [], set()
class Done(Exception):
    pass
def progress(p):
    trace.append((time.perf_counter(), p.env_steps))
    cores.update(os.sched_getaffinity(0))
    if p.env_steps >= last and not os.path.exists(os.path.join(marks, me)):
        open(os.path.join(marks, me), "w").close()
    if len(os.listdir(marks)) == n:  # every process has done its work: all busy till now
        raise Done
def time_at(steps):  # between the episode ends either side of that step count
    i = next(i for i, (_, s) in enumerate(trace) if s >= steps)
    assert i > 0, "the stretch starts before the first episode end"
    (t0, s0), (t1, s1) = trace[i - 1], trace[i]
    return t0 + (t1 - t0) * (steps - s0) / (s1 - s0)
try:
    if time.time() > start_at:
        raise SystemExit("the imports took longer than the start delay: a busy machine?")
    time.sleep(start_at - time.time())  # start together
    run_arm(config, progress=progress)
    raise SystemExit("the trial ended before its window: raise its budget")
except Done:
    pass
finally:  # also on failure, so a partner never waits for this one
    open(os.path.join(marks, me), "a").close()
print(json.dumps({"window_s": time_at(last) - time_at(first), "cores": sorted(cores)}))
"""


def trial_processes(configs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run one trial process per config, all at once; each one's timing and peak memory."""
    start_at = str(time.time() + 15)  # after every child's imports
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", TRIAL_CHILD, json.dumps(c), start_at],
            stdout=subprocess.PIPE,
            text=True,
        )
        for c in configs
    ]
    outs = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit("throughput.py: a trial process failed")
    return [json.loads(out.strip().splitlines()[-1]) for out in outs]


def window_processes(config: dict[str, Any], n: int, steps: int) -> list[dict[str, Any]]:
    """Start n trial processes together; each one's seconds for the same stretch of work.

    The stretch is env steps 10,000 to 10,000 + steps per agent of the DQN loop (past
    the first, shortest episodes), the same stage of training in every process. A
    process that has done its stretch keeps training until every other one has done
    its own, so each one's stretch ran with all the others busy.
    """
    start_at = str(time.time() + 20)  # after every child's imports
    first = 10_000 * config["seeds"]
    with tempfile.TemporaryDirectory() as marks:
        last = first + config["seeds"] * steps
        args = [json.dumps(config), start_at, str(first), str(last), marks]
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", WINDOW_CHILD, *args, str(i), str(n)],
                stdout=subprocess.PIPE,
                text=True,
                env={**os.environ, "OMP_NUM_THREADS": "1"},  # as Ray's workers have it
            )
            for i in range(n)
        ]
        outs = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit("throughput.py: a trial process failed")
    return [json.loads(out.strip().splitlines()[-1]) for out in outs]


def concurrency(steps: int, backend: str, rounds: int = 2) -> dict[str, Any]:
    """Trial throughput of two K = 16 AE-arm trials at once against one alone.

    A sweep keeps both slots busy while trials are queued, so the figure is each
    process's rate over the same stretch of work with the other one busy throughout
    (:func:`window_processes`): the pair's two rates summed over one alone's. Beside
    it, the stricter "both done at the slower one's end" (2 x alone / slower's time),
    which charges the faster slot a wait that a queue does not leave. Alone and pair
    alternate (alone, pair, alone, ..., alone) and each pair is compared with the mean
    of the two alone runs around it: this host's speed drifts by 10-20 % within minutes.
    The trials are the AE arm at latent 12 (what a sweep runs), its pretraining cut to
    1,000 steps; the stretch is DQN-loop work.
    """
    config = {
        "seeds": 16,
        "arm": "ae",
        "scenario": {"backend": backend},
        "ae": {"latent_dim": 12, "max_steps": 1000},
        "budget": {"episodes": 100_000},
        "metrics": {"eval_episodes": 0},
    }

    def seconds(runs: list[dict[str, Any]]) -> list[float]:
        return [float(r["window_s"]) for r in runs]

    alones = seconds(window_processes(config, 1, steps))
    pairs, ratios, strict, shared = [], [], [], 0
    for _ in range(rounds):
        pair = window_processes(config, 2, steps)
        shared += pair[0]["cores"] == pair[1]["cores"] and len(pair[0]["cores"]) == 1
        pairs.append(seconds(pair))
        alones += seconds(window_processes(config, 1, steps))
        one = (alones[-2] + alones[-1]) / 2
        ratios.append(sum(one / t for t in pairs[-1]))
        strict.append(2 * one / max(pairs[-1]))
    return {
        "backend": backend,
        "arm": "ae, latent 12",
        "steps_per_agent": steps,
        "one_trial_s": alones,
        "two_trials_s": pairs,
        "throughput_ratios": ratios,
        "throughput_ratio": float(np.median(ratios)),
        "slower_end_ratios": strict,
        "slower_end_ratio": float(np.median(strict)),
        "pairs_on_one_core": shared,
    }


def full_ae_trial(episodes: int, backend: str) -> dict[str, Any]:
    """A whole K = 16, latent 12 AE trial (σ_env 0.01): pretraining's share, memory."""
    config = {
        "seeds": 16,
        "arm": "ae",
        "scenario": {"backend": backend},
        "ae": {"latent_dim": 12},
        "budget": {"episodes": episodes},
        "metrics": {"window": min(100, episodes)},
    }
    (trial,) = trial_processes([config])
    timing = trial["timing"]
    return {
        "backend": backend,
        "episodes": episodes,
        "wall_s": timing["wall_s"],
        "ae_wall_s": timing["ae_wall_s"],
        "ae_share": timing["ae_wall_s"] / timing["wall_s"],
        "agent_steps_per_s": timing["agent_steps_per_s"],
        "env_steps": timing["env_steps"],
        "peak_rss_mib": trial["peak_rss_mib"],
    }


def two_at_once(backends: list[str], steps: int, rounds: int) -> list[dict[str, Any]]:
    """:func:`concurrency` for each backend, printed."""
    figures = []
    for backend in backends:
        pair = concurrency(steps, backend, rounds)
        figures.append(pair)
        print(
            f"two K=16 AE trials at once ({backend}, {steps:,} steps per agent each): "
            f"{pair['throughput_ratio']:.2f}x the trial throughput of one (median of rounds "
            + ", ".join(f"{r:.2f}x" for r in pair["throughput_ratios"])
            + f"); both done at the slower's end {pair['slower_end_ratio']:.2f}x (rounds "
            + ", ".join(f"{r:.2f}x" for r in pair["slower_end_ratios"])
            + "); alone "
            + ", ".join(f"{w:.1f}" for w in pair["one_trial_s"])
            + " s; pairs "
            + ", ".join("/".join(f"{w:.1f}" for w in p) for p in pair["two_trials_s"])
            + " s"
            + (
                f"; {pair['pairs_on_one_core']} pairs shared one core"
                * bool(pair["pairs_on_one_core"])
            ),
            flush=True,
        )
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=15_000, help="env steps per agent")
    parser.add_argument("--sb3-steps", type=int, default=10_000)
    parser.add_argument("--cpu", type=int, default=None, help="core to pin to (default: last)")
    parser.add_argument("--json", help="also write the figures here")
    parser.add_argument("--ks", default="1,4,16,32,64", help="K values (default 1,4,16,32,64)")
    parser.add_argument("--whole-trial", action="store_true", help="also a 400-episode K=16 trial")
    parser.add_argument(
        "--full-ae-trial",
        type=int,
        metavar="EPISODES",
        help="also a whole K=16 latent-12 AE trial of EPISODES episodes (1000: ~10 min)",
    )
    parser.add_argument(
        "--concurrent",
        action="store_true",
        help="also two K=16 trials at once against one (needs 2 idle cores)",
    )
    parser.add_argument(
        "--backends",
        default="gymnasium,envpool",
        help="env backends for the aesweep rows (default gymnasium,envpool; envpool is "
        "skipped when not installed)",
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="rounds of every row (default 3; medians)"
    )
    parser.add_argument(
        "--concurrent-steps",
        type=int,
        default=30_000,
        help="env steps per agent each two-at-once run is timed over (default 30,000: "
        "shorter runs read the host's drift as scaling)",
    )
    parser.add_argument(
        "--concurrent-only", action="store_true", help="only the two-at-once figures"
    )
    parser.add_argument("--allow-busy", action="store_true", help="measure on a busy machine")
    args = parser.parse_args()
    if args.rounds < 1 or args.concurrent_steps < 1:
        parser.error("--rounds and --concurrent-steps must be at least 1")

    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    busy = idle_check(cpu, args.allow_busy)
    if busy:
        print(f"WARNING: {busy}")
    os.sched_setaffinity(0, {cpu})
    torch.set_num_threads(1)
    aesweep_rate(1, 500)  # warm-up: first-use imports and allocations

    figures: dict[str, Any] = {"cpu": cpu, "busy": busy}
    if not args.concurrent_only:
        figures["steps_per_agent"] = args.steps
    backends = args.backends.split(",")
    if "envpool" in backends and raw_envpool_rate(1_000) is None:
        print("envpool not installed (pip install -e '.[envpool]'): its rows are skipped")
        backends.remove("envpool")
    if args.concurrent_only:
        figures["concurrency"] = two_at_once(backends, args.concurrent_steps, args.rounds)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(figures, f, indent=1)
        return
    ks = [int(k) for k in args.ks.split(",")]
    cases = [(backend, k, arm) for backend in backends for k in ks for arm in ("baseline", "ae")]

    # The host's speed drifts (seen: ±15 % between runs a minute apart), so the figures
    # come in rounds: a raw env run in a fresh process, SB3, every aesweep row, and a
    # raw run again after the last round. Each row's ratio in a round divides by the
    # mean of the raw runs around it; a row's figure is the median over rounds.
    raw_runs = [raw_env_rate_fresh(30_000, cpu)]
    sb3_runs: list[float] = []
    envpool_runs: list[float] = []
    rounds: list[list[dict[str, Any]]] = []
    for _ in range(args.rounds):
        sb3 = sb3_rate(args.sb3_steps)
        if sb3 is not None:
            sb3_runs.append(sb3)
        if "envpool" in backends:
            envpool_runs.append(raw_envpool_rate(30_000) or 0.0)
        # Odd rounds run the rows in reverse, so drift within a round is not read as a
        # difference between rows.
        order = list(range(len(cases)))[:: 1 if len(rounds) % 2 == 0 else -1]
        measured = {
            i: aesweep_rate(cases[i][1], args.steps, cases[i][2], 12, cases[i][0]) for i in order
        }
        rounds.append([measured[i] for i in range(len(cases))])
        raw_runs.append(raw_env_rate_fresh(30_000, cpu))
    figures["raw_env_runs"] = raw_runs
    figures["sb3_runs"] = sb3_runs
    figures["raw_envpool_runs"] = envpool_runs
    raw = float(np.median(raw_runs))
    figures["raw_env_steps_per_s"] = raw
    figures["sb3_steps_per_s"] = float(np.median(sb3_runs)) if sb3_runs else None
    print(
        "raw env (LunarLander-v3, random actions, fresh processes between rounds): "
        + ", ".join(f"{r:,.0f}" for r in raw_runs)
        + f"; median {raw:,.0f} steps/s"
    )
    if sb3_runs:
        print("Stable-Baselines3 DQN: " + ", ".join(f"{r:,.0f}" for r in sb3_runs) + " steps/s")
    else:
        print("Stable-Baselines3 not installed (pip install -e '.[bench]'): skipped")
    if envpool_runs:
        print(
            "raw EnvPool (16 envs in one call, random actions): "
            + ", ".join(f"{r:,.0f}" for r in envpool_runs)
            + " steps/s"
        )

    rows = []
    for i, (backend, k, arm) in enumerate(cases):
        rates = [r[i]["agent_steps_per_s"] for r in rounds]
        vs_raw = [rate / ((raw_runs[j] + raw_runs[j + 1]) / 2) for j, rate in enumerate(rates)]
        row = {
            "backend": backend,
            "k": k,
            "arm": arm,
            "agent_steps_per_s": float(np.median(rates)),
            "rounds": rates,
            "vs_raw_env": float(np.median(vs_raw)),
        }
        if sb3_runs:
            row["vs_sb3"] = float(np.median([r / b for r, b in zip(rates, sb3_runs, strict=True)]))
        if backend == "envpool":  # against EnvPool's own raw rate, measured in the same round
            pairs = zip(rates, envpool_runs, strict=True)
            row["vs_raw_envpool"] = float(np.median([r / b for r, b in pairs]))
        rows.append(row)
        ratios = f"{row['vs_raw_env']:.1%} of raw gymnasium env"
        if "vs_raw_envpool" in row:
            ratios += f", {row['vs_raw_envpool']:.1%} of raw EnvPool"
        if sb3_runs:
            ratios += f", {row['vs_sb3']:.1f}x SB3"
        label = f"{backend} K={k:>2} {arm}" + (" latent 12" if arm == "ae" else "")
        each = "/".join(f"{r:,.0f}" for r in rates)
        rate = row["agent_steps_per_s"]
        print(f"aesweep {label:<32} {rate:>9,.0f} agent-steps/s  ({ratios}; rounds {each})")
    figures["aesweep"] = rows

    if args.whole_trial:
        whole = whole_trial_rate()
        figures["whole_trial"] = whole
        rate = whole["agent_steps_per_s"]
        ratios = f"{rate / raw:.0%} of raw env"
        if figures["sb3_steps_per_s"]:
            ratios += f", {rate / figures['sb3_steps_per_s']:.1f}x SB3"
        print(
            f"aesweep whole trial, K=16 baseline, {whole['episodes']} episodes: "
            f"{rate:,.0f} agent-steps/s ({whole['env_steps']:,} steps; {ratios})"
        )

    figures["ae_pretrain"] = [ae_pretrain_time(4, 4), ae_pretrain_time(16, 12)]
    for row in figures["ae_pretrain"]:
        print(
            f"AE pretraining, K={row['k']}, latent {row['latent']}, default settings: "
            f"{row['wall_s']:.1f} s (steps per agent {row['steps']})"
        )
    figures["full_ae_trial"], figures["concurrency"] = [], []
    for backend in backends if args.full_ae_trial else []:
        full = full_ae_trial(args.full_ae_trial, backend)
        figures["full_ae_trial"].append(full)
        print(
            f"whole AE trial ({backend}), K=16 latent 12, {full['episodes']} episodes: "
            f"{full['wall_s']:.0f} s, of it AE pretraining {full['ae_wall_s']:.1f} s "
            f"({full['ae_share']:.1%}); {full['agent_steps_per_s']:,.0f} agent-steps/s "
            f"({full['agent_steps_per_s'] / raw:.0%} of raw env); "
            f"peak memory {full['peak_rss_mib']:.0f} MiB"
        )
    if args.concurrent:
        figures["concurrency"] = two_at_once(backends, args.concurrent_steps, args.rounds)
    figures["peak_rss_mib_k16_latent12"] = peak_rss_mib_k16_latent12()
    rss = figures["peak_rss_mib_k16_latent12"]
    print(f"peak resident memory, K=16 latent 12 trial: {rss:.0f} MiB")
    print(f"(this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)


if __name__ == "__main__":
    main()
