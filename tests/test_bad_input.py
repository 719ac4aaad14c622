"""Every bad input, through `validate`, `run` and `trial`: exit 2, one line, nothing done."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from aesweep.cli import main

SPACE = "space: {ae.latent_dim: {type: int, low: 1, high: 4}}\n"
BOMB = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
    for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)

CASES = [
    ("missing file", None, "no such file"),
    ("directory", "DIR", "is a directory"),
    ("empty file", "", "the file is empty"),
    ("not YAML", "seeds: [1, 2\n", "not valid YAML"),
    ("top level not a mapping", "- 1\n- 2\n", "top level must be a mapping"),
    ("unknown key", "latnet: 3\n" + SPACE, "latnet: unknown key"),
    ("unknown nested key", "ae: {latnet_dim: 3}\n" + SPACE, "did you mean 'latent_dim'"),
    ("wrong type", "seeds: many\n" + SPACE, "seeds: must be an integer"),
    ("latent 0", "ae: {latent_dim: 0}\n" + SPACE, "ae.latent_dim: must be >= 1, got 0"),
    ("negative sigma", "ae: {noise_std: -1}\n" + SPACE, "ae.noise_std: must be >= 0"),
    ("negative lambda", "ae: {contractive_lambda: -1}\n" + SPACE, "ae.contractive_lambda"),
    ("gamma above 1", "dqn: {gamma: 1.1}\n" + SPACE, "dqn.gamma: must be in (0, 1]"),
    ("zero episodes", "budget: {episodes: 0}\n" + SPACE, "budget.episodes: must be >= 1"),
    ("NaN", "dqn: {lr: .nan}\n" + SPACE, "dqn.lr: must be a finite number"),
    ("infinity", "scenario: {obs_noise_std: .inf}\n" + SPACE, "must be a finite number"),
    (
        "unknown env id",
        "scenario: {env_id: MoonLander-v3}\n" + SPACE,
        "unknown gymnasium environment",
    ),
    ("python tag", "seeds: !!python/object/apply:os.getpid []\n" + SPACE, "YAML tag not allowed"),
    ("alias bomb", BOMB + SPACE, "too many YAML nodes"),
    (
        "range low >= high",
        "space: {ae.latent_dim: {type: int, low: 5, high: 5}}\n",
        "low must be < high",
    ),
    (
        "log range low <= 0",
        "space: {ae.noise_std: {type: float, low: 0, high: 1, log: true}}\n",
        "a log range needs low > 0",
    ),
    ("unknown sampler", "search: {sampler: bayes}\n" + SPACE, "search.sampler: must be one of"),
    ("name escaping storage", "name: ../../etc\n" + SPACE, "invalid experiment name"),
    ("absolute name", "name: /tmp/x\n" + SPACE, "invalid experiment name"),
]


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    return int(exit_info.value.code or 0), capsys.readouterr().err


@pytest.mark.parametrize(("label", "text", "message"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_refused_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], label: str, text: str | None, message: str
) -> None:
    path = tmp_path / "input.yaml"
    if text == "DIR":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    storage = tmp_path / "results"
    commands = [
        ["validate", str(path)],
        ["run", str(path), "--storage-path", str(storage)],
    ]
    sweep_only = text is not None and text != "DIR" and SPACE not in text and "space" in text
    if not sweep_only and not label.endswith("name") and label != "name escaping storage":
        trial_path = path
        if text not in (None, "DIR"):
            trial_path = tmp_path / "trial.yaml"
            trial_path.write_text(text.replace(SPACE, "").replace("search: {sampler: bayes}\n", ""))
        if label != "unknown sampler":
            commands.append(["trial", str(trial_path), "--out", str(tmp_path / "out")])
    for args in commands:
        start = time.perf_counter()
        code, err = run_cli(args, capsys)
        assert code == 2, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, err)
        assert "Traceback" not in err
        assert time.perf_counter() - start < 5  # refused quickly (no Ray, no training)
    assert not storage.exists() and not (tmp_path / "out").exists()  # nothing written
    assert "ray" not in sys.modules or not sys.modules["ray"].is_initialized()
