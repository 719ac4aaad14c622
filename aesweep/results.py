"""Reading a sweep's folder: trials, their status and metrics, the best, baselines.

No Ray here, so `aesweep status`, `export` and `report` work without it, during a run
and after it. The folder layout is described in ``aesweep/sweep.py``.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

import aesweep
from aesweep.config import TrialConfig
from aesweep.jsonio import write_json_atomic
from aesweep.metrics import (
    DIRECTIONS,
    METRIC_NAMES,
    ArmSeeds,
    Comparison,
    censoring,
    compare_arms,
    format_gain,
    format_number,
)
from aesweep.space import SweepSpec, sweep_spec_from_dict
from aesweep.store import AnyPath, location
from aesweep.yamlio import load_yaml_mapping

RESULT_FILE = "result.json"  # a finished trial's full result, in its final checkpoint
# The Tune trial that runs a scenario's paired baseline has this parameter (and no other).
BASELINE_PARAM = "__baseline__"


class SweepError(RuntimeError):
    """A sweep could not run or finish (a short reason for the user)."""


class SweepInterrupted(SweepError):
    """The sweep stopped before every trial finished (Ctrl-C); `aesweep resume` continues."""


SPEC_FILE = "spec.yaml"
JOURNAL_FILE = "optuna.journal"
SUMMARY_FILE = "summary.json"
BEST_FILE = "best.yaml"


def baseline_key(trial: TrialConfig, code: dict[str, object] | None = None) -> str:
    """What a baseline depends on: scenario, DQN, budget, metrics, seeds, and the code.

    ``code`` (default :func:`aesweep.fingerprint.baseline_fingerprint`): the source of
    every module the baseline's result depends on, the torch, numpy, scipy, gymnasium
    and Box2D versions (and EnvPool's for that backend) and the CPU capability torch's
    kernels run with, so a changed DQN or instruction set never reuses a stale baseline.
    """
    from aesweep.fingerprint import baseline_fingerprint

    data = trial.to_dict()
    key = {
        "scenario": data["scenario"],
        "dqn": data["dqn"],
        "budget": data["budget"],
        "metrics": data["metrics"],
        "seeds": trial.seed_list,
        "version": aesweep.__version__,
        "code": code if code is not None else baseline_fingerprint(backend=trial.scenario.backend),
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    return digest[:20]


@dataclass(frozen=True)
class BaselineCache:
    """Finished baselines by key, as KEY.json in a folder beside the sweeps (or a store)."""

    folder: AnyPath

    @staticmethod
    def at(folder: str) -> BaselineCache:
        """The cache at a location given as text (how a trial worker receives it)."""
        return BaselineCache(location(folder, "baseline cache"))

    def path(self, key: str) -> AnyPath:
        return self.folder / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        path = self.path(key)
        if not path.exists():
            return None
        return json.loads(path.read_text())

    def put(self, key: str, result: dict[str, Any]) -> None:
        write_json_atomic(self.path(key), result)


def scenario_baseline_key(exp_dir: AnyPath, spec: SweepSpec, index: int) -> str:
    """The baseline key a sweep's scenario recorded when it started (else today's).

    Recorded, because the key holds a fingerprint of the code: after an edit, an old
    sweep must still be read against the baseline it ran beside.
    """
    meta_file = exp_dir / f"scenario-{index}.baseline.json"
    if meta_file.exists():
        return str(json.loads(meta_file.read_text())["key"])
    return baseline_key(spec.scenario_trial(spec.scenarios[index]))


def scenario_folder(exp_dir: AnyPath, index: int) -> AnyPath:
    return exp_dir / f"scenario-{index}"


def load_experiment_spec(exp_dir: AnyPath) -> SweepSpec:
    from aesweep.config import ConfigError

    path = exp_dir / SPEC_FILE
    if not exp_dir.exists():
        raise ConfigError("", f"{exp_dir}: no such folder")
    if not path.exists():
        raise ConfigError("", f"{exp_dir}: not a sweep folder (no {SPEC_FILE})")
    data = load_yaml_mapping(path, error=ConfigError)
    return sweep_spec_from_dict(data, exp_dir.name)


# ---------------------------------------------------------------------------
# Reading results (works during and after a run)


def _trial_rows(exp_dir: AnyPath, index: int) -> list[dict[str, Any]]:
    """Tune's view of a scenario's trials, from the experiment folder."""
    scenario_dir = scenario_folder(exp_dir, index)
    if not scenario_dir.exists():
        return []
    rows = []
    for trial_dir in sorted(p for p in scenario_dir.iterdir() if p.is_dir()):
        params_file = trial_dir / "params.json"
        if not params_file.exists():
            continue
        params = json.loads(params_file.read_text())
        if params.get(BASELINE_PARAM):
            continue  # the baseline's own trial: in the cache and the baselines section
        reports = []
        result_file = trial_dir / "result.json"
        if result_file.exists():
            for line in result_file.read_text().splitlines():
                if line.strip():
                    try:
                        reports.append(json.loads(line))
                    except json.JSONDecodeError:
                        break  # a line being written
        last = reports[-1] if reports else {}
        rows.append(
            {
                "trial_dir": trial_dir,
                "trial_id": last.get("trial_id") or _id_from_dir(trial_dir.name),
                "params": params,
                "last": last,
                "reports": len(reports),
            }
        )
    return rows


def _id_from_dir(name: str) -> str:
    """Tune names trial folders ``<trainable>_<trial_id>_<n>_<params>_<date>``."""
    match = re.match(r"^train_trial_([0-9a-f]+)_", name)
    return match.group(1) if match else name


def _trial_states(exp_dir: AnyPath, index: int) -> dict[str, dict[str, Any]]:
    """trial_id -> {status, error} from Tune's experiment state file."""
    scenario_dir = scenario_folder(exp_dir, index)
    states: dict[str, dict[str, Any]] = {}
    candidates: list[AnyPath] = sorted(scenario_dir.glob("experiment_state-*.json"), key=str)
    if not candidates:
        return states
    data = json.loads(candidates[-1].read_text())
    for entry in data.get("trial_data", []):
        # Each entry: [trial metadata JSON (id, status, ...), runtime JSON (errors, ...)].
        try:
            meta = json.loads(entry[0])
            runtime = json.loads(entry[1]) if len(entry) > 1 else {}
        except (json.JSONDecodeError, TypeError, IndexError):
            continue
        trial_id = meta.get("trial_id")
        if trial_id:
            states[trial_id] = {
                "status": meta.get("status"),
                "error": runtime.get("error_filename"),
            }
    return states


