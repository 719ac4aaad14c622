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
import json
import os
import sys
import threading
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
from ray.tune.search import ConcurrencyLimiter, Searcher
from ray.tune.search.optuna import OptunaSearch

from aesweep import auth, confirm
from aesweep.fingerprint import code_fingerprint, cpu_capability
from aesweep.jsonio import write_json_atomic, write_yaml_atomic
from aesweep.results import (
    BASELINE_PARAM,
    BEST_FILE,
    JOURNAL_FILE,
    SPEC_FILE,
    SUMMARY_FILE,
    BaselineCache,
    SweepError,
    SweepInterrupted,
    baseline_key,
    load_experiment_spec,
    scenario_baseline_key,
    scenario_finished,
    scenario_folder,
    summarize,
)
from aesweep.space import ParamSpec, SweepSpec
from aesweep.store import AnyPath, StorePath, local_mirror
from aesweep.trainable import confirm_trial, train_trial

Printer = Callable[[str], None]

# Objectives that cannot be scored before the baseline has finished.
NEEDS_BASELINE = ("gain", "probability_of_improvement")
# Times a scenario is restored in-process after Ray killed a trial's worker.
MAX_RESTORES = 3


# ---------------------------------------------------------------------------
# Ray


def connect(address: str | None, dashboard_host: str = "127.0.0.1") -> dict[str, Any]:
    """Start a local Ray instance (dashboard on ``dashboard_host``) or join ``address``.

    Call :func:`aesweep.auth.prepare_client` before Ray is imported. Returns the
    dashboard URL and where the token is (None: the connection uses no token).
    """
    if ray.is_initialized():
        return {"dashboard_url": None, "token": auth.token_source()}
    if address:
        info = _join(address)
    else:
        info = ray.init(include_dashboard=True, dashboard_host=dashboard_host, log_to_driver=False)
    url = info.dashboard_url
    token = auth.token_source() if os.environ.get(auth.MODE_VAR) == "token" else None
    return {"dashboard_url": f"http://{url}" if url else None, "token": token}


def _join(address: str) -> Any:
    """``ray.init(address)`` with Ray's retry chatter held back; auth failures in one line.

    A client without the cluster's token retries for about 20 s, printing a warning a
    second from C++ straight to file descriptor 2, then raises a chain of exceptions.
    """
    import tempfile

    source = auth.token_source() if os.environ.get(auth.MODE_VAR) == "token" else None
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            info = ray.init(address=address, log_to_driver=False)
            error: BaseException | None = None
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError or its own
            error = exc
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        chatter = held.read().decode(errors="replace")
    if error is None:
        sys.stderr.write(chatter)
        return info
    chain: list[str] = []
    cause: BaseException | None = error
    while cause is not None:
        chain.append(f"{type(cause).__name__}: {cause}")
        cause = cause.__cause__ or cause.__context__
    text = " ".join(chain) + chatter
    if "InvalidAuthToken" in text or "AuthenticationError" in text:
        if source is None:
            raise SweepError(auth.missing_token_message(address)) from None
        raise SweepError(auth.refused_token_message(address, source)) from None
    first = str(error).splitlines()[0] if str(error) else type(error).__name__
    raise SweepError(f"could not join the Ray cluster at {address}: {first}") from None


