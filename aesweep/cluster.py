"""Connecting to Ray: a local instance or a cluster, with its token, and the dashboard.

One of the sweep modules that import Ray (with ``sweep.py``, ``search.py`` and
``trainable.py``); the token itself is ``auth.py``'s.
"""

from __future__ import annotations

import os
import sys
from typing import Any

import ray

from aesweep import auth, blas_core, failpoints
from aesweep.results import SweepError


def connect(address: str | None, dashboard_host: str = "127.0.0.1") -> dict[str, Any]:
    """Start a local Ray instance (dashboard on ``dashboard_host``) or join ``address``.

    Call :func:`aesweep.auth.prepare_client` before Ray is imported. Returns the
    dashboard URL and where the token is (None: the connection uses no token).
    """
    if ray.is_initialized():
        return {"dashboard_url": None, "token": auth.token_source()}
    # A fault test's failpoints (aesweep.failpoints) reach the run's workers with it. Each
    # worker pins NumPy's BLAS core by its own CPU as it starts (a cluster's nodes did not
    # inherit this process's environment; a local instance's did, and keep it), and a
    # BLAS setting the user made here goes with the run.
    env_vars = {**failpoints.environment(), **blas_core.USER_SETTINGS}
    runtime_env: dict[str, Any] = {"worker_process_setup_hook": blas_core.WORKER_SETUP}
    if env_vars:
        runtime_env["env_vars"] = env_vars
    extra: dict[str, Any] = {"runtime_env": runtime_env}
    if address:
        info = _join(address, extra)
    else:
        info = ray.init(
            include_dashboard=True, dashboard_host=dashboard_host, log_to_driver=False, **extra
        )
    url = info.dashboard_url
    token = auth.token_source() if os.environ.get(auth.MODE_VAR) == "token" else None
    return {"dashboard_url": f"http://{url}" if url else None, "token": token}


def _join(address: str, extra: dict[str, Any]) -> Any:
    """``ray.init(address)`` with Ray's retry chatter held back; auth failures in one line.

    A client without the cluster's token retries for about 20 s, printing a warning a
    second from C++ straight to file descriptor 2, then raises a chain of exceptions.
    """
    import tempfile

    source = auth.token_source() if os.environ.get(auth.MODE_VAR) == "token" else None
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            info = ray.init(address=address, log_to_driver=False, **extra)
            error: BaseException | None = None
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError or its own
            error = exc
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        chatter = held.read().decode(errors="replace")
    if error is None:
        sys.stderr.write(chatter)
        return info
    chain: list[str] = []
    cause: BaseException | None = error
    while cause is not None:
        chain.append(f"{type(cause).__name__}: {cause}")
        cause = cause.__cause__ or cause.__context__
    text = " ".join(chain) + chatter
    if "InvalidAuthToken" in text or "AuthenticationError" in text:
        if source is None:
            raise SweepError(auth.missing_token_message(address)) from None
        raise SweepError(auth.refused_token_message(address, source)) from None
    first = str(error).splitlines()[0] if str(error) else type(error).__name__
    raise SweepError(f"could not join the Ray cluster at {address}: {first}") from None


def dashboard_help(url: str | None, token: str | None) -> str:
    if not url:
        return "Ray dashboard: not available on this cluster connection"
    if token is None:
        return f"Ray dashboard: {url} (this connection uses no token)"
    return (
        f"Ray dashboard: {url} (token authentication; the token is in {token}: a browser "
        "asks for it once, API clients send 'Authorization: Bearer <token>'; a local "
        "dashboard lives only as long as this run)"
    )
