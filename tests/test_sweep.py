"""Sweeps end to end on a real local Ray cluster, through the CLI as a user runs it."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import optuna
import pytest
import yaml

from aesweep import confirm, failpoints
from aesweep import race as race_rule
from aesweep.config import TrialConfig
from aesweep.fingerprint import code_fingerprint, result_digest
from aesweep.jsonio import read_json_settled
from aesweep.race import decide
from aesweep.results import load_experiment_spec, summarize
from aesweep.search import journal_storage
from tests.cli_in_process import run_main
from tests.ray_cluster import HANG_S, START_S, TINY_FIXED, LocalCluster, free_port
from tests.ray_cluster import episodes as scaled_episodes

TINY_SWEEP = """\
name: {name}
seeds: 2
ae: {{max_steps: 100, dataset_size: 1000, validation_size: 200}}
budget: {{episodes: {episodes}}}
metrics: {{window: 5, eval_episodes: 1}}
space:
  ae.latent_dim: {{type: int, low: 2, high: 8}}
  ae.contractive_lambda: {{type: float, low: 1.0e-6, high: 1.0e-2, log: true}}
search: {{sampler: {sampler}, num_samples: {samples}, max_concurrent: {concurrent}, seed: 3}}
report_every: 5
"""


def spec_text(
    name: str, samples: int = 3, concurrent: int = 2, episodes: int = 10, sampler: str = "tpe"
) -> str:
    return TINY_SWEEP.format(
        name=name,
        samples=samples,
        concurrent=concurrent,
        # Never below TINY_SWEEP's window of 5 when scaled (found: the race-kill test's 5
        # episodes became 3 in fast mode, which the spec refuses).
        episodes=scaled_episodes(episodes, at_least=max(3, min(5, episodes))),
        sampler=sampler,
    )


def aesweep(
    *args: str, cwd: Path, timeout: float = HANG_S, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "aesweep.cli", *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def on_cluster(
    cluster: LocalCluster,
    *args: str,
    cwd: Path,
    timeout: float = HANG_S,
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess[str]:
    """``aesweep ARGS --address`` the cluster, by default as a client holding its token."""
    env = cluster.client_env if env is None else env
    return aesweep(*args, "--address", cluster.address, cwd=cwd, timeout=timeout, env=env)


def test_smoke_sweep_export_and_rerun_exported(cluster: LocalCluster, tmp_path: Path) -> None:
    (tmp_path / "space.yaml").write_text(spec_text("smoke"))
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "smoke"
    summary = json.loads((exp / "summary.json").read_text())
    assert summary["num_trials"] == 3 and summary["status_counts"] == {"TERMINATED": 3}
    # TensorBoard: the event files are in the sweep folder, and the run says how to open
    # them (Tune's own hint named its staging folder under /tmp/ray).
    assert f"tensorboard --logdir {exp.absolute()}" in proc.stdout
    assert "To visualize your results with TensorBoard" not in proc.stdout
    assert len(list(exp.glob("scenario-0/train_trial_*/events.out.tfevents.*"))) == 4
    for trial in summary["trials"]:
        assert trial["finished_budget"] and trial["node_id"] and trial["pid"]
        assert set(trial["params"]) == {"ae.latent_dim", "ae.contractive_lambda"}
        assert 2 <= trial["params"]["ae.latent_dim"] <= 8
        assert len(trial["gain"]["per_seed"]) == 2 and "ci95" in trial["gain"]
        assert trial["metrics"]["episodes_to_threshold"] is not None
    (baseline,) = summary["baselines"]
    assert baseline["available"] and baseline["cache_hit"] is False
    assert summary["best"]["trial_id"] in {t["trial_id"] for t in summary["trials"]}
    assert "best trial" in proc.stdout and "against the baseline: AUC Δ" in proc.stdout
    # What runs at once, the baseline's own trial included, and on how many CPUs.
    assert "up to 2 searched trial(s) at once + the baseline's trial beside them" in proc.stdout

    # best.yaml is a trial config that `aesweep trial` runs as it is.
    best = yaml.safe_load((exp / "best.yaml").read_text())
    assert best["ae"]["latent_dim"] == summary["best"]["params"]["ae.latent_dim"]
    exported = run_main("export", str(exp), "--out", "exported.yaml", cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    assert yaml.safe_load((tmp_path / "exported.yaml").read_text()) == best
    top = run_main("export", str(exp), "--top", "3", "--format", "json", cwd=tmp_path)
    exported_top = json.loads(top.stdout)["configs"]  # which is which, in rank order
    assert [c["rank"] for c in exported_top] == [1, 2, 3]
    assert exported_top[0]["trial_id"] == summary["best"]["trial_id"]
    assert exported_top[0]["config"] == best and exported_top[0]["decision"] is None
    rerun = aesweep("trial", "exported.yaml", "--out", "again", "--episodes", "5", cwd=tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    assert (
        json.loads((tmp_path / "again" / "result.json").read_text())["config"]["ae"] == best["ae"]
    )

    # The Optuna study is readable after the run, with every trial in it.
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(exp / "optuna.journal"))
    )
    study = optuna.load_study(study_name="smoke.scenario-0", storage=storage)
    assert len(study.trials) == 3
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    assert {t.params["ae.latent_dim"] for t in study.trials} == {
        t["params"]["ae.latent_dim"] for t in summary["trials"]
    }

    # The report: a table and plots that decode.
    report = run_main("report", str(exp), "--out", "report", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    import matplotlib.image

    pngs = sorted((tmp_path / "report").glob("*.png"))
    names = {p.name for p in pngs}
    assert {
        "returns_scenario0.png",
        "losses_scenario0.png",
        "autoencoder_loss.png",
        "episodes_to_threshold_scenario0.png",
        "optuna_history_scenario0.png",
    } <= names
    for png in pngs:
        assert matplotlib.image.imread(png).shape[0] > 100
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert "| base |" in markdown and markdown.count("| 0.01 |") == 3 + 1  # trials, baseline
    rows = [r.split("|") for r in markdown.splitlines() if r.startswith(("| 1 ", "| 2 ", "| 3 "))]
    assert len(rows) == 3 and all(r[7].strip() not in ("", "-") for r in rows)  # early Δ
    for png in pngs:
        assert f"({png.name})" in markdown

    # status reads the folder; a second sweep with the same baseline key reuses the baseline.
    status = run_main("status", str(exp), cwd=tmp_path)
    assert status.returncode == 0 and "3 trials (3 terminated)" in status.stdout
    (tmp_path / "space2.yaml").write_text(spec_text("again", samples=1, concurrent=1))
    second = on_cluster(cluster, "run", "space2.yaml", "--storage-path", "res", cwd=tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    summary2 = json.loads((tmp_path / "res" / "again" / "summary.json").read_text())
    assert summary2["baselines"][0]["cache_hit"] is True
    assert summary2["baselines"][0]["key"] == baseline["key"]
    assert "(cached)" in second.stdout
    baseline_files = list((tmp_path / "res" / "baselines").glob("*.json"))
    assert len(baseline_files) == 1  # computed once

    # optuna-dashboard opens the journal, as the README says, and lists the study.
    port = free_port()
    journal = str(exp / "optuna.journal")
    dashboard_bin = str(Path(sys.executable).parent / "optuna-dashboard")
    dashboard = subprocess.Popen(
        [dashboard_bin, journal, "--host", "127.0.0.1", "--port", str(port), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        studies = _get_json(f"http://127.0.0.1:{port}/api/studies", dashboard)
    finally:
        dashboard.terminate()
        dashboard.wait(timeout=30)
    (listed,) = [s for s in studies["study_summaries"] if s["study_name"] == "smoke.scenario-0"]
    direction = {"min": "minimize", "max": "maximize"}[summary["objective"][0]["mode"]]
    assert listed["directions"] == [direction]


def _get_json(url: str, server: subprocess.Popen[bytes], timeout: float = START_S) -> Any:
    deadline = time.time() + timeout
    while True:
        assert server.poll() is None, server.stderr.read().decode() if server.stderr else ""
        try:
            return json.loads(urllib.request.urlopen(url, timeout=5).read())
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.3)


def test_joining_without_the_token_says_what_is_missing(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    (tmp_path / "space.yaml").write_text(TINY_FIXED.format(name="stranger"))
    proc = on_cluster(
        cluster,
        "run",
        "space.yaml",
        "--storage-path",
        "res",
        cwd=tmp_path,
        env=cluster.stranger_env,
    )
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-3000:]
    assert "requires token authentication and no token was found" in lines[0]
    assert "ray get-auth-token" in lines[0] and "RAY_AUTH_TOKEN" in lines[0]
    assert "auth_token" in lines[0]


@pytest.mark.slow  # keeps the default suite under 10 min (10 min 26 s on a slow day)
def test_token_in_home_joins_and_a_wrong_token_is_refused(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    home = tmp_path / "home"
    (home / ".ray").mkdir(parents=True)
    (home / ".ray" / "auth_token").write_text(str(cluster.token))
    env = {**cluster.stranger_env, "HOME": str(home)}
    (tmp_path / "space.yaml").write_text(TINY_FIXED.format(name="homed"))
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"the token is in {home / '.ray' / 'auth_token'}" in proc.stdout

    wrong = {**cluster.stranger_env, "RAY_AUTH_TOKEN": "0" * 32}
    (tmp_path / "space2.yaml").write_text(TINY_FIXED.format(name="wrong"))
    proc = on_cluster(
        cluster, "run", "space2.yaml", "--storage-path", "res", cwd=tmp_path, env=wrong
    )
    assert proc.returncode == 1
    (line,) = proc.stderr.strip().splitlines()
    assert "refused the token from the RAY_AUTH_TOKEN variable" in line


def _held_search_trial(scenario: Path, hold: failpoints.Hold) -> bool:
    """Whether ``hold`` is a search trial's worker (not the baseline's). Waits, while it
    is held, for the driver to write its params.json (until then nothing on disk says
    which config it runs): a short trial's holds would all pass before it appears."""
    deadline = time.monotonic() + 900  # a bound on a hang, not a tuning
    while failpoints.alive(hold.pid) and time.monotonic() < deadline:
        for trial in scenario.glob("train_trial_*"):
            phase = _phase(trial)
            if phase.get("pid") != hold.pid or phase.get("phase") == "done":
                continue
            params = read_json_settled(trial / "params.json")
            if params is None:
                break  # not yet written
            return not params.get("__baseline__")
        time.sleep(failpoints.POLL_S)
    return False


