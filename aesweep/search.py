"""The search on Tune: Optuna's samplers and studies behind Tune's searcher interface,
the paired baseline's trial first, and the Optuna journal kept beside the sweep.

One of the sweep modules that import Ray (with ``sweep.py``, ``cluster.py`` and
``trainable.py``).
"""

from __future__ import annotations

import contextlib
import pickle
import threading
import typing
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from ray.tune.search import Searcher
from ray.tune.search.optuna import OptunaSearch

from aesweep import failpoints
from aesweep.confirm import learnt_value
from aesweep.results import BASELINE_PARAM, JOURNAL_FILE, SweepError, study_name
from aesweep.space import ParamSpec, SweepSpec, grid_points
from aesweep.store import AnyPath, StorePath, local_mirror


def distribution(p: ParamSpec) -> optuna.distributions.BaseDistribution:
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


ORDINAL_ATTR = "aesweep_ordinal"  # an Optuna trial's place in the sequence of suggestions


class OptunaSearcher(OptunaSearch):
    """OptunaSearch that records an errored trial as FAIL in the study, and whose
    suggestions survive a driver's death when its sampler ignores the history.

    Ray's version tells Optuna the last reported value of an errored trial as COMPLETE
    when that value exists (our intermediate reports carry the censored objective).

    ``ordinal`` (a history-independent sampler: random, qmc, grid, seeded): the n-th
    suggestion is the n-th ask of a fresh study with a fresh copy of the sampler, a
    function of (sampler, seed, n) alone. n counts the suggestions in the searcher's
    state, which Tune saves with its trials; so a driver killed and resumed hands out
    the suggestions a calm run would. A suggestion the dead driver had made after that
    save is in the journal, marked with its n: it is taken up again, not asked anew, so
    the study holds each config once.
    """

    journal_home: StorePath | None = None  # the sweep folder in a store: copy there
    ordinal = False
    _suggested = 0  # suggestions made so far (n of the next one)
    _sequence: list[dict[str, Any]]  # the sampler's params, in order, as computed
    _fresh_sampler: bytes = b""  # the sampler as given, pickled: replayed from scratch

    def make_ordinal(self) -> None:
        """Suggest by ordinal (see the class); the study's own sampler is then unused."""
        self.ordinal = True
        self._sequence = []
        self._fresh_sampler = pickle.dumps(self._sampler)

    def _params_at(self, n: int) -> dict[str, Any]:
        if len(self._sequence) <= n:
            verbosity = optuna.logging.get_verbosity()
            optuna.logging.set_verbosity(optuna.logging.WARNING)  # "a new study created"
            try:
                study = optuna.create_study(sampler=pickle.loads(self._fresh_sampler))
                with warnings.catch_warnings():  # a grid asked past its end says so
                    warnings.simplefilter("ignore")
                    self._sequence = [
                        dict(study.ask(fixed_distributions=self._distributions).params)
                        for _ in range(max(n + 1, 2 * len(self._sequence)))
                    ]
            finally:
                optuna.logging.set_verbosity(verbosity)
        return dict(self._sequence[n])

    def _ordinal_trial(self, trial_id: str) -> None:
        n = self._suggested
        study = typing.cast(optuna.Study, self._ot_study)
        states = optuna.trial.TrialState
        for old in study.get_trials(deepcopy=False):
            if old.user_attrs.get(ORDINAL_ATTR) != n or old.state == states.WAITING:
                continue
            # Asked by a driver that died before Tune saved it: take it up again.
            adopted = optuna.Trial(study, old._trial_id)
            self._ot_trials[trial_id] = adopted
            if old.state.is_finished():  # its result is told already (and on disk)
                self._completed_trials.add(trial_id)
            else:  # a kill mid-ask leaves some params unwritten: the enqueued ones fill in
                for name, dist in self._distributions.items():
                    adopted._suggest(name, dist)
            break
        else:
            waiting = study.get_trials(deepcopy=False, states=(states.WAITING,))
            if not any(t.user_attrs.get(ORDINAL_ATTR) == n for t in waiting):
                study.enqueue_trial(self._params_at(n), user_attrs={ORDINAL_ATTR: n})
            self._ot_trials[trial_id] = study.ask(fixed_distributions=self._distributions)
        self._suggested = n + 1

    @property
    def _distributions(self) -> dict[str, optuna.distributions.BaseDistribution]:
        return typing.cast(dict[str, optuna.distributions.BaseDistribution], self._space)

    def _adopt_unknown(self, trial_id: str, result: dict[str, Any] | None) -> bool:
        """Link a trial this searcher never suggested to the study; False if it cannot.

        Tune saves its trials and its searcher at different moments: a driver killed
        between the two leaves a restored trial the restored searcher does not know. Its
        config (in its result) names its params: the dead driver's ask is in the journal
        as a running trial with those params, taken up here (or, if it was told before
        the death, counted as told); without one, a trial with those params is asked."""
        config = (result or {}).get("config")
        if not isinstance(config, dict):
            return False
        params = {k: config[k] for k in self._distributions if k in config}
        if len(params) != len(self._distributions):
            return False
        study = typing.cast(optuna.Study, self._ot_study)
        linked = {t._trial_id for t in self._ot_trials.values()}
        for old in study.get_trials(deepcopy=False):
            if old._trial_id in linked or old.params != params:
                continue
            if old.state == optuna.trial.TrialState.RUNNING:
                self._ot_trials[trial_id] = optuna.Trial(study, old._trial_id)
                return True
            if old.state.is_finished():
                self._ot_trials[trial_id] = optuna.Trial(study, old._trial_id)
                self._completed_trials.add(trial_id)
                return True
        study.enqueue_trial(params)
        self._ot_trials[trial_id] = study.ask(fixed_distributions=self._distributions)
        return True

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        if trial_id not in self._ot_trials and not self._adopt_unknown(trial_id, result):
            # Nothing names its params (an error without a result): Optuna cannot be told,
            # and the sweep must not die of it. Tune keeps the trial and its outcome.
            return
        if error and trial_id in self._ot_trials and trial_id not in self._completed_trials:
            study = typing.cast(optuna.Study, self._ot_study)
            # GridSampler calls study.stop() once the grid is done; Ray ignores it too.
            # (skip_if_finished: a driver that died after telling it, before Tune saved.)
            with contextlib.suppress(RuntimeError):
                study.tell(
                    self._ot_trials[trial_id],
                    state=optuna.trial.TrialState.FAIL,
                    skip_if_finished=True,
                )
            self._completed_trials.add(trial_id)
        else:
            super().on_trial_complete(trial_id, result, error)
        if self.journal_home is not None:
            push_journal(self.journal_home)

    def suggest(self, trial_id: str) -> dict[str, Any] | None:
        if self.ordinal and trial_id not in self._ot_trials and self._space:
            self._ordinal_trial(trial_id)
        suggestion = super().suggest(trial_id)
        # The store's journal is never older than the searcher state Tune saves next.
        if self.journal_home is not None and isinstance(suggestion, dict):
            push_journal(self.journal_home)
        return suggestion

    def save_to_dir(self, checkpoint_dir: str, session_str: str = "default") -> None:
        # Tune has just written its trials' state; the searcher's comes now.
        failpoints.hit("driver-between-saves", completed=len(self._completed_trials))
        super().save_to_dir(checkpoint_dir, session_str)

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


