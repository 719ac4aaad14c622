"""The sweep spec: a trial config (the fixed part) plus what to search and how.

A ``space.yaml`` is a trial config with these extra top-level keys::

    name: optuna-latent            # experiment name (default: the file name)
    space:                         # dotted paths into the trial config
      ae.latent_dim: {type: int, low: 1, high: 16}
      ae.contractive_lambda: {type: float, low: 1.0e-6, high: 0.1, log: true}
      ae.bounds: {type: choice, values: [env, paper]}
      # or {type: grid, values: [2, 4, 12]}: every value is run (all params must be grid)
    search: {sampler: tpe, num_samples: 20, max_concurrent: 2, seed: 0}
    objective: {metric: auc}        # default; mode follows the metric; or a list (nsga2)
    confirm: {top: 3, round_seeds: 16, max_seeds: 64}   # race the top on fresh seeds
    scheduler: {type: asha, metric: auc, grace_period: 100,
                max_t: 1000, reduction_factor: 2}
    resources: {cpus_per_trial: 1}
    scenarios: [0.01, 0.05]        # σ_env values: one sub-sweep each, never searched
    baseline: true                 # the paired baseline per scenario
    report_every: 10               # episodes between reports to Tune
    checkpoint_every: 100          # episodes between trial checkpoints
    max_failures: 2                # retries of a trial whose worker died

A *race spec* names its configs instead of searching: ``candidates`` in place of
``space``. ``aesweep run`` then races each candidate in every scenario against the
baseline on fresh seeds (``confirm`` sets the race; all candidates race, so no ``top``)::

    candidates:
      - {name: paper-latent-2, ae.latent_dim: 2, ae.contractive_lambda: 1.0e-4}
      - {name: paper-latent-4, ae.latent_dim: 4, ae.contractive_lambda: 1.0e-4}
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from aesweep import race, racing
from aesweep.config import (
    MAX_EPISODES,
    MAX_SEEDS,
    ConfigError,
    TrialConfig,
    _rules,
    _size,
    at_least,
    at_most,
    build,
    check_memory,
    field_type,
    greater_than,
    in_open,
    set_dotted,
)
from aesweep.registry import DIRECTIONS
from aesweep.yamlio import load_yaml_mapping

# Objective metrics a trial reports (IQM across its seeds), and which way is better.
OBJECTIVE_METRICS = {
    name: DIRECTIONS[name]
    for name in (
        "episodes_to_threshold",
        "steps_to_threshold",
        "auc",
        "final_return",
        "eval_return",
        "gain",
        "probability_of_improvement",
    )
}
# Metrics reported while a trial runs (trainable.running_metrics), for schedulers.
# (steps_to_threshold is reported too, but as the worst case until the end.)
RUNNING_METRICS = {
    name: DIRECTIONS[name] for name in ("auc", "moving_avg", "episodes_to_threshold")
}
# Upper bounds of the sweep's own sizes (the trial's are in config.py).
MAX_TRIALS = 10_000  # trials per scenario (num_samples, or a grid's size)
MAX_CONCURRENT = 256
MAX_CPUS_PER_TRIAL = 256
MAX_SCENARIOS = 100
MAX_FAILURES = 100
SAMPLERS = ("tpe", "random", "cmaes", "gp", "qmc", "nsga2", "grid")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")

# Paths that may not be searched, and why.
_NOT_SEARCHABLE = {
    "scenario.obs_noise_std": (
        "σ_env is the task's difficulty, not a hyperparameter: an optimiser would pick the "
        "easiest task. List the values under 'scenarios' to compare them"
    ),
    "scenario.env_id": "the environment is the task; run one sweep per environment",
    "scenario.backend": (
        "the env backend is part of the task (EnvPool is its own generator); set it in "
        "the fixed part and run one sweep per backend"
    ),
    "arm": "a sweep searches the ae arm; the baseline runs beside it ('baseline: true')",
    "seed": "seeds pair each trial with its baseline; set 'seed' in the fixed part",
    "seeds": "the number of seeds is fixed per sweep so trials are comparable",
}
# With a paired baseline, these must be the same for every trial (the baseline's key).
_BASELINE_KEY_PREFIXES = ("dqn.", "budget.", "metrics.")


@dataclass(frozen=True)
class ParamSpec:
    """One searched value at a dotted path of the trial config."""

    path: str
    type: Literal["int", "float", "choice", "grid"]
    low: float | None = None
    high: float | None = None
    log: bool = False
    values: tuple[Any, ...] = ()

    def describe(self) -> str:
        if self.type in ("choice", "grid"):
            return f"{self.type} {list(self.values)}"
        scale = ", log" if self.log else ""
        return f"{self.type} [{self.low:g}, {self.high:g}{scale}]"


@dataclass(frozen=True)
class SearchConfig:
    sampler: Literal["tpe", "random", "cmaes", "gp", "qmc", "nsga2", "grid"] = "tpe"
    num_samples: int = field(default=10, metadata=_size(MAX_TRIALS))
    max_concurrent: int = field(default=2, metadata=_size(MAX_CONCURRENT))
    seed: int = field(default=0, metadata=_rules(at_least(0)))


@dataclass(frozen=True)
class Objective:
    metric: str
    mode: Literal["min", "max"]


@dataclass(frozen=True)
class SchedulerConfig:
    type: Literal["none", "asha"] = "none"
    metric: str = "auc"
    mode: Literal["min", "max"] | None = None  # None: the metric's direction
    grace_period: int = field(default=100, metadata=_size(MAX_EPISODES))
    max_t: int | None = field(default=None, metadata=_size(MAX_EPISODES))
    reduction_factor: float = field(default=2.0, metadata=_rules(greater_than(1.0)))


# Metrics a race can decide on: per-seed figures of both arms (Δ = candidate − baseline).
RACE_METRICS = (
    "auc",
    "early_return",
    "final_return",
    "eval_return",
    "episodes_to_threshold",
    "steps_to_threshold",
)
MAX_RACE_SEEDS = 1024  # seeds per candidate over a whole race (the study uses 64)
MAX_RACE_LOOKS = 64  # rounds a race may plan: each look's bounds cost a search


@dataclass(frozen=True)
class ConfirmConfig:
    """Race the top configs of each scenario against its baseline on fresh seeds
    (``aesweep confirm``): rounds of ``round_seeds`` seeds up to ``max_seeds``, each
    candidate decided by an anytime-valid 1 − α sequence (α over all candidates) with
    equivalence margin ``delta``; ``spending`` shares each candidate's α over the looks
    (``aesweep.race.spending``; None: the default). ``seeds``: a fixed design, one round
    of that many."""

    top: int = field(default=3, metadata=_size(100))
    round_seeds: int = field(default=race.DEFAULT_ROUND_SEEDS, metadata=_size(MAX_SEEDS, low=2))
    max_seeds: int = field(default=64, metadata=_size(MAX_RACE_SEEDS, low=2))
    alpha: float = field(default=0.05, metadata=_rules(in_open(0.0, 0.5)))
    delta: float | None = field(default=None, metadata=_rules(greater_than(0.0)))
    metric: str = "auc"
    episodes: int | None = field(default=None, metadata=_size(MAX_EPISODES))  # None: budget
    seeds: int | None = field(default=None, metadata=_size(MAX_SEEDS, low=2))
    spending: str | None = None
    # The seeds α is spent over (None: max_seeds). Above max_seeds, the race can later be
    # extended up to it (``aesweep confirm DIR --max-seeds N``) and stay valid.
    ceiling_seeds: int | None = field(default=None, metadata=_size(MAX_RACE_SEEDS, low=2))


def build_confirm(data: Any, trial: TrialConfig, path: str = "confirm") -> ConfirmConfig:
    """A spec's ``confirm`` (or flags over it), validated: whole rounds, a race metric, a
    margin in that metric's units, an episode budget with a moving average."""
    confirm = build(ConfirmConfig, data, path)
    if confirm.metric not in RACE_METRICS:
        close = difflib.get_close_matches(confirm.metric, RACE_METRICS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            f"{path}.metric",
            f"unknown race metric {confirm.metric!r}{hint}; allowed: {', '.join(RACE_METRICS)}",
        )
    if confirm.delta is None and confirm.metric in ("episodes_to_threshold", "steps_to_threshold"):
        raise ConfigError(
            f"{path}.delta",
            f"is required with metric {confirm.metric} (the equivalence margin, in its units; "
            "the default 20 is in return points)",
        )
    given = data if isinstance(data, dict) else {}
    if confirm.seeds is not None and ("round_seeds" in given or "max_seeds" in given):
        raise ConfigError(
            f"{path}.seeds",
            "is a fixed design (one round of that many seeds): give it, or round_seeds and "
            "max_seeds, not both",
        )
    if confirm.seeds is None and (
        confirm.max_seeds < confirm.round_seeds or confirm.max_seeds % confirm.round_seeds
    ):
        raise ConfigError(
            f"{path}.max_seeds",
            f"must be a multiple of round_seeds ({confirm.round_seeds}), got {confirm.max_seeds}",
        )
    if confirm.ceiling_seeds is not None:
        if confirm.seeds is not None:
            raise ConfigError(
                f"{path}.ceiling_seeds",
                "a fixed design (seeds) has one look: it cannot be extended",
            )
        if confirm.ceiling_seeds < confirm.max_seeds or confirm.ceiling_seeds % confirm.round_seeds:
            raise ConfigError(
                f"{path}.ceiling_seeds",
                f"must be a multiple of round_seeds ({confirm.round_seeds}) and at least "
                f"max_seeds ({confirm.max_seeds}), got {confirm.ceiling_seeds}",
            )
    horizon = confirm.ceiling_seeds or confirm.max_seeds
    if confirm.seeds is None and horizon // confirm.round_seeds > MAX_RACE_LOOKS:
        raise ConfigError(
            f"{path}.max_seeds",
            f"must be at most {MAX_RACE_LOOKS} rounds of round_seeds ({confirm.round_seeds}), "
            f"got {horizon // confirm.round_seeds} rounds",
        )
    if confirm.metric == "eval_return" and trial.metrics.eval_episodes == 0:
        raise ConfigError(
            f"{path}.metric",
            "eval_return needs evaluation episodes; metrics.eval_episodes is 0",
        )
    if confirm.spending is not None:
        try:
            race.check_spending(confirm.spending)
        except ValueError as err:
            raise ConfigError(f"{path}.spending", str(err)) from None
    if confirm.episodes is not None and confirm.episodes < trial.metrics.window:
        raise ConfigError(
            f"{path}.episodes",
            f"must be >= metrics.window ({trial.metrics.window}), got {confirm.episodes}",
        )
    return confirm


