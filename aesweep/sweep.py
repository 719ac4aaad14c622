"""Sweeps on Ray Tune with Optuna: one Tuner per scenario, paired baselines, outputs.

One of the sweep modules that import Ray (with ``cluster.py``: the connection, ``search.py``:
Optuna behind Tune, and ``trainable.py``). The experiment folder::

    DIR/NAME/spec.yaml            the sweep spec as given (resume reloads it)
    DIR/NAME/optuna.journal       the Optuna studies (one per scenario); optuna-dashboard
    DIR/NAME/scenario-<i>/        Ray Tune's experiment for scenario i
    DIR/NAME/summary.json         every trial, the best, baselines, gains
    DIR/NAME/best.yaml            the best trial as a trial config for `aesweep trial`
    DIR/baselines/<key>.json      baseline cache, shared by every sweep under DIR
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

import optuna
import pyarrow.fs
import ray
from ray import tune
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
from ray.tune.search import ConcurrencyLimiter, Searcher

from aesweep import confirm, failpoints, tracking, tunefiles
from aesweep.fingerprint import code_fingerprint, kernel_digests, same_code
from aesweep.jsonio import write_json_atomic, write_yaml_atomic
from aesweep.results import (
    BEST_FILE,
    SPEC_FILE,
    SUMMARY_FILE,
    BaselineCache,
    SweepError,
    SweepInterrupted,
    baseline_key,
    baseline_meta,
    baseline_meta_file,
    load_experiment_spec,
    retry_line,
    scenario_baseline_key,
    scenario_finished,
    scenario_folder,
    study_name,
    summarize,
)
from aesweep.search import (
    BaselineFirst,
    OptunaSearcher,
    distribution,
    history_independent,
    journal_storage,
    propose,
    pull_journal,
    push_journal,
    record_stopped,
    sampler,
)
from aesweep.space import SweepSpec
from aesweep.store import OUTAGE_PATIENCE_S, AnyPath, StorePath, tune_storage
from aesweep.trainable import confirm_trial, train_trial

Printer = Callable[[str], None]

# Objectives that cannot be scored before the baseline has finished.
NEEDS_BASELINE = ("gain", "probability_of_improvement")
# Times a scenario is restored in-process after Ray killed a trial's worker.
MAX_RESTORES = 3


class _NoTunerRestoreHint(logging.Filter):
    """Drop Tune's "Resume experiment with: Tuner.restore(...)" on an interrupt: a user
    continues with ``aesweep resume`` (or ``confirm``), which aesweep prints instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Tuner.restore(" not in record.getMessage()


logging.getLogger("ray.tune.tune").addFilter(_NoTunerRestoreHint())


class _NoMetricsOfUnreportedTrials(logging.Filter):
    """Drop Tune's "Failed to fetch metrics … FileNotFoundError" for a trial that started
    but never reported (an interrupt just after it began): aesweep reads the trials' state
    itself, and such a trial is run again on resume."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not ("Failed to fetch metrics" in message and "FileNotFoundError" in message)


logging.getLogger("ray.tune.analysis.experiment_analysis").addFilter(_NoMetricsOfUnreportedTrials())


class _SlowSaveInOneLine(logging.Filter):
    """Tune warns every second while its experiment state takes long to save (a store
    that does not answer); say it once per slow save, in aesweep's words."""

    def __init__(self) -> None:
        super().__init__()
        self.said = False

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "Saving the experiment state" not in message:
            return True
        if not self.said:
            self.said = True
            seconds = message.split("already taken ")[-1].split(" seconds")[0]
            print(
                f"aesweep: the store is slow to answer: Tune's saved state has waited "
                f"{seconds} s so far; the sweep waits for it (each request is retried for "
                f"about 200 s, aesweep's own reads and writes for {OUTAGE_PATIENCE_S:.0f} s)",
                flush=True,
            )
        return False


logging.getLogger("ray.tune.execution.experiment_state").addFilter(_SlowSaveInOneLine())


def _make_tuner_parts(
    spec: SweepSpec,
    index: int,
    exp_dir: AnyPath,
    baseline: dict[str, Any] | None,
    cache: BaselineCache,
    key: str,
    numerics_kernels: dict[str, str],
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
            numerics_kernels=numerics_kernels,
        ),
        {"cpu": spec.resources.cpus_per_trial},
    )
    metrics = [o.metric for o in spec.objectives]
    modes: list[str] = [o.mode for o in spec.objectives]
    single = len(metrics) == 1
    searcher = OptunaSearcher(
        space={p.path: distribution(p) for p in spec.space},
        metric=metrics[0] if single else metrics,
        mode=modes[0] if single else modes,
        sampler=sampler(spec, spec.search.seed + index),
        study_name=study_name(spec.name, index),
        storage=journal_storage(exp_dir),
    )
    if history_independent(spec):
        searcher.make_ordinal()
    if isinstance(exp_dir, StorePath):
        searcher.journal_home = exp_dir
        push_journal(exp_dir)  # the new study, before Tune saves a state that names it
    limited: Searcher = ConcurrencyLimiter(searcher, max_concurrent=spec.search.max_concurrent)
    computes_baseline = spec.baseline and baseline is None
    if computes_baseline:
        hold = any(o.metric in NEEDS_BASELINE for o in spec.objectives)
        limited = BaselineFirst(limited, hold=hold)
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
        **tune_storage(exp_dir),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
        failure_config=tune.FailureConfig(max_failures=spec.max_failures),
        verbose=1,
        callbacks=[KeepTuneStateWhole(), *tracker_callbacks(spec, exp_dir)],
    )
    return trainable, tune_config, run_config


