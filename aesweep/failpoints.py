"""Named failpoints: places the code passes where a fault test holds a process to kill it.

Modelled on TiKV's ``fail-rs`` and etcd's ``gofail``: the points are compiled in and off
unless the environment switches them on, so a fault test kills a process at a state of
the code, never at a moment it hopes to catch (which a faster or slower host misses).

Switched on by two variables, which ``aesweep.cluster.connect`` hands on to every Ray
worker of the run::

    AESWEEP_FAILPOINTS="after-checkpoint=pause;mid-episode=pause@checkpoints>=1"
    AESWEEP_FAILPOINT_DIR=/tmp/points

Each entry is ``point=action[@condition,...]``. The action is ``pause`` or ``off``; a
condition compares a number of the point's context (``checkpoints>=1``, ``round=2``;
``>=``, ``<=``, ``>``, ``<``, ``=``), all must hold. A process that reaches a point that
is on, whose conditions hold and that has no ``DIR/<point>.off`` file, writes
``DIR/<point>.<pid>.<n>.held`` (JSON: point, pid, n, context), then holds there until
``DIR/<point>.<pid>.<n>.go`` appears (it removes both and goes on) or it is killed. The
test side is :func:`held`, :func:`wait_held`, :func:`release` and :func:`switch_off`.

Off, a point costs one function call and a test of an empty dict.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import numbers
import operator
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SPEC_VAR = "AESWEEP_FAILPOINTS"
DIR_VAR = "AESWEEP_FAILPOINT_DIR"
POLL_S = 0.01  # how often a held process looks for its go file

# Every point the code passes: where it is, and the numbers its context holds (the keys a
# condition may name). One home: docs/reliability.md lists these.
POINTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "autoencoder": (
        "AE pretraining, halfway through its steps (unless early stopping ended it before)",
        ("step",),
    ),
    "after-checkpoint": ("a trial just after its checkpoint went to Tune", ("episodes",)),
    "mid-episode": (
        "the DQN loop at an episode's end between two checkpoints, the other agents "
        "mid-episode (episodes: the slowest agent's; checkpoints: made by this process; "
        "resumed: 1 when it began from a checkpoint)",
        ("episodes", "checkpoints", "resumed"),
    ),
    "evaluation": (
        "the greedy evaluation, at each of its episodes' ends (episodes: the fewest done)",
        ("episodes",),
    ),
    "driver-between-saves": (
        "the driver in Tune's save, after its trials' state and before the searcher's went "
        "to the staging folder (neither uploaded yet; completed: trials told to Optuna)",
        ("completed",),
    ),
    "race-run-kept": (
        "the driver just after a finished run of a race round was kept (round: 1-based; "
        "kept: that round's runs kept so far)",
        ("round", "kept"),
    ),
    "race-between-rounds": (
        "the driver after a race round was written, before the next begins (round: the "
        "rounds done)",
        ("round",),
    ),
    "store-upload": (
        "an upload to the store (s3://), before the object is written (path: its URL)",
        (),
    ),
}

_COMPARE: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge,
    "<=": operator.le,
    ">": operator.gt,
    "<": operator.lt,
    "=": operator.eq,
}


class FailpointError(ValueError):
    """AESWEEP_FAILPOINTS or AESWEEP_FAILPOINT_DIR does not say something usable."""


@dataclass(frozen=True)
class Condition:
    key: str
    op: str
    value: float

    def holds(self, context: dict[str, Any]) -> bool:
        found = context.get(self.key)
        return isinstance(found, numbers.Real) and _COMPARE[self.op](float(found), self.value)


@dataclass(frozen=True)
class Point:
    name: str
    action: str
    conditions: tuple[Condition, ...] = ()


@dataclass(frozen=True)
class Hold:
    """A process held at a point, as the test side sees it."""

    point: str
    pid: int
    n: int
    at: float
    context: dict[str, Any]
    path: Path


def parse(spec: str) -> dict[str, Point]:
    """The points an ``AESWEEP_FAILPOINTS`` value switches on (``off`` ones left out)."""
    points: dict[str, Point] = {}
    for entry in (e.strip() for e in spec.split(";")):
        if not entry:
            continue
        name, sep, rest = entry.partition("=")
        name = name.strip()
        if not sep:
            raise FailpointError(f"{SPEC_VAR}: '{entry}' is not point=action")
        if name not in POINTS:
            raise FailpointError(
                f"{SPEC_VAR}: no failpoint '{name}' (there are: {', '.join(POINTS)})"
            )
        action, _, conds = rest.partition("@")
        action = action.strip()
        if action not in ("pause", "off"):
            raise FailpointError(f"{SPEC_VAR}: {name}: action '{action}' is not pause or off")
        conditions = tuple(_condition(name, c) for c in conds.split(",") if c.strip())
        keys = POINTS[name][1]
        for c in conditions:
            if c.key not in keys:
                known = f"its numbers are {', '.join(keys)}" if keys else "it has no numbers"
                raise FailpointError(f"{SPEC_VAR}: {name}: no number '{c.key}' ({known})")
        if action == "pause":
            points[name] = Point(name, action, conditions)
        else:
            points.pop(name, None)
    return points


def _condition(point: str, text: str) -> Condition:
    for op in (">=", "<=", ">", "<", "="):  # two-character operators first
        key, sep, value = text.partition(op)
        if sep and key.strip().isidentifier():
            try:
                return Condition(key.strip(), op, float(value))
            except ValueError:
                break
    raise FailpointError(f"{SPEC_VAR}: {point}: '{text.strip()}' is not key>=number (or = < >)")


_points: dict[str, Point] | None = None
_folder: Path | None = None
_hits = itertools.count(1)


def configure(spec: str | None, folder: str | os.PathLike[str] | None) -> None:
    """Switch points on in this process (``spec`` None: from the environment)."""
    global _points, _folder
    if spec is None:
        spec = os.environ.get(SPEC_VAR, "")
        folder = os.environ.get(DIR_VAR) or None
    points = parse(spec)
    if points and not folder:
        raise FailpointError(f"{SPEC_VAR} is set: {DIR_VAR} must name a folder for its files")
    _points, _folder = points, Path(folder).absolute() if folder else None


def check_environment() -> None:
    """Raise FailpointError if the environment's failpoints cannot be used (the CLI calls
    it first, so a mistyped point is one line, not a hold that never comes)."""
    configure(None, None)


def environment() -> dict[str, str]:
    """The variables that switch this run's points on, for its Ray workers (the folder
    made absolute: a worker runs in another working folder)."""
    found = {k: os.environ[k] for k in (SPEC_VAR, DIR_VAR) if os.environ.get(k)}
    if DIR_VAR in found:
        found[DIR_VAR] = str(Path(found[DIR_VAR]).absolute())
    return found


def armed(name: str) -> bool:
    """Whether point ``name`` is on in this process (for a context costly to compute)."""
    if _points is None:
        configure(None, None)
    return bool(_points) and name in _points  # type: ignore[operator]


def hit(name: str, **context: Any) -> None:
    """The code passes point ``name``: hold here if a test switched it on."""
    if _points is None:
        configure(None, None)
    assert _points is not None
    if not _points:
        return
    point = _points.get(name)
    if point is None or not all(c.holds(context) for c in point.conditions):
        return
    assert _folder is not None
    if (_folder / f"{name}.off").exists():
        return
    n = next(_hits)  # atomic under the GIL: the driver's threads hold at points too
    pid = os.getpid()
    stem = f"{name}.{pid}.{n}"  # a new name for every hold of this process
    record = {
        "point": name,
        "pid": pid,
        "started": _start_time(pid),  # with the pid, the process (pids are reused)
        "n": n,
        "at": time.time(),
        "context": context,
    }
    _folder.mkdir(parents=True, exist_ok=True)
    go, held_file = _folder / f"{stem}.go", _folder / f"{stem}.held"
    go.unlink(missing_ok=True)  # left by an earlier process with this pid: not ours
    partial = _folder / f"{stem}.partial"
    partial.write_text(json.dumps(record, default=float))
    os.replace(partial, held_file)  # whole or not at all
    while not go.exists():
        time.sleep(POLL_S)
    # The held file first: once it is gone, no reader takes this process for held.
    for path in (held_file, go):
        with contextlib.suppress(OSError):
            path.unlink()


# ---------------------------------------------------------------------------
# The test side


def held(folder: Path, name: str | None = None) -> list[Hold]:
    """The processes held now (at ``name``, or at any point), oldest first. One already
    released (its go file there, the process not yet gone on) is not held, nor one
    killed while it was (its file stays), nor another process that reuses its pid."""
    out = []
    for path in folder.glob(f"{name or '*'}.*.held"):
        if _go(path).exists():
            continue
        with contextlib.suppress(OSError, ValueError, KeyError):
            r = json.loads(path.read_text())
            if alive(r["pid"]) and _start_time(r["pid"]) == r["started"]:
                out.append(Hold(r["point"], r["pid"], r["n"], r["at"], r["context"], path))
    return sorted(out, key=lambda h: h.at)


def _start_time(pid: int) -> int | None:
    """When ``pid`` started, in clock ticks since boot (/proc/PID/stat field 22)."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def alive(pid: int) -> bool:
    """Running, and not a zombie its parent has yet to reap (Linux's /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def release(hold: Hold) -> None:
    """Let a held process go on."""
    _go(hold.path).touch()


def _go(held_file: Path) -> Path:
    return held_file.with_name(held_file.name.removesuffix(".held") + ".go")


def switch_off(folder: Path, name: str) -> None:
    """No process that reaches ``name`` from now on holds there (those held stay held,
    and one that was just past the check may still hold: release what is held after)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.off").touch()


def wait_held(
    folder: Path,
    name: str,
    running: Callable[[], bool],
    want: Callable[[Hold], bool] = lambda hold: True,
    timeout_s: float = 900,
) -> Hold:
    """The first process held at ``name`` that ``want`` accepts; those held there that
    it rejects are released. Raises AssertionError if ``running()`` turns false first (the run ended
    without reaching the point) or after ``timeout_s``, a bound on a hang, not a tuning.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        for hold in held(folder, name):
            if want(hold):
                return hold
            release(hold)
        if not running():
            raise AssertionError(f"the run ended before a process held at {name}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no process held at {name} in {timeout_s:.0f} s")
        time.sleep(POLL_S)
