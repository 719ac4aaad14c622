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
from aesweep import lease, tunefiles
from aesweep.config import ConfigError, TrialConfig
from aesweep.fingerprint import baseline_fingerprint
from aesweep.jsonio import read_json_settled, write_json_atomic
from aesweep.metrics import (
    METRIC_NAMES,
    ArmSeeds,
    Comparison,
    censoring,
    compare_arms,
    format_gain,
    format_number,
    format_stat,
)
from aesweep.progress import Sample, time_left
from aesweep.registry import DIRECTIONS, env_facts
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
    and Box2D versions (and EnvPool's for that backend) and the numerics of the host's
    kernels (:mod:`aesweep.numerics`), so a changed DQN, or kernels that compute
    otherwise, never reuse a stale baseline, while hosts that compute alike share it.
    """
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


def baseline_meta_file(exp_dir: AnyPath, index: int) -> AnyPath:
    """Where a scenario records, when it starts, its baseline's key and whether the
    cache already held it."""
    return exp_dir / f"scenario-{index}.baseline.json"


def baseline_meta(exp_dir: AnyPath, index: int) -> dict[str, Any]:
    """The scenario's baseline record (``key``, ``cache_hit``), or {} before it starts."""
    path = baseline_meta_file(exp_dir, index)
    return json.loads(path.read_text()) if path.exists() else {}


def scenario_baseline_key(exp_dir: AnyPath, spec: SweepSpec, index: int) -> str:
    """The baseline key a sweep's scenario recorded when it started (else today's).

    Recorded, because the key holds a fingerprint of the code: after an edit, an old
    sweep must still be read against the baseline it ran beside.
    """
    recorded = baseline_meta(exp_dir, index).get("key")
    return str(recorded) if recorded else baseline_key(spec.scenario_trial(spec.scenarios[index]))


def study_name(spec_name: str, index: int) -> str:
    """The Optuna study of a sweep's scenario (one per scenario, in the journal)."""
    return f"{spec_name}.scenario-{index}"


def scenario_folder(exp_dir: AnyPath, index: int) -> AnyPath:
    return exp_dir / f"scenario-{index}"


def load_experiment_spec(exp_dir: AnyPath) -> SweepSpec:
    path = exp_dir / SPEC_FILE
    if not exp_dir.exists():
        raise ConfigError("", f"{exp_dir}: no such folder")
    if not path.exists():
        raise ConfigError("", f"{exp_dir}: not a sweep folder (no {SPEC_FILE})")
    data = load_yaml_mapping(path, error=ConfigError)
    try:
        return sweep_spec_from_dict(data, exp_dir.name, new_race=False)
    except ConfigError as err:
        raise err.located(path) from None


# ---------------------------------------------------------------------------
# Reading results (works during and after a run)


def _trial_rows(exp_dir: AnyPath, index: int, baseline: bool = False) -> list[dict[str, Any]]:
    """Tune's view of a scenario's trials (with ``baseline``: of its baseline's own
    trial instead), from the experiment folder."""
    scenario_dir = scenario_folder(exp_dir, index)
    if not scenario_dir.exists():
        return []
    rows = []
    for trial_dir in sorted(p for p in scenario_dir.iterdir() if p.is_dir()):
        params = read_json_settled(trial_dir / "params.json")
        if params is None:  # not written yet (or never whole): the trial shows later
            continue
        if bool(params.get(BASELINE_PARAM)) != baseline:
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
        phase_file = trial_dir / PHASE_FILE  # (a worker's, written in place)
        rows.append(
            {
                "trial_dir": trial_dir,
                "trial_id": last.get("trial_id") or _id_from_dir(trial_dir.name),
                "params": params,
                "last": last,
                "reports": len(reports),
                "phase": (read_json_settled(phase_file) or {}).get("phase"),
                "samples": [
                    Sample(
                        int(r.get("episodes", r.get("baseline_episodes", 0))),
                        int(r.get("env_steps", 0)),
                        float(r.get("time_total_s", 0.0)),
                    )
                    for r in reports
                ],
            }
        )
    return rows


def final_result(exp_dir: AnyPath, trial: dict[str, Any]) -> dict[str, Any] | None:
    """A finished trial's full result (its final checkpoint's ``result.json``), or None."""
    folder = scenario_folder(exp_dir, trial["scenario"])
    dirs = [p for p in folder.glob(f"*_{trial['trial_id']}_*") if p.is_dir()]
    files = sorted((f for d in dirs for f in d.glob(f"checkpoint_*/{RESULT_FILE}")), key=str)
    # None, not an earlier checkpoint's, when a kill cut the last one's copy short: the
    # trial is then not finished, and runs on from its checkpoint.
    result = read_json_settled(files[-1]) if files else None
    return dict(result) if isinstance(result, dict) else None


def trial_progress(row: dict[str, Any], status: str, config: dict[str, Any]) -> dict[str, Any]:
    """How far a trial is: episodes done of its budget, its phase, and its time left
    (:func:`aesweep.progress.time_left`, while its DQN phase runs)."""
    last = row["last"]
    budget = int(config["budget"]["episodes"])
    done = last.get("episodes", last.get("baseline_episodes"))
    if last.get("finished_budget"):
        phase = "done"
    elif status == "TERMINATED":
        phase = "stopped"  # by the scheduler, before its budget
    elif status in ("ERROR", "INTERRUPTED"):
        phase = status.lower()
    else:
        phase = row["phase"] or ("starting" if status == "RUNNING" else "pending")
    left = None
    if phase == "dqn" and status == "RUNNING":
        limit = env_facts(config["scenario"]["env_id"]).time_limit
        left = time_left(row["samples"], budget, int(config["seeds"]), limit)
    elif phase == "evaluation" and status == "RUNNING":
        left = 0.0
    return {"episodes": done, "budget_episodes": budget, "phase": phase, "time_left_s": left}


def _id_from_dir(name: str) -> str:
    """Tune names trial folders ``<trainable>_<trial_id>_<n>_<params>_<date>``."""
    match = re.match(r"^train_trial_([0-9a-f]+)_", name)
    return match.group(1) if match else name


# Tune's trial statuses that end a trial; INTERRUPTED is aesweep's: running or pending in
# Tune's last saved state, but no live driver holds the folder (killed, or Ctrl-C).
DONE_STATUSES = ("TERMINATED", "ERROR")
PHASE_FILE = "phase.json"  # a trial's phase as it begins (aesweep.pipeline.PHASES)
UNFINISHED_STATUSES = ("RUNNING", "PENDING", "PAUSED")


def _trial_states(exp_dir: AnyPath, index: int) -> dict[str, dict[str, Any]]:
    return trial_states(scenario_folder(exp_dir, index))


def trial_states(folder: AnyPath) -> dict[str, dict[str, Any]]:
    """trial_id -> {status, error, failures} from a Tune experiment's state file."""
    states: dict[str, dict[str, Any]] = {}
    data = tunefiles.experiment_state(folder)
    if data is None:
        return states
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
                "failures": int(runtime.get("num_failures") or 0),  # retries after errors
            }
    return states


