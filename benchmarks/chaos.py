"""The chaos run: a sweep under a monkey that kills its processes, against the same sweep
run calm. Its results must equal the calm run's, bit for bit.

Setup: a local Ray cluster of 3 raylets (a head and 2 workers, each its own processes,
started as the tests start theirs) and a sweep of small trials (random sampler, seeded;
no scheduler; ``max_failures`` 100), onto a local folder or onto ``s3://`` (moto's
server on loopback).

The monkey, every ``--every`` seconds (20-30 by default), at random, kills one of:
  worker   a running trial's worker process (SIGKILL); Tune retries the trial
  raylet   a worker node's raylet and all under it (SIGKILL), then starts a new node
  driver   the ``aesweep run``/``resume`` process (SIGKILL), then ``aesweep resume``
  head     the whole cluster (SIGKILL: the head's processes, the workers', the driver),
           then a new cluster and ``aesweep resume``
  outage   (on s3:// only) the S3 server frozen with SIGSTOP for 10-60 s, then SIGCONT
Kinds with fewer than ``--min-each`` kills so far come first.

It asserts, and writes to ``--out`` (``chaos.json``) with what it saw:
  - each config completed exactly once, in Tune and in Optuna (none FAIL, RUNNING or
    duplicated), and the calm run's configs are the same;
  - every result's numbers equal the same config's calm result (``result_digest``);
  - every episode log is whole (the budget's episodes for every seed, steps alike);
  - on s3://, the store's journal equals the driver's local copy;
  - no process of the run's clusters is left.

    python benchmarks/chaos.py --storage local --out docs/results/chaos/local
    python benchmarks/chaos.py --storage s3 --out docs/results/chaos/s3
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from aesweep import failpoints  # noqa: E402
from aesweep.fingerprint import result_digest  # noqa: E402
from aesweep.store import AnyPath, StorePath, location  # noqa: E402
from tests.ray_cluster import LocalCluster  # noqa: E402

SPEC = """\
name: chaos
seeds: 2
ae: {{max_steps: 300, dataset_size: 1000, validation_size: 200}}
budget: {{episodes: {episodes}}}
metrics: {{window: 5, eval_episodes: 2}}
space:
  ae.latent_dim: {{type: int, low: 2, high: 8}}
  ae.contractive_lambda: {{type: float, low: 1.0e-6, high: 1.0e-2, log: true}}
search: {{sampler: random, num_samples: {trials}, max_concurrent: 3, seed: 11{race}}}
report_every: 5
checkpoint_every: 10
max_failures: 100
"""
# --racing-search: the configs raced as proposed (search.race), in rounds of 2 fresh
# seeds up to 6, at most 2 configs a round; α loose enough that a clear case can stop.
RACE = ", race: {round_seeds: 2, max_seeds: 6, alpha: 0.45, delta: 20, metric: auc}"
KINDS = ("worker", "raylet", "driver", "head")
HELD_AT = ("mid-episode", "after-checkpoint")  # where --at-points holds a worker to kill
SKIP_HOLDS = 60  # --at-points: up to this many holds let go before each kill


@dataclass
class Chaos:
    """The run's state: its cluster, driver, and what the monkey did and saw."""

    workdir: Path
    url: str
    env: dict[str, str]
    cluster: LocalCluster | None = None
    driver: subprocess.Popen[bytes] | None = None
    clusters: list[LocalCluster] = field(default_factory=list)
    kills: list[dict[str, Any]] = field(default_factory=list)
    anomalies: list[str] = field(default_factory=list)
    drivers: int = 0
    points_env: dict[str, str] = field(default_factory=dict)

    def start_cluster(self) -> None:
        ray_tmp = Path("/tmp") / f"aesweep-chaos-{os.getpid()}-{len(self.clusters)}"
        cluster = LocalCluster(ray_tmp, num_cpus=1, env=self.env)
        cluster.add_worker(num_cpus=1)
        cluster.add_worker(num_cpus=1)
        self.cluster = cluster
        self.clusters.append(cluster)

    def start_driver(self, command: str) -> None:
        """A driver; in failpoint mode its env switches the points on for its workers."""
        assert self.cluster is not None
        args = ["run", "space.yaml", "--storage-path", self.url]
        if command == "resume":
            args = ["resume", f"{self.url}/chaos"]
        log = (self.workdir / f"driver-{self.drivers}.log").open("wb")
        self.drivers += 1
        self.driver = subprocess.Popen(
            [sys.executable, "-m", "aesweep.cli", *args, "--address", self.cluster.address],
            cwd=self.workdir,
            env={**self.cluster.client_env, **self.points_env},
            stdout=log,
            stderr=subprocess.STDOUT,
        )

    def stop(self) -> None:
        if self.driver is not None and self.driver.poll() is None:
            self.driver.kill()
            self.driver.wait()
        for cluster in self.clusters:
            cluster.stop()