def _finished_search_trials(scenario: Path) -> list[Path]:
    """Final results of the search's trials (not the baseline's own trial).

    A trial folder's params.json may appear after its first checkpoint: such a trial is
    not counted yet.
    """
    found = []
    for final in scenario.glob("*/checkpoint_*/result.json"):
        # Tune's driver copies params.json over again while the sweep runs: read it
        # as aesweep does, again while it is half-copied.
        params = read_json_settled(final.parent.parent / "params.json")
        if params is not None and not params.get("__baseline__"):
            found.append(final)
    return found


@pytest.mark.slow  # keeps the default suite under 10 min (11 min 17 s on a slow day without)
def test_interrupted_sweep_resumes_without_rerunning(cluster: LocalCluster, tmp_path: Path) -> None:
    (tmp_path / "space.yaml").write_text(
        spec_text("resumable", samples=4, concurrent=1, episodes=15)
    )
    cmd = [
        sys.executable,
        "-m",
        "aesweep.cli",
        "run",
        "space.yaml",
        "--storage-path",
        "res",
        "--address",
        cluster.address,
    ]
    points = tmp_path / "points"
    env = {
        **cluster.client_env,
        failpoints.SPEC_VAR: "mid-episode=pause",
        failpoints.DIR_VAR: str(points),
    }
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    exp = tmp_path / "res" / "resumable" / "scenario-0"
    # Interrupted while the second or third search trial is held mid-episode (one at a
    # time): one or two finished, so the sweep cannot end before the interrupt.
    seen: list[list[Path]] = []

    def ready(hold: failpoints.Hold) -> bool:
        # The trials found finished when the hold was taken, kept: reading the folder
        # again later once found none (a fresh clone's CI run, 2026-12-20).
        done = _finished_search_trials(exp)
        if 1 <= len(done) <= 2 and _held_search_trial(exp, hold):
            seen.append(done)
            return True
        return False

    failpoints.wait_held(points, "mid-episode", lambda: proc.poll() is None, ready)
    first_done = seen[-1]
    # status reads the folder while the sweep runs.
    live = run_main("status", "res/resumable", cwd=tmp_path)
    assert live.returncode == 0 and "TERMINATED" in live.stdout
    finished_dir = first_done[0].parent.parent
    stamp = first_done[0].stat().st_mtime
    proc.send_signal(signal.SIGINT)  # what Ctrl-C does
    failpoints.switch_off(points, "mid-episode")  # nothing holds up Tune's stop:

    def release_all() -> None:  # (the baseline's worker too, or one just past the switch)
        while proc.poll() is None:
            for held in failpoints.held(points):
                failpoints.release(held)
            time.sleep(failpoints.POLL_S)

    threading.Thread(target=release_all, daemon=True).start()
    out, _ = proc.communicate(timeout=HANG_S)
    assert not (tmp_path / "res" / "resumable" / "summary.json").exists()
    # aesweep's own way to continue, not Tune's Tuner.restore hint.
    assert b"aesweep resume" in out and b"Tuner.restore(" not in out, out.decode()[-3000:]

    resumed = on_cluster(cluster, "resume", "res/resumable", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "resumable" / "summary.json").read_text())
    assert summary["num_trials"] == 4 and summary["status_counts"] == {"TERMINATED": 4}
    # The trial that had finished was kept, not run again.
    assert first_done[0].stat().st_mtime == stamp
    kept = [
        t for t in summary["trials"] if finished_dir.name.startswith(f"train_trial_{t['trial_id']}")
    ]
    assert len(kept) == 1
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(
            str(tmp_path / "res" / "resumable" / "optuna.journal")
        )
    )
    study = optuna.load_study(study_name="resumable.scenario-0", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) >= 4

    again = on_cluster(cluster, "resume", "res/resumable", cwd=tmp_path)
    assert again.returncode == 0 and "already finished" in again.stdout


def test_dashboard_needs_the_token(cluster: LocalCluster) -> None:
    cluster.wait_dashboard()
    url = cluster.dashboard_url + "/api/version"
    with pytest.raises(urllib.error.HTTPError) as denied:
        urllib.request.urlopen(url, timeout=10)
    assert denied.value.code in (401, 403)
    headers = {"Authorization": f"Bearer {cluster.token}"}
    request = urllib.request.Request(url, headers=headers)
    body = json.loads(urllib.request.urlopen(request, timeout=10).read())
    assert body["ray_version"].startswith("2.60")


def test_existing_experiment_is_not_overwritten(cluster: LocalCluster, tmp_path: Path) -> None:
    exp = tmp_path / "res" / "taken"
    exp.mkdir(parents=True)
    (exp / "spec.yaml").write_text("name: taken\n")
    (tmp_path / "space.yaml").write_text(spec_text("taken"))
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 2 and "aesweep resume" in proc.stderr
    assert (exp / "spec.yaml").read_text() == "name: taken\n"


