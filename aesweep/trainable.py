"""The Ray Tune trainable: a plain function that runs one trial and reports dicts.

One of the two modules that import Ray (with ``sweep.py``).
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray import tune

from aesweep import failpoints, lease
from aesweep.config import TrialConfig
from aesweep.confirm import FAILED_FILE
from aesweep.dqn import DivergenceError, Progress
from aesweep.fingerprint import (
    code_differences,
    code_fingerprint,
    cpu_capability,
    kernel_digests,
    result_key,
    same_code,
)
from aesweep.jsonio import json_safe
from aesweep.metrics import (
    ArmSeeds,
    censoring,
    compare_results,
    iqm,
    moving_average,
    seed_metrics,
)
from aesweep.pipeline import run_arm
from aesweep.results import BASELINE_PARAM, PHASE_FILE, BaselineCache, flatten_params
from aesweep.store import patiently, with_patience

RESULT_FILE = "result.json"
DIVERGED_FILE = "diverged.txt"
STATE_FILE = "state.pt"
KEY_FILE = "result_key.json"  # written when a trial finishes: its result's identity
CLAIM_FILE = "claim.json"  # written when a trial starts computing: its key, its worker
CLAIM_POLL_S = 1.0  # how often a trial waiting on a sibling computing its config looks


def running_metrics(progress: Progress, config: TrialConfig, episodes: int) -> dict[str, Any]:
    """Metrics over the first ``episodes`` episodes of every agent, for schedulers.

    Censored at the *full* budget (N + 1 episodes, C + 1 steps), exactly as the final
    metrics are, so a trial stopped now never looks better to the searcher than it would
    at the end of its budget. The ``per_seed_*`` fields (:class:`aesweep.metrics.ArmSeeds`)
    pair the trial with its baseline in the summary.
    """
    m = config.metrics
    censor = censoring(config)
    per_seed = []
    moving = []
    for returns, steps in zip(progress.returns, progress.episode_steps, strict=True):
        head = returns[:episodes]
        per_seed.append(seed_metrics(head, steps[:episodes], [], m.threshold, m.window, censor))
        avg = moving_average(head, min(m.window, len(head)))
        moving.append(float(avg[-1]))
    seeds = ArmSeeds(
        episodes=tuple(min(len(r), episodes) for r in progress.returns),
        episodes_to_threshold=tuple(s.episodes_to_threshold for s in per_seed),
        steps_to_threshold=tuple(s.steps_to_threshold for s in per_seed),
        auc=tuple(s.auc for s in per_seed),
        early_return=tuple(s.early_return for s in per_seed),
        final_return=tuple(s.final_return for s in per_seed),
    )
    return {
        "episodes": episodes,
        "env_steps": progress.env_steps,
        "moving_avg": float(np.mean(moving)),
        "auc": iqm([s.auc for s in per_seed]),  # IQM, as in the final report
        "episodes_to_threshold": iqm([s.episodes_to_threshold for s in per_seed]),
        **seeds.report_fields(),
        "steps_to_threshold": iqm([s.steps_to_threshold for s in per_seed]),
        "reached": float(np.mean([s.reached for s in per_seed])),
        "finished_budget": False,
    }


def final_metrics(result: dict[str, Any], baseline: dict[str, Any] | None) -> dict[str, Any]:
    """The flat dict a finished trial reports: IQM across seeds of every metric, the
    per-seed figures that pair it with its baseline, and with it, the comparison's."""
    config = result["config"]
    out: dict[str, Any] = {
        "episodes": config["budget"]["episodes"],
        "env_steps": result["timing"]["env_steps"],
        "finished_budget": True,
    }
    for name, stats in result["aggregate"].items():
        out[name] = stats["iqm"]
        out[f"{name}_mean"] = stats["mean"]
    out["reached"] = out["reached_mean"]  # the fraction of seeds, as while running
    returns = result["per_seed"]["returns"]
    window = config["metrics"]["window"]
    out["moving_avg"] = float(
        np.mean([moving_average(r, min(window, len(r)))[-1] for r in returns])
    )
    out.update(ArmSeeds.from_result(result).report_fields())
    out["ae_wall_s"] = result["timing"]["ae_wall_s"]
    out["trial_wall_s"] = result["timing"]["wall_s"]
    out["agent_steps_per_s"] = result["timing"]["agent_steps_per_s"]
    if baseline is not None:
        comparison = compare_results(result, baseline, config["seed"])
        out["gain"] = comparison.gain.geometric_mean
        out["auc_delta"] = comparison.auc_delta.iqm if comparison.auc_delta is not None else None
        out["probability_of_improvement"] = comparison.probability_of_improvement[
            "episodes_to_threshold"
        ]
    return out