class BaselineFirst(Searcher):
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


def history_independent(spec: SweepSpec) -> bool:
    """Whether the spec's sampler ignores the results so far (its suggestions can be
    made again exactly: :class:`OptunaSearcher`'s ``ordinal``)."""
    return spec.is_grid or spec.search.sampler in ("random", "qmc", "grid")


def sampler(spec: SweepSpec, seed: int) -> optuna.samplers.BaseSampler:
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
    """Make the local journal the longer of it and the store's copy, before a driver
    starts on the sweep: a journal is never rolled back.

    The journal only grows, so of two copies of one sweep's, one extends the other: the
    store's is older when its last upload failed (:func:`push_journal` only warns), and
    its lost tail holds suggestions and results that Tune's saved searcher state refers
    to. The longer is kept on both sides. Two copies that differ before either ends have
    diverged (two drivers, or a copy edited), and the sweep is refused.

    No copy in the store: a new sweep (a local one left by an earlier sweep of the same
    URI is removed), unless a scenario has started already (its Tune state is there),
    when the local journal is the only copy and is kept (and copied up), or the sweep
    cannot go on and is refused.
    """
    if not isinstance(exp_dir, StorePath):
        return
    remote, local = exp_dir / JOURNAL_FILE, journal_file(exp_dir)
    if remote.is_file():
        stored = remote.read_bytes()
        here = local.read_bytes() if local.is_file() else b""
        if here.startswith(stored):  # the store's is older (or the same): keep ours
            if len(here) > len(stored):
                push_journal(exp_dir)
        elif stored.startswith(here):
            remote.download(local)
        else:
            raise SweepError(
                f"{exp_dir}: its Optuna journal ({len(stored)} bytes) and the local copy "
                f"{local} ({len(here)} bytes) differ before either ends; move one away"
            )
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


# ---------------------------------------------------------------------------
# The racing search's sampler: asked between rounds, by the driver, from the plan

RACED_ATTR = "aesweep_config"  # a racing search's config, on its trial in the journal


