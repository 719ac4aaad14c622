"""The baseline cache key changes with the code, libraries and CPU capability a baseline
depends on."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from aesweep.config import TrialConfig
from aesweep.fingerprint import (
    BASELINE_MODULES,
    PACKAGE_DIR,
    TRIAL_MODULES,
    baseline_fingerprint,
    code_fingerprint,
    library_versions,
    source_fingerprint,
)
from aesweep.results import baseline_key


def test_changing_a_line_of_the_dqn_changes_the_baseline_key(tmp_path: Path) -> None:
    trial = TrialConfig()
    copy = tmp_path / "aesweep"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert baseline_key(trial, baseline_fingerprint(copy)) == baseline_key(trial)
    for name, line in [
        ("dqn.py", "loss_count[active] += 1"),
        ("learner.py", "torch._foreach_lerp_(self.target, self.online, self.tau)"),
    ]:
        source = copy / name
        text = source.read_text()
        assert line in text
        source.write_text(text.replace(line, "pass", 1))
        assert baseline_key(trial, baseline_fingerprint(copy)) != baseline_key(trial)
        source.write_text(text)


def _aesweep_imports(module: str) -> set[str]:
    tree = ast.parse((PACKAGE_DIR / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("aesweep."):
            found.add(node.module.split(".")[1])  # type: ignore[union-attr]
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("aesweep.")}
    return found


@pytest.mark.parametrize(
    ("start", "listed"), [("dqn", BASELINE_MODULES), ("pipeline", TRIAL_MODULES)]
)
def test_every_module_the_training_imports_is_in_the_fingerprint(
    start: str, listed: tuple[str, ...]
) -> None:
    # What dqn.py (a baseline) or pipeline.py (a trial) import, transitively; config is
    # listed, its own imports are YAML loading and validation, not arithmetic.
    seen, todo = set(), [start]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        if module != "config":
            todo += sorted(_aesweep_imports(module))
    assert seen <= set(listed), sorted(seen - set(listed))


def test_the_autoencoder_does_not_invalidate_baselines(tmp_path: Path) -> None:
    trial = TrialConfig()
    copy = tmp_path / "aesweep"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "autoencoder.py").write_text("# changed\n")
    assert baseline_key(trial, baseline_fingerprint(copy)) == baseline_key(trial)


def test_library_versions_are_in_the_key() -> None:
    versions = library_versions()
    assert set(versions) == {"torch", "numpy", "scipy", "gymnasium", "box2d"}
    assert versions["torch"].startswith("2.13")
    code = baseline_fingerprint()
    other = {**code, "libraries": {**versions, "numpy": "0.0.1"}}
    assert baseline_key(TrialConfig(), other) != baseline_key(TrialConfig(), code)


def test_envpool_version_is_in_the_keys_of_envpool_runs_only() -> None:
    from aesweep.fingerprint import result_key

    envpool = TrialConfig.from_dict({"scenario": {"backend": "envpool"}})
    assert "envpool" in baseline_fingerprint(backend="envpool")["libraries"]  # type: ignore[operator]
    assert "envpool" not in baseline_fingerprint()["libraries"]  # type: ignore[operator]
    assert baseline_key(envpool) != baseline_key(TrialConfig())
    assert result_key(envpool.to_dict()) != result_key(TrialConfig().to_dict())


_CAPABILITY_PROBE = """
import json

import torch

from aesweep.config import TrialConfig
from aesweep.fingerprint import baseline_fingerprint, result_key
from aesweep.pipeline import run_arm
from aesweep.results import baseline_key

config = TrialConfig.from_dict(
    {
        "arm": "baseline",
        "seeds": 1,
        "budget": {"episodes": 1, "max_env_steps": 20},
        "metrics": {"window": 1, "eval_episodes": 0},
    }
)
result = run_arm(config)
print(
    json.dumps(
        {
            "torch": torch.backends.cpu.get_cpu_capability(),
            "fingerprint": baseline_fingerprint()["cpu_capability"],
            "recorded": result["code"]["cpu_capability"],
            "code": sorted(result["code"]),
            "baseline_key": baseline_key(config),
            "result_key": result_key(config.to_dict()),
        }
    )
)
"""


def _probe(capability: str | None) -> dict[str, Any]:
    """What a fresh interpreter runs with under ATEN_CPU_CAPABILITY (None: unset, native)."""
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    if capability is not None:
        env["ATEN_CPU_CAPABILITY"] = capability
    proc = subprocess.run(
        [sys.executable, "-c", _CAPABILITY_PROBE],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    return dict(json.loads(proc.stdout.splitlines()[-1]))


def test_the_cpu_capability_is_in_the_keys_and_the_result() -> None:
    """torch's kernels differ between instruction sets (other weights under ``default``
    than ``avx2``, same code and versions): a cache key must tell them apart."""
    native, default = _probe(None), _probe("default")
    assert default["torch"] == "DEFAULT"
    for probe in (native, default):  # each records what it ran with
        assert probe["recorded"] == probe["fingerprint"] == probe["torch"]
        assert probe["code"] == [
            "baseline_source_sha256",
            "cpu_capability",
            "libraries",
            "source_sha256",
        ]
    if native["torch"].upper() == "DEFAULT":
        pytest.skip("this machine's native CPU capability is itself DEFAULT")
    assert native["baseline_key"] != default["baseline_key"]
    assert native["result_key"] != default["result_key"]


def test_the_code_a_result_was_computed_with() -> None:
    code = code_fingerprint()
    assert code["source_sha256"] == source_fingerprint(TRIAL_MODULES)
    assert code["baseline_source_sha256"] == source_fingerprint(BASELINE_MODULES)
    assert code["libraries"] == library_versions()
    assert code["cpu_capability"] == baseline_fingerprint()["cpu_capability"]
    assert "envpool" in code_fingerprint("envpool")["libraries"]  # type: ignore[operator]
