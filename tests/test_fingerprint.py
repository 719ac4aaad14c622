"""The baseline cache key changes with the code and libraries a baseline depends on."""

from __future__ import annotations

import shutil
from pathlib import Path

from aesweep.config import TrialConfig
from aesweep.fingerprint import PACKAGE_DIR, baseline_fingerprint, library_versions
from aesweep.results import baseline_key


def test_changing_a_line_of_the_dqn_changes_the_baseline_key(tmp_path: Path) -> None:
    trial = TrialConfig()
    copy = tmp_path / "aesweep"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert baseline_key(trial, baseline_fingerprint(copy)) == baseline_key(trial)
    dqn = copy / "dqn.py"
    text = dqn.read_text()
    assert "soft_update(target, online, dqn.tau)" in text
    dqn.write_text(text.replace("soft_update(target, online, dqn.tau)", "pass", 1))
    assert baseline_key(trial, baseline_fingerprint(copy)) != baseline_key(trial)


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