@dataclass(frozen=True)
class RaceSearchConfig:
    """A racing search (``search.race``, docs/race.md "The racing search"): configs
    proposed by the sampler are raced as they come against the paired baseline, in
    rounds of ``round_seeds`` fresh seeds shared by every config in the round, each
    decided after each of its rounds at α over ``num_samples`` × scenarios; at most
    ``pool`` configs a round; a config whose mean Δ is below ``futility`` (None: δ/2) is
    dropped; with ``stop_at_better``, the first config decided better ends the search
    (:mod:`aesweep.racing`). The race's own fields mean what they mean in ``confirm``."""

    round_seeds: int = field(default=racing.DEFAULT_ROUND_SEEDS, metadata=_size(MAX_SEEDS, low=2))
    max_seeds: int = field(default=64, metadata=_size(MAX_RACE_SEEDS, low=2))
    alpha: float = field(default=0.05, metadata=_rules(in_open(0.0, 0.5)))
    delta: float | None = field(default=None, metadata=_rules(greater_than(0.0)))
    metric: str = "auc"
    episodes: int | None = field(default=None, metadata=_size(MAX_EPISODES))  # None: budget
    spending: str | None = None  # None: racing.DEFAULT_SPENDING
    pool: int = field(default=racing.DEFAULT_POOL, metadata=_size(MAX_CONCURRENT))
    futility: float | None = None
    stop_at_better: bool = True

    def resolved(self) -> dict[str, Any]:
        """The settings with their defaults filled in (as ``aesweep validate`` shows)."""
        delta = self.delta if self.delta is not None else race.DEFAULT_DELTA
        return {
            **self.__dict__,
            "delta": delta,
            "spending": self.spending or racing.DEFAULT_SPENDING,
            "futility": self.futility if self.futility is not None else delta / 2,
        }

    def as_confirm(self) -> ConfirmConfig:
        """The race's own fields, as a ``confirm`` (whose rules they follow)."""
        return ConfirmConfig(
            round_seeds=self.round_seeds,
            max_seeds=self.max_seeds,
            alpha=self.alpha,
            delta=self.delta,
            metric=self.metric,
            episodes=self.episodes,
            spending=self.spending or racing.DEFAULT_SPENDING,
        )


