"""Reading a sweep's folder: trials, their status and metrics, the best, baselines.

No Ray here, so `aesweep status`, `export` and `report` work without it, during a run
and after it. The folder layout is described in ``aesweep/sweep.py``.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import aesweep
from aesweep.config import TrialConfig
from aesweep.jsonio import write_json_atomic
from aesweep.metrics import METRIC_NAMES, aggregate, gains, probability_of_improvement
from aesweep.seeding import stream
from aesweep.space import SweepSpec, sweep_spec_from_dict
from aesweep.yamlio import load_yaml_mapping

RESULT_FILE = "result.json"  # a finished trial's full result, in its final checkpoint


class SweepError(RuntimeError):
    """A sweep could not run or finish (a short reason for the user)."""


class SweepInterrupted(SweepError):
    """The sweep stopped before every trial finished (Ctrl-C); `aesweep resume` continues."""


SPEC_FILE = "spec.yaml"
JOURNAL_FILE = "optuna.journal"
SUMMARY_FILE = "summary.json"
BEST_FILE = "best.yaml"


def baseline_key(trial: TrialConfig) -> str:
    """What a baseline depends on: scenario, DQN, budget, metrics, seeds, package version."""
    data = trial.to_dict()
    key = {
        "scenario": data["scenario"],
        "dqn": data["dqn"],
        "budget": data["budget"],
        "metrics": data["metrics"],
        "seeds": trial.seed_list,
        "version": aesweep.__version__,
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    return digest[:20]


@dataclass(frozen=True)
class BaselineCache:
    folder: Path

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        path = self.path(key)
        if not path.exists():
            return None
        return json.loads(path.read_text())

    def put(self, key: str, result: dict[str, Any]) -> None:
        write_json_atomic(self.path(key), result)


def scenario_folder(exp_dir: Path, index: int) -> Path:
    return exp_dir / f"scenario-{index}"


def load_experiment_spec(exp_dir: Path) -> SweepSpec:
    from aesweep.config import ConfigError

    path = exp_dir / SPEC_FILE
    if not path.exists():
        raise ConfigError("", f"{exp_dir}: not a sweep folder (no {SPEC_FILE})")
    data = load_yaml_mapping(path, error=ConfigError)
    return sweep_spec_from_dict(data, exp_dir.name)


# ---------------------------------------------------------------------------
# Reading results (works during and after a run)


def _trial_rows(exp_dir: Path, index: int) -> list[dict[str, Any]]:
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


def _trial_states(exp_dir: Path, index: int) -> dict[str, dict[str, Any]]:
    """trial_id -> {status, error} from Tune's experiment state file."""
    scenario_dir = scenario_folder(exp_dir, index)
    states: dict[str, dict[str, Any]] = {}
    candidates = sorted(scenario_dir.glob("experiment_state-*.json"))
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


def scenario_finished(spec: SweepSpec, exp_dir: Path, index: int) -> bool:
    rows = _trial_rows(exp_dir, index)
    states = _trial_states(exp_dir, index)
    done = [
        r for r in rows if states.get(r["trial_id"], {}).get("status") in ("TERMINATED", "ERROR")
    ]
    return len(done) >= spec.num_samples


def _error_reason(trial_dir: Path) -> str | None:
    """The last line of Tune's error.txt: the exception and its message."""
    diverged = trial_dir / "diverged.txt"
    if diverged.exists():
        return f"DivergenceError: {diverged.read_text().strip()}"
    error_file = trial_dir / "error.txt"
    if not error_file.exists():
        return None
    lines = [line for line in error_file.read_text().splitlines() if line.strip()]
    return lines[-1][:500] if lines else None


def summarize(exp_dir: Path) -> dict[str, Any]:
    """Every trial with its config, status, final metrics and gain; the best; baselines."""
    spec = load_experiment_spec(exp_dir)
    cache = BaselineCache(exp_dir.parent / "baselines")
    trials: list[dict[str, Any]] = []
    baselines = []
    for index, sigma in enumerate(spec.scenarios):
        base = spec.scenario_trial(sigma)
        baseline = None
        if spec.baseline:
            key = baseline_key(base)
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
                "metrics": {k: last.get(k) for k in _REPORTED if k in last},
                "node_id": last.get("node_id"),
                "pid": last.get("pid"),
                "error": _error_reason(row["trial_dir"]) if status == "ERROR" else None,
            }
            # An early-stopped trial's last report censors unfinished seeds at the budget.
            per_seed = last.get("per_seed_episodes_to_threshold")
            if baseline is not None and per_seed is not None:
                base_e2t = baseline["per_seed"]["episodes_to_threshold"]
                seed_gains = gains(base_e2t, per_seed)
                entry["gain"] = {
                    "per_seed": seed_gains,
                    **aggregate(seed_gains, stream(spec.trial.seed, "bootstrap")),
                    "probability_of_improvement": probability_of_improvement(
                        per_seed, base_e2t, lower_is_better=True
                    ),
                }
            trials.append(entry)
    best = _best_trial(spec, trials)
    return {
        "name": spec.name,
        "version": aesweep.__version__,
        "objective": [{"metric": o.metric, "mode": o.mode} for o in spec.objectives],
        "num_trials": len(trials),
        "status_counts": _counts(t["status"] for t in trials),
        "trials": trials,
        "best": best,
        "baselines": baselines,
    }


_REPORTED = (
    *METRIC_NAMES,
    "moving_avg",
    "gain",
    "probability_of_improvement",
    "env_steps",
)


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


def objective_value(spec: SweepSpec, trial: dict[str, Any]) -> float | None:
    """The first objective of a trial, from its metrics or its gain."""
    metric = spec.objectives[0].metric
    if metric == "gain":
        return (trial.get("gain") or {}).get("iqm")
    if metric == "probability_of_improvement":
        return (trial.get("gain") or {}).get("probability_of_improvement")
    value = trial["metrics"].get(metric)
    return None if value is None else float(value)


def ranked_trials(spec: SweepSpec, trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Trials that ran to the end of their budget (or were stopped early), best first."""
    sign = 1.0 if spec.objectives[0].mode == "min" else -1.0
    scored = [
        (sign * v, i, t)
        for i, t in enumerate(trials)
        if t["status"] == "TERMINATED"
        and (v := objective_value(spec, t)) is not None
        and np.isfinite(v)
    ]
    return [t for _, _, t in sorted(scored, key=lambda s: (s[0], s[1]))]


def _best_trial(spec: SweepSpec, trials: list[dict[str, Any]]) -> dict[str, Any] | None:
    ranked = ranked_trials(spec, trials)
    return ranked[0] if ranked else None
