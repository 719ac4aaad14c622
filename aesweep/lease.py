"""Which process drives a sweep folder: one at a time, and whether it still lives.

``aesweep run``, ``resume`` and ``confirm`` hold the folder's lease (``driver.json``)
while they run. A second driver on the same folder is refused while the first lives, and
``status`` tells a trial that is still running from one whose driver died (interrupted).
A driver killed outright leaves its lease behind; a dead process holds nothing, so the
next driver takes it over. (Liveness is checked by pid and the process's start time, so
a recycled pid is not taken for the driver; a driver on another host cannot be checked.)
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aesweep.jsonio import write_json_atomic
from aesweep.store import AnyPath

LEASE_FILE = "driver.json"


class LeaseHeld(Exception):
    """Another live driver holds the folder."""


@dataclass(frozen=True)
class Driver:
    host: str
    pid: int
    process_start: str | None  # /proc's start time of the pid: tells a recycled pid apart
    command: str
    since: float  # time.time() when it took the lease

    def describe(self) -> str:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.since))
        return f"`aesweep {self.command}` (pid {self.pid} on {self.host}, since {started})"


def process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot), or None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22: starttime


def current(exp_dir: AnyPath) -> Driver | None:
    """The folder's last driver, as its lease says (alive or not), or None."""
    path = exp_dir / LEASE_FILE
    if not path.exists():
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return Driver(**data)
    except (ValueError, TypeError):  # a lease half-written by a disk that filled: none
        return None


def process_alive(host: str, pid: int, start: str | None) -> bool | None:
    """Whether the process ``pid`` that began at ``start`` on ``host`` still runs (None:
    on another host, where it cannot be checked)."""
    if host != socket.gethostname():
        return None
    return start is not None and process_start(pid) == start


def alive(driver: Driver) -> bool | None:
    """Whether ``driver`` still runs: True, False, or None when it ran on another host."""
    return process_alive(driver.host, driver.pid, driver.process_start)


def live_driver(exp_dir: AnyPath) -> Driver | None:
    """The folder's driver if it still runs (or may: on another host), else None."""
    driver = current(exp_dir)
    return driver if driver is not None and alive(driver) is not False else None


@contextmanager
def hold(exp_dir: AnyPath, command: str) -> Iterator[Driver]:
    """Hold the folder's lease while the block runs; refuse while another driver lives."""
    other = live_driver(exp_dir)
    if other is not None and other.pid != os.getpid():
        where = (
            ""
            if alive(other)
            else f" (on another host: if it is gone, delete {exp_dir / LEASE_FILE})"
        )
        raise LeaseHeld(f"{exp_dir} is driven by {other.describe()}{where}: wait for it to end")
    pid = os.getpid()
    me = Driver(socket.gethostname(), pid, process_start(pid), command, time.time())
    write_json_atomic(exp_dir / LEASE_FILE, me.__dict__)
    try:
        yield me
    finally:
        if current(exp_dir) == me:
            (exp_dir / LEASE_FILE).unlink(missing_ok=True)
