"""aesweep: does an autoencoder's latent, appended to the state, make DQN learn faster?

Public API::

    from aesweep import TrialConfig, load_trial_config, run_trial
    result = run_trial(load_trial_config("trial.yaml"), with_baseline=True)
"""

from __future__ import annotations

from typing import Any

from aesweep import blas_core

# First, before anything loads NumPy: its BLAS kernels fixed in code, not by the host.
blas_core.pin()

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DivergenceError",
    "TrialConfig",
    "__version__",
    "load_trial_config",
    "run_arm",
    "run_trial",
]

# torch is slow to import; keep `import aesweep` (and `aesweep validate`) fast by
# importing the heavy parts on first use.
_LAZY = {
    "ConfigError": "aesweep.config",
    "TrialConfig": "aesweep.config",
    "load_trial_config": "aesweep.space",
    "DivergenceError": "aesweep.dqn",
    "run_arm": "aesweep.pipeline",
    "run_trial": "aesweep.pipeline",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'aesweep' has no attribute {name!r}")
