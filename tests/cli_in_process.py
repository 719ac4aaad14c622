"""``aesweep ARGS`` run by ``main`` in the test's own process.

For commands that end before any work is done (refusals, status): the same parser,
handlers and exit codes as the installed command, without an interpreter's start (about
1.5 s each, beside torch's and Ray's imports). Commands that train or start Ray run as
real subprocesses.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
from pathlib import Path


def run_main(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``aesweep ARGS`` in ``cwd``, as a completed process (exit code, stdout, stderr)."""
    from aesweep.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as stop:  # (the CLI's one-line refusals exit)
            code = stop.code if isinstance(stop.code, int) else 1
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())