class KeepTuneStateWhole(tune.Callback):
    """Keep Tune's last save whole in the experiment folder (:func:`aesweep.tunefiles.keep`),
    so that a driver killed while Tune copies its state there can still be resumed."""

    def __init__(self) -> None:
        self.last: Any = None
        self.warned = False

    def on_step_end(self, iteration: int, trials: list[Any], **info: Any) -> None:
        # After Tune's save in the same step, on the thread that saves: its staging
        # folder is whole. The folder is read from Tune's storage, not kept in the
        # callback, which Tune pickles with the experiment and restores elsewhere.
        if not trials:
            return
        storage = trials[0].storage
        if not isinstance(storage.storage_filesystem, pyarrow.fs.LocalFileSystem):
            return  # (an object store's uploads are whole or absent)
        try:
            self.last = tunefiles.keep(
                Path(storage.experiment_driver_staging_path),
                Path(storage.experiment_fs_path),
                self.last,
            )
        except OSError as err:  # (a full disk): Tune's own save only logs it, as here
            if not self.warned:
                print(f"aesweep: warning: could not keep Tune's saved state: {err}")
                self.warned = True

    def on_experiment_end(self, trials: list[Any], **info: Any) -> None:
        self.on_step_end(0, trials)  # Tune's last save comes after its last step


class _TellMLflow(tune.Callback):
    """Each trial to MLflow as it finishes (the driver's; what a dead driver missed is
    told when the sweep's outputs are next written)."""

    def __init__(self, spec: SweepSpec, exp_dir: AnyPath) -> None:
        self.spec, self.exp_dir = spec, exp_dir

    def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
        # Never the trial's failure: Tune would retry a finished trial for a tracker's
        # outage. What is not told now is told when the outputs are next written.
        tracking.sync_or_warn(self.exp_dir, self.spec, summarize(self.exp_dir))


def tracker_callbacks(spec: SweepSpec, exp_dir: AnyPath) -> list[tune.Callback]:
    """Tune callbacks for the spec's trackers: MLflow's, and W&B's own Tune callback."""
    callbacks: list[tune.Callback] = []
    if spec.tracking.mlflow is not None:
        callbacks.append(_TellMLflow(spec, exp_dir))
    wandb = spec.tracking.wandb
    if wandb is not None:
        from ray.air.integrations.wandb import WandbLoggerCallback

        # The run files in the sweep folder (an s3:// sweep: W&B's own ./wandb).
        where: dict[str, Any] = {} if isinstance(exp_dir, StorePath) else {"dir": str(exp_dir)}
        if wandb.mode != "online":  # (Ray's callback asks for an API key unless it reads
            os.environ["WANDB_MODE"] = wandb.mode  # this mode from the environment)
        callbacks.append(
            WandbLoggerCallback(
                project=wandb.project or spec.name, group=spec.name, mode=wandb.mode, **where
            )
        )
    return callbacks


