"""`aesweep report`: plots and a Markdown table from a sweep folder (running or finished).

Reads only files (no Ray): each finished trial's full result from its final checkpoint,
the baselines from the cache, the Optuna study from its journal. Figures are honest
about censoring (a seed that never reached the threshold is marked, not plotted as a
result) and about scale (loss bands on a log axis are computed in log space).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.ticker import LogLocator, MaxNLocator

from aesweep import results
from aesweep.confirm import (
    bounds_text,
    family_size,
    is_race,
    level_text,
    load_confirmation,
    load_plan,
    load_rounds,
    pooled,
    verdict_text,
)
from aesweep.jsonio import json_safe, write_text_atomic
from aesweep.metrics import (
    BOUND_NOTES,
    FEW_SEEDS_NOTE,
    MIN_CI_SEEDS,
    aggregate,
    compare_results,
    early_return,
    format_gain,
    format_number,
    format_stat,
    iqm,
    moving_average,
)
from aesweep.seeding import stream
from aesweep.store import AnyPath, local_copy, local_folder

Arm = tuple[str, dict[str, Any]]


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _label(trial: dict[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={_short(v)}" for k, v in trial["params"].items())


def _race_label(row: dict[str, Any], full: bool = True) -> str:
    """A raced config: a race spec's candidate by its name (and params, in tables), a
    searched one by its params."""
    if row.get("source") != "spec":
        return _label(row)
    return f"{row['trial_id']}: {_label(row)}" if full else str(row["trial_id"])


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


# ---------------------------------------------------------------------------
# Bands over seeds


def _stack(curves: list[np.ndarray]) -> np.ndarray:
    """Seeds' curves as rows, cut to the shortest."""
    n = min(len(c) for c in curves)
    return np.stack([np.asarray(c[:n], dtype=np.float64) for c in curves])