_POLICY_KEYS = ("pool", "futility", "stop_at_better")


def build_race_search(data: Any, trial: TrialConfig, path: str = "search.race") -> RaceSearchConfig:
    """``search.race``, validated: the race's fields by :func:`build_confirm`'s rules."""
    config = build(RaceSearchConfig, data, path)
    given = {k: v for k, v in (data or {}).items() if k not in _POLICY_KEYS}
    build_confirm({"spending": racing.DEFAULT_SPENDING, **given}, trial, path)
    return config


@dataclass(frozen=True)
class ResourcesConfig:
    cpus_per_trial: float = field(
        default=1.0, metadata=_rules(greater_than(0.0), at_most(MAX_CPUS_PER_TRIAL))
    )


@dataclass(frozen=True)
class MLflowConfig:
    """``tracking.mlflow``: the sweep's trials, baselines and race as MLflow runs
    (:mod:`aesweep.tracking`). ``uri`` None: ``MLFLOW_TRACKING_URI``, else a SQLite store
    in the sweep folder; ``experiment`` None: the sweep's name."""

    uri: str | None = None
    experiment: str | None = None


@dataclass(frozen=True)
class WandbConfig:
    """``tracking.wandb``: each trial's reports to Weights & Biases, through Ray Tune's
    ``WandbLoggerCallback``; ``offline`` (the default) writes the run files under the
    sweep folder's ``wandb/`` and sends nothing (``wandb sync`` sends them later)."""

    project: str | None = None  # None: the sweep's name
    mode: Literal["offline", "online", "disabled"] = "offline"


@dataclass(frozen=True)
class TrackingConfig:
    mlflow: MLflowConfig | None = None
    wandb: WandbConfig | None = None


def _parse_tracking(raw: Any) -> TrackingConfig:
    if raw is None:
        return TrackingConfig()
    if not isinstance(raw, dict):
        raise ConfigError("tracking", f"must be a mapping (mlflow, wandb), got {raw!r}")
    for key in raw:
        if key not in ("mlflow", "wandb"):
            close = difflib.get_close_matches(str(key), ["mlflow", "wandb"], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"tracking.{key}", f"unknown tracker{hint}; allowed: mlflow, wandb")
    return TrackingConfig(
        mlflow=build(MLflowConfig, raw["mlflow"], "tracking.mlflow") if "mlflow" in raw else None,
        wandb=build(WandbConfig, raw["wandb"], "tracking.wandb") if "wandb" in raw else None,
    )