# ---------------------------------------------------------------------------
# Running


class _WithoutTuneHint(io.TextIOBase):
    """The driver's stdout without Tune's TensorBoard hint, which names its own staging
    folder under /tmp/ray; `run` and `resume` end by naming the sweep folder instead."""

    HINT = "To visualize your results with TensorBoard"

    def __init__(self, out: TextIO) -> None:
        self.out, self.pending = out, ""
        self.lock = threading.Lock()  # Ray's log thread prints worker lines here too

    def write(self, text: str) -> int:
        with self.lock:
            self.pending += text
            *lines, self.pending = self.pending.split("\n")
            for line in lines:
                if not line.startswith(self.HINT):
                    self.out.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.out.flush()

    def isatty(self) -> bool:
        return self.out.isatty()

    def fileno(self) -> int:
        return self.out.fileno()

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return self.out.encoding


@contextlib.contextmanager
def _without_tune_hint() -> Iterator[None]:
    filtered = _WithoutTuneHint(sys.stdout)
    try:
        with contextlib.redirect_stdout(filtered):
            yield
    finally:
        filtered.out.write(filtered.pending)  # a last line with no newline yet


def fit(
    folder: AnyPath, trainable: Any, new_tuner: Callable[[], tune.Tuner], what: str, say: Printer
) -> tune.ResultGrid:
    """Run a Tune experiment to its end: restored from ``folder`` when Tune saved its state
    there (a resume), else new; carried on from the saved state after Ray killed a worker.

    The one path for the search's scenarios and the race's rounds alike.
    """
    for restores in range(MAX_RESTORES + 1):
        try:  # (a driver killed while Tune copied its state there)
            for mended in tunefiles.mend(folder):
                say(mended)
        except tunefiles.TuneStateError as err:
            raise SweepError(str(err)) from None
        if (folder / tunefiles.TUNER_FILE).exists():
            storage = tune_storage(folder)
            tuner = tune.Tuner.restore(
                storage["storage_path"],
                trainable,
                resume_unfinished=True,
                resume_errored=True,
                storage_filesystem=storage.get("storage_filesystem"),
            )
        else:
            tuner = new_tuner()
        try:
            with _without_tune_hint():
                grid = tuner.fit()
            line = retry_line(folder, what)
            if line:  # Tune's table above heads them "errored": say how they ended
                say(line)
            return grid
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


def _concurrency_line(spec: SweepSpec, computes_baseline: bool) -> str:
    """What runs at once: ``max_concurrent`` searched trials, the baseline's own trial
    beside them while it runs (it is not counted), and the CPUs that takes of Ray's."""
    at_once = spec.search.max_concurrent + (1 if computes_baseline else 0)
    cpus = at_once * spec.resources.cpus_per_trial
    have = float(ray.cluster_resources().get("CPU", 0.0))
    beside = " + the baseline's trial beside them" if computes_baseline else ""
    limit = (
        f", so at most {int(have // spec.resources.cpus_per_trial)} at once" if cpus > have else ""
    )
    return (
        f"  up to {spec.search.max_concurrent} searched trial(s) at once{beside}: "
        f"{cpus:g} CPUs of the {have:g} Ray has{limit}"
    )