def train_trial(
    params: dict[str, Any],
    base_trial: dict[str, Any],
    report_every: int,
    baseline: dict[str, Any] | None = None,
    threads: int = 1,
    checkpoint_every: int | None = None,
    baseline_cache: str | None = None,
    baseline_key: str | None = None,
    numerics_kernels: dict[str, str] | None = None,
) -> None:
    """Run the trial ``base_trial`` with ``params`` (dotted paths) applied; report to Tune.

    Every ``checkpoint_every`` episodes the whole training state goes to Tune as a
    checkpoint; a restarted trial (its worker died) continues from the latest one.
    ``params`` = ``{BASELINE_PARAM: True}`` runs the scenario's paired baseline instead,
    whose result goes to the baseline cache (``baseline_cache``/``baseline_key``.json);
    a trial that finishes after it reads it from there for its gain.
    """
    cache = BaselineCache.at(baseline_cache) if baseline_cache and baseline_key else None
    if params.get(BASELINE_PARAM):
        config = TrialConfig.from_dict({**base_trial, "arm": "baseline"})
        # The key holds the driver's numerics: a result from kernels that compute
        # otherwise must not go into the cache under it.
        here = kernel_digests()
        if numerics_kernels is not None and here != numerics_kernels:
            differ = [n for n in sorted(here) if here[n] != numerics_kernels.get(n)]
            raise RuntimeError(
                f"this worker ({os.uname().nodename}, CPU capability {cpu_capability()}) "
                f"computes the kernels {', '.join(differ)} otherwise than the driver: the "
                "baseline's cache key is the driver's; run the sweep on nodes whose kernels "
                "compute alike (ATEN_CPU_CAPABILITY alike on every node may make them so)"
            )
        result = run_reported(
            config, report_every, None, threads, checkpoint_every, scheduled=False
        )
        if cache is not None and baseline_key is not None and result is not None:
            cache.put(baseline_key, json_safe(result))
        return
    config = TrialConfig.from_dict(base_trial).with_overrides(flatten_params(params))

    def current_baseline() -> dict[str, Any] | None:
        if baseline is not None or cache is None or baseline_key is None:
            return baseline
        return cache.get(baseline_key)

    run_reported(config, report_every, current_baseline, threads, checkpoint_every)


def confirm_trial(
    params: dict[str, Any],
    runs: dict[str, dict[str, Any]],
    report_every: int,
    threads: int = 1,
    checkpoint_every: int | None = None,
    code: dict[str, Any] | None = None,
) -> None:
    """One run of a race's round (``params["run"]`` names it in ``runs``): a candidate
    or a paired baseline on the round's fresh seeds, reported and checkpointed like a
    sweep trial. A run that diverges ends as "failed" with its reason (FAILED_FILE in
    its final checkpoint), not as an error: it would only diverge again, and the race
    decides it "failed" and goes on."""
    config = TrialConfig.from_dict(runs[params["run"]])
    # A worker with other code, or kernels that compute otherwise than the race's, would
    # compute numbers the race cannot pool: refuse before computing anything.
    here = code_fingerprint(config.scenario.backend)
    if code is not None and not same_code(here, code):
        diffs = ", ".join(code_differences(code, here))
        raise RuntimeError(
            f"this worker ({os.uname().nodename}) differs from the race's code in {diffs} "
            f"(CPU capability here {here.get('cpu_capability')}, the race's "
            f"{code.get('cpu_capability')}): run the race on workers like its driver"
        )
    try:
        run_reported(config, report_every, None, threads, checkpoint_every)
    except DivergenceError as err:
        with tempfile.TemporaryDirectory() as tmp:
            with open(os.path.join(tmp, FAILED_FILE), "w") as f:
                json.dump({"reason": f"DivergenceError: {err}"}, f)
            tune.report({"failed": str(err)}, checkpoint=tune.Checkpoint.from_directory(tmp))


