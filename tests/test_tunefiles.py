"""Tune's state kept whole through a kill: what a cut copy looks like, and its mending."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest

from aesweep import tunefiles
from aesweep.results import trial_states

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free

STATE = "experiment_state-2026-12-21_06-00-00.json"
SEARCHER = "searcher-state-2026-12-21_06-00-00.pkl"
GENERATOR = "search_gen_state-2026-12-21_06-00-00.json"  # a pickle, whatever its name


def _save(staging: Path, trials: int) -> dict[str, bytes]:
    """One save as Tune writes it in its staging folder."""
    entries = [[json.dumps({"trial_id": f"t{i}", "status": "RUN"}), "{}"] for i in range(trials)]
    files = {
        STATE: json.dumps({"trial_data": entries}).encode(),
        SEARCHER: pickle.dumps({"suggested": list(range(trials)), "pad": "x" * 500}),
        GENERATOR: pickle.dumps({"counter": trials}),
    }
    staging.mkdir(exist_ok=True)
    for name, data in files.items():
        (staging / name).write_bytes(data)
    return files


def _copy(files: dict[str, bytes], folder: Path) -> None:
    folder.mkdir(exist_ok=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)


def test_no_cut_copy_is_taken_for_whole() -> None:
    whole = {
        "a.json": json.dumps({"trial_data": [[1, 2], {"x": "y" * 40}]}).encode(),
        "b.pkl": pickle.dumps({"n": list(range(50)), "s": "z" * 100}, protocol=5),
    }
    for data in whole.values():
        assert tunefiles.is_whole(data)
        assert not any(tunefiles.is_whole(data[:cut]) for cut in range(len(data)))


def test_a_cut_state_is_mended_from_the_last_whole_save(tmp_path: Path) -> None:
    staging, folder = tmp_path / "staging", tmp_path / "scenario-0"
    first = _save(staging, trials=2)
    _copy(first, folder)
    (folder / tunefiles.TUNER_FILE).write_bytes(pickle.dumps({"tuner": 1}))
    kept = tunefiles.keep(staging, folder)
    assert tunefiles.keep(staging, folder, kept) == kept  # unchanged: not kept again
    assert tunefiles.mend(folder) == []  # the folder is the kept save: nothing touched
    second = _save(staging, trials=3)
    kept = tunefiles.keep(staging, folder, kept)
    _copy(second, folder)
    (folder / STATE).write_bytes(b"")  # the copy of the second save killed half-way
    (line,) = tunefiles.mend(folder)
    assert f"cut short: {STATE}" in line and "last whole save" in line
    assert {n: (folder / n).read_bytes() for n in second} == second
    assert (folder / tunefiles.TUNER_FILE).read_bytes() == pickle.dumps({"tuner": 1})
    assert set(trial_states(folder)) == {"t0", "t1", "t2"}
    assert tunefiles.mend(folder) == []


def test_whole_files_of_two_saves_are_mended_to_one(tmp_path: Path) -> None:
    staging, folder = tmp_path / "staging", tmp_path / "scenario-0"
    first = _save(staging, trials=2)
    _copy(first, folder)
    second = _save(staging, trials=3)
    tunefiles.keep(staging, folder)
    (folder / STATE).write_bytes(second[STATE])  # the copy's threads: one file done
    (line,) = tunefiles.mend(folder)
    assert "other than it" in line and SEARCHER in line and STATE not in line
    assert {n: (folder / n).read_bytes() for n in second} == second


def test_a_newer_sessions_cut_first_copy_is_dropped_for_the_kept_save(tmp_path: Path) -> None:
    staging, folder = tmp_path / "staging", tmp_path / "scenario-0"
    _copy(_save(staging, trials=2), folder)
    tunefiles.keep(staging, folder)
    newer = "experiment_state-2026-12-21_07-00-00.json"  # a resume's first save
    (staging / newer).write_bytes(b'{"trial_data": []}')  # (its staging, shared)
    (folder / newer).write_bytes(b'{"trial_data": [["{')
    assert len(tunefiles.mend(folder)) == 1
    assert not (folder / newer).exists() and len(trial_states(folder)) == 2
    assert not (staging / newer).exists()  # Tune would restore it from there


def test_a_cut_state_with_no_whole_copy_is_one_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "scenario-0"
    folder.mkdir()
    (folder / STATE).write_bytes(b'{"trial_data": [')
    with pytest.raises(tunefiles.TuneStateError, match=f"cut short \\({STATE}\\)"):
        tunefiles.mend(folder)
    assert (folder / STATE).read_bytes() == b'{"trial_data": ['  # left as it was


def test_a_cut_tuner_file_before_any_save_begins_again(tmp_path: Path) -> None:
    folder = tmp_path / "scenario-0"
    folder.mkdir()
    (folder / tunefiles.TUNER_FILE).write_bytes(pickle.dumps({"tuner": 1})[:7])
    assert len(tunefiles.mend(folder)) == 1
    assert not (folder / tunefiles.TUNER_FILE).exists()


def test_a_half_written_tuner_file_is_never_kept(tmp_path: Path) -> None:
    staging, folder = tmp_path / "staging", tmp_path / "scenario-0"
    _copy(_save(staging, trials=1), folder)
    (folder / tunefiles.TUNER_FILE).write_bytes(pickle.dumps({"tuner": 1})[:5])
    assert tunefiles.keep(staging, folder) is None
    assert not (folder / tunefiles.SNAPSHOT_FILE).exists()


def test_a_lost_snapshot_is_no_snapshot(tmp_path: Path) -> None:
    folder = tmp_path / "scenario-0"
    _copy({STATE: b'{"trial_data": []}'}, folder)
    (folder / tunefiles.SNAPSHOT_FILE).write_bytes(b"PK\x03\x04 cut")  # a machine lost
    assert tunefiles.mend(folder) == []


def test_a_stale_kept_save_never_rolls_back_whole_newer_files(tmp_path: Path) -> None:
    """The keeper stopped keeping (a warning, a full disk) while Tune went on saving: the
    folder's whole, newer save is Tune's to restore, not rolled back to the kept one."""
    import os

    staging, folder = tmp_path / "staging", tmp_path / "scenario-0"
    _copy(_save(staging, trials=2), folder)
    tunefiles.keep(staging, folder)
    later = _save(staging, trials=5)
    _copy(later, folder)
    when = tunefiles.time.time() + 2 * tunefiles.STALE_AFTER_S
    for name in later:
        os.utime(folder / name, (when, when))
    (line,) = tunefiles.mend(folder)
    assert "older than Tune's whole saved state" in line
    assert {n: (folder / n).read_bytes() for n in later} == later
    (folder / STATE).write_bytes(b"")  # but a cut file is still mended from it
    assert "cut short" in tunefiles.mend(folder)[0]
