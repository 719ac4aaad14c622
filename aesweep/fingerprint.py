"""What a cached result was computed with: aesweep's own source, the libraries' versions
and what the host's kernels compute.

A baseline cached under a key is reused by every later sweep with that key, so the key
must change whenever the code that produced it could: the source text of every module
a baseline's result depends on, the versions of the numerical libraries under it, and
the numerics of the host's kernels (:mod:`aesweep.numerics`: the same code and versions
give other weights under ``ATEN_CPU_CAPABILITY=default`` than under ``avx2``, while an
AVX-512 host computes what an AVX2 one does). The CPU capability's name is recorded
beside them, for the reader; results pool by the numerics, or, for results from before
they were recorded, by the name (:func:`same_kernels`).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from aesweep.registry import BACKENDS

# The modules a baseline's result depends on (the autoencoder is not among them).
# (jsonio: how numbers are stored; trainable: how a baseline trial runs and reports;
# fingerprint: what a result records it was computed with.)
BASELINE_MODULES = (
    "registry",
    "config",
    "env",
    "nets",
    "dqn",
    "learner",
    "seeding",
    "metrics",
    "pipeline",
    "jsonio",
    "trainable",
    "fingerprint",
)
# A trial's result depends on these too.
TRIAL_MODULES = (*BASELINE_MODULES, "autoencoder")
LIBRARIES = ("torch", "numpy", "scipy", "gymnasium", "box2d")

PACKAGE_DIR = Path(__file__).resolve().parent


def source_fingerprint(modules: tuple[str, ...], package_dir: Path = PACKAGE_DIR) -> str:
    """SHA-256 over the named modules' source files, in order, with their names."""
    digest = hashlib.sha256()
    for name in modules:
        digest.update(name.encode() + b"\0")
        digest.update((package_dir / f"{name}.py").read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


def libraries(backend: str = "gymnasium") -> tuple[str, ...]:
    """The libraries a run on ``backend`` depends on."""
    # Only that backend's own: installing EnvPool must not change gymnasium runs' keys.
    return LIBRARIES + BACKENDS[backend].libraries


def library_versions(names: tuple[str, ...] = LIBRARIES) -> dict[str, str]:
    """Installed versions, read from package metadata (nothing is imported)."""
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def cpu_capability() -> str:
    """The instruction set torch's CPU kernels run with ("AVX2", "DEFAULT", ...); it
    honours ``ATEN_CPU_CAPABILITY``, which can only lower it."""
    import torch

    return str(torch.backends.cpu.get_cpu_capability())


def kernel_digests() -> dict[str, str]:
    """Each kernel's digest on this host (:func:`aesweep.numerics.kernel_digests`)."""
    from aesweep import numerics  # (torch and the nets: only when a fingerprint is made)

    return dict(numerics.kernel_digests())


def numerics() -> str:
    """One digest of what this host's kernels compute."""
    from aesweep import numerics as battery

    return battery.numerics_digest(battery.kernel_digests())


NUMERICS_KEYS = ("cpu_capability", "numerics", "numerics_kernels")


def same_kernels(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two records (code fingerprints, checkpoints) were computed by kernels that
    compute alike: by their numerics where both recorded them, else by the CPU
    capability's name (a result from before the numerics pools with its own capability)."""
    if "numerics" in a and "numerics" in b:
        return bool(a["numerics"] == b["numerics"])
    return bool(a.get("cpu_capability") == b.get("cpu_capability"))


def code_differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """The fields in which two code fingerprints differ, by :func:`same_kernels` for the
    kernels ("numerics_kernels: learn, adam" names the kernels that compute otherwise)."""
    keys = sorted((set(a) | set(b)) - set(NUMERICS_KEYS))
    out = [k for k in keys if a.get(k) != b.get(k)]
    if not same_kernels(a, b):
        if "numerics" in a and "numerics" in b:
            ka, kb = a.get("numerics_kernels") or {}, b.get("numerics_kernels") or {}
            kernels = [n for n in sorted(set(ka) | set(kb)) if ka.get(n) != kb.get(n)]
            out.append(f"numerics_kernels: {', '.join(kernels) or 'unknown'}")
        else:
            out.append("cpu_capability")
    return out


def same_code(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    return not code_differences(a, b)


def baseline_fingerprint(
    package_dir: Path = PACKAGE_DIR, backend: str = "gymnasium"
) -> dict[str, object]:
    """What a baseline's cache key holds: no CPU capability's name, so hosts whose
    kernels compute alike share cached baselines."""
    return {
        "source_sha256": source_fingerprint(BASELINE_MODULES, package_dir),
        "libraries": library_versions(libraries(backend)),
        "numerics": numerics(),
    }


def code_fingerprint(
    backend: str = "gymnasium", package_dir: Path = PACKAGE_DIR
) -> dict[str, object]:
    """What a result is computed with (``result["code"]``): the source of a trial's and of
    a baseline's modules, the libraries' versions, the numerics of the kernels (and each
    kernel's digest) and, for the reader, the CPU capability's name."""
    return {
        "source_sha256": source_fingerprint(TRIAL_MODULES, package_dir),
        "baseline_source_sha256": source_fingerprint(BASELINE_MODULES, package_dir),
        "libraries": library_versions(libraries(backend)),
        "cpu_capability": cpu_capability(),
        "numerics": numerics(),
        "numerics_kernels": kernel_digests(),
    }


def result_key(config_data: dict[str, object], package_dir: Path = PACKAGE_DIR) -> str:
    """Identity of a trial's result: its resolved config (seeds included), the code and
    the numerics of the kernels.

    Runs are deterministic, so two trials with one key have the same result.
    """
    import json

    scenario = config_data.get("scenario")
    backend = scenario.get("backend", "gymnasium") if isinstance(scenario, dict) else "gymnasium"
    key = {
        "config": config_data,
        "source_sha256": source_fingerprint(TRIAL_MODULES, package_dir),
        "libraries": library_versions(libraries(backend)),
        "numerics": numerics(),
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]


# What a result says about when and how it was computed, not what it computed.
CIRCUMSTANCES = ("timing", "resumes", "code", "version")


def result_digest(result: dict[str, object]) -> str:
    """SHA-256 of a result's numbers: everything in ``result.json`` but
    :data:`CIRCUMSTANCES` (nested in a paired ``baseline`` too).

    Two runs of one config agree bit for bit exactly when their digests are equal:
    a resumed or retried run must give the digest of a calm one.
    """
    import json

    def numbers(data: dict[str, object]) -> dict[str, object]:
        out = {k: v for k, v in data.items() if k not in CIRCUMSTANCES}
        if isinstance(out.get("baseline"), dict):
            out["baseline"] = numbers(out["baseline"])  # type: ignore[arg-type]
        return out

    # repr-exact floats (json writes the shortest round-tripping form); NaN as NaN.
    text = json.dumps(numbers(result), sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()