@dataclass(frozen=True)
class Candidate:
    """A config a race spec races as given: its name and its dotted-path settings."""

    name: str
    params: tuple[tuple[str, Any], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **dict(self.params)}


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: the fixed trial config plus the search around it."""

    name: str
    trial: TrialConfig
    space: tuple[ParamSpec, ...]
    search: SearchConfig
    objectives: tuple[Objective, ...]
    scheduler: SchedulerConfig
    resources: ResourcesConfig
    scenarios: tuple[float, ...]
    baseline: bool
    report_every: int
    checkpoint_every: int
    max_failures: int
    confirm: ConfirmConfig | None = None
    candidates: tuple[Candidate, ...] = ()
    race_search: RaceSearchConfig | None = None  # search.race: the search races
    tracking: TrackingConfig = TrackingConfig()

    @property
    def is_race(self) -> bool:
        """A race spec: no search, its ``candidates`` raced as given."""
        return bool(self.candidates)

    @property
    def is_racing_search(self) -> bool:
        """A racing search (``search.race``): configs raced as the sampler proposes them."""
        return self.race_search is not None

    @property
    def is_grid(self) -> bool:
        return bool(self.space) and all(p.type == "grid" for p in self.space)

    @property
    def grid_size(self) -> int:
        return math.prod(len(p.values) for p in self.space) if self.is_grid else 0

    @property
    def num_samples(self) -> int:
        """Trials per scenario: the grid's size for a grid, else ``search.num_samples``."""
        return self.grid_size if self.is_grid else self.search.num_samples

    def scenario_trial(self, obs_noise_std: float) -> TrialConfig:
        """The fixed trial config of one scenario."""
        return self.trial.with_overrides({"scenario.obs_noise_std": obs_noise_std})

    def to_dict(self) -> dict[str, Any]:
        """The resolved spec, for ``aesweep validate`` and the experiment folder."""
        return {
            "name": self.name,
            "trial": self.trial.to_dict(),
            "space": {p.path: p.describe() for p in self.space},
            "search": {
                "sampler": "grid" if self.is_grid else self.search.sampler,
                "num_samples": self.num_samples,
                "max_concurrent": self.search.max_concurrent,
                "seed": self.search.seed,
                **({"race": self.race_search.resolved()} if self.race_search else {}),
            },
            "objective": [{"metric": o.metric, "mode": o.mode} for o in self.objectives],
            "scheduler": self.scheduler.__dict__,
            "resources": self.resources.__dict__,
            "scenarios": list(self.scenarios),
            "baseline": self.baseline,
            "report_every": self.report_every,
            "checkpoint_every": self.checkpoint_every,
            "max_failures": self.max_failures,
            "confirm": {
                **self.confirm.__dict__,
                "spending": self.confirm.spending or race.DEFAULT_SPENDING,
            }
            if self.confirm
            else None,
            **({"candidates": [c.to_dict() for c in self.candidates]} if self.is_race else {}),
            "tracking": {
                name: None if tracker is None else tracker.__dict__
                for name, tracker in self.tracking.__dict__.items()
            },
        }


SWEEP_KEYS = (
    "name",
    "space",
    "search",
    "objective",
    "scheduler",
    "resources",
    "scenarios",
    "baseline",
    "report_every",
    "checkpoint_every",
    "max_failures",
    "confirm",
    "candidates",
    "tracking",
)


def check_name(name: str, where: str) -> str:
    """Experiment names become folder names: no separators, no '..', no absolute paths."""
    if not isinstance(name, str) or not NAME_PATTERN.match(name) or ".." in name:
        raise ConfigError(
            where,
            f"invalid experiment name {name!r}: use letters, digits, '_', '-', '.' "
            "(no path separators, no '..')",
        )
    if name in SHARED_FOLDERS:
        raise ConfigError(
            where,
            f"{name!r} is the folder every sweep under the storage path shares "
            f"({', '.join(SHARED_FOLDERS)}): choose another name",
        )
    return name


# Folders beside the sweeps under a storage path: the baseline cache and every race's seeds.
SHARED_FOLDERS = ("baselines", "races")


def _trial_field_paths() -> set[str]:
    paths: set[str] = set()
    for key, value in TrialConfig().to_dict().items():
        if isinstance(value, dict):
            paths.update(f"{key}.{sub}" for sub in value)
        else:
            paths.add(key)
    return paths


def _parse_param(path: str, raw: Any, trial: TrialConfig) -> ParamSpec:
    where = f"space.{path}"
    known = _trial_field_paths()
    if path not in known:
        close = difflib.get_close_matches(path, sorted(known), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(where, f"not a field of the trial config{hint}")
    if path in _NOT_SEARCHABLE:
        raise ConfigError(where, f"cannot be searched: {_NOT_SEARCHABLE[path]}")
    if not isinstance(raw, dict):
        raise ConfigError(where, f"must be a mapping with a 'type', got {raw!r}")
    allowed = {"type", "low", "high", "log", "values"}
    for key in raw:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), sorted(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{where}.{key}", f"unknown key{hint}")
    kind = raw.get("type")
    if kind not in ("int", "float", "choice", "grid"):
        raise ConfigError(f"{where}.type", f"must be int, float, choice or grid, got {kind!r}")
    _check_range_kind(kind, path, where)
    if kind in ("choice", "grid"):
        values = raw.get("values")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.values", "must be a non-empty list")
        for i, value in enumerate(values):
            _check_trial_value(trial, path, value, f"{where}.values[{i}]")
        if len({repr(v) for v in values}) != len(values):
            raise ConfigError(f"{where}.values", "has duplicate values")
        return ParamSpec(path, kind, values=tuple(values))
    for key in ("low", "high"):
        if key not in raw:
            raise ConfigError(f"{where}.{key}", "is required for a range")
        value = raw[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}.{key}", f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}.{key}", f"must be a finite number, got {value!r}")
        if kind == "int" and not float(value).is_integer():
            raise ConfigError(f"{where}.{key}", f"must be an integer, got {value!r}")
    low, high = raw["low"], raw["high"]
    log = raw.get("log", False)
    if not isinstance(log, bool):
        raise ConfigError(f"{where}.log", f"must be true or false, got {log!r}")
    if low >= high:
        raise ConfigError(where, f"low must be < high, got low={low!r}, high={high!r}")
    if log and low <= 0:
        raise ConfigError(f"{where}.low", f"a log range needs low > 0, got {low!r}")
    for key, value in (("low", low), ("high", high)):
        _check_trial_value(trial, path, int(value) if kind == "int" else value, f"{where}.{key}")
    return ParamSpec(path, kind, low=low, high=high, log=log)


