"""The baseline cache key changes with the code and libraries a baseline depends on."""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import pytest

from aesweep.config import TrialConfig
from aesweep.fingerprint import (
    BASELINE_MODULES,
    PACKAGE_DIR,
    TRIAL_MODULES,
    baseline_fingerprint,
    library_versions,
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
