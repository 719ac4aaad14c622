"""The failpoints themselves: parsed, held, released, killed, switched off. (Their cost
when off is measured by benchmarks/failpoint_cost.sh, not here.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from aesweep import failpoints
from aesweep.failpoints import FailpointError

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def test_a_spec_switches_named_points_on_with_their_conditions() -> None:
    points = failpoints.parse("autoencoder=pause; mid-episode=pause@checkpoints>=1,episodes<9")
    assert set(points) == {"autoencoder", "mid-episode"}
    conditions = points["mid-episode"].conditions
    assert conditions[0].holds({"checkpoints": 1, "episodes": 3})
    assert not conditions[0].holds({"checkpoints": 0})
    assert not conditions[0].holds({})  # a missing number does not hold
    assert not conditions[1].holds({"episodes": 9})
    # off takes a point out again; an empty spec switches nothing on
    assert failpoints.parse("evaluation=pause;evaluation=off") == {}
    assert failpoints.parse("") == {}


@pytest.mark.parametrize(
    "spec, words",
    [
        ("mid-episod=pause", "no failpoint 'mid-episod' (there are: autoencoder"),
        ("evaluation", "'evaluation' is not point=action"),
        ("evaluation=crash", "action 'crash' is not pause or off"),
        ("evaluation=pause@episodes~3", "'episodes~3' is not key>=number"),
        ("evaluation=pause@episodes>=x", "'episodes>=x' is not key>=number"),
        ("evaluation=pause@x=>1", "'x=>1' is not key>=number"),
        (
            "mid-episode=pause@checkpoint>=1",
            "no number 'checkpoint' (its numbers are episodes, checkpoints, resumed)",
        ),
        ("store-upload=pause@path=1", "no number 'path' (it has no numbers)"),
    ],
)
def test_a_bad_spec_is_refused_in_words(spec: str, words: str) -> None:
    with pytest.raises(FailpointError, match="AESWEEP_FAILPOINTS") as err:
        failpoints.parse(spec)
    assert words in str(err.value)


def test_points_on_without_a_folder_are_refused() -> None:
    with pytest.raises(FailpointError, match="AESWEEP_FAILPOINT_DIR must name a folder"):
        failpoints.configure("evaluation=pause", None)


def test_the_cli_refuses_a_mistyped_point_in_one_line(tmp_path: Path) -> None:
    env = {**os.environ, failpoints.SPEC_VAR: "evaluaton=pause", failpoints.DIR_VAR: "x"}
    out = subprocess.run(
        [sys.executable, "-m", "aesweep.cli", "validate", "nothing.yaml"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "no failpoint 'evaluaton'" in out.stderr


HOLDER = textwrap.dedent(
    """
    import sys
    from aesweep import failpoints
    for i in range(3):
        failpoints.hit("mid-episode", episodes=i, checkpoints=i)
        print(f"passed {i}", flush=True)
    """
)


def _holder(folder: Path, spec: str) -> subprocess.Popen[str]:
    env = {**os.environ, failpoints.SPEC_VAR: spec, failpoints.DIR_VAR: str(folder)}
    return subprocess.Popen(
        [sys.executable, "-c", HOLDER], env=env, stdout=subprocess.PIPE, text=True
    )


def test_a_process_holds_where_its_conditions_hold_until_released(tmp_path: Path) -> None:
    proc = _holder(tmp_path, "mid-episode=pause@checkpoints>=1")
    alive = lambda: proc.poll() is None  # noqa: E731
    hold = failpoints.wait_held(tmp_path, "mid-episode", alive)
    assert (hold.pid, hold.context) == (proc.pid, {"episodes": 1, "checkpoints": 1})
    # Held: it has passed point 0 (its condition did not hold) and no further.
    assert proc.stdout is not None and proc.stdout.readline() == "passed 0\n"
    assert proc.poll() is None and failpoints.held(tmp_path) == [hold]
    # A record of another process with this pid (pids are reused) is not this hold: the
    # record names the process by its start time too.
    record = json.loads(hold.path.read_text())
    hold.path.write_text(json.dumps({**record, "started": record["started"] - 1}))
    assert failpoints.held(tmp_path) == []
    hold.path.write_text(json.dumps(record))
    assert failpoints.held(tmp_path) == [hold]
    failpoints.release(hold)
    assert failpoints.held(tmp_path, "mid-episode") == []  # released: no longer held
    second = failpoints.wait_held(tmp_path, "mid-episode", alive)
    assert second.context["episodes"] == 2 and second.n == hold.n + 1
    failpoints.switch_off(tmp_path, "mid-episode")  # those held stay held ...
    assert proc.poll() is None
    failpoints.release(second)  # ... until let go
    assert proc.wait(timeout=60) == 0
    assert proc.stdout.read() == "passed 1\npassed 2\n"
    assert failpoints.held(tmp_path) == []  # it cleared its files


def test_a_held_process_is_killed_there(tmp_path: Path) -> None:
    proc = _holder(tmp_path, "mid-episode=pause")
    hold = failpoints.wait_held(tmp_path, "mid-episode", lambda: proc.poll() is None)
    os.kill(hold.pid, signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert proc.stdout is not None and proc.stdout.read() == ""  # it never passed point 0
    assert failpoints.held(tmp_path) == []  # its file stays, but it holds no more


def test_a_point_switched_off_is_passed(tmp_path: Path) -> None:
    failpoints.switch_off(tmp_path, "mid-episode")
    proc = _holder(tmp_path, "mid-episode=pause")
    assert proc.wait(timeout=60) == 0
    assert not list(tmp_path.glob("*.held"))


def test_waiting_for_a_point_the_run_never_reaches_says_so(tmp_path: Path) -> None:
    proc = _holder(tmp_path, "autoencoder=pause")  # the holder passes only mid-episode
    with pytest.raises(AssertionError, match="ended before a process held at autoencoder"):
        failpoints.wait_held(tmp_path, "autoencoder", lambda: proc.poll() is None)