def propose(
    spec: SweepSpec, scenario: int, configs: list[dict[str, Any]], count: int
) -> list[dict[str, Any]]:
    """The sampler's next ``count`` configs for a racing search's ``scenario``.

    ``configs``: every config of the scenario so far, in proposal order, each with its
    ``params`` and ``value`` (its mean Δ over all its seeds when it stopped; None while
    it runs). A grid: its points in a permutation seeded by (search seed, scenario), each
    once. Else the n-th proposal is an ask of a fresh sampler seeded by (search seed,
    scenario, n, k), the first k that gives a config not tried yet (:func:`_ask_new`),
    on a study that holds those configs (stopped ones COMPLETE with their
    value, running ones and this call's earlier proposals RUNNING): a function of the
    plan alone, so a resumed driver proposes what the calm one did. The value the
    sampler learns from is the mean Δ over every seed the config ran, more seeds for the
    promising ones."""
    if spec.is_grid:  # every point once, in an order seeded per scenario
        points = grid_points(spec)
        order = np.random.default_rng([spec.search.seed, scenario]).permutation(len(points))
        start = len(configs)
        return [dict(points[int(i)]) for i in order[start : start + count]]
    distributions = {p.path: distribution(p) for p in spec.space}
    known = [dict(c) for c in configs]
    out: list[dict[str, Any]] = []
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # "a new study created"
    try:
        for _ in range(count):
            params = _ask_new(spec, scenario, known, distributions)
            out.append(params)
            known.append({"params": params, "value": None})
    finally:
        optuna.logging.set_verbosity(verbosity)
    return out


ASKS_FOR_A_NEW_CONFIG = 20  # then a repeat is taken (a space of few configs, all tried)


def _ask_new(
    spec: SweepSpec,
    scenario: int,
    known: list[dict[str, Any]],
    distributions: dict[str, optuna.distributions.BaseDistribution],
) -> dict[str, Any]:
    """One proposal: ask k of the n-th, from a sampler seeded by (search seed, scenario,
    n, k), until it is a config not in ``known`` (a random startup repeats one often in a
    small discrete space), at most ASKS_FOR_A_NEW_CONFIG times."""
    n = len(known)
    tried = [c["params"] for c in known]
    params: dict[str, Any] = {}
    for k in range(ASKS_FOR_A_NEW_CONFIG):
        seed = int(np.random.SeedSequence([spec.search.seed, scenario, n, k]).generate_state(1)[0])
        study = optuna.create_study(direction="maximize", sampler=sampler(spec, seed))
        for c in known:
            done = c.get("value") is not None
            study.add_trial(
                optuna.trial.create_trial(
                    params=c["params"],
                    distributions=distributions,
                    value=float(c["value"]) if done else None,
                    state=optuna.trial.TrialState.COMPLETE
                    if done
                    else optuna.trial.TrialState.RUNNING,
                )
            )
        with warnings.catch_warnings():  # a multivariate TPE says it is experimental
            warnings.simplefilter("ignore")
            params = dict(study.ask(fixed_distributions=distributions).params)
        if params not in tried:
            break
    return params


def record_stopped(exp_dir: AnyPath, spec: SweepSpec, state: dict[str, Any]) -> int:
    """Each stopped config of a racing search as a COMPLETE trial of its scenario's study
    in the sweep's Optuna journal (for optuna-dashboard), once: its value the mean Δ
    over all its seeds, its intermediate values the mean Δ after each round. Returns
    how many were added."""
    storage = journal_storage(exp_dir)
    distributions = {p.path: distribution(p) for p in spec.space}
    per_round = int(state["settings"]["round_seeds"])
    added = 0
    for scenario in range(len(spec.scenarios)):
        rows = [
            r
            for r in state["candidates"]
            if r["scenario"] == scenario and not r["live"] and r["seeds"] > 0
        ]
        if not rows:
            continue
        study = optuna.create_study(
            study_name=study_name(spec.name, scenario),
            storage=storage,
            direction="maximize",
            load_if_exists=True,
        )
        there = {t.user_attrs.get(RACED_ATTR) for t in study.get_trials(deepcopy=False)}
        for row in sorted(rows, key=lambda r: r["rank_searched"]):
            if row["trial_id"] in there:
                continue
            deltas = row["deltas"]
            steps = range(per_round, len(deltas) + 1, per_round)
            study.add_trial(
                optuna.trial.create_trial(
                    params=row["params"],
                    distributions=distributions,
                    value=learnt_value(row),
                    intermediate_values={k: float(np.mean(deltas[:k])) for k in steps},
                    user_attrs={
                        RACED_ATTR: row["trial_id"],
                        "verdict": row["verdict"],
                        "seeds": row["seeds"],
                    },
                )
            )
            added += 1
    if added and isinstance(exp_dir, StorePath):
        push_journal(exp_dir)
    return added