def _mean_and_half(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column: mean of the finite values and 1.96 standard errors (0 below two).

    NaN where a column has no finite value, without numpy's empty-slice warnings.
    """
    finite = np.isfinite(stack)
    count = finite.sum(axis=0)
    values = np.where(finite, stack, 0.0)
    mean = np.divide(values.sum(axis=0), count, out=np.full(count.shape, np.nan), where=count > 0)
    dev = np.where(finite, stack - mean, 0.0)
    var = np.divide((dev**2).sum(axis=0), count - 1, out=np.zeros(count.shape), where=count > 1)
    half = 1.96 * np.sqrt(np.divide(var, count, out=np.zeros(count.shape), where=count > 0))
    return mean, half


def _band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a 95 % normal band (1.96 standard errors)."""
    mean, half = _mean_and_half(_stack(curves))
    return mean, mean - half, mean + half


def _log_band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geometric mean over seeds and its 95 % band, both computed in log space.

    For a log axis: the band is positive by construction (no streak down to zero), and
    non-positive values (no learning step yet) are left out rather than plotted.
    """
    stack = _stack(curves)
    positive = stack > 0
    logs = np.where(positive, np.log(np.where(positive, stack, 1.0)), np.nan)
    mean, half = _mean_and_half(logs)
    return np.exp(mean), np.exp(mean - half), np.exp(mean + half)


def _curves(result: dict[str, Any], kind: str, window: int) -> list[np.ndarray]:
    """Per seed: the moving average of returns, or the TD loss per episode."""
    series = [s for s in result["per_seed"][kind] if len(s)]
    if kind == "returns":
        return [moving_average(np.asarray(s, dtype=float), min(window, len(s))) for s in series]
    return [np.asarray([np.nan if v is None else v for v in s], dtype=float) for s in series]


# ---------------------------------------------------------------------------
# Plots


def _curve_plot(arms: list[Arm], kind: str, sigma: float, spec: Any, path: Path) -> str:
    """Returns (linear, mean ± band) or TD losses (log, geometric mean ± band); the title."""
    is_loss = kind == "losses"
    title = "DQN TD loss" if is_loss else "moving average of return"
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, result in arms:
        curves = _curves(result, kind, spec.trial.metrics.window)
        if not curves or min(len(c) for c in curves) == 0:
            continue
        mean, low, high = (_log_band if is_loss else _band)(curves)
        x = np.arange(1, len(mean) + 1)
        is_base = name == "baseline"
        (line,) = ax.plot(
            x,
            mean,
            label=name,
            color="black" if is_base else None,
            linestyle="--" if is_base else "-",
        )
        ax.fill_between(x, low, high, alpha=0.15, color=line.get_color(), linewidth=0)
    if is_loss:
        ax.set_yscale("log")
        how = "geometric mean over seeds, 95 % band in log space"
    else:
        ax.axhline(spec.trial.metrics.threshold, color="grey", linewidth=0.8)
        how = "mean over seeds, 95 % band"
    ax.set_xlabel("episode")
    ax.set_ylabel(title)
    ax.set_title(f"σ_env = {sigma:g}: {title} ({how})", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    _save(fig, path)
    return title


def _e2t_plot(arms: list[Arm], sigma: float, path: Path) -> None:
    """Episodes to threshold per seed; seeds that never reached it drawn apart, at N + 1."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, (name, result) in enumerate(arms):
        values = np.asarray(result["per_seed"]["episodes_to_threshold"], dtype=float)
        reached = np.asarray(result["per_seed"]["reached"], dtype=bool)
        x = i + np.linspace(-0.15, 0.15, len(values))
        color = "black" if name == "baseline" else f"C{i % 10}"
        ax.scatter(x[reached], values[reached], s=18, color=color)
        ax.scatter(x[~reached], values[~reached], s=24, marker="x", color=color)
    ax.set_xticks(range(len(arms)), [n for n, _ in arms], rotation=20, fontsize=7)
    ax.set_ylabel("episodes to threshold")
    ax.legend(
        handles=[
            Line2D([], [], marker="o", linestyle="", color="grey", label="reached"),
            Line2D([], [], marker="x", linestyle="", color="grey", label="not reached (at N + 1)"),
        ],
        fontsize=7,
    )
    ax.set_title(f"σ_env = {sigma:g}: episodes to threshold per seed")
    _save(fig, path)


def _ae_plot(with_ae: list[tuple[dict[str, Any], dict[str, Any]]], path: Path) -> None:
    """AE losses of seed 0, one colour per config.

    Left, the total (solid validation, dotted training); then the validation loss's two
    terms apart, the reconstruction error and ‖J‖²_F before λ weights it, so a λ that
    hardly moves the total can be seen to move (or not move) the Jacobian.
    """
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    total, recon, contractive = axes
    handles = []
    for i, (t, result) in enumerate(with_ae):
        ae, color = result["ae"], f"C{i % 10}"
        steps = np.asarray(ae["eval_steps"][0])
        total.plot(steps, ae["val_loss"][0], color=color)
        total.plot(steps, ae["train_loss"][0], color=color, linestyle=":")
        if "val_reconstruction" in ae:  # older results record only the total
            recon.plot(steps, ae["val_reconstruction"][0], color=color)
            contractive.plot(steps, ae["val_contractive"][0], color=color)
        handles.append(Line2D([], [], color=color, label=_label(t)))
    handles += [
        Line2D([], [], color="grey", label="validation (solid)"),
        Line2D([], [], color="grey", linestyle=":", label="training (dotted)"),
    ]
    titles = (
        "total: reconstruction + λ·‖J‖²",
        "validation reconstruction error",
        "validation ‖J‖²_F (unweighted)",
    )
    for ax, title in zip(axes, titles, strict=True):
        ax.set_yscale("log")
        ax.set_xlabel("autoencoder step")
        ax.set_title(title, fontsize=9)
    total.set_ylabel("seed 0")
    total.legend(handles=handles, fontsize=6)
    _save(fig, path)


def _baseline_levels(metric: str, baseline: dict[str, Any] | None, budgets: list[int]) -> dict:
    """The baseline's level of ``metric`` at each budget a trial ended at (ASHA stops some
    early, and AUC over 150 episodes is not comparable with AUC over 600): {episodes: y}."""
    if metric in ("gain", "auc_delta"):  # paired: equal to the baseline means 1 or 0
        return {0: 1.0 if metric == "gain" else 0.0}
    if metric != "auc" or baseline is None:
        return {}
    returns = baseline["per_seed"]["returns"]
    return {n: iqm([float(np.mean(r[:n])) for r in returns]) for n in budgets}


def _slice_plot(
    spec: Any,
    trials: list[dict[str, Any]],
    baseline: dict[str, Any] | None,
    sigma: float,
    path: Path,
) -> bool:
    """The objective against each searched parameter, one panel each, coloured by the
    number of episodes a trial ran (where ASHA stopped it), with the baseline's level at
    each of those budgets. False when there is nothing to plot."""
    metric = spec.objectives[0].metric
    params = [p for p in spec.space if p.type != "grid" or len(p.values) > 1]
    points = [
        (t, y)
        for t in trials
        if t["status"] == "TERMINATED"
        and t.get("episodes")
        and (y := results.metric_value(t, metric)) is not None
    ]
    if not params or not points:
        return False
    budgets = sorted({int(t["episodes"]) for t, _ in points})
    palette = plt.get_cmap("viridis", len(budgets)) if len(budgets) > 10 else None
    colour = {n: palette(i) if palette else f"C{i}" for i, n in enumerate(budgets)}
    levels = _baseline_levels(metric, baseline, budgets)
    columns = min(len(params), 2)
    rows = -(-len(params) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6 * columns, 3.6 * rows), squeeze=False)
    for ax, param in zip(axes.flat, params, strict=False):
        # A trial without this parameter (a space edited after the sweep) is left out.
        shown = [(t, y) for t, y in points if t["params"].get(param.path) is not None]
        values = [t["params"][param.path] for t, _ in shown]
        if param.type in ("choice", "grid"):
            names = [str(v) for v in param.values]
            names += sorted({str(v) for v in values} - set(names))
            # Spread the points of one category a little, the same way every time.
            x = [names.index(str(v)) + 0.25 * ((i * 0.618) % 1 - 0.5) for i, v in enumerate(values)]
            ax.set_xticks(range(len(names)), names)
        else:
            x = [float(v) for v in values]
            if param.log:
                ax.set_xscale("log")
                # A decade per tick at most, labels slanted: 1e-6 ... 1e-1 side by side
                # overlapped in a narrow panel.
                ax.xaxis.set_major_locator(LogLocator(base=10, numticks=5))
                ax.tick_params(axis="x", labelrotation=30)
            elif param.type == "int":
                ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # no 4.25 latents
        dots = [colour[int(t["episodes"])] for t, _ in shown]
        ax.scatter(x, [y for _, y in shown], s=18, c=dots)
        for n, level in levels.items():
            ax.axhline(level, color=colour.get(n, "black"), linestyle="--", linewidth=1)
        ax.set_xlabel(param.path)
        ax.set_ylabel(_HEADERS.get(metric, metric))
    for ax in list(axes.flat)[len(params) :]:
        ax.axis("off")
    handles = [
        Line2D([], [], marker="o", linestyle="", color=colour[n], label=f"ran {n} episodes")
        for n in budgets
    ]
    if levels:
        handles.append(Line2D([], [], color="grey", linestyle="--", label="baseline, same budget"))
    axes.flat[0].legend(handles=handles, fontsize=7)
    fig.suptitle(f"σ_env = {sigma:g}: {_HEADERS.get(metric, metric)} against each parameter")
    _save(fig, path)
    return True