@pytest.mark.slow  # with the S3 kill tests; keeps the default suite under 10 min
def test_fixed_search_seed_repeats_configs_and_metrics(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """Sequential (max_concurrent 1) runs with the same search seed are the same sweep."""
    params, metrics = [], []
    for name in ("first", "second"):
        text = spec_text(name, samples=3, concurrent=1, episodes=6) + "baseline: false\n"
        (tmp_path / f"{name}.yaml").write_text(text)
        proc = on_cluster(cluster, "run", f"{name}.yaml", "--storage-path", "res", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        summary = json.loads((tmp_path / "res" / name / "summary.json").read_text())
        trials = sorted(summary["trials"], key=lambda t: t["trial_config"]["ae"]["latent_dim"])
        params.append([t["params"] for t in trials])
        metrics.append([t["metrics"] for t in trials])
    assert params[0] == params[1]
    assert metrics[0] == metrics[1]
    assert len({json.dumps(p, sort_keys=True) for p in params[0]}) == 3  # distinct suggestions


@pytest.mark.slow  # keeps the default suite under 10 min (9 min 52 s on a slow hour)
def test_asha_and_two_objectives(cluster: LocalCluster, tmp_path: Path) -> None:
    text = spec_text("asha", samples=6, concurrent=2, episodes=20, sampler="nsga2") + (
        "objective: [{metric: episodes_to_threshold, mode: min}, {metric: auc, mode: max}]\n"
        "scheduler: {type: asha, metric: auc, mode: max, grace_period: 5, max_t: 20,"
        " reduction_factor: 2}\n"
        "baseline: false\n"
    )
    (tmp_path / "asha.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "asha.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # 20 episodes never reach the threshold: the run says the objective was flat.
    assert "episodes_to_threshold was censored" in proc.stdout and "metric: auc" in proc.stdout
    summary = json.loads((tmp_path / "res" / "asha" / "summary.json").read_text())
    assert summary["num_trials"] == 6
    stopped = [t for t in summary["trials"] if not t["finished_budget"]]
    assert stopped, "ASHA stopped no trial"
    for t in stopped:
        assert t["episodes"] < 20
        # Censored at the full budget (N + 1, C + 1): an early stop never looks better
        # than the end would.
        assert t["metrics"]["episodes_to_threshold"] == 21
        assert t["metrics"]["steps_to_threshold"] == 20 * 1000 + 1
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(
            str(tmp_path / "res" / "asha" / "optuna.journal")
        )
    )
    study = optuna.load_study(study_name="asha.scenario-0", storage=storage)
    assert len(study.directions) == 2 and len(study.trials) == 6


@pytest.mark.slow  # keeps the default suite under 10 min (9 min 52 s on a slow hour)
def test_grid_over_scenarios_with_a_baseline_each(cluster: LocalCluster, tmp_path: Path) -> None:
    text = """\
name: grid
seeds: 2
ae: {max_steps: 100, dataset_size: 1000, validation_size: 200}
budget: {episodes: 6}
metrics: {window: 3, eval_episodes: 1}
space:
  ae.latent_dim: {type: grid, values: [2, 5]}
scenarios: [0.01, 0.2]
search: {max_concurrent: 2}
report_every: 3
"""
    (tmp_path / "grid.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "grid.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "grid" / "summary.json").read_text())
    cells = sorted((t["obs_noise_std"], t["params"]["ae.latent_dim"]) for t in summary["trials"])
    assert cells == [(0.01, 2), (0.01, 5), (0.2, 2), (0.2, 5)]  # every grid point, per scenario
    for t in summary["trials"]:
        assert t["trial_config"]["scenario"]["obs_noise_std"] == t["obs_noise_std"]
        assert t["gain"] is not None
    keys = {b["obs_noise_std"]: b["key"] for b in summary["baselines"]}
    assert set(keys) == {0.01, 0.2} and keys[0.01] != keys[0.2]


def test_diverging_trial_fails_alone_with_its_reason(cluster: LocalCluster, tmp_path: Path) -> None:
    text = """\
name: diverge
seeds: 2
ae: {max_steps: 100, dataset_size: 1000, validation_size: 200}
dqn: {batch_size: 8}
budget: {episodes: 8}
metrics: {window: 3, eval_episodes: 1}
space:
  dqn.lr: {type: grid, values: [0.0005, 1.0e+30]}
search: {max_concurrent: 2}
baseline: false
report_every: 4
"""
    (tmp_path / "diverge.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "diverge.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "diverge" / "summary.json").read_text())
    by_lr = {t["params"]["dqn.lr"]: t for t in summary["trials"]}
    assert by_lr[1e30]["status"] == "ERROR"
    assert "DivergenceError" in by_lr[1e30]["error"] and "non-finite" in by_lr[1e30]["error"]
    assert by_lr[0.0005]["status"] == "TERMINATED" and by_lr[0.0005]["error"] is None
    assert summary["best"]["params"]["dqn.lr"] == 0.0005
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(
            str(tmp_path / "res" / "diverge" / "optuna.journal")
        )
    )
    study = optuna.load_study(study_name="diverge.scenario-0", storage=storage)
    states = {t.params["dqn.lr"]: t.state for t in study.trials}
    assert states == {1e30: optuna.trial.TrialState.FAIL, 0.0005: optuna.trial.TrialState.COMPLETE}


KILL_POINTS = ("autoencoder", "after-checkpoint", "mid-episode", "evaluation")


def wait_tune_registered(exp: Path, alive: Any) -> None:
    """While the trial's worker is held, wait until Tune's saved experiment state names
    its trial's newest checkpoint: Tune registered it, so the retry resumes from it.
    (A state the driver reaches, whatever the host's speed.)"""
    trial = next(d for d in exp.glob("train_trial_*") if (d / "phase.json").exists())
    newest = max(p.parent.name for p in trial.glob("checkpoint_*/state.pt"))
    # Tune keeps its checkpoint manager there cloudpickled, as hex.
    needle = newest.encode().hex()
    deadline = time.monotonic() + 900  # a bound on a hang, not a tuning
    while not any(needle in p.read_text() for p in exp.glob("experiment_state-*.json")):
        assert alive(), f"the sweep ended before Tune registered {newest}"
        assert time.monotonic() < deadline, f"Tune did not register {newest} in 900 s"
        time.sleep(failpoints.POLL_S)