def scenario_finished(spec: SweepSpec, exp_dir: AnyPath, index: int) -> bool:
    rows = _trial_rows(exp_dir, index)
    states = _trial_states(exp_dir, index)
    done = [
        r for r in rows if states.get(r["trial_id"], {}).get("status") in ("TERMINATED", "ERROR")
    ]
    return len(done) >= spec.num_samples


def _error_reason(trial_dir: AnyPath) -> str | None:
    """The last line of Tune's error.txt: the exception and its message."""
    diverged = trial_dir / "diverged.txt"
    if diverged.exists():
        return f"DivergenceError: {diverged.read_text().strip()}"
    error_file = trial_dir / "error.txt"
    if not error_file.exists():
        return None
    lines = [line for line in error_file.read_text().splitlines() if line.strip()]
    return lines[-1][:500] if lines else None


def summarize(exp_dir: AnyPath) -> dict[str, Any]:
    """Every trial with its config, status, final metrics and gain; the best; baselines.

    A trial's ``gain`` is :func:`trial_gain`: its last report against the baseline.
    ``ranking`` states the order of :func:`ranked_trials`; ``planned_trials`` the
    sweep's size.
    """
    spec = load_experiment_spec(exp_dir)
    cache = BaselineCache(exp_dir.parent / "baselines")
    trials: list[dict[str, Any]] = []
    baselines = []
    for index, sigma in enumerate(spec.scenarios):
        base = spec.scenario_trial(sigma)
        baseline = None
        if spec.baseline:
            key = scenario_baseline_key(exp_dir, spec, index)
            baseline = cache.get(key)
            meta_file = exp_dir / f"scenario-{index}.baseline.json"
            meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
            baselines.append(
                {
                    "scenario": index,
                    "obs_noise_std": sigma,
                    "key": key,
                    "cache_hit": meta.get("cache_hit", False),
                    "available": baseline is not None,
                    "aggregate": baseline["aggregate"] if baseline else None,
                    "node_id": baseline.get("node_id") if baseline else None,
                }
            )
        states = _trial_states(exp_dir, index)
        for row in _trial_rows(exp_dir, index):
            last = row["last"]
            state = states.get(row["trial_id"], {})
            status = state.get("status") or "RUNNING"
            params = _flatten(row["params"])
            trial_config = base.with_overrides(params).to_dict()
            entry: dict[str, Any] = {
                "trial_id": row["trial_id"],
                "scenario": index,
                "obs_noise_std": sigma,
                "params": params,
                "trial_config": trial_config,
                "status": status,
                "finished_budget": bool(last.get("finished_budget")),
                "episodes": last.get("episodes"),
                "censoring": _censoring(trial_config),
                "metrics": {k: last.get(k) for k in _REPORTED if k in last},
                "node_id": last.get("node_id"),
                "pid": last.get("pid"),
                "duplicate_of": last.get("duplicate_of"),
                "error": _error_reason(row["trial_dir"]) if status == "ERROR" else None,
            }
            # An early-stopped trial's last report censors unfinished seeds at the budget.
            if baseline is not None and last.get("per_seed_episodes_to_threshold") is not None:
                episodes = trial_config["budget"]["episodes"]
                entry["gain"] = trial_gain(last, baseline, episodes, spec.trial.seed)
            trials.append(entry)
    best = _best_trial(spec, trials)
    return {
        "name": spec.name,
        "version": aesweep.__version__,
        "objective": [{"metric": o.metric, "mode": o.mode} for o in spec.objectives],
        "num_trials": len(trials),
        "planned_trials": spec.num_samples * len(spec.scenarios),
        "status_counts": _counts(t["status"] for t in trials),
        "ranking": ranking_text(spec),
        "trials": trials,
        "best": best,
        "baselines": baselines,
    }


