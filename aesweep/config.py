"""Typed, frozen trial configuration, loaded from YAML and validated once at the edge.

Every field carries its rule; a bad value raises :class:`ConfigError` whose message names
the YAML path of the value, e.g. ``ae.latent_dim: must be >= 1, got 0``. Every size has an
upper bound too, and a whole trial must fit in memory (:func:`check_memory`).
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from aesweep.registry import (
    BACKENDS,
    DQN_DEFAULTS,
    LUNAR_IDS,
    EnvFacts,
    backend_problem,
    env_facts,
    unknown_env_problem,
)
from aesweep.seeding import agent_seed
from aesweep.yamlio import line_of


class ConfigError(ValueError):
    """A configuration value is invalid. ``str(err)`` is one line naming its YAML path."""

    def __init__(self, path: str, message: str, location: str = "") -> None:
        self.path = path
        self.message = message
        self.location = location  # ``FILE:LINE`` of the value, when read from a file
        text = f"{path}: {message}" if path else message
        super().__init__(f"{location}: {text}" if location else text)

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str]]:
        return type(self), (self.path, self.message, self.location)  # Ray ships errors

    def located(self, file: Any) -> ConfigError:
        """This error, naming the file and the line of its YAML path in it."""
        if self.location or not self.path:
            return self  # already placed, or about the whole file (which it names)
        line = line_of(file, self.path)
        return ConfigError(self.path, self.message, f"{file}:{line}" if line else str(file))


# ---------------------------------------------------------------------------
# Rules: small predicates attached to fields as metadata.

Rule = Callable[[Any], str | None]  # returns an error message or None


def at_least(low: float) -> Rule:
    return lambda v: None if v >= low else f"must be >= {low:g}, got {v!r}"


def at_most(high: int) -> Rule:
    return lambda v: None if v <= high else f"must be <= {high}, got {v!r}"


def greater_than(low: float) -> Rule:
    return lambda v: None if v > low else f"must be > {low:g}, got {v!r}"


def in_half_open(low: float, high: float) -> Rule:
    """low < v <= high."""
    return lambda v: None if low < v <= high else f"must be in ({low:g}, {high:g}], got {v!r}"


def in_closed(low: float, high: float) -> Rule:
    return lambda v: None if low <= v <= high else f"must be in [{low:g}, {high:g}], got {v!r}"


def in_open(low: float, high: float) -> Rule:
    return lambda v: None if low < v < high else f"must be in ({low:g}, {high:g}), got {v!r}"


def non_empty(v: Any) -> str | None:
    return None if len(v) > 0 else "must not be empty"


def each_at_least(low: int) -> Rule:
    return lambda v: next((f"every entry must be >= {low}, got {x!r}" for x in v if x < low), None)


def each_at_most(high: int) -> Rule:
    return lambda v: next(
        (f"every entry must be <= {high}, got {x!r}" for x in v if x > high), None
    )


def at_most_entries(high: int) -> Rule:
    return lambda v: None if len(v) <= high else f"must have at most {high} entries, got {len(v)}"


# What users call a choice by another name: the spelling closest to "bayes" is
# "cmaes", but a user who writes it means Optuna's Gaussian-process sampler.
SYNONYMS = {
    "bayes": "gp",
    "bayesian": "gp",
    "gaussian_process": "gp",
    "cma": "cmaes",
    "cma-es": "cmaes",
    "sobol": "qmc",
    "nsga": "nsga2",
    "nsga-ii": "nsga2",
}


def did_you_mean(value: object, choices: list[str]) -> str:
    """`` (did you mean 'x'?)`` for the choice ``value`` most likely meant, or ``""``."""
    meant = SYNONYMS.get(str(value).lower())
    close = [meant] if meant in choices else difflib.get_close_matches(str(value), choices, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def one_of(choices: Mapping[str, Any] | tuple[str, ...]) -> Rule:
    def rule(v: str) -> str | None:
        if v in choices:
            return None
        hint = did_you_mean(v, list(choices))
        return f"must be one of {', '.join(repr(c) for c in choices)}, got {v!r}{hint}"

    return rule


def _rules(*rules: Rule) -> dict[str, tuple[Rule, ...]]:
    return {"rules": rules}


# ---------------------------------------------------------------------------
# Upper bounds: every size that costs memory or time. Each is far above any sensible value
# (10-100x the defaults) yet small enough that a typo cannot run for days or fill the
# machine (24 GiB); sizes that multiply (seeds x buffer x width) meet in check_memory.

# Samples per AE Jacobian chain over the validation set: at 128 the chain (K × 128 ×
# min(8, latent) × 64 floats) stays near the core's cache; 1024 took twice as long
# (docs/benchmarks.md, session 6).
JACOBIAN_CHUNK = 128
MAX_SEED = 2**32 - 1  # the trial seed
MAX_SEEDS = 64  # K agents batched in one process; more seeds: run more trials
MAX_LATENT = 1024  # the paper uses 2-12; the state has 8 dimensions
MAX_HIDDEN = 4096  # AE hidden width and each DQN hidden layer (default 64)
MAX_LAYERS = 8  # DQN hidden layers (default 2)
MAX_BATCH = 65_536  # AE and DQN minibatches (default 64)
MAX_BUFFER = 10_000_000  # replay transitions per agent (default 100,000)
MAX_AE_DATA = 1_000_000  # AE training or validation states per agent (default 20,000)
MAX_AE_STEPS = 1_000_000  # AE training steps, patience, eval interval (default 5,000)
MAX_EPISODES = 100_000  # training episodes per agent (paper 1,000), also metrics.window
MAX_ENV_STEPS = 100_000_000  # max_env_steps: MAX_EPISODES episodes of 1,000 steps
MAX_EVAL_EPISODES = 10_000  # greedy evaluation episodes per agent (default 10)
# One trial may use half the machine: the rest is for Ray, the OS and a trial beside it.
MACHINE_MEMORY_GIB = 24
TRIAL_MEMORY_GIB = 12


def _size(high: int, low: int = 1) -> dict[str, tuple[Rule, ...]]:
    return _rules(at_least(low), at_most(high))


# ---------------------------------------------------------------------------
# The schema. Defaults are the paper's settings (see ../shared/DESIGN.md).


@dataclass(frozen=True)
class ScenarioConfig:
    """The task: which environment and how much observation noise it adds (σ_env)."""

    env_id: str = field(default="LunarLander-v3", metadata=_rules(unknown_env_problem))
    obs_noise_std: float = field(default=0.01, metadata=_rules(at_least(0.0)))
    # The env backend (registry.BACKENDS): gymnasium, the reference, or envpool.
    backend: str = field(default="gymnasium", metadata=_rules(one_of(BACKENDS)))


@dataclass(frozen=True)
class AEConfig:
    """The denoising-contractive autoencoder and its pretraining."""

    latent_dim: int = field(default=4, metadata=_size(MAX_LATENT))
    hidden_dim: int = field(default=64, metadata=_size(MAX_HIDDEN))
    contractive_lambda: float = field(default=1e-4, metadata=_rules(at_least(0.0)))
    noise_std: float = field(default=0.01, metadata=_rules(at_least(0.0)))
    lr: float = field(default=1e-3, metadata=_rules(greater_than(0.0)))
    batch_size: int = field(default=64, metadata=_size(MAX_BATCH))
    patience: int = field(default=1000, metadata=_size(MAX_AE_STEPS))
    # The paper gives no step count. 5000 steps of 64 = 16 passes over the dataset; by
    # then the validation loss has flattened for latent 4 and up (docs/benchmarks.md).
    max_steps: int = field(default=5_000, metadata=_size(MAX_AE_STEPS))
    # How often (in steps) the validation loss is measured for early stopping.
    eval_every: int = field(default=100, metadata=_size(MAX_AE_STEPS))
    dataset_size: int = field(default=20_000, metadata=_size(MAX_AE_DATA, low=2))
    validation_size: int = field(default=1_000, metadata=_size(MAX_AE_DATA))
    bounds: Literal["env", "paper", "rollouts"] = "env"


@dataclass(frozen=True)
class DQNConfig:
    """DQN; the paper's values, completed from the widely used LunarLander reference."""

    hidden_sizes: tuple[int, ...] = field(
        default=(64, 64),
        metadata=_rules(
            non_empty, at_most_entries(MAX_LAYERS), each_at_least(1), each_at_most(MAX_HIDDEN)
        ),
    )
    lr: float = field(default=5e-4, metadata=_rules(greater_than(0.0)))
    gamma: float = field(default=0.99, metadata=_rules(in_half_open(0.0, 1.0)))
    tau: float = field(default=1e-3, metadata=_rules(in_half_open(0.0, 1.0)))
    batch_size: int = field(default=64, metadata=_size(MAX_BATCH))
    buffer_size: int = field(default=100_000, metadata=_size(MAX_BUFFER))
    learn_every: int = field(default=4, metadata=_rules(at_least(1)))
    eps_start: float = field(default=1.0, metadata=_rules(in_closed(0.0, 1.0)))
    eps_end: float = field(default=0.01, metadata=_rules(in_closed(0.0, 1.0)))
    eps_decay: float = field(default=0.995, metadata=_rules(in_half_open(0.0, 1.0)))