def run_reported(
    config: TrialConfig,
    report_every: int,
    baseline: Callable[[], dict[str, Any] | None] | None,
    threads: int,
    checkpoint_every: int | None,
    scheduled: bool = True,
) -> dict[str, Any] | None:
    """Train ``config`` inside a Tune trial: running reports, checkpoints, the final result.

    ``baseline()`` gives the paired baseline's result when it is known (read at the end).
    Returns the result. ``scheduled=False`` (the paired baseline) reports its episodes
    as ``baseline_episodes``: schedulers ignore results without their time attribute,
    so ASHA never stops the baseline.
    """

    def report(metrics: dict[str, Any], checkpoint: Any = None) -> None:
        if not scheduled:
            metrics = {
                ("baseline_episodes" if k == "episodes" else k): v for k, v in metrics.items()
            }
        tune.report(metrics, checkpoint=checkpoint)

    torch.set_num_threads(threads)
    budget = config.budget.episodes

    def known_baseline() -> dict[str, Any] | None:
        return baseline() if baseline is not None else None

    context = ray.get_runtime_context()
    identity = {"node_id": context.get_node_id(), "pid": os.getpid()}
    next_report = report_every

    def progress(p: Progress) -> None:
        nonlocal next_report
        done = min(p.episodes)
        if done >= next_report and done < budget:
            next_report = done - done % report_every + report_every
            if not (checkpoint_every and done % checkpoint_every == 0):  # that one reports
                report({**running_metrics(p, config, done), **identity})

    trial_files = _TrialStorage()
    # A diverged trial fails for good: Tune's retries are for crashed workers, and a
    # deterministic divergence would only diverge again.
    diverged = trial_files.read(DIVERGED_FILE)
    if diverged is not None:
        raise DivergenceError(diverged.strip())
    # A trial that finished before a driver crash may be handed back by a stale
    # experiment state: report its final result again rather than run it twice.
    finished = trial_files.final_result()
    if finished is not None:
        report({**final_metrics(finished, known_baseline()), **trial_files.identity()})
        return finished
    # Runs are deterministic: a suggestion the searcher repeats costs nothing. One that
    # a sibling is computing right now (its claim earlier than ours) is waited for.
    key = result_key(config.to_dict())
    mine = trial_files.claim(key)
    while (duplicate := trial_files.finished_sibling(key)) is None:
        if trial_files.earlier_claim(key, mine) is None:
            break
        time.sleep(CLAIM_POLL_S)  # a state it waits for: the sibling ends, or dies
    if duplicate is not None:
        trial_files.end_claim(mine)
        original, result = duplicate
        _report_final(
            report,
            result,
            {**final_metrics(result, known_baseline()), **identity, "duplicate_of": original},
        )
        return result

    resume = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        # Pickled on the driver: its filesystem lost the retry strategy on the way.
        checkpoint.filesystem = with_patience(checkpoint.filesystem)

        def load_state() -> dict[str, Any] | None:
            with checkpoint.as_directory() as folder:
                state_file = Path(folder) / STATE_FILE
                return torch.load(state_file, weights_only=True) if state_file.exists() else None

        resume = patiently("the trial's checkpoint", load_state)
        if resume is not None:
            next_report = min(len(r) for r in resume["returns"]) + report_every

    def save(state: dict[str, Any], p: Progress) -> None:
        done = min(p.episodes)
        with tempfile.TemporaryDirectory() as tmp:
            torch.save(state, os.path.join(tmp, STATE_FILE))
            metrics = {**running_metrics(p, config, done), **identity}
            report(metrics, tune.Checkpoint.from_directory(tmp))
        failpoints.hit("after-checkpoint", episodes=done)

    def on_phase(name: str) -> None:  # for `aesweep status`: what the trial is doing now
        trial_files.write(PHASE_FILE, json.dumps({"phase": name, "at": time.time(), **identity}))

    try:
        result = run_arm(config, progress, checkpoint_every, save, resume, on_phase)
    except DivergenceError as err:
        trial_files.write(DIVERGED_FILE, str(err))
        raise
    finally:  # however it ends (a scheduler's stop too): its worker may run another trial
        trial_files.end_claim(mine)
    trial_files.write(
        KEY_FILE, json.dumps({"key": key, "trial_id": tune.get_context().get_trial_id()})
    )
    _report_final(report, result, {**final_metrics(result, known_baseline()), **identity})
    return result


def _report_final(
    report: Callable[..., None], result: dict[str, Any], metrics: dict[str, Any]
) -> None:
    """The last report: the metrics, and the full result in the final checkpoint."""
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.path.join(tmp, RESULT_FILE), "w") as f:
            json.dump(json_safe(result), f)
        report(metrics, tune.Checkpoint.from_directory(tmp))


