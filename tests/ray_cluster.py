"""A real local Ray cluster for tests: `ray start` processes, stopped at the end."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ray_bin() -> str:
    found = shutil.which("ray", path=str(Path(sys.executable).parent))
    assert found, "the ray command is not installed beside this Python"
    return found


class LocalCluster:
    """A head node (with dashboard) and optional worker nodes on this machine."""

    def __init__(self, temp_dir: Path, num_cpus: int = 2) -> None:
        self.port = free_port()
        self.dashboard_port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.temp_dir = temp_dir
        self.env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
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
            timeout=120,
        )

    @property
    def dashboard_url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard_port}"

    def wait_dashboard(self, timeout: float = 60) -> None:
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
        parents: dict[int, int] = {}
        matched = set()
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ") + b" "
            except OSError:
                continue
            pid = int(entry.name)
            parents[pid] = int(stat.rsplit(")", 1)[1].split()[1])
            if str(self.temp_dir).encode() in cmdline or f":{self.port} ".encode() in cmdline:
                matched.add(pid)
        grew = True
        while grew:
            children = {pid for pid, ppid in parents.items() if ppid in matched} - matched
            grew = bool(children)
            matched |= children
        return sorted(matched)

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