def _per_seed_record(result: dict[str, Any]) -> dict[str, Any]:
    """What a finished arm's result holds per seed, small enough to commit."""
    per_seed = result["per_seed"]
    record: dict[str, Any] = {
        "seeds": result["seeds"],
        "returns": [[round(float(x), 1) for x in r] for r in per_seed["returns"]],
        "episode_steps": per_seed["episode_steps"],
        **{m: per_seed[m] for m in ("episodes_to_threshold", "auc", "final_return")},
        "wall_s": result.get("timing", {}).get("wall_s"),
    }
    ae = result.get("ae")
    if ae and "best_step" in ae:
        at_best = [e.index(b) for e, b in zip(ae["eval_steps"], ae["best_step"], strict=True)]

        def best(curve: str) -> list[float] | None:
            if curve not in ae:  # older results record only the total
                return None
            return [c[i] for c, i in zip(ae[curve], at_best, strict=True)]

        record["ae"] = {
            "best_step": ae["best_step"],
            "steps": ae["steps"],
            "val_loss": best("val_loss"),
            "val_reconstruction": best("val_reconstruction"),
            "val_contractive": best("val_contractive"),
        }
    return record


def _trial_data(
    summary: dict[str, Any],
    full: dict[str, dict[str, Any]],
    baselines: dict[int, dict[str, Any] | None],
) -> dict[str, Any]:
    """Every trial's parameters, outcome and (when finished) per-seed returns, and the
    baselines': the data behind the report, without checkpoints."""
    trials = []
    for t in summary["trials"]:
        row = {
            k: t.get(k)
            for k in ("trial_id", "scenario", "params", "status", "episodes", "finished_budget")
        }
        row["metrics"] = t.get("metrics")
        if t["trial_id"] in full:
            row["per_seed"] = _per_seed_record(full[t["trial_id"]])
        trials.append(row)
    return {
        "name": summary["name"],
        "trials": trials,
        "baselines": {
            str(index): _per_seed_record(b) for index, b in baselines.items() if b is not None
        },
    }


