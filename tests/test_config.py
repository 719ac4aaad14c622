from __future__ import annotations

import math
from pathlib import Path

import pytest

from aesweep.config import ConfigError, TrialConfig, load_trial_config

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
    assert config.seed_list == [0, 1, 2, 3]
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
    config = TrialConfig().with_overrides({"ae.latent_dim": 12, "budget.episodes": 5})
    assert config.ae.latent_dim == 12 and config.budget.episodes == 5
    with pytest.raises(ConfigError, match=r"ae\.latent_dim: must be >= 1"):
        TrialConfig().with_overrides({"ae.latent_dim": 0})
    with pytest.raises(ConfigError, match="not a field"):
        TrialConfig().with_overrides({"ae.size": 3})


def test_integral_floats_are_accepted_as_ints() -> None:
    assert TrialConfig.from_dict({"budget": {"episodes": 1e3}}).budget.episodes == 1000
    assert math.isclose(TrialConfig.from_dict({"dqn": {"lr": 1}}).dqn.lr, 1.0)
