"""NumPy's BLAS kernels fixed in code (aesweep.blas_core), not chosen by the host."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from aesweep import blas_core

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

# A fresh interpreter: the core its OpenBLAS loaded, and what the kernels compute.
_PROBE = """\
import ctypes, json, re, sys
{first}
import numpy
from aesweep.fingerprint import kernel_digests
maps = open("/proc/self/maps").read()
libs = sorted(set(re.findall(r"(/\\S*openblas\\S*\\.so\\S*)", maps)))
core = None
for name in ("scipy_openblas_get_corename64_", "openblas_get_corename"):
    f = getattr(ctypes.CDLL(libs[0]), name, None) if libs else None
    if f is not None:
        f.restype = ctypes.c_char_p
        core = f().decode()
        break
print(json.dumps([core, kernel_digests()]))
"""


def _probe(env: dict[str, str], first: str = "import aesweep") -> tuple[str | None, dict]:
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE.format(first=first)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    core, digests = json.loads(proc.stdout.splitlines()[-1])
    return core, digests


def _unpinned() -> dict[str, str]:
    """This environment without any BLAS setting, the pin's or the user's."""
    return {
        k: v for k, v in os.environ.items() if k not in (blas_core.CORE_VAR, blas_core.NATIVE_VAR)
    }


def test_the_core_follows_the_machine_and_what_its_cpu_can_run() -> None:
    assert blas_core.core_for("x86_64", {"sse2", "avx2", "fma", "avx512f"}) == "Haswell"
    assert blas_core.core_for("x86_64", set()) is None  # flags unknown: nothing forced
    assert blas_core.core_for("x86_64", {"avx", "fma"}) is None  # no AVX2: would fault
    assert blas_core.core_for("x86_64", {"avx2"}) is None
    assert blas_core.core_for("aarch64", {"avx2", "fma"}) is None  # other kernels entirely
    assert blas_core.core_for("arm64", set()) is None


def test_cpu_flags_are_read_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: X\nflags\t\t: fpu sse2 avx2 fma\n\n")
    assert blas_core.cpu_flags(str(info)) == {"fpu", "sse2", "avx2", "fma"}
    assert blas_core.cpu_flags(str(tmp_path / "none")) == set()


def test_a_core_the_user_set_wins_and_native_opts_out() -> None:
    assert blas_core.pin({blas_core.CORE_VAR: "Prescott"}) == "Prescott"
    assert blas_core.pin({blas_core.CORE_VAR: ""}) == blas_core.loaded_core()  # "" is unset
    opted_out: dict[str, str] = {blas_core.NATIVE_VAR: "1"}
    assert blas_core.pin(opted_out) is None and blas_core.CORE_VAR not in opted_out
    # NumPy is loaded here: the core it runs is the one children are told.
    fresh: dict[str, str] = {}
    core = blas_core.loaded_core()
    assert core is not None
    assert blas_core.pin(fresh) == core and fresh[blas_core.CORE_VAR] == core


def test_numpy_loaded_before_aesweep_keeps_its_core_for_the_children() -> None:
    """A script that imports NumPy first has its core chosen by the CPU: aesweep tells
    its children that core, so that they compute as the script does."""
    native_core, _ = _probe({**_unpinned(), blas_core.NATIVE_VAR: "1"})
    probe = "import json, os, numpy, aesweep; print(json.dumps(os.environ['OPENBLAS_CORETYPE']))"
    out = subprocess.run(
        [sys.executable, "-c", probe], env=_unpinned(), capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout.splitlines()[-1]) == native_core
    # It warns where that core is not the pinned one (an AVX-512 host's SkylakeX).
    pinned = blas_core.host_core()
    warned = "NumPy was loaded before aesweep" in out.stderr
    assert warned == (pinned is not None and native_core.lower() != pinned.lower())


def test_import_aesweep_first_loads_the_pinned_core_and_computes_as_it() -> None:
    """A process that imports aesweep before NumPy runs the pinned core, and its kernels
    compute what a process told the core outright computes. On an AVX-512 host the
    native choice (SkylakeX) computes the act step otherwise; on an AVX2 host native and
    pinned are the one core, and only the first two checks can tell."""
    expected = blas_core.host_core()
    if expected is None:  # not x86-64, or no AVX2: OpenBLAS keeps its own choice
        probe = "import os, aesweep; print(os.environ.get('OPENBLAS_CORETYPE'))"
        out = subprocess.run(
            [sys.executable, "-c", probe], env=_unpinned(), capture_output=True, text=True
        )
        assert out.stdout.split() == ["None"], out.stderr
        return
    core, digests = _probe(_unpinned())
    assert core == expected
    told_core, told = _probe({**_unpinned(), blas_core.CORE_VAR: expected}, first="")
    assert told_core == expected and digests == told
    native_core, native = _probe({**_unpinned(), blas_core.NATIVE_VAR: "1"})
    assert native_core is not None
    # The act step is NumPy's; the rest is torch's, which the pin leaves alone.
    assert {k for k in native if native[k] != digests[k]} <= {"act"}
    assert (native["act"] == digests["act"]) == (native_core == expected)
    print(f"native core {native_core}, pinned {expected}")


def test_this_test_session_runs_the_pinned_core() -> None:
    """conftest imports aesweep before torch (which loads NumPy): the tests' own process
    computes what the processes it starts compute."""
    expected = blas_core.host_core()
    assert os.environ.get(blas_core.CORE_VAR) == (expected or blas_core.loaded_core())
    from aesweep.fingerprint import kernel_digests

    _, child = _probe(_unpinned())
    assert kernel_digests() == child
