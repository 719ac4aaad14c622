"""Sweeps on a real two-node Ray cluster on this machine (two raylets)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from aesweep import blas_core, failpoints, fingerprint
from tests.ray_cluster import HANG_S, LocalCluster, episodes, free_port

REPO = Path(__file__).resolve().parents[1]

SPEC = """\
name: {name}
seeds: 2
ae: {{max_steps: 100, dataset_size: 1000, validation_size: 200}}
budget: {{episodes: {episodes}}}
metrics: {{window: 5, eval_episodes: 1}}
space:
  ae.latent_dim: {{type: grid, values: [2, 5]}}
search: {{max_concurrent: 2}}
baseline: false
report_every: 5
checkpoint_every: 10
"""


@pytest.fixture()
def two_nodes() -> Iterator[tuple[LocalCluster, int]]:
    cluster = LocalCluster(Path("/tmp") / f"aesweep-ray2-{os.getpid()}", num_cpus=1)
    try:
        worker = cluster.add_worker(num_cpus=1)
        yield cluster, worker
    finally:
        cluster.stop()


def run_sweep(
    cluster: LocalCluster, tmp_path: Path, name: str, episodes: int, points: str = ""
) -> subprocess.Popen:
    """The sweep, its failpoints ``points`` switched on (their files in tmp_path/points)."""
    (tmp_path / f"{name}.yaml").write_text(SPEC.format(name=name, episodes=episodes))
    cmd = [
        sys.executable,
        "-m",
        "aesweep.cli",
        "run",
        f"{name}.yaml",
        "--storage-path",
        "res",
        "--address",
        cluster.address,
    ]
    env = {**cluster.client_env}
    if points:
        env |= {failpoints.SPEC_VAR: points, failpoints.DIR_VAR: str(tmp_path / "points")}
    return subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )


def test_trials_spread_over_both_nodes(two_nodes: tuple[LocalCluster, int], tmp_path: Path) -> None:
    cluster, _ = two_nodes
    proc = run_sweep(cluster, tmp_path, "spread", episodes=20)
    out, _ = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 0, out.decode()[-3000:]
    summary = json.loads((tmp_path / "res" / "spread" / "summary.json").read_text())
    assert summary["status_counts"] == {"TERMINATED": 2}
    # One CPU per node and two trials at once: each node ran one.
    assert len({t["node_id"] for t in summary["trials"]}) == 2
    # Both computed what this process computes: the run took the pinned BLAS core to
    # nodes started without it (on an AVX-512 host their OpenBLAS would pick its own).
    finals = sorted((tmp_path / "res" / "spread").glob("scenario-*/*/checkpoint_*/result.json"))
    assert finals
    codes = {json.loads(f.read_text())["code"]["numerics"] for f in finals}
    assert codes == {fingerprint.numerics()}
    # Each worker pins as it starts, before its task can load NumPy: a task that imports
    # nothing of aesweep (defined in the driver's __main__, so sent by value) finds the pin.
    probe = subprocess.run(
        [sys.executable, "-c", _WORKER_PIN_PROBE, cluster.address],
        cwd=tmp_path,
        env={k: v for k, v in cluster.client_env.items() if k != blas_core.CORE_VAR},
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert probe.returncode == 0, probe.stderr[-3000:]
    assert json.loads(probe.stdout.splitlines()[-1]) == [blas_core.host_core(), False]


_WORKER_PIN_PROBE = """import json, os, sys
from aesweep import auth
auth.prepare_client(joining=True)
from aesweep import cluster
import ray
cluster.connect(sys.argv[1])
def probe():
    return [os.environ.get("OPENBLAS_CORETYPE"), "aesweep.trainable" in sys.modules]
print(json.dumps(ray.get(ray.remote(probe).remote())))
"""


@pytest.mark.slow
def test_killed_worker_node_loses_nothing(
    two_nodes: tuple[LocalCluster, int], tmp_path: Path
) -> None:
    cluster, worker = two_nodes
    budget = episodes(80)
    proc = run_sweep(
        cluster, tmp_path, "nodekill", episodes=budget, points="after-checkpoint=pause"
    )
    exp = tmp_path / "res" / "nodekill" / "scenario-0"
    points = tmp_path / "points"
    # Both trials held just after a checkpoint (one on each node): under way when the
    # worker node dies, whatever the host's speed.
    deadline = time.monotonic() + 900  # a bound on a hang, not a tuning
    while len({hold.pid for hold in failpoints.held(points, "after-checkpoint")}) < 2:
        assert proc.poll() is None, "the sweep ended before both trials were held"
        assert time.monotonic() < deadline, "the two trials were not both held in 900 s"
        time.sleep(failpoints.POLL_S)
    failpoints.switch_off(points, "after-checkpoint")
    assert cluster.kill_worker(worker) > 0
    for hold in failpoints.held(points):  # the head's trial goes on
        failpoints.release(hold)
    out, _ = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 0, out.decode()[-3000:]
    summary = json.loads((tmp_path / "res" / "nodekill" / "summary.json").read_text())
    assert summary["status_counts"] == {"TERMINATED": 2}
    for trial in summary["trials"]:
        assert trial["finished_budget"]
        (final,) = sorted(exp.glob(f"*_{trial['trial_id']}_*/checkpoint_*/result.json"))[-1:]
        result = json.loads(final.read_text())
        assert [len(r) for r in result["per_seed"]["returns"]] == [budget] * 2  # nothing lost
    # The trial from the dead node finished on the head.
    assert len({t["node_id"] for t in summary["trials"]}) == 1


@pytest.mark.slow
def test_the_local_cluster_script_stops_its_own_cluster_and_no_other(tmp_path: Path) -> None:
    """`cluster/local-cluster.sh stop` ran `ray stop --force`, which stops every Ray on
    the machine, another user's too. Now only the processes of its own cluster."""
    other = LocalCluster(Path("/tmp") / f"aesweep-other-{os.getpid()}", num_cpus=1)
    temp = Path("/tmp") / f"aesweep-script-{os.getpid()}"
    (tmp_path / "home").mkdir()
    env = {
        **{k: v for k, v in os.environ.items() if not k.startswith("RAY_")},
        "HOME": str(tmp_path / "home"),
        "PORT": str(free_port()),
        "DASHBOARD_PORT": str(free_port()),
        "TEMP_DIR": str(temp),
    }
    script = [str(REPO / "cluster" / "local-cluster.sh")]

    def script_processes() -> list[int]:
        _, cmdlines = LocalCluster._process_table()
        return [p for p, c in cmdlines.items() if str(temp).encode() in c and p != os.getpid()]

    try:
        theirs = set(other.processes())
        start = subprocess.run(
            [*script, "start", "1", "1"], env=env, capture_output=True, text=True, timeout=HANG_S
        )
        assert start.returncode == 0, start.stderr
        assert "with 1 worker node(s)" in start.stdout and script_processes()
        stop = subprocess.run(
            [*script, "stop"], env=env, capture_output=True, text=True, timeout=HANG_S
        )
        assert stop.returncode == 0 and "stopped" in stop.stdout, stop.stderr
        assert script_processes() == []
        assert theirs and theirs <= set(other.processes())  # the other Ray lives on
    finally:
        other.stop()
        subprocess.run([*script, "stop"], env=env, capture_output=True, timeout=HANG_S)
        shutil.rmtree(temp, ignore_errors=True)