_REPORTED = (
    *METRIC_NAMES,
    "moving_avg",
    "gain",
    "auc_delta",
    "probability_of_improvement",
    "env_steps",
)


def _censoring(trial_config: dict[str, Any]) -> dict[str, int] | None:
    """N and C of a trial (None for an env without a time limit and no step cap)."""
    try:
        return censoring(trial_config).to_dict()
    except ValueError:
        return None


def trial_gain(
    last: dict[str, Any], baseline: dict[str, Any], budget_episodes: int, seed: int
) -> dict[str, Any]:
    """A trial's last report paired with the baseline (:func:`aesweep.metrics.compare_arms`),
    as :func:`gain_summary` gives it.

    Each seed is complete when it ran all N episodes (``per_seed_episodes``; an older
    report without it: every seed iff ``finished_budget``). A running report's auc, early
    and final return cover its first episodes: the baseline's are taken over as many.
    """
    done = int(last.get("episodes") or budget_episodes)
    comparison = compare_arms(
        ArmSeeds.from_result(baseline, episodes=done),
        ArmSeeds.from_report(last, budget_episodes),
        budget_episodes,
        seed,
    )
    return gain_summary(comparison)


def gain_summary(comparison: Comparison) -> dict[str, Any]:
    """A trial's ``gain`` in the summary and report.md: the gain's dict (ratios, bounds,
    geometric mean, CI), with ``probability_of_improvement`` (episodes to threshold),
    ``auc_delta`` (None without per-seed auc) and per-seed ``complete`` of each arm."""
    data = comparison.to_dict()
    return {
        **data["gain"],
        "probability_of_improvement": data["probability_of_improvement"]["episodes_to_threshold"],
        "auc_delta": data["auc_delta"],
        "complete": data["complete"],
    }


