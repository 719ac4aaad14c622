"""Sweeps in an S3 bucket, against a real S3 server (moto's) on loopback, started here.

The server runs as its own process on 127.0.0.1; credentials reach aesweep, Ray and
pyarrow only through the environment, and the tests check that they are never written
to the bucket or to any output.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
import yaml

from aesweep import failpoints, store
from aesweep.jsonio import read_json_settled, write_json_atomic
from aesweep.results import BaselineCache
from tests.ray_cluster import HANG_S, START_S, LocalCluster, free_port
from tests.test_sweep import spec_text

BUCKET = "sweeps"
REPO = Path(__file__).resolve().parent.parent


class S3Server:
    """moto's standalone S3 server on a free loopback port, and the env that reaches it."""

    def __init__(self, folder: Path) -> None:
        self.port = free_port()
        self.env = {
            "AWS_ACCESS_KEY_ID": "AKIA" + secrets.token_hex(8).upper(),
            "AWS_SECRET_ACCESS_KEY": secrets.token_hex(20),
            "AWS_DEFAULT_REGION": "us-east-1",
            "AWS_ENDPOINT_URL": f"http://127.0.0.1:{self.port}",
        }
        self.log = open(folder / "moto.log", "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(self.port)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.time() + START_S
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                break
            except OSError:
                assert self.proc.poll() is None and time.time() < deadline, "moto did not start"
                time.sleep(0.1)

    def client(self):  # type: ignore[no-untyped-def]
        import boto3

        return boto3.client(
            "s3",
            endpoint_url=self.env["AWS_ENDPOINT_URL"],
            aws_access_key_id=self.env["AWS_ACCESS_KEY_ID"],
            aws_secret_access_key=self.env["AWS_SECRET_ACCESS_KEY"],
            region_name="us-east-1",
        )

    def list_keys(self, prefix: str = "") -> list[str]:
        pages = self.client().get_paginator("list_objects_v2")
        found = pages.paginate(Bucket=BUCKET, Prefix=prefix)
        return sorted(o["Key"] for page in found for o in page.get("Contents", []))

    def read(self, key: str) -> bytes:
        return bytes(self.client().get_object(Bucket=BUCKET, Key=key)["Body"].read())

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        self.log.close()


@pytest.fixture(scope="module")
def s3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[S3Server]:
    server = S3Server(tmp_path_factory.mktemp("moto"))
    server.client().create_bucket(Bucket=BUCKET)
    saved = dict(os.environ)
    os.environ.update(server.env)  # this process's pyarrow (the unit tests)
    try:
        yield server
    finally:
        os.environ.clear()
        os.environ.update(saved)
        store._FILESYSTEMS.clear()
        store._PATIENT.clear()
        server.stop()


def assert_no_secret(s3: S3Server, *texts: str) -> None:
    secret = s3.env["AWS_SECRET_ACCESS_KEY"].encode()
    key_id = s3.env["AWS_ACCESS_KEY_ID"].encode()
    for key in s3.list_keys():
        data = s3.read(key)
        assert secret not in data and key_id not in data, key
    for text in texts:
        assert s3.env["AWS_SECRET_ACCESS_KEY"] not in text
        assert s3.env["AWS_ACCESS_KEY_ID"] not in text


def downloaded_study(s3: S3Server, key: str, name: str, folder: Path) -> optuna.Study:
    """The study in the store's copy of the journal, as optuna-dashboard would open it."""
    journal = folder / "optuna.journal"
    journal.write_bytes(s3.read(key))
    backend = optuna.storages.journal.JournalFileBackend(str(journal))
    return optuna.load_study(study_name=name, storage=optuna.storages.JournalStorage(backend))


# ---------------------------------------------------------------------------
# The filesystem layer


def test_store_paths_read_write_list_like_paths(s3: S3Server) -> None:
    root = store.location(f"s3://{BUCKET}/unit/", "--storage-path")
    assert isinstance(root, store.StorePath) and str(root) == f"s3://{BUCKET}/unit"
    assert not root.exists()
    write_json_atomic(root / "a" / "checkpoint_000001" / "result.json", {"x": 1})
    write_json_atomic(root / "a" / "checkpoint_000000" / "result.json", {"x": 0})
    (root / "b.txt").write_text("hello")
    assert root.is_dir() and (root / "b.txt").is_file() and not (root / "b.txt").is_dir()
    assert [p.name for p in root.iterdir()] == ["a", "b.txt"]
    found = [str(p) for p in root.glob("a/checkpoint_*/result.json")]
    assert found == [
        f"s3://{BUCKET}/unit/a/checkpoint_000000/result.json",
        f"s3://{BUCKET}/unit/a/checkpoint_000001/result.json",
    ]
    assert json.loads((root / "a" / "checkpoint_000001" / "result.json").read_text()) == {"x": 1}
    assert (root / "b.txt").parent == root and (root / "b.txt").stem == "b"
    assert "unit/b.txt" in s3.list_keys("unit/")  # really in the bucket
    with pytest.raises(FileNotFoundError, match="no such file"):
        (root / "missing.json").read_text()

    cache = BaselineCache(store.location(f"s3://{BUCKET}/unit/baselines", "cache"))
    assert cache.get("k1") is None
    cache.put("k1", {"per_seed": [1, 2]})
    assert BaselineCache.at(f"s3://{BUCKET}/unit/baselines").get("k1") == {"per_seed": [1, 2]}


def test_a_failed_output_uploads_nothing(s3: S3Server) -> None:
    out = store.location(f"s3://{BUCKET}/half/report", "--out")
    with pytest.raises(RuntimeError), store.local_folder(out) as folder:
        (folder / "a.png").write_bytes(b"png")
        raise RuntimeError("the plot failed")
    assert s3.list_keys("half/") == []
    with store.local_folder(out) as folder:
        (folder / "a.png").write_bytes(b"png")
        (folder / "report.md").write_text("# r")
    assert s3.list_keys("half/") == ["half/report/a.png", "half/report/report.md"]


UPLOAD = """
import sys
from aesweep import store
with store.local_folder(store.location(sys.argv[1], "--out")) as folder:
    (folder / "a.png").write_bytes(sys.argv[2].encode())
    (folder / "report.md").write_text(sys.argv[2])
"""


def test_a_report_killed_mid_upload_shows_no_report_without_its_plots(
    s3: S3Server, tmp_path: Path
) -> None:
    """Killed held at the upload of report.md (the last file), the new plot is there and
    the old report.md whole: a reader of a report.md finds plots at least as new."""
    url = f"s3://{BUCKET}/killed-report"
    first = subprocess.run([sys.executable, "-c", UPLOAD, url, "v1"], env=dict(os.environ))
    assert first.returncode == 0
    points = tmp_path / "points"
    env = {**os.environ, failpoints.SPEC_VAR: "store-upload=pause"}
    env[failpoints.DIR_VAR] = str(points)
    proc = subprocess.Popen([sys.executable, "-c", UPLOAD, url, "v2"], env=env)
    hold = failpoints.wait_held(
        points,
        "store-upload",
        lambda: proc.poll() is None,
        lambda hold: hold.context["path"].endswith("/report.md"),
    )
    os.kill(hold.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert s3.read("killed-report/a.png") == b"v2"
    assert s3.read("killed-report/report.md") == b"v1"


def test_a_frozen_store_is_waited_for_and_a_definite_answer_is_not(
    s3: S3Server, capsys: pytest.CaptureFixture[str]
) -> None:
    """Calls made while the server is frozen (SIGSTOP) wait, then succeed; a missing key
    is an answer, raised at once."""
    import threading

    root = store.location(f"s3://{BUCKET}/patient/{secrets.token_hex(4)}", "--storage-path")
    assert isinstance(root, store.StorePath)
    (root / "a.json").write_text('{"a": 1}')
    freeze, thaw = time.monotonic(), threading.Timer(6, s3.proc.send_signal, [signal.SIGCONT])
    # A fresh connection, as a new trial worker makes: the old one may still be served.
    store._FILESYSTEMS.clear()
    store._PATIENT.clear()
    s3.proc.send_signal(signal.SIGSTOP)
    thaw.start()
    try:
        (root / "b.json").write_text('{"b": 2}')  # uploaded on close, patiently
        assert json.loads((root / "a.json").read_text()) == {"a": 1}
        assert (root / "b.json").is_file() and sorted(p.name for p in root.iterdir()) == [
            "a.json",
            "b.json",
        ]
    finally:
        thaw.join()
        s3.proc.send_signal(signal.SIGCONT)
    out = capsys.readouterr().out
    if time.monotonic() - freeze < 6:
        raise AssertionError("the calls returned before the store thawed")
    assert s3.read(f"{root.path.split('/', 1)[1]}/b.json") == b'{"b": 2}'
    if "is not answering" in out:  # said once as it began, and once as it ended
        assert out.count("is not answering") == 1 and out.count("answers again") == 1
    # A definite answer (no such key) is never waited out: taken for an outage, it would
    # be retried with backoff for OUTAGE_PATIENCE_S and said to be one.
    start = time.monotonic()
    with pytest.raises(FileNotFoundError):
        (root / "missing.json").read_text()
    assert time.monotonic() - start < store.OUTAGE_PATIENCE_S / 10
    assert "is not answering" not in capsys.readouterr().out
    assert store.transient(OSError("AWS Error NETWORK_CONNECTION during HeadObject"))
    assert not store.transient(OSError("AWS Error ACCESS_DENIED during HeadObject"))
    assert not store.transient(FileNotFoundError("NETWORK_CONNECTION"))


def test_the_journal_is_never_rolled_back(s3: S3Server, tmp_path: Path) -> None:
    """A push that failed left the store's journal behind the local one: a resume keeps
    the longer, whichever side it is on, and refuses two that diverged."""
    from aesweep import search
    from aesweep.results import JOURNAL_FILE, SweepError

    exp = store.location(f"s3://{BUCKET}/rollback/{secrets.token_hex(4)}", "--storage-path")
    assert isinstance(exp, store.StorePath)
    local, remote = search.journal_file(exp), exp / JOURNAL_FILE
    study = optuna.create_study(study_name="s", storage=search.journal_storage(exp))

    def trials() -> int:
        backend = optuna.storages.journal.JournalFileBackend(str(local))
        storage = optuna.storages.JournalStorage(backend)
        return len(optuna.load_study(study_name="s", storage=storage).trials)

    study.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=1.0))
    search.push_journal(exp)
    store_copy = remote.read_bytes()
    for value in (2.0, 3.0):  # their pushes failed: only the local journal has them
        study.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=value))
    longer = local.read_bytes()
    assert longer.startswith(store_copy) and len(longer) > len(store_copy)

    search.pull_journal(exp)  # the store's copy is older: kept here, and copied up
    assert local.read_bytes() == longer and remote.read_bytes() == longer and trials() == 3

    local.write_bytes(store_copy)  # now the local one is older (another machine went on)
    search.pull_journal(exp)
    assert local.read_bytes() == longer and trials() == 3

    local.write_bytes(store_copy + b'{"op_code": 0, "worker_id": "x", "study_name": "t"}\n')
    diverged = local.read_bytes()
    with pytest.raises(SweepError, match="differ before either ends") as error:
        search.pull_journal(exp)
    assert len(str(error.value).splitlines()) == 1
    assert local.read_bytes() == diverged and remote.read_bytes() == longer  # both kept


