"""Tune's own state files in an experiment folder, kept whole through a driver's kill.

Tune's driver writes its state (``experiment_state-*.json``, ``searcher-state-*.pkl``,
``search_gen_state-*.json``) in a staging folder under /tmp/ray, then a background
thread copies them over the experiment folder's, in place, with no rename. A driver
killed during that copy leaves a file cut short, and Tune cannot restore from it: on
CI (2026-12-21) a driver SIGKILLed while a trial was held left an empty
``experiment_state`` file, and ``aesweep resume`` failed with a JSONDecodeError.

So the driver keeps Tune's last save as one file, written atomically (:func:`keep`, on
the driver's thread, after each of Tune's saves), and before Tune restores an experiment,
:func:`mend` puts that save back when the folder's state files are not it: cut short, or
whole files of two saves (the copy runs on several threads). The copy holds all of one
save, so a mended folder is one consistent save, as if the kill had come before the
copy began. An object store needs none of this: an upload there appears whole or not at
all.
"""

from __future__ import annotations

import io
import json
import pickle
import pickletools
import time
import zipfile
from pathlib import Path
from typing import Any

from aesweep.jsonio import read_json_settled, write_bytes_atomic
from aesweep.store import AnyPath

SNAPSHOT_FILE = ".aesweep-tune-state.zip"  # in the experiment folder (Tune ignores it)
TUNER_FILE = "tuner.pkl"  # written once, straight to the folder, when an experiment starts
EXPERIMENT_STATE = "experiment_state-*.json"
# A copy cut mid-way is written within seconds of the save the driver kept just before
# it; whole files newer than the kept save by more than this are a later save's.
STALE_AFTER_S = 60.0
PICKLE_PROTO = pickle.PROTO  # the first byte of every pickle of protocol 2 or later


class TuneStateError(RuntimeError):
    """Tune's saved state is cut short and no whole copy is kept (a short reason)."""


def is_whole(data: bytes) -> bool:
    """Whether a Tune state file's bytes are a whole file: a pickle that runs to its STOP
    (read op by op, nothing executed), else JSON that parses. By content, not name:
    Tune's ``search_gen_state-*.json`` is a pickle."""
    try:
        if data[:1] == PICKLE_PROTO:
            for _ in pickletools.genops(data):
                pass
        else:
            json.loads(data)
    except (ValueError, EOFError, UnicodeDecodeError):
        return False
    return True


def _state_files(folder: Path) -> list[Path]:
    """Tune's state files at the top of ``folder``: every ``.json`` and ``.pkl`` there,
    Tune's own rule for what it restores (``sync_down_experiment_state``)."""
    return sorted(
        p
        for p in folder.iterdir()
        if p.suffix in (".json", ".pkl") and not p.name.startswith(".") and p.is_file()
    )


def keep(staging: Path, folder: AnyPath, last: Any = None) -> Any:
    """Keep Tune's last save (its staging folder's state files, and ``tuner.pkl``) as one
    file in ``folder``, when it changed since ``last`` (what the previous call returned).

    Called on the driver's thread, the one Tune saves on, so the staging folder is never
    seen half-written; its copy to ``folder`` is what a kill can cut.
    """
    if not isinstance(folder, Path) or not staging.is_dir() or not folder.is_dir():
        return last
    files = _state_files(staging)
    if TUNER_FILE not in {p.name for p in files} and (folder / TUNER_FILE).exists():
        files.append(folder / TUNER_FILE)  # (a new experiment's, written straight there)
    stats = [(p.name, p.stat()) for p in files]
    signature = tuple((name, st.st_size, st.st_mtime_ns) for name, st in stats)
    if not files or signature == last:
        return last
    contents = {p.name: p.read_bytes() for p in files}
    if not is_whole(contents.get(TUNER_FILE, b"{}")):
        return last  # (tuner.pkl being written: the next call keeps it)
    raw = io.BytesIO()
    with zipfile.ZipFile(raw, "w") as snapshot:
        for name, data in contents.items():
            snapshot.writestr(name, data)
        snapshot.writestr(_KEPT_AT, repr(time.time()))
        snapshot.writestr(_STAGING, str(staging))
    write_bytes_atomic(folder / SNAPSHOT_FILE, raw.getvalue())
    return signature


