"""A real local Ray cluster for tests: `ray start` processes, stopped at the end."""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from aesweep import blas_core

# A bound on a hang, never on a run: far above what any host takes for a fault test's
# whole sweep (a slowed host ran the slowest, the killed driver, in about 12 min), so a
# slower host is never mistaken for a hung one.
HANG_S = 3600.0
# A bound on a server or node's start hanging (Ray, its dashboard, moto, optuna-dashboard):
# each takes seconds, and a host 2-3x slower with busy neighbours must never fail on one.
START_S = 600.0


def episodes(n: int, at_least: int = 3) -> int:
    """A fault test's budget of ``n`` episodes, scaled by AESWEEP_TEST_EPISODE_SCALE (to
    show a test holds when its trials end sooner, as on a faster host; default 1), and
    never below ``at_least`` (a spec's moving-average window: a budget below it is
    refused before Ray starts)."""
    scale = float(os.environ.get("AESWEEP_TEST_EPISODE_SCALE", "1"))
    return max(at_least, round(n * scale))


# The smallest real sweep: one trial of one seed, 3 episodes (format with name=...).
TINY_FIXED = """\
name: {name}
seeds: 1
ae: {{max_steps: 50, dataset_size: 500, validation_size: 100}}
budget: {{episodes: 3}}
metrics: {{window: 2, eval_episodes: 1}}
space:
  ae.latent_dim: {{type: grid, values: [3]}}
baseline: false
report_every: 1
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ray_bin() -> str:
    found = shutil.which("ray", path=str(Path(sys.executable).parent))
    assert found, "the ray command is not installed beside this Python"
    return found


def _without_ray_auth(env: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if not k.startswith("RAY_AUTH")}


class LocalCluster:
    """A head node (with dashboard) and optional worker nodes on this machine.

    With ``auth="token"`` (the default) the cluster makes its own token and starts every
    node in token mode with it; nothing reads or writes a ``~/.ray``: the nodes and the
    clients each get a fresh, empty HOME. ``client_env`` is the environment of a client
    that has the token (as ``RAY_AUTH_TOKEN``) but sets no auth mode: choosing the mode
    is aesweep's job. ``auth="disabled"`` starts a cluster without authentication.
    """

    def __init__(
        self,
        temp_dir: Path,
        num_cpus: int = 2,
        env: dict[str, str] | None = None,
        auth: str = "token",
    ) -> None:
        self.port = free_port()
        self.dashboard_port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.temp_dir = temp_dir
        self.homes = temp_dir.parent / f"{temp_dir.name}-homes"
        for home in ("node", "client", "stranger"):
            (self.homes / home).mkdir(parents=True, exist_ok=True)
        self.workers: list[int] = []
        self.token = secrets.token_hex(16) if auth == "token" else None
        base = {
            **_without_ray_auth(dict(os.environ)),
            "RAY_USAGE_STATS_ENABLED": "0",
            **(env or {}),
        }
        mode = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": self.token} if self.token else {}
        # The nodes' own environment, as on a real cluster: started by `ray start`, never
        # by aesweep, so its pinned BLAS core reaches their workers only through the run.
        nodes = {k: v for k, v in base.items() if k != blas_core.CORE_VAR}
        self.env = {
            **nodes,
            "HOME": str(self.homes / "node"),
            **(mode or {"RAY_AUTH_MODE": "disabled"}),
        }
        self.client_env = {**base, "HOME": str(self.homes / "client")}
        if self.token:
            self.client_env["RAY_AUTH_TOKEN"] = self.token
        # A client with nothing: no token, no mode, an empty HOME.
        self.stranger_env = {**base, "HOME": str(self.homes / "stranger")}
        subprocess.run(
            [
                ray_bin(),
                "start",
                "--head",
                f"--port={self.port}",
                f"--num-cpus={num_cpus}",
                "--include-dashboard=true",
                "--dashboard-host=127.0.0.1",
                f"--dashboard-port={self.dashboard_port}",
                f"--ray-client-server-port={free_port()}",
                f"--temp-dir={temp_dir}",
                "--disable-usage-stats",
            ],
            check=True,
            capture_output=True,
            env=self.env,
            timeout=START_S,
        )

    def add_worker(self, num_cpus: int = 1) -> int:
        """Start a worker node (its own raylet); returns its node manager port."""
        port = free_port()
        subprocess.run(
            [
                ray_bin(),
                "start",
                f"--address={self.address}",
                f"--num-cpus={num_cpus}",
                f"--node-manager-port={port}",
                "--disable-usage-stats",
            ],
            check=True,
            capture_output=True,
            env=self.env,
            timeout=START_S,
        )
        self.workers.append(port)
        return port

    def kill_worker(self, node_manager_port: int) -> int:
        """SIGKILL a worker node: its raylet and everything under it. Returns how many."""
        import signal

        marker = f"--node_manager_port={node_manager_port}".encode()
        parents, cmdlines = self._process_table()
        victims = _with_descendants({p for p, c in cmdlines.items() if marker in c}, parents)
        for pid in victims:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        return len(victims)

    @staticmethod
    def _process_table() -> tuple[dict[int, int], dict[int, bytes]]:
        parents: dict[int, int] = {}
        cmdlines: dict[int, bytes] = {}
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ") + b" "
            except OSError:
                continue
            pid = int(entry.name)
            parents[pid] = int(stat.rsplit(")", 1)[1].split()[1])
            cmdlines[pid] = cmdline
        return parents, cmdlines

    @property
    def dashboard_url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard_port}"

    def wait_dashboard(self, timeout: float = START_S) -> None:
        import urllib.error
        import urllib.request

        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                urllib.request.urlopen(self.dashboard_url + "/api/version", timeout=2)
                return
            except urllib.error.HTTPError:
                return  # it answers (with 401 without a token)
            except OSError:
                time.sleep(0.5)
        raise TimeoutError("the Ray dashboard did not come up")

    def processes(self) -> list[int]:
        """PIDs of this cluster: processes naming its temp dir or port, and their children.

        (Ray's agents rename themselves, so only their parents show the markers.)
        """
        parents, cmdlines = self._process_table()
        markers = (str(self.temp_dir).encode(), f":{self.port} ".encode())
        roots = {
            pid
            for pid, cmdline in cmdlines.items()
            if pid != os.getpid() and any(m in cmdline for m in markers)
        }
        return sorted(_with_descendants(roots, parents))

    def stop(self) -> None:
        """Stop this cluster only (`ray stop` would stop every Ray on the machine)."""
        import signal

        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in self.processes():
                with contextlib.suppress(OSError):
                    os.kill(pid, sig)
            deadline = time.time() + 4
            while self.processes() and time.time() < deadline:
                time.sleep(0.2)
        shutil.rmtree(self.temp_dir, ignore_errors=True)
        shutil.rmtree(self.homes, ignore_errors=True)


def _with_descendants(roots: set[int], parents: dict[int, int]) -> set[int]:
    found = set(roots)
    while True:
        children = {pid for pid, ppid in parents.items() if ppid in found} - found
        if not children:
            return found
        found |= children
