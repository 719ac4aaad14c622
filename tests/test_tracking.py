"""MLflow and W&B: a sweep's runs told to the trackers, once each.

The fast test tells a local SQLite store about the committed study's race (a race spec:
no Ray). The slow ones run real sweeps on a local Ray: against a real `mlflow server`
on loopback (sqlite backend), killed and resumed, read back through its REST API; and
with W&B offline, whose run files are written while nothing reaches the network.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient

from aesweep import failpoints, tracking
from aesweep.results import load_experiment_spec, summarize
from tests.ray_cluster import HANG_S, START_S, LocalCluster, free_port
from tests.test_sweep import (
    _finished_search_trials,
    _held_search_trial,
    run_held_at,
    spec_text,
)

REPO = Path(__file__).resolve().parents[1]


def test_the_studys_race_is_told_once_as_a_parent_run_with_its_configs(tmp_path: Path) -> None:
    exp = tmp_path / "res" / "study"
    shutil.copytree(REPO / "docs/results/study/race", exp)
    with (exp / "spec.yaml").open("a") as f:
        f.write("tracking: {mlflow: {}}\n")
    spec = load_experiment_spec(exp)
    summary = {**summarize(exp), "confirmed": json.loads((exp / "confirm.json").read_text())}
    assert tracking.sync(exp, spec, summary) == 1 + 7  # the race and its 7 configs
    assert tracking.sync(exp, spec, summary) == 0  # told once: nothing new
    client = MlflowClient(tracking_uri=f"sqlite:///{exp / 'mlflow.db'}")
    (experiment,) = [e for e in client.search_experiments() if e.name == "study"]
    runs = client.search_runs([experiment.experiment_id])
    (race,) = [r for r in runs if r.data.tags["aesweep.kind"] == "race"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == race.info.run_id]
    verdicts = {r.info.run_name: r.data.tags["verdict"] for r in children}
    stored = json.loads((exp / "confirm.json").read_text())["candidates"]
    assert verdicts == {c["trial_id"]: c["verdict"] for c in stored}
    latent4 = next(r for r in children if r.info.run_name == "paper-latent-4")
    row = next(c for c in stored if c["trial_id"] == "paper-latent-4")
    assert latent4.data.metrics["seeds"] == 64
    assert latent4.data.metrics["lower"] == pytest.approx(row["decision"]["lower"])
    assert latent4.data.params["ae.latent_dim"] == "4"
    # A parent left half-made by a kill is made again, with its children, never twice.
    key = tracking.race_key(json.loads((exp / "confirm.json").read_text()))
    assert race.data.tags[tracking.KEY_TAG] == key == "race@4"
    client.set_tag(race.info.run_id, tracking.KEY_TAG, f"{key}-in-progress")
    client.set_terminated(race.info.run_id, "RUNNING")
    assert tracking.sync(exp, spec, summary) == 1 + 7
    live = [r for r in client.search_runs([experiment.experiment_id])]
    assert len(live) == 1 + 7


# ---------------------------------------------------------------------------
# On Ray


class MLflowServer:
    """`mlflow server` on loopback with a sqlite backend, stopped at the end."""

    def __init__(self, root: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        mlflow = Path(sys.executable).parent / "mlflow"
        self.proc = subprocess.Popen(
            [
                str(mlflow), "server", "--host", "127.0.0.1", "--port", str(self.port),
                "--backend-store-uri", f"sqlite:///{root / 'server.db'}",
                "--artifacts-destination", str(root / "artifacts"), "--workers", "1",
            ],
            # (No job runner: it starts eight worker processes the tests do not use.)
            env={**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        deadline = time.time() + START_S  # a bound on a hang only
        while True:  # a state, not a duration: its health endpoint answers
            assert self.proc.poll() is None, "mlflow server exited"
            assert time.time() < deadline, "mlflow server never answered"
            try:
                urllib.request.urlopen(f"{self.url}/health", timeout=2).read()
                return
            except OSError:
                time.sleep(0.5)

    def post(self, path: str, body: dict[str, Any]) -> Any:
        request = urllib.request.Request(
            f"{self.url}/api/2.0/mlflow/{path}",
            data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json"},
        )
        return json.loads(urllib.request.urlopen(request, timeout=30).read())

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGTERM)
        self.proc.wait(timeout=60)


@pytest.mark.slow
def test_a_killed_sweep_tells_mlflow_each_trial_once(cluster: LocalCluster, tmp_path: Path) -> None:
    server = MLflowServer(tmp_path)
    try:
        text = spec_text("tracked", samples=3, concurrent=1, episodes=6, sampler="random")
        text += f"tracking: {{mlflow: {{uri: {server.url}, experiment: tracked-test}}}}\n"
        (tmp_path / "space.yaml").write_text(text)
        points = tmp_path / "points"
        driver = run_held_at(cluster, tmp_path, "mid-episode=pause")
        exp = tmp_path / "res" / "tracked" / "scenario-0"

        def after_one(hold: failpoints.Hold) -> bool:  # one told, the second under way
            return len(_finished_search_trials(exp)) >= 1 and _held_search_trial(exp, hold)

        failpoints.wait_held(points, "mid-episode", lambda: driver.poll() is None, after_one)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=60)
        # What a kill during Tune's copy of its state leaves (CI, 2026-12-21): an empty
        # experiment state, here with the searcher's cut in half too.
        (state,) = exp.glob("experiment_state-*.json")
        state.write_bytes(b"")
        (searcher,) = exp.glob("searcher-state-*.pkl")
        searcher.write_bytes(searcher.read_bytes()[: searcher.stat().st_size // 2])
        resume = [sys.executable, "-m", "aesweep.cli", "resume", "res/tracked"]
        done = subprocess.run(
            [*resume, "--address", cluster.address],
            cwd=tmp_path,
            env=cluster.client_env,
            capture_output=True,
            text=True,
            timeout=HANG_S,
        )
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        assert "Tune's saved state is not its last whole save" in done.stdout, done.stdout[:3000]
        summary = json.loads((tmp_path / "res" / "tracked" / "summary.json").read_text())
        name = urllib.request.urlopen(
            f"{server.url}/api/2.0/mlflow/experiments/get-by-name?experiment_name=tracked-test",
            timeout=30,
        ).read()
        experiment = json.loads(name)["experiment"]
        found = server.post("runs/search", {"experiment_ids": [experiment["experiment_id"]]})
        runs = found.get("runs", [])
        keys = [
            next(t["value"] for t in r["data"]["tags"] if t["key"] == tracking.KEY_TAG)
            for r in runs
        ]
        assert sorted(keys) == sorted(
            [f"trial:0:{t['trial_id']}" for t in summary["trials"]] + ["baseline:0"]
        )  # one run per trial and the baseline's: none twice after the kill
        for trial in summary["trials"]:
            (run,) = [r for r in runs if r["info"]["run_name"] == trial["trial_id"]]
            params = {p["key"]: p["value"] for p in run["data"]["params"]}
            metrics = {m["key"]: m["value"] for m in run["data"]["metrics"]}
            assert params["ae.latent_dim"] == str(trial["params"]["ae.latent_dim"])
            assert metrics["auc"] == pytest.approx(trial["metrics"]["auc"])
            assert "auc_ci_low" in metrics and "auc_delta" in metrics
            assert run["info"]["status"] == "FINISHED"
    finally:
        server.stop()


@pytest.mark.slow
def test_wandb_offline_writes_each_trials_run_files_and_sends_nothing(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    text = spec_text("wandbed", samples=2, concurrent=2, episodes=5, sampler="random")
    text += "tracking: {wandb: {mode: offline}}\n"
    (tmp_path / "space.yaml").write_text(text)
    # Nothing may reach the network: W&B's server is a closed port on loopback, and no
    # key is set (offline needs none).
    closed = f"http://127.0.0.1:{free_port()}"
    env = {k: v for k, v in cluster.client_env.items() if not k.startswith("WANDB_")}
    env |= {"WANDB_BASE_URL": closed, "WANDB_DIR": str(tmp_path / "elsewhere")}
    cmd = [sys.executable, "-m", "aesweep.cli", "run", "space.yaml", "--storage-path", "res"]
    proc = subprocess.run(
        [*cmd, "--address", cluster.address],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    exp = tmp_path / "res" / "wandbed"
    runs = sorted((exp / "wandb").glob("offline-run-*"))
    summary = json.loads((exp / "summary.json").read_text())
    assert len(runs) == len(summary["trials"]) + 1  # each trial, and the baseline's
    for run in runs:
        assert list(run.glob("*.wandb")), run  # the run's records, to `wandb sync` later
    assert f"wandb sync {exp}/wandb/offline-run-*" in proc.stdout