class _TrialStorage:
    """This trial's folder in the experiment storage (local, NFS or s3://, via pyarrow)."""

    def __init__(self) -> None:
        storage = tune.get_context().get_storage()
        # Tune's filesystem reached this worker pickled, without its retry strategy:
        # give Tune's own copy (checkpoint uploads) and ours the patience again.
        storage.storage_filesystem = with_patience(storage.storage_filesystem)
        self.fs = storage.storage_filesystem
        self.root = storage.trial_fs_path

    def _path(self, name: str) -> str:
        return f"{self.root}/{name}"

    def _patiently(self, call: Callable[[], Any]) -> Any:
        return patiently(f"the trial's storage ({self.fs.type_name})", call)

    def read(self, name: str) -> str | None:
        import pyarrow.fs

        def read() -> str | None:
            if self.fs.get_file_info(self._path(name)).type != pyarrow.fs.FileType.File:
                return None
            with self.fs.open_input_stream(self._path(name)) as f:
                return str(f.read().decode())

        result: str | None = self._patiently(read)
        return result

    def write(self, name: str, text: str) -> None:
        def write() -> None:
            with self.fs.open_output_stream(self._path(name)) as f:
                f.write(text.encode())

        self._patiently(write)

    def final_result(self) -> dict[str, Any] | None:
        import pyarrow.fs

        selector = pyarrow.fs.FileSelector(self.root, allow_not_found=True, recursive=True)
        names = sorted(
            info.path[len(self.root) + 1 :]
            for info in self._patiently(lambda: self.fs.get_file_info(selector))
            if info.path.endswith(f"/{RESULT_FILE}") and "/checkpoint_" in info.path
        )
        text = self.read(names[-1]) if names else None
        try:  # (its copy cut short by a kill: not finished, it runs on from a checkpoint)
            return json.loads(text) if text else None
        except ValueError:
            return None

    def finished_sibling(self, key: str) -> tuple[str, dict[str, Any]] | None:
        """(trial id, final result) of a finished trial of this experiment with ``key``."""
        import pyarrow.fs

        parent = self.root.rsplit("/", 1)[0]
        selector = pyarrow.fs.FileSelector(parent, allow_not_found=True)
        for info in self._patiently(lambda: self.fs.get_file_info(selector)):
            if info.type != pyarrow.fs.FileType.Directory or info.path == self.root:
                continue
            sibling = _TrialStorage.at(self.fs, info.path)
            text = sibling.read(KEY_FILE)
            if not text:
                continue
            mark = json.loads(text)
            if mark.get("key") == key and (result := sibling.final_result()) is not None:
                return str(mark.get("trial_id")), result
        return None

    def claim(self, key: str) -> dict[str, Any]:
        """Say this trial computes ``key``, and on which worker; a trial retried keeps
        its first claim's time, so the order of claims never changes."""
        pid = os.getpid()
        old = self.read(CLAIM_FILE)
        since = json.loads(old)["since"] if old else time.time()  # (an ended one: again)
        claim = {
            "key": key,
            "trial_id": tune.get_context().get_trial_id(),
            "since": since,
            "host": socket.gethostname(),
            "pid": pid,
            "start": lease.process_start(pid),
        }
        self.write(CLAIM_FILE, json.dumps(claim))
        return claim

    def end_claim(self, claim: dict[str, Any]) -> None:
        """This trial no longer computes its key: a sibling must not wait for it (Ray
        may hand its worker process, alive, to another trial)."""
        self.write(CLAIM_FILE, json.dumps({**claim, "ended": True}))

    def earlier_claim(self, key: str, mine: dict[str, Any]) -> dict[str, Any] | None:
        """A sibling computing ``key`` that claimed it before this trial and still runs
        on this host; None if there is none. (One on another host cannot be seen alive:
        it is not waited for, and the config is computed twice, to the same numbers.)"""
        import pyarrow.fs

        parent = self.root.rsplit("/", 1)[0]
        selector = pyarrow.fs.FileSelector(parent, allow_not_found=True)
        for info in self._patiently(lambda: self.fs.get_file_info(selector)):
            if info.type != pyarrow.fs.FileType.Directory or info.path == self.root:
                continue
            text = _TrialStorage.at(self.fs, info.path).read(CLAIM_FILE)
            other = json.loads(text) if text else None
            if not other or other["key"] != key or other.get("ended"):
                continue
            if (other["since"], other["trial_id"]) >= (mine["since"], mine["trial_id"]):
                continue
            if lease.process_alive(other["host"], other["pid"], other["start"]):
                return dict(other)
        return None

    @staticmethod
    def at(fs: Any, root: str) -> _TrialStorage:
        storage = object.__new__(_TrialStorage)
        storage.fs, storage.root = fs, root
        return storage

    def identity(self) -> dict[str, Any]:
        """node_id and pid of the worker that reported last (from Tune's result.json)."""
        text = self.read("result.json") or ""
        for line in reversed(text.splitlines()):
            try:
                last = json.loads(line)
            except json.JSONDecodeError:
                continue
            return {"node_id": last.get("node_id"), "pid": last.get("pid")}
        return {}
