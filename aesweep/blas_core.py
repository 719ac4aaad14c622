"""One BLAS kernel on every x86-64 host: NumPy's OpenBLAS pinned to its Haswell core.

The act step's matmuls are NumPy's (:mod:`aesweep.numerics`), and NumPy's OpenBLAS picks
its kernels by the CPU it finds when it loads: on an AVX-512 host it takes its SkylakeX
kernels, whose sums round otherwise than the Haswell (AVX2) kernels of an AVX2 host. The
numerics battery told the two apart (``act`` 0b3b2c53 against a990e5fa), so results from
the two kinds of host never pooled, and a race begun on one was refused on the other.
torch's kernels compute alike on both (``learn``, ``adam``, ``ae_forward`` and
``contractive`` agree natively on session 20's AMD AVX-512 host; an Intel one is untried).

:func:`pin` fixes the choice in code: ``OPENBLAS_CORETYPE=Haswell`` wherever the CPU has
the instructions those kernels run (AVX2 and FMA; Linux's ``/proc/cpuinfo`` tells), set
before NumPy loads. ``import aesweep`` calls it first, so every aesweep process (the CLI,
a test session whose conftest imports aesweep first) runs the one kernel, and so do the
processes it starts, which inherit the variable. A cluster's workers were started by
``ray start``, not by aesweep: :mod:`aesweep.cluster` has each of them run :func:`pin`
when it starts (Ray's ``worker_process_setup_hook``), by its own CPU, so a node without
AVX2 keeps OpenBLAS's choice rather than faulting. A core the user set wins (the tests
force others with it), as does ``AESWEEP_NATIVE_BLAS=1`` (OpenBLAS chooses by the CPU).

A process that loaded NumPy before aesweep has its core already: its children are told
that core, so that they compute as it does, and it warns when that is not the pinned
one. The numerics battery checks what every process computes in any case, so results
computed otherwise are told apart, never pooled.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys
import warnings

CORE_VAR = "OPENBLAS_CORETYPE"
CORE = "Haswell"
NATIVE_VAR = "AESWEEP_NATIVE_BLAS"
NEEDS = ("avx2", "fma")  # what the Haswell kernels execute; without them they would fault
# The names OpenBLAS builds export for their core's name (NumPy 2's scipy-openblas,
# NumPy 1.26's 64-bit build, a plain build).
_CORENAME_SYMBOLS = (
    "scipy_openblas_get_corename64_",
    "openblas_get_corename64_",
    "openblas_get_corename",
)
# What the user set before aesweep did anything: passed on to a cluster's workers.
USER_SETTINGS = {k: os.environ[k] for k in (CORE_VAR, NATIVE_VAR) if os.environ.get(k)}


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags (Linux); empty where they cannot be read."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def core_for(machine: str, flags: set[str]) -> str | None:
    """The OpenBLAS core to pin on this machine, or None to leave the choice to OpenBLAS
    (not x86-64, or a CPU without AVX2 and FMA, or flags that cannot be read: ARM's
    kernels are other code, and an older x86 CPU cannot run the Haswell kernels)."""
    if machine.lower() != "x86_64":
        return None
    return CORE if all(flag in flags for flag in NEEDS) else None


def host_core() -> str | None:
    """The core :func:`pin` chooses on this host."""
    return core_for(platform.machine(), cpu_flags())


def loaded_core() -> str | None:
    """The core NumPy's OpenBLAS runs in this process; None if NumPy is not loaded or its
    BLAS does not tell (MKL, Accelerate)."""
    if "numpy" not in sys.modules:
        return None
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            # address perms offset dev inode path (the path may hold spaces)
            paths = {parts[5] for parts in (line.split(None, 5) for line in f) if len(parts) > 5}
    except OSError:
        return None
    libs = [p.strip() for p in paths if "openblas" in os.path.basename(p).lower()]
    libs.sort(key=lambda p: ("numpy" not in p, p))  # NumPy's own copy before a system one
    for path in libs:
        try:
            lib = ctypes.CDLL(path)  # (mapped already: the loaded copy, not a second one)
        except OSError:
            continue
        for name in _CORENAME_SYMBOLS:
            get = getattr(lib, name, None)
            if get is not None:
                get.restype = ctypes.c_char_p
                core = get()
                return core.decode() if core else None
    return None


def pin(environ: dict[str, str] | None = None) -> str | None:
    """Set ``OPENBLAS_CORETYPE`` for this process and its children, unless it is set or
    ``AESWEEP_NATIVE_BLAS=1``. Returns the core in force (None: OpenBLAS's own choice).

    If NumPy is loaded already (a script imported it before aesweep), its core is
    chosen: the children are told that one, so that they compute as this process does
    (the numerics battery would refuse a worker that computes otherwise); a warning says
    so when it is not the pinned core."""
    env = os.environ if environ is None else environ
    if env.get(NATIVE_VAR) == "1" or env.get(CORE_VAR):
        return env.get(CORE_VAR) or None
    pinned = host_core()
    if "numpy" in sys.modules:  # too late to choose for this process: keep its core
        core = loaded_core()
        if pinned is not None and core is not None and core.lower() != pinned.lower():
            warnings.warn(
                f"aesweep: NumPy was loaded before aesweep, so its BLAS runs this CPU's own "
                f"kernels ({core}), not the pinned {pinned}: its numbers pool only with hosts "
                "that compute alike; import aesweep first",
                RuntimeWarning,
                stacklevel=2,
            )
    else:
        core = pinned
    if core is not None:
        env[CORE_VAR] = core
    return env.get(CORE_VAR)


WORKER_SETUP = "aesweep.blas_core.worker_setup"  # (as Ray's runtime_env names it)


def worker_setup() -> None:
    """A cluster worker's setup (Ray's ``worker_process_setup_hook``): pin by this
    node's own CPU, before the worker's task loads NumPy."""
    pin()