def _flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _counts(values: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def metric_value(trial: dict[str, Any], metric: str) -> float | None:
    """One metric of a summary trial: from its gain for gain metrics, else its report."""
    gain = trial.get("gain") or {}
    if metric == "gain":
        value = gain.get("geometric_mean")
    elif metric == "probability_of_improvement":
        value = gain.get("probability_of_improvement")
    elif metric == "auc_delta":
        value = (gain.get("auc_delta") or {}).get("iqm")
    else:
        value = trial["metrics"].get(metric)
    if value is None or not np.isfinite(float(value)):
        return None
    return float(value)


def objective_value(spec: SweepSpec, trial: dict[str, Any]) -> float | None:
    """The first objective of a trial, from its metrics or its gain."""
    return metric_value(trial, spec.objectives[0].metric)


def ranking(spec: SweepSpec) -> list[tuple[str, str]]:
    """(metric, mode) in the order trials are ranked: the objective, then tie-breaks.

    The secondary metric is auc (max), or episodes_to_threshold (min) when the objective
    is auc; then final_return (max). The trial id is only the last, deterministic resort.
    """
    primary = spec.objectives[0]
    secondary = "episodes_to_threshold" if primary.metric == "auc" else "auc"
    keys: list[tuple[str, str]] = [(primary.metric, primary.mode)]
    keys += [(m, DIRECTIONS[m]) for m in (secondary, "final_return") if m != primary.metric]
    return keys


def ranking_text(spec: SweepSpec) -> list[str]:
    """:func:`ranking` as stated in summary.json: ``["auc desc", ..., "trial_id asc"]``."""
    order = {"min": "asc", "max": "desc"}
    return [f"{metric} {order[mode]}" for metric, mode in ranking(spec)] + ["trial_id asc"]


def ranked_trials(spec: SweepSpec, trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Terminated trials with an objective value, best first, ties broken by
    :func:`ranking` (a missing tie-break value ranks last)."""
    keys = ranking(spec)

    def sort_key(trial: dict[str, Any]) -> tuple[Any, ...]:
        parts: list[tuple[bool, float]] = []
        for metric, mode in keys:
            value = metric_value(trial, metric)
            sign = 1.0 if mode == "min" else -1.0
            parts.append((value is None, 0.0 if value is None else sign * value))
        return (*parts, str(trial["trial_id"]))

    done = [
        t for t in trials if t["status"] == "TERMINATED" and objective_value(spec, t) is not None
    ]
    return sorted(done, key=sort_key)


def _best_trial(spec: SweepSpec, trials: list[dict[str, Any]]) -> dict[str, Any] | None:
    ranked = ranked_trials(spec, trials)
    return ranked[0] if ranked else None


# ---------------------------------------------------------------------------
# Showing trials (status, the best line, report.md)

DONE_STATUSES = ("TERMINATED", "ERROR")


def progress_line(summary: dict[str, Any]) -> str:
    """``3 trials (2 terminated, 1 running); 2 of 4 planned done``."""
    counts = ", ".join(f"{n} {s.lower()}" for s, n in sorted(summary["status_counts"].items()))
    done = sum(summary["status_counts"].get(s, 0) for s in DONE_STATUSES)
    planned = summary.get("planned_trials")
    line = f"{summary['num_trials']} trials ({counts})"
    return line + (f"; {done} of {planned} planned done" if planned is not None else "")


def figure_mark(trial: dict[str, Any]) -> str:
    """How far a trial's figures go: "" at the end of its budget, else why not."""
    if trial.get("finished_budget"):
        return ""
    return {"TERMINATED": " (stopped)", "ERROR": " (failed)"}.get(trial["status"], " (running)")


def censored_above(trial: dict[str, Any], metric: str) -> float | None:
    """The level above which ``metric`` means "not reached": N or C, else None."""
    censor = trial.get("censoring") or {}
    key = {"episodes_to_threshold": "episodes", "steps_to_threshold": "step_ceiling"}.get(metric)
    return censor.get(key) if key else None


def format_metric(trial: dict[str, Any], metric: str, digits: int = 1) -> str:
    """A summary trial's metric for a table: "> N" when censored, a gain with its bound."""
    if metric == "gain":
        return format_gain(trial.get("gain"), ci=False)
    return format_number(metric_value(trial, metric), digits, censored_above(trial, metric))
