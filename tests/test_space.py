"""Sweep specs: validation of spaces, searches, objectives; `aesweep validate`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from aesweep.config import ConfigError
from aesweep.metrics import METRIC_NAMES
from aesweep.registry import DIRECTIONS
from aesweep.space import (
    OBJECTIVE_METRICS,
    RUNNING_METRICS,
    grid_points,
    is_sweep_file,
    load_sweep_spec,
)

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    return path


def test_shipped_search_spaces_are_valid() -> None:
    files = sorted((REPO / "search_spaces").glob("*.yaml"))
    assert {f.name for f in files} >= {"smoke.yaml", "smoke_race.yaml"}
    for f in files:
        spec = load_sweep_spec(f)
        assert (spec.is_race or spec.num_samples >= 1) and spec.trial.arm == "ae"


def test_defaults_and_name(tmp_path: Path) -> None:
    spec = load_sweep_spec(
        write(tmp_path, "space: {ae.latent_dim: {type: int, low: 1, high: 16}}\n")
    )
    assert spec.name == "space"  # from the file name
    # AUC by default: it never saturates, where episodes to threshold is mostly censored.
    assert spec.objectives[0].metric == "auc"
    assert spec.objectives[0].mode == "max"
    assert spec.baseline and spec.scenarios == (0.01,)
    assert spec.confirm is None


def test_confirm_settings(tmp_path: Path) -> None:
    text = "space: {ae.latent_dim: {type: int, low: 1, high: 16}}\nconfirm: {top: 2}\n"
    spec = load_sweep_spec(write(tmp_path, text))
    assert spec.confirm is not None
    c = spec.confirm
    assert (c.top, c.round_seeds, c.max_seeds, c.alpha, c.metric, c.episodes) == (
        2, 8, 64, 0.05, "auc", None
    )  # fmt: skip
    assert c.spending is None  # resolved to race.DEFAULT_SPENDING when the race is planned
    refused = {
        "seeds: 65": r"confirm\.seeds: must be <= 64",
        "tpo: 2": r"confirm\.tpo: unknown key",
        "round_seeds: 1": r"confirm\.round_seeds: must be >= 2",
        "round_seeds: 16, max_seeds: 40": r"confirm\.max_seeds: must be a multiple of round_seeds",
        "ceiling_seeds: 60": r"confirm\.ceiling_seeds: must be a multiple of round_seeds \(8\) "
        r"and at least max_seeds \(64\)",
        "seeds: 8, ceiling_seeds: 16": r"confirm\.ceiling_seeds: a fixed design",
        "seeds: 8, round_seeds: 4": r"confirm\.seeds: is a fixed design",
        "alpha: 0.5": r"confirm\.alpha: must be in \(0, 0\.5\)",
        "metric: aucc": r"confirm\.metric: unknown race metric 'aucc' \(did you mean 'auc'\?\)",
        "metric: episodes_to_threshold": r"confirm\.delta: is required with metric",
        "delta: -1": r"confirm\.delta: must be > 0",
        "round_seeds: 2, max_seeds: 256": r"confirm\.max_seeds: must be at most 64 rounds",
        "metric: eval_return}\nmetrics: {eval_episodes: 0": r"eval_return needs evaluation",
        "spending: obf": r"confirm\.spending: spending must be 'obrien-fleming', 'pocock' or",
        "spending: 'hsd:0'": r"confirm\.spending: .*gamma a nonzero number",
        # Undecidable designs, refused before Ray starts with the fewest seeds that could
        # decide (the default top 3 share α 0.05: 0.0167 each).
        "round_seeds: 2, max_seeds: 6": r"confirm\.max_seeds: 6 seeds can never decide anything "
        r"at α 0\.05 over 3 candidate\(s\) \(0\.0167 each\).*smallest max_seeds that could is 8",
        "seeds: 6": r"confirm\.seeds: 6 seeds can never decide.*smallest seeds that could is 7",
        "alpha: 0.003, round_seeds: 2, max_seeds: 8": r"max_seeds: .*0\.001 each.*could is 12",
        "alpha: 0.0001": r"confirm\.max_seeds: .*nor can any: 3\.33e-05 is below 1/4000",
    }
    for given, message in refused.items():
        with pytest.raises(ConfigError, match=message):
            load_sweep_spec(write(tmp_path, text.replace("top: 2", given)))
    fixed = load_sweep_spec(write(tmp_path, text.replace("top: 2", "seeds: 8")))
    assert fixed.confirm is not None and fixed.confirm.seeds == 8
    pocock = load_sweep_spec(write(tmp_path, text.replace("top: 2", "spending: pocock")))
    assert pocock.confirm is not None and pocock.confirm.spending == "pocock"


def test_grid_space(tmp_path: Path) -> None:
    spec = load_sweep_spec(
        write(
            tmp_path,
            "space: {ae.latent_dim: {type: grid, values: [2, 4, 12]}}\nscenarios: [0.01, 0.1]\n",
        )
    )
    assert spec.is_grid and spec.num_samples == 3 and len(spec.scenarios) == 2
    assert grid_points(spec) == [{"ae.latent_dim": v} for v in (2, 4, 12)]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "space: {scenario.obs_noise_std: {type: float, low: 0, high: 1}}",
            "space.scenario.obs_noise_std: cannot be searched: σ_env is the task's difficulty",
        ),
        (
            "space: {ae.latent_dim: {type: int, low: 0, high: 4}}",
            "space.ae.latent_dim.low: must be >= 1, got 0",
        ),
        (
            "space: {ae.latent_dim: {type: int, low: 8, high: 4}}",
            "space.ae.latent_dim: low must be < high",
        ),
        (
            "space: {ae.noise_std: {type: float, low: 0, high: 0.1, log: true}}",
            "space.ae.noise_std.low: a log range needs low > 0",
        ),
        (
            "space: {ae.latnt_dim: {type: int, low: 1, high: 4}}",
            "space.ae.latnt_dim: not a field of the trial config (did you mean 'ae.latent_dim'?)",
        ),
        (
            "space: {ae.latent_dim: {type: range, low: 1, high: 4}}",
            "space.ae.latent_dim.type: must be int, float, choice or grid",
        ),
        (
            "space: {dqn.lr: {type: float, low: 1.0e-4, high: 1.0e-3}}",
            "space.dqn.lr: cannot be searched with a paired baseline",
        ),
        (
            "space: {ae.latent_dim: {type: grid, values: [2]},"
            " ae.noise_std: {type: float, low: 0.1, high: 1}}",
            "cannot mix a grid with sampled values",
        ),
        ("search: {sampler: annealing}", "search.sampler: must be one of"),
        ("objective: {metric: speed}", "objective.metric: unknown metric 'speed'"),
        (
            "scheduler: {type: asha, metric: final_return}",
            "scheduler.metric: must be a running metric",
        ),
        ("scenarios: [0.01, -0.1]", "scenarios[1]: must be >= 0, got -0.1"),
        ("name: ../escape", "name: invalid experiment name '../escape'"),
        ("name: /abs/path", "name: invalid experiment name '/abs/path'"),
        ("spaces: {}", "spaces: unknown key (did you mean 'space'?)"),
        ("arm: baseline\nspace: {}", "arm: a sweep searches the ae arm"),
        ("space: {}", "space: is empty: nothing to search"),
    ],
)
def test_bad_specs_name_their_path(tmp_path: Path, text: str, message: str) -> None:
    if "space" not in text:
        text += "\nspace: {ae.latent_dim: {type: int, low: 1, high: 4}}"
    with pytest.raises(ConfigError) as info:
        load_sweep_spec(write(tmp_path, text + "\n"))
    assert message in str(info.value)


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "aesweep.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_validate_command(tmp_path: Path) -> None:
    good = cli("validate", str(REPO / "search_spaces" / "smoke.yaml"), cwd=tmp_path)
    assert good.returncode == 0 and "valid sweep spec" in good.stdout
    assert "ae.latent_dim: int [2, 12]" in good.stdout
    write(tmp_path, "space: {scenario.obs_noise_std: {type: float, low: 0, high: 1}}\n")
    bad = cli("validate", "space.yaml", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "scenario.obs_noise_std" in bad.stderr and "Traceback" not in bad.stderr
    run = cli("run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert run.returncode == 2 and not (tmp_path / "res").exists()  # nothing started or written


RANGE = "space: {ae.latent_dim: {type: int, low: 1, high: 4}}\n"


@pytest.mark.parametrize(
    ("scheduler", "mode"),
    [
        ("{type: asha, metric: episodes_to_threshold}", "min"),
        ("{type: asha, metric: auc}", "max"),
        ("{type: asha, metric: moving_avg, mode: max}", "max"),
        ("{type: asha}", "max"),
        ("{type: none, metric: episodes_to_threshold}", "min"),
    ],
)
def test_scheduler_mode_follows_its_metric(tmp_path: Path, scheduler: str, mode: str) -> None:
    spec = load_sweep_spec(write(tmp_path, f"scheduler: {scheduler}\n{RANGE}"))
    assert spec.scheduler.mode == mode
    assert spec.to_dict()["scheduler"]["mode"] == mode


def test_objective_mode_follows_its_metric(tmp_path: Path) -> None:
    text = "objective: [steps_to_threshold, {metric: eval_return}, {metric: auc, mode: max}]\n"
    spec = load_sweep_spec(write(tmp_path, text + "baseline: true\n" + RANGE))
    assert [(o.metric, o.mode) for o in spec.objectives] == [
        ("steps_to_threshold", "min"),
        ("eval_return", "max"),
        ("auc", "max"),
    ]


def test_one_table_of_directions() -> None:
    assert set(METRIC_NAMES) <= set(DIRECTIONS)
    assert all(DIRECTIONS[m] == way for m, way in {**OBJECTIVE_METRICS, **RUNNING_METRICS}.items())
    assert {m for m, way in DIRECTIONS.items() if way == "min"} == {
        "episodes_to_threshold",
        "steps_to_threshold",
    }


def test_asha_with_room_to_stop_early(tmp_path: Path) -> None:
    text = (
        "budget: {episodes: 30}\nmetrics: {window: 10}\nscheduler: {type: asha, grace_period: 7}\n"
    )
    spec = load_sweep_spec(write(tmp_path, text + RANGE))
    assert spec.scheduler.grace_period == 7 and spec.scheduler.mode == "max"


@pytest.mark.parametrize(
    "space",
    [
        "{ae.noise_std: {type: int, low: 0, high: 1}}",  # an int range on a float field
        "{ae.latent_dim: {type: int, low: 2.0, high: 8.0}}",  # integral floats
        "{ae.latent_dim: {type: int, low: 1, high: 1024}}",  # up to the bound
        "{ae.latent_dim: {type: choice, values: [2, 4.0]}}",
        "{ae.hidden_dim: {type: int, low: 64, high: 512},"
        " ae.validation_size: {type: int, low: 1000, high: 10000}}",  # the corner fits
        "{ae.bounds: {type: choice, values: [env, paper]}}",
    ],
)
def test_search_parameters_that_suit_their_fields(tmp_path: Path, space: str) -> None:
    spec = load_sweep_spec(write(tmp_path, f"space: {space}\n"))
    assert spec.space


def test_range_on_an_optional_integer(tmp_path: Path) -> None:
    text = "baseline: false\nspace: {budget.max_env_steps: {type: int, low: 1000, high: 5000}}\n"
    assert load_sweep_spec(write(tmp_path, text)).space[0].high == 5000
    bad = text.replace("type: int", "type: float")
    with pytest.raises(
        ConfigError, match=r"space\.budget\.max_env_steps: a float range on an integer"
    ):
        load_sweep_spec(write(tmp_path, bad))


def test_space_corner_names_the_searched_values(tmp_path: Path) -> None:
    text = (
        "seeds: 8\nbaseline: false\nspace:\n"
        "  dqn.buffer_size: {type: choice, values: [100000, 3000000]}\n"
        "  ae.latent_dim: {type: int, low: 2, high: 64}\n"
    )
    with pytest.raises(ConfigError) as info:
        load_sweep_spec(write(tmp_path, text))
    assert str(info.value).startswith(f"{tmp_path / 'space.yaml'}:3: space: ")  # the line
    assert info.value.message.startswith(
        "with every searched size at its largest "
        "(dqn.buffer_size=3000000, ae.latent_dim=64) a trial would need about"
    )
    assert "most of it is the replay buffer" in str(info.value)


def test_a_file_with_a_name_is_a_sweep_spec() -> None:
    assert is_sweep_file({"name": "x", "seeds": 2})
    assert not is_sweep_file({"seeds": 2, "ae": {}})


RACE = """\
seed: 0
ae: {contractive_lambda: 1.0e-4}
candidates:
  - {name: small, ae.latent_dim: 2}
  - {ae.latent_dim: 8, ae.bounds: rollouts}
