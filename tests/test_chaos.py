"""A short chaos run (benchmarks/chaos.py): every kind of kill, once, on a local folder;
the results must equal a calm run's. The full run (30 trials, 20+ kills, also onto
s3://) is the benchmark's, with its findings in docs/reliability.md."""

from __future__ import annotations

import pytest

from benchmarks.chaos import chaos_run
from tests.ray_cluster import episodes


@pytest.mark.slow
def test_a_short_chaos_run_changes_no_number() -> None:
    # Each kill while a worker is held at a failpoint: none can miss, however fast the host.
    found = chaos_run(
        "local",
        trials=6,
        episodes=episodes(40),
        every=(0, 0),
        min_each=1,
        seed=1,
        max_kills=4,
        at_points=True,
    )
    assert found["failures"] == [], found
    assert found["configs_equal"] and found["results_equal"]
    assert found["kills"] == {"worker": 1, "raylet": 1, "driver": 1, "head": 1}, found["kills"]