def exp_dir(url: str) -> AnyPath:
    return location(f"{url}/chaos", "--storage-path")


def trial_results(exp: AnyPath) -> dict[str, dict[str, Any]]:
    """Each trial folder's config (its params) -> its final result; duplicates listed."""
    out: dict[str, dict[str, Any]] = {}
    for scenario in exp.glob("scenario-*"):
        for trial in scenario.glob("train_trial_*"):
            finals = sorted(trial.glob("checkpoint_*/result.json"))
            if not finals or not (trial / "params.json").exists():
                continue
            key = json.dumps(json.loads((trial / "params.json").read_text()), sort_keys=True)
            result = json.loads(finals[-1].read_text())
            out.setdefault(key, {"results": []})["results"].append(result)
    return out


def running_trial_pids(exp: AnyPath) -> list[int]:
    """Worker processes of trials under way, from their phase.json (alive ones only)."""
    pids = []
    phase_files = [
        *exp.glob("scenario-*/train_trial_*/phase.json"),
        *exp.glob("confirm/round-*/*/phase.json"),  # a racing search's rounds
    ]
    for phase_file in phase_files:
        with contextlib.suppress(OSError, ValueError, KeyError):
            phase = json.loads(phase_file.read_text())
            pid = int(phase["pid"])
            if phase.get("phase") != "done" and Path(f"/proc/{pid}").exists():
                pids.append(pid)
    return pids


def raylet_of(cluster: LocalCluster, pid: int) -> int | None:
    """The node manager port of the worker node whose raylet ``pid`` runs under (None:
    the head's, or gone)."""
    parents, cmdlines = cluster._process_table()
    while pid in parents:
        for port in cluster.workers:
            if f"--node_manager_port={port} ".encode() in cmdlines.get(pid, b""):
                return port
        pid = parents[pid]
    return None


def racing_results(exp: AnyPath) -> dict[str, Any]:
    """A racing search's outcome: each config's proposal and decision, and every round's
    per-seed numbers, run by run (a calm run's and a chaos run's must be equal)."""
    state = json.loads((exp / "confirm.json").read_text())
    decisions = {
        r["trial_id"]: [r["params"], r["verdict"], r["deltas"], r["decision"], r["rounds"]]
        for r in state["candidates"]
    }
    rounds = {}
    for path in sorted(exp.glob("confirm/rounds/round-*.json"), key=str):
        if not path.name.endswith(".runs.json"):  # (which runs a round holds)
            record = json.loads(path.read_text())
            rounds[path.name] = {n: run["per_seed"] for n, run in record["runs"].items()}
    return {"finished": state["finished"], "decisions": decisions, "rounds": rounds}


def outcome(exp: AnyPath, racing_search: bool) -> dict[str, Any]:
    return racing_results(exp) if racing_search else trial_results(exp)


def run_calm(
    workdir: Path, url: str, env: dict[str, str], racing_search: bool = False
) -> tuple[float, dict[str, Any]]:
    chaos = Chaos(workdir, url, env)
    chaos.start_cluster()
    start = time.time()
    try:
        chaos.start_driver("run")
        assert chaos.driver is not None
        if chaos.driver.wait(timeout=3600) != 0:
            raise SystemExit(f"the calm run failed: see {workdir}/driver-0.log")
        return time.time() - start, outcome(exp_dir(url), racing_search)
    finally:
        chaos.stop()


