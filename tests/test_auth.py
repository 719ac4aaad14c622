"""Ray's token authentication as a new user meets it: no auth cluster, and a local run.

(The token cluster cases, with the token here, in ~/.ray, wrong, or missing, are in
``test_sweep.py``, beside the module's token cluster.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.ray_cluster import HANG_S, TINY_FIXED, LocalCluster


def run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "aesweep.cli", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=HANG_S)


def test_cluster_without_authentication_runs_with_no_token_here(tmp_path: Path) -> None:
    cluster = LocalCluster(Path("/tmp") / f"aesweep-ray-noauth-{os.getpid()}", auth="disabled")
    try:
        (tmp_path / "space.yaml").write_text(TINY_FIXED.format(name="open"))
        args = ["run", "space.yaml", "--storage-path", "res", "--address", cluster.address]
        proc = run(args, tmp_path, cluster.stranger_env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "this connection uses no token" in proc.stdout
        summary = json.loads((tmp_path / "res" / "open" / "summary.json").read_text())
        assert summary["status_counts"] == {"TERMINATED": 1}
        # Nothing made a token on the way.
        assert not (Path(cluster.stranger_env["HOME"]) / ".ray").exists()
    finally:
        cluster.stop()


def test_local_run_with_a_fresh_home_makes_and_names_its_token(tmp_path: Path) -> None:
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    env |= {"HOME": str(home), "RAY_USAGE_STATS_ENABLED": "0"}
    (tmp_path / "space.yaml").write_text(TINY_FIXED.format(name="local"))
    proc = run(["run", "space.yaml", "--storage-path", "res"], tmp_path, env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    token_file = home / ".ray" / "auth_token"
    assert token_file.is_file() and token_file.read_text().strip()
    assert f"the token is in {token_file}" in proc.stdout
    assert "lives only as long as this run" in proc.stdout
    summary = json.loads((tmp_path / "res" / "local" / "summary.json").read_text())
    assert summary["status_counts"] == {"TERMINATED": 1}
