"""MLflow: a sweep's finished trials, each scenario's baseline and its race, as runs.

Told from the driver, from what the sweep folder holds, once each: a run is found by
its tag ``aesweep.key`` (``trial:<scenario>:<trial id>``, ``baseline:<scenario>``,
``race@<rounds>``) within the sweep (tag ``aesweep.sweep``: an id kept in the folder,
``tracking_id.txt``), so a resumed sweep, or one told again after a kill, adds only what
is new and never a run twice. A run is made whole, then marked finished: one killed
half-way is made again (its remains are deleted), not left beside the whole one. A
tracker's outage warns; it never fails a trial or the sweep.

Each trial's run holds its searched params, its config (``config.yaml``), its aggregate
metrics (IQM over seeds, with the 95 % bootstrap CI as ``<metric>_ci_low``/``_ci_high``),
its paired comparison with the baseline (gain, AUC Δ, P(improvement)) and its learning
curve: per episode, ``return_mean`` (the mean over seeds) and ``return_iqm`` (their IQM).
A race (or a racing search) is a parent run with each raced config as a child run:
its decision (tag ``verdict``), its bounds (``lower``/``upper``: the sequence's bounds
on the mean Δ), its mean Δ and its seeds.

Where: ``tracking.mlflow.uri``, else ``MLFLOW_TRACKING_URI``, else ``mlflow.db``
(SQLite) in the sweep folder, with the artifacts beside it in ``mlartifacts/``.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

if TYPE_CHECKING:
    from mlflow.entities import Metric

from aesweep.jsonio import write_text_atomic
from aesweep.metrics import METRIC_NAMES, iqm
from aesweep.results import BaselineCache, SweepError, final_result
from aesweep.space import MLflowConfig, SweepSpec
from aesweep.store import AnyPath

KEY_TAG = "aesweep.key"
SWEEP_TAG = "aesweep.sweep"  # the sweep's own id (SWEEP_ID_FILE), not its path
SWEEP_ID_FILE = "tracking_id.txt"  # made once: the same sweep, wherever its folder is
FINISHED = "FINISHED"
_BATCH = 900  # MLflow takes at most 1000 metrics in one log_batch


def tracking_uri(config: MLflowConfig, exp_dir: AnyPath) -> str:
    """Where the runs go (see the module's docstring)."""
    if config.uri:
        return config.uri
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return os.environ["MLFLOW_TRACKING_URI"]
    if not isinstance(exp_dir, Path):
        raise SweepError(
            f"{exp_dir}: an s3:// sweep keeps no MLflow store of its own; give "
            "tracking.mlflow.uri or MLFLOW_TRACKING_URI"
        )
    return f"sqlite:///{exp_dir.absolute() / 'mlflow.db'}"


def sweep_id(exp_dir: AnyPath) -> str:
    """The sweep's id for its runs: made when it is first told, kept in the folder, so a
    resume from another path or machine finds its runs, and another sweep that reuses the
    path (deleted and run again) does not."""
    path = exp_dir / SWEEP_ID_FILE
    if path.exists():
        return path.read_text().strip()
    made = uuid.uuid4().hex
    write_text_atomic(path, made + "\n")
    return made


def check_tracking(spec: SweepSpec, exp_dir: AnyPath) -> None:
    """Refuse before Ray starts what could never be told (SweepError, one line)."""
    if spec.tracking.mlflow is not None:
        tracking_uri(spec.tracking.mlflow, exp_dir)


def sync_or_warn(exp_dir: AnyPath, spec: SweepSpec, summary: dict[str, Any]) -> int:
    """:func:`sync`, with a tracker's failure a warning, never the sweep's: what it could
    not tell is told when the outputs are next written (a resume too)."""
    try:
        return sync(exp_dir, spec, summary)
    except Exception as err:  # an outage, a server refusing: the sweep goes on
        text = " ".join(str(err).split())[:300]
        print(f"aesweep: warning: MLflow: {type(err).__name__}: {text}", file=sys.stderr)
        return 0


def _experiment_id(client: Any, name: str, exp_dir: AnyPath) -> str:
    found = client.get_experiment_by_name(name)
    if found is not None:
        return str(found.experiment_id)
    local = isinstance(exp_dir, Path) and not (
        os.environ.get("MLFLOW_TRACKING_URI") or client.tracking_uri.startswith("http")
    )
    artifacts = (exp_dir.absolute() / "mlartifacts").as_uri() if local else None  # type: ignore[union-attr]
    return str(client.create_experiment(name, artifact_location=artifacts))


def _stat_metrics(aggregate: dict[str, Any]) -> dict[str, float]:
    """IQM over seeds and its CI, as summary.json has them; ``reached`` is the share of
    seeds that reached the threshold (its mean: the IQM of 0s and 1s is not a share)."""
    out = {}
    for name in METRIC_NAMES:
        stat = aggregate.get(name) or {}
        value = stat.get("mean") if name == "reached" else stat.get("iqm")
        if value is not None:
            out[name] = float(value)
        if name == "reached":
            continue
        for side, value in zip(("ci_low", "ci_high"), stat.get("ci95") or (), strict=False):
            out[f"{name}_{side}"] = float(value)
    return out


def _marks(aggregate: dict[str, Any], gain: dict[str, Any] | None) -> dict[str, str]:
    """What the numbers are: a censored IQM is a lower bound, a gain may be a bound, a
    CI over few seeds is marked (as the reports mark them ≥, ≤, ?, †)."""
    tags = {}
    for name in METRIC_NAMES:
        stat = aggregate.get(name) or {}
        if stat.get("lower_bound"):
            tags[f"{name}.lower_bound"] = "true"
        if stat.get("few_seeds"):
            tags["few_seeds"] = "true"
    if gain and gain.get("bound"):
        tags["gain.bound"] = str(gain["bound"])
    return tags


def _comparison_metrics(gain: dict[str, Any] | None) -> dict[str, float]:
    """The paired comparison with the baseline, as the summary holds it
    (:func:`aesweep.results.trial_gain`): the gain in episodes to threshold (geometric
    mean over seeds, CI), P(improvement), the AUC Δ (IQM over seeds, CI)."""
    if not gain:
        return {}
    out = {}
    if gain.get("geometric_mean") is not None:
        out["gain"] = float(gain["geometric_mean"])
        for side, value in zip(("ci_low", "ci_high"), gain.get("ci95") or (), strict=False):
            out[f"gain_{side}"] = float(value)
    if gain.get("probability_of_improvement") is not None:
        out["probability_of_improvement"] = float(gain["probability_of_improvement"])
    delta = gain.get("auc_delta") or {}
    if delta.get("iqm") is not None:
        out["auc_delta"] = float(delta["iqm"])
        for side, value in zip(("ci_low", "ci_high"), delta.get("ci95") or (), strict=False):
            out[f"auc_delta_{side}"] = float(value)
    return out


def _curve(returns: list[list[float]], at: int) -> list[Metric]:
    """Per episode: the mean over seeds and their IQM."""
    from mlflow.entities import Metric

    n = min(len(r) for r in returns) if returns else 0
    table = np.array([r[:n] for r in returns], dtype=np.float64)
    out = []
    for episode in range(n):
        column = table[:, episode]
        out.append(Metric("return_mean", float(column.mean()), at, episode + 1))
        out.append(Metric("return_iqm", float(iqm(list(column))), at, episode + 1))
    return out


class _Sweep:
    """The sweep's runs in MLflow, by their key."""

    def __init__(self, exp_dir: AnyPath, spec: SweepSpec, config: MLflowConfig) -> None:
        # (MLflow takes seconds to import: only a sweep that tracks pays for it.)
        from mlflow.tracking import MlflowClient

        self.client = MlflowClient(tracking_uri=tracking_uri(config, exp_dir))
        self.exp_dir, self.spec = exp_dir, spec
        self.experiment_id = _experiment_id(self.client, config.experiment or spec.name, exp_dir)
        self.sweep = sweep_id(exp_dir)
        self.runs: dict[str, Any] = {}
        for run in self.client.search_runs(
            [self.experiment_id],
            filter_string=f"tags.`{SWEEP_TAG}` = '{self.sweep}'",
            max_results=50_000,  # (MLflow's most in one page)
        ):
            key = str(run.data.tags.get(KEY_TAG))
            if run.info.status == FINISHED and key not in self.runs:
                self.runs[key] = run
            else:  # a run a kill left half-made (or a second): gone, it is made again
                self.client.delete_run(run.info.run_id)
        # A race's children go with a parent a kill left unfinished (made again whole).
        for key in [k for k in self.runs if k.startswith("race@") and ":" in k]:
            if key.split(":", 1)[0] not in self.runs:
                self.client.delete_run(self.runs.pop(key).info.run_id)

    def has(self, key: str) -> bool:
        return key in self.runs

    def add_missing(self, key: str, metrics: dict[str, float]) -> None:
        """Metrics a told run lacks (a trial told before its baseline had finished gets
        its paired comparison once the baseline has)."""
        from mlflow.entities import Metric

        have = self.runs[key].data.metrics
        missing = [
            Metric(k, v, int(time.time() * 1000), 0)
            for k, v in metrics.items()
            if k not in have and np.isfinite(v)
        ]
        if missing:
            self.client.log_batch(self.runs[key].info.run_id, metrics=missing)

    def log(
        self,
        key: str,
        name: str,
        tags: dict[str, str],
        params: dict[str, Any],
        metrics: dict[str, float],
        curve: list[Metric] | None = None,
        config: dict[str, Any] | None = None,
        parent: str | None = None,
    ) -> str:
        """A whole run, then marked finished; its id."""
        from mlflow.entities import Metric, Param

        all_tags = {KEY_TAG: key, SWEEP_TAG: self.sweep, **tags}
        if parent is not None:
            all_tags["mlflow.parentRunId"] = parent
        run = self.client.create_run(self.experiment_id, run_name=name, tags=all_tags)
        run_id = run.info.run_id
        at = int(time.time() * 1000)
        params_ = [Param(k, str(v)[:6000]) for k, v in params.items()]
        values = [Metric(k, v, at, 0) for k, v in metrics.items() if np.isfinite(v)]
        values += [m for m in curve or [] if np.isfinite(m.value)]
        for i in range(0, max(len(values), len(params_), 1), _BATCH):
            self.client.log_batch(
                run_id, metrics=values[i : i + _BATCH], params=params_[i : i + _BATCH]
            )
        if config is not None:
            self.client.log_text(run_id, yaml.safe_dump(config, sort_keys=False), "config.yaml")
        self.client.set_terminated(run_id, FINISHED)
        self.runs[key] = run
        return str(run_id)


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _config_params(config: dict[str, Any]) -> dict[str, Any]:
    return {
        "seeds": config["seeds"],
        "budget.episodes": config["budget"]["episodes"],
        "scenario.obs_noise_std": config["scenario"]["obs_noise_std"],
        "scenario.env_id": config["scenario"]["env_id"],
        "arm": config["arm"],
    }


def sync(exp_dir: AnyPath, spec: SweepSpec, summary: dict[str, Any]) -> int:
    """Tell MLflow what the sweep folder holds that it does not yet; the runs made."""
    config = spec.tracking.mlflow
    if config is None:
        return 0
    sweep = _Sweep(exp_dir, spec, config)
    made = 0
    for trial in summary["trials"]:
        key = f"trial:{trial['scenario']}:{trial['trial_id']}"
        if sweep.has(key):
            sweep.add_missing(key, _comparison_metrics(trial.get("gain")))
            continue
        # Finished: its final result is there (Tune calls the callback before it marks
        # the trial TERMINATED); or stopped early by the scheduler, with its last report.
        result = final_result(exp_dir, trial)
        # (One that ran its whole budget but whose result is not there yet waits for the
        # next sync: told as stopped early, it would never be told whole.)
        stopped = (
            result is None
            and trial["status"] == "TERMINATED"
            and not trial.get("finished_budget", False)
        )
        if result is None and not stopped:
            continue
        tags = {
            "aesweep.kind": "trial",
            "aesweep.trial_id": trial["trial_id"],
            "aesweep.scenario": str(trial["scenario"]),
            **_marks(result["aggregate"] if result else {}, trial.get("gain")),
        }
        if trial.get("duplicate_of"):
            tags["aesweep.duplicate_of"] = str(trial["duplicate_of"])
        if stopped:  # its last report's figures, over the episodes it ran
            tags["aesweep.stopped_early"] = f"after {trial.get('episodes')} episodes"
            reported = {k: float(v) for k, v in trial["metrics"].items() if _number(v)}
            metrics, curve, config = reported, None, trial["trial_config"]
        else:
            assert result is not None
            metrics = _stat_metrics(result["aggregate"])
            curve = _curve(result["per_seed"]["returns"], int(time.time() * 1000))
            config = result["config"]
        sweep.log(
            key,
            trial["trial_id"],
            tags,
            {**trial["params"], **_config_params(trial["trial_config"])},
            {**metrics, **_comparison_metrics(trial.get("gain"))},
            curve,
            config,
        )
        made += 1
    cache = BaselineCache(exp_dir.parent / "baselines")
    for baseline in summary.get("baselines", []):
        key = f"baseline:{baseline['scenario']}"
        result = cache.get(baseline["key"]) if baseline.get("key") else None
        if sweep.has(key) or result is None:
            continue
        tags = {"aesweep.kind": "baseline", "aesweep.scenario": str(baseline["scenario"])}
        sweep.log(
            key,
            f"baseline-{baseline['scenario']}",
            tags,
            _config_params(result["config"]),
            _stat_metrics(result["aggregate"]),
            _curve(result["per_seed"]["returns"], int(time.time() * 1000)),
            result["config"],
        )
        made += 1
    race = summary.get("confirmed")
    if race and race.get("format") and race.get("finished"):
        key = race_key(race)
        if not sweep.has(key):  # (an extended race is told again, at its new length)
            made += _log_race(sweep, race, key)
    return made


def race_key(race: dict[str, Any]) -> str:
    """A finished race's key: its rounds, so a race extended later is a run of its own."""
    return f"race@{race['rounds_done']}"


def _log_race(sweep: _Sweep, race: dict[str, Any], key: str) -> int:
    """The race's parent run, then each raced config as its child."""
    from mlflow.entities import Metric, Param

    settings = {k: v for k, v in race["settings"].items() if not isinstance(v, dict | list)}
    counts = {f"verdict_{k}": float(v) for k, v in (race.get("verdict_counts") or {}).items()}
    parent = sweep.client.create_run(
        sweep.experiment_id,
        run_name="race",
        tags={KEY_TAG: f"{key}-in-progress", SWEEP_TAG: sweep.sweep, "aesweep.kind": "race"},
    )
    parent_id = parent.info.run_id
    at = int(time.time() * 1000)
    sweep.client.log_batch(
        parent_id,
        metrics=[Metric(k, v, at, 0) for k, v in {"rounds": race["rounds_done"], **counts}.items()],
        params=[
            Param(k, str(v)) for k, v in {**settings, "alpha_each": race["alpha_each"]}.items()
        ],
    )
    for row in race["candidates"]:
        decision = row.get("decision") or {}
        metrics = {"seeds": float(row["seeds"])}
        for name in ("mean", "lower", "upper"):
            if decision.get(name) is not None:
                metrics[name] = float(decision[name])
        sweep.log(
            f"{key}:{row['trial_id']}",
            str(row["trial_id"]),
            {
                "aesweep.kind": "raced",
                "verdict": str(row["verdict"]),
                "marginal": str(row["marginal"]),
            },
            {**(row.get("params") or {}), "scenario": row.get("scenario")},
            metrics,
            config=row.get("trial_config"),
            parent=parent_id,
        )
    # Whole: now it is the race's run (a kill before this leaves it to be made again).
    sweep.client.set_tag(parent_id, KEY_TAG, key)
    sweep.client.set_terminated(parent_id, FINISHED)
    return 1 + len(race["candidates"])