def _check_range_kind(kind: str, path: str, where: str) -> None:
    """A range must suit the field it sets: numbers only, and no fractions for an integer."""
    tp = field_type(path)
    if kind == "float" and tp is int:
        raise ConfigError(
            where, "a float range on an integer field would set fractions; use type: int"
        )
    if kind in ("int", "float") and tp not in (int, float):
        raise ConfigError(where, f"an {kind} range needs a numeric field; use type: choice")


def _check_trial_value(trial: TrialConfig, path: str, value: Any, where: str) -> None:
    """A searched value must make a valid trial config; the error names the space entry."""
    data = trial.to_dict()
    set_dotted(data, path, value)
    try:
        TrialConfig.from_dict(data)
    except ConfigError as err:
        raise ConfigError(where, err.message) from None


def _check_space_memory(trial: TrialConfig, space: tuple[ParamSpec, ...]) -> None:
    """Each value fits alone; the largest of every searched size together must fit too."""
    top = {p.path: _largest(p) for p in space}
    corner = _replaced(trial, top)
    values = ", ".join(f"{path}={value}" for path, value in top.items())
    check_memory(corner, "space", f"with every searched size at its largest ({values}) ")


def _largest(p: ParamSpec) -> Any:
    """The value of ``p`` that costs most memory: a range's high, a list's largest entry."""
    if p.high is not None:  # a range
        return int(p.high) if field_type(p.path) is int else p.high
    numbers = [v for v in p.values if isinstance(v, int | float) and not isinstance(v, bool)]
    if numbers:
        return max(numbers)
    lists = [v for v in p.values if isinstance(v, list)]
    return max(lists, key=sum) if lists else p.values[0]


def _replaced(trial: TrialConfig, values: dict[str, Any]) -> TrialConfig:
    """``trial`` with dotted-path values swapped in, unvalidated (for estimates only)."""
    sections: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    for dotted, value in values.items():
        section, _, key = dotted.partition(".")
        if key:
            sections.setdefault(section, {})[key] = value
        else:
            top[section] = value
    for section, changes in sections.items():
        top[section] = dataclasses.replace(getattr(trial, section), **changes)
    return dataclasses.replace(trial, **top)


def _check_direction(metric: str, mode: Any, where: str) -> str:
    """The mode of ``metric``: its direction; a ``mode`` given against it is refused."""
    direction = DIRECTIONS[metric]
    if mode is None:
        return direction
    if mode not in ("min", "max"):
        raise ConfigError(where, f"must be 'min' or 'max', got {mode!r}")
    if mode != direction:
        better = "lower" if direction == "min" else "higher"
        raise ConfigError(
            where,
            f"{mode!r} contradicts {metric}, where {better} is better: leave the mode out "
            f"(it follows the metric) or set {direction!r}",
        )
    return direction