def build_report(exp_dir: AnyPath, out: AnyPath, top: int = 5) -> list[str]:
    """Write PNG plots and report.md into ``out`` (a folder, local or in a store).

    Returns the names written. In a store the files are uploaded once all are made.
    """
    with local_folder(out) as out_dir:
        _build_report(exp_dir, out_dir, top)
        return sorted(p.name for p in out_dir.iterdir())


def _build_report(exp_dir: AnyPath, out_dir: Path, top: int) -> None:
    spec = results.load_experiment_spec(exp_dir)
    summary = results.summarize(exp_dir)
    cache = results.BaselineCache(exp_dir.parent / "baselines")
    # A trial that repeats another's config (duplicate_of) has its numbers: shown once.
    ranked = [
        t for t in results.ranked_trials(spec, summary["trials"]) if not t.get("duplicate_of")
    ]
    full = {t["trial_id"]: r for t in ranked if (r := results.final_result(exp_dir, t)) is not None}
    plots: list[tuple[str, str]] = []
    baselines = {
        index: cache.get(results.scenario_baseline_key(exp_dir, spec, index))
        for index in range(len(spec.scenarios))
        if spec.baseline
    }

    for index, sigma in enumerate(spec.scenarios):
        shown = [t for t in ranked if t["scenario"] == index and t["trial_id"] in full][:top]
        baseline = baselines.get(index)
        arms = [(_label(t), full[t["trial_id"]]) for t in shown]
        if baseline is not None:
            arms.append(("baseline", baseline))
        if not arms:
            continue
        for kind in ("returns", "losses"):
            name = f"{kind}_scenario{index}.png"
            title = _curve_plot(arms, kind, sigma, spec, out_dir / name)
            plots.append((f"σ_env = {sigma:g}: {title}", name))
        name = f"episodes_to_threshold_scenario{index}.png"
        _e2t_plot(arms, sigma, out_dir / name)
        plots.append((f"σ_env = {sigma:g}: episodes to threshold", name))
        name = f"slices_scenario{index}.png"
        scenario_trials = [t for t in ranked if t["scenario"] == index]
        if _slice_plot(spec, scenario_trials, baseline, sigma, out_dir / name):
            plots.append((f"σ_env = {sigma:g}: the objective against each parameter", name))

    with_ae = [(t, full[t["trial_id"]]) for t in ranked if full.get(t["trial_id"], {}).get("ae")]
    if with_ae:
        _ae_plot(with_ae[:top], out_dir / "autoencoder_loss.png")
        plots.append(("autoencoder losses", "autoencoder_loss.png"))

    plots += _optuna_plots(exp_dir, spec, out_dir)
    report = out_dir / "report.md"
    early = _early_advantage(spec, ranked, full, baselines)
    paired = _paired(spec, ranked, full, baselines)
    if spec.is_race:  # no search: the race below is the whole report
        candidates = ", ".join(c.name for c in spec.candidates)
        text = (
            f"# Race `{spec.name}`\n\nA race spec: its candidates ({candidates}) raced as given.\n"
        )
    elif spec.is_racing_search:  # the search is the race below
        text = (
            f"# Racing search `{spec.name}`\n\nConfigs raced against the paired baseline as "
            'the sampler proposed them (`search.race`; docs/race.md, "The racing search").\n'
        )
    else:
        text = _markdown(spec, summary, ranked, full, baselines, plots, early, paired)
    confirmation = load_confirmation(exp_dir)
    if confirmation is not None:
        text += "\n" + _confirmed_markdown(confirmation)
        for title, name in _race_plots(exp_dir, confirmation, spec, out_dir):
            text += f"\n## {title}\n\n![{title}]({name})\n"
    # One line per trial: small enough to commit, still readable with grep.
    data = json_safe(_trial_data(summary, full, baselines))
    lines = [json.dumps({k: v for k, v in data.items() if k != "trials"})]
    lines += [json.dumps(t) for t in data["trials"]]
    write_text_atomic(out_dir / "trials.jsonl", "\n".join(lines) + "\n")
    write_text_atomic(report, text)