def dashboard_help(url: str | None, token: str | None) -> str:
    if not url:
        return "Ray dashboard: not available on this cluster connection"
    if token is None:
        return f"Ray dashboard: {url} (this connection uses no token)"
    return (
        f"Ray dashboard: {url} (token authentication; the token is in {token}: a browser "
        "asks for it once, API clients send 'Authorization: Bearer <token>'; a local "
        "dashboard lives only as long as this run)"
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

    journal_home: StorePath | None = None  # the sweep folder in a store: copy there

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        if error and trial_id in self._ot_trials and trial_id not in self._completed_trials:
            study = typing.cast(optuna.Study, self._ot_study)
            # GridSampler calls study.stop() once the grid is done; Ray ignores it too.
            with contextlib.suppress(RuntimeError):
                study.tell(self._ot_trials[trial_id], state=optuna.trial.TrialState.FAIL)
            self._completed_trials.add(trial_id)
        else:
            super().on_trial_complete(trial_id, result, error)
        if self.journal_home is not None:
            push_journal(self.journal_home)

    def suggest(self, trial_id: str) -> dict[str, Any] | None:
        suggestion = super().suggest(trial_id)
        # The store's journal is never older than the searcher state Tune saves next.
        if self.journal_home is not None and isinstance(suggestion, dict):
            push_journal(self.journal_home)
        return suggestion

    def restore(self, checkpoint_path: str) -> None:
        super().restore(checkpoint_path)
        if self.journal_home is not None:
            # The saved study names the journal's local path on the machine that saved it.
            old = typing.cast(optuna.Study, self._ot_study)
            self._storage = journal_storage(self.journal_home)
            self._ot_study = optuna.load_study(  # type: ignore[assignment]
                study_name=self._study_name,
                storage=self._storage,
                sampler=old.sampler,
                pruner=old.pruner,
            )

    def on_trial_result(self, trial_id: str, result: dict[str, Any]) -> None:
        # Intermediate values would only feed Optuna's pruner, which Ray fixes to NopPruner
        # (ASHA stops trials here). After a driver crash, Tune may replay results of a trial
        # that Optuna already closed, and Optuna refuses those.
        return


class _BaselineFirst(Searcher):
    """Suggests the scenario's paired baseline as the first trial, then the searcher's.

    So the baseline is a Tune trial like the others: Tune counts its CPUs (on a small
    machine ``max_concurrent`` neither oversubscribes nor stalls), checkpoints it, and a
    resume continues it. Its results never reach Optuna. With ``hold`` (an objective
    that needs the baseline) no other trial starts before the baseline has finished.
    """

    def __init__(self, searcher: Searcher, hold: bool) -> None:
        super().__init__(metric=searcher.metric, mode=searcher.mode)
        self.searcher = searcher
        self.hold = hold
        self.baseline_trial: str | None = None
        self.baseline_done = False

    def set_search_properties(
        self, metric: str | None, mode: str | None, config: dict[str, Any], **spec: Any
    ) -> bool:
        return self.searcher.set_search_properties(metric, mode, config, **spec)

    def suggest(self, trial_id: str) -> dict[str, Any] | None:
        if self.baseline_trial is None:
            self.baseline_trial = trial_id
            return {BASELINE_PARAM: True}
        if self.hold and not self.baseline_done:
            return None  # asked again later
        return self.searcher.suggest(trial_id)

    def on_trial_result(self, trial_id: str, result: dict[str, Any]) -> None:
        if trial_id != self.baseline_trial:
            self.searcher.on_trial_result(trial_id, result)

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        if trial_id == self.baseline_trial:
            self.baseline_done = True
            return
        self.searcher.on_trial_complete(trial_id, result=result, error=error)

    # Tune saves a wrapper's own state with get_state and the wrapped searcher separately.
    def get_state(self) -> dict[str, Any]:
        return {"baseline_trial": self.baseline_trial, "baseline_done": self.baseline_done}

    def set_state(self, state: dict[str, Any]) -> None:
        self.baseline_trial = state["baseline_trial"]
        self.baseline_done = state["baseline_done"]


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


def journal_file(exp_dir: AnyPath) -> Path:
    """The Optuna journal's local file: in the sweep folder, or a mirror of a store's copy.

    Optuna's journal needs a POSIX file (appends and a lock), which an object store is
    not. So a sweep in a store keeps its journal in a local folder of the driver
    (:func:`aesweep.store.local_mirror`), taken from the store when the driver starts
    (:func:`pull_journal`) and copied back after every trial and at the end
    (:func:`push_journal`): the store's copy opens in ``optuna-dashboard`` once
    downloaded, and ``aesweep resume`` restores the study with its history from it.
    """
    if isinstance(exp_dir, StorePath):
        return local_mirror(exp_dir, "optuna") / JOURNAL_FILE
    return exp_dir / JOURNAL_FILE


def pull_journal(exp_dir: AnyPath) -> None:
    """Make the local journal the store's copy, before a driver starts on the sweep.

    No copy in the store: a new sweep (a local one left by an earlier sweep of the same
    URI is removed), unless a scenario has started already (its Tune state is there),
    when the local journal is the only copy and is kept (and copied up), or the sweep
    cannot go on and is refused.
    """
    if not isinstance(exp_dir, StorePath):
        return
    remote, local = exp_dir / JOURNAL_FILE, journal_file(exp_dir)
    if remote.is_file():
        remote.download(local)
        return
    started = any((p / "tuner.pkl").exists() for p in exp_dir.glob("scenario-*"))
    if not started:
        local.unlink(missing_ok=True)
    elif local.is_file():
        push_journal(exp_dir)
    else:
        raise SweepError(
            f"{exp_dir}: its Tune state is there but its Optuna journal is neither there "
            f"nor at {local}; the study cannot be restored"
        )


def push_journal(exp_dir: AnyPath) -> None:
    """Copy the local journal to the store (one upload: the copy there is never half).

    A failed upload is reported and the sweep goes on: the next copy catches up.
    """
    local = journal_file(exp_dir)
    if isinstance(exp_dir, StorePath) and local.is_file():
        try:
            (exp_dir / JOURNAL_FILE).write_bytes(local.read_bytes())
        except OSError as error:
            message = " ".join(str(error).split())[:300]
            print(f"aesweep: warning: could not copy the Optuna journal: {message}", flush=True)


def journal_storage(exp_dir: AnyPath) -> optuna.storages.BaseStorage:
    """The Optuna storage object (not a URL: OptunaSearch needs the object)."""
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(journal_file(exp_dir))))