def retry_line(folder: AnyPath, what: str) -> str | None:
    """One line on the trials of an experiment that were retried: how many, and how they
    ended (Tune's own table says only "errored trials"); None when none was."""
    states = trial_states(folder)
    retried = [s for s in states.values() if s["failures"]]
    if not retried:
        return None
    finished = sum(s["status"] == "TERMINATED" for s in retried)
    failed = sum(s["status"] == "ERROR" for s in retried)
    tries = sum(s["failures"] for s in retried)
    ended = f"{finished} then finished" + (f", {failed} failed for good" if failed else "")
    causes = sorted(
        {
            death_cause(trial_dir)
            for trial_id, s in states.items()
            if s["failures"]
            for trial_dir in folder.glob(f"*_{trial_id}_*")
        }
    )
    return (
        f"{what}: {len(retried)} trial(s) hit an error and were retried from their "
        f"checkpoints ({tries} retries): {ended}. " + "; ".join(causes)
    ).rstrip(". ")


def death_cause(trial_dir: AnyPath) -> str:
    """What a trial's last error says killed it, in words that are true: Ray's memory
    monitor (it says so), or a worker process gone without a Python error, which Ray
    words as "possibly the OOM killer" whatever the memory; then the node's memory now."""
    error_file = trial_dir / "error.txt"
    text = error_file.read_text() if error_file.exists() else ""
    if "OutOfMemoryError" in text or "low on memory" in text:
        cause = "Ray's memory monitor killed a worker (node memory past RAY_memory_usage_threshold)"
    elif any(mark in text for mark in ("SIGKILL", "unexpectedly", "ActorDiedError")):
        cause = "a worker process died without a Python error (killed by a signal, or crashed)"
    else:
        lines = [line for line in text.splitlines() if line.strip()]
        cause = f"a trial raised {lines[-1][:200]}" if lines else "the error is not on record"
    return f"{cause}; {memory_now()}"