def _confirmed_markdown(confirmation: dict[str, Any]) -> str:
    """The race: each candidate's decision, Δ with the sequence's bounds, seeds, cost."""
    if not is_race(confirmation):
        return (
            "## Confirmed on fresh seeds\n\nA confirmation from before the race (a fixed "
            "seed count): see `confirm.json`.\n"
        )
    s = confirmation["settings"]
    metric = s["metric"]
    search = confirmation.get("search")
    listed = bool(search) or any(row.get("source") == "spec" for row in confirmation["candidates"])
    who = "The race spec's candidates" if listed else "The top configs of each scenario"
    if search:
        who = (
            f"Configs proposed by the {search['sampler']} sampler (at most {search['pool']} a "
            f"round, dropped when their mean Δ fell below {search['futility']:g}"
            + (", the search over at the first decided better" if search["stop_at_better"] else "")
            + "),"
        )
    whose = "the scenario's" if listed else "that scenario's"
    state = "finished" if confirmation["finished"] else "still racing"
    cost = confirmation["cost"]
    fixed = cost["fixed_design_core_hours"]
    lines = [
        "## The race on fresh seeds",
        "",
        f"{who} raced against {whose} baseline on "
        + ("fresh seeds, disjoint across rounds" if search else "seeds no searched trial used")
        + f": rounds of {s['round_seeds']} seeds up to {s['max_seeds']}, "
        f"{s['episodes']} episodes ({state}: {confirmation['rounds_done']} "
        + ("rounds" if search else f"of {confirmation['rounds_planned']} rounds")
        + f"). Δ = {metric} of the candidate − the "
        f"baseline's on the same seed (> 0 better), with its anytime-valid "
        f"{level_text(confirmation)}: α {s['alpha']:g} over all "
        f"{family_size(confirmation)} "
        f"{'configs it may try' if search else 'candidates'} ({confirmation['alpha_each']:.3g} "
        f"each); equivalent means no effect larger than ±{s['delta']:g} "
        "(docs/race.md in the aesweep repository says what a decision means). The best of many "
        "noisy trials is biased upward: quote the decisions and their sequences, not the "
        "search's figures. Gain, AUC Δ [bootstrap CI] and P(improvement) over all of a "
        "candidate's seeds are descriptive: fixed-n figures, not valid after the race's "
        "stopping, and the mean Δ at a deciding look leans the way it was decided.",
        "",
        f"| rank | σ_env | config | decision | {metric} Δ [sequence] | seeds | "
        + ("" if listed else f"{metric} searched | ")
        + f"gain (episodes to threshold) | AUC Δ IQM [95% CI] | P(improvement, {metric}) |",
        "|---:|---:|---|---|---|---:|" + ("" if listed else "---|") + "---|---|---:|",
    ]
    for row in confirmation["candidates"]:
        comparison = row.get("comparison") or {}
        # The race metric's own: an AUC race's P(improvement) is not episodes to threshold's.
        improvement = (comparison.get("probability_of_improvement") or {}).get(metric)
        searched = (row.get("searched") or {}).get("metrics", {}).get(metric)
        lines.append(
            f"| {row['rank_confirmed']} | {row['obs_noise_std']:g} | {_race_label(row)} | "
            f"{verdict_text(row, s['delta'])} | {bounds_text(row['decision'], s['delta'])} | "
            f"{row['seeds']} | {'' if listed else format_number(searched, 1) + ' | '}"
            f"{format_gain(comparison.get('gain'))} | "
            f"{format_stat(comparison.get('auc_delta'), 1)} | "
            f"{'-' if improvement is None else f'{improvement:.2f}'} |"
        )
    lines += [
        "",
        (
            f"Seeds run: {cost['seeds']}; core-hours {cost['core_hours']:.2f}."
            if cost["fixed_design_seeds"] is None
            else f"Seeds run: {cost['seeds']}, against {cost['fixed_design_seeds']} for a "
            f"fixed design of every arm on {s['max_seeds']} seeds; core-hours "
            f"{cost['core_hours']:.2f}"
            + (f" against about {fixed:.2f}." if fixed is not None else ".")
        ),
        "",
    ]
    if confirmation["finished"] and not confirmation["best_decided"]:
        lines += ["No candidate was decided better than the baseline.", ""]
    if any(0 < row["seeds"] < MIN_CI_SEEDS for row in confirmation["candidates"]):
        lines += [FEW_SEEDS_NOTE, ""]
    return "\n".join(lines)