def run_chaos(
    workdir: Path,
    url: str,
    env: dict[str, str],
    every: tuple[float, float],
    min_each: int,
    seed: int,
    s3_proc: subprocess.Popen[bytes] | None,
    max_kills: int | None = None,
    at_points: bool = False,
) -> tuple[Chaos, float]:
    """The monkey. ``at_points``: each kill comes while a trial's worker is held at a
    failpoint (mid-episode or just after a checkpoint), not after ``every`` seconds, so
    every kill lands whatever the host's speed and the sweep cannot end before
    ``max_kills`` (which at_points needs); the held workers that survive a kill go on."""
    rng = random.Random(seed)
    kinds = KINDS + (("outage",) if s3_proc is not None else ())
    chaos = Chaos(workdir, url, env)
    points = workdir / "points"
    if at_points:
        assert max_kills is not None, "at failpoints, the monkey stops after max_kills"
        chaos.points_env = {
            failpoints.SPEC_VAR: ";".join(f"{p}=pause" for p in HELD_AT),
            failpoints.DIR_VAR: str(points),
        }
    chaos.start_cluster()
    chaos.start_driver("run")
    start = time.time()
    exp = exp_dir(url)
    while True:
        wait_until = time.time() + rng.uniform(*every)
        hold = None
        # At failpoints, the kills spread over the sweep by holds passed, not seconds:
        # this many holds are let go before the one the kill comes at.
        skip = rng.randrange(SKIP_HOLDS)
        while (hold is None) if at_points else (time.time() < wait_until):
            assert chaos.driver is not None
            code = chaos.driver.poll()
            if code is not None:
                if code == 0:
                    return chaos, time.time() - start
                chaos.anomalies.append(f"a driver exited with {code} on its own; resumed")
                chaos.start_driver("resume")
            if at_points and len(chaos.kills) < (max_kills or 0):
                for held in failpoints.held(points):
                    if skip == 0:
                        hold = held
                        break
                    failpoints.release(held)
                    skip -= 1
            elif at_points:  # enough: the points off, any worker held since on its way
                for name in HELD_AT:
                    failpoints.switch_off(points, name)
                for held in failpoints.held(points):
                    failpoints.release(held)
            time.sleep(failpoints.POLL_S if at_points else 0.5)
        if max_kills is not None and len(chaos.kills) >= max_kills:
            continue  # let the sweep finish calmly
        counts = Counter(k["kind"] for k in chaos.kills)
        behind = [k for k in kinds if counts[k] < min_each]
        kind = rng.choice(behind or list(kinds))
        at = round(time.time() - start, 1)
        assert chaos.cluster is not None and chaos.driver is not None
        if hold is not None and kind == "worker":
            with contextlib.suppress(OSError):
                os.kill(hold.pid, signal.SIGKILL)
            chaos.kills.append({"at_s": at, "kind": kind, "pid": hold.pid, "point": hold.point})
        elif kind == "worker":
            # Between trials (or while a resumed driver starts them) there is no worker to
            # kill: wait for one rather than give up the tick, or a fast machine's sweep
            # can end before every kind had its turn.
            pids = running_trial_pids(exp)
            while not pids:
                if chaos.driver.poll() is not None:
                    break
                time.sleep(0.5)
                pids = running_trial_pids(exp)
            if not pids:
                continue  # the driver ended: the loop above sees how
            at = round(time.time() - start, 1)
            pid = rng.choice(pids)
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
            chaos.kills.append({"at_s": at, "kind": kind, "pid": pid})
        elif kind == "raylet":
            # The held worker's raylet, when it is on a worker node: the kill lands on it.
            port = raylet_of(chaos.cluster, hold.pid) if hold is not None else None
            port = port if port is not None else rng.choice(chaos.cluster.workers)
            killed = chaos.cluster.kill_worker(port)
            chaos.cluster.workers.remove(port)
            chaos.cluster.add_worker(num_cpus=1)
            chaos.kills.append({"at_s": at, "kind": kind, "processes": killed})
        elif kind == "driver":
            chaos.driver.kill()
            chaos.driver.wait()
            chaos.start_driver("resume")
            chaos.kills.append({"at_s": at, "kind": kind})
        elif kind == "head":
            chaos.driver.kill()
            chaos.driver.wait()
            old = chaos.cluster
            for pid in old.processes():  # the head and every node under it
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
            chaos.start_cluster()
            chaos.start_driver("resume")
            chaos.kills.append({"at_s": at, "kind": kind})
        else:  # outage
            assert s3_proc is not None
            frozen_s = round(rng.uniform(10, 60), 1)
            s3_proc.send_signal(signal.SIGSTOP)
            try:
                time.sleep(frozen_s)
            finally:
                s3_proc.send_signal(signal.SIGCONT)
            chaos.kills.append({"at_s": at, "kind": kind, "frozen_s": frozen_s})
        if hold is not None:
            chaos.kills[-1]["held_at"] = hold.point
            for held in failpoints.held(points):  # those the kill spared go on
                failpoints.release(held)
        print(f"chaos: {at:7.1f} s  {kind}", flush=True)


