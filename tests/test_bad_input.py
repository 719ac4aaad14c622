"""Every bad input, through `validate`, `run` and `trial`: exit 2, one line, nothing done."""

from __future__ import annotations

import importlib
import inspect
import pickle
import pkgutil
import re
import sys
import time
from pathlib import Path

import pytest

import aesweep
from aesweep.cli import main
from aesweep.space import SWEEP_KEYS

REPO = Path(__file__).resolve().parents[1]
SPACE = "space: {ae.latent_dim: {type: int, low: 1, high: 4}}\n"
BOMB = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
    for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)

CASES = [
    ("missing file", None, "no such file"),
    ("directory", "DIR", "is a directory"),
    ("empty file", "", "the file is empty"),
    ("not YAML", "seeds: [1, 2\n", "not valid YAML"),
    ("top level not a mapping", "- 1\n- 2\n", "top level must be a mapping"),
    ("unknown key", "latnet: 3\n" + SPACE, "latnet: unknown key"),
    ("unknown nested key", "ae: {latnet_dim: 3}\n" + SPACE, "did you mean 'latent_dim'"),
    ("wrong type", "seeds: many\n" + SPACE, "seeds: must be an integer"),
    ("latent 0", "ae: {latent_dim: 0}\n" + SPACE, "ae.latent_dim: must be >= 1, got 0"),
    ("negative sigma", "ae: {noise_std: -1}\n" + SPACE, "ae.noise_std: must be >= 0"),
    ("negative lambda", "ae: {contractive_lambda: -1}\n" + SPACE, "ae.contractive_lambda"),
    ("gamma above 1", "dqn: {gamma: 1.1}\n" + SPACE, "dqn.gamma: must be in (0, 1]"),
    ("zero episodes", "budget: {episodes: 0}\n" + SPACE, "budget.episodes: must be >= 1"),
    ("NaN", "dqn: {lr: .nan}\n" + SPACE, "dqn.lr: must be a finite number"),
    ("infinity", "scenario: {obs_noise_std: .inf}\n" + SPACE, "must be a finite number"),
    (
        "unknown env id",
        "scenario: {env_id: MoonLander-v3}\n" + SPACE,
        "unknown gymnasium environment",
    ),
    ("python tag", "seeds: !!python/object/apply:os.getpid []\n" + SPACE, "YAML tag not allowed"),
    ("alias bomb", BOMB + SPACE, "too many YAML nodes"),
    (
        "range low >= high",
        "space: {ae.latent_dim: {type: int, low: 5, high: 5}}\n",
        "low must be < high",
    ),
    (
        "log range low <= 0",
        "space: {ae.noise_std: {type: float, low: 0, high: 1, log: true}}\n",
        "a log range needs low > 0",
    ),
    ("unknown sampler", "search: {sampler: bayes}\n" + SPACE, "got 'bayes' (did you mean 'gp'?)"),
    ("unknown tracker", "tracking: {mlfow: {}}\n" + SPACE, "tracking.mlfow: unknown tracker"),
    ("tracker not a mapping", "tracking: [mlflow]\n" + SPACE, "tracking: must be a mapping"),
    ("wandb mode", "tracking: {wandb: {mode: loud}}\n" + SPACE, "tracking.wandb.mode: must be"),
    ("mlflow key", "tracking: {mlflow: {url: x}}\n" + SPACE, "tracking.mlflow.url: unknown key"),
    ("name escaping storage", "name: ../../etc\n" + SPACE, "invalid experiment name"),
    ("absolute name", "name: /tmp/x\n" + SPACE, "invalid experiment name"),
]
# PyYAML keeps the last of two equal keys; a file that says two things is refused.
DUPLICATE_KEYS = [
    ("duplicate key", "seeds: 2\nseeds: 3\n" + SPACE, "yaml: duplicate key 'seeds' at line 2"),
    ("duplicate quoted key", "seeds: 2\n'seeds': 3\n" + SPACE, "duplicate key 'seeds' at line 2"),
    (
        "duplicate nested key",
        "ae:\n  latent_dim: 2\n  hidden_dim: 8\n  latent_dim: 3\n" + SPACE,
        "duplicate key 'ae.latent_dim' at line 4 (first at line 2)",
    ),
    ("duplicate flow key", "dqn: {lr: 0.1, lr: 0.2}\n" + SPACE, "duplicate key 'dqn.lr' at line 1"),
    ("duplicate section", "ae: {}\nbudget: {}\nae: {}\n" + SPACE, "duplicate key 'ae' at line 3"),
    (
        "duplicate space entry",
        "space:\n  ae.latent_dim: {type: int, low: 1, high: 4}\n"
        "  ae.latent_dim: {type: int, low: 2, high: 8}\n",
        "duplicate key 'space.ae.latent_dim' at line 3",
    ),
]
# Aliases stack 30 shallow lists (45 deep each) into one 1350 deep.
ALIAS_TOWER = ", ".join(
    f"&a{i} " + "[" * 45 + (f"*a{i - 1}" if i else "1") + "]" * 45 for i in range(30)
)
# PyYAML composes recursively: without a depth limit these end in RecursionError.
DEEP = [
    (
        "deep through aliases",
        f"seeds: [{ALIAS_TOWER}]\n" + SPACE,
        "nested deeper than 50 levels once aliases are expanded",
    ),
    (
        "recursive alias",
        "seeds: &a [1, *a]\n" + SPACE,
        "alias refers to a collection that contains",
    ),
    ("recursive mapping alias", "ae: &a {x: *a}\n" + SPACE, "alias refers to a collection"),
    ("deep flow lists", "seeds: " + "[" * 10_000 + "]" * 10_000 + "\n" + SPACE, "deeper than 50"),
    ("deep flow mappings", "ae: " + "{a: " * 10_000 + "1" + "}" * 10_000 + "\n" + SPACE, "than 50"),
    (
        "deep block mappings",
        "".join(" " * i + "ae:\n" for i in range(1200)) + " " * 1200 + "1\n" + SPACE,
        "nested deeper than 50 levels at line 51",
    ),
    ("deep block lists", "seeds:\n" + "- " * 5000 + "1\n" + SPACE, "nested deeper than 50 levels"),
]
# Every size has an upper bound, and so has a whole trial's memory.
TOO_LARGE = [
    (
        "huge latent",
        "ae: {latent_dim: 100000000000000000000000}\n" + SPACE,
        "ae.latent_dim: must be <= 1024, got 100000000000000000000000",
    ),
    ("huge AE hidden", "ae: {hidden_dim: 100000}\n" + SPACE, "ae.hidden_dim: must be <= 4096"),
    (
        "huge buffer",
        "dqn: {buffer_size: 1.0e+12}\n" + SPACE,
        "dqn.buffer_size: must be <= 10000000",
    ),
    ("huge DQN batch", "dqn: {batch_size: 1000000}\n" + SPACE, "dqn.batch_size: must be <= 65536"),
    (
        "huge DQN layer",
        "dqn: {hidden_sizes: [64, 1000000]}\n" + SPACE,
        "dqn.hidden_sizes: every entry must be <= 4096, got 1000000",
    ),
    ("many DQN layers", "dqn: {hidden_sizes: [8" + ", 8" * 20 + "]}\n" + SPACE, "at most 8"),
    ("many seeds", "seeds: 1000\n" + SPACE, "seeds: must be <= 64, got 1000"),
    ("huge episodes", "budget: {episodes: 1.0e+9}\n" + SPACE, "budget.episodes: must be <= 100000"),
    ("huge env steps", "budget: {max_env_steps: 1.0e+15}\n" + SPACE, "must be <= 100000000"),
    ("huge AE steps", "ae: {max_steps: 1.0e+9}\n" + SPACE, "ae.max_steps: must be <= 1000000"),
    ("huge AE data", "ae: {dataset_size: 1.0e+9}\n" + SPACE, "ae.dataset_size: must be <= 1000000"),
    (
        "huge eval",
        "metrics: {eval_episodes: 1.0e+7}\n" + SPACE,
        "metrics.eval_episodes: must be <=",
    ),
    ("huge window", "metrics: {window: 1.0e+7}\n" + SPACE, "metrics.window: must be <= 100000"),
    ("huge patience", "ae: {patience: 1.0e+9}\n" + SPACE, "ae.patience: must be <= 1000000"),
    (
        "replay too large",
        "seeds: 64\ndqn: {buffer_size: 10000000}\n" + SPACE,
        "dqn.buffer_size: a trial would need about 129.0 GiB, more than the 12 GiB",
    ),
    (
        "AE batch too large",
        "seeds: 16\nae: {hidden_dim: 4096, validation_size: 100000}\n" + SPACE,
        "ae.validation_size: a trial would need about",
    ),
    ("huge sample count", "search: {num_samples: 1.0e+9}\n" + SPACE, "must be <= 10000"),
    ("huge concurrency", "search: {max_concurrent: 100000}\n" + SPACE, "must be <= 256"),
    ("huge report interval", "report_every: 100000000\n" + SPACE, "report_every: must be"),
    ("huge retries", "max_failures: 100000000\n" + SPACE, "max_failures: must be an integer in"),
    ("huge cpus", "resources: {cpus_per_trial: 1.0e+20}\n" + SPACE, "must be <= 256"),
    (
        "range above a bound",
        "space: {ae.latent_dim: {type: int, low: 2, high: 5000}}\n",
        "space.ae.latent_dim.high: must be <= 1024, got 5000",
    ),
    (
        "choice above a bound",
        "space: {ae.hidden_dim: {type: choice, values: [64, 100000]}}\n",
        "space.ae.hidden_dim.values[1]: must be <= 4096",
    ),
    (
        "space corner too large",
        "space: {ae.hidden_dim: {type: int, low: 64, high: 4096},"
        " ae.validation_size: {type: int, low: 1000, high: 100000}}\n",
        "space: with every searched size at its largest "
        "(ae.hidden_dim=4096, ae.validation_size=100000) a trial would need",
    ),
    (
        "huge grid",
        "space: {"
        + ", ".join(
            f"ae.{k}: {{type: grid, values: {list(range(1, 30))}}}"
            for k in ("max_steps", "patience", "eval_every")
        )
        + "}\n",
        "space: a grid of 24389 points; at most 10000",
    ),
]
# A search parameter must suit the field it sets.
SPACE_TYPES = [
    (
        "float range on an int field",
        "space: {ae.latent_dim: {type: float, low: 2, high: 8}}\n",
        "space.ae.latent_dim: a float range on an integer field",
    ),
    (
        "float range on an int budget",
        "space: {ae.max_steps: {type: float, low: 100, high: 1000, log: true}}\n",
        "space.ae.max_steps: a float range on an integer field",
    ),
    (
        "range on a string field",
        "space: {ae.bounds: {type: int, low: 0, high: 2}}\n",
        "space.ae.bounds: an int range needs a numeric field; use type: choice",
    ),
    (
        "range on a list field",
        "baseline: false\nspace: {dqn.hidden_sizes: {type: int, low: 8, high: 64}}\n",
        "space.dqn.hidden_sizes: an int range needs a numeric field",
    ),
    (
        "range below a rule",
        "space: {ae.latent_dim: {type: int, low: 0, high: 8}}\n",
        "space.ae.latent_dim.low: must be >= 1, got 0",
    ),
    (
        "float range below a rule",
        "space: {ae.lr: {type: float, low: 0, high: 0.1}}\n",
        "space.ae.lr.low: must be > 0, got 0",
    ),
    (
        "fraction in an int grid",
        "space: {ae.latent_dim: {type: grid, values: [2, 2.5]}}\n",
        "space.ae.latent_dim.values[1]: must be an integer, got 2.5",
    ),
    (
        "bad choice entry",
        "space: {ae.bounds: {type: choice, values: [env, box]}}\n",
        "space.ae.bounds.values[1]: must be one of 'env', 'paper', 'rollouts'",
    ),
    (
        "bad list in a choice",
        "baseline: false\nspace: {dqn.hidden_sizes: {type: choice, values: [[64], [64, 0]]}}\n",
        "space.dqn.hidden_sizes.values[1]: every entry must be >= 1, got 0",
    ),
]
# Settings under which a trial or a sweep could not mean anything.
MEANINGLESS = [
    (
        "window above the default budget",
        "budget: {episodes: 30}\n" + SPACE,
        "metrics.window: must be <= budget.episodes (30), got 100",
    ),
    (
        "window above the budget",
        "budget: {episodes: 50}\nmetrics: {window: 60}\n" + SPACE,
        "lower metrics.window or raise budget.episodes",
    ),
    (
        "batch above the buffer",
        "dqn: {batch_size: 128, buffer_size: 100}\n" + SPACE,
        "dqn.batch_size: must be <= buffer_size (100), got 128",
    ),
    (
        "default grace period above the budget",
        "budget: {episodes: 30}\nmetrics: {window: 10}\nscheduler: {type: asha}\n" + SPACE,
        "scheduler.grace_period: 100 (the default) is not below the 30-episode budget "
        "(budget.episodes)",
    ),
    (
        "grace period at the budget",
        "budget: {episodes: 30}\nmetrics: {window: 10}\n"
        "scheduler: {type: asha, grace_period: 30}\n" + SPACE,
        "scheduler.grace_period: 30 is not below the 30-episode budget",
    ),
    (
        "grace period at max_t",
        "scheduler: {type: asha, grace_period: 200, max_t: 200}\n" + SPACE,
        "200-episode budget (scheduler.max_t)",
    ),
    (
        "final metric for ASHA",
        "scheduler: {type: asha, metric: final_return}\n" + SPACE,
        "scheduler.metric: must be a running metric (reported while a trial runs): one of auc,",
    ),
    (
        "gain for ASHA",
        "scheduler: {type: asha, metric: gain, grace_period: 10}\n" + SPACE,
        "scheduler.metric: must be a running metric",
    ),
    (
        "ASHA maximising episodes",
        "scheduler: {type: asha, metric: episodes_to_threshold, mode: max}\n" + SPACE,
        "scheduler.mode: 'max' contradicts episodes_to_threshold, where lower is better",
    ),
    (
        "ASHA minimising auc",
        "scheduler: {type: asha, metric: auc, mode: min}\n" + SPACE,
        "scheduler.mode: 'min' contradicts auc, where higher is better",
    ),
    (
        "objective maximising steps",
        "objective: {metric: steps_to_threshold, mode: max}\n" + SPACE,
        "objective.mode: 'max' contradicts steps_to_threshold",
    ),
    (
        "second objective minimising auc",
        "objective: [episodes_to_threshold, {metric: auc, mode: min}]\n" + SPACE,
        "objective[1].mode: 'min' contradicts auc",
    ),
]
ALL_CASES = CASES + DUPLICATE_KEYS + DEEP + TOO_LARGE + SPACE_TYPES + MEANINGLESS
_SWEEP_KEY = re.compile(rf"^({'|'.join(SWEEP_KEYS)}):", re.MULTILINE)