@dataclass(frozen=True)
class BudgetConfig:
    """How long each agent trains: episodes, optionally capped by env steps."""

    episodes: int = field(default=1000, metadata=_size(MAX_EPISODES))
    max_env_steps: int | None = field(default=None, metadata=_size(MAX_ENV_STEPS))


@dataclass(frozen=True)
class MetricsConfig:
    """Sample-efficiency metric settings: threshold T, window W, evaluation episodes."""

    threshold: float = 200.0
    window: int = field(default=100, metadata=_size(MAX_EPISODES))
    eval_episodes: int = field(default=10, metadata=_size(MAX_EVAL_EPISODES, low=0))


@dataclass(frozen=True)
class TrialConfig:
    """One trial: K seeds of one arm on one scenario."""

    # Below 2**32: SeedSequence([seed, k]) reads a larger seed as two words, which could
    # make (seed, k) collide with another pair.
    seed: int = field(default=0, metadata=_rules(at_least(0), at_most(MAX_SEED)))
    seeds: int = field(default=4, metadata=_size(MAX_SEEDS))
    arm: Literal["ae", "baseline"] = "ae"
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    ae: AEConfig = field(default_factory=AEConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)

    @property
    def seed_list(self) -> list[int]:
        """The K agents' seeds, from ``(seed, k)`` as independent entropy (never seed + k).

        Agent k's random streams all derive from its seed here.
        """
        return [agent_seed(self.seed, k) for k in range(self.seeds)]

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved config as plain YAML/JSON-able data."""
        return _to_plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Any, path: str = "") -> TrialConfig:
        return build(cls, _with_env_dqn_defaults(data), path)

    def with_overrides(self, overrides: Mapping[str, Any]) -> TrialConfig:
        """A new config with dotted-path values replaced, validated again."""
        data = self.to_dict()
        for dotted, value in overrides.items():
            set_dotted(data, dotted, value)
        return TrialConfig.from_dict(data)


def _with_env_dqn_defaults(data: Any) -> Any:
    """``data`` with its env's DQN settings (registry.DQN_DEFAULTS) under its own dqn.*."""
    if not isinstance(data, Mapping):
        return data  # (build says what is wrong with it)
    scenario = data.get("scenario")
    env_id = scenario.get("env_id") if isinstance(scenario, Mapping) else None
    defaults = DQN_DEFAULTS.get(str(env_id or ScenarioConfig.env_id))
    dqn = data.get("dqn")
    if defaults is None or not (dqn is None or isinstance(dqn, Mapping)):
        return data
    return {**data, "dqn": {**defaults, **(dqn or {})}}