_KEPT_AT, _STAGING = ".kept_at", ".staging"  # the snapshot's own entries


def _snapshot(folder: Path) -> dict[str, bytes]:
    try:
        with zipfile.ZipFile(folder / SNAPSHOT_FILE) as snapshot:
            return {name: snapshot.read(name) for name in snapshot.namelist()}
    except (FileNotFoundError, zipfile.BadZipFile):  # (none, or a machine lost mid-write)
        return {}


def mend(folder: AnyPath) -> list[str]:
    """Put Tune's last whole save back where a kill during its copy left the folder's
    state files other than that save: cut short, or whole files of two saves (the copy
    runs on several threads). The lines say what was mended; none in the usual case.

    Raises:
        TuneStateError: a file is cut short and no whole save was kept.
    """
    if not isinstance(folder, Path) or not folder.is_dir():
        return []
    for tmp in folder.glob(f".{SNAPSHOT_FILE}.*.tmp"):  # a keeper killed as it wrote
        tmp.unlink()
    files = {p.name: p.read_bytes() for p in _state_files(folder)}
    cut = sorted(name for name, data in files.items() if not is_whole(data))
    kept = _snapshot(folder)
    kept_at = float(kept.pop(_KEPT_AT, b"0"))
    staged = kept.pop(_STAGING, b"").decode()
    if not kept:
        if not cut:
            return []
        if cut == [TUNER_FILE] and not list(folder.glob(EXPERIMENT_STATE)):
            # Killed as the experiment began, before Tune saved anything: begin again.
            (folder / TUNER_FILE).unlink()
            return [f"{folder}: {TUNER_FILE} was cut short as the experiment began; begun again"]
        raise TuneStateError(
            f"{folder}: Tune's saved state is cut short ({', '.join(cut)}) and no whole copy "
            "was kept"
        )
    if files == kept:
        return []
    newest = max((folder / n).stat().st_mtime for n in files) if files else 0.0
    if not cut and newest > kept_at + STALE_AFTER_S:
        # Whole files written well after the last kept save: that copy was not cut
        # mid-way, the keeper stopped keeping (a full disk, say). Rolling back to it
        # would throw away saves that are whole; Tune restores the folder's own.
        return [f"{folder}: its kept save is older than Tune's whole saved state; not used"]
    differ = sorted(n for n in files.keys() | kept.keys() if files.get(n) != kept.get(n))
    for name in files.keys() - kept.keys():  # a newer save's own file, never kept: unsaved
        (folder / name).unlink()
        # Tune restores from its staging folder, which a resume on the same cluster
        # shares with the dead driver: the file must not come back from there.
        if staged:
            (Path(staged) / name).unlink(missing_ok=True)
    for name, data in kept.items():
        write_bytes_atomic(folder / name, data)
    how = f"cut short: {', '.join(cut)}" if cut else f"other than it: {', '.join(differ)}"
    return [
        f"{folder}: after a kill, Tune's saved state is not its last whole save ({how}); "
        f"resuming from that save, kept {time.time() - kept_at:.0f} s ago"
    ]


def experiment_state(folder: AnyPath) -> dict[str, Any] | None:
    """Tune's newest saved experiment state in ``folder`` (its trials and their status),
    read again while Tune rewrites it; the last whole save when a kill cut it; else None."""
    candidates: list[AnyPath] = sorted(folder.glob(EXPERIMENT_STATE), key=str)
    if not candidates:
        return None
    data = read_json_settled(candidates[-1])
    if data is None and isinstance(folder, Path):
        kept = _snapshot(folder).get(candidates[-1].name)  # (a kill cut it for good)
        data = json.loads(kept) if kept is not None else None
    return data if isinstance(data, dict) else None
