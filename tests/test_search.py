"""Suggestions that survive a driver's death (OptunaSearcher's ordinal mode), in process."""

from __future__ import annotations

import pickle

import optuna
import pytest
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

from aesweep.search import ORDINAL_ATTR, OptunaSearcher

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

SPACES = {
    "random": {"a": IntDistribution(2, 8), "b": FloatDistribution(1e-6, 1e-2, log=True)},
    "qmc": {"a": IntDistribution(2, 8), "b": FloatDistribution(1e-6, 1e-2, log=True)},
    "grid": {"a": CategoricalDistribution([2, 4, 6]), "b": CategoricalDistribution([0.1, 0.2])},
}


def make(kind: str, seed: int = 3) -> OptunaSearcher:
    if kind == "grid":
        sampler: optuna.samplers.BaseSampler = optuna.samplers.GridSampler(
            {"a": [2, 4, 6], "b": [0.1, 0.2]}, seed=seed
        )
    elif kind == "qmc":
        sampler = optuna.samplers.QMCSampler(seed=seed)
    else:
        sampler = optuna.samplers.RandomSampler(seed=seed)
    searcher = OptunaSearcher(space=SPACES[kind], metric="m", mode="max", sampler=sampler)
    searcher.make_ordinal()
    return searcher


@pytest.mark.parametrize("kind", ["random", "qmc", "grid"])
def test_a_resumed_searcher_suggests_what_a_calm_one_does(kind: str) -> None:
    calm = make(kind)
    calm_suggestions = [calm.suggest(f"t{i}") for i in range(6)]
    assert len({str(s) for s in calm_suggestions}) == 6  # they differ: a real sequence

    # A driver that dies: Tune saved the searcher after 2 suggestions; the driver then made
    # 2 more (one finished and told), which are in the journal but not in Tune's state.
    dying = make(kind)
    first = [dying.suggest(f"u{i}") for i in range(2)]
    saved = pickle.dumps(dying.__dict__)
    for i in (2, 3):
        dying.suggest(f"u{i}")
    dying.on_trial_complete("u2", {"m": 1.0})
    study = dying._ot_study

    resumed = make(kind)
    resumed.__dict__.update(pickle.loads(saved))
    resumed._ot_study = study  # the journal, as the restored searcher reloads it
    again = first + [resumed.suggest(f"v{i}") for i in range(2, 6)]
    assert again == calm_suggestions
    # Each config once in the study: the two made after the save were taken up again.
    assert len(study.trials) == 6
    assert sorted(t.user_attrs[ORDINAL_ATTR] for t in study.trials) == list(range(6))
    assert len({str(t.params) for t in study.trials}) == 6


def test_a_different_seed_suggests_otherwise() -> None:
    a, b = make("random", seed=3), make("random", seed=4)
    assert [a.suggest(f"t{i}") for i in range(3)] != [b.suggest(f"t{i}") for i in range(3)]


def test_a_trial_told_failed_before_the_driver_died_is_not_told_again() -> None:
    """The resumed driver reruns it, it fails again at once (diverged.txt), and the
    second FAIL must not stop the sweep."""
    searcher = make("random")
    searcher.suggest("t0")
    study = searcher._ot_study
    study.tell(searcher._ot_trials["t0"], state=optuna.trial.TrialState.FAIL)
    searcher.on_trial_complete("t0", error=True)  # raised ValueError before
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL]


def test_a_restored_trial_the_restored_searcher_never_suggested_is_told_once() -> None:
    """Tune saved the trial but not yet the searcher when the driver died (seen in CI:
    KeyError in OptunaSearch.on_trial_complete, and the resumed sweep crashed)."""
    space = SPACES["random"]
    dying = OptunaSearcher(
        space=space, metric="m", mode="max", sampler=optuna.samplers.TPESampler(seed=1)
    )
    dying.suggest("t0")
    saved = pickle.dumps(dying.__dict__)
    config = dying.suggest("t1")  # asked: in the journal, RUNNING; not in the saved state
    study = dying._ot_study

    resumed = OptunaSearcher(space=space, metric="m", mode="max")
    resumed.__dict__.update(pickle.loads(saved))
    resumed._ot_study = study
    assert "t1" not in resumed._ot_trials
    resumed.on_trial_complete("t1", {"m": 2.5, "config": config})
    states = [(t.state, t.value) for t in study.trials]
    assert states == [
        (optuna.trial.TrialState.RUNNING, None),
        (optuna.trial.TrialState.COMPLETE, 2.5),
    ]
    # An error without a result names no params: nothing to tell, and no crash.
    resumed.on_trial_complete("t9", error=True)
    # A config the study has never seen: asked with its params, then told.
    other = {"a": 3, "b": 1e-4}
    resumed.on_trial_complete("t7", {"m": -1.0, "config": other})
    assert len(study.trials) == 3 and study.trials[2].params == other
    assert study.trials[2].state == optuna.trial.TrialState.COMPLETE