# ---------------------------------------------------------------------------
# The builder: dataclass + type hints + rules -> validated frozen instance.


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        tp, str(tp)
    )


def _check_value(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _check_value(inner, value, path)
    if origin is Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            hint = did_you_mean(value, [str(a) for a in args])
            raise ConfigError(path, f"must be one of {choices}, got {value!r}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(path, f"must be a list, got {value!r}")
        return tuple(_check_value(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return build(typing.cast(type, tp), value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and math.isfinite(value):
                return int(value)
            raise ConfigError(path, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(path, f"must be a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # a bug in the schema


def build(cls: type, data: Any, path: str = "") -> Any:
    """Validate ``data`` against dataclass ``cls`` and build it."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        where = path or "top level"
        raise ConfigError(path, f"{where} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            allowed = ", ".join(fields)
            raise ConfigError(_join(path, str(key)), f"unknown key{hint}; allowed: {allowed}")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for name, f in fields.items():
        sub = _join(path, name)
        if name not in data:
            continue
        value = _check_value(hints[name], data[name], sub)
        if value is not None:
            for rule in f.metadata.get("rules", ()):
                problem = rule(value)
                if problem:
                    raise ConfigError(sub, problem)
        values[name] = value
    instance = cls(**values)
    _check_cross_fields(instance, path)
    return instance


def _check_cross_fields(instance: Any, path: str) -> None:
    if isinstance(instance, DQNConfig):
        if instance.eps_end > instance.eps_start:
            raise ConfigError(
                _join(path, "eps_end"),
                f"must be <= eps_start ({instance.eps_start:g}), got {instance.eps_end:g}",
            )
        if instance.batch_size > instance.buffer_size:
            raise ConfigError(
                _join(path, "batch_size"),
                f"must be <= buffer_size ({instance.buffer_size}), got {instance.batch_size}: "
                "a batch is drawn from the buffer, so the agent would never learn",
            )
    if isinstance(instance, ScenarioConfig):
        problem = backend_problem(instance.backend, instance.env_id)
        if problem is not None:
            raise ConfigError(_join(path, "backend"), problem)
    if isinstance(instance, TrialConfig):
        _check_env_fits(instance, path)
        window, episodes = instance.metrics.window, instance.budget.episodes
        if window > episodes:
            raise ConfigError(
                _join(path, "metrics.window"),
                f"must be <= budget.episodes ({episodes}), got {window}: no moving average "
                "exists, so no seed can ever reach the threshold; lower metrics.window or "
                "raise budget.episodes",
            )
        check_memory(instance)


# ---------------------------------------------------------------------------
# Memory: the big float32 arrays of one trial, from the sizes that multiply.


def _env_facts(env_id: str, path: str = "") -> EnvFacts:
    """The env's facts; an env DQN cannot use (or cannot make) is bad input."""
    where = _join(path, "scenario.env_id")
    try:
        return env_facts(env_id)
    except ValueError as err:
        raise ConfigError(where, str(err)) from None
    except Exception as err:  # gymnasium raises its own errors (a missing dependency, ...)
        raise ConfigError(where, f"cannot make {env_id!r}: {err}") from None


def _check_env_fits(config: TrialConfig, path: str) -> None:
    """What the env must offer this config: bounds to sample the AE's states from, the
    paper's bounds only for LunarLander, a time limit (or a step cap) for the step ceiling."""
    env_id = config.scenario.env_id
    facts = _env_facts(env_id, path)
    if config.arm == "ae" and config.ae.bounds == "env" and not facts.bounded:
        raise ConfigError(
            _join(path, "ae.bounds"),
            f"'env' samples the AE's states within the env's observation bounds, but "
            f"{env_id!r} has unbounded observations; use 'rollouts'",
        )
    if config.arm == "ae" and config.ae.bounds == "paper" and env_id not in LUNAR_IDS:
        raise ConfigError(
            _join(path, "ae.bounds"),
            f"'paper' bounds are LunarLander's state ranges; the env is {env_id!r}: use "
            "'env' or 'rollouts'",
        )
    if facts.time_limit is None and config.budget.max_env_steps is None:
        raise ConfigError(
            _join(path, "budget.max_env_steps"),
            f"is required: {env_id!r} has no time limit (max_episode_steps), so the step "
            "ceiling of steps to threshold is undefined without it",
        )


def _mlp_params(sizes: tuple[int, ...]) -> int:
    return sum((a + 1) * b for a, b in itertools.pairwise(sizes))


def memory_parts(config: TrialConfig) -> dict[str, tuple[int, str, str]]:
    """Estimated bytes of each big part of a trial: (bytes, main key, the sizes' formula)."""
    facts = _env_facts(config.scenario.env_id)
    obs, actions = facts.obs_dim, facts.actions
    ae, dqn, k = config.ae, config.dqn, config.seeds
    latent = ae.latent_dim if config.arm == "ae" else 0
    width = 2 * (obs + latent) + 3  # one replay row: s, a, r, terminated, s'
    state = f"({obs} + ae.latent_dim)" if latent else str(obs)
    f32 = 4  # bytes. Weights: x6 for the target, gradients and Adam's two moments
    q_params = _mlp_params((obs + latent, *dqn.hidden_sizes, actions))
    parts = {
        "the replay buffer": (
            2 * k * dqn.buffer_size * width * f32,  # x2: a checkpoint copies it
            "dqn.buffer_size",
            f"seeds × dqn.buffer_size × (2 × {state} + 3) × 4 bytes × 2",
        ),
        "the Q-networks": (6 * k * q_params * f32, "dqn.hidden_sizes", "seeds × dqn.hidden_sizes"),
        "a DQN batch": (
            3 * k * dqn.batch_size * (width + 2 * sum(dqn.hidden_sizes)) * f32,
            "dqn.batch_size",
            "seeds × dqn.batch_size × (a replay row + dqn.hidden_sizes)",
        ),
    }
    if config.arm == "ae":
        ae_params = 2 * _mlp_params((obs, ae.hidden_dim, ae.hidden_dim, ae.latent_dim))
        batch_key = "ae.batch_size" if ae.batch_size >= ae.validation_size else "ae.validation_size"
        parts["the AE datasets"] = (
            2 * k * (ae.dataset_size + ae.validation_size) * obs * f32,
            "ae.dataset_size",
            "seeds × (ae.dataset_size + ae.validation_size) × clean and noisy",
        )
        parts["the autoencoders"] = (
            6 * k * ae_params * f32,
            "ae.hidden_dim",
            "seeds × ae.hidden_dim²",
        )
        # The Jacobian's rows per sample: in training only when λ > 0, but the validation
        # loss records ‖J‖² always, JACOBIAN_CHUNK samples at a time.
        chain = min(obs, latent)
        trained = ae.batch_size if ae.contractive_lambda > 0 else 0
        jacobian_batch = max(trained, min(ae.validation_size, JACOBIAN_CHUNK))
        parts["an AE batch"] = (  # activations (the validation set is one batch) and Jacobian
            k
            * ae.hidden_dim
            * f32
            * (8 * max(ae.batch_size, ae.validation_size) + 4 * chain * jacobian_batch),
            batch_key,
            f"seeds × ae.hidden_dim × (8 × max(ae.batch_size, ae.validation_size) + "
            f"4 × min({obs}, ae.latent_dim) × max(ae.batch_size if λ > 0, {JACOBIAN_CHUNK})) "
            "× 4 bytes",
        )
    return parts


def check_memory(config: TrialConfig, where: str | None = None, context: str = "") -> None:
    """Refuse a trial whose arrays would not fit in TRIAL_MEMORY_GIB; name the largest part.

    The error's path is ``where``, or the main key of the largest part.
    """
    parts = memory_parts(config)
    total = sum(size for size, _, _ in parts.values())
    if total <= TRIAL_MEMORY_GIB * 2**30:
        return
    name, (size, key, formula) = max(parts.items(), key=lambda item: item[1][0])
    raise ConfigError(
        key if where is None else where,
        f"{context}a trial would need about {total / 2**30:.1f} GiB, more than the "
        f"{TRIAL_MEMORY_GIB} GiB one trial may use on this {MACHINE_MEMORY_GIB} GiB machine; "
        f"most of it is {name} ({formula} = {size / 2**30:.1f} GiB): make those smaller",
    )


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_plain(v) for v in value]
    return value


def field_type(dotted: str) -> Any:
    """The type of the trial-config field at ``dotted`` (``int | None`` gives ``int``)."""
    tp: Any = TrialConfig
    for key in dotted.split("."):
        tp = typing.get_type_hints(tp)[key]
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) in (types.UnionType, typing.Union) and len(args) == 1:
        return args[0]
    return tp


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data['a']['b'] = value`` for ``dotted='a.b'``; the path must exist in the schema."""
    keys = dotted.split(".")
    node: Any = data
    for i, key in enumerate(keys[:-1]):
        if not isinstance(node, dict) or key not in node or not isinstance(node[key], dict):
            raise ConfigError(".".join(keys[: i + 1]), "not a section of the trial config")
        node = node[key]
    if keys[-1] not in node:
        raise ConfigError(dotted, "not a field of the trial config")
    node[keys[-1]] = value
