"""The Ray Tune trainable: a plain function that runs one trial and reports dicts.

One of the two modules that import Ray (with ``sweep.py``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray import tune

from aesweep.config import TrialConfig
from aesweep.dqn import DivergenceError, Progress
from aesweep.jsonio import json_safe
from aesweep.metrics import iqm, moving_average, seed_metrics
from aesweep.pipeline import compare, run_arm

RESULT_FILE = "result.json"
DIVERGED_FILE = "diverged.txt"
STATE_FILE = "state.pt"


def running_metrics(progress: Progress, config: TrialConfig, episodes: int) -> dict[str, Any]:
    """Metrics over the first ``episodes`` episodes of every agent, for schedulers.

    ``episodes_to_threshold`` is censored at the *full* budget (and steps at the most a
    full budget could take), so a trial stopped now never looks better to the searcher
    than it would at the end of its budget.
    """
    m = config.metrics
    budget = config.budget.episodes
    max_steps = config.budget.max_env_steps or budget * _max_episode_steps(config)
    per_seed = []
    moving = []
    for returns in progress.returns:
        head = returns[:episodes]
        per_seed.append(seed_metrics(head, [1] * len(head), [], m.threshold, m.window, budget))
        avg = moving_average(head, min(m.window, len(head)))
        moving.append(float(avg[-1]))
    e2t = [s.episodes_to_threshold for s in per_seed]
    return {
        "episodes": episodes,
        "env_steps": progress.env_steps,
        "moving_avg": float(np.mean(moving)),
        "auc": float(np.mean([s.auc for s in per_seed])),
        "episodes_to_threshold": iqm(e2t),
        "per_seed_episodes_to_threshold": e2t,
        "steps_to_threshold": float(max_steps),  # unknown until the end: the worst case
        "reached": float(np.mean([s.reached for s in per_seed])),
        "finished_budget": False,
    }


def _max_episode_steps(config: TrialConfig) -> int:
    import gymnasium as gym

    spec = gym.spec(config.scenario.env_id)
    return spec.max_episode_steps or 1000


def final_metrics(result: dict[str, Any], baseline: dict[str, Any] | None) -> dict[str, Any]:
    """The flat dict a finished trial reports: IQM across seeds of every metric, and more."""
    config = result["config"]
    out: dict[str, Any] = {
        "episodes": config["budget"]["episodes"],
        "env_steps": result["timing"]["env_steps"],
        "finished_budget": True,
    }
    for name, stats in result["aggregate"].items():
        out[name] = stats["iqm"]
        out[f"{name}_mean"] = stats["mean"]
    returns = result["per_seed"]["returns"]
    window = config["metrics"]["window"]
    out["moving_avg"] = float(
        np.mean([moving_average(r, min(window, len(r)))[-1] for r in returns])
    )
    out["per_seed_episodes_to_threshold"] = result["per_seed"]["episodes_to_threshold"]
    out["ae_wall_s"] = result["timing"]["ae_wall_s"]
    out["trial_wall_s"] = result["timing"]["wall_s"]
    out["agent_steps_per_s"] = result["timing"]["agent_steps_per_s"]
    if baseline is not None:
        gain = compare(result, baseline, config["seed"])
        out["gain"] = gain["aggregate"]["iqm"]
        out["probability_of_improvement"] = gain["probability_of_improvement"][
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
) -> None:
    """Run the trial ``base_trial`` with ``params`` (dotted paths) applied; report to Tune.

    Every ``checkpoint_every`` episodes the whole training state goes to Tune as a
    checkpoint; a restarted trial (its worker died) continues from the latest one.
    """
    torch.set_num_threads(threads)
    flat = _flatten(params)
    config = TrialConfig.from_dict(base_trial).with_overrides(flat)
    budget = config.budget.episodes
    context = ray.get_runtime_context()
    identity = {"node_id": context.get_node_id(), "pid": os.getpid()}
    next_report = report_every

    def progress(p: Progress) -> None:
        nonlocal next_report
        done = min(p.episodes)
        if done >= next_report and done < budget:
            next_report = done - done % report_every + report_every
            if not (checkpoint_every and done % checkpoint_every == 0):  # that one reports
                tune.report({**running_metrics(p, config, done), **identity})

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
        tune.report({**final_metrics(finished, baseline), **trial_files.identity()})
        return

    resume = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as folder:
            state_file = Path(folder) / STATE_FILE
            if state_file.exists():
                resume = torch.load(state_file, weights_only=True)
                next_report = min(len(r) for r in resume["returns"]) + report_every

    def save(state: dict[str, Any], p: Progress) -> None:
        done = min(p.episodes)
        with tempfile.TemporaryDirectory() as tmp:
            torch.save(state, os.path.join(tmp, STATE_FILE))
            metrics = {**running_metrics(p, config, done), **identity}
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    try:
        result = run_arm(config, progress, checkpoint_every, save, resume)
    except DivergenceError as err:
        trial_files.write(DIVERGED_FILE, str(err))
        raise
    metrics = {**final_metrics(result, baseline), **identity}
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.path.join(tmp, RESULT_FILE), "w") as f:
            json.dump(json_safe(result), f)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))


class _TrialStorage:
    """This trial's folder in the experiment storage (local, NFS or s3://, via pyarrow)."""

    def __init__(self) -> None:
        storage = tune.get_context().get_storage()
        self.fs = storage.storage_filesystem
        self.root = storage.trial_fs_path

    def _path(self, name: str) -> str:
        return f"{self.root}/{name}"

    def read(self, name: str) -> str | None:
        import pyarrow.fs

        if self.fs.get_file_info(self._path(name)).type != pyarrow.fs.FileType.File:
            return None
        with self.fs.open_input_stream(self._path(name)) as f:
            return f.read().decode()

    def write(self, name: str, text: str) -> None:
        with self.fs.open_output_stream(self._path(name)) as f:
            f.write(text.encode())

    def final_result(self) -> dict[str, Any] | None:
        import pyarrow.fs

        selector = pyarrow.fs.FileSelector(self.root, allow_not_found=True, recursive=True)
        names = sorted(
            info.path[len(self.root) + 1 :]
            for info in self.fs.get_file_info(selector)
            if info.path.endswith(f"/{RESULT_FILE}") and "/checkpoint_" in info.path
        )
        text = self.read(names[-1]) if names else None
        return json.loads(text) if text else None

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


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Tune may hand dotted keys back nested; flatten to dotted paths."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{path}."))
        else:
            out[path] = value
    return out


@ray.remote
def baseline_task(trial: dict[str, Any], threads: int = 1) -> dict[str, Any]:
    """The paired baseline of a scenario, as Ray work beside the trials."""
    torch.set_num_threads(threads)
    config = TrialConfig.from_dict({**trial, "arm": "baseline"})
    result = run_arm(config)
    result["node_id"] = ray.get_runtime_context().get_node_id()
    return json_safe(result)