def memory_now() -> str:
    """``20.1 of 23.4 GiB available here now``, from /proc/meminfo (Linux)."""
    try:
        lines = Path("/proc/meminfo").read_text().splitlines()
    except OSError:
        return "memory unknown"
    kib = {line.split(":")[0]: int(line.split()[1]) for line in lines if len(line.split()) > 1}
    if "MemAvailable" not in kib or "MemTotal" not in kib:
        return "memory unknown"
    return (
        f"{kib['MemAvailable'] / 2**20:.1f} of {kib['MemTotal'] / 2**20:.1f} GiB available here now"
    )


def scenario_finished(spec: SweepSpec, exp_dir: AnyPath, index: int) -> bool:
    rows = _trial_rows(exp_dir, index)
    states = _trial_states(exp_dir, index)
    done = [r for r in rows if states.get(r["trial_id"], {}).get("status") in DONE_STATUSES]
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
    driven = lease.live_driver(exp_dir) is not None
    # A racing search runs no Tune search: its configs and baselines are its race's.
    scenarios = () if spec.is_racing_search else spec.scenarios
    for index, sigma in enumerate(scenarios):
        base = spec.scenario_trial(sigma)
        baseline = None
        if spec.baseline:
            key = scenario_baseline_key(exp_dir, spec, index)
            baseline = cache.get(key)
            meta = baseline_meta(exp_dir, index)
            runs = _trial_rows(exp_dir, index, baseline=True)
            run_state = _trial_states(exp_dir, index).get(runs[0]["trial_id"], {}) if runs else {}
            run_status = run_state.get("status") or ("TERMINATED" if baseline else "PENDING")
            if run_status in UNFINISHED_STATUSES and not driven:
                run_status = "INTERRUPTED"
            base_config = base.with_overrides({"arm": "baseline"}).to_dict()
            run_progress = (
                trial_progress(runs[0], run_status, base_config)
                if runs and baseline is None
                else {
                    "phase": "done" if baseline else None,
                    "episodes": base_config["budget"]["episodes"] if baseline else None,
                    "time_left_s": None,
                }
            )
            baselines.append(
                {
                    **run_progress,
                    "status": "TERMINATED" if baseline is not None else run_status,
                    "budget_episodes": base_config["budget"]["episodes"],
                    "metrics": {
                        m: (baseline["aggregate"][m]["iqm"] if baseline else None)
                        for m in METRIC_NAMES
                    },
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
            if status in UNFINISHED_STATUSES and not driven:
                status = "INTERRUPTED"
            params = flatten_params(row["params"])
            trial_config = base.with_overrides(params).to_dict()
            entry: dict[str, Any] = {
                **trial_progress(row, status, trial_config),
                "trial_id": row["trial_id"],
                "scenario": index,
                "obs_noise_std": sigma,
                "params": params,
                "trial_config": trial_config,
                "status": status,
                "finished_budget": bool(last.get("finished_budget")),
                "censoring": _censoring(trial_config),
                "wall_s": last.get("trial_wall_s"),  # a finished trial's: not a metric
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
        "planned_trials": 0 if spec.is_race else spec.num_samples * len(spec.scenarios),
        "race_spec": spec.is_race,  # no search: its candidates are raced as given
        "racing_search": spec.is_racing_search,  # the search is the race (confirm.json)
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


# The paired figure that speaks for each objective: AUC Δ for the return metrics, the
# gain in episodes to threshold (and its P(improvement)) for the threshold metrics.
E2T_OBJECTIVES = (
    "episodes_to_threshold",
    "steps_to_threshold",
    "gain",
    "probability_of_improvement",
)


def paired_figures(trial: dict[str, Any], objective: str) -> list[str]:
    """A trial's figures against the paired baseline, each labelled with its metric, the
    objective's own first: ``AUC Δ 12.3 [-4.0, 28.1]``, ``gain in episodes to threshold
    ≥ 1.20 [...]``, ``P(improvement in episodes to threshold) 0.62``."""
    gain = trial.get("gain")
    if not gain:
        return []
    delta = gain.get("auc_delta")
    auc = [f"AUC Δ {format_stat(delta)}"] if delta else []
    e2t = []
    if gain.get("geometric_mean") is not None:
        e2t = [
            f"gain in episodes to threshold {format_gain(gain)}",
            f"P(improvement in episodes to threshold) {gain['probability_of_improvement']:.2f}",
        ]
    return e2t + auc if objective in E2T_OBJECTIVES else auc + e2t


def paired_column(trial: dict[str, Any], objective: str) -> tuple[str, str]:
    """The status table's paired column: its header and this trial's cell."""
    gain = trial.get("gain") or {}
    if objective in E2T_OBJECTIVES:
        return "gain (e2t)", format_gain(gain, ci=False) if gain else "-"
    delta = gain.get("auc_delta")
    return "AUC Δ", format_number(delta["iqm"], 1) if delta and delta.get(
        "iqm"
    ) is not None else "-"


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


def flatten_params(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Tune may hand dotted keys back nested; flatten to dotted paths."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(flatten_params(value, f"{prefix}{key}."))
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


def progress_line(summary: dict[str, Any]) -> str:
    """``3 trials (2 terminated, 1 running); 2 of 4 planned done``."""
    counts = ", ".join(f"{n} {s.lower()}" for s, n in sorted(summary["status_counts"].items()))
    done = sum(summary["status_counts"].get(s, 0) for s in DONE_STATUSES)
    planned = summary.get("planned_trials")
    # No searched trial has reported yet: no empty "()".
    line = f"{summary['num_trials']} trials" + (f" ({counts})" if counts else " reported so far")
    return line + (f"; {done} of {planned} planned done" if planned is not None else "")


def sweep_time_left(summary: dict[str, Any]) -> float | None:
    """A rough time left for the whole sweep, in seconds, while it runs: the running
    trials' own estimates, plus the trials still to start at the typical trial's length,
    over the trials run at once. None when nothing runs, or too early to say."""
    rows = [*summary["trials"], *summary["baselines"]]
    running = [r for r in rows if r["status"] == "RUNNING"]
    lefts = [r["time_left_s"] for r in running if r["time_left_s"] is not None]
    if not lefts:
        return None
    finished = [
        float(t["wall_s"]) for t in summary["trials"] if t["phase"] == "done" and t["wall_s"]
    ]
    typical = float(np.median(finished)) if finished else max(lefts)
    pending = max(0, summary["planned_trials"] - len(summary["trials"]))
    pending += sum(r["status"] == "PENDING" for r in rows)
    unknown = len(running) - len(lefts)  # just started, or pretraining its autoencoder
    return (sum(lefts) + typical * (unknown + pending)) / len(running)


def figure_mark(trial: dict[str, Any]) -> str:
    """How far a trial's figures go: "" at the end of its budget, else why not."""
    if trial.get("finished_budget"):
        return ""
    marks = {"TERMINATED": " (stopped)", "ERROR": " (failed)", "INTERRUPTED": " (interrupted)"}
    return marks.get(trial["status"], " (running)")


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
