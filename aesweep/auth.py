"""Ray's token authentication, as a client sees it (no Ray import).

Ray 2.60 reads the authentication mode once, when it is imported, from ``RAY_AUTH_MODE``:

- a local ``ray.init()`` turns token mode on by itself and writes a new token to
  ``~/.ray/auth_token`` if there is none;
- a client joining a cluster at an explicit address sends a token only in token mode,
  and in token mode it refuses to start without one.

A token-mode client joins a cluster without authentication just as well, so the safe
choice for ``--address`` is: token mode exactly when a token is available here.
"""

from __future__ import annotations

import os
from pathlib import Path

MODE_VAR = "RAY_AUTH_MODE"
TOKEN_VAR = "RAY_AUTH_TOKEN"
TOKEN_PATH_VAR = "RAY_AUTH_TOKEN_PATH"


def default_token_path() -> Path:
    """Where Ray keeps this user's token (``~/.ray/auth_token``)."""
    return Path.home() / ".ray" / "auth_token"


def token_source() -> str | None:
    """Where Ray would read a token from here, in its own order; None when nowhere."""
    if os.environ.get(TOKEN_VAR, "").strip():
        return f"the {TOKEN_VAR} variable"
    path_var = os.environ.get(TOKEN_PATH_VAR)
    if path_var:
        return path_var
    default = default_token_path()
    if default.is_file() and default.read_text().strip():
        return str(default)
    return None


def prepare_client(joining: bool) -> str | None:
    """Set the mode before Ray is imported; return where the token is (None: no token).

    Joining a cluster, token mode is turned on only when a token is available here: with
    none, a cluster without authentication still works, and one with it is refused with
    :func:`missing_token_message`. A user's explicit ``RAY_AUTH_MODE`` is kept.
    """
    source = token_source()
    if joining and source is not None:
        os.environ.setdefault(MODE_VAR, "token")
    return source


def missing_token_message(address: str) -> str:
    return (
        f"the Ray cluster at {address} requires token authentication and no token was "
        f"found here: get it with `ray get-auth-token` on the head node, then set "
        f"{TOKEN_VAR}=<token> or write it to {default_token_path()}"
    )


def refused_token_message(address: str, source: str) -> str:
    return (
        f"the Ray cluster at {address} refused the token from {source}: get the cluster's "
        f"token with `ray get-auth-token` on the head node"
    )
