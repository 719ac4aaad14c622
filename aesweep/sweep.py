"""Sweeps on Ray Tune with Optuna: one Tuner per scenario, paired baselines, outputs.

One of the two modules that import Ray (with ``trainable.py``). The experiment folder::

    DIR/NAME/spec.yaml            the sweep spec as given (resume reloads it)
    DIR/NAME/optuna.journal       the Optuna studies (one per scenario); optuna-dashboard
    DIR/NAME/scenario-<i>/        Ray Tune's experiment for scenario i
    DIR/NAME/summary.json         every trial, the best, baselines, gains
    DIR/NAME/best.yaml            the best trial as a trial config for `aesweep trial`
    DIR/baselines/<key>.json      baseline cache, shared by every sweep under DIR
"""

from __future__ import annotations

import contextlib
import os
import threading
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
from ray.tune.search import ConcurrencyLimiter
from ray.tune.search.optuna import OptunaSearch

from aesweep.jsonio import write_json_atomic, write_yaml_atomic
from aesweep.results import (
    BEST_FILE,
    JOURNAL_FILE,
    SPEC_FILE,
    SUMMARY_FILE,
    BaselineCache,
    SweepError,
    SweepInterrupted,
    baseline_key,
    load_experiment_spec,
    scenario_finished,
    scenario_folder,
    summarize,
)
from aesweep.space import ParamSpec, SweepSpec
from aesweep.trainable import baseline_task, train_trial

Printer = Callable[[str], None]

# Times a scenario is restored in-process after Ray killed a trial's worker.
MAX_RESTORES = 3


# ---------------------------------------------------------------------------
# Ray


def connect(address: str | None, dashboard_host: str = "127.0.0.1") -> dict[str, Any]:
    """Start a local Ray instance (dashboard on ``dashboard_host``) or join ``address``."""
    if ray.is_initialized():
        return {"dashboard_url": None}
    if address:
        # See enable_token_auth: RAY_AUTH_MODE must be set before Ray is imported.
        info = ray.init(address=address, log_to_driver=False)
    else:
        info = ray.init(include_dashboard=True, dashboard_host=dashboard_host, log_to_driver=False)
    url = info.dashboard_url
    return {"dashboard_url": f"http://{url}" if url else None}


def dashboard_help(url: str | None) -> str:
    if not url:
        return "Ray dashboard: not available on this cluster connection"
    return (
        f"Ray dashboard: {url} (token authentication: get the token with `ray get-auth-token`, "
        "or from ~/.ray/auth_token; send it as 'Authorization: Bearer <token>')"
    )


# ---------------------------------------------------------------------------
# Baselines: computed once per key, cached on disk under the storage folder.


# ---------------------------------------------------------------------------
# Optuna and Tune set-up


def _distribution(p: ParamSpec) -> optuna.distributions.BaseDistribution:
    if p.type == "int":
        return optuna.distributions.IntDistribution(int(p.low or 0), int(p.high or 0), log=p.log)
    if p.type == "float":
        return optuna.distributions.FloatDistribution(
            float(p.low or 0), float(p.high or 0), log=p.log
        )
    return optuna.distributions.CategoricalDistribution(list(p.values))


class _PicklableNSGAII(optuna.samplers.NSGAIISampler):
    """NSGA-II whose thread lock is recreated on unpickling: Tune pickles the searcher."""

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_thread_lock", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._thread_lock = threading.Lock()


class _OptunaSearch(OptunaSearch):
    """OptunaSearch that records an errored trial as FAIL in the study.

    Ray's version tells Optuna the last reported value of an errored trial as COMPLETE
    when that value exists (our intermediate reports carry the censored objective).
    """

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        if error and trial_id in self._ot_trials and trial_id not in self._completed_trials:
            study = typing.cast(optuna.Study, self._ot_study)
            # GridSampler calls study.stop() once the grid is done; Ray ignores it too.
            with contextlib.suppress(RuntimeError):
                study.tell(self._ot_trials[trial_id], state=optuna.trial.TrialState.FAIL)
            self._completed_trials.add(trial_id)
            return
        super().on_trial_complete(trial_id, result, error)

    def on_trial_result(self, trial_id: str, result: dict[str, Any]) -> None:
        # Intermediate values would only feed Optuna's pruner, which Ray fixes to NopPruner
        # (ASHA stops trials here). After a driver crash, Tune may replay results of a trial
        # that Optuna already closed, and Optuna refuses those.
        return


