"""Sweep specs: validation of spaces, searches, objectives; `aesweep validate`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from aesweep.config import ConfigError
from aesweep.space import grid_points, load_sweep_spec

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    return path


def test_shipped_search_spaces_are_valid() -> None:
    files = sorted((REPO / "search_spaces").glob("*.yaml"))
    assert {f.name for f in files} >= {"smoke.yaml"}
    for f in files:
        spec = load_sweep_spec(f)
        assert spec.num_samples >= 1 and spec.trial.arm == "ae"


def test_defaults_and_name(tmp_path: Path) -> None:
    spec = load_sweep_spec(
        write(tmp_path, "space: {ae.latent_dim: {type: int, low: 1, high: 16}}\n")
    )
    assert spec.name == "space"  # from the file name
    assert spec.objectives[0].metric == "episodes_to_threshold"
    assert spec.objectives[0].mode == "min"
    assert spec.baseline and spec.scenarios == (0.01,)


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
