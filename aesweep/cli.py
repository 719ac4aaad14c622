"""The ``aesweep`` command line.

Exit codes: 0 done, 2 bad input (one line on stderr naming the problem, nothing
started or written), 1 runtime failure (a short reason).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NoReturn

from aesweep import auth, failpoints, lease
from aesweep.config import ConfigError, TrialConfig
from aesweep.jsonio import write_json_atomic
from aesweep.metrics import FEW_SEEDS_NOTE, MIN_CI_SEEDS, format_stat
from aesweep.progress import Sample, format_duration, time_left
from aesweep.registry import backend_missing, env_facts
from aesweep.results import SweepError, SweepInterrupted
from aesweep.space import load_trial_config
from aesweep.store import AnyPath, StoreError


class UsageError(Exception):
    """Bad input that is not a config value (paths, flags)."""


def _fail(code: int, message: str) -> NoReturn:
    # One line, whatever a file's keys or values hold: control characters escaped.
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
    print(f"aesweep: error: {text}", file=sys.stderr)
    raise SystemExit(code)


def local_path(value: str, what: str) -> AnyPath:
    """A sweep location: a local (or NFS-mounted) path, ``file://PATH`` or ``s3://B/P``."""
    from aesweep.store import StoreError, location

    try:
        return location(value, what)
    except StoreError as error:
        raise UsageError(str(error)) from None


def check_writable_dir(path: AnyPath, flag: str, given: AnyPath | None = None) -> None:
    """Refuse early if ``path`` could not be created or written; the line names
    ``given`` (what the user gave, when ``path`` is its folder) or ``path``."""
    shown = path if given is None else given
    from aesweep.store import StorePath, check_store

    if isinstance(path, StorePath):
        problem = check_store(path)
        if problem:
            raise UsageError(f"{flag} {shown}: {problem}")
        return
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"{flag} {shown}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {shown}: {probe} is not writable")
    # Permissions do not tell all (root may write anywhere, but not in /proc; a read-only
    # mount): make and remove a folder there, as the run would.
    try:
        os.rmdir(tempfile.mkdtemp(dir=probe, prefix=".aesweep-probe-"))
    except OSError as err:
        raise UsageError(f"{flag} {shown}: cannot write in {probe} ({err.strerror})") from None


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
            flags = {"seeds": "--seeds", "budget.episodes": "--episodes"}
            if err.path in flags:
                raise ConfigError("", f"{flags[err.path]}: {err.message}") from None
            given = " ".join(f"{flags[k]} {v}" for k, v in overrides.items())
            raise ConfigError("", f"with {given}: {err}") from None
    return config


PHASE_LABELS = {"autoencoder": "pretraining AE", "dqn": "DQN", "evaluation": "evaluating"}