def _sampler(spec: SweepSpec, seed: int) -> optuna.samplers.BaseSampler:
    s = optuna.samplers
    if spec.is_grid:
        return s.GridSampler({p.path: list(p.values) for p in spec.space}, seed=seed)
    kind = spec.search.sampler
    if kind == "tpe":
        return s.TPESampler(seed=seed, multivariate=True)
    if kind == "random":
        return s.RandomSampler(seed=seed)
    if kind == "cmaes":
        return s.CmaEsSampler(seed=seed)
    if kind == "gp":
        return s.GPSampler(seed=seed)
    if kind == "qmc":
        return s.QMCSampler(seed=seed)
    if kind == "nsga2":
        return _PicklableNSGAII(seed=seed)
    raise SweepError(f"unknown sampler {kind!r}")


def journal_storage(exp_dir: Path) -> optuna.storages.BaseStorage:
    """The Optuna storage object (not a URL: OptunaSearch needs the object)."""
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(exp_dir / JOURNAL_FILE)))


def study_name(spec: SweepSpec, index: int) -> str:
    return f"{spec.name}.scenario-{index}"


def _make_tuner_parts(
    spec: SweepSpec, index: int, exp_dir: Path, baseline: dict[str, Any] | None
) -> tuple[Any, tune.TuneConfig, tune.RunConfig]:
    sigma = spec.scenarios[index]
    base = spec.scenario_trial(sigma)
    threads = max(1, int(spec.resources.cpus_per_trial))
    trainable = tune.with_resources(
        tune.with_parameters(
            train_trial,
            base_trial=base.to_dict(),
            report_every=spec.report_every,
            baseline=baseline,
            threads=threads,
            checkpoint_every=spec.checkpoint_every,
        ),
        {"cpu": spec.resources.cpus_per_trial},
    )
    metrics = [o.metric for o in spec.objectives]
    modes: list[str] = [o.mode for o in spec.objectives]
    single = len(metrics) == 1
    searcher = _OptunaSearch(
        space={p.path: _distribution(p) for p in spec.space},
        metric=metrics[0] if single else metrics,
        mode=modes[0] if single else modes,
        sampler=_sampler(spec, spec.search.seed + index),
        study_name=study_name(spec, index),
        storage=journal_storage(exp_dir),
    )
    limited = ConcurrencyLimiter(searcher, max_concurrent=spec.search.max_concurrent)
    scheduler: Any = FIFOScheduler()
    if spec.scheduler.type == "asha":
        scheduler = ASHAScheduler(
            time_attr="episodes",
            metric=spec.scheduler.metric,
            mode=spec.scheduler.mode,
            max_t=spec.scheduler.max_t or base.budget.episodes,
            grace_period=spec.scheduler.grace_period,
            reduction_factor=spec.scheduler.reduction_factor,
        )
    tune_config = tune.TuneConfig(
        search_alg=limited, scheduler=scheduler, num_samples=spec.num_samples
    )
    run_config = tune.RunConfig(
        name=scenario_folder(exp_dir, index).name,
        storage_path=str(exp_dir),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
        failure_config=tune.FailureConfig(max_failures=spec.max_failures),
        verbose=1,
    )
    return trainable, tune_config, run_config


# ---------------------------------------------------------------------------
# Running