def check_racing_search(
    chaos: Chaos, calm: dict[str, Any], url: str, episodes: int
) -> dict[str, Any]:
    """What must hold after a racing search's chaos run: the calm run's proposals, seeds,
    per-seed numbers and decisions; each stopped config once in the Optuna journal."""
    import optuna

    failures: list[str] = []
    exp = exp_dir(url)
    found = racing_results(exp)
    if not found["finished"]:
        failures.append("the racing search did not finish")
    if found["decisions"] != calm["decisions"]:
        failures.append("the configs or their decisions differ from the calm run's")
    if found["rounds"] != calm["rounds"]:
        differ = sorted(set(found["rounds"]) ^ set(calm["rounds"])) or [
            r for r in found["rounds"] if found["rounds"][r] != calm["rounds"].get(r)
        ]
        failures.append(f"rounds differ from the calm run's: {differ}")
    for name, runs in found["rounds"].items():
        for run, per_seed in runs.items():
            if any(len(r) != episodes for r in per_seed["returns"]):
                failures.append(f"{name} {run}: an episode log is not whole")
    with tempfile.TemporaryDirectory() as tmp:
        local = Path(tmp) / "optuna.journal"
        local.write_bytes((exp / "optuna.journal").read_bytes())
        backend = optuna.storages.journal.JournalFileBackend(str(local))
        study = optuna.load_study(
            study_name="chaos.scenario-0", storage=optuna.storages.JournalStorage(backend)
        )
        told = sorted(t.user_attrs.get("aesweep_config", "") for t in study.trials)
    if told != sorted(found["decisions"]):
        failures.append(f"Optuna's journal holds {told}, not each config once")
    chaos.stop()
    left = [pid for cluster in chaos.clusters for pid in cluster.processes()]
    if left:
        failures.append(f"{len(left)} Ray processes left: {left[:10]}")
    return {
        "configs": len(found["decisions"]),
        "rounds": len(found["rounds"]),
        "verdicts": dict(Counter(d[1] for d in found["decisions"].values())),
        "decisions_equal": found["decisions"] == calm["decisions"],
        "results_equal": found["rounds"] == calm["rounds"],
        "failures": failures,
    }


