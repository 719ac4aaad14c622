"""Writing results: JSON without NaN, and files that are never seen half-written."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from aesweep.store import AnyPath, StorePath


def json_safe(value: Any) -> Any:
    """NaN and infinities become null: JSON has no spelling for them."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def write_text_atomic(path: AnyPath, text: str) -> None:
    """Write via a temporary file and rename, so a reader never sees half a file.

    In an object store, one upload of the whole text: the object appears whole or not.
    """
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: AnyPath, data: bytes) -> None:
    """:func:`write_text_atomic` for bytes."""
    if isinstance(path, StorePath):
        path.write_bytes(data)
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:  # (its message would name the temporary file, not the user's)
        raise OSError(err.errno, err.strerror, str(path)) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; results are not
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        # A full disk reports no file name; say which file could not be written.
        raise OSError(err.errno, err.strerror, str(path)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: AnyPath, data: Any) -> None:
    write_text_atomic(path, json.dumps(json_safe(data), indent=1) + "\n")


def write_yaml_atomic(path: AnyPath, data: Any, header: str = "") -> None:
    import yaml

    write_text_atomic(path, header + yaml.safe_dump(data, sort_keys=False))


# Tune's driver copies its trial files (params.json among them) over the experiment
# folder's again and again while a sweep runs, with no rename: a reader can catch one
# half-copied. The copy takes milliseconds, so a reader tries again a few times.
_SETTLE_TRIES = 20
_SETTLE_WAIT_S = 0.05


def read_json_settled(path: AnyPath) -> Any:
    """``path``'s JSON, read again while it is being rewritten in place (empty or cut
    short); None if it never parses or is gone. For files another process rewrites
    without an atomic rename; aesweep's own files are written atomically."""
    import time

    for attempt in range(_SETTLE_TRIES):
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except ValueError:
            if attempt + 1 < _SETTLE_TRIES:
                time.sleep(_SETTLE_WAIT_S)
    return None