def _race_plots(
    exp_dir: AnyPath, confirmation: dict[str, Any], spec: Any, out_dir: Path
) -> list[tuple[str, str]]:
    """The race plot (each candidate's sequence against seeds, 0 and ±δ marked) and the
    learning curves of every raced arm over all its rounds."""
    plan = load_plan(exp_dir)
    if not is_race(confirmation) or plan is None:
        return []
    s = confirmation["settings"]
    plots = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    rows = [row for row in confirmation["candidates"] if row["sequence"]]
    for i, row in enumerate(rows):
        sequence = row["sequence"]
        # Candidates share their looks' seed counts: nudge each sideways so the bounds
        # drawn at one look do not hide one another.
        nudge = (i - (len(rows) - 1) / 2) * 0.5
        seeds = [look["seeds"] + nudge for look in sequence]
        means = [look["mean"] for look in sequence]
        (line,) = ax.plot(
            seeds, means, marker="o", label=f"{_race_label(row, full=False)}: {row['verdict']}"
        )
        finite = [
            (n, look["mean"], look["lower"], look["upper"])
            for n, look in zip(seeds, sequence, strict=True)
            if np.isfinite(look["lower"] or -np.inf) and np.isfinite(look["upper"] or np.inf)
        ]
        if finite:
            n, mean, low, high = (np.array(v) for v in zip(*finite, strict=True))
            # A bar at every bounded look (one look gives no band), a band between looks.
            ax.errorbar(
                n,
                mean,
                yerr=[mean - low, high - mean],
                fmt="none",
                capsize=3,
                color=line.get_color(),
                linewidth=1,
            )
            if len(n) > 1:
                ax.fill_between(n, low, high, alpha=0.12, color=line.get_color(), linewidth=0)
    ax.axhline(0, color="black", linewidth=0.8)
    for edge in (-s["delta"], s["delta"]):
        ax.axhline(edge, color="grey", linewidth=0.8, linestyle=":")
    ax.set_xlim(0, s["max_seeds"] + 3)  # room for the nudged last look
    ax.set_xlabel("seeds (paired with the baseline)")
    ax.set_ylabel(f"{s['metric']} Δ (candidate − baseline)")
    ax.set_title(
        f"the race: mean Δ and its {level_text(confirmation)} (bars: where bounded); "
        f"dotted: ±δ = {s['delta']:g}",
        fontsize=9,
    )
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    _save(fig, out_dir / "race.png")
    plots.append(("the race: each candidate's sequence against seeds", "race.png"))

    rounds = load_rounds(exp_dir, plan)
    for scenario, ref in sorted(plan["baselines"].items()):
        rows = [r for r in confirmation["candidates"] if str(r["scenario"]) == scenario]
        arms: list[Arm] = []
        for row in rows:
            runs = [r["runs"][row["run"]] for r in rounds if row["run"] in r["runs"]]
            if runs:
                arms.append(
                    (f"{_race_label(row, full=False)} ({row['seeds']} seeds)", pooled(runs))
                )
        base_runs = [r["runs"][ref["run"]] for r in rounds if ref["run"] in r["runs"]]
        if base_runs:
            base = pooled(base_runs)
            arms.append(("baseline", base))
        if not arms:
            continue
        name = f"race_returns_scenario{scenario}.png"
        sigma = ref["obs_noise_std"]
        _curve_plot(arms, "returns", sigma, spec, out_dir / name)
        plots.append((f"σ_env = {sigma:g}: the race's learning curves, all rounds", name))
    return plots


def _importances(study: Any, sign: float) -> dict[str, float]:
    """Optuna's importances, or {} when they would say nothing (too few distinct trials)."""
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if len({t.values[0] for t in done}) < 2:
        return {}
    with warnings.catch_warnings():
        # Expected: the objective is already negated when maximised (see below).
        warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator computes")
        # Equal importances are Optuna's way of saying it cannot tell: show none.
        warnings.filterwarnings("error", message=".*[Ii]mportances will be equal")
        try:
            return dict(
                optuna.importance.get_param_importances(study, target=lambda t: sign * t.values[0])
            )
        except (UserWarning, RuntimeError, ValueError, ZeroDivisionError):
            return {}