def check(
    chaos: Chaos, calm: dict[str, Any], url: str, trials: int, episodes: int
) -> dict[str, Any]:
    """What must hold after the chaos run; returns the findings (failures listed)."""
    import optuna

    from aesweep import search

    failures: list[str] = []
    exp = exp_dir(url)
    found = trial_results(exp)
    summary = json.loads((exp / "summary.json").read_text())
    statuses = Counter(t["status"] for t in summary["trials"])
    if statuses != Counter({"TERMINATED": trials}):
        failures.append(f"Tune's trials: {dict(statuses)}, not {trials} TERMINATED")
    tune_params = [json.dumps(t["params"], sort_keys=True) for t in summary["trials"]]
    if len(set(tune_params)) != len(tune_params):
        failures.append("Tune ran a config twice")
    if set(found) != set(calm):
        failures.append(f"configs differ from the calm run's: {len(set(found) ^ set(calm))}")
    mismatched = []
    for key, entry in found.items():
        digests = {result_digest(r) for r in entry["results"]}
        calm_digest = {result_digest(r) for r in calm.get(key, {"results": []})["results"]}
        if digests != calm_digest:
            mismatched.append(key)
        for result in entry["results"]:
            per_seed = result["per_seed"]
            if any(len(r) != episodes for r in per_seed["returns"]) or [
                len(s) for s in per_seed["episode_steps"]
            ] != [len(r) for r in per_seed["returns"]]:
                failures.append(f"{key}: an episode log is not whole")
    if mismatched:
        failures.append(f"{len(mismatched)} results differ from the calm run's")

    with tempfile.TemporaryDirectory() as tmp:
        local = Path(tmp) / "optuna.journal"
        journal = exp / "optuna.journal"
        local.write_bytes(journal.read_bytes())
        backend = optuna.storages.journal.JournalFileBackend(str(local))
        study = optuna.load_study(
            study_name="chaos.scenario-0", storage=optuna.storages.JournalStorage(backend)
        )
        study_trials = study.trials
    states = Counter(t.state.name for t in study_trials)
    if states != Counter({"COMPLETE": trials}):
        failures.append(f"Optuna's trials: {dict(states)}, not {trials} COMPLETE")
    optuna_params = sorted(json.dumps(t.params, sort_keys=True) for t in study_trials)
    if optuna_params != sorted(tune_params):
        failures.append("Optuna's configs are not Tune's")
    stored = (exp / "optuna.journal").read_bytes()
    if isinstance(exp, StorePath) and search.journal_file(exp).read_bytes() != stored:
        failures.append("the store's journal differs from the local one")
    chaos.stop()
    left = [pid for cluster in chaos.clusters for pid in cluster.processes()]
    if left:
        failures.append(f"{len(left)} Ray processes left: {left[:10]}")
    return {
        "trials": trials,
        "configs_equal": set(found) == set(calm),
        "results_equal": not mismatched,
        "tune_statuses": dict(statuses),
        "optuna_states": dict(states),
        "failures": failures,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--storage", choices=("local", "s3"), default="local")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--every", type=float, nargs=2, default=(20.0, 30.0))
    parser.add_argument("--min-each", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-kills", type=int, help="stop the monkey after this many")
    parser.add_argument(
        "--at-points",
        action="store_true",
        help="kill while a worker is held at a failpoint, not every --every seconds",
    )
    parser.add_argument(
        "--racing-search",
        action="store_true",
        help="a racing search (search.race) instead of a Tune search",
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    every = (args.every[0], args.every[1])
    result = chaos_run(
        args.storage,
        args.trials,
        args.episodes,
        every,
        args.min_each,
        args.seed,
        args.max_kills,
        args.at_points,
        args.racing_search,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "chaos.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "kill_log"}, indent=2))
    return 1 if result["failures"] else 0


def chaos_run(
    storage: str,
    trials: int,
    episodes: int,
    every: tuple[float, float],
    min_each: int,
    seed: int,
    max_kills: int | None = None,
    at_points: bool = False,
    racing_search: bool = False,
) -> dict[str, Any]:
    """One calm run and one chaos run of the same sweep; the findings as data.

    ``max_kills``: the monkey stops after that many (None: it goes on to the end).
    ``at_points``: see :func:`run_chaos`. ``racing_search``: the sweep is a racing
    search (``trials`` configs at most)."""
    from tests.test_store import BUCKET, S3Server

    with tempfile.TemporaryDirectory(prefix="aesweep-chaos-") as tmp:
        root = Path(tmp)
        s3 = None
        env: dict[str, str] = {}
        saved_env = dict(os.environ)
        try:
            if storage == "s3":
                s3 = S3Server(root)
                s3.client().create_bucket(Bucket=BUCKET)
                env = dict(s3.env)
                os.environ.update(env)  # this process reads the store too
            urls = {
                run: f"s3://{BUCKET}/{run}" if s3 else str(root / run / "res")
                for run in ("calm", "chaos")
            }
            for run in urls:
                (root / run).mkdir()
                (root / run / "space.yaml").write_text(
                    SPEC.format(
                        trials=trials, episodes=episodes, race=RACE if racing_search else ""
                    )
                )
            calm_s, calm = run_calm(root / "calm", urls["calm"], env, racing_search)
            print(f"chaos: the calm run took {calm_s:.0f} s", flush=True)
            chaos, chaos_s = run_chaos(
                root / "chaos",
                urls["chaos"],
                env,
                every,
                min_each,
                seed,
                s3.proc if s3 else None,
                max_kills,
                at_points,
            )
            findings = (
                check_racing_search(chaos, calm, urls["chaos"], episodes)
                if racing_search
                else check(chaos, calm, urls["chaos"], trials, episodes)
            )
            logs = sorted((root / "chaos").glob("driver-*.log"))
            retried = [
                line
                for log in logs
                for line in log.read_text(errors="replace").splitlines()
                if "retried from their checkpoints" in line or "aesweep: the store" in line
            ]
        finally:
            if s3 is not None:
                s3.stop()
            os.environ.clear()
            os.environ.update(saved_env)
    return {
        "storage": storage,
        **findings,
        "kills": dict(Counter(k["kind"] for k in chaos.kills)),
        "kills_total": len(chaos.kills),
        "calm_wall_s": round(calm_s, 1),
        "chaos_wall_s": round(chaos_s, 1),
        "overhead": round(chaos_s / calm_s, 2),
        "drivers": chaos.drivers,
        "anomalies": chaos.anomalies,
        "driver_lines": retried[-40:],
        "kill_log": chaos.kills,
        "settings": {
            "trials": trials,
            "episodes": episodes,
            "every_s": list(every),
            "min_each": min_each,
            "max_kills": max_kills,
            "at_points": at_points,
            "racing_search": racing_search,
            "seed": seed,
        },
    }


if __name__ == "__main__":
    raise SystemExit(main())