class _ProgressBar:
    """A tqdm bar per arm: its phase, episodes done, the time left (from env steps and
    the episodes' growing length, :func:`aesweep.progress.time_left`, not from episodes
    alone), moving average, agent-steps/s."""

    def __init__(self, config: TrialConfig) -> None:
        self.config = config
        self.bar: Any = None
        self.arm = ""
        self.samples: list[Sample] = []
        self.time_limit = env_facts(config.scenario.env_id).time_limit

    def start(self, arm: str) -> None:
        from tqdm import tqdm

        self.close()
        self.arm, self.samples = arm, []
        total = self.config.seeds * self.config.budget.episodes
        self.bar = tqdm(
            total=total,
            desc=f"{arm}: starting",
            unit="ep",
            file=sys.stderr,
            # tqdm's own estimate counts episodes, which grow longer: ours is in postfix.
            bar_format="{desc:<24} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} ep "
            "[{elapsed}{postfix}]",
        )

    def phase(self, name: str) -> None:
        if self.bar is not None:
            self.bar.set_description_str(f"{self.arm}: {PHASE_LABELS.get(name, name)}")

    def __call__(self, progress: Any) -> None:
        bar = self.bar
        done = sum(progress.episodes)
        if bar is None or done == bar.n:
            return
        bar.update(done - bar.n)
        every = max(1, self.config.budget.episodes // 100)
        finished = min(progress.episodes)
        if not self.samples or finished >= self.samples[-1].episodes + every:
            self.samples.append(Sample(finished, progress.env_steps, progress.elapsed_s))
        left = time_left(
            self.samples, self.config.budget.episodes, self.config.seeds, self.time_limit
        )
        window = self.config.metrics.window
        recent = [r[-window:] for r in progress.returns if r]
        avg = sum(sum(r) / len(r) for r in recent) / len(recent) if recent else float("nan")
        rate = progress.env_steps / progress.elapsed_s if progress.elapsed_s > 0 else 0.0
        bar.set_postfix_str(
            f"left {format_duration(left)}, avg{window}={avg:7.1f}, agent-steps/s={rate:,.0f}",
            refresh=False,
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def summary_table(result: dict[str, Any]) -> str:
    """A short text table: IQM [95 % CI] of each metric, per arm ("> N": not reached)."""
    from aesweep.metrics import BOUND_NOTES, format_gain

    arms = [(result["arm"], result)]
    if "baseline" in result:
        arms.append(("baseline", result["baseline"]))
    censor = result.get("censoring") or {"episodes": result["config"]["budget"]["episodes"]}
    rows = [
        ("episodes_to_threshold", 1, censor.get("episodes")),
        ("steps_to_threshold", 0, censor.get("step_ceiling")),
        ("auc", 1, None),
        ("early_return", 1, None),
        ("final_return", 1, None),
        ("eval_return", 1, None),
    ]
    table = [["metric (IQM [95% CI])", *(a for a, _ in arms)]]
    for name, digits, above in rows:
        stats = [r["aggregate"].get(name) for _, r in arms]
        table.append([name, *(format_stat(s, digits, above) for s in stats)])
    table.append(
        [
            "reached threshold",
            *(f"{sum(r['per_seed']['reached'])}/{len(r['seeds'])}" for _, r in arms),
        ]
    )
    # Each column as wide as its widest cell, two spaces apart: a censored CI with its
    # mark ("> 150000 [> 150000, > 150000]†") ran into the next column at a fixed width.
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    lines = [
        row[0].ljust(widths[0])
        + "".join(f"  {c:>{w}}" for c, w in zip(row[1:], widths[1:], strict=True))
        for row in table
    ]
    if "episodes" in censor:
        lines.append(f"> {censor['episodes']}: not reached within the budget (censored at N + 1)")
    if "gain" in result:
        gain = result["gain"]["aggregate"]
        p = result["gain"]["probability_of_improvement"]["episodes_to_threshold"]
        lines.append(
            f"gain (geometric mean of baseline e2t / ae e2t): {format_gain(gain['gain'])}; "
            f"P(improvement) = {p:.2f}"
        )
        lines.append(f"auc delta (ae - baseline): {format_stat(gain['auc_delta'])}")
        if gain["gain"]["bound"] in BOUND_NOTES:
            lines.append(BOUND_NOTES[gain["gain"]["bound"]])
    if len(result["seeds"]) < MIN_CI_SEEDS:
        lines.append(FEW_SEEDS_NOTE)
    for arm, run in arms:  # each arm's own time: the AE arm's and the baseline's
        t = run["timing"]
        parts = [f"DQN {t.get('dqn_wall_s', 0.0):.1f} s"]
        parts.append(f"evaluation {t.get('eval_wall_s', 0.0):.1f} s")
        if t.get("ae_wall_s"):
            parts.insert(0, f"AE pretraining {t['ae_wall_s']:.1f} s")
        lines.append(
            f"{arm} arm: wall {t['wall_s']:.1f} s ({', '.join(parts)}), {t['env_steps']:,} env "
            f"steps, {t['agent_steps_per_s'] or 0:,.0f} agent-steps/s"
        )
    return "\n".join(lines)


def check_backend_installed(config: TrialConfig) -> None:
    """Refuse before anything runs when the config's env backend is not installed here."""
    problem = backend_missing(config.scenario.backend)
    if problem:
        raise UsageError(problem)


def _check_tracking(spec: Any, exp_dir: AnyPath) -> None:
    """Refuse, before Ray starts, a tracker that could never be told (exit 2)."""
    from aesweep import tracking

    try:
        tracking.check_tracking(spec, exp_dir)
    except SweepError as err:
        raise UsageError(str(err)) from None


def note_dqn_settings(config: TrialConfig) -> None:
    """Say, on an env with no DQN settings of its own (registry.DQN_DEFAULTS), that the
    DQN's defaults are LunarLander's: with them CartPole-v1 learned nothing in 150
    episodes (AUC at a random policy's) before it had its own."""
    from aesweep.config import DQNConfig
    from aesweep.registry import DQN_DEFAULTS, LUNAR_IDS

    env_id = config.scenario.env_id
    if env_id not in LUNAR_IDS and env_id not in DQN_DEFAULTS and config.dqn == DQNConfig():
        print(
            f"aesweep: note: the DQN settings (dqn.*) default to LunarLander's; on "
            f"{config.scenario.env_id} set them for it (README: Trial config)",
            file=sys.stderr,
        )


def cmd_trial(args: argparse.Namespace) -> int:
    config = _trial_config(args)
    note_dqn_settings(config)
    check_backend_installed(config)
    out = local_path(args.out, "--out")
    result_path = out / "result.json"
    if result_path.exists() and not args.force:
        raise UsageError(f"--out {out}: {result_path} exists; pass --force to overwrite it")
    check_writable_dir(out, "--out")

    import torch

    from aesweep.pipeline import run_trial

    torch.set_num_threads(args.threads)
    bar = _ProgressBar(config)
    start = time.perf_counter()
    try:
        result = run_trial(
            config, args.baseline, progress=bar, on_arm_start=bar.start, on_phase=bar.phase
        )
    finally:
        bar.close()
    write_json_atomic(result_path, result)
    print(summary_table(result))
    print(f"took {time.perf_counter() - start:.1f} s in all; wrote {result_path}")
    return 0


# ---------------------------------------------------------------------------
# aesweep validate


def cmd_validate(args: argparse.Namespace) -> int:
    import yaml

    from aesweep.space import ConfirmConfig, is_sweep_file, load_sweep_spec
    from aesweep.yamlio import load_yaml_mapping

    data = load_yaml_mapping(args.config, error=ConfigError)
    if is_sweep_file(data):
        spec = load_sweep_spec(args.config)
        note_dqn_settings(spec.trial)
        print(yaml.safe_dump(spec.to_dict(), sort_keys=False).rstrip())
        if spec.race_search is not None:
            r = spec.race_search
            print(
                f"{args.config}: valid racing search spec (up to {spec.num_samples} config(s) "
                f"x {len(spec.scenarios)} scenario(s) raced against the baseline as proposed, "
                f"rounds of {r.round_seeds} seeds up to {r.max_seeds})"
            )
        elif spec.is_race:
            c = spec.confirm or ConfirmConfig()
            rounds = (
                f"rounds of {c.round_seeds} seeds up to {c.max_seeds}"
                if c.seeds is None
                else f"{c.seeds} seeds"
            )
            print(
                f"{args.config}: valid race spec ({len(spec.candidates)} candidate(s) x "
                f"{len(spec.scenarios)} scenario(s) against the baseline, {rounds})"
            )
        else:
            total = spec.num_samples * len(spec.scenarios)
            print(f"{args.config}: valid sweep spec ({total} trials)")
    else:
        config = load_trial_config(args.config)
        note_dqn_settings(config)
        print(yaml.safe_dump(config.to_dict(), sort_keys=False).rstrip())
        print(f"{args.config}: valid trial config")
    return 0


# ---------------------------------------------------------------------------
# aesweep run / resume / status / export


def _experiment_dir(path: str) -> AnyPath:
    from aesweep.store import StorePath, missing_bucket

    exp_dir = local_path(path, "sweep folder")
    if isinstance(exp_dir, StorePath) and (problem := missing_bucket(exp_dir)):
        raise UsageError(f"{exp_dir}: {problem}")
    if not exp_dir.exists():
        raise UsageError(f"{exp_dir}: no such folder; give DIR/NAME of a sweep")
    if not exp_dir.is_dir():
        raise UsageError(f"{exp_dir}: not a folder; give DIR/NAME of a sweep")
    if not (exp_dir / "spec.yaml").exists():
        raise UsageError(f"{exp_dir}: not a sweep folder (no spec.yaml); give DIR/NAME")
    return exp_dir


def _best_yaml_line(confirmation: dict[str, Any]) -> str:
    """What best.yaml holds after a race (aesweep.confirm.best_choice)."""
    decided = confirmation.get("best")
    if decided:
        marginal = " (marginal: other sign-flip sets disagree)" if decided.get("marginal") else ""
        return f"best.yaml: trial {decided['trial_id']}, decided better than the baseline{marginal}"
    return "best.yaml: the baseline config (no candidate decided better)"


def _print_trackers(exp_dir: AnyPath) -> None:
    """Where to look at the runs: TensorBoard over the event files Tune wrote in the sweep
    folder, and the trackers the spec asked for."""
    from aesweep import results

    spec = results.load_experiment_spec(exp_dir)
    print(f"tensorboard --logdir {exp_dir}   # every trial's reports (Tune's event files)")
    if spec.tracking.mlflow is not None:
        from aesweep import tracking

        uri = tracking.tracking_uri(spec.tracking.mlflow, exp_dir)
        opens = (
            uri
            if uri.startswith(("http://", "https://"))
            else f"mlflow ui --backend-store-uri {uri}"
        )
        print(f"{opens}   # MLflow: the trials, baselines and race as runs")
    wandb = spec.tracking.wandb
    if wandb is not None and wandb.mode == "offline" and isinstance(exp_dir, Path):
        print(f"wandb sync {exp_dir}/wandb/offline-run-*   # sends the offline W&B runs")


def _print_best(summary: dict[str, Any], exp_dir: AnyPath) -> None:
    from aesweep import results
    from aesweep.metrics import BOUND_NOTES

    _print_trackers(exp_dir)
    best = summary["best"]
    confirmation = summary.get("confirmed")
    if summary.get("race_spec") or summary.get("racing_search"):  # the race is the result
        if confirmation:
            _print_confirmed(confirmation)
            print(_best_yaml_line(confirmation))
        print(f"wrote {exp_dir / 'summary.json'} and {exp_dir / 'best.yaml'}")
        return
    print(results.progress_line(summary))
    if best is None:
        print("no trial finished with an objective value")
        return
    gain = best.get("gain")
    objective = summary["objective"][0]["metric"]
    value = results.format_metric(best, objective) + results.figure_mark(best)
    raced = confirmation is not None and confirmation.get("format") is not None
    # With a race, the search's best is not what best.yaml holds: say which is which.
    print(f"{'searched best' if raced else 'best'} trial {best['trial_id']}: {best['params']}")
    print(f"  {objective} (IQM over seeds) = {value}")
    paired = results.paired_figures(best, objective)
    if paired:  # against the baseline on the same seeds, the objective's own figure first
        print(f"  against the baseline: {'; '.join(paired)}")
        if any("†" in figure for figure in paired):
            print(f"  {FEW_SEEDS_NOTE}")
    if gain and gain.get("bound") in BOUND_NOTES:
        print(f"  {BOUND_NOTES[gain['bound']]}")
    print(f"  ranked by {', then '.join(summary.get('ranking', []))}")
    if confirmation:
        _print_confirmed(confirmation)
    if confirmation is not None and raced:
        print(_best_yaml_line(confirmation))
    print(f"wrote {exp_dir / 'summary.json'} and {exp_dir / 'best.yaml'}")


def _print_confirmed(confirmation: dict[str, Any]) -> None:
    """The race: each candidate's decision, its Δ with the sequence's bounds, its seeds."""
    from aesweep.confirm import bounds_text, family_size, is_race, level_text, verdict_text

    if not is_race(confirmation):
        print("confirmation: from before the race (a fixed seed count); see confirm.json")
        return
    s = confirmation["settings"]
    state = "finished" if confirmation["finished"] else "racing"
    family = family_size(confirmation)
    search = confirmation.get("search")
    if search:
        tried = sum(search["tried"].values())
        where = (
            f"racing search ({state}): {confirmation['rounds_done']} round(s), {tried} of up to "
            f"{family} configs tried, at most {search['pool']} a round"
        )
    else:
        where = f"race ({state}): round {confirmation['rounds_done']} of "
        where += str(confirmation["rounds_planned"])
    print(
        f"{where}, rounds of {s['round_seeds']} fresh seeds up to {s['max_seeds']} x "
        f"{s['episodes']} episodes; {s['metric']} Δ (candidate − baseline, > 0 better) with its "
        f"{level_text(confirmation)} (α {s['alpha']:g} over all {family} "
        f"{'configs it may try' if search else 'candidates'}, "
        f"{confirmation['alpha_each']:.3g} each), δ {s['delta']:g}:"
    )
    print(f"  {'trial':<22}{'seeds':>6}  {s['metric'] + ' Δ [bounds]':<30}decision")
    for row in confirmation["candidates"]:
        print(
            f"  {row['trial_id']:<22}{row['seeds']:>6}  "
            f"{bounds_text(row['decision'], s['delta']):<30}"
            f"{verdict_text(row, s['delta'])}"
        )
    cost = confirmation["cost"]
    fixed = cost["fixed_design_core_hours"]
    if cost["fixed_design_seeds"] is None:  # a racing search: no fixed design to set beside
        print(f"  seeds run {cost['seeds']}; core-hours {cost['core_hours']:.2f}")
    else:
        print(
            f"  seeds run {cost['seeds']} of {cost['fixed_design_seeds']} for a fixed design "
            f"at {s['max_seeds']}; core-hours {cost['core_hours']:.2f}"
            + (f" of about {fixed:.2f}" if fixed is not None else "")
        )
    if confirmation["finished"] and not confirmation["best_decided"]:
        print("  no candidate decided better than the baseline")


def cmd_run(args: argparse.Namespace) -> int:
    from aesweep.space import check_name, sweep_spec_from_dict
    from aesweep.yamlio import load_yaml_mapping

    data = load_yaml_mapping(args.space, error=ConfigError)
    if args.name is not None:
        data["name"] = check_name(args.name, "--name")
    search_section = dict(data.get("search") or {})
    if args.num_samples is not None:
        search_section["num_samples"] = args.num_samples
    if args.max_concurrent is not None:
        search_section["max_concurrent"] = args.max_concurrent
    if search_section:
        data["search"] = search_section
    try:
        spec = sweep_spec_from_dict(data, Path(args.space).stem)
    except ConfigError as err:
        flags = {"search.num_samples": "--num-samples", "search.max_concurrent": "--max-concurrent"}
        if err.path in flags and getattr(args, flags[err.path][2:].replace("-", "_")) is not None:
            raise ConfigError("", f"{flags[err.path]}: {err.message}") from None
        raise err.located(args.space) from None
    check_backend_installed(spec.trial)
    storage = local_path(args.storage_path, "--storage-path").absolute()
    check_writable_dir(storage, "--storage-path")
    exp_dir = storage / spec.name
    if (exp_dir / "spec.yaml").exists():
        raise UsageError(
            f"{exp_dir} already holds a sweep: `aesweep resume {exp_dir}` continues it, "
            "or choose another --name"
        )
    _check_tracking(spec, exp_dir)
    note_dqn_settings(spec.trial)  # (after every refusal: a refused run says one line)
    if args.dashboard_host != "127.0.0.1":
        print(
            f"aesweep: warning: the Ray dashboard will listen on {args.dashboard_host}; anyone "
            "who can reach it and has the token can run code on this machine",
            file=sys.stderr,
        )

    auth.prepare_client(joining=bool(args.address))  # before Ray is imported
    from aesweep import cluster, search, sweep

    info = cluster.connect(args.address, args.dashboard_host)
    print(cluster.dashboard_help(info["dashboard_url"], info["token"]), flush=True)
    exp_dir = sweep.start_sweep(data, spec, storage, print)
    print(f"experiment folder: {exp_dir}", flush=True)
    journal = search.journal_file(exp_dir)
    note = f"   # a copy of {exp_dir / journal.name}" if journal.parent != exp_dir else ""
    if not spec.is_race:  # a race spec searches nothing: no studies
        print(f"optuna-dashboard {journal}   # the Optuna studies{note}", flush=True)
    with lease.hold(exp_dir, "run"):
        summary = sweep.run_experiment(exp_dir, print)
    _print_best(summary, exp_dir)
    return 0


def cmd_resume(args: argparse.Namespace) -> int:
    exp_dir = _experiment_dir(args.experiment).absolute()
    from aesweep import results

    spec = results.load_experiment_spec(exp_dir)
    check_backend_installed(spec.trial)
    _check_tracking(spec, exp_dir)
    # The lease comes first: while a driver lives, even one writing its last summary, the
    # answer is "it is driven", whatever the folder holds at this instant.
    with lease.hold(exp_dir, "resume"):  # refused, before Ray starts, while a driver lives
        scenarios = range(len(spec.scenarios))
        if spec.is_racing_search:  # its search is its race
            from aesweep.confirm import load_confirmation

            finished = bool((load_confirmation(exp_dir) or {}).get("finished"))
        else:
            finished = all(results.scenario_finished(spec, exp_dir, i) for i in scenarios)
        if finished and (exp_dir / "summary.json").exists():
            print(f"{exp_dir}: the sweep already finished; nothing to resume")
            return 0
        auth.prepare_client(joining=bool(args.address))  # before Ray is imported
        from aesweep import cluster, sweep

        info = cluster.connect(args.address)
        print(cluster.dashboard_help(info["dashboard_url"], info["token"]), flush=True)
        summary = sweep.run_experiment(exp_dir, print)
    _print_best(summary, exp_dir)
    return 0


CONFIRM_FLAGS = (
    "top",
    "round_seeds",
    "max_seeds",
    "seeds",
    "alpha",
    "delta",
    "metric",
    "episodes",
    "spending",
    "ceiling_seeds",
)


def cmd_confirm(args: argparse.Namespace) -> int:
    exp_dir = _experiment_dir(args.experiment).absolute()
    from aesweep import confirm, results

    # A bad folder or bad flags are refused before Ray starts.
    spec = results.load_experiment_spec(exp_dir)
    check_backend_installed(spec.trial)
    overrides = {k: getattr(args, k) for k in CONFIRM_FLAGS}
    if spec.is_racing_search:
        raise UsageError(
            f"{exp_dir} is a racing search: its search is the race; `aesweep resume "
            f"{exp_dir}` continues it"
        )
    try:
        confirm.require_baseline(spec)
    except ConfigError as err:
        raise UsageError(f"{exp_dir}: {err}") from None
    plan = confirm.load_plan(exp_dir)
    listed = None
    if args.candidates is not None:
        if plan is not None:
            raise UsageError(
                f"--candidates: {exp_dir / confirm.CONFIRM_DIR} already holds a race "
                f"({confirm.describe(plan)}); `aesweep confirm {exp_dir}` continues it, or "
                "move that folder away to race the listed candidates (on fresh seeds)"
            )
        if args.top is not None:
            raise UsageError("--top: --candidates names the candidates; give one of them")
        listed = confirm.listed_in_file(args.candidates, spec, results.summarize(exp_dir))
    if plan is None:  # a new race's flags, over the spec; a planned race's: check_continue
        confirm.settings(spec, overrides, None if listed is None else len(listed))
    if plan is not None:
        from aesweep.fingerprint import code_fingerprint

        try:
            confirm.check_continue(
                exp_dir,
                spec,
                plan,
                overrides,
                code_fingerprint(spec.trial.scenario.backend),
                adopting=args.adopt_code,
            )
        except results.SweepError as err:
            raise UsageError(str(err)) from None
    done = confirm.load_confirmation(exp_dir)
    given = any(v is not None for v in overrides.values())
    if done is not None and done.get("finished") and not given:
        what = confirm.describe(plan) if plan and confirm.is_race(done) else "confirm.json"
        print(f"{exp_dir}: the race already finished ({what})")
        _print_confirmed(done)
        return 0
    with lease.hold(exp_dir, "confirm"):  # refused while the sweep's driver lives
        if plan is None and not spec.is_race:
            note = _unfinished_search_note(spec, results.summarize(exp_dir))
            if note:
                print(f"aesweep: note: {note}", file=sys.stderr)
        auth.prepare_client(joining=bool(args.address))  # before Ray is imported
        from aesweep import cluster, sweep

        info = cluster.connect(args.address)
        print(cluster.dashboard_help(info["dashboard_url"], info["token"]), flush=True)
        summary = sweep.run_confirm(
            exp_dir, print, overrides, adopt_code=args.adopt_code, candidates_file=args.candidates
        )
    _print_best(summary, exp_dir)
    return 0


def _unfinished_search_note(spec: Any, summary: dict[str, Any]) -> str | None:
    """One line when the search did not finish: the race takes the trials finished so far."""
    from aesweep.results import DONE_STATUSES

    done = sum(summary["status_counts"].get(s, 0) for s in DONE_STATUSES)
    if done >= summary["planned_trials"]:
        return None
    return (
        f"the search finished {done} of its {summary['planned_trials']} planned trials "
        "(interrupted); the race takes its candidates from those finished so far. "
        "`aesweep resume` first finishes the search"
    )


def cmd_status(args: argparse.Namespace) -> int:
    exp_dir = _experiment_dir(args.experiment)
    from aesweep import results
    from aesweep.metrics import BOUND_NOTES

    summary = results.summarize(exp_dir)
    if summary["race_spec"] or summary.get("racing_search"):  # the race is the status
        from aesweep.confirm import load_confirmation

        confirmation = load_confirmation(exp_dir)
        if confirmation:
            _print_confirmed(confirmation)
        else:
            what = "racing search" if summary.get("racing_search") else "race"
            print(f"{what} {summary['name']}: not started yet")
        return 0
    objective = summary["objective"][0]["metric"]
    header = (
        f"{'trial':<14}{'status':<13}{'phase':<12}{'episodes':>11}{'left':>12}"
        f"{objective:>26}{results.paired_column({}, objective)[0]:>24}  params"
    )
    print(header)
    bounds = set()
    for b in summary["baselines"]:  # the paired baseline of each scenario first
        value = (
            results.format_metric(b, objective) if b["metrics"].get(objective) is not None else "-"
        )
        left = format_duration(b["time_left_s"]) if b["time_left_s"] is not None else "-"
        print(
            f"{'baseline-s' + str(b['scenario']):<14}{b['status']:<13}{b['phase'] or '-':<12}"
            f"{_episodes(b):>11}{left:>12}"
            f"{value:>26}{'':>24}  σ_env={b['obs_noise_std']:g}"
            + (" (cached)" if b.get("cache_hit") else "")
        )
    for t in summary["trials"]:
        mark = results.figure_mark(t)
        value = results.format_metric(t, objective) + mark
        gain = results.paired_column(t, objective)[1]
        if t.get("gain"):
            gain += mark
            if objective in results.E2T_OBJECTIVES:
                bounds.add(t["gain"]["bound"])
        params = ", ".join(f"{k}={_short(v)}" for k, v in t["params"].items())
        left = format_duration(t["time_left_s"]) if t["time_left_s"] is not None else "-"
        print(
            f"{t['trial_id']:<14}{t['status']:<13}{t['phase']:<12}{_episodes(t):>11}{left:>12}"
            f"{value:>26}{gain:>24}  {params}"
        )
    print(results.progress_line(summary))
    eta = results.sweep_time_left(summary)
    if eta is not None:
        print(
            f"time left: {format_duration(eta)} (from each trial's env steps and episode lengths)"
        )
    if summary["status_counts"].get("INTERRUPTED"):
        print(
            f"interrupted: no driver runs this sweep now; `aesweep resume {exp_dir}` continues it"
        )
    from aesweep.confirm import load_confirmation

    confirmation = load_confirmation(exp_dir)
    if confirmation:
        _print_confirmed(confirmation)
    print(
        "> N: not reached within the budget of N episodes; (running), (stopped), (failed), "
        "(interrupted):"
    )
    print("  figures from a trial's last report, before the end of its budget")
    for bound in sorted(bounds & set(BOUND_NOTES)):
        print(BOUND_NOTES[bound])
    return 0


def _episodes(row: dict[str, Any]) -> str:
    """``180/300``: episodes every seed finished, of the budget."""
    return f"{row['episodes'] or 0}/{row['budget_episodes']}"


def _short(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def cmd_export(args: argparse.Namespace) -> int:
    import json

    import yaml

    exp_dir = _experiment_dir(args.experiment)
    out = local_path(args.out, "--out") if args.out else None
    if out is not None:  # before anything is read or said
        if out.is_dir():
            raise UsageError(f"--out {out}: is a folder; give a file name")
        check_writable_dir(out.parent, "--out", given=out)
    from aesweep import results

    spec = results.load_experiment_spec(exp_dir)
    summary = results.summarize(exp_dir)
    ranked = results.ranked_trials(spec, summary["trials"])
    from aesweep.confirm import best_choice, is_race, load_confirmation

    confirmation = load_confirmation(exp_dir)
    if (
        (summary["race_spec"] or summary["racing_search"])
        and is_race(confirmation)
        and confirmation
    ):
        ranked = [c for c in confirmation["candidates"] if c["seeds"]]  # raced as given
    note = ""
    if is_race(confirmation) and confirmation and confirmation["candidates"]:
        # The race's best first, then the other raced configs not decided worse (the
        # race's order), then the unraced; those decided worse or failed go last.
        order = [c["trial_id"] for c in confirmation["candidates"]]
        best_id = (confirmation.get("best") or {}).get("trial_id")
        verdict = {c["trial_id"]: c["verdict"] for c in confirmation["candidates"]}

        def place(t: dict[str, Any]) -> tuple[int, int]:
            tid = t["trial_id"]
            if tid == best_id:
                return (0, 0)
            if verdict.get(tid) in ("worse", "failed"):
                return (3, order.index(tid))
            return (1, order.index(tid)) if tid in order else (2, 0)

        ranked.sort(key=place)
        if confirmation["best"] is not None:
            best = confirmation["best"]
            extra = ", marginal" if best.get("marginal") else ""
            note = f" (decided better than the baseline{extra})"
        else:  # as best.yaml: the baseline, not the winner's-curse pick of largest mean Δ
            choice = best_choice(spec, confirmation, None)
            assert choice is not None  # a race always has one
            ranked.insert(0, {"trial_id": "baseline", "trial_config": choice.config})
            state = "in the race" if confirmation["finished"] else "so far"
            note = f" (the baseline config: no candidate decided better than it {state})"
            print(f"aesweep: note: {note.strip(' ()')}", file=sys.stderr)
    ranked = ranked[: args.top]
    if not ranked:
        raise UsageError(f"{exp_dir}: no finished trial to export yet")
    configs = [t["trial_config"] for t in ranked]
    decided = {c["trial_id"]: c["verdict"] for c in (confirmation or {}).get("candidates", [])}

    def decision(trial_id: str) -> str | None:
        """The race's verdict on it (None: not raced; the baseline: what best.yaml says)."""
        if trial_id == "baseline":
            return "no candidate decided better"
        return decided.get(trial_id)

    if args.format == "json" and args.top == 1:
        text = json.dumps(configs[0], indent=1) + "\n"  # a config file, as best.yaml
    elif args.format == "json":  # several: which is which, in what order, and why
        entries = [
            {
                "rank": rank,
                "trial_id": t["trial_id"],
                "decision": decision(t["trial_id"]),
                "config": t["trial_config"],
            }
            for rank, t in enumerate(ranked, 1)
        ]
        text = json.dumps({"sweep": spec.name, "configs": entries}, indent=1) + "\n"
    elif args.top == 1:
        text = f"# {ranked[0]['trial_id']} of sweep {spec.name!r}{note}\n" + yaml.safe_dump(
            configs[0], sort_keys=False
        )
    else:  # one document per config, each headed by its rank, trial and decision
        documents = []
        for rank, t in enumerate(ranked, 1):
            decided_as = decision(t["trial_id"])
            said = f" ({decided_as})" if decided_as else ""
            head = f"# rank {rank}: {t['trial_id']} of sweep {spec.name!r}{said}\n"
            documents.append(head + yaml.safe_dump(t["trial_config"], sort_keys=False))
        text = "---\n".join(documents)
    if out is not None:
        from aesweep.jsonio import write_text_atomic

        write_text_atomic(out, text)
        print(f"wrote {len(configs)} config(s) to {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    exp_dir = _experiment_dir(args.experiment)
    out = local_path(args.out, "--out") if args.out else exp_dir / "report"
    check_writable_dir(out, "--out")
    from aesweep.report import build_report

    names = build_report(exp_dir, out, top=args.top)
    plots = sum(name.endswith(".png") for name in names)
    print(f"wrote {out / 'report.md'} and {plots} plots")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors in aesweep's one line (it prints its usage first)."""

    def error(self, message: str) -> NoReturn:
        _fail(2, f"{message} (see `{self.prog} --help`)")


def build_parser() -> argparse.ArgumentParser:
    from aesweep import __version__

    parser = _Parser(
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

    validate = sub.add_parser("validate", help="check a trial config or sweep spec, print it")
    validate.add_argument("config", help="trial config or sweep spec YAML")
    validate.set_defaults(func=cmd_validate)

    run = sub.add_parser("run", help="run a sweep on Ray Tune with Optuna")
    run.add_argument("space", help="sweep spec YAML (a trial config plus space, search, ...)")
    run.add_argument(
        "--storage-path",
        default="aesweep_results",
        help="results folder (default: ./aesweep_results); DIR/NAME holds the sweep",
    )
    run.add_argument("--name", help="experiment name (default: the spec's name or file name)")
    run.add_argument("--address", help="join this Ray cluster instead of starting one")
    run.add_argument("--num-samples", type=int, help="override search.num_samples")
    run.add_argument("--max-concurrent", type=int, help="override search.max_concurrent")
    run.add_argument(
        "--dashboard-host",
        default="127.0.0.1",
        help="where the local Ray dashboard listens (default 127.0.0.1; others warn)",
    )
    run.set_defaults(func=cmd_run)

    resume = sub.add_parser("resume", help="continue an interrupted sweep")
    resume.add_argument("experiment", help="DIR/NAME of the sweep")
    resume.add_argument("--address", help="join this Ray cluster instead of starting one")
    resume.set_defaults(func=cmd_resume)

    confirm_parser = sub.add_parser(
        "confirm",
        help="race the top configs against the paired baseline on fresh seeds to a decision",
    )
    confirm_parser.add_argument("experiment", help="DIR/NAME of a finished sweep")
    confirm_parser.add_argument("--top", type=int, help="configs per scenario (default 3)")
    confirm_parser.add_argument("--round-seeds", type=int, help="fresh seeds per round (default 8)")
    confirm_parser.add_argument(
        "--max-seeds",
        type=int,
        help="seeds per candidate at most (default 64); on a race begun with a higher "
        "ceiling-seeds, more than before extends it",
    )
    confirm_parser.add_argument(
        "--seeds", type=int, help="a fixed design instead: one round of this many seeds"
    )
    confirm_parser.add_argument(
        "--alpha", type=float, help="error rate over all candidates (default 0.05)"
    )
    confirm_parser.add_argument(
        "--delta", type=float, help="equivalence margin, in the metric's units (default 20)"
    )
    confirm_parser.add_argument("--metric", help="the race metric (default auc)")
    confirm_parser.add_argument(
        "--episodes", type=int, help="episodes per seed (default: the sweep's budget)"
    )
    confirm_parser.add_argument(
        "--candidates",
        metavar="FILE",
        help="race these instead of the search's top: a YAML file whose `candidates:` lists "
        "trial ids of the sweep and configs (mappings of dotted paths, as in a race spec)",
    )
    confirm_parser.add_argument(
        "--ceiling-seeds",
        type=int,
        help="spend α over this many seeds (default: max-seeds): a race started so can "
        "later be extended with --max-seeds up to it",
    )
    confirm_parser.add_argument(
        "--spending",
        help="how each candidate's α is shared over the looks: obrien-fleming, pocock or "
        "hsd:<gamma> (default hsd:-4, chosen by simulation: docs/race.md)",
    )
    confirm_parser.add_argument(
        "--adopt-code",
        action="store_true",
        help="continue a race under other code: first run a kept run again, and go on "
        "only if its numbers come out the same as stored",
    )
    confirm_parser.add_argument("--address", help="join this Ray cluster instead of starting one")
    confirm_parser.set_defaults(func=cmd_confirm)

    status = sub.add_parser("status", help="a table of a sweep's trials (also while it runs)")
    status.add_argument("experiment", help="DIR/NAME of the sweep")
    status.set_defaults(func=cmd_status)

    export = sub.add_parser("export", help="the best (or top N) configs as trial configs")
    export.add_argument("experiment", help="DIR/NAME of the sweep")
    export.add_argument("--out", help="file to write (default: standard output)")
    export.add_argument("--format", choices=("yaml", "json"), default="yaml")
    export.add_argument("--top", type=int, default=1, help="how many configs (default 1)")
    export.set_defaults(func=cmd_export)

    report = sub.add_parser("report", help="plots and a results table (also while it runs)")
    report.add_argument("experiment", help="DIR/NAME of the sweep")
    report.add_argument("--out", help="folder for report.md and PNGs (default DIR/NAME/report)")
    report.add_argument("--top", type=int, default=5, help="configs per plot (default 5)")
    report.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for flag in ("episodes", "threads", "num_samples", "max_concurrent", "top"):
        value = getattr(args, flag, None)
        if value is not None and value < 1:
            _fail(2, f"--{flag.replace('_', '-')}: must be >= 1, got {value}")
    try:
        failpoints.check_environment()
        code = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below
        return code
    except BrokenPipeError:
        # The reader went away (`aesweep status DIR | head`): stop quietly, as Unix tools
        # do, with SIGPIPE's exit status; nothing may write to the closed pipe again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except (ConfigError, UsageError, StoreError, lease.LeaseHeld, failpoints.FailpointError) as err:
        _fail(2, str(err))
    except OSError as err:  # a full disk, an unwritable folder, a store gone: say which
        text = f"{err.strerror or err}: {err.filename}" if err.filename else str(err)
        _fail(1, " ".join(text.split()))  # one line (S3 errors come in several)
    except KeyboardInterrupt:
        _fail(130, "interrupted")
    except SweepInterrupted as err:
        _fail(130, str(err))
    except SweepError as err:
        _fail(1, str(err))
    except Exception as err:
        if os.environ.get("AESWEEP_DEBUG"):
            raise
        _fail(1, f"{type(err).__name__}: {err}")


if __name__ == "__main__":
    raise SystemExit(main())