def _parse_objectives(raw: Any) -> tuple[Objective, ...]:
    if raw is None:  # AUC never saturates; episodes to threshold is censored for most trials
        return (Objective("auc", "max"),)
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        raise ConfigError("objective", "must not be an empty list")
    out = []
    for i, item in enumerate(items):
        where = f"objective[{i}]" if isinstance(raw, list) else "objective"
        if isinstance(item, str):
            item = {"metric": item}
        if not isinstance(item, dict):
            raise ConfigError(where, f"must be a mapping with 'metric' (and 'mode'), got {item!r}")
        unknown = set(item) - {"metric", "mode"}
        if unknown:
            raise ConfigError(f"{where}.{sorted(unknown)[0]}", "unknown key; allowed: metric, mode")
        metric = item.get("metric")
        if not isinstance(metric, str) or metric not in OBJECTIVE_METRICS:
            close = difflib.get_close_matches(str(metric), list(OBJECTIVE_METRICS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"{where}.metric",
                f"unknown metric {metric!r}{hint}; one of {', '.join(OBJECTIVE_METRICS)}",
            )
        mode = _check_direction(metric, item.get("mode"), f"{where}.mode")
        out.append(Objective(metric, "min" if mode == "min" else "max"))
    return tuple(out)


def _parse_scheduler(raw: Any, trial: TrialConfig) -> SchedulerConfig:
    """The scheduler, its mode from its metric; an ASHA that could never stop is refused."""
    scheduler = build(SchedulerConfig, raw, "scheduler")
    if scheduler.type != "asha":
        mode = scheduler.mode or DIRECTIONS.get(scheduler.metric, "max")
        return dataclasses.replace(scheduler, mode=mode)
    if scheduler.metric not in RUNNING_METRICS:
        raise ConfigError(
            "scheduler.metric",
            f"must be a running metric (reported while a trial runs): one of "
            f"{', '.join(RUNNING_METRICS)}, got {scheduler.metric!r}",
        )
    mode = _check_direction(scheduler.metric, scheduler.mode, "scheduler.mode")
    episodes = trial.budget.episodes
    if (scheduler.max_t or 0) > episodes:
        raise ConfigError("scheduler.max_t", f"must be <= budget.episodes ({episodes})")
    limit = scheduler.max_t or episodes
    if scheduler.grace_period >= limit:
        given = isinstance(raw, dict) and "grace_period" in raw
        limit_name = "scheduler.max_t" if scheduler.max_t else "budget.episodes"
        raise ConfigError(
            "scheduler.grace_period",
            f"{scheduler.grace_period}{'' if given else ' (the default)'} is not below the "
            f"{limit}-episode budget ({limit_name}), so ASHA could never stop a trial early: "
            f"set scheduler.grace_period below {limit} (e.g. {max(1, limit // 4)}), "
            "or use scheduler type none",
        )
    return dataclasses.replace(scheduler, mode="min" if mode == "min" else "max")


def load_trial_config(path: str | Path) -> TrialConfig:
    """Load and validate a trial config file. Raises ConfigError (one line, with the path);
    a sweep spec given as a trial config is refused, naming the key that makes it one."""
    data = load_yaml_mapping(path, error=ConfigError)
    # The most telling key first: 'name' alone could be a typo.
    keys = sorted(SWEEP_KEYS, key=lambda key: key == "name")
    sweep_key = next((key for key in keys if key in data), None)
    if sweep_key is not None:
        raise ConfigError(
            "",
            f"{path}: a sweep spec (it has {sweep_key!r}), not a trial config: "
            f"`aesweep run {path}` runs it",
        )
    try:
        return TrialConfig.from_dict(data)
    except ConfigError as err:
        raise err.located(path) from None


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Load and validate a sweep spec file. Raises ConfigError (one line, with the path)."""
    data = load_yaml_mapping(path, error=ConfigError)
    try:
        return sweep_spec_from_dict(data, Path(path).stem)
    except ConfigError as err:
        raise err.located(path) from None


def sweep_spec_from_dict(
    data: dict[str, Any], default_name: str, new_race: bool = True
) -> SweepSpec:
    """A sweep spec, validated. ``new_race``: refuse a ``confirm`` design that could never
    decide (:func:`check_decidable`) — for a spec about to run, not for the spec of a
    sweep folder already there, which must still open (its race keeps its own rule)."""
    trial_keys = {f.name for f in fields(TrialConfig)}
    for key in data:
        if key not in trial_keys and key not in SWEEP_KEYS:
            allowed = sorted(trial_keys | set(SWEEP_KEYS))
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(str(key), f"unknown key{hint}")
    trial = TrialConfig.from_dict({k: v for k, v in data.items() if k in trial_keys})
    if trial.arm != "ae":
        raise ConfigError("arm", "a sweep searches the ae arm; the baseline runs beside it")
    name = check_name(data.get("name", default_name), "name")

    raw_space = data.get("space") or {}
    if not isinstance(raw_space, dict):
        raise ConfigError("space", f"must be a mapping of dotted paths, got {raw_space!r}")
    space = tuple(_parse_param(str(p), raw, trial) for p, raw in raw_space.items())
    baseline = data.get("baseline", True)
    if not isinstance(baseline, bool):
        raise ConfigError("baseline", f"must be true or false, got {baseline!r}")
    candidates = _parse_candidates(data, trial, baseline)
    if not space and not candidates:
        raise ConfigError(
            "space",
            "is empty: nothing to search (`aesweep trial` runs one config; `candidates` "
            "races a list)",
        )
    if any(p.type == "grid" for p in space) and not all(p.type == "grid" for p in space):
        bad = next(p for p in space if p.type != "grid")
        raise ConfigError(
            f"space.{bad.path}", "cannot mix a grid with sampled values: make every entry a grid"
        )
    grid = math.prod(len(p.values) for p in space) if space and space[0].type == "grid" else 0
    if grid > MAX_TRIALS:
        raise ConfigError("space", f"a grid of {grid} points; at most {MAX_TRIALS} per scenario")
    if space:
        _check_space_memory(trial, space)

    raw_search = data.get("search")
    race_data = None
    if isinstance(raw_search, dict) and "race" in raw_search:
        race_data = raw_search["race"]
        raw_search = {k: v for k, v in raw_search.items() if k != "race"}
    search = build(SearchConfig, raw_search, "search")
    objectives = _parse_objectives(data.get("objective"))
    if len(objectives) > 1 and search.sampler not in ("nsga2", "random", "qmc", "tpe", "gp"):
        raise ConfigError(
            "search.sampler", f"{search.sampler!r} cannot optimise several objectives"
        )
    if search.sampler == "grid" and space and not all(p.type == "grid" for p in space):
        raise ConfigError("search.sampler", "'grid' needs every space entry to be a grid")
    scheduler = _parse_scheduler(data.get("scheduler"), trial)
    resources = build(ResourcesConfig, data.get("resources"), "resources")

    if baseline:
        for p in space:
            if p.path.startswith(_BASELINE_KEY_PREFIXES):
                raise ConfigError(
                    f"space.{p.path}",
                    "cannot be searched with a paired baseline: the baseline must share the "
                    "DQN settings, budget and metrics of every trial (set 'baseline: false')",
                )
    if any(o.metric in ("gain", "probability_of_improvement") for o in objectives) and not baseline:
        raise ConfigError("objective", "gain and probability_of_improvement need 'baseline: true'")

    raw_scenarios = data.get("scenarios")
    if raw_scenarios is None:
        scenarios: tuple[float, ...] = (trial.scenario.obs_noise_std,)
    else:
        if not isinstance(raw_scenarios, list) or not raw_scenarios:
            raise ConfigError("scenarios", "must be a non-empty list of obs_noise_std values")
        if len(raw_scenarios) > MAX_SCENARIOS:
            raise ConfigError(
                "scenarios", f"must have at most {MAX_SCENARIOS} entries, got {len(raw_scenarios)}"
            )
        for i, value in enumerate(raw_scenarios):
            _check_trial_value(trial, "scenario.obs_noise_std", value, f"scenarios[{i}]")
        scenarios = tuple(float(v) for v in raw_scenarios)
        if len(set(scenarios)) != len(scenarios):
            raise ConfigError("scenarios", "has duplicate values")

    confirm = None
    if data.get("confirm") is not None:
        confirm = build_confirm(data["confirm"], trial)
    if candidates:
        if isinstance(data.get("confirm"), dict) and "top" in data["confirm"]:
            raise ConfigError("confirm.top", "a race spec races every candidate: drop `top`")
        confirm = confirm or build_confirm({}, trial)
    if confirm is not None and new_race:
        raced = (len(candidates) if candidates else confirm.top) * len(scenarios)
        check_decidable(confirm, raced, "confirm")
    race_search = None
    if race_data is not None:
        race_search = build_race_search(race_data, trial)
        _check_racing_search(data, search, scheduler, baseline, candidates, objectives)
        if new_race:
            family = (grid or search.num_samples) * len(scenarios)
            check_decidable(race_search.as_confirm(), family, "search.race")

    counts = {}
    for key, default, low, high in (
        ("report_every", 10, 1, MAX_EPISODES),
        ("checkpoint_every", 100, 1, MAX_EPISODES),
        ("max_failures", 2, 0, MAX_FAILURES),
    ):
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise ConfigError(key, f"must be an integer in [{low}, {high}], got {value!r}")
        counts[key] = value

    return SweepSpec(
        name=name,
        trial=trial,
        space=space,
        search=search,
        objectives=objectives,
        scheduler=scheduler,
        resources=resources,
        scenarios=scenarios,
        baseline=baseline,
        report_every=counts["report_every"],
        checkpoint_every=counts["checkpoint_every"],
        max_failures=counts["max_failures"],
        confirm=confirm,
        candidates=candidates,
        race_search=race_search,
        tracking=_parse_tracking(data.get("tracking")),
    )


def _check_racing_search(
    data: dict[str, Any],
    search: SearchConfig,
    scheduler: SchedulerConfig,
    baseline: bool,
    candidates: tuple[Candidate, ...],
    objectives: tuple[Objective, ...],
) -> None:
    """What a racing search cannot be combined with, each refused in one line."""
    if not baseline:
        raise ConfigError(
            "search.race", "races every config against the paired baseline: set `baseline: true`"
        )
    if candidates:
        raise ConfigError("search.race", "a race spec races its candidates: drop search.race")
    if data.get("confirm") is not None:
        raise ConfigError(
            "confirm", "a racing search is its own race: drop `confirm` (search.race sets it)"
        )
    if "objective" in data:
        raise ConfigError(
            "objective",
            "a racing search ranks configs by the mean Δ of search.race.metric: drop `objective`",
        )
    if scheduler.type != "none":
        raise ConfigError(
            "scheduler",
            "a racing search runs every config of a round to its full budget, paired with the "
            "baseline on the same seeds: ASHA cannot stop one early there (drop `scheduler`)",
        )
    why = {
        "nsga2": "optimises several objectives; a racing search has one (the mean Δ)",
        "qmc": "keeps its place in the sequence in the study, which a racing search "
        "rebuilds for every proposal",
        "cmaes": "keeps its generations in the study, which a racing search rebuilds for "
        "every proposal",
    }
    if search.sampler in why:
        raise ConfigError(
            "search.sampler",
            f"{search.sampler!r} {why[search.sampler]}: use tpe, gp, random or a grid",
        )


def check_decidable(confirm: ConfirmConfig, candidates: int, path: str) -> None:
    """Refuse a race that could never decide anything: each of ``candidates`` gets
    α / m, and a sign-flip test on few seeds cannot reach a small level
    (:func:`aesweep.race.can_decide`). The error names the fewest seeds that could."""
    round_seeds = confirm.seeds or confirm.round_seeds
    max_seeds = confirm.seeds or confirm.max_seeds
    horizon = confirm.ceiling_seeds or max_seeds
    each = confirm.alpha / max(1, candidates)
    spending = confirm.spending or race.DEFAULT_SPENDING
    if race.can_decide(
        alpha=each, round_seeds=round_seeds, max_seeds=horizon, spending=spending, seeds=max_seeds
    ):
        return
    key = "seeds" if confirm.seeds else "max_seeds"
    if each * race.REFERENCE_ROWS < 1:
        fewest = None  # no design reaches it: say so without searching
    elif confirm.seeds:  # a fixed design is one round: the fewest seeds in it
        fewest = next(
            (
                n
                for n in range(2, MAX_SEEDS + 1)
                if race.can_decide(alpha=each, round_seeds=n, max_seeds=n, spending=spending)
            ),
            None,
        )
    elif confirm.ceiling_seeds:  # α spent over the ceiling: the fewest seeds to stop at
        fewest = next(
            (
                n
                for n in range(round_seeds, horizon + 1, round_seeds)
                if race.can_decide(
                    alpha=each,
                    round_seeds=round_seeds,
                    max_seeds=horizon,
                    spending=spending,
                    seeds=n,
                )
            ),
            None,
        )
    else:
        fewest = race.smallest_deciding_max_seeds(
            alpha=each,
            round_seeds=round_seeds,
            spending=spending,
            limit=min(MAX_RACE_SEEDS, MAX_RACE_LOOKS * round_seeds),
        )
    if fewest is not None:
        could = f"the smallest {key} that could is {fewest}"
    elif each * race.REFERENCE_ROWS < 1:
        could = (
            f"nor can any: {each:.3g} is below 1/{race.REFERENCE_ROWS}, the finest level of "
            f"the test's {race.REFERENCE_ROWS} sign flips; raise alpha or race fewer candidates"
        )
    else:
        limit = horizon if confirm.ceiling_seeds else MAX_RACE_SEEDS
        could = f"no {key} up to {limit if key == 'max_seeds' else MAX_SEEDS} could"
    raise ConfigError(
        f"{path}.{key}",
        f"{max_seeds} seeds"
        + (f" (α spent over {horizon})" if confirm.ceiling_seeds else "")
        + f" can never decide anything at α {confirm.alpha:g} over {candidates} "
        f"candidate(s) ({each:.3g} each): a sign-flip test on n seeds cannot reach a level "
        f"below 2/2^n; {could}",
    )


# What a race spec's candidate may not set: the race sets seeds and the episode budget,
# and the scenario is the task (list σ_env values under ``scenarios``).
_NOT_A_CANDIDATE_KEY = {
    **_NOT_SEARCHABLE,
    "seed": "the race draws fresh seeds from the spec's 'seed'; set it in the fixed part",
    "seeds": "the race runs rounds of 'confirm.round_seeds' seeds",
    "budget.episodes": "the race runs every arm on one budget: set 'confirm.episodes'",
}


def _parse_candidates(
    data: dict[str, Any], trial: TrialConfig, baseline: bool
) -> tuple[Candidate, ...]:
    """A race spec's ``candidates``: each a mapping of trial-config paths to values (and
    an optional ``name``), each a valid config, no two alike."""
    raw = data.get("candidates")
    if raw is None:
        return ()
    if data.get("space"):
        raise ConfigError(
            "candidates",
            "a race spec races configs as given: give `space` or `candidates`, not both",
        )
    if data.get("scheduler") is not None:
        raise ConfigError(
            "scheduler", "a race spec runs every candidate to its budget: drop `scheduler`"
        )
    if not baseline:
        raise ConfigError(
            "baseline",
            "is false: a race spec races its candidates against the paired baseline; "
            "set `baseline: true`",
        )
    if not isinstance(raw, list) or not raw:
        raise ConfigError(
            "candidates", "must be a non-empty list of mappings of dotted paths to values"
        )
    return parse_candidate_entries(list(enumerate(raw)), trial)


def parse_candidate_entries(
    raw: list[tuple[int, Any]], trial: TrialConfig, prefix: str = ""
) -> tuple[Candidate, ...]:
    """Candidates as listed, (index, entry) each: a mapping of trial-config paths to values
    (and an optional ``name``), each a valid config, no two alike. Errors name
    ``{prefix}candidates[i]``."""
    if len(raw) > MAX_TRIALS:
        raise ConfigError(
            f"{prefix}candidates", f"must have at most {MAX_TRIALS} entries, got {len(raw)}"
        )
    known = _trial_field_paths()
    out: list[Candidate] = []
    for i, entry in raw:
        where = f"{prefix}candidates[{i}]"
        if not isinstance(entry, dict):
            raise ConfigError(where, f"must be a mapping of dotted paths to values, got {entry!r}")
        name = check_name(entry.get("name", f"candidate-{i + 1}"), f"{where}.name")
        params: dict[str, Any] = {}
        for path, value in entry.items():
            if path == "name":
                continue
            path = str(path)
            if path not in known:
                close = difflib.get_close_matches(path, sorted(known), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(f"{where}.{path}", f"not a field of the trial config{hint}")
            if path in _NOT_A_CANDIDATE_KEY:
                raise ConfigError(
                    f"{where}.{path}", f"cannot be set per candidate: {_NOT_A_CANDIDATE_KEY[path]}"
                )
            if path.startswith(_BASELINE_KEY_PREFIXES):
                raise ConfigError(
                    f"{where}.{path}",
                    "cannot be set per candidate: the paired baseline shares the DQN settings, "
                    "budget and metrics of every candidate (set it in the fixed part)",
                )
            _check_trial_value(trial, path, value, f"{where}.{path}")
            params[path] = value
        try:
            config = trial.with_overrides(params)
        except ConfigError as err:
            raise ConfigError(where, err.message) from None
        check_memory(config, where, "")
        for other in out:
            if other.name == name:
                raise ConfigError(f"{where}.name", f"{name!r} names an earlier candidate too")
            if trial.with_overrides(dict(other.params)) == config:
                raise ConfigError(where, f"is the same config as {other.name!r}")
        out.append(Candidate(name, tuple(params.items())))
    return tuple(out)


def grid_points(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every combination of a grid space, in order."""
    names = [p.path for p in spec.space]
    return [
        dict(zip(names, combo, strict=True))
        for combo in itertools.product(*(p.values for p in spec.space))
    ]


def is_sweep_file(data: dict[str, Any]) -> bool:
    """A file with any sweep-only key (``name`` too) is a sweep spec; otherwise a trial config."""
    return any(key in data for key in SWEEP_KEYS)