def _run_scenario(
    spec: SweepSpec, index: int, exp_dir: Path, cache: BaselineCache, say: Printer
) -> None:
    sigma = spec.scenarios[index]
    base = spec.scenario_trial(sigma)
    scenario_dir = scenario_folder(exp_dir, index)
    meta_path = exp_dir / f"scenario-{index}.baseline.json"
    key = baseline_key(base)
    baseline = cache.get(key) if spec.baseline else None
    if spec.baseline and not meta_path.exists():
        write_json_atomic(meta_path, {"key": key, "cache_hit": baseline is not None})
    say(
        f"scenario {index}: obs_noise_std={sigma:g}, {spec.num_samples} trials"
        + (f", baseline {key} ({'cached' if baseline else 'computing'})" if spec.baseline else "")
    )
    threads = max(1, int(spec.resources.cpus_per_trial))
    baseline_ref = None
    if spec.baseline and baseline is None:
        baseline_ref = baseline_task.options(num_cpus=spec.resources.cpus_per_trial).remote(
            base.to_dict(), threads
        )
        needs_baseline = {"gain", "probability_of_improvement"}
        if any(o.metric in needs_baseline for o in spec.objectives):
            say("  objective needs the baseline: computing it before the trials")
            baseline = ray.get(baseline_ref)
            cache.put(key, baseline)
            baseline_ref = None

    watcher = None
    if baseline_ref is not None:
        ref = baseline_ref

        def store_baseline() -> None:
            cache.put(key, ray.get(ref))

        watcher = threading.Thread(target=store_baseline, daemon=True)
        watcher.start()

    # Save Tune's experiment state often: after a driver crash, resume starts from it.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")
    trainable, tune_config, run_config = _make_tuner_parts(spec, index, exp_dir, baseline)
    for restores in range(MAX_RESTORES + 1):
        if (scenario_dir / "tuner.pkl").exists():
            tuner = tune.Tuner.restore(
                str(scenario_dir), trainable, resume_unfinished=True, resume_errored=True
            )
        else:
            tuner = tune.Tuner(trainable, tune_config=tune_config, run_config=run_config)
        try:
            tuner.fit()
            break
        except RuntimeError as error:
            cause = error.__cause__
            # Tune 2.60 handles a dead trial actor, but a worker that Ray itself killed
            # (its memory monitor: OutOfMemoryError) stops the whole Tuner instead.
            # The experiment state on disk is good, so carry on from it, as `resume` does.
            if not isinstance(cause, ray.exceptions.RayError) or restores == MAX_RESTORES:
                raise
            say(
                f"scenario {index}: Ray killed a trial's worker ({type(cause).__name__}); "
                f"continuing from the saved state (restore {restores + 1} of {MAX_RESTORES})"
            )
    if scenario_finished(spec, exp_dir, index):
        close_orphans(exp_dir, spec, index)
    if not scenario_finished(spec, exp_dir, index):
        # Tune stops gracefully on Ctrl-C and returns; the experiment state is saved.
        raise SweepInterrupted(
            f"interrupted before every trial finished: `aesweep resume {exp_dir}` continues"
        )
    if watcher is not None:
        watcher.join()


def close_orphans(exp_dir: Path, spec: SweepSpec, index: int) -> int:
    """Mark Optuna trials still RUNNING after Tune finished as FAIL; return how many.

    They are suggestions whose Tune trial was lost with a killed driver before Tune
    saved its state; Tune asked again for a new suggestion in their place.
    """
    study = optuna.load_study(study_name=study_name(spec, index), storage=journal_storage(exp_dir))
    closed = 0
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study._storage.set_trial_user_attr(trial._trial_id, "aesweep", "orphaned by a driver crash")
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
        closed += 1
    return closed


def start_sweep(spec_data: dict[str, Any], spec: SweepSpec, storage: Path, say: Printer) -> Path:
    """Create the experiment folder with the spec in it; refuse to reuse a folder."""
    exp_dir = storage / spec.name
    if (exp_dir / SPEC_FILE).exists():
        raise SweepError(
            f"{exp_dir} already holds a sweep: `aesweep resume {exp_dir}` continues it, "
            "or choose another --name"
        )
    exp_dir.mkdir(parents=True, exist_ok=True)
    write_yaml_atomic(exp_dir / SPEC_FILE, {**spec_data, "name": spec.name})
    return exp_dir


def run_experiment(exp_dir: Path, say: Printer) -> dict[str, Any]:
    """Run (or continue) every scenario of the sweep in ``exp_dir``; write the outputs."""
    spec = load_experiment_spec(exp_dir)
    cache = BaselineCache(exp_dir.parent / "baselines")
    for index in range(len(spec.scenarios)):
        if scenario_finished(spec, exp_dir, index):
            say(f"scenario {index}: finished earlier, kept")
            continue
        _run_scenario(spec, index, exp_dir, cache, say)
    summary = summarize(exp_dir)
    write_json_atomic(exp_dir / SUMMARY_FILE, summary)
    if summary["best"] is not None:
        write_yaml_atomic(
            exp_dir / BEST_FILE,
            summary["best"]["trial_config"],
            header=f"# best trial of sweep {spec.name!r}: {summary['best']['trial_id']}\n",
        )
    return summary