def _optuna_plots(exp_dir: AnyPath, spec: Any, out_dir: Path) -> list[tuple[str, str]]:
    import optuna
    from optuna.storages.journal import JournalFileBackend

    with local_copy(exp_dir / results.JOURNAL_FILE) as journal:
        if journal is None:
            return []
        storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
        return _study_plots(storage, spec, out_dir)


def _study_plots(storage: Any, spec: Any, out_dir: Path) -> list[tuple[str, str]]:
    import optuna

    out = []
    # Optuna's default importance evaluator (PED-ANOVA) ranks params by how they reach
    # *low* target values, so a maximised objective is negated.
    sign = 1.0 if spec.objectives[0].mode == "min" else -1.0
    for index in range(len(spec.scenarios)):
        try:
            study = optuna.load_study(
                study_name=results.study_name(spec.name, index), storage=storage
            )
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
        importances = _importances(study, sign)
        if importances:
            fig, ax = plt.subplots(figsize=(7, 3))
            ax.barh(list(importances), list(importances.values()))
            ax.set_xlabel("importance (Optuna's default evaluator, PED-ANOVA)")
            ax.set_title(f"parameter importances, scenario {index}")
            name = f"optuna_importance_scenario{index}.png"
            _save(fig, out_dir / name)
            out.append((f"Optuna parameter importances, scenario {index}", name))
    return out


# ---------------------------------------------------------------------------
# The table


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


def _paired(
    spec: Any,
    ranked: list[dict[str, Any]],
    full: dict[str, dict[str, Any]],
    baselines: dict[int, dict[str, Any] | None],
) -> dict[str, dict[str, Any]]:
    """Per trial: its gain and auc_delta from the full results, the comparison the
    summary makes from the last report (so the two agree); the summary's where no full
    result."""
    out = {}
    for t in ranked:
        result, baseline = full.get(t["trial_id"]), baselines.get(t["scenario"])
        if result is None or baseline is None:
            if t.get("gain"):
                out[t["trial_id"]] = t["gain"]
            continue
        comparison = compare_results(result, baseline, spec.trial.seed)
        out[t["trial_id"]] = results.gain_summary(comparison)
    return out


_HEADERS = {
    "episodes_to_threshold": "episodes to threshold",
    "steps_to_threshold": "steps to threshold",
    "gain": "gain",
    "probability_of_improvement": "P(improvement)",
    "early_delta": "early Δ return",
    "reached": "reached",
    "auc": "AUC",
    "auc_delta": "AUC Δ",
    "early_return": "early return",
    "final_return": "final return",
    "eval_return": "eval return",
    "moving_avg": "moving average",
}
_COLUMNS = (
    "episodes_to_threshold",
    "gain",
    "probability_of_improvement",
    "early_delta",
    "reached",
    "auc",
    "auc_delta",
    "final_return",
    "eval_return",
)
_ARM_METRICS = (
    "episodes_to_threshold",
    "steps_to_threshold",
    "auc",
    "early_return",
    "final_return",
    "eval_return",
)


def _columns(objective: str) -> list[str]:
    """The table's columns: always the objective's (inserted before final return)."""
    columns = list(_COLUMNS)
    if objective not in columns:
        columns.insert(columns.index("final_return"), objective)
    return columns


def _arm_cell(metric: str, result: dict[str, Any] | None, trial: dict[str, Any] | None) -> str:
    """An arm's metric: IQM [CI] from its full result, else the summary's figure."""
    censor = (result or {}).get("censoring") or (trial or {}).get("censoring") or {}
    above = {
        "episodes_to_threshold": censor.get("episodes"),
        "steps_to_threshold": censor.get("step_ceiling"),
    }.get(metric)
    if result is not None:
        if metric == "reached":
            reached = result["per_seed"]["reached"]
            return f"{sum(reached)}/{len(reached)}"
        digits = 0 if metric == "steps_to_threshold" else 1
        return format_stat(result["aggregate"].get(metric), digits, above)
    if trial is not None and metric in _ARM_METRICS:
        return results.format_metric(trial, metric)
    return "-"