def study_name(spec: SweepSpec, index: int) -> str:
    return f"{spec.name}.scenario-{index}"


def _make_tuner_parts(
    spec: SweepSpec,
    index: int,
    exp_dir: AnyPath,
    baseline: dict[str, Any] | None,
    cache: BaselineCache,
    key: str,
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
            baseline_cache=str(cache.folder) if spec.baseline else None,
            baseline_key=key if spec.baseline else None,
            cpu_capability=cpu_capability(),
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
    if isinstance(exp_dir, StorePath):
        searcher.journal_home = exp_dir
        push_journal(exp_dir)  # the new study, before Tune saves a state that names it
    limited: Searcher = ConcurrencyLimiter(searcher, max_concurrent=spec.search.max_concurrent)
    computes_baseline = spec.baseline and baseline is None
    if computes_baseline:
        hold = any(o.metric in NEEDS_BASELINE for o in spec.objectives)
        limited = _BaselineFirst(limited, hold=hold)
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
        search_alg=limited,
        scheduler=scheduler,
        num_samples=spec.num_samples + (1 if computes_baseline else 0),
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


def fit(
    folder: AnyPath, trainable: Any, new_tuner: Callable[[], tune.Tuner], what: str, say: Printer
) -> tune.ResultGrid:
    """Run a Tune experiment to its end: restored from ``folder`` when Tune saved its state
    there (a resume), else new; carried on from the saved state after Ray killed a worker.

    The one path for the search's scenarios and the race's rounds alike.
    """
    for restores in range(MAX_RESTORES + 1):
        if (folder / "tuner.pkl").exists():
            tuner = tune.Tuner.restore(
                str(folder), trainable, resume_unfinished=True, resume_errored=True
            )
        else:
            tuner = new_tuner()
        try:
            return tuner.fit()
        except RuntimeError as error:
            cause = error.__cause__
            # Tune 2.60 handles a dead trial actor, but a worker that Ray itself killed
            # (its memory monitor: OutOfMemoryError) stops the whole Tuner instead.
            # The experiment state on disk is good, so carry on from it, as `resume` does.
            if not isinstance(cause, ray.exceptions.RayError) or restores == MAX_RESTORES:
                raise
            say(
                f"{what}: Ray killed a trial's worker ({type(cause).__name__}); "
                f"continuing from the saved state (restore {restores + 1} of {MAX_RESTORES})"
            )
    raise AssertionError("unreachable")


def _run_scenario(
    spec: SweepSpec, index: int, exp_dir: AnyPath, cache: BaselineCache, say: Printer
) -> None:
    sigma = spec.scenarios[index]
    base = spec.scenario_trial(sigma)
    scenario_dir = scenario_folder(exp_dir, index)
    meta_path = exp_dir / f"scenario-{index}.baseline.json"
    # The key recorded when the sweep started: a resume pairs with the same baseline.
    key = json.loads(meta_path.read_text())["key"] if meta_path.exists() else baseline_key(base)
    baseline = cache.get(key) if spec.baseline else None
    if spec.baseline and not meta_path.exists():
        write_json_atomic(meta_path, {"key": key, "cache_hit": baseline is not None})
    say(
        f"scenario {index}: obs_noise_std={sigma:g}, {spec.num_samples} trials"
        + (
            f", baseline {key} ({'cached' if baseline else 'computed as a trial beside them'})"
            if spec.baseline
            else ""
        )
    )
    # Save Tune's experiment state often: after a driver crash, resume starts from it.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")
    # Running reports carry no gain, and the baseline's trial reports other keys:
    # Tune's check that every result holds the searcher's metric would stop the sweep.
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    trainable, tune_config, run_config = _make_tuner_parts(
        spec, index, exp_dir, baseline, cache, key
    )
    fit(
        scenario_dir,
        trainable,
        lambda: tune.Tuner(trainable, tune_config=tune_config, run_config=run_config),
        f"scenario {index}",
        say,
    )
    if scenario_finished(spec, exp_dir, index):
        close_orphans(exp_dir, spec, index)
    push_journal(exp_dir)
    if not scenario_finished(spec, exp_dir, index):
        # Tune stops gracefully on Ctrl-C and returns; the experiment state is saved.
        raise SweepInterrupted(
            f"interrupted before every trial finished: `aesweep resume {exp_dir}` continues"
        )
    if spec.baseline and cache.get(key) is None:
        raise SweepError(f"scenario {index}: the baseline trial did not finish; see {scenario_dir}")


def close_orphans(exp_dir: AnyPath, spec: SweepSpec, index: int) -> int:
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


def start_sweep(
    spec_data: dict[str, Any], spec: SweepSpec, storage: AnyPath, say: Printer
) -> AnyPath:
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


def run_experiment(exp_dir: AnyPath, say: Printer) -> dict[str, Any]:
    """Run (or continue) every scenario of the sweep in ``exp_dir``; write the outputs."""
    spec = load_experiment_spec(exp_dir)
    cache = BaselineCache(exp_dir.parent / "baselines")
    pull_journal(exp_dir)
    for index in range(len(spec.scenarios)):
        # Finished: every trial, and the baseline's own trial (it may end last).
        has_baseline = not spec.baseline or (
            cache.get(scenario_baseline_key(exp_dir, spec, index)) is not None
        )
        if scenario_finished(spec, exp_dir, index) and has_baseline:
            say(f"scenario {index}: finished earlier, kept")
            continue
        _run_scenario(spec, index, exp_dir, cache, say)
    summary = write_outputs(exp_dir)
    note = censored_objective_note(spec, summary)
    if note:
        say(note)
    done = confirm.load_confirmation(exp_dir)
    if spec.confirm is not None and not (done and done.get("finished")):
        summary = run_confirm(exp_dir, say)
    return summary


def censored_objective_note(spec: SweepSpec, summary: dict[str, Any]) -> str | None:
    """One line when the objective was censored for most trials: TPE then saw a flat value."""
    metric = spec.objectives[0].metric
    if metric not in ("episodes_to_threshold", "steps_to_threshold"):
        return None
    budget = spec.trial.budget.episodes
    values = [t["metrics"].get(metric) for t in summary["trials"] if t["status"] == "TERMINATED"]
    values = [v for v in values if v is not None]
    if metric == "episodes_to_threshold":
        censored = [v for v in values if v > budget]
    else:
        reached = [t["metrics"].get("reached") for t in summary["trials"]]
        censored = [r for r in reached if r is not None and r < 0.5]
    if not values or 2 * len(censored) <= len(values):
        return None
    return (
        f"note: {metric} was censored (threshold not reached by most seeds) in "
        f"{len(censored)} of {len(values)} trials, so the searcher saw an almost flat "
        "objective: `objective: {metric: auc, mode: max}` carries signal"
    )


def write_outputs(exp_dir: AnyPath) -> dict[str, Any]:
    """summary.json and best.yaml: a candidate the race decided better once there is one;
    else the race's best point estimate, marked undecided; else the search's best."""
    spec = load_experiment_spec(exp_dir)
    summary = summarize(exp_dir)
    confirmation = confirm.load_confirmation(exp_dir)
    summary["confirmed"] = confirmation
    write_json_atomic(exp_dir / SUMMARY_FILE, summary)
    raced = confirmation is not None and confirm.is_race(confirmation)
    best = confirmation.get("best") if confirmation and raced else None
    if confirmation and best is not None:
        write_yaml_atomic(
            exp_dir / BEST_FILE, best["trial_config"], header=best_header(spec, confirmation)
        )
    elif confirmation is not None and not raced:
        pass  # a confirmation from before the race chose best.yaml: keep its choice
    elif confirmation and confirmation["finished"] and summary["best"] is not None:
        counts = confirmation["verdict_counts"]
        write_yaml_atomic(
            exp_dir / BEST_FILE,
            summary["best"]["trial_config"],
            header=(
                f"# not confirmed: the race decided no candidate better than the baseline "
                f"({counts['worse']} worse, {counts['failed']} failed); this is the search's "
                f"best trial of sweep {spec.name!r}, {summary['best']['trial_id']}\n"
            ),
        )
    elif summary["best"] is not None:
        write_yaml_atomic(
            exp_dir / BEST_FILE,
            summary["best"]["trial_config"],
            header=f"# best trial of sweep {spec.name!r}: {summary['best']['trial_id']}\n",
        )
    return summary


def best_header(spec: SweepSpec, confirmation: dict[str, Any]) -> str:
    """best.yaml's first lines: what the race said of this config."""
    best, s = confirmation["best"], confirmation["settings"]
    figure = (
        f"{s['metric']} Δ {confirm.bounds_text(best['decision'])} on {best['seeds']} fresh seeds "
        f"(α {s['alpha']:g} over {len(confirmation['candidates'])} candidates)"
    )
    if confirmation["best_decided"]:
        return (
            f"# decided better than the baseline in the race of sweep {spec.name!r}: trial "
            f"{best['trial_id']} (searched rank {best['rank_searched']}), {figure}\n"
        )
    state = "so far" if not confirmation["finished"] else "in the race"
    return (
        f"# undecided: no candidate decided better than the baseline {state} (sweep "
        f"{spec.name!r}); this is the best point estimate, trial {best['trial_id']}, {figure}\n"
    )


def run_confirm(
    exp_dir: AnyPath, say: Printer, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Race the top configs of each scenario against its baseline on fresh seeds.

    Round by round: every live candidate and its scenario's baseline run on the round's
    seeds as Ray Tune trials side by side (one Tune experiment per round, through
    :func:`fit`, so a round interrupted or hit by a worker's death continues where it
    stopped); then the round's small outputs are kept and every candidate decided
    (:func:`aesweep.confirm.race_state`). Settings not given come from the plan already
    made, else the spec's ``confirm``, else defaults. The race runs under one code
    fingerprint: a continue under other code (or another CPU capability) is refused.
    """
    spec = load_experiment_spec(exp_dir)
    folder = exp_dir / confirm.CONFIRM_DIR
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    plan = confirm.load_plan(exp_dir)
    code = code_fingerprint(spec.trial.scenario.backend)
    if plan is None:
        race = confirm.settings(spec, overrides)
        plan = confirm.make_plan(spec, summarize(exp_dir), race, code)
        write_json_atomic(folder / confirm.PLAN_FILE, plan)
    confirm.check_continue(exp_dir, spec, plan, overrides, code)
    cache = BaselineCache(exp_dir.parent / "baselines")
    rounds = confirm.load_rounds(exp_dir, plan)
    say(f"confirm: {confirm.describe(plan)}; {len(rounds)} of {len(plan['rounds'])} rounds done")
    state = confirm.race_state(spec, plan, rounds)
    write_json_atomic(exp_dir / confirm.CONFIRM_FILE, state)  # `status` shows the race at once
    while not state["finished"]:
        index = len(rounds)
        record = _run_round(spec, exp_dir, plan, index, state["live"], cache, say)
        write_json_atomic(confirm.round_file(exp_dir, index), record)
        rounds.append(record)
        state = confirm.race_state(spec, plan, rounds)
        write_json_atomic(exp_dir / confirm.CONFIRM_FILE, state)
        say(_round_line(state))
    return write_outputs(exp_dir)


def _round_line(state: dict[str, Any]) -> str:
    parts = [
        f"{row['trial_id']} {confirm.verdict_text(row, state['settings']['delta'])} "
        f"{confirm.bounds_text(row['decision'])}"
        for row in state["candidates"]
    ]
    return f"confirm: round {state['rounds_done']} of {state['rounds_planned']} done: " + "; ".join(
        parts
    )


def _run_round(
    spec: SweepSpec,
    exp_dir: AnyPath,
    plan: dict[str, Any],
    index: int,
    live: list[str],
    cache: BaselineCache,
    say: Printer,
) -> dict[str, Any]:
    """Round ``index`` for the ``live`` candidates: each, and their baselines (from the
    cache when there); the round's record of small outputs, or SweepInterrupted.

    Which runs the round's Tune experiment holds is fixed when the round starts
    (``rounds/round-<r>.runs.json``), so a continue restores the same experiment; a
    cached baseline gone from the cache since then runs in an experiment of its own.
    """
    seed = plan["rounds"][index]["seed"]
    lineup_file = exp_dir / confirm.CONFIRM_DIR / confirm.ROUNDS_DIR / f"round-{index}.runs.json"
    if lineup_file.exists():
        lineup = json.loads(lineup_file.read_text())
    else:
        names = confirm.round_runs(plan, live)
        baselines = {ref["run"] for ref in plan["baselines"].values()}
        keys = {n: confirm.round_baseline_key(plan, n, index) for n in names if n in baselines}
        lineup = {
            "runs": names,
            "keys": keys,
            "cached": [n for n, key in keys.items() if cache.get(key) is not None],
        }
        write_json_atomic(lineup_file, lineup)
    names, keys = lineup["runs"], lineup["keys"]
    cached = {n: hit for n in lineup["cached"] if (hit := cache.get(keys[n])) is not None}
    to_run = [n for n in names if n not in lineup["cached"]]
    uncached = [n for n in lineup["cached"] if n not in cached]  # the cache lost them
    say(
        f"confirm: round {index + 1} of {len(plan['rounds'])} (trial seed {seed}): "
        f"{len(names) - len(keys)} candidate(s), {len(keys)} baseline(s), {len(cached)} cached"
    )
    configs = {n: confirm.run_config(plan, n, index).to_dict() for n in names}
    folder = exp_dir / confirm.CONFIRM_DIR
    results: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    for group, name in ((to_run, f"round-{index}"), (uncached, f"round-{index}-uncached")):
        if group:
            done, lost = _fit_runs(spec, folder / name, group, configs, plan["code"], say)
            results |= done
            failed |= lost
    missing = [n for n in names if n not in results and n not in failed and n not in cached]
    if missing:
        raise SweepInterrupted(
            f"race round {index + 1} stopped before {', '.join(missing)} finished: "
            f"`aesweep confirm {exp_dir}` continues it"
        )
    record: dict[str, Any] = {
        "round": index,
        "seed": seed,
        "cpus_per_trial": spec.resources.cpus_per_trial,
        "runs": {},
        "failed": failed,
    }
    for name in names:
        if name in cached:
            record["runs"][name] = {**confirm.small_result(cached[name]), "cached": True}
            continue
        if name not in results:
            continue
        result = results[name]
        change = confirm.code_change(
            plan["code"], result.get("code"), f"round {index + 1}'s {name}"
        )
        if change:
            raise SweepError(f"{change}; its result is not pooled with the race's")
        record["runs"][name] = confirm.small_result(result)
        if name in keys:  # the key for the code that computed it (checked just above)
            cache.put(keys[name], result)
    return record


def _fit_runs(
    spec: SweepSpec,
    folder: AnyPath,
    names: list[str],
    configs: dict[str, dict[str, Any]],
    code: dict[str, Any],
    say: Printer,
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """Run ``names`` side by side as one Tune experiment in ``folder`` (through
    :func:`fit`); their full results, and the reasons of those that failed for good."""
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")  # as the search: a crash loses little
    threads = max(1, int(spec.resources.cpus_per_trial))
    trainable = tune.with_resources(
        tune.with_parameters(
            confirm_trial,
            runs=configs,
            report_every=spec.report_every,
            threads=threads,
            checkpoint_every=spec.checkpoint_every,
            code=code,
        ),
        {"cpu": spec.resources.cpus_per_trial},
    )

    def new_tuner() -> tune.Tuner:
        return tune.Tuner(
            trainable,
            param_space={"run": tune.grid_search(names)},
            tune_config=tune.TuneConfig(max_concurrent_trials=spec.search.max_concurrent),
            run_config=tune.RunConfig(
                name=folder.name,
                storage_path=str(folder.parent),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                verbose=1,
            ),
        )

    grid = fit(folder, trainable, new_tuner, f"confirm {folder.name}", say)
    results, failed = confirm.round_results(folder)
    for i in range(len(grid)):
        result = grid[i]
        name = str((result.config or {}).get("run"))
        if result.error is not None and name not in results and name not in failed:
            say(
                f"confirm: {name} stopped with {type(result.error).__name__}: "
                f"{(str(result.error).splitlines() or [''])[0][:300]}"
            )
    return results, failed
