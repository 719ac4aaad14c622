"""Sweep throughput: trials per hour at 1 and 2 concurrent trials, and Ray's overhead.

    .venv/bin/python benchmarks/sweep_throughput.py [--trials 4] [--episodes 150]
    .venv/bin/python benchmarks/sweep_throughput.py --seeds 16 --backend envpool --episodes 60

Runs the same small grid (4 trials of 4 seeds by default, no baseline) through Ray Tune twice, with
``max_concurrent`` 1 and 2, on a local Ray instance with 2 CPUs. Ray's overhead per trial
is the sweep's wall time per trial (at concurrency 1) minus the trial's own pipeline wall
time, as the trial measured it.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_AUTH_MODE", "token")

import ray

from aesweep import results, sweep
from aesweep.space import sweep_spec_from_dict


def run(
    storage: Path, name: str, trials: int, episodes: int, concurrent: int, seeds: int, backend: str
) -> dict:
    data = {
        "name": name,
        "seeds": seeds,
        "scenario": {"backend": backend},
        "ae": {"max_steps": 1000},
        "budget": {"episodes": episodes},
        "metrics": {"eval_episodes": 0},
        "space": {"ae.latent_dim": {"type": "grid", "values": list(range(4, 4 + trials))}},
        "search": {"max_concurrent": concurrent},
        "baseline": False,
        "report_every": 25,
    }
    spec = sweep_spec_from_dict(data, name)
    exp_dir = sweep.start_sweep(data, spec, storage, lambda _: None)
    start = time.perf_counter()
    summary = sweep.run_experiment(exp_dir, lambda _: None)
    wall = time.perf_counter() - start
    trial_walls = [row["last"]["trial_wall_s"] for row in results._trial_rows(exp_dir, 0)]
    assert summary["status_counts"] == {"TERMINATED": trials}
    return {
        "concurrent": concurrent,
        "trials": trials,
        "wall_s": wall,
        "trials_per_hour": trials / wall * 3600,
        "mean_trial_wall_s": sum(trial_walls) / len(trial_walls),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("--seeds", type=int, default=4, help="K seeds per trial")
    parser.add_argument("--backend", default="gymnasium", choices=("gymnasium", "envpool"))
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    with tempfile.TemporaryDirectory() as tmp:
        common = (args.trials, args.episodes)
        one = run(Path(tmp), "one", *common, 1, args.seeds, args.backend)
        two = run(Path(tmp), "two", *common, 2, args.seeds, args.backend)
    speedup = two["trials_per_hour"] / one["trials_per_hour"]
    overhead = one["wall_s"] / one["trials"] - one["mean_trial_wall_s"]
    for row in (one, two):
        print(
            f"max_concurrent={row['concurrent']}: {row['trials']} trials in {row['wall_s']:.1f} s "
            f"({row['trials_per_hour']:.0f} trials/hour; "
            f"a trial's own wall {row['mean_trial_wall_s']:.1f} s)"
        )
    print(f"2 trials at once: {speedup:.2f}x the trial throughput of one")
    print(f"Ray's overhead per trial: {overhead:.1f} s")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "seeds": args.seeds,
                    "backend": args.backend,
                    "episodes": args.episodes,
                    "one": one,
                    "two": two,
                    "speedup": speedup,
                    "overhead_s": overhead,
                }
            )
        )


if __name__ == "__main__":
    main()