def _run_scenario(
    spec: SweepSpec, index: int, exp_dir: AnyPath, cache: BaselineCache, say: Printer
) -> None:
    sigma = spec.scenarios[index]
    base = spec.scenario_trial(sigma)
    scenario_dir = scenario_folder(exp_dir, index)
    # The key recorded when the sweep started: a resume pairs with the same baseline.
    recorded = baseline_meta(exp_dir, index)
    key = recorded.get("key") or baseline_key(base)
    # What the kernels computed when the key was made: a resume elsewhere must compute
    # alike, or its baseline would go into the cache under a key that is not its own.
    numerics_kernels = recorded.get("numerics_kernels") or kernel_digests()
    baseline = cache.get(key) if spec.baseline else None
    if spec.baseline and not recorded:
        write_json_atomic(
            baseline_meta_file(exp_dir, index),
            {"key": key, "cache_hit": baseline is not None, "numerics_kernels": numerics_kernels},
        )
    say(
        f"scenario {index}: obs_noise_std={sigma:g}, {spec.num_samples} trials"
        + (
            f", baseline {key} ({'cached' if baseline else 'computed as a trial beside them'})"
            if spec.baseline
            else ""
        )
    )
    say(_concurrency_line(spec, computes_baseline=spec.baseline and baseline is None))
    # Save Tune's experiment state often: after a driver crash, resume starts from it.
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")
    # Running reports carry no gain, and the baseline's trial reports other keys:
    # Tune's check that every result holds the searcher's metric would stop the sweep.
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    trainable, tune_config, run_config = _make_tuner_parts(
        spec, index, exp_dir, baseline, cache, key, numerics_kernels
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
    study = optuna.load_study(
        study_name=study_name(spec.name, index), storage=journal_storage(exp_dir)
    )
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
    if spec.is_racing_search:  # the search is a race: no Tune experiment per scenario
        return run_racing_search(exp_dir, say)
    for index in range(0 if spec.is_race else len(spec.scenarios)):  # a race spec: no search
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
    """summary.json and best.yaml (:func:`aesweep.confirm.best_choice`): a candidate the
    race decided better; else, in a race, the baseline; else the search's best."""
    spec = load_experiment_spec(exp_dir)
    summary = summarize(exp_dir)
    confirmation = confirm.load_confirmation(exp_dir)
    summary["confirmed"] = confirmation
    write_json_atomic(exp_dir / SUMMARY_FILE, summary)
    choice = confirm.best_choice(spec, confirmation, summary["best"])
    if choice is not None:
        write_yaml_atomic(exp_dir / BEST_FILE, choice.config, header=choice.header)
    tracking.sync_or_warn(exp_dir, spec, summary)  # (once each; an outage only warns)
    return summary


def run_confirm(
    exp_dir: AnyPath,
    say: Printer,
    overrides: dict[str, Any] | None = None,
    adopt_code: bool = False,
    candidates_file: str | None = None,
) -> dict[str, Any]:
    """Race the top configs of each scenario (or those ``candidates_file`` lists)
    against its baseline on fresh seeds.

    Round by round: every live candidate and its scenario's baseline run on the round's
    seeds as Ray Tune trials side by side (one Tune experiment per round, through
    :func:`fit`, so a round interrupted or hit by a worker's death continues where it
    stopped); then the round's small outputs are kept and every candidate decided
    (:func:`aesweep.confirm.race_state`). Settings not given come from the plan already
    made, else the spec's ``confirm``, else defaults. The race runs under one code
    fingerprint: a continue under other code (or another CPU capability) is refused,
    unless ``adopt_code``: then a kept candidate and a kept baseline are run again under
    this code first, and the race goes on under it only if they give the stored numbers.
    """
    spec = load_experiment_spec(exp_dir)
    if spec.is_racing_search:
        raise SweepError(
            f"{exp_dir} is a racing search: its search is the race; `aesweep resume "
            f"{exp_dir}` continues it"
        )
    folder = exp_dir / confirm.CONFIRM_DIR
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    plan = confirm.load_plan(exp_dir)
    code = code_fingerprint(spec.trial.scenario.backend)
    if plan is None:
        summary = summarize(exp_dir)
        chosen = confirm.listed_in_file(candidates_file, spec, summary) if candidates_file else None
        race = confirm.settings(spec, overrides, None if chosen is None else len(chosen))
        plan, earlier = confirm.new_plan(
            exp_dir, lambda earlier: confirm.make_plan(spec, summary, race, code, earlier, chosen)
        )
        if earlier:
            sweeps = sorted({e["sweep"] for e in earlier})
            say(
                f"confirm: races under {exp_dir.parent} before this one ({', '.join(sweeps)}): "
                "their seeds are skipped, so this race's data are fresh"
            )
    confirm.check_continue(exp_dir, spec, plan, overrides, code, adopting=adopt_code)
    plan = _with_numerics(exp_dir, plan, code, say)
    confirm.record_race(exp_dir, plan)  # (a continue writes it again if a crash lost it)
    if "rule_sha256" not in plan:  # a plan from before rules were recorded: from now on
        plan = {**plan, "rule_sha256": confirm.plan_rule(plan)}
        write_json_atomic(folder / confirm.PLAN_FILE, plan)
        say(
            f"confirm: the plan recorded no race rule; it records this install's now "
            f"({plan['rule_sha256'][:12]}), and a continue under another is refused"
        )
    extended = confirm.extended_plan(plan, overrides)
    if extended is not None:  # check_continue allowed it: within the plan's ceiling
        plan = extended
        write_json_atomic(folder / confirm.PLAN_FILE, plan)
        say(
            f"confirm: extended to {plan['settings']['max_seeds']} seeds, within the "
            f"{confirm.plan_ceiling(plan)} its α is spent over"
        )
    if adopt_code and not same_code(plan["code"], code):
        plan = _adopt_code(spec, exp_dir, plan, code, say)
    cache = BaselineCache(exp_dir.parent / "baselines")
    rounds = confirm.load_rounds(exp_dir, plan)
    say(
        f"confirm: {confirm.describe(plan)}; {len(rounds)} of {confirm.planned_rounds(plan)} "
        "rounds done"
    )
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
        failpoints.hit("race-between-rounds", round=len(rounds))
    return write_outputs(exp_dir)


def _with_numerics(
    exp_dir: AnyPath, plan: dict[str, Any], code: dict[str, Any], say: Printer
) -> dict[str, Any]:
    """The plan, with this host's kernel numerics if it recorded none (written, said)."""
    upgraded = confirm.with_numerics(plan, code)
    if upgraded is None:
        return plan
    write_json_atomic(exp_dir / confirm.CONFIRM_DIR / confirm.PLAN_FILE, upgraded)
    say(
        f"confirm: the plan recorded its CPU capability ({plan['code'].get('cpu_capability')}) "
        f"but not what its kernels compute; it records this host's numerics now "
        f"({code['numerics']}), and later runs must compute alike"
    )
    return upgraded


def run_racing_search(exp_dir: AnyPath, say: Printer) -> dict[str, Any]:
    """Run (or continue) a racing search (``search.race``, :mod:`aesweep.racing`).

    Round by round: the sampler proposes new configs to fill the pool (from the plan
    alone, :func:`aesweep.search.propose`; written to the plan before the round runs);
    the live configs and each scenario's baseline run on the round's fresh seeds as one
    Tune experiment, exactly as a race's round (:func:`_run_round`); then every config
    that ran is decided, the policy says who goes on, and the stopped configs are told
    to the Optuna journal. A resume continues from ``confirm/plan.json`` and the rounds
    kept, taking the steps a calm run takes.
    """
    spec = load_experiment_spec(exp_dir)
    folder = exp_dir / confirm.CONFIRM_DIR
    code = code_fingerprint(spec.trial.scenario.backend)
    plan = confirm.load_plan(exp_dir)
    if plan is None:
        plan, _ = confirm.new_plan(
            exp_dir, lambda earlier: confirm.make_search_plan(spec, code, earlier)
        )
    confirm.check_continue(exp_dir, spec, plan, {}, code)
    confirm.check_search_continue(exp_dir, plan)
    plan = _with_numerics(exp_dir, plan, code, say)
    confirm.record_race(exp_dir, plan)
    cache = BaselineCache(exp_dir.parent / "baselines")
    rounds = confirm.load_rounds(exp_dir, plan)
    say(f"racing search: {confirm.describe(plan)}; {len(rounds)} round(s) done")
    while True:
        state = confirm.race_state(spec, plan, rounds)
        write_json_atomic(exp_dir / confirm.CONFIRM_FILE, state)
        record_stopped(exp_dir, spec, state)
        if state["finished"]:
            break
        index = len(rounds)
        before = plan
        plan, live = confirm.plan_round(spec, plan, state, index, propose)
        if plan is not before:
            write_json_atomic(folder / confirm.PLAN_FILE, plan)  # before the round runs
            state = confirm.race_state(spec, plan, rounds)  # `status` shows the new configs
            write_json_atomic(exp_dir / confirm.CONFIRM_FILE, state)
        new = [c["run"] for c in plan["candidates"] if c["joined"] == index]
        if live:
            record = _run_round(spec, exp_dir, plan, index, live, cache, say)
        else:  # every proposal a config tried already: a round that runs nothing
            record = {
                "round": index,
                "seed": plan["rounds"][index]["seed"],
                "runs": {},
                "failed": {},
            }
        write_json_atomic(confirm.round_file(exp_dir, index), record)
        rounds.append(record)
        after = confirm.race_state(spec, plan, rounds)
        say(_search_round_line(after, new, record))
        failpoints.hit("race-between-rounds", round=len(rounds))
    return write_outputs(exp_dir)


def _search_round_line(state: dict[str, Any], new: list[str], record: dict[str, Any]) -> str:
    """One line after a racing search's round: each config that ran in it."""
    delta = state["settings"]["delta"]
    names = {*record["runs"], *record.get("failed", {})}
    ran = [r for r in state["candidates"] if r["run"] in names]
    parts = [
        f"{row['trial_id']}{' (new)' if row['run'] in new else ''} "
        f"{confirm.verdict_text(row, delta)} {confirm.bounds_text(row['decision'], delta)} "
        f"on {row['seeds']} seeds"
        for row in sorted(ran, key=lambda r: r["rank_searched"])
    ]
    tried = sum(state["search"]["tried"].values())
    return f"racing search: round {state['rounds_done']} done ({tried} config(s) tried): " + (
        "; ".join(parts) or "nothing ran"
    )


def _adopt_code(
    spec: SweepSpec, exp_dir: AnyPath, plan: dict[str, Any], code: dict[str, Any], say: Printer
) -> dict[str, Any]:
    """Run a kept candidate and a kept baseline again under ``code``, side by side; the
    plan under it when both give the kept numbers as stored, else SweepError (and the
    plan stays as it was)."""
    folder = exp_dir / confirm.CONFIRM_DIR
    in_flight = len(confirm.load_rounds(exp_dir, plan))
    for name in (f"round-{in_flight}", f"round-{in_flight}-uncached"):
        if (folder / name).exists():  # its checkpoints and results are the old code's
            raise SweepError(
                f"{folder / name} holds round {in_flight + 1} in flight under the race's "
                "code: finish it first, or remove that folder (its kept runs stay), to adopt"
            )
    checks = confirm.adoption_checks(exp_dir, plan)
    change = confirm.code_change(plan["code"], code, "this install")
    names = {f"round-{r}.{name}": (r, name, kept) for r, name, kept in checks}
    say(
        f"confirm: {change}; running {', '.join(names)} again under it before the race "
        f"adopts it (they took {max(k['timing']['wall_s'] for *_, k in checks) / 60:.0f} min)"
    )
    key = json.dumps({"code": code, "checks": sorted(names)}, sort_keys=True)
    check_dir = folder / f"adopt-{hashlib.sha256(key.encode()).hexdigest()[:12]}"
    configs = {n: confirm.run_config(plan, name, r).to_dict() for n, (r, name, _) in names.items()}
    done, lost = _fit_runs(spec, check_dir, list(names), configs, code, say)
    for n, (r, name, kept) in names.items():
        if n not in done:
            raise SweepError(
                f"the check of this install's code stopped ({lost.get(n, 'unfinished')}): "
                "the race is unchanged"
            )
        if not same_code(done[n].get("code") or {}, code):
            raise SweepError(f"{check_dir}: {n} ran under other code than this install's")
        differs = confirm.numbers_differ(kept, confirm.small_result(done[n]))
        if differs:
            raise SweepError(
                f"this install's code gives other numbers than the race's for round {r + 1}'s "
                f"{name} (first in {differs}): continue the race from the commit it started on"
            )
    at = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    plan = confirm.adopt_code(plan, code, [(r, name) for r, name, _ in checks], at)
    confirm.load_rounds(exp_dir, plan)  # every round still poolable under it
    write_json_atomic(folder / confirm.PLAN_FILE, plan)
    say(f"confirm: {', '.join(names)} came out the same as stored: the race adopts this code")
    return plan


def _round_line(state: dict[str, Any]) -> str:
    parts = [
        f"{row['trial_id']} {confirm.verdict_text(row, state['settings']['delta'])} "
        f"{confirm.bounds_text(row['decision'], state['settings']['delta'])}"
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
    # A cached baseline gets the code check a fresh result gets: one computed under
    # other baseline code (a foreign or stale cache entry) is run again here instead.
    cached = {
        n: hit
        for n in lineup["cached"]
        if (hit := cache.get(keys[n])) is not None
        and confirm.pooled_code_change(plan, hit.get("code"), n, baseline=True) is None
    }
    folder = exp_dir / confirm.CONFIRM_DIR
    # Runs kept as they finished: a round continued elsewhere (no Tune folder of it
    # there) runs only the others; here, Tune's restored experiment knows them finished.
    kept, kept_failed = confirm.saved_runs(exp_dir, plan, index)
    fresh = not (folder / f"round-{index}").exists()
    to_run = [
        n
        for n in names
        if n not in lineup["cached"] and not (fresh and (n in kept or n in kept_failed))
    ]
    uncached = [n for n in lineup["cached"] if n not in cached]  # the cache lost them
    what = (
        f"racing search: round {index + 1}"
        if confirm.is_search_plan(plan)
        else f"confirm: round {index + 1} of {confirm.planned_rounds(plan)}"
    )
    say(
        f"{what} (trial seed {seed}): {len(names) - len(keys)} candidate(s), "
        f"{len(keys)} baseline(s), {len(cached)} cached"
    )
    configs = {n: confirm.run_config(plan, n, index).to_dict() for n in names}
    results: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = dict(kept_failed)
    for group, name in ((to_run, f"round-{index}"), (uncached, f"round-{index}-uncached")):
        if group:
            with _keeping_finished_runs(exp_dir, index, folder / name):
                done, lost = _fit_runs(spec, folder / name, group, configs, plan["code"], say)
            confirm.save_finished_runs(exp_dir, index, done, lost)
            results |= done
            failed |= lost
    kept = {n: run for n, run in kept.items() if n not in results}  # small results only
    missing = [
        n
        for n in names
        if n not in results and n not in failed and n not in cached and n not in kept
    ]
    if missing:
        how = "resume" if confirm.is_search_plan(plan) else "confirm"
        raise SweepInterrupted(
            f"race round {index + 1} stopped before {', '.join(missing)} finished: "
            f"`aesweep {how} {exp_dir}` continues it"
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
        if name in kept:  # finished in an earlier try of this round, kept small
            record["runs"][name] = kept[name]
            continue
        if name not in results:
            continue
        result = results[name]
        change = confirm.pooled_code_change(
            plan, result.get("code"), f"round {index + 1}'s {name}", baseline=name in keys
        )
        if change:
            raise SweepError(f"{change}; its result is not pooled with the race's")
        record["runs"][name] = confirm.small_result(result)
        if name in keys:  # the key for the code that computed it (checked just above)
            cache.put(confirm.round_baseline_key(plan, name, index, result["code"]), result)
    return record


KEEP_EVERY_S = 5.0  # a pass lists the round's folder and reads only runs newly finished


@contextlib.contextmanager
def _keeping_finished_runs(exp_dir: AnyPath, index: int, round_dir: AnyPath) -> Iterator[None]:
    """While a round's Tune experiment runs, keep each run's small result as it finishes
    (every KEEP_EVERY_S), so a session's end or a lost machine costs only the runs in
    flight."""
    stop = threading.Event()

    def keep() -> None:
        while not stop.wait(KEEP_EVERY_S):
            try:
                kept = set().union(*confirm.saved_runs_names(exp_dir, index))
                done = confirm.round_results(round_dir, skip=kept)
                confirm.save_finished_runs(exp_dir, index, *done)
            except (OSError, ValueError):  # a result being written: the next pass has it
                continue

    thread = threading.Thread(target=keep, name="aesweep-keep-runs", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=60)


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
                **tune_storage(folder.parent),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                verbose=1,
                callbacks=[KeepTuneStateWhole()],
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
