"""`aesweep report`: plots and a Markdown table from a sweep folder (running or finished).

Reads only files (no Ray): each finished trial's full result from its final checkpoint,
the baselines from the cache, the Optuna study from its journal.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt
import numpy as np

from aesweep import results
from aesweep.metrics import aggregate, early_return, format_stat, moving_average
from aesweep.seeding import stream


def _final_result(exp_dir: Path, trial: dict[str, Any]) -> dict[str, Any] | None:
    folder = results.scenario_folder(exp_dir, trial["scenario"])
    dirs = [p for p in folder.glob(f"*_{trial['trial_id']}_*") if p.is_dir()]
    files = sorted(f for d in dirs for f in d.glob(f"checkpoint_*/{results.RESULT_FILE}"))
    return json.loads(files[-1].read_text()) if files else None


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _label(trial: dict[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={_short(v)}" for k, v in trial["params"].items())


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a 95 % normal band (1.96 standard errors)."""
    n = min(len(c) for c in curves)
    stack = np.stack([c[:n] for c in curves])
    mean = np.nanmean(stack, axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    half = 1.96 * np.nanstd(stack, axis=0, ddof=1) / np.sqrt(len(curves))
    return mean, mean - half, mean + half


def build_report(exp_dir: Path, out_dir: Path, top: int = 5) -> Path:
    """Write PNG plots and report.md into ``out_dir``; return the report's path."""
    spec = results.load_experiment_spec(exp_dir)
    summary = results.summarize(exp_dir)
    cache = results.BaselineCache(exp_dir.parent / "baselines")
    out_dir.mkdir(parents=True, exist_ok=True)
    ranked = results.ranked_trials(spec, summary["trials"])
    full = {t["trial_id"]: r for t in ranked if (r := _final_result(exp_dir, t)) is not None}
    window = spec.trial.metrics.window
    plots: list[tuple[str, str]] = []
    baselines = {
        index: cache.get(results.baseline_key(spec.scenario_trial(sigma)))
        for index, sigma in enumerate(spec.scenarios)
    }

    for index, sigma in enumerate(spec.scenarios):
        shown = [t for t in ranked if t["scenario"] == index and t["trial_id"] in full][:top]
        baseline = baselines[index]
        arms = [(_label(t), full[t["trial_id"]]) for t in shown]
        if baseline is not None:
            arms.append(("baseline", baseline))
        if not arms:
            continue
        suffix = f"scenario{index}"
        for kind, title in (("returns", "moving average of return"), ("losses", "DQN TD loss")):
            fig, ax = plt.subplots(figsize=(8, 4.5))
            for name, result in arms:
                series = result["per_seed"][kind]
                curves = [
                    moving_average(np.asarray(s, dtype=float), min(window, len(s)))
                    if kind == "returns"
                    else np.asarray([np.nan if v is None else v for v in s], dtype=float)
                    for s in series
                ]
                mean, low, high = _band(curves)
                x = np.arange(1, len(mean) + 1)
                is_base = name == "baseline"
                (line,) = ax.plot(
                    x,
                    mean,
                    label=name,
                    color="black" if is_base else None,
                    linestyle="--" if is_base else "-",
                )
                ax.fill_between(x, low, high, alpha=0.15, color=line.get_color())
            if kind == "returns":
                ax.axhline(spec.trial.metrics.threshold, color="grey", linewidth=0.8)
            else:
                ax.set_yscale("log")
            ax.set_xlabel("episode")
            ax.set_ylabel(title)
            ax.set_title(f"σ_env = {sigma:g}: {title} (mean over seeds, 95 % band)")
            ax.legend(fontsize=7)
            name = f"{kind}_{suffix}.png"
            _save(fig, out_dir / name)
            plots.append((f"σ_env = {sigma:g}: {title}", name))

        # Episodes to threshold per config, one dot per seed, with the baseline.
        fig, ax = plt.subplots(figsize=(8, 4))
        for i, (_, result) in enumerate(arms):
            values = result["per_seed"]["episodes_to_threshold"]
            jitter = np.linspace(-0.15, 0.15, len(values))
            ax.scatter(np.full(len(values), i) + jitter, values, s=18)
        ax.set_xticks(range(len(arms)), [n for n, _ in arms], rotation=20, fontsize=7)
        ax.set_ylabel("episodes to threshold (censored at budget)")
        ax.set_title(f"σ_env = {sigma:g}: episodes to threshold per seed")
        name = f"episodes_to_threshold_{suffix}.png"
        _save(fig, out_dir / name)
        plots.append((f"σ_env = {sigma:g}: episodes to threshold", name))

    # Autoencoder losses per trial.
    with_ae = [(t, full[t["trial_id"]]) for t in ranked if full.get(t["trial_id"], {}).get("ae")]
    if with_ae:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for t, result in with_ae[:top]:
            ae = result["ae"]
            steps = np.asarray(ae["eval_steps"][0])
            ax.plot(steps, ae["val_loss"][0], label=f"{_label(t)} (val)")
            ax.plot(steps, ae["train_loss"][0], linestyle=":", label=f"{_label(t)} (train)")
        ax.set_yscale("log")
        ax.set_xlabel("autoencoder step")
        ax.set_ylabel("loss (seed 0)")
        ax.set_title("autoencoder training and validation loss")
        ax.legend(fontsize=6)
        _save(fig, out_dir / "autoencoder_loss.png")
        plots.append(("autoencoder losses", "autoencoder_loss.png"))

    plots += _optuna_plots(exp_dir, spec, out_dir)
    report = out_dir / "report.md"
    early = _early_advantage(spec, ranked, full, baselines)
    report.write_text(_markdown(spec, summary, ranked, full, plots, early))
    return report


def _optuna_plots(exp_dir: Path, spec: Any, out_dir: Path) -> list[tuple[str, str]]:
    import optuna
    from optuna.storages.journal import JournalFileBackend

    journal = exp_dir / results.JOURNAL_FILE
    if not journal.exists():
        return []
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    out = []
    # Optuna's default importance evaluator (PED-ANOVA) ranks params by how they reach
    # *low* target values, so a maximised objective is negated.
    sign = 1.0 if spec.objectives[0].mode == "min" else -1.0
    for index in range(len(spec.scenarios)):
        try:
            study = optuna.load_study(study_name=f"{spec.name}.scenario-{index}", storage=storage)
        except KeyError:
            continue
        done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        if not done:
            continue
        values = [t.values[0] for t in done]
        accumulate = np.minimum if spec.objectives[0].mode == "min" else np.maximum
        best = accumulate.accumulate(values)
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.scatter([t.number for t in done], values, s=16, label="trial")
        ax.step([t.number for t in done], best, where="post", color="black", label="best so far")
        ax.set_xlabel("Optuna trial")
        ax.set_ylabel(spec.objectives[0].metric)
        ax.set_title(f"optimisation history, scenario {index}")
        ax.legend()
        name = f"optuna_history_scenario{index}.png"
        _save(fig, out_dir / name)
        out.append((f"Optuna optimisation history, scenario {index}", name))
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator")
                importances = optuna.importance.get_param_importances(
                    study, target=lambda t: sign * t.values[0]
                )
        except (RuntimeError, ValueError, ZeroDivisionError):
            importances = {}
        if importances:
            fig, ax = plt.subplots(figsize=(7, 3))
            ax.barh(list(importances), list(importances.values()))
            ax.set_xlabel("importance (Optuna's default evaluator, PED-ANOVA)")
            ax.set_title(f"parameter importances, scenario {index}")
            name = f"optuna_importance_scenario{index}.png"
            _save(fig, out_dir / name)
            out.append((f"Optuna parameter importances, scenario {index}", name))
    return out


def _early_advantage(
    spec: Any,
    ranked: list[dict[str, Any]],
    full: dict[str, dict[str, Any]],
    baselines: dict[int, dict[str, Any] | None],
) -> dict[str, dict[str, Any]]:
    """Per trial: augmented minus baseline mean return over the first quarter of the
    budget, paired by seed, aggregated (IQM and its CI). The paper's claim is about
    this early part of the curve."""
    episodes = max(1, spec.trial.budget.episodes // 4)
    out = {}
    for t in ranked:
        result, baseline = full.get(t["trial_id"]), baselines.get(t["scenario"])
        if result is None or baseline is None:
            continue
        pairs = zip(result["per_seed"]["returns"], baseline["per_seed"]["returns"], strict=True)
        diffs = [early_return(a, episodes) - early_return(b, episodes) for a, b in pairs]
        out[t["trial_id"]] = aggregate(diffs, stream(spec.trial.seed, "bootstrap"))
    return out


def _markdown(
    spec: Any,
    summary: dict[str, Any],
    ranked: list[dict[str, Any]],
    full: dict[str, dict[str, Any]],
    plots: list[tuple[str, str]],
    early: dict[str, dict[str, Any]],
) -> str:
    lines = [f"# Sweep `{spec.name}`", ""]
    running = summary["num_trials"] - len(ranked)
    counts = ", ".join(f"{n} {s.lower()}" for s, n in sorted(summary["status_counts"].items()))
    lines.append(
        f"{summary['num_trials']} trials ({counts})"
        + (f"; {running} not finished are left out" if running else "")
        + f". Objective: {spec.objectives[0].mode} {spec.objectives[0].metric}. "
        "IQM over seeds with its 95 % bootstrap CI; gain = baseline episodes to threshold / "
        "augmented, per seed; early Δ = augmented minus baseline mean return over the first "
        f"{max(1, spec.trial.budget.episodes // 4)} episodes, per seed."
    )
    lines += [
        "",
        "| rank | σ_env | config | episodes to threshold | gain | P(improvement) "
        "| early Δ return | final return | eval return |",
        "|---:|---:|---|---|---|---:|---|---:|---:|",
    ]
    for rank, t in enumerate(ranked, 1):
        gain = t.get("gain") or {}
        m = t["metrics"]
        result = full.get(t["trial_id"])
        if result is not None:
            e2t = format_stat(result["aggregate"]["episodes_to_threshold"])
        else:
            e2t = _num(m.get("episodes_to_threshold"))
        lines.append(
            f"| {rank} | {t['obs_noise_std']:g} | {_label(t)} | {e2t} | {format_stat(gain, 2)} | "
            f"{_num(gain.get('probability_of_improvement'), 2)} | "
            f"{format_stat(early.get(t['trial_id']))} | {_num(m.get('final_return'))} | "
            f"{_num(m.get('eval_return'))} |"
        )
    for b in summary["baselines"]:
        agg = b.get("aggregate") or {}
        lines.append(
            f"| base | {b['obs_noise_std']:g} | baseline DQN "
            f"| {format_stat(agg.get('episodes_to_threshold'))} | | | "
            f"| {format_stat(agg.get('final_return'))} | {format_stat(agg.get('eval_return'))} |"
        )
    lines.append("")
    for title, name in plots:
        lines += [f"## {title}", "", f"![{title}]({name})", ""]
    return "\n".join(lines)


def _num(value: Any, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
