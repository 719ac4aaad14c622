"""Typed, frozen trial configuration, loaded from YAML and validated once at the edge.

Every field carries its rule; a bad value raises :class:`ConfigError` whose message names
the YAML path of the value, e.g. ``ae.latent_dim: must be >= 1, got 0``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from aesweep.yamlio import load_yaml_mapping


class ConfigError(ValueError):
    """A configuration value is invalid. ``str(err)`` is one line naming its YAML path."""

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


# ---------------------------------------------------------------------------
# Rules: small predicates attached to fields as metadata.

Rule = Callable[[Any], str | None]  # returns an error message or None


def at_least(low: float) -> Rule:
    return lambda v: None if v >= low else f"must be >= {low:g}, got {v!r}"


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


def known_env_id(v: str) -> str | None:
    import gymnasium as gym

    if v in gym.registry:
        return None
    close = difflib.get_close_matches(v, list(gym.registry), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown gymnasium environment id {v!r}{hint}"


def _rules(*rules: Rule) -> dict[str, tuple[Rule, ...]]:
    return {"rules": rules}


# ---------------------------------------------------------------------------
# The schema. Defaults are the paper's settings (see ../shared/DESIGN.md).


@dataclass(frozen=True)
class ScenarioConfig:
    """The task: which environment and how much observation noise it adds (σ_env)."""

    env_id: str = field(default="LunarLander-v3", metadata=_rules(known_env_id))
    obs_noise_std: float = field(default=0.01, metadata=_rules(at_least(0.0)))


@dataclass(frozen=True)
class AEConfig:
    """The denoising-contractive autoencoder and its pretraining."""

    latent_dim: int = field(default=4, metadata=_rules(at_least(1)))
    hidden_dim: int = field(default=64, metadata=_rules(at_least(1)))
    contractive_lambda: float = field(default=1e-4, metadata=_rules(at_least(0.0)))
    noise_std: float = field(default=0.01, metadata=_rules(at_least(0.0)))
    lr: float = field(default=1e-3, metadata=_rules(greater_than(0.0)))
    batch_size: int = field(default=64, metadata=_rules(at_least(1)))
    patience: int = field(default=1000, metadata=_rules(at_least(1)))
    # The paper gives no step count. 5000 steps of 64 = 16 passes over the dataset; by
    # then the validation loss has flattened for latent 4 and up (docs/benchmarks.md).
    max_steps: int = field(default=5_000, metadata=_rules(at_least(1)))
    # How often (in steps) the validation loss is measured for early stopping.
    eval_every: int = field(default=100, metadata=_rules(at_least(1)))
    dataset_size: int = field(default=20_000, metadata=_rules(at_least(2)))
    validation_size: int = field(default=1_000, metadata=_rules(at_least(1)))
    bounds: Literal["env", "paper", "rollouts"] = "env"


@dataclass(frozen=True)
class DQNConfig:
    """DQN; the paper's values, completed from the widely used LunarLander reference."""

    hidden_sizes: tuple[int, ...] = field(
        default=(64, 64), metadata=_rules(non_empty, each_at_least(1))
    )
    lr: float = field(default=5e-4, metadata=_rules(greater_than(0.0)))
    gamma: float = field(default=0.99, metadata=_rules(in_half_open(0.0, 1.0)))
    tau: float = field(default=1e-3, metadata=_rules(in_half_open(0.0, 1.0)))
    batch_size: int = field(default=64, metadata=_rules(at_least(1)))
    buffer_size: int = field(default=100_000, metadata=_rules(at_least(1)))
    learn_every: int = field(default=4, metadata=_rules(at_least(1)))
    eps_start: float = field(default=1.0, metadata=_rules(in_closed(0.0, 1.0)))
    eps_end: float = field(default=0.01, metadata=_rules(in_closed(0.0, 1.0)))
    eps_decay: float = field(default=0.995, metadata=_rules(in_half_open(0.0, 1.0)))


@dataclass(frozen=True)
class BudgetConfig:
    """How long each agent trains: episodes, optionally capped by env steps."""

    episodes: int = field(default=1000, metadata=_rules(at_least(1)))
    max_env_steps: int | None = field(default=None, metadata=_rules(at_least(1)))


@dataclass(frozen=True)
class MetricsConfig:
    """Sample-efficiency metric settings: threshold T, window W, evaluation episodes."""

    threshold: float = 200.0
    window: int = field(default=100, metadata=_rules(at_least(1)))
    eval_episodes: int = field(default=10, metadata=_rules(at_least(0)))


@dataclass(frozen=True)
class TrialConfig:
    """One trial: K seeds of one arm on one scenario."""

    seed: int = field(default=0, metadata=_rules(at_least(0)))
    seeds: int = field(default=4, metadata=_rules(at_least(1)))
    arm: Literal["ae", "baseline"] = "ae"
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    ae: AEConfig = field(default_factory=AEConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)

    @property
    def seed_list(self) -> list[int]:
        """The K per-agent seeds: ``seed, seed+1, …``. Agent k's streams derive from these."""
        return [self.seed + k for k in range(self.seeds)]

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved config as plain YAML/JSON-able data."""
        return _to_plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Any, path: str = "") -> TrialConfig:
        return build(cls, data, path)

    def with_overrides(self, overrides: Mapping[str, Any]) -> TrialConfig:
        """A new config with dotted-path values replaced, validated again."""
        data = self.to_dict()
        for dotted, value in overrides.items():
            set_dotted(data, dotted, value)
        return TrialConfig.from_dict(data)


def load_trial_config(path: str | Path) -> TrialConfig:
    """Load and validate a trial config file. Raises ConfigError (one line, with the path)."""
    data = load_yaml_mapping(path, error=ConfigError)
    return TrialConfig.from_dict(data)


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
            close = difflib.get_close_matches(str(value), [str(a) for a in args], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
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
    if isinstance(instance, DQNConfig) and instance.eps_end > instance.eps_start:
        raise ConfigError(
            _join(path, "eps_end"),
            f"must be <= eps_start ({instance.eps_start:g}), got {instance.eps_end:g}",
        )


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_plain(v) for v in value]
    return value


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
