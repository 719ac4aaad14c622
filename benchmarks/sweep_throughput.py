"""Sweep throughput: trials per hour at 1 and 2 concurrent trials, and Ray's overhead.

    .venv/bin/python benchmarks/sweep_throughput.py [--trials 4] [--episodes 150]
    .venv/bin/python benchmarks/sweep_throughput.py --seeds 16 --backend envpool --episodes 60
    .venv/bin/python benchmarks/sweep_throughput.py --seeds 16 --episodes 100 --rounds 3

Runs the same small grid (4 trials of 4 seeds by default, no baseline) through Ray Tune with
``max_concurrent`` 1 and 2, on a local Ray instance with 2 CPUs, after a one-trial
warm-up sweep that is not counted. The two alternate (1, 2, 1, ..., 2, 1; ``--rounds``
concurrency-2 sweeps) and each concurrency-2 sweep is compared with the mean of the two
concurrency-1 sweeps around it, because this host's speed drifts by 10-20 % within
minutes. This is fixed work, tail included: the last trial may run alone. Ray's
overhead per trial is the sweep's wall time per trial (at concurrency 1) minus the
trial's own pipeline wall time, as the trial measured it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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
    parser.add_argument(
        "--rounds", type=int, default=2, help="concurrency-2 sweeps, alternating (default 2)"
    )
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    common = (args.trials, args.episodes)
    ones: list[dict] = []
    twos: list[dict] = []
    in_order: list[dict] = []
    speedups: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:

        def sweep_at(concurrent: int) -> dict:
            name = f"c{concurrent}-{len(in_order)}"
            row = run(Path(tmp), name, *common, concurrent, args.seeds, args.backend)
            in_order.append(row)
            return row

        # A one-trial warm-up sweep, not counted: the first Tune run after ray.init is slow.
        run(Path(tmp), "warm-up", 1, args.episodes, 1, args.seeds, args.backend)
        ones.append(sweep_at(1))
        for _ in range(args.rounds):
            twos.append(sweep_at(2))
            ones.append(sweep_at(1))
            one_rate = (ones[-2]["trials_per_hour"] + ones[-1]["trials_per_hour"]) / 2
            speedups.append(twos[-1]["trials_per_hour"] / one_rate)
    for row in in_order:
        print(
            f"max_concurrent={row['concurrent']}: {row['trials']} trials in {row['wall_s']:.1f} s "
            f"({row['trials_per_hour']:.0f} trials/hour; "
            f"a trial's own wall {row['mean_trial_wall_s']:.1f} s)"
        )
    speedup = float(statistics.median(speedups))
    rounds = ", ".join(f"{x:.2f}x" for x in speedups)
    print(f"2 trials at once: {speedup:.2f}x the trial throughput of one (rounds: {rounds})")
    overhead = statistics.mean(r["wall_s"] / r["trials"] - r["mean_trial_wall_s"] for r in ones)
    print(f"Ray's overhead per trial: {overhead:.1f} s")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "seeds": args.seeds,
                    "backend": args.backend,
                    "episodes": args.episodes,
                    "one": ones,
                    "two": twos,
                    "speedups": speedups,
                    "speedup": speedup,
                    "overhead_s": overhead,
                }
            )
        )


if __name__ == "__main__":
    main()