def test_unusable_stores_are_refused_in_one_line(
    s3: S3Server, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from aesweep.cli import main

    spec = tmp_path / "space.yaml"
    spec.write_text(spec_text("nobucket"))
    secret = s3.env["AWS_SECRET_ACCESS_KEY"]
    for args, message in [
        (["run", str(spec), "--storage-path", "s3://no-such-bucket/res"], "no bucket"),
        (["run", str(spec), "--storage-path", "s3://"], "no bucket given"),
        (["run", str(spec), "--storage-path", f"s3://{BUCKET}//res"], "empty folder name"),
        (["status", f"s3://AKIAX:{secret}@{BUCKET}/res/x"], "with no credentials"),
        (["status", f"s3://{BUCKET}/nothing/here"], "no such folder"),
        (["status", "s3://no-such-bucket/res/x"], "no bucket"),
        (["report", "s3://no-such-bucket/res/x"], "no bucket"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(args)
        assert exit_info.value.code == 2, args
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
        assert_no_secret(s3, err)


# ---------------------------------------------------------------------------
# Whole sweeps on a real Ray cluster writing to the bucket


@pytest.fixture(scope="module")
def cluster(s3: S3Server) -> Iterator[LocalCluster]:
    c = LocalCluster(Path("/tmp") / f"aesweep-ray-s3-{os.getpid()}", env=s3.env)
    try:
        yield c
    finally:
        c.stop()


def driver_env(cluster: LocalCluster, machine: Path) -> dict[str, str]:
    """The client's environment, with its own TMPDIR standing for its machine's disk
    (where a store sweep's local journal lives)."""
    machine.mkdir(parents=True, exist_ok=True)
    return {**cluster.client_env, "TMPDIR": str(machine)}


def start_driver(
    cluster: LocalCluster, cwd: Path, url: str, points: str
) -> subprocess.Popen[bytes]:
    """``aesweep run space.yaml --storage-path URL`` on the cluster from machine-a, to kill
    where the failpoints ``points`` hold it or its workers (their files in cwd/points)."""
    cmd = [sys.executable, "-m", "aesweep.cli", "run", "space.yaml", "--storage-path", url]
    cmd += ["--address", cluster.address]
    env = driver_env(cluster, cwd / "machine-a")
    env |= {failpoints.SPEC_VAR: points, failpoints.DIR_VAR: str(cwd / "points")}
    out = subprocess.DEVNULL
    return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=out, stderr=out)


def run_cli(
    cluster: LocalCluster,
    *args: str,
    cwd: Path,
    address: bool = True,
    timeout: float = HANG_S,
    machine: str = "machine-a",
) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "aesweep.cli", *args]
    if address:
        cmd += ["--address", cluster.address]
    env = driver_env(cluster, cwd / machine)
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.slow
def test_smoke_sweep_on_s3_then_status_export_report_and_the_baseline_cache(
    s3: S3Server, cluster: LocalCluster, tmp_path: Path
) -> None:
    (tmp_path / "space.yaml").write_text(spec_text("smoke"))
    url = f"s3://{BUCKET}/res"
    proc = run_cli(cluster, "run", "space.yaml", "--storage-path", url, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    # Nothing went to ./s3: (machine-a is the driver's temporary folder).
    assert sorted(p.name for p in tmp_path.iterdir()) == ["machine-a", "space.yaml"]
    keys = s3.list_keys("res/")
    for name in ("spec.yaml", "summary.json", "best.yaml", "optuna.journal"):
        assert f"res/smoke/{name}" in keys, name
    assert any(k.startswith("res/smoke/scenario-0/") and k.endswith("/result.json") for k in keys)
    (baseline,) = [k for k in keys if k.startswith("res/baselines/")]
    summary = json.loads(s3.read("res/smoke/summary.json"))
    assert summary["status_counts"] == {"TERMINATED": 3}
    meta = json.loads(s3.read("res/smoke/scenario-0.baseline.json"))
    assert meta["cache_hit"] is False and baseline == f"res/baselines/{meta['key']}.json"

    status = run_cli(cluster, "status", f"{url}/smoke", cwd=tmp_path, address=False)
    assert status.returncode == 0, status.stderr[-2000:]
    assert "3 trials (3 terminated)" in status.stdout  # and the baseline's row above them
    assert status.stdout.count("TERMINATED") == 4 and "baseline-s0   TERMINATED" in status.stdout
    export = run_cli(
        cluster, "export", f"{url}/smoke", "--out", f"s3://{BUCKET}/out/best.yaml",
        cwd=tmp_path, address=False,
    )  # fmt: skip
    assert export.returncode == 0, export.stderr[-2000:]
    refused = run_cli(
        cluster, "export", f"{url}/smoke", "--out", f"s3://{BUCKET}", cwd=tmp_path, address=False
    )
    assert refused.returncode == 2 and "is a folder" in refused.stderr, refused.stderr[-2000:]
    exported = yaml.safe_load(s3.read("out/best.yaml"))
    assert exported == yaml.safe_load(s3.read("res/smoke/best.yaml"))
    report = run_cli(cluster, "report", f"{url}/smoke", cwd=tmp_path, address=False)
    assert report.returncode == 0, report.stderr[-2000:]
    report_keys = s3.list_keys("res/smoke/report/")
    assert "res/smoke/report/report.md" in report_keys
    assert "res/smoke/report/trials.jsonl" in report_keys
    assert sum(k.endswith(".png") for k in report_keys) >= 3
    assert b"| rank" in s3.read("res/smoke/report/report.md")

    # The store's journal is the whole study: it opens once downloaded.
    study = downloaded_study(s3, "res/smoke/optuna.journal", "smoke.scenario-0", tmp_path)
    assert len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]) == 3

    # confirm: the top config raced on fresh seeds, its plan, rounds and state in the store.
    confirmed = run_cli(
        cluster, "confirm", f"{url}/smoke", "--top", "1", "--round-seeds", "2",
        "--max-seeds", "4", "--episodes", "6", "--alpha", "0.45", cwd=tmp_path,
    )  # fmt: skip
    assert confirmed.returncode == 0, confirmed.stdout[-2000:] + confirmed.stderr[-3000:]
    confirmation = json.loads(s3.read("res/smoke/summary.json"))["confirmed"]
    assert confirmation["finished"] and confirmation["rounds_done"] == 2
    assert confirmation["candidates"][0]["seeds"] == 4
    decided = confirmation["best"] is not None
    opening = "# decided better" if decided else "# the baseline (σ_env 0.01)"
    assert s3.read("res/smoke/best.yaml").decode().startswith(opening)
    keys = s3.list_keys("res/smoke/confirm/")
    assert "res/smoke/confirm/plan.json" in keys
    assert {
        "res/smoke/confirm/rounds/round-0.json",
        "res/smoke/confirm/rounds/round-1.json",
    } <= set(keys)
    # One trial's result straight to the bucket.
    trial = run_cli(
        cluster, "trial", str(REPO / "configs" / "tiny.yaml"), "--out", f"s3://{BUCKET}/one",
        cwd=tmp_path, address=False,
    )  # fmt: skip
    assert trial.returncode == 0, trial.stderr[-2000:]
    assert json.loads(s3.read("one/result.json"))["arm"] == "ae"

    # A second sweep of the same scenario takes the baseline from the store's cache.
    (tmp_path / "again.yaml").write_text(spec_text("again", samples=1))
    again = run_cli(cluster, "run", "again.yaml", "--storage-path", url, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads(s3.read("res/again/scenario-0.baseline.json"))["cache_hit"] is True
    assert "cached" in again.stdout
    outputs = (proc, status, export, report, confirmed, trial, again)
    assert_no_secret(s3, *[p.stdout + p.stderr for p in outputs])


@pytest.mark.slow
def test_driver_killed_then_resumed_from_s3_elsewhere(
    s3: S3Server, cluster: LocalCluster, tmp_path: Path
) -> None:
    (tmp_path / "space.yaml").write_text(spec_text("crash", samples=4, concurrent=1, episodes=15))
    url = f"s3://{BUCKET}/kill"
    # Killed in the middle of a save of Tune's (its trials' state written to the staging
    # folder, the searcher's not yet), two trials told to Optuna.
    proc = start_driver(cluster, tmp_path, url, "driver-between-saves=pause@completed>=2")
    failpoints.wait_held(tmp_path / "points", "driver-between-saves", lambda: proc.poll() is None)

    def finished() -> list[str]:
        keys = s3.list_keys("kill/crash/scenario-0/")
        return [k for k in keys if "/checkpoint_" in k and k.endswith("/result.json")]

    done = {k: s3.read(k) for k in finished()}
    assert len(done) >= 2  # (the baseline's among them, or not yet)
    proc.send_signal(signal.SIGKILL)  # the driver dies without saving anything
    proc.wait(timeout=60)
    # Resume from another machine: machine-a's disk (its local journal) is gone.
    shutil.rmtree(tmp_path / "machine-a")
    resumed = run_cli(cluster, "resume", f"{url}/crash", cwd=tmp_path, machine="machine-b")
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    summary = json.loads(s3.read("kill/crash/summary.json"))
    assert summary["status_counts"] == {"TERMINATED": 4}
    for key, data in done.items():
        assert s3.read(key) == data  # finished trials were not run again
    study = downloaded_study(s3, "kill/crash/optuna.journal", "crash.scenario-0", tmp_path)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert not [t for t in study.trials if t.state == optuna.trial.TrialState.RUNNING]
    tune_params = sorted(json.dumps(t["params"], sort_keys=True) for t in summary["trials"])
    optuna_params = sorted(json.dumps(t.params, sort_keys=True) for t in complete)
    assert optuna_params == tune_params  # the same trials, no duplicates, none lost
    assert_no_secret(s3, resumed.stdout, resumed.stderr)


@pytest.mark.slow
def test_driver_killed_while_the_baseline_holds_the_others_then_resumed(
    s3: S3Server, cluster: LocalCluster, tmp_path: Path
) -> None:
    """Killed before Optuna suggested anything: the study the Tune state names is in the
    store all the same, and the sweep resumes from another machine."""
    text = spec_text("hold", samples=2, concurrent=2, episodes=30)
    text += "objective: {metric: gain, mode: max}\n"  # waits for the baseline
    text += "checkpoint_every: 5\n"  # the baseline's first checkpoint: 25 episodes early
    (tmp_path / "space.yaml").write_text(text)
    url = f"s3://{BUCKET}/hold"
    # The baseline's worker held just after its first checkpoint: the baseline under way.
    proc = start_driver(cluster, tmp_path, url, "after-checkpoint=pause")
    failpoints.wait_held(tmp_path / "points", "after-checkpoint", lambda: proc.poll() is None)
    assert any("/checkpoint_" in k for k in s3.list_keys("hold/hold/scenario-0/"))
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    study = downloaded_study(s3, "hold/hold/optuna.journal", "hold.scenario-0", tmp_path)
    assert study.trials == []  # killed while the baseline ran: nothing suggested yet

    shutil.rmtree(tmp_path / "machine-a")
    resumed = run_cli(cluster, "resume", f"{url}/hold", cwd=tmp_path, machine="machine-b")
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    summary = json.loads(s3.read("hold/hold/summary.json"))
    assert summary["status_counts"] == {"TERMINATED": 2}
    study = downloaded_study(s3, "hold/hold/optuna.journal", "hold.scenario-0", tmp_path)
    assert len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]) == 2