def trial_text(text: str) -> str | None:
    """The case as a trial config (its space taken out), or None for a sweep-only case."""
    rest = text.replace(SPACE, "")
    return None if _SWEEP_KEY.search(rest) else rest


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    return int(exit_info.value.code or 0), capsys.readouterr().err


def assert_refused(
    commands: list[list[str]], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Exit 2, one line naming the problem, no traceback, quickly."""
    for args in commands:
        start = time.perf_counter()
        code, err = run_cli(args, capsys)
        assert code == 2, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, err)
        assert "Traceback" not in err
        assert time.perf_counter() - start < 5  # refused quickly (no Ray, no training)
    assert "ray" not in sys.modules or not sys.modules["ray"].is_initialized()


@pytest.mark.parametrize(("label", "text", "message"), ALL_CASES, ids=[c[0] for c in ALL_CASES])
def test_bad_input_refused_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], label: str, text: str | None, message: str
) -> None:
    path = tmp_path / "input.yaml"
    if text == "DIR":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    storage = tmp_path / "results"
    commands = [
        ["validate", str(path)],
        ["run", str(path), "--storage-path", str(storage)],
    ]
    trial_path: Path | None = path
    if text not in (None, "DIR"):
        rest = trial_text(text)
        trial_path = None if rest is None else tmp_path / "trial.yaml"
        if trial_path is not None:
            trial_path.write_text(rest or "")
    if trial_path is not None:
        commands.append(["trial", str(trial_path), "--out", str(tmp_path / "out")])
    assert_refused(commands, message, capsys)
    assert not storage.exists() and not (tmp_path / "out").exists()  # nothing written


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ((REPO / "search_spaces" / "smoke.yaml").read_text(), "space"),
        ("seeds: 2\nscheduler: {type: asha}\n", "scheduler"),
        ("name: mine\nseeds: 2\n", "name"),
        ("seeds: 2\nscenarios: [0.01, 0.1]\n", "scenarios"),
    ],
)
def test_trial_given_a_sweep_spec(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str
) -> None:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    message = f"a sweep spec (it has {key!r}), not a trial config: `aesweep run {path}` runs it"
    assert_refused([["trial", str(path), "--out", str(tmp_path / "out")]], message, capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["status", "export", "report", "resume"])
def test_sweep_folder_that_does_not_exist(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    missing = tmp_path / "no" / "such"
    assert_refused([[command, str(missing)]], f"{missing}: no such folder", capsys)
    (tmp_path / "plain").mkdir()
    assert_refused([[command, str(tmp_path / "plain")]], "not a sweep folder", capsys)
    (tmp_path / "afile").write_text("")
    assert_refused([[command, str(tmp_path / "afile")]], "not a folder", capsys)
    assert not missing.exists() and not (tmp_path / "plain" / "report").exists()


@pytest.mark.parametrize("where", ["/proc/aesweep", "/sys/aesweep/out", "read-only"])
def test_an_output_path_that_cannot_be_written_is_refused_by_the_name_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    """Found by a new user: `run --storage-path /proc/aesweep` started Ray and failed 30 s
    later, exit 1; `export --out /proc/best.yaml` named an internal temporary file. Root
    passes every permission check, so only trying to write tells."""
    if where == "read-only":
        folder = tmp_path / "read-only"
        folder.mkdir()
        folder.chmod(0o555)
        where = str(folder / "out")
    smoke = str(REPO / "search_spaces" / "smoke.yaml")
    trial = str(REPO / "configs" / "tiny.yaml")
    race = str(REPO / "docs" / "results" / "study" / "race")
    commands = [
        ["run", smoke, "--storage-path", where],
        ["trial", trial, "--out", where],
        ["export", race, "--out", f"{where}/best.yaml"],
        ["report", race, "--out", where],
    ]
    try:  # whether this process can write there at all (root can, in a 0555 folder)
        (Path(where).parent / ".probe").mkdir()
        (Path(where).parent / ".probe").rmdir()
        writable = True
    except OSError:
        writable = False
    if writable:  # nothing to refuse: the export goes through
        assert main(commands[2]) == 0 and Path(commands[2][-1]).exists()
        return
    for args in commands:  # the line names the path as given, never a temporary file
        assert_refused([args], f"{args[-2]} {args[-1]}: ", capsys)
    assert not Path(where).exists()


def _exception_classes() -> list[type[BaseException]]:
    """Every exception class defined in aesweep (the Ray modules aside: no Ray here)."""
    found = []
    for info in pkgutil.iter_modules(aesweep.__path__):
        if info.name in ("sweep", "trainable"):
            continue
        module = importlib.import_module(f"aesweep.{info.name}")
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__ == module.__name__:
                found.append(cls)
    return found


def _sample_args(cls: type[BaseException]) -> list[str]:
    """A string for each required argument of ``cls``."""
    try:
        params = inspect.signature(cls).parameters.values()
    except ValueError:  # the builtin __init__ takes anything
        return ["a message"]
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    required = [p for p in params if p.default is p.empty and p.kind in positional]
    return [f"arg{i}" for i in range(len(required))] or ["a message"]


def test_every_exception_survives_pickling() -> None:
    """Ray pickles a worker's exception to hand it to the driver."""
    classes = _exception_classes()
    names = {cls.__name__ for cls in classes}
    expected = {"ConfigError", "UsageError", "SweepError", "SweepInterrupted", "DivergenceError"}
    assert expected <= names
    for cls in classes:
        err = cls(*_sample_args(cls))
        copy = pickle.loads(pickle.dumps(err))
        assert type(copy) is cls and str(copy) == str(err), cls
        assert vars(copy) == vars(err), cls


@pytest.mark.parametrize("scheme", ["gs", "GS", "hdfs", "az"])
def test_unsupported_stores_are_refused_not_taken_as_folder_names(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    scheme: str,
) -> None:
    monkeypatch.chdir(tmp_path)  # where a path taken as a folder name would land
    url = f"{scheme}://bucket/res"
    smoke = str(REPO / "search_spaces" / "smoke.yaml")
    trial = str(REPO / "configs" / "tiny.yaml")
    message = f"{scheme.lower()}:// storage is not supported; give s3://BUCKET/PREFIX"
    commands = [
        ["run", smoke, "--storage-path", url],
        ["trial", trial, "--out", url],
        *[[command, f"{url}/smoke"] for command in ("status", "export", "report", "resume")],
        ["confirm", f"{url}/smoke"],
    ]
    assert_refused(commands, message, capsys)
    assert list(tmp_path.iterdir()) == []  # no ./gs:/bucket/res


def test_file_urls_are_local_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no" / "such"
    assert_refused([["status", f"file://{missing}"]], f"{missing}: no such folder", capsys)
