"""The baseline cache key changes with the code, libraries and kernel numerics a baseline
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
    code_differences,
    code_fingerprint,
    cpu_capability,
    library_versions,
    numerics,
    same_code,
    source_fingerprint,
)
from aesweep.results import baseline_key

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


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
from aesweep.fingerprint import baseline_fingerprint, kernel_digests, result_key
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
            "numerics": baseline_fingerprint()["numerics"],
            "kernels": kernel_digests(),
            "recorded": result["code"],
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


def test_the_keys_follow_what_the_kernels_compute_not_their_name() -> None:
    """torch's kernels under ``default`` compute other numbers than under ``avx2`` (same
    code and versions): the keys tell them apart by the numerics battery, which also
    names the kernels that differ. Under ``avx2`` and natively (this host's own
    capability) the keys agree exactly when the numerics do, whatever the names."""
    native, avx2, default = _probe(None), _probe("avx2"), _probe("default")
    assert (avx2["torch"], default["torch"]) == ("AVX2", "DEFAULT")
    for probe in (native, avx2, default):  # each records what it ran with
        code = probe["recorded"]
        assert code["cpu_capability"] == probe["torch"]
        assert (
            code["numerics"] == probe["numerics"] and code["numerics_kernels"] == probe["kernels"]
        )
    differ = [k for k in native["kernels"] if native["kernels"][k] != default["kernels"][k]]
    # torch's kernels compute otherwise; the act step is NumPy's, which ATEN does not touch.
    assert "learn" in differ and "contractive" in differ and "act" not in differ
    assert native["baseline_key"] != default["baseline_key"]
    assert native["result_key"] != default["result_key"]
    assert native["numerics"] == numerics()  # a fresh process computes this one's
    same = native["numerics"] == avx2["numerics"]
    assert (native["baseline_key"] == avx2["baseline_key"]) == same
    assert (native["result_key"] == avx2["result_key"]) == same
    print(f"native {native['torch']} and avx2 compute {'alike' if same else 'otherwise'}")


def test_numpys_blas_kernels_count_though_no_capability_names_them() -> None:
    """The act step's matmuls are NumPy's OpenBLAS, which picks its kernels by the CPU it
    finds (here forced with OPENBLAS_CORETYPE): torch's capability name stays the same,
    the act step's numbers and so the numerics do not."""
    probe = (
        "import json, torch; from aesweep.fingerprint import kernel_digests; "
        "print(json.dumps([str(torch.backends.cpu.get_cpu_capability()), kernel_digests()]))"
    )
    found = {}
    for core in ("Haswell", "Prescott"):
        env = {**os.environ, "OPENBLAS_CORETYPE": core}
        out = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
        )
        found[core] = json.loads(out.stdout.splitlines()[-1])
    (haswell_name, haswell), (prescott_name, prescott) = found["Haswell"], found["Prescott"]
    assert haswell_name == prescott_name
    assert [k for k in haswell if haswell[k] != prescott[k]] == ["act"]


def test_codes_compare_by_their_numerics_and_old_ones_by_the_capability_name() -> None:
    code = code_fingerprint()
    renamed = {**code, "cpu_capability": "AVX512"}  # another name, the same numbers
    assert same_code(code, renamed) and code_differences(code, renamed) == []
    other = {
        **code,
        "numerics": "0" * 16,
        "numerics_kernels": {**code["numerics_kernels"], "adam": "x"},
    }  # type: ignore[dict-item]
    assert code_differences(code, other) == ["numerics_kernels: adam"]
    # A result from before the numerics: pooled with its own capability only.
    old = {k: v for k, v in code.items() if k not in ("numerics", "numerics_kernels")}
    assert same_code(old, code)
    assert code_differences({**old, "cpu_capability": "DEFAULT"}, code) == ["cpu_capability"]
    assert "cpu_capability" not in baseline_fingerprint()  # hosts that compute alike share


def test_the_code_a_result_was_computed_with() -> None:
    code = code_fingerprint()
    assert code["source_sha256"] == source_fingerprint(TRIAL_MODULES)
    assert code["baseline_source_sha256"] == source_fingerprint(BASELINE_MODULES)
    assert code["libraries"] == library_versions()
    assert code["cpu_capability"] == cpu_capability()
    assert code["numerics"] == baseline_fingerprint()["numerics"] == numerics()
    assert "envpool" in code_fingerprint("envpool")["libraries"]  # type: ignore[operator]


@pytest.mark.slow
def test_native_and_avx2_kernels_give_every_per_seed_number_alike(tmp_path: Path) -> None:
    """#29 item 4: the code's numbers are the same natively and under
    ``ATEN_CPU_CAPABILITY=avx2``: an AE trial with its paired baseline, 2 seeds × 100
    episodes, run under each, every per-seed number of both arms compared. (On an AVX2
    host native is AVX2 and this shows only that two processes agree; on an AVX-512 host
    it is the claim itself.)"""
    (tmp_path / "t.yaml").write_text(
        "seeds: 2\nbudget: {episodes: 100}\n"
        "ae: {latent_dim: 4, max_steps: 400, dataset_size: 2000, validation_size: 200}\n"
    )
    results, capabilities = {}, {}
    for run in ("native", "avx2"):
        env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
        if run != "native":
            env["ATEN_CPU_CAPABILITY"] = run
        cmd = [sys.executable, "-m", "aesweep.cli", "trial", "t.yaml", "--out", run, "--baseline"]
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-2000:]
        results[run] = json.loads((tmp_path / run / "result.json").read_text())
        capabilities[run] = results[run]["code"]["cpu_capability"]
    assert capabilities["avx2"] == "AVX2", capabilities  # the setting took
    native, avx2 = results["native"], results["avx2"]
    assert native["seeds"] == avx2["seeds"]
    assert native["per_seed"] == avx2["per_seed"]  # the AE arm: returns, steps, metrics
    assert native["baseline"]["per_seed"] == avx2["baseline"]["per_seed"]
    assert native["code"]["numerics"] == avx2["code"]["numerics"]
