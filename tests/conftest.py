from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

import aesweep  # noqa: F401  (before torch: it pins NumPy's BLAS core before NumPy loads)

# isort: split
import torch

from tests import fake_envs
from tests.ray_cluster import LocalCluster

fake_envs.register()
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def all_cores() -> Iterator[None]:
    """An EnvPool test that fails before closing its envs leaves this thread pinned to one
    core (env.share_one_core); the Ray clusters of later tests would inherit that."""
    cores = os.sched_getaffinity(0)
    yield
    os.sched_setaffinity(0, cores)


@pytest.fixture(autouse=True, scope="session")
def fresh_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Every test, and every process it starts, sees an empty HOME and no Ray auth settings.

    So no test reads or writes the user's ``~/.ray``, and a token left there by an earlier
    run cannot hide a missing step: a fresh machine is the test.
    """
    saved = dict(os.environ)
    home = tmp_path_factory.mktemp("home")
    os.environ["HOME"] = str(home)
    # Nor the machine's cloud credentials: the S3 tests bring their own server and keys.
    for key in [k for k in os.environ if k.startswith(("RAY_AUTH", "AWS_"))]:
        del os.environ[key]
    try:
        yield home
    finally:
        os.environ.clear()
        os.environ.update(saved)


@pytest.fixture(scope="session")
def cluster() -> Iterator[LocalCluster]:
    """The local Ray cluster the sweep and tracking tests share: one start (15-25 s) for
    all of them. A test that needs other settings starts its own."""
    c = LocalCluster(Path("/tmp") / f"aesweep-ray-{os.getpid()}")
    try:
        yield c
    finally:
        c.stop()