@pytest.mark.slow
def test_an_s3_outage_of_a_minute_is_ridden_out(
    s3: S3Server, cluster: LocalCluster, tmp_path: Path
) -> None:
    """The S3 server frozen (SIGSTOP) for 65 s mid-sweep, then thawed: no trial fails or
    is retried, and the sweep says in a line that it waited."""
    (tmp_path / "space.yaml").write_text(spec_text("outage", samples=4, episodes=30))
    url = f"s3://{BUCKET}/outage"
    cmd = [sys.executable, "-m", "aesweep.cli", "run", "space.yaml", "--storage-path", url]
    log = tmp_path / "run.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [*cmd, "--address", cluster.address],
            cwd=tmp_path,
            env=driver_env(cluster, tmp_path / "machine-a"),
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    print(f"the driver's output: {log}", flush=True)
    deadline = time.time() + HANG_S
    while not any(k.endswith("/result.json") for k in s3.list_keys("outage/")):
        assert proc.poll() is None and time.time() < deadline, "no trial reported"
        time.sleep(0.5)
    s3.proc.send_signal(signal.SIGSTOP)
    frozen = time.time()
    try:
        time.sleep(65)
        assert proc.poll() is None, "the sweep ended during the outage"
    finally:
        s3.proc.send_signal(signal.SIGCONT)
    proc.wait(timeout=HANG_S)
    text = log.read_text()
    assert proc.returncode == 0, text[-3000:]
    assert "errored" not in text and "Traceback" not in text, text[-3000:]
    # Said in aesweep's words, in a few lines per process that waited (as the outage began
    # and ended, and a call that took long, at most once a minute: 4 in 65 s), not in
    # Tune's warning repeated every second. Which processes were mid-call when the store
    # froze is a matter of timing: the driver, the baseline and 4 trials could have been.
    said = [line for line in text.splitlines() if "aesweep: the store" in line]
    assert 1 <= len(said) <= 4 * 6, said
    assert "Saving the experiment state" not in text
    assert time.time() - frozen > 65
    summary = json.loads(s3.read("outage/outage/summary.json"))
    assert summary["status_counts"] == {"TERMINATED": 4}


def test_a_file_rewritten_in_place_is_read_once_it_is_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tune's driver copies params.json over the experiment folder's again and again,
    without a rename: `status` once read one half-copied. It is read again until whole."""
    path = tmp_path / "params.json"
    path.write_text("")  # truncated, as mid-copy
    # The copy finishes while the reader waits to read again (at its first wait, so no
    # thread's timing decides it).
    waits: list[float] = []

    def copy_finishes(seconds: float) -> None:
        waits.append(seconds)
        path.write_text('{"run": "candidate-0"}')

    monkeypatch.setattr(time, "sleep", copy_finishes)
    assert read_json_settled(path) == {"run": "candidate-0"}
    assert len(waits) == 1
    monkeypatch.undo()
    path.write_text('{"run": ')  # cut short for good
    assert read_json_settled(path) is None
    assert read_json_settled(tmp_path / "missing.json") is None