confirm: {round_seeds: 4, max_seeds: 8, delta: 27}
"""


def test_a_race_spec_races_its_candidates_as_given(tmp_path: Path) -> None:
    spec = load_sweep_spec(write(tmp_path, RACE))
    assert spec.is_race and not spec.space
    assert [c.name for c in spec.candidates] == ["small", "candidate-2"]
    assert dict(spec.candidates[1].params) == {"ae.latent_dim": 8, "ae.bounds": "rollouts"}
    assert spec.confirm is not None and spec.confirm.delta == 27
    # Without `confirm`, a race spec races with the defaults.
    bare = load_sweep_spec(
        write(tmp_path, RACE.replace("confirm: {round_seeds: 4, max_seeds: 8, delta: 27}\n", ""))
    )
    assert bare.confirm is not None and (bare.confirm.round_seeds, bare.confirm.max_seeds) == (
        8,
        64,
    )
    assert spec.to_dict()["candidates"][0] == {"name": "small", "ae.latent_dim": 2}


def race_with(change: str) -> str:
    """RACE with the top-level block of ``change``'s key replaced by ``change``."""
    key = change.split(":")[0]
    blocks, current = [], ""
    for line in RACE.splitlines(keepends=True):
        if not line.startswith(" ") and current:
            blocks.append(current)
            current = ""
        current += line
    blocks.append(current)
    return "".join(b for b in blocks if not b.startswith(key + ":")) + change + "\n"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            "space: {ae.latent_dim: {type: int, low: 1, high: 4}}",
            "candidates: a race spec races configs as given",
        ),
        ("scheduler: {type: asha}", "scheduler: a race spec runs every candidate to its budget"),
        ("baseline: false", "baseline: is false: a race spec races"),
        ("candidates: []", "candidates: must be a non-empty list"),
        ("candidates: [3]", "candidates[0]: must be a mapping"),
        (
            "candidates: [{ae.latnt_dim: 2}]",
            "candidates[0].ae.latnt_dim: not a field of the trial config (did you mean "
            "'ae.latent_dim'?)",
        ),
        ("candidates: [{seed: 3}]", "candidates[0].seed: cannot be set per candidate"),
        (
            "candidates: [{budget.episodes: 30}]",
            "candidates[0].budget.episodes: cannot be set per candidate",
        ),
        (
            "candidates: [{scenario.obs_noise_std: 0.1}]",
            "candidates[0].scenario.obs_noise_std: cannot be set per candidate",
        ),
        (
            "candidates: [{dqn.lr: 0.01}]",
            "candidates[0].dqn.lr: cannot be set per candidate: the paired baseline",
        ),
        ("candidates: [{ae.latent_dim: 0}]", "candidates[0].ae.latent_dim: must be"),
        (
            "candidates: [{name: a/b, ae.latent_dim: 2}]",
            "candidates[0].name: invalid experiment name",
        ),
        (
            "candidates: [{name: a, ae.latent_dim: 2}, {name: a, ae.latent_dim: 3}]",
            "candidates[1].name: 'a' names an earlier candidate too",
        ),
        (
            "candidates: [{ae.latent_dim: 4}, {ae.latent_dim: 4, ae.bounds: env}]",
            "candidates[1]: is the same config as 'candidate-1'",
        ),
        ("confirm: {top: 2}", "confirm.top: a race spec races every candidate"),
    ],
)
def test_bad_race_specs_name_their_path(tmp_path: Path, change: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_sweep_spec(write(tmp_path, race_with(change)))
    assert message in str(info.value)


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("seeds: 4\nae:\n  latent_dim: 0\n", 3),
        ("space:\n  ae.latent_dim: {type: int, low: 8, high: 4}\n", 2),
        ("space:\n  ae.latent_dim:\n    type: int\n    low: 0.5\n    high: 4\n", 4),
        ("candidates:\n  - {name: a, ae.latent_dim: 2}\n  - {name: b, ae.latnt_dim: 3}\n", 3),
        ("space: {ae.latent_dim: {type: int, low: 1, high: 4}}\nscenarios: [0.01,\n  -0.1]\n", 3),
    ],
)
def test_an_error_names_the_file_and_line(tmp_path: Path, text: str, line: int) -> None:
    with pytest.raises(ConfigError) as info:
        load_sweep_spec(write(tmp_path, text))
    assert str(info.value).startswith(f"{tmp_path / 'space.yaml'}:{line}: ")
