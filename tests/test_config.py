from __future__ import annotations

import math
import pickle
from pathlib import Path

import pytest

from aesweep import config as config_module
from aesweep.config import (
    TRIAL_MEMORY_GIB,
    ConfigError,
    TrialConfig,
    field_type,
    memory_parts,
)
from aesweep.space import load_trial_config
from tests import fake_envs

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

EXAMPLE = """\
seeds: 4
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {latent_dim: 4, contractive_lambda: 1.0e-4, noise_std: 0.01}
budget: {episodes: 600}
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "trial.yaml"
    path.write_text(text)
    return path


def test_issue_example_loads_with_paper_defaults(tmp_path: Path) -> None:
    config = load_trial_config(write(tmp_path, EXAMPLE))
    assert config.seeds == 4 and config.budget.episodes == 600
    assert config.ae.latent_dim == 4 and config.ae.hidden_dim == 64
    assert config.dqn.lr == 5e-4 and config.dqn.tau == 1e-3 and config.dqn.gamma == 0.99
    assert config.dqn.hidden_sizes == (64, 64) and config.dqn.buffer_size == 100_000
    assert len(set(config.seed_list)) == 4  # one seed per agent (see test_seeding)
    # Frozen: configs are values.
    with pytest.raises(AttributeError):
        config.seeds = 2  # type: ignore[misc]


def test_round_trip_through_dict() -> None:
    config = TrialConfig.from_dict({"ae": {"latent_dim": 12}, "dqn": {"hidden_sizes": [32]}})
    assert TrialConfig.from_dict(config.to_dict()) == config
    assert config.to_dict()["dqn"]["hidden_sizes"] == [32]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("ae: {latent_dim: 0}", "ae.latent_dim: must be >= 1, got 0"),
        ("ae: {noise_std: -0.1}", "ae.noise_std: must be >= 0, got -0.1"),
        ("ae: {contractive_lambda: -1}", "ae.contractive_lambda: must be >= 0"),
        ("dqn: {gamma: 1.5}", "dqn.gamma: must be in (0, 1], got 1.5"),
        ("dqn: {gamma: 0}", "dqn.gamma: must be in (0, 1], got 0"),
        ("budget: {episodes: 0}", "budget.episodes: must be >= 1, got 0"),
        ("seeds: two", "seeds: must be an integer, got 'two'"),
        ("seeds: true", "seeds: must be an integer, got True"),
        ("ae: {lr: .nan}", "ae.lr: must be a finite number"),
        ("scenario: {obs_noise_std: .inf}", "scenario.obs_noise_std: must be a finite number"),
        ("arm: baseline2", "arm: must be one of 'ae', 'baseline', got 'baseline2'"),
        ("ae: {latnet_dim: 3}", "ae.latnet_dim: unknown key (did you mean 'latent_dim'?)"),
        ("colour: red", "colour: unknown key"),
        ("ae: 3", "ae: ae must be a mapping, got int"),
        ("dqn: {hidden_sizes: []}", "dqn.hidden_sizes: must not be empty"),
        ("dqn: {hidden_sizes: [64, 0]}", "dqn.hidden_sizes: every entry must be >= 1, got 0"),
        ("dqn: {eps_start: 0.1, eps_end: 0.5}", "dqn.eps_end: must be <= eps_start"),
        ("scenario: {env_id: LunarLandr-v3}", "did you mean 'LunarLander-v3'?"),
        ("ae: {bounds: table}", "ae.bounds: must be one of 'env', 'paper', 'rollouts'"),
        ("scenario: {backend: envpol}", "scenario.backend: must be one of 'gymnasium', 'envpool'"),
        (
            "scenario: {env_id: CartPole-v1}",
            "ae.bounds: 'env' samples the AE's states within the env's observation bounds, "
            "but 'CartPole-v1' has unbounded observations; use 'rollouts'",
        ),
        (
            "scenario: {env_id: CartPole-v1}\nae: {bounds: paper}",
            "ae.bounds: 'paper' bounds are LunarLander's state ranges",
        ),
        (
            "scenario: {env_id: CartPole-v1, backend: envpool}\nae: {bounds: rollouts}",
            "scenario.backend: envpool is checked for LunarLander-v3 only",
        ),
    ],
)
def test_bad_values_name_their_yaml_path(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_trial_config(write(tmp_path, text))
    assert message in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the file is empty"),
        ("# only a comment\n", "holds no YAML document"),
        ("seeds: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "top level must be a mapping, got list"),
        ("!!python/object/apply:os.system ['true']\n", "YAML tag not allowed"),
        (
            "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
            + "".join(
                f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
                for p, c in zip("abcdefgh", "bcdefghi", strict=True)
            )
            + "seeds: 1\n",
            "too many YAML nodes",
        ),
    ],
)
def test_bad_files_are_refused(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        load_trial_config(write(tmp_path, text))


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_trial_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_trial_config(tmp_path)


def test_overrides_are_validated_again() -> None:
    changes = {"ae.latent_dim": 12, "budget.episodes": 5, "metrics.window": 5}
    config = TrialConfig().with_overrides(changes)
    assert config.ae.latent_dim == 12 and config.budget.episodes == 5
    with pytest.raises(ConfigError, match=r"ae\.latent_dim: must be >= 1"):
        TrialConfig().with_overrides({"ae.latent_dim": 0})
    with pytest.raises(ConfigError, match="not a field"):
        TrialConfig().with_overrides({"ae.size": 3})


def test_integral_floats_are_accepted_as_ints() -> None:
    assert TrialConfig.from_dict({"budget": {"episodes": 1e3}}).budget.episodes == 1000
    assert math.isclose(TrialConfig.from_dict({"dqn": {"lr": 1}}).dqn.lr, 1.0)


# Each bounded field, its largest allowed value, and the name of the bound.
BOUNDS = [
    ("seeds", "MAX_SEEDS"),
    ("ae.latent_dim", "MAX_LATENT"),
    ("ae.hidden_dim", "MAX_HIDDEN"),
    ("ae.batch_size", "MAX_BATCH"),
    ("ae.patience", "MAX_AE_STEPS"),
    ("ae.max_steps", "MAX_AE_STEPS"),
    ("ae.eval_every", "MAX_AE_STEPS"),
    ("ae.dataset_size", "MAX_AE_DATA"),
    ("ae.validation_size", "MAX_AE_DATA"),
    ("dqn.batch_size", "MAX_BATCH"),
    ("dqn.buffer_size", "MAX_BUFFER"),
    ("budget.episodes", "MAX_EPISODES"),
    ("budget.max_env_steps", "MAX_ENV_STEPS"),
    ("metrics.window", "MAX_EPISODES"),
    ("metrics.eval_episodes", "MAX_EVAL_EPISODES"),
]
# The smallest config around each field, so only the field under test is large.
SMALL = {
    "seeds": 1,
    "ae": {"dataset_size": 2, "validation_size": 1, "batch_size": 1, "hidden_dim": 1},
    "dqn": {"buffer_size": 1, "batch_size": 1, "hidden_sizes": [1]},
    "budget": {"episodes": 100_000},
    "metrics": {"window": 1},
}


@pytest.mark.parametrize(("dotted", "bound"), BOUNDS, ids=[b[0] for b in BOUNDS])
def test_every_size_has_an_upper_bound(dotted: str, bound: str) -> None:
    high = getattr(config_module, bound)
    small = TrialConfig.from_dict(SMALL)
    extra = {"dqn.buffer_size": high} if dotted == "dqn.batch_size" else {}
    assert small.with_overrides({**extra, dotted: high}).to_dict() is not None  # the bound fits
    with pytest.raises(ConfigError) as info:
        small.with_overrides({dotted: high + 1})
    assert str(info.value) == f"{dotted}: must be <= {high}, got {high + 1}"


def test_dqn_layers_are_bounded() -> None:
    TrialConfig.from_dict({"dqn": {"hidden_sizes": [4096] * 2, "buffer_size": 1000}, "seeds": 1})
    with pytest.raises(ConfigError, match=r"dqn\.hidden_sizes: every entry must be <= 4096"):
        TrialConfig.from_dict({"dqn": {"hidden_sizes": [64, 4097]}})
    with pytest.raises(ConfigError, match=r"dqn\.hidden_sizes: must have at most 8 entries"):
        TrialConfig.from_dict({"dqn": {"hidden_sizes": [64] * 9}})


def test_large_but_plausible_trials_fit() -> None:
    """Well above the paper's sizes, yet inside one trial's share of the machine."""
    big = TrialConfig.from_dict(
        {
            "seeds": 16,
            "ae": {"latent_dim": 12, "hidden_dim": 256, "dataset_size": 200_000},
            "dqn": {"buffer_size": 1_000_000, "hidden_sizes": [256, 256], "batch_size": 256},
            "budget": {"episodes": 5000},
        }
    )
    total = sum(size for size, _, _ in memory_parts(big).values())
    assert 1 * 2**30 < total < TRIAL_MEMORY_GIB * 2**30


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"seeds": 64, "dqn": {"buffer_size": 10_000_000}},
            "dqn.buffer_size: a trial would need about 129.0 GiB, more than the 12 GiB one "
            "trial may use on this 24 GiB machine; most of it is the replay buffer (seeds",
        ),
        (  # the baseline arm has no latent in its replay rows
            {"arm": "baseline", "seeds": 64, "dqn": {"buffer_size": 2_000_000}},
            "(seeds × dqn.buffer_size × (2 × 8 + 3) × 4 bytes × 2 = 18.1 GiB)",
        ),
        (
            {"seeds": 64, "dqn": {"hidden_sizes": [4096] * 8, "buffer_size": 1000}},
            "dqn.hidden_sizes: a trial would need",
        ),
        (
            {"seeds": 64, "dqn": {"batch_size": 65_536, "buffer_size": 65_536}},
            "dqn.batch_size: a trial would need",
        ),
        ({"seeds": 32, "ae": {"hidden_dim": 4096}}, "ae.hidden_dim: a trial would need"),
        ({"seeds": 8, "ae": {"batch_size": 65_536, "hidden_dim": 2048}}, "ae.batch_size: a trial"),
    ],
)
def test_a_trial_that_would_not_fit_in_memory(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        TrialConfig.from_dict(data)
    assert message in str(info.value)


def test_contractive_term_counts_only_when_on() -> None:
    """The Jacobian of a big AE batch is the largest part; without λ only validation
    computes it, JACOBIAN_CHUNK samples at a time."""
    ae = {"batch_size": 16_384, "hidden_dim": 2048}
    with pytest.raises(ConfigError, match=r"ae\.batch_size: a trial would need"):
        TrialConfig.from_dict({"seeds": 8, "ae": ae})
    TrialConfig.from_dict({"seeds": 8, "ae": {**ae, "contractive_lambda": 0}})


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("budget: {episodes: 50}", "metrics.window: must be <= budget.episodes (50), got 100"),
        ("budget: {episodes: 5}\nmetrics: {window: 6}", "lower metrics.window or raise budget"),
        ("dqn: {batch_size: 64, buffer_size: 32}", "dqn.batch_size: must be <= buffer_size (32)"),
        ("seeds: 2\nseeds: 3", "duplicate key 'seeds' at line 2 (first at line 1)"),
        ("ae: {latent_dim: 2}\nae: {latent_dim: 3}", "duplicate key 'ae' at line 2"),
        ("metrics: {window: 5, window: 6}", "duplicate key 'metrics.window' at line 1"),
        ("seeds: " + "[" * 51 + "]" * 51, "nested deeper than 50 levels at line 1"),
        ("space: {ae.latent_dim: {type: int, low: 1, high: 4}}", "a sweep spec (it has 'space')"),
        ("objective: auc", "`aesweep run"),
        ("scenario: {env_id: Taxi-v4}", "scenario.env_id: Taxi-v4: DQN here needs a flat Box"),
    ],
)
def test_settings_that_cannot_mean_anything(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_trial_config(write(tmp_path, text + "\n"))
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_nesting_up_to_the_limit_is_fine(tmp_path: Path) -> None:
    # 50 levels (the mapping and 49 lists): read, then refused by the schema.
    with pytest.raises(ConfigError, match="seeds: must be an integer"):
        load_trial_config(write(tmp_path, "seeds: " + "[" * 49 + "]" * 49 + "\n"))


def test_yaml_merge_keys_are_not_duplicates(tmp_path: Path) -> None:
    text = "ae: &a {latent_dim: 2, hidden_dim: 8}\ndqn: {hidden_sizes: [8]}\n"
    assert load_trial_config(write(tmp_path, text)).ae.latent_dim == 2
    merged = "ae: {<<: {latent_dim: 2, hidden_dim: 8}, latent_dim: 3}\n"
    assert load_trial_config(write(tmp_path, merged)).ae.latent_dim == 3


def test_config_error_pickles_with_its_parts() -> None:
    err = ConfigError("ae.latent_dim", "must be >= 1, got 0")
    copy = pickle.loads(pickle.dumps(err))
    assert (copy.path, copy.message, str(copy)) == (err.path, err.message, str(err))
    assert str(pickle.loads(pickle.dumps(ConfigError("", "x.yaml: no such file")))) == (
        "x.yaml: no such file"
    )


def test_field_types() -> None:
    assert field_type("ae.latent_dim") is int
    assert field_type("ae.noise_std") is float
    assert field_type("budget.max_env_steps") is int  # int | None
    assert field_type("seeds") is int


def test_an_env_without_a_time_limit_needs_a_step_cap(tmp_path: Path) -> None:
    fake_envs.register()  # Cliff-v0 has no max_episode_steps
    text = "scenario: {env_id: aesweep-test/Cliff-v0}\nae: {bounds: rollouts}\n"
    with pytest.raises(ConfigError, match=r"budget\.max_env_steps: is required: .* no time limit"):
        load_trial_config(write(tmp_path, text))
    capped = load_trial_config(write(tmp_path, text + "budget: {max_env_steps: 500}\n"))
    assert capped.budget.max_env_steps == 500


def test_the_baseline_arm_needs_no_autoencoder_bounds(tmp_path: Path) -> None:
    config = load_trial_config(write(tmp_path, "arm: baseline\nscenario: {env_id: CartPole-v1}\n"))
    assert config.arm == "baseline"