def _trial_cells(
    columns: list[str],
    t: dict[str, Any],
    result: dict[str, Any] | None,
    gain: dict[str, Any],
    early: dict[str, Any] | None,
) -> list[str]:
    """A trial's row after rank, σ_env and config."""
    paired: dict[str, Callable[[], str]] = {
        "gain": lambda: format_gain(gain),
        "probability_of_improvement": lambda: format_number(
            gain.get("probability_of_improvement"), 2
        ),
        "early_delta": lambda: format_stat(early),
        "auc_delta": lambda: format_stat(gain.get("auc_delta")),
    }
    return [paired[c]() if c in paired else _arm_cell(c, result, t) for c in columns]


def _markdown(
    spec: Any,
    summary: dict[str, Any],
    ranked: list[dict[str, Any]],
    full: dict[str, dict[str, Any]],
    baselines: dict[int, dict[str, Any] | None],
    plots: list[tuple[str, str]],
    early: dict[str, dict[str, Any]],
    paired: dict[str, dict[str, Any]],
) -> str:
    objective = spec.objectives[0]
    columns = _columns(objective.metric)
    repeats = sum(1 for t in summary["trials"] if t.get("duplicate_of"))
    left_out = summary["num_trials"] - len(ranked) - repeats
    episodes = spec.trial.budget.episodes
    bounds = {str(g.get("bound")) for g in paired.values()} & set(BOUND_NOTES)
    lines = [f"# Sweep `{spec.name}`", ""]
    lines.append(
        results.progress_line(summary)
        + (f"; {left_out} not terminated are left out" if left_out else "")
        + (f"; {repeats} repeating a shown config's are left out" if repeats else "")
        + f". Objective: {objective.mode} {objective.metric}; ranked by "
        + ", then ".join(summary["ranking"])
        + "."
    )
    lines += [
        "",
        "- IQM over seeds with its 95 % bootstrap CI. `> N`: the threshold was not reached "
        "within the budget of N episodes (censored at N + 1; steps at C + 1).",
        "- gain: geometric mean over seeds of baseline / augmented episodes to threshold, "
        "with its 95 % bootstrap CI. P(improvement): the chance that an augmented seed "
        "reaches the threshold sooner than a baseline seed (all pairs, ties count a half).",
        "- AUC Δ: augmented minus baseline mean return over all episodes, per seed; early Δ: "
        f"the same over the first {max(1, episodes // 4)} episodes.",
        "- episodes: what a trial's figures cover. A trial stopped early (ASHA) or still "
        "running has them over its own first episodes, the baseline's row over the whole "
        "budget: compare a stopped trial through AUC Δ and gain, which take the baseline "
        "over the same episodes.",
        *(f"- {BOUND_NOTES[b]}" for b in sorted(bounds)),
        *([f"- {FEW_SEEDS_NOTE}"] if spec.trial.seeds < MIN_CI_SEEDS else []),
        "",
    ]
    header = [_HEADERS[c] + (" (objective)" if c == objective.metric else "") for c in columns]
    lines.append("| rank | σ_env | config | episodes | " + " | ".join(header) + " |")
    lines.append("|---:|---:|---|---:| " + " | ".join("---" for _ in columns) + " |")
    for rank, t in enumerate(ranked, 1):
        trial_id = t["trial_id"]
        gain = paired.get(trial_id) or {}
        cells = _trial_cells(columns, t, full.get(trial_id), gain, early.get(trial_id))
        config = _label(t) + results.figure_mark(t)
        covered = f"{t['episodes'] or 0} of {t['budget_episodes']}"
        row = [str(rank), f"{t['obs_noise_std']:g}", config, covered, *cells]
        lines.append("| " + " | ".join(row) + " |")
    for index, sigma in enumerate(spec.scenarios):
        baseline = baselines.get(index)
        if baseline is None:
            continue
        arm_columns = (*_ARM_METRICS, "reached")
        cells = [_arm_cell(c, baseline, None) if c in arm_columns else "" for c in columns]
        covered = str(spec.trial.budget.episodes)
        lines.append(f"| base | {sigma:g} | baseline DQN | {covered} | " + " | ".join(cells) + " |")
    lines.append("")
    for title, name in plots:
        lines += [f"## {title}", "", f"![{title}]({name})", ""]
    return "\n".join(lines)
