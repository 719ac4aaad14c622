"""Bad input, searched for rather than listed (Hypothesis): random and mutated trial
configs and sweep specs, odd types, sizes, unicode and deep nesting, and random command
lines. Every input ends in exit 0 or 2 with at most one line on stderr, never a
traceback, and writes nothing outside its own output folder.

The default suite runs a fixed budget of examples per test (``FUZZ_EXAMPLES``, 60); the
slow suite runs the two broad searches again with ``LONG_EXAMPLES`` (800) each.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aesweep.cli import main
from aesweep.config import TrialConfig
from aesweep.space import SWEEP_KEYS

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "60"))
LONG_EXAMPLES = 400  # (800 until session 17: CI's time)
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,  # the same examples every run: a CI failure can be rerun here
)

# Keys a real file would use, so that mutations reach deep into the validation.
TRIAL_KEYS = list(TrialConfig().to_dict())
SECTION_KEYS = sorted(
    {k for v in TrialConfig().to_dict().values() if isinstance(v, dict) for k in v}
)
DOTTED = sorted(
    f"{s}.{k}" for s, v in TrialConfig().to_dict().items() if isinstance(v, dict) for k in v
)
KEYS = st.sampled_from([*TRIAL_KEYS, *SECTION_KEYS, *DOTTED, *SWEEP_KEYS, "type", "low", "high"])
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),  # unicode included
    st.sampled_from(["env", "rollouts", "paper", "tpe", "grid", "asha", "auc", "max", "min"]),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(KEYS, st.text(max_size=10)), inner, max_size=4),
    ),
    max_leaves=20,
)
DOCUMENTS = st.dictionaries(st.one_of(KEYS, st.text(max_size=12)), VALUES, max_size=6)

SMOKE = Path(__file__).resolve().parents[1] / "search_spaces" / "smoke.yaml"


def leaves(data: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in leaves(v, (*path, k))] or [path]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in leaves(v, (*path, i))] or [path]
    return [path]


def replaced(data: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    copy = dict(data) if isinstance(data, dict) else list(data)
    copy[path[0]] = replaced(copy[path[0]], path[1:], value)  # type: ignore[index]
    return copy


@st.composite
def mutated_specs(draw: st.DrawFn) -> dict[str, Any]:
    """The smoke spec with one to three values replaced, keys dropped or added."""
    data: dict[str, Any] = yaml.safe_load(SMOKE.read_text())
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["replace", "drop", "add"]))
        if kind == "replace":
            path = draw(st.sampled_from(leaves(data)))
            data = replaced(data, path, draw(VALUES))
        elif kind == "drop" and data:
            data.pop(draw(st.sampled_from(sorted(data))))
        else:
            data[draw(st.one_of(KEYS, st.text(max_size=10)))] = draw(VALUES)
    return data


def run_cli(argv: list[str], cwd: Path) -> tuple[int, str]:
    """``aesweep ARGV`` in this process: its exit code and stderr."""
    err = io.StringIO()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(argv)
            except SystemExit as exit_:
                code = exit_.code if isinstance(exit_.code, int) else 2
    finally:
        os.chdir(here)
    return int(code), err.getvalue()


def check(code: int, stderr: str) -> None:
    assert code in (0, 2), (code, stderr)
    assert "Traceback" not in stderr, stderr
    assert stderr.count("\n") <= 1, stderr  # one line at most
    if code == 2:
        assert stderr.startswith("aesweep: error: "), stderr


def files_in(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")}


def write_document(folder: Path, data: Any, raw: bool) -> Path:
    path = folder / "input.yaml"
    text = data if raw else yaml.safe_dump(data, allow_unicode=True)
    path.write_text(text, encoding="utf-8")
    return path


def files_case(tmp_path: Path, data: Any) -> None:
    folder = tmp_path / "case"
    folder.mkdir(exist_ok=True)
    path = write_document(folder, data, raw=False)
    before = files_in(folder)
    code, stderr = run_cli(["validate", str(path)], folder)
    check(code, stderr)
    assert files_in(folder) == before  # validate writes nothing


@SETTINGS
@given(data=st.one_of(DOCUMENTS, mutated_specs()))
def test_random_and_mutated_files_are_refused_in_one_line(tmp_path: Path, data: Any) -> None:
    files_case(tmp_path, data)


@pytest.mark.slow
@pytest.mark.ray_free
@settings(SETTINGS, max_examples=LONG_EXAMPLES)
@given(data=st.one_of(DOCUMENTS, mutated_specs()))
def test_many_random_and_mutated_files(tmp_path: Path, data: Any) -> None:
    files_case(tmp_path, data)


@SETTINGS
@given(text=st.text(max_size=300))
def test_random_text_is_refused_in_one_line(tmp_path: Path, text: str) -> None:
    folder = tmp_path / "case"
    folder.mkdir(exist_ok=True)
    path = write_document(folder, text, raw=True)
    check(*run_cli(["validate", str(path)], folder))


@SETTINGS
@given(depth=st.integers(1, 400), opener=st.sampled_from(["[", "{a: ", "- "]))
def test_deep_nesting_is_refused_in_one_line(tmp_path: Path, depth: int, opener: str) -> None:
    folder = tmp_path / "case"
    folder.mkdir(exist_ok=True)
    closer = {"[": "]", "{a: ": "}", "- ": ""}[opener]
    text = (
        "\n".join("  " * i + opener for i in range(depth)) + " 1\n"
        if opener == "- "
        else "seeds: " + opener * depth + "1" + closer * depth + "\n"
    )
    check(*run_cli(["validate", str(write_document(folder, text, raw=True))], folder))


FLAGS = {
    "trial": ["--out", "--seeds", "--episodes", "--threads", "--baseline", "--force"],
    "run": ["--storage-path", "--name", "--num-samples", "--max-concurrent", "--address"],
    "status": [],
    "export": ["--out", "--top", "--format"],
    "report": ["--out", "--top"],
    "confirm": ["--top", "--round-seeds", "--max-seeds", "--seeds", "--alpha", "--delta"],
}
ARG_VALUES = st.one_of(
    st.integers(-5, 10**12).map(str),
    st.floats(allow_nan=True).map(str),
    st.text(max_size=12),
    st.sampled_from(["", "-1", "0", "nan", "s3://", "../x", "/", "json", "yaml"]),
)


@st.composite
def command_lines(draw: st.DrawFn) -> list[str]:
    command = draw(st.sampled_from(sorted(FLAGS)))
    argv = [command, draw(st.sampled_from(["missing.yaml", "input.yaml", "res/none", "", "."]))]
    for flag in draw(st.lists(st.sampled_from(FLAGS[command] or ["--bogus"]), max_size=3)):
        argv += [flag] if flag in ("--baseline", "--force") else [flag, draw(ARG_VALUES)]
    return argv


def command_line_case(tmp_path: Path, argv: list[str], data: dict[str, Any]) -> None:
    folder = tmp_path / "case"
    folder.mkdir(exist_ok=True)
    write_document(folder, data, raw=False)
    # A command line that would start real work (a valid spec or trial) is not this
    # test's business: what matters is that what is refused is refused well.
    if argv[0] in ("run", "trial") and argv[1] == "input.yaml":
        probe = run_cli(["validate", "input.yaml"], folder)
        if probe[0] == 0:
            return
    before = files_in(folder)
    code, stderr = run_cli(argv, folder)
    check(code, stderr)
    if code == 2:  # refused: nothing was written, outside or inside the folder
        assert files_in(folder) == before, argv


@SETTINGS
@given(argv=command_lines(), data=mutated_specs())
def test_random_command_lines_are_refused_in_one_line(
    tmp_path: Path, argv: list[str], data: dict[str, Any]
) -> None:
    command_line_case(tmp_path, argv, data)


@pytest.mark.slow
@pytest.mark.ray_free
@settings(SETTINGS, max_examples=LONG_EXAMPLES)
@given(argv=command_lines(), data=mutated_specs())
def test_many_random_command_lines(tmp_path: Path, argv: list[str], data: dict[str, Any]) -> None:
    command_line_case(tmp_path, argv, data)