def test_a_trial_killed_at_every_kind_of_moment_gives_the_calm_runs_numbers(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """One trial's worker SIGKILLed four times, each while it is held at a failpoint:
    during AE pretraining, just after a checkpoint, mid-episode after a resumed worker's
    own checkpoint, and during evaluation. Each retry resumes from the latest checkpoint;
    the result equals a calm run's bit for bit."""
    # Checkpoints every sixth of the budget, so each point comes whatever the budget (at
    # AESWEEP_TEST_EPISODE_SCALE=0.34, 20 episodes, as a faster host's trial ends sooner).
    episodes = scaled_episodes(60)
    every = max(2, episodes // 6)
    text = f"""\
name: killed
seeds: 2
ae: {{max_steps: 1500, dataset_size: 2000, validation_size: 200}}
budget: {{episodes: {episodes}}}
metrics: {{window: 5, eval_episodes: 30}}
space:
  ae.latent_dim: {{type: grid, values: [3]}}
baseline: false
report_every: 1
checkpoint_every: {every}
max_failures: 6
"""
    (tmp_path / "killed.yaml").write_text(text)
    points = tmp_path / "points"
    # mid-episode only after the worker made a checkpoint itself: one resumed, at the
    # after-checkpoint kill, that checkpointed again (a resume from a resumed run's state).
    spec = ";".join(
        (
            "autoencoder=pause",
            "after-checkpoint=pause",
            "mid-episode=pause@checkpoints>=1,resumed>=1",
            "evaluation=pause",
        )
    )
    env = {
        **cluster.client_env,
        failpoints.SPEC_VAR: spec,
        failpoints.DIR_VAR: str(points),
    }
    cmd = [sys.executable, "-m", "aesweep.cli", "run", "killed.yaml", "--storage-path", "res"]
    proc = subprocess.Popen(
        [*cmd, "--address", cluster.address],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    exp = tmp_path / "res" / "killed" / "scenario-0"

    def alive() -> bool:
        return proc.poll() is None

    killed: list[int] = []
    for point in KILL_POINTS:
        hold = failpoints.wait_held(points, point, alive)
        if point != "autoencoder":  # (before its first checkpoint)
            wait_tune_registered(exp, alive)
        failpoints.switch_off(points, point)  # the retries pass it
        os.kill(hold.pid, signal.SIGKILL)
        killed.append(hold.pid)
    out, _ = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 0, out.decode()[-3000:]
    # Tune's table heads the retried trial "errored": aesweep says how it ended.
    assert b"retried from their checkpoints" in out and b"then finished" in out
    # Killed by a signal, not for memory: said so, with the memory there was.
    assert b"a worker process died without a Python error" in out and b"GiB available" in out

    summary = json.loads((tmp_path / "res" / "killed" / "summary.json").read_text())
    (trial,) = summary["trials"]
    assert trial["status"] == "TERMINATED" and trial["finished_budget"]
    assert trial["pid"] not in killed  # it finished in a new worker
    final = json.loads(sorted(exp.glob("*/checkpoint_*/result.json"))[-1].read_text())
    # The AE kill had no checkpoint to resume from; each later kill resumed from the
    # checkpoint Tune had registered: the first, the resumed worker's own (the second),
    # and the last before the evaluation. Every resume was exact.
    last = (episodes - 1) // every * every
    assert [min(r["episodes"]) for r in final["resumes"]] == [every, 2 * every, last]
    assert all(r["exact"] for r in final["resumes"])
    assert all(sum(r["dropped_steps"]) == 0 for r in final["resumes"])

    # The calm run: the same config as `aesweep trial` runs it, never interrupted.
    (tmp_path / "calm.yaml").write_text(yaml.safe_dump(final["config"]))
    calm = aesweep("trial", "calm.yaml", "--out", "calm", cwd=tmp_path)
    assert calm.returncode == 0, calm.stderr[-3000:]
    calm_result = json.loads((tmp_path / "calm" / "result.json").read_text())
    assert calm_result["resumes"] == []
    assert result_digest(final) == result_digest(calm_result)
    assert final["per_seed"]["returns"] == calm_result["per_seed"]["returns"]
    assert final["timing"]["env_steps"] == calm_result["timing"]["env_steps"]


def _phase(trial: Path) -> dict[str, Any]:
    """What a trial's worker said it is doing (phase.json), or {} while there is none."""
    try:
        return dict(json.loads((trial / "phase.json").read_text()))
    except (OSError, ValueError):
        return {}


def _available_bytes() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no MemAvailable in /proc/meminfo")


@pytest.mark.slow
def test_worker_killed_by_rays_memory_monitor_is_restored(tmp_path: Path) -> None:
    """Real memory pressure: Ray's monitor kills the trial's worker; the sweep carries on.

    Tune 2.60 stops the whole Tuner on such a kill (OutOfMemoryError is not an actor
    error to it); the driver restores from the saved state in-process.
    """
    import numpy as np

    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    gib = 2**30
    # The monitor fires 6 GiB above today's use (the new cluster, the driver and the trial
    # take about 2 of those); the test then takes what it needs to cross it, for a moment.
    threshold = (total - _available_bytes() + 6 * gib) / total
    assert threshold < 0.9, "not enough free memory on this machine for the test"
    cluster = LocalCluster(
        Path("/tmp") / f"aesweep-ray-oom-{os.getpid()}",
        env={"RAY_memory_usage_threshold": f"{threshold:.4f}"},
    )
    try:
        text = """\
name: oom
seeds: 2
ae: {max_steps: 100, dataset_size: 1000, validation_size: 200}
budget: {episodes: EPISODES}  # held after its first checkpoint until the kill
metrics: {window: 5, eval_episodes: 1}
space:
  ae.latent_dim: {type: grid, values: [3]}
baseline: false
report_every: 5
checkpoint_every: 10
"""
        # Checkpoints at 10, 20, ...: the trial holds at the first, and its retry runs on
        # from there (at least two checkpoints' worth, however the budget is scaled).
        budget = scaled_episodes(40, at_least=20)
        (tmp_path / "oom.yaml").write_text(text.replace("EPISODES", str(budget)))
        log = tmp_path / "driver.log"
        cmd = [sys.executable, "-m", "aesweep.cli", "run", "oom.yaml", "--storage-path", "res"]
        cmd += ["--address", cluster.address]
        points = tmp_path / "points"
        env = {
            **cluster.client_env,
            failpoints.SPEC_VAR: "after-checkpoint=pause",
            failpoints.DIR_VAR: str(points),
        }
        with log.open("wb") as out:
            proc = subprocess.Popen(
                cmd, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT
            )
        exp = tmp_path / "res" / "oom" / "scenario-0"
        # The trial held just after its first checkpoint: alive, with its memory, until
        # the monitor kills it; its retry passes the point.
        hold = failpoints.wait_held(points, "after-checkpoint", lambda: proc.poll() is None)
        failpoints.switch_off(points, "after-checkpoint")
        pid = hold.pid
        deadline = time.time() + 300
        # Take memory in 64 MiB chunks until the kill, then give it all back at once: the
        # node is over the threshold only while the monitor acts, and not while the
        # trial is retried (held any longer, every new worker is killed too).
        chunk = 64 * 2**20 // 8
        ballast = []
        limit = int(threshold * total - (total - _available_bytes()) + gib)
        try:
            while time.time() < deadline and failpoints.alive(pid):
                if len(ballast) * chunk * 8 < limit:
                    ballast.append(np.ones(chunk))  # touched: resident
                else:
                    time.sleep(0.02)
        finally:
            del ballast
        assert not failpoints.alive(pid), "Ray's memory monitor did not kill the trial"
        proc.wait(timeout=HANG_S)
        output = log.read_text()
        assert proc.returncode == 0, output[-3000:]
        assert "OutOfMemoryError" in output, "the trial ended, but not by Ray's memory monitor"
        assert "continuing from the saved state (restore 1 of 3)" in output
        summary = json.loads((tmp_path / "res" / "oom" / "summary.json").read_text())
        (trial,) = summary["trials"]
        assert trial["status"] == "TERMINATED" and trial["pid"] != pid
        final = json.loads(sorted(exp.glob("*/checkpoint_*/result.json"))[-1].read_text())
        assert [len(r) for r in final["per_seed"]["returns"]] == [budget] * 2
    finally:
        cluster.stop()


def run_held_at(cluster: LocalCluster, tmp_path: Path, points: str) -> subprocess.Popen[bytes]:
    """`aesweep run space.yaml --storage-path res` on the cluster, in the background, its
    workers holding at the failpoints ``points`` (their files in ``tmp_path/points``)."""
    cmd = [sys.executable, "-m", "aesweep.cli", "run", "space.yaml", "--storage-path", "res"]
    return subprocess.Popen(
        [*cmd, "--address", cluster.address],
        cwd=tmp_path,
        env={
            **cluster.client_env,
            failpoints.SPEC_VAR: points,
            failpoints.DIR_VAR: str(tmp_path / "points"),
        },
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@pytest.mark.slow  # with the S3 kill tests; keeps the default suite under 10 min
def test_killed_driver_then_resume_keeps_tune_and_optuna_consistent(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """A random sampler, seeded: the resumed sweep runs the calm sweep's configs, once
    each, with its results, and the study holds each once (none FAIL or RUNNING)."""
    # Four trials, one at a time (the baseline beside them); the driver is killed while
    # the third search trial is held at a failpoint mid-episode: under way, and one more
    # to run.
    text = spec_text("crash", samples=4, concurrent=1, episodes=15, sampler="random")
    (tmp_path / "space.yaml").write_text(text)
    points = tmp_path / "points"
    proc = run_held_at(cluster, tmp_path, "mid-episode=pause")
    exp = tmp_path / "res" / "crash" / "scenario-0"

    def finished_results() -> list[Path]:
        return list(exp.glob("*/checkpoint_*/result.json"))

    def under_way_after_two(hold: failpoints.Hold) -> bool:
        # One search trial at a time: while this one is held, no other search trial ends.
        return len(_finished_search_trials(exp)) >= 2 and _held_search_trial(exp, hold)

    failpoints.wait_held(points, "mid-episode", lambda: proc.poll() is None, under_way_after_two)
    finished = {p: p.stat().st_mtime for p in finished_results()}
    assert 2 <= len(_finished_search_trials(exp)) <= 3
    # While the driver lives, a second one is refused before Ray starts.
    second = aesweep("resume", "res/crash", cwd=tmp_path)
    assert second.returncode == 2 and "is driven by `aesweep run`" in second.stderr
    proc.send_signal(signal.SIGKILL)  # the driver dies without saving anything
    proc.wait(timeout=60)
    # What Tune last saved as running is shown as interrupted: no driver runs it now.
    status = run_main("status", "res/crash", cwd=tmp_path)
    assert status.returncode == 0 and "INTERRUPTED" in status.stdout, status.stdout
    assert "RUNNING" not in status.stdout and "PENDING" not in status.stdout

    resumed = on_cluster(cluster, "resume", "res/crash", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "crash" / "summary.json").read_text())
    assert summary["status_counts"] == {"TERMINATED": 4}
    assert yaml.safe_load((tmp_path / "res" / "crash" / "best.yaml").read_text())["arm"] == "ae"
    for path, mtime in finished.items():
        assert path.stat().st_mtime == mtime  # finished trials were not run again
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(
            str(tmp_path / "res" / "crash" / "optuna.journal")
        )
    )
    study = optuna.load_study(study_name="crash.scenario-0", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert not [t for t in study.trials if t.state == optuna.trial.TrialState.RUNNING]
    tune_params = sorted(json.dumps(t["params"], sort_keys=True) for t in summary["trials"])
    optuna_params = sorted(json.dumps(t.params, sort_keys=True) for t in complete)
    assert optuna_params == tune_params  # the same trials, no duplicates, none lost
    assert len(study.trials) == len(complete) == 4

    # The calm run of the same spec: the same configs, each with the same numbers.
    (tmp_path / "calm").mkdir()
    (tmp_path / "calm" / "space.yaml").write_text(text)
    calm = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path / "calm")
    assert calm.returncode == 0, calm.stdout[-3000:] + calm.stderr[-3000:]
    assert _digests_by_config(tmp_path / "res" / "crash") == _digests_by_config(
        tmp_path / "calm" / "res" / "crash"
    )


def _digests_by_config(exp: Path) -> dict[str, str]:
    """Each finished trial's config and the digest of its result's numbers."""
    out = {}
    for trial in exp.glob("scenario-*/train_trial_*"):
        finals = sorted(trial.glob("checkpoint_*/result.json"))
        if finals:
            result = json.loads(finals[-1].read_text())
            params = json.loads((trial / "params.json").read_text())
            key = json.dumps(params, sort_keys=True)
            # (A trial the dead driver had finished after Tune's last save is reported
            # again from its result by the trial that takes it up: the same numbers.)
            assert out.setdefault(key, result_digest(result)) == result_digest(result)
    return out


def _rss_mib(pid: int) -> float | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    if "VmRSS:" not in status:  # a process that has just exited (a zombie) has none
        return None
    return int(status.split("VmRSS:")[1].split()[0]) / 1024


# Trials of the load test: 50, then 30 (session 16), then 20 (session 17), for CI's time.
LOAD_TRIALS = 20


@pytest.mark.slow
def test_many_short_trials_all_accounted_for(cluster: LocalCluster, tmp_path: Path) -> None:
    text = spec_text("load", samples=LOAD_TRIALS, concurrent=2, episodes=2, sampler="random") + (
        "baseline: false\nmetrics: {window: 2, eval_episodes: 0}\n"
    ).replace("metrics: {window: 5, eval_episodes: 1}\n", "")
    text = text.replace("metrics: {window: 5, eval_episodes: 1}\n", "")
    (tmp_path / "load.yaml").write_text(text)
    cmd = [
        sys.executable,
        "-m",
        "aesweep.cli",
        "run",
        "load.yaml",
        "--storage-path",
        "res",
        "--address",
        cluster.address,
    ]
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=cluster.client_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    samples: list[tuple[int, float]] = []
    exp = tmp_path / "res" / "load" / "scenario-0"
    while proc.poll() is None:
        rss = _rss_mib(proc.pid)
        done = len(list(exp.glob("*/checkpoint_*/result.json"))) if exp.exists() else 0
        if rss is not None:
            samples.append((done, rss))
        time.sleep(1)
    assert proc.returncode == 0, proc.stderr.read().decode()[-3000:] if proc.stderr else ""
    summary = json.loads((tmp_path / "res" / "load" / "summary.json").read_text())
    assert summary["num_trials"] == LOAD_TRIALS
    assert summary["status_counts"] == {"TERMINATED": LOAD_TRIALS}
    assert len({t["trial_id"] for t in summary["trials"]}) == LOAD_TRIALS
    from ray import tune as ray_tune

    grid = ray_tune.ExperimentAnalysis(str(exp))
    assert len(grid.trials) == LOAD_TRIALS
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(
            str(tmp_path / "res" / "load" / "optuna.journal")
        )
    )
    study = optuna.load_study(study_name="load.scenario-0", storage=storage)
    assert len(study.trials) == LOAD_TRIALS
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    # The driver's memory stays flat: the second half of the run holds no more than the first.
    early = [rss for done, rss in samples if 5 <= done < 15]
    late = [rss for done, rss in samples if done >= 15]
    assert early and late
    assert max(late) < max(early) + 100, (max(early), max(late))


def test_sweep_with_a_race_on_fresh_seeds(cluster: LocalCluster, tmp_path: Path) -> None:
    text = spec_text("raced", samples=2, concurrent=2, episodes=6)
    # α 0.45 (0.225 each): the least that lets 4 seeds decide (a design that never could
    # is refused); 2 seeds cannot, so both rounds run.
    text += "confirm: {top: 2, round_seeds: 2, max_seeds: 4, episodes: 6, alpha: 0.45}\n"
    (tmp_path / "space.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "raced"
    summary = json.loads((exp / "summary.json").read_text())
    race = summary["confirmed"]
    assert race["finished"] and (race["rounds_done"], race["rounds_planned"]) == (2, 2)
    assert race["settings"]["round_seeds"] == 2 and race["alpha_each"] == pytest.approx(0.225)
    assert len(race["candidates"]) == 2
    searched_ids = [t["trial_id"] for t in summary["trials"]]
    searched_agents = {
        s for t in summary["trials"] for s in TrialConfig.from_dict(t["trial_config"]).seed_list
    }
    plan = json.loads((exp / "confirm" / "plan.json").read_text())
    rounds = [json.loads((exp / f"confirm/rounds/round-{r}.json").read_text()) for r in (0, 1)]
    round_agents = [set(r["runs"]["baseline-0"]["seeds"]) for r in rounds]
    assert not round_agents[0] & round_agents[1] and not searched_agents & set().union(
        *round_agents
    )
    for row in race["candidates"]:
        assert row["trial_id"] in searched_ids and row["searched"]["metrics"]
        # Decided by the one rule on its Δ per seed, in seed order, at the second look.
        again = decide(
            row["deltas"],
            alpha=0.225,
            delta=20.0,
            round_seeds=2,
            max_seeds=4,
            spending=race_rule.DEFAULT_SPENDING,
        )
        assert row["verdict"] == again.verdict and row["seeds"] == 4 and not row["live"]
        arm = [v for r in rounds for v in r["runs"][row["run"]]["per_seed"]["auc"]]
        base = [v for r in rounds for v in r["runs"]["baseline-0"]["per_seed"]["auc"]]
        assert row["deltas"] == pytest.approx([a - b for a, b in zip(arm, base, strict=True)])
        assert [look["seeds"] for look in row["sequence"]] == [2, 4]
        assert row["comparison"]["auc_delta"]["per_seed"] == pytest.approx(row["deltas"])
    for record in rounds:  # every run from the plan's code, and its baseline in the cache
        assert {run["code"]["source_sha256"] for run in record["runs"].values()} == {
            plan["code"]["source_sha256"]
        }
        key = confirm.round_baseline_key(plan, "baseline-0", record["round"])
        assert (tmp_path / "res" / "baselines" / f"{key}.json").exists()
    assert race["cost"]["seeds"] == 12 and race["cost"]["fixed_design_seeds"] == 12
    # best.yaml: the candidate decided better, else the baseline config; the closing
    # lines say which, and export gives the same config.
    best_text = (exp / "best.yaml").read_text()
    if race["best"] is not None:
        assert best_text.startswith("# decided better than the baseline")
        assert yaml.safe_load(best_text) == race["best"]["trial_config"]
        assert f"best.yaml: trial {race['best']['trial_id']}, decided better" in proc.stdout
    else:
        assert best_text.startswith("# the baseline (σ_env 0.01): no candidate decided better")
        assert yaml.safe_load(best_text)["arm"] == "baseline"
        assert "best.yaml: the baseline config (no candidate decided better)" in proc.stdout
    assert "searched best trial" in proc.stdout
    status = run_main("status", str(exp), cwd=tmp_path)
    assert status.returncode == 0 and "race (finished): round 2 of 2" in status.stdout
    assert all(row["verdict"] in status.stdout for row in race["candidates"])
    report = run_main("report", str(exp), "--out", "report", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert "## The race on fresh seeds" in markdown and "(race.png)" in markdown
    assert (tmp_path / "report" / "race_returns_scenario0.png").exists()
    exported = run_main("export", str(exp), cwd=tmp_path)
    assert yaml.safe_load(exported.stdout) == yaml.safe_load(best_text)
    if race["best"] is None:
        assert "the baseline config" in exported.stdout.splitlines()[0]
        assert "no candidate decided better" in exported.stderr
    done = aesweep("confirm", str(exp), cwd=tmp_path)
    assert done.returncode == 0 and "already finished" in done.stdout


RACE_SPEC = """\
name: listed
seeds: 2
ae: {max_steps: 100, dataset_size: 1000, validation_size: 200}
budget: {episodes: 6}
metrics: {window: 5, eval_episodes: 1}
candidates:
  - {name: paper-2, ae.latent_dim: 2, ae.contractive_lambda: 1.0e-4}
search: {max_concurrent: 2}
confirm: {round_seeds: 4, max_seeds: 4, alpha: 0.45}
report_every: 5
"""


@pytest.mark.slow  # keeps the default suite under 10 min
def test_a_race_adopts_new_code_only_when_a_kept_run_comes_out_the_same(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """A race of two rounds whose first round, as if from an older commit, records other
    code: ``confirm`` refuses it, ``--adopt-code`` runs round 1's candidate again and goes
    on only when it gives the kept numbers; the finished race equals the calm one."""
    two_rounds = RACE_SPEC.replace("round_seeds: 4, max_seeds: 4", "round_seeds: 2, max_seeds: 4")
    (tmp_path / "race.yaml").write_text(two_rounds)
    proc = on_cluster(cluster, "run", "race.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "listed"
    calm = json.loads((exp / "confirm.json").read_text())
    assert calm["rounds_done"] == 2
    # Round 0 as an older code left it (other source text, the same numbers), round 1 not run.
    folder = exp / "confirm"
    shutil.rmtree(folder / "rounds" / "round-1", ignore_errors=True)
    (folder / "rounds" / "round-1.json").unlink()
    (exp / "confirm.json").unlink()
    old_sha = "a" * 64
    plan = json.loads((folder / "plan.json").read_text())
    plan["code"]["source_sha256"] = old_sha
    (folder / "plan.json").write_text(json.dumps(plan))
    record = json.loads((folder / "rounds" / "round-0.json").read_text())
    for run in record["runs"].values():
        run["code"]["source_sha256"] = old_sha
    kept = json.dumps(record)
    (folder / "rounds" / "round-0.json").write_text(kept)

    refused = on_cluster(cluster, "confirm", str(exp), cwd=tmp_path)
    assert refused.returncode == 2 and "--adopt-code" in refused.stderr, refused.stderr
    # Round 2's Tune folder holds its runs' checkpoints and results: not adopted under it.
    in_flight = on_cluster(cluster, "confirm", str(exp), "--adopt-code", cwd=tmp_path)
    assert in_flight.returncode == 1, in_flight.stderr[-3000:]
    assert "holds round 2 in flight" in in_flight.stderr.strip().splitlines()[-1]
    shutil.rmtree(folder / "round-1")
    # A kept number this code does not give: the check fails and the plan stays as it was.
    record["runs"]["candidate-0"]["per_seed"]["auc"][0] += 0.5
    (folder / "rounds" / "round-0.json").write_text(json.dumps(record))
    wrong = on_cluster(cluster, "confirm", str(exp), "--adopt-code", cwd=tmp_path)
    assert wrong.returncode == 1, wrong.stderr[-3000:]  # it ran, and failed
    line = wrong.stderr.strip().splitlines()[-1]
    assert "gives other numbers than the race's for round 1's candidate-0" in line
    assert json.loads((folder / "plan.json").read_text()) == plan

    (folder / "rounds" / "round-0.json").write_text(kept)
    adopted = on_cluster(cluster, "confirm", str(exp), "--adopt-code", cwd=tmp_path)
    assert adopted.returncode == 0, adopted.stderr[-3000:]
    assert "came out the same as stored: the race adopts this code" in adopted.stdout
    new_plan = json.loads((folder / "plan.json").read_text())
    (entry,) = new_plan["code_history"]
    assert entry["code"]["source_sha256"] == old_sha
    assert entry["checked_by"] == [
        {"round": 0, "run": "candidate-0"},
        {"round": 0, "run": "baseline-0"},
    ]
    assert new_plan["code"]["source_sha256"] == calm["code"]["source_sha256"]
    race = json.loads((exp / "confirm.json").read_text())
    assert race["rounds_done"] == 2 and race["code_history"] == new_plan["code_history"]
    for row, calm_row in zip(race["candidates"], calm["candidates"], strict=True):
        assert row["deltas"] == calm_row["deltas"]  # round 1 ran again: the same numbers


@pytest.mark.slow  # keeps the default suite under 10 min
def test_a_race_spec_races_its_candidates_without_a_search(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    (tmp_path / "race.yaml").write_text(RACE_SPEC)
    proc = on_cluster(cluster, "run", "race.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "listed"
    assert not (exp / "scenario-0").exists()  # no search ran
    summary = json.loads((exp / "summary.json").read_text())
    assert summary["race_spec"] and summary["trials"] == []
    race = summary["confirmed"]
    assert race["finished"] and race["rounds_done"] == 1
    (row,) = race["candidates"]
    assert row["trial_id"] == "paper-2" and row["source"] == "spec" and row["seeds"] == 4
    record = json.loads((exp / "confirm/rounds/round-0.json").read_text())
    assert sorted(record["runs"]) == ["baseline-0", "candidate-0"]
    assert record["runs"]["candidate-0"]["config"]["ae"]["latent_dim"] == 2
    assert "race (finished)" in proc.stdout and "paper-2" in proc.stdout
    assert "optuna-dashboard" not in proc.stdout
    status = run_main("status", str(exp), cwd=tmp_path)
    assert status.returncode == 0 and "paper-2" in status.stdout and "trials" not in status.stdout
    report = run_main("report", str(exp), "--out", "report", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    markdown = (tmp_path / "report" / "report.md").read_text()
    assert markdown.startswith("# Race `listed`") and "paper-2: latent_dim=2" in markdown
    assert (tmp_path / "report" / "race.png").exists()
    exported = run_main("export", str(exp), cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    chosen = (
        row["trial_config"]
        if row["verdict"] == "better"
        else yaml.safe_load((exp / "best.yaml").read_text())
    )  # the baseline's config unless decided better, as best.yaml
    assert yaml.safe_load(exported.stdout) == chosen


@pytest.mark.slow  # keeps the default suite under 10 min
def test_a_diverging_candidate_is_decided_failed_and_the_race_goes_on(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    (tmp_path / "space.yaml").write_text(spec_text("diverging", samples=2, episodes=6))
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "diverging"
    # The race's plan as `confirm` makes it, with candidate-1 made to diverge on the
    # fresh seeds (it did not in the search); `confirm` then continues that race.
    spec = load_experiment_spec(exp)
    race = confirm.settings(spec, {"round_seeds": 2, "max_seeds": 4, "episodes": 8, "alpha": 0.45})
    plan = confirm.make_plan(spec, summarize(exp), race, code_fingerprint())
    plan["configs"]["candidate-1"]["dqn"] |= {"lr": 1.0e30, "batch_size": 8}
    (exp / "confirm").mkdir()
    (exp / "confirm" / "plan.json").write_text(json.dumps(plan))
    again = on_cluster(cluster, "confirm", str(exp), cwd=tmp_path)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    rows = {r["run"]: r for r in json.loads((exp / "confirm.json").read_text())["candidates"]}
    assert rows["candidate-1"]["verdict"] == "failed" and rows["candidate-1"]["seeds"] == 0
    assert "DivergenceError" in rows["candidate-1"]["failure"]
    assert rows["candidate-0"]["verdict"] != "failed" and rows["candidate-0"]["seeds"] == 4
    status = run_main("status", str(exp), cwd=tmp_path)
    assert "failed: DivergenceError" in status.stdout


@pytest.mark.slow
def test_a_listed_race_against_the_sweeps_baseline_is_extended_within_its_ceiling(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """`confirm --candidates`: a trial id of the sweep and a config of one's own, raced
    against the sweep's baseline; undecided at max_seeds, `--max-seeds` up to the
    ceiling its α was spent over goes on, past it is refused before Ray starts."""
    (tmp_path / "space.yaml").write_text(spec_text("aimed", samples=2, episodes=6))
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "aimed"
    searched = json.loads((exp / "summary.json").read_text())["trials"][0]["trial_id"]
    (tmp_path / "list.yaml").write_text(
        f"candidates:\n  - {searched}\n  - {{name: mine, ae.latent_dim: 4}}\n"
    )
    flags = ["--round-seeds", "2", "--max-seeds", "6", "--ceiling-seeds", "8"]
    race = on_cluster(
        cluster, "confirm", str(exp), "--candidates", "list.yaml", *flags, "--alpha", "0.45",
        cwd=tmp_path,
    )  # fmt: skip
    assert race.returncode == 0, race.stdout[-3000:] + race.stderr[-3000:]
    state = json.loads((exp / "confirm.json").read_text())
    rows = {r["trial_id"]: r for r in state["candidates"]}
    assert sorted(rows) == sorted([searched, "mine"])
    assert rows["mine"]["source"] == "file"
    assert rows["mine"]["trial_config"]["ae"]["latent_dim"] == 4
    assert state["rounds_done"] == 3 and all(r["seeds"] == 6 for r in rows.values())
    assert [r["verdict"] for r in rows.values()] == ["undecided", "undecided"]
    assert len(list((tmp_path / "res" / "races").glob("aimed-*.race.json"))) == 1
    header = (exp / "best.yaml").read_text()
    assert header.startswith("# the baseline") and "mine" in header and searched in header
    # Past the ceiling: refused in one line, before Ray (no --address: none would start).
    past = aesweep("confirm", str(exp), "--max-seeds", "10", cwd=tmp_path)
    assert past.returncode == 2 and len(past.stderr.strip().splitlines()) == 1, past.stderr
    assert "cannot go past 8" in past.stderr
    kept = {p: p.stat().st_mtime for p in (exp / "confirm" / "rounds").glob("round-*.json")}
    more = on_cluster(cluster, "confirm", str(exp), "--max-seeds", "8", cwd=tmp_path)
    assert more.returncode == 0, more.stdout[-3000:] + more.stderr[-3000:]
    assert "extended to 8 seeds, within the 8 its α is spent over" in more.stdout
    extended = json.loads((exp / "confirm.json").read_text())
    assert extended["rounds_done"] == 4
    plan = json.loads((exp / "confirm" / "plan.json").read_text())
    assert plan["extensions"] == [{"from": 6, "to": 8}]
    # The first three rounds are kept as they were; the fourth ran both candidates.
    assert all(path.stat().st_mtime == mtime for path, mtime in kept.items())
    assert [r["seeds"] for r in extended["candidates"]] == [8, 8]


def race_runs(exp: Path) -> dict[str, list[Any]]:
    """Per run, every round's per-seed returns, from the race's round files."""
    out: dict[str, list[Any]] = {}
    for path in sorted((exp / "confirm" / "rounds").glob("round-*.json")):
        if path.name.endswith(".runs.json"):
            continue  # which runs a round holds, written when it started
        for name, run in json.loads(path.read_text())["runs"].items():
            out.setdefault(name, []).append(run["per_seed"]["returns"])
    return out


@pytest.mark.slow
def test_a_killed_race_continues_to_the_same_decisions(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    # No checkpoint inside a run (checkpoint_every past the budget): a run in flight when
    # the driver dies starts again from scratch, so every number can be compared exactly.
    # (A run resumed from a mid-run checkpoint is not yet bit-identical: a later issue.)
    text = spec_text("killed", samples=2, concurrent=2, episodes=5) + "checkpoint_every: 1000\n"
    (tmp_path / "space.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # The calm race's own copy of the sweep, and its own (empty) baseline cache.
    shutil.copytree(tmp_path / "res" / "killed", tmp_path / "calm" / "killed")
    flags = ["--top", "2", "--round-seeds", "2", "--max-seeds", "4", "--episodes", "30"]
    flags += ["--alpha", "0.45"]  # the least that lets 4 seeds decide; 2 cannot
    calm = on_cluster(cluster, "confirm", "calm/killed", *flags, cwd=tmp_path)
    assert calm.returncode == 0, calm.stderr[-3000:]

    exp = tmp_path / "res" / "killed"
    cmd = [sys.executable, "-m", "aesweep.cli", "confirm", str(exp), *flags]
    points = tmp_path / "points"

    def killed_at(point: str) -> None:
        """A race driver SIGKILLed where it holds at ``point``."""
        driver = subprocess.Popen(
            [*cmd, "--address", cluster.address],
            cwd=tmp_path,
            env={
                **cluster.client_env,
                failpoints.SPEC_VAR: point,
                failpoints.DIR_VAR: str(points),
            },
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        failpoints.wait_held(points, point.split("=")[0], lambda: driver.poll() is None)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=60)

    # Between rounds: round 0 written, round 1 not begun.
    killed_at("race-between-rounds=pause@round>=1")
    assert (exp / "confirm/rounds/round-0.json").exists()
    assert not (exp / "confirm/rounds/round-1").exists()
    # Continued, then mid-round: round 1 under way, held just after one of its runs was
    # kept as it ended (a second may be, by the driver's other thread).
    killed_at("race-run-kept=pause@round>=2")
    kept = exp / "confirm" / "rounds" / "round-1"
    assert (exp / "confirm/rounds/round-0.json").exists()
    assert not (exp / "confirm/rounds/round-1.json").exists()
    kept_runs = sorted(p.stem for p in kept.glob("*.json"))
    assert 1 <= len(kept_runs) < 3  # of round 1's two candidates and its baseline

    # Another machine: only the sweep's spec, the plan, the finished round's file and the
    # runs of round 1 kept so far. Only round 1's other runs are run there.
    moved = tmp_path / "elsewhere" / "killed"
    (moved / "confirm" / "rounds" / "round-1").mkdir(parents=True)
    names = ["spec.yaml", "confirm/plan.json", "confirm/rounds/round-0.json"]
    names += [f"confirm/rounds/round-1/{run}.json" for run in kept_runs]
    for name in names:
        (moved / name).write_bytes((exp / name).read_bytes())
    there = on_cluster(cluster, "confirm", str(moved), cwd=tmp_path)
    assert there.returncode == 0, there.stdout[-3000:] + there.stderr[-3000:]
    rerun = [
        json.loads(p.read_text())["run"] for p in (moved / "confirm/round-1").glob("*/params.json")
    ]
    assert sorted(rerun) == sorted({"candidate-0", "candidate-1", "baseline-0"} - set(kept_runs))

    here = on_cluster(cluster, "confirm", str(exp), cwd=tmp_path)
    assert here.returncode == 0, here.stdout[-3000:] + here.stderr[-3000:]

    def decisions(folder: Path) -> list[tuple[Any, ...]]:
        race = json.loads((folder / "confirm.json").read_text())
        return [(r["run"], r["verdict"], r["deltas"], r["decision"]) for r in race["candidates"]]

    calm_dir = tmp_path / "calm" / "killed"
    assert decisions(exp) == decisions(calm_dir) == decisions(moved)
    assert race_runs(exp) == race_runs(calm_dir) == race_runs(moved)
    assert len(race_runs(exp)["baseline-0"]) == 2  # both rounds ran


RACING = """\
search:
  sampler: tpe
  num_samples: 3
  max_concurrent: 3
  seed: 3
  race: {round_seeds: 2, max_seeds: 4, alpha: 0.45, futility: -1000, stop_at_better: false}
checkpoint_every: 1000
"""


@pytest.mark.slow
def test_a_killed_racing_search_takes_the_calm_searchs_steps(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """A racing search killed between rounds, then mid-round, then resumed: the same
    configs proposed, run on the same seeds, to the same decisions as a calm run."""
    # Three configs, at most two a round, each to 4 seeds (none dropped): four rounds,
    # the third config joining in round 3. No checkpoint inside a run: a run in flight
    # when the driver dies starts again, so every number can be compared exactly.
    text = spec_text("racing", episodes=5).split("search:")[0] + RACING
    (tmp_path / "space.yaml").write_text(text)
    (tmp_path / "calm").mkdir()
    (tmp_path / "calm" / "space.yaml").write_text(text)
    calm = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path / "calm")
    assert calm.returncode == 0, calm.stdout[-3000:] + calm.stderr[-3000:]
    assert "racing search (finished): 4 round(s), 3 of up to 3 configs tried" in calm.stdout

    cmd = [sys.executable, "-m", "aesweep.cli", "run", "space.yaml", "--storage-path", "res"]
    exp = tmp_path / "res" / "racing"
    points = tmp_path / "points"

    def killed_at(args: list[str], point: str) -> None:
        driver = subprocess.Popen(
            [*args, "--address", cluster.address],
            cwd=tmp_path,
            env={**cluster.client_env, failpoints.SPEC_VAR: point, failpoints.DIR_VAR: str(points)},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        failpoints.wait_held(points, point.split("=")[0], lambda: driver.poll() is None)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=60)

    killed_at(cmd, "race-between-rounds=pause@round>=1")  # round 1 written, round 2 not planned yet
    assert (exp / "confirm/rounds/round-0.json").exists()
    resume = [sys.executable, "-m", "aesweep.cli", "resume", str(exp)]
    killed_at(resume, "race-run-kept=pause@round>=3")  # round 3 under way, config-2 in it
    assert not (exp / "confirm/rounds/round-2.json").exists()
    plan = json.loads((exp / "confirm/plan.json").read_text())
    assert [c["joined"] for c in plan["candidates"]] == [0, 0, 2]
    status = run_main("status", str(exp), cwd=tmp_path)
    assert status.returncode == 0 and "racing search (racing)" in status.stdout, status.stdout
    assert "config-2" in status.stdout and "racing" in status.stdout

    done = on_cluster(cluster, "resume", str(exp), cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]

    def decisions(folder: Path) -> list[tuple[Any, ...]]:
        race = json.loads((folder / "confirm.json").read_text())
        return [
            (r["trial_id"], r["params"], r["verdict"], r["deltas"], r["decision"], r["rounds"])
            for r in race["candidates"]
        ]

    calm_dir = tmp_path / "calm" / "res" / "racing"
    assert decisions(exp) == decisions(calm_dir)
    assert race_runs(exp) == race_runs(calm_dir)
    assert len(race_runs(exp)["baseline-0"]) == 4  # one baseline run a round, shared
    # The stopped configs, each once, in the Optuna journal (optuna-dashboard shows them).
    study = optuna.load_study(study_name="racing.scenario-0", storage=journal_storage(exp))
    assert sorted(t.user_attrs["aesweep_config"] for t in study.trials) == [
        "config-0",
        "config-1",
        "config-2",
    ]
    summary = json.loads((exp / "summary.json").read_text())
    assert summary["racing_search"] and summary["confirmed"]["finished"]
    assert yaml.safe_load((exp / "best.yaml").read_text())["arm"] in ("ae", "baseline")


@pytest.mark.slow  # keeps the default suite under 10 min (9 min 52 s on a slow hour)
def test_repeated_suggestions_reuse_the_finished_result(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    text = TINY_FIXED.format(name="repeats").replace(
        "{type: grid, values: [3]}", "{type: choice, values: [3]}"
    )
    text += "search: {sampler: tpe, num_samples: 3, max_concurrent: 1}\n"
    (tmp_path / "space.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "repeats" / "summary.json").read_text())
    trials = summary["trials"]
    assert summary["status_counts"] == {"TERMINATED": 3}
    originals = [t for t in trials if not t.get("duplicate_of")]
    assert len(originals) == 1  # one config, run once
    for t in trials:
        if t.get("duplicate_of"):
            assert t["duplicate_of"] == originals[0]["trial_id"]
            assert t["metrics"] == originals[0]["metrics"]


@pytest.mark.slow
def test_a_config_suggested_to_two_trials_at_once_trains_once(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """Found by a new user: TPE suggested one config to two concurrent trials, 4 s
    apart, and both trained it. The later claim now waits for the earlier's result."""
    text = (
        TINY_FIXED.format(name="twins")
        .replace("{type: grid, values: [3]}", "{type: choice, values: [3]}")
        .replace("budget: {episodes: 3}", "budget: {episodes: 12}")
    )
    text += "search: {sampler: random, num_samples: 2, max_concurrent: 2, seed: 1}\n"
    (tmp_path / "space.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "res" / "twins" / "summary.json").read_text())
    (original,) = [t for t in summary["trials"] if not t.get("duplicate_of")]
    (twin,) = [t for t in summary["trials"] if t.get("duplicate_of")]
    assert twin["duplicate_of"] == original["trial_id"]
    assert twin["metrics"] == original["metrics"]
    # Trained once: one trial ran the pipeline (the twin never began a phase of its own).
    scenario = tmp_path / "res" / "twins" / "scenario-0"
    (ran,) = [p.parent.name for p in scenario.glob("*/phase.json")]
    assert original["trial_id"] in ran
    # The report shows the config once.
    report = run_main("report", str(tmp_path / "res" / "twins"), "--out", "rep", cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    markdown = (tmp_path / "rep" / "report.md").read_text()
    assert "1 repeating a shown config's are left out" in markdown
    assert twin["trial_id"] not in markdown


def test_baseline_is_a_tune_trial_and_a_gain_objective_waits_for_it(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    text = spec_text("gainobj", samples=2, concurrent=2, episodes=6)
    text += "objective: {metric: gain}\n"
    (tmp_path / "space.yaml").write_text(text)
    proc = on_cluster(cluster, "run", "space.yaml", "--storage-path", "res", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = tmp_path / "res" / "gainobj"
    scenario = exp / "scenario-0"
    dirs = [d for d in scenario.iterdir() if (d / "params.json").exists()]
    baseline_dirs = [
        d for d in dirs if json.loads((d / "params.json").read_text()).get("__baseline__")
    ]
    assert len(dirs) == 3 and len(baseline_dirs) == 1  # Tune ran (and counted) the baseline

    def reports(folder: Path) -> list[dict[str, Any]]:
        lines = (folder / "result.json").read_text().splitlines()
        return [json.loads(line) for line in lines if line.strip()]

    baseline_end = reports(baseline_dirs[0])[-1]["timestamp"]
    for d in dirs:
        if d not in baseline_dirs:
            assert reports(d)[0]["timestamp"] >= baseline_end  # held until the baseline
    summary = json.loads((exp / "summary.json").read_text())
    assert summary["num_trials"] == 2 and summary["baselines"][0]["available"]
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(exp / "optuna.journal"))
    )
    study = optuna.load_study(study_name="gainobj.scenario-0", storage=storage)
    assert len(study.trials) == 2  # the baseline never reached Optuna
    assert all(t.state == optuna.trial.TrialState.COMPLETE and t.value > 0 for t in study.trials)


def test_tunes_warning_about_an_unreported_trial_is_dropped() -> None:
    """After an interrupt, Tune warns that a trial which never reported has no metrics;
    aesweep says what to do instead. Other warnings of that logger pass."""
    from aesweep import sweep

    log = logging.getLogger("ray.tune.analysis.experiment_analysis")
    unreported = log.makeRecord(
        log.name, logging.WARNING, __file__, 0,
        "Failed to fetch metrics for 1 trial(s):\n- t: FileNotFoundError('Could not fetch')",
        (), None,
    )  # fmt: skip
    other = log.makeRecord(log.name, logging.WARNING, __file__, 0, "something else", (), None)
    assert [f.filter(unreported) for f in log.filters] == [False]
    assert all(f.filter(other) for f in log.filters)
    assert sweep.__name__ == "aesweep.sweep"  # the filter is installed by importing it
