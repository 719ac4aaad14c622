"""The ``aesweep`` command line.

Exit codes: 0 done, 2 bad input (one line on stderr naming the problem, nothing
started or written), 1 runtime failure (a short reason).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from aesweep.config import ConfigError, TrialConfig, load_trial_config


class UsageError(Exception):
    """Bad input that is not a config value (paths, flags)."""


def _fail(code: int, message: str) -> NoReturn:
    print(f"aesweep: error: {message}", file=sys.stderr)
    raise SystemExit(code)


def json_safe(value: Any) -> Any:
    """NaN and infinities become null: JSON has no spelling for them."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def write_json_atomic(path: Path, data: Any) -> None:
    """Write via a temporary file and rename, so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(json_safe(data), f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable_dir(path: Path, flag: str) -> None:
    """Refuse early if ``path`` could not be created or written."""
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"{flag} {path}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {probe} is not writable")


# ---------------------------------------------------------------------------
# aesweep trial


def _trial_config(args: argparse.Namespace) -> TrialConfig:
    config = load_trial_config(args.config)
    overrides: dict[str, Any] = {}
    if args.seeds is not None:
        overrides["seeds"] = args.seeds
    if args.episodes is not None:
        overrides["budget.episodes"] = args.episodes
    if overrides:
        try:
            config = config.with_overrides(overrides)
        except ConfigError as err:
            flag = "--seeds" if err.path == "seeds" else "--episodes"
            raise ConfigError("", f"{flag}: {err.message}") from None
    return config


class _ProgressBar:
    """A tqdm bar per arm: episodes done, moving average, agent-steps/s."""

    def __init__(self, config: TrialConfig) -> None:
        self.config = config
        self.bar: Any = None

    def start(self, arm: str) -> None:
        from tqdm import tqdm

        self.close()
        total = self.config.seeds * self.config.budget.episodes
        self.bar = tqdm(total=total, desc=f"{arm:>8}", unit="ep", file=sys.stderr, smoothing=0.1)

    def __call__(self, progress: Any) -> None:
        bar = self.bar
        done = sum(progress.episodes)
        if bar is None or done == bar.n:
            return
        bar.update(done - bar.n)
        window = self.config.metrics.window
        recent = [r[-window:] for r in progress.returns if r]
        avg = sum(sum(r) / len(r) for r in recent) / len(recent) if recent else float("nan")
        rate = progress.env_steps / progress.elapsed_s if progress.elapsed_s > 0 else 0.0
        bar.set_postfix_str(f"avg{window}={avg:7.1f} agent-steps/s={rate:,.0f}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _fmt(stat: dict[str, Any] | None, digits: int = 1) -> str:
    if not stat or stat.get("iqm") is None:
        return "-"
    ci = stat.get("ci95")
    ci_text = f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""
    return f"{stat['iqm']:.{digits}f}{ci_text}"


def summary_table(result: dict[str, Any]) -> str:
    """A short text table: IQM [95 % CI] of each metric, per arm."""
    arms = [(result["arm"], result)]
    if "baseline" in result:
        arms.append(("baseline", result["baseline"]))
    rows = [
        ("episodes_to_threshold", 1),
        ("steps_to_threshold", 0),
        ("auc", 1),
        ("final_return", 1),
        ("eval_return", 1),
    ]
    width = 24
    lines = ["metric (IQM [95% CI])".ljust(width) + "".join(f"{a:>30}" for a, _ in arms)]
    for name, digits in rows:
        cells = "".join(f"{_fmt(r['aggregate'][name], digits):>30}" for _, r in arms)
        lines.append(name.ljust(width) + cells)
    reached = "".join(
        f"{sum(r['per_seed']['reached'])}/{len(r['seeds'])}".rjust(30) for _, r in arms
    )
    lines.append("reached threshold".ljust(width) + reached)
    if "gain" in result:
        gain = result["gain"]
        p = gain["probability_of_improvement"]["episodes_to_threshold"]
        lines.append(
            f"gain (baseline e2t / ae e2t): {_fmt(gain['aggregate'], 2)}; P(improvement) = {p:.2f}"
        )
    timing = result["timing"]
    lines.append(
        f"wall {timing['wall_s']:.1f}s (AE {timing['ae_wall_s']:.1f}s), "
        f"{timing['env_steps']:,} env steps, {timing['agent_steps_per_s'] or 0:,.0f} agent-steps/s"
    )
    return "\n".join(lines)


def cmd_trial(args: argparse.Namespace) -> int:
    config = _trial_config(args)
    out = Path(args.out)
    result_path = out / "result.json"
    if result_path.exists() and not args.force:
        raise UsageError(f"--out {out}: {result_path} exists; pass --force to overwrite it")
    check_writable_dir(out, "--out")

    import torch

    from aesweep.pipeline import run_trial

    torch.set_num_threads(args.threads)
    bar = _ProgressBar(config)
    try:
        result = run_trial(config, args.baseline, progress=bar, on_arm_start=bar.start)
    finally:
        bar.close()
    write_json_atomic(result_path, result)
    print(summary_table(result))
    print(f"wrote {result_path}")
    return 0


# ---------------------------------------------------------------------------
# aesweep validate


def cmd_validate(args: argparse.Namespace) -> int:
    import yaml

    config = load_trial_config(args.config)
    print(yaml.safe_dump(config.to_dict(), sort_keys=False).rstrip())
    print(f"{args.config}: valid trial config")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from aesweep import __version__

    parser = argparse.ArgumentParser(
        prog="aesweep",
        description="Sweeps of autoencoder-augmented DQN under observation noise.",
    )
    parser.add_argument("--version", action="version", version=f"aesweep {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    trial = sub.add_parser("trial", help="run one trial (K seeds batched) from a trial config")
    trial.add_argument("config", help="trial config YAML")
    trial.add_argument("--out", required=True, help="output folder for result.json")
    trial.add_argument("--seeds", type=int, help="override seeds (K)")
    trial.add_argument("--episodes", type=int, help="override budget.episodes")
    trial.add_argument(
        "--baseline", action="store_true", help="also run the paired baseline and the gain"
    )
    trial.add_argument("--force", action="store_true", help="overwrite an existing result.json")
    trial.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    trial.set_defaults(func=cmd_trial)

    validate = sub.add_parser("validate", help="check a config file and print it resolved")
    validate.add_argument("config", help="trial config YAML")
    validate.set_defaults(func=cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, UsageError) as err:
        _fail(2, str(err))
    except KeyboardInterrupt:
        _fail(130, "interrupted")
    except Exception as err:  # a runtime failure: a short reason, no traceback
        if os.environ.get("AESWEEP_DEBUG"):
            raise
        _fail(1, f"{type(err).__name__}: {err}")


if __name__ == "__main__":
    raise SystemExit(main())
