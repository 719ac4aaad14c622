"""The fault tests at the host's speed, slowed, and sped up: do they hold on every host?

Each fault test kills at a failpoint the code holds (docs/reliability.md), so none may
depend on how fast the host runs. This runs each of them ``--runs`` times in each mode:

  normal  as CI runs them
  slow    beside busy neighbours: one spinning process pinned to each core at Ray
          workers' niceness (15), so the trials get about half of each core
  fast    the trials' budgets cut to a third (AESWEEP_TEST_EPISODE_SCALE=0.34: the
          kill-point test's 60 episodes become 20), as a faster host's trials end sooner

and writes what passed and failed, with each run's wall time, to ``--out``/modes.json.

    python benchmarks/fault_modes.py --runs 5 --out docs/results/faults
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SWEEP, STORE = "tests/test_sweep.py::test_", "tests/test_store.py::test_"
FAULT_TESTS = {
    "kill-points": SWEEP + "a_trial_killed_at_every_kind_of_moment_gives_the_calm_runs_numbers",
    "killed-driver": SWEEP + "killed_driver_then_resume_keeps_tune_and_optuna_consistent",
    "interrupted": SWEEP + "interrupted_sweep_resumes_without_rerunning",
    "memory-monitor": SWEEP + "worker_killed_by_rays_memory_monitor_is_restored",
    "killed-race": SWEEP + "a_killed_race_continues_to_the_same_decisions",
    "s3-driver": STORE + "driver_killed_then_resumed_from_s3_elsewhere",
    "s3-baseline-held": STORE + "driver_killed_while_the_baseline_holds_the_others_then_resumed",
    "s3-report-upload": STORE + "a_report_killed_mid_upload_shows_no_report_without_its_plots",
    "node-kill": "tests/test_cluster.py::test_killed_worker_node_loses_nothing",
    "chaos": "tests/test_chaos.py::test_a_short_chaos_run_changes_no_number",
}
MODES = ("normal", "slow", "fast")
NICE_15, SPIN = ("nice", "-n", "15"), "while True: pass"


@contextlib.contextmanager
def busy_neighbours(mode: str) -> Iterator[None]:
    """In slow mode, a spinning process on each core for as long as the run lasts."""
    spinners = []
    if mode == "slow":
        for core in sorted(os.sched_getaffinity(0)):
            spinners.append(
                subprocess.Popen(
                    # At Ray workers' own niceness (15): a spinner at 0 leaves a trial
                    # about 4 % of a core (tried: the kill-point test ran 17 min).
                    [*NICE_15, "taskset", "-c", str(core), sys.executable, "-c", SPIN]
                )
            )
    try:
        yield
    finally:
        for proc in spinners:
            proc.kill()
            proc.wait()


def run_once(test: str, mode: str, log: Path) -> tuple[bool, float]:
    env = dict(os.environ)
    if mode == "fast":
        env["AESWEEP_TEST_EPISODE_SCALE"] = "0.34"
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "", test]  # slow ones too
    start = time.monotonic()
    with busy_neighbours(mode), log.open("wb") as out:
        code = subprocess.run(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    return code.returncode == 0, time.monotonic() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--tests", nargs="+", choices=sorted(FAULT_TESTS), default=None)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    found_file = args.out / "modes.json"
    found = json.loads(found_file.read_text()) if found_file.exists() else {}
    for mode in args.modes:
        for name in args.tests or list(FAULT_TESTS):
            for _ in range(args.runs):
                runs = found.setdefault(name, {}).setdefault(mode, [])
                log = args.out / "logs" / f"{name}.{mode}.{len(runs)}.log"
                log.parent.mkdir(exist_ok=True)
                passed, wall_s = run_once(FAULT_TESTS[name], mode, log)
                runs.append({"passed": passed, "wall_s": round(wall_s, 1)})
                found_file.write_text(json.dumps(found, indent=2) + "\n")  # kept as it goes
                print(f"{name:18s} {mode:6s} {'pass' if passed else 'FAIL'} {wall_s:6.0f} s")
    for name, modes in found.items():
        counts = ", ".join(
            f"{mode} {sum(r['passed'] for r in runs)}/{len(runs)}" for mode, runs in modes.items()
        )
        print(f"{name:18s} {counts}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
