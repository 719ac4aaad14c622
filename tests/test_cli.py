"""The CLI as a user runs it: a real subprocess, real files, exit codes (refusals that
end before any work: ``main`` in this process, :mod:`tests.cli_in_process`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.cli_in_process import run_main

REPO = Path(__file__).resolve().parents[1]

TINY = """\
seeds: 2
ae: {latent_dim: 2, max_steps: 100, dataset_size: 500, validation_size: 100}
budget: {episodes: 4}
metrics: {window: 2, eval_episodes: 1}
"""


def aesweep(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "aesweep.cli", *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)


def test_trial_end_to_end_with_baseline(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(TINY)
    proc = aesweep("trial", "t.yaml", "--out", "out", "--baseline", "--episodes", "3", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    assert result["config"]["budget"]["episodes"] == 3  # the override is in the resolved config
    assert [len(r) for r in result["per_seed"]["returns"]] == [3, 3]
    for key in ("config", "arm", "seeds", "per_seed", "aggregate", "ae", "timing", "baseline"):
        assert key in result
    assert set(result["gain"]) == {"per_seed", "aggregate", "probability_of_improvement"}
    assert "episodes_to_threshold" in proc.stdout and "gain" in proc.stdout
    assert "agent-steps/s" in proc.stderr  # the progress bar
    # Its phases are labelled (tqdm rewrites the line: the labels stay in the stream).
    for label in ("ae: pretraining AE", "ae: DQN", "baseline: DQN"):
        assert label in proc.stderr
    # The closing lines time each arm, then the whole command.
    assert "ae arm: wall" in proc.stdout and "AE pretraining" in proc.stdout
    assert "baseline arm: wall" in proc.stdout
    assert proc.stdout.strip().splitlines()[-1].startswith("took ")
    assert " s in all; wrote " in proc.stdout

    # Nothing a user finished is lost: a second run into the same folder is refused.
    again = aesweep("trial", "t.yaml", "--out", "out", cwd=tmp_path)
    assert again.returncode == 2 and "exists; pass --force" in again.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("ae: {latent_dim: 0}\n", "ae.latent_dim: must be >= 1, got 0"),
        ("budget: {episodes: -3}\n", "budget.episodes: must be >= 1, got -3"),
        ("dqn: {gama: 0.9}\n", "dqn.gama: unknown key (did you mean 'gamma'?)"),
        ("[1, 2]\n", "top level must be a mapping"),
    ],
)
def test_bad_config_exits_2_with_one_line(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "bad.yaml").write_text(text)
    for command in (["trial", "bad.yaml", "--out", "out"], ["validate", "bad.yaml"]):
        proc = run_main(*command, cwd=tmp_path)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_bad_override_names_the_flag(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(TINY)
    proc = run_main("trial", "t.yaml", "--out", "out", "--seeds", "0", cwd=tmp_path)
    assert proc.returncode == 2 and "--seeds: must be >= 1, got 0" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_validate_prints_the_resolved_config(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(TINY)
    proc = run_main("validate", "t.yaml", cwd=tmp_path)
    assert proc.returncode == 0
    assert "latent_dim: 2" in proc.stdout and "hidden_dim: 64" in proc.stdout


def test_diverging_trial_exits_1_with_a_short_reason(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(
        "seeds: 2\narm: baseline\ndqn: {lr: 1.0e+30, batch_size: 8}\nbudget: {episodes: 5}\n"
        "metrics: {window: 5}\n"
    )
    proc = aesweep("trial", "t.yaml", "--out", "out", cwd=tmp_path)
    assert proc.returncode == 1
    assert "DivergenceError" in proc.stderr and "non-finite TD loss" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "result.json").exists()


def test_output_path_that_cannot_be_a_folder(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(TINY)
    (tmp_path / "afile").write_text("")
    proc = aesweep("trial", "t.yaml", "--out", "afile/out", cwd=tmp_path)
    assert proc.returncode == 2 and "is not a directory" in proc.stderr
    run = aesweep("run", "t.yaml", "--storage-path", "afile/res", cwd=tmp_path)
    assert run.returncode == 2


def test_trial_given_the_smoke_sweep_points_to_run(tmp_path: Path) -> None:
    smoke = REPO / "search_spaces" / "smoke.yaml"
    proc = run_main("trial", str(smoke), "--out", "out", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"aesweep: error: {smoke}: a sweep spec (it has 'space'), not a trial config: "
        f"`aesweep run {smoke}` runs it"
    ]
    assert not (tmp_path / "out").exists()


def test_deep_nesting_exits_2_not_with_a_recursion_error(tmp_path: Path) -> None:
    (tmp_path / "deep.yaml").write_text("seeds: " + "[" * 100_000 + "]" * 100_000 + "\n")
    for command in (["trial", "deep.yaml", "--out", "out"], ["validate", "deep.yaml"]):
        proc = aesweep(*command, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip().splitlines() == [
            "aesweep: error: deep.yaml: nested deeper than 50 levels at line 1"
        ]


def test_missing_sweep_folder_is_named(tmp_path: Path) -> None:
    proc = run_main("status", "res/nothing", cwd=tmp_path)
    assert proc.returncode == 2
    assert (
        proc.stderr.strip()
        == "aesweep: error: res/nothing: no such folder; give DIR/NAME of a sweep"
    )


def test_override_that_breaks_another_rule_names_the_flag(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(TINY)
    proc = run_main("trial", "t.yaml", "--out", "out", "--episodes", "1", cwd=tmp_path)
    assert proc.returncode == 2 and not (tmp_path / "out").exists()
    assert "with --episodes 1: metrics.window: must be <= budget.episodes (1), got 2" in proc.stderr
    proc = run_main("trial", "t.yaml", "--out", "out", "--seeds", "65", cwd=tmp_path)
    assert proc.returncode == 2 and "--seeds: must be <= 64, got 65" in proc.stderr


def test_a_closed_pipe_stops_quietly(tmp_path: Path) -> None:
    # `aesweep validate SPEC | head -0`: the reader is gone before the first line.
    proc = subprocess.Popen(
        [sys.executable, "-m", "aesweep.cli", "validate", str(REPO / "search_spaces/optuna.yaml")],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == ""


def test_an_export_of_several_says_which_is_which(capsys: pytest.CaptureFixture[str]) -> None:
    """`export --top 3 --format json` wrote three bare configs: no trial id, rank or
    decision. Each now comes with them, and each YAML document is headed by them."""
    from aesweep.cli import main

    race = str(Path(__file__).resolve().parents[1] / "docs/results/study/race")
    cmd = ["export", race, "--top", "3"]
    assert main([*cmd, "--format", "json"]) == 0  # (in this process: no interpreter start)
    entries = json.loads(capsys.readouterr().out)["configs"]
    assert [(e["rank"], e["trial_id"], e["decision"]) for e in entries] == [
        (1, "baseline", "no candidate decided better"),  # as best.yaml: nothing was
        (2, "paper-latent-4", "undecided"),
        (3, "search-2", "equivalent"),
    ]
    assert entries[0]["config"]["arm"] == "baseline" and entries[1]["config"]["arm"] == "ae"
    assert main(cmd) == 0
    as_yaml = capsys.readouterr().out
    heads = [line for line in as_yaml.splitlines() if line.startswith("# rank")]
    assert heads[1] == "# rank 2: paper-latent-4 of sweep 'study' (undecided)"
    documents = list(yaml.safe_load_all(as_yaml))
    assert [d["arm"] for d in documents] == ["baseline", "ae", "ae"]


def test_an_env_gets_its_own_dqn_settings_or_is_told_they_are_lunarlanders(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On CartPole the LunarLander defaults learned nothing in 150 episodes, and nothing
    said so. CartPole now has settings of its own (the registry's, under the config's
    own dqn.*); an env with none is told."""
    (tmp_path / "cartpole.yaml").write_text(
        "scenario: {env_id: CartPole-v1}\nseeds: 2\nae: {bounds: rollouts}\ndqn: {gamma: 0.98}\n"
    )
    (tmp_path / "acrobot.yaml").write_text(
        "scenario: {env_id: Acrobot-v1}\nseeds: 2\nae: {bounds: env}\n"
    )
    (tmp_path / "lunar.yaml").write_text("seeds: 2\n")
    from aesweep.cli import main

    runs = {}
    for name in ("cartpole", "acrobot", "lunar"):  # (in this process: no interpreter start)
        assert main(["validate", str(tmp_path / f"{name}.yaml")]) == 0
        runs[name] = capsys.readouterr()
    assert "the DQN settings (dqn.*) default to LunarLander's; on Acrobot-v1" in runs["acrobot"].err
    assert "LunarLander's" not in runs["lunar"].err + runs["cartpole"].err
    cartpole = yaml.safe_load(runs["cartpole"].out.split(f"\n{tmp_path / 'cartpole.yaml'}:")[0])
    assert cartpole["dqn"]["lr"] == 1e-3 and cartpole["dqn"]["learn_every"] == 1
    assert cartpole["dqn"]["gamma"] == 0.98  # its own key over the registry's
