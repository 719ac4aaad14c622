"""Confirmation on fresh seeds: the winner's curse, measured (no Ray here).

The best of many noisy trials is biased upward. ``aesweep confirm`` re-runs a sweep's
top configs on seeds no trial of the search used, each against a baseline on those same
seeds, and the confirmed figures are the ones to quote. The plan is fixed when the
confirmation starts (``DIR/NAME/confirm/plan.json``), so a resume runs the same work.
"""

from __future__ import annotations

import json
from typing import Any

from aesweep.config import MAX_SEED, TrialConfig
from aesweep.results import SweepError, baseline_key, ranked_trials
from aesweep.space import SweepSpec
from aesweep.store import AnyPath

CONFIRM_DIR = "confirm"
PLAN_FILE = "plan.json"
CONFIRM_FILE = "confirm.json"
# Confirmation seeds: the search's trial seed plus this. Agent seeds come from
# SeedSequence([seed, k]), so any other trial seed gives agents the search never had.
FRESH_SEED_OFFSET = 1_000_003


DEFAULT_TOP = 3
DEFAULT_SEEDS = 8


def settings(
    spec: SweepSpec, top: int | None, seeds: int | None, episodes: int | None
) -> dict[str, int]:
    """What to confirm: the arguments given, else the spec's ``confirm``, else defaults
    (the top 3 on 8 seeds, the search's episode budget)."""
    from_spec = getattr(spec, "confirm", None)
    return {
        "top": top or (from_spec.top if from_spec else DEFAULT_TOP),
        "seeds": seeds or (from_spec.seeds if from_spec else DEFAULT_SEEDS),
        "episodes": episodes
        or (from_spec.episodes if from_spec and from_spec.episodes else None)
        or spec.trial.budget.episodes,
    }


def describe(plan: dict[str, Any]) -> str:
    return (
        f"top {plan['top']} configs on {plan['seeds']} fresh seeds (trial seed {plan['seed']})"
        f" x {plan['episodes']} episodes"
    )


def fresh_seed(used: set[int], start: int) -> int:
    """The first trial seed from ``start`` on that no searched trial used."""
    seed = start % MAX_SEED
    while seed in used:
        seed = (seed + 1) % MAX_SEED
    return seed


def make_plan(
    spec: SweepSpec, summary: dict[str, Any], top: int, seeds: int, episodes: int
) -> dict[str, Any]:
    """Which configs to re-run and on what: the top ``top`` finished trials, fresh seeds.

    Every run is a trial config (JSON-able): ``candidate-<i>`` for the i-th best trial,
    ``baseline-<scenario>`` for the paired baseline of each scenario involved.
    """
    # A duplicate repeats another trial's config: confirming it twice wastes a slot.
    unique = [t for t in summary["trials"] if not t.get("duplicate_of")]
    ranked = ranked_trials(spec, unique)[:top]
    if not ranked:
        raise SweepError("no finished trial to confirm yet")
    used_seeds = {int(t["trial_config"]["seed"]) for t in summary["trials"]}
    seed = fresh_seed(used_seeds, spec.trial.seed + FRESH_SEED_OFFSET)
    overrides = {"seed": seed, "seeds": seeds, "budget.episodes": episodes}
    runs: dict[str, dict[str, Any]] = {}
    candidates = []
    used_agents = {
        s for t in summary["trials"] for s in TrialConfig.from_dict(t["trial_config"]).seed_list
    }
    for rank, trial in enumerate(ranked):
        config = TrialConfig.from_dict(trial["trial_config"]).with_overrides(overrides)
        if used_agents & set(config.seed_list):  # cannot happen; guards the promise
            raise SweepError("confirmation seeds overlap the search's seeds")
        name = f"candidate-{rank}"
        runs[name] = config.to_dict()
        candidates.append(
            {
                "run": name,
                "rank_searched": rank + 1,
                "trial_id": trial["trial_id"],
                "scenario": trial["scenario"],
                "obs_noise_std": trial["obs_noise_std"],
                "params": trial["params"],
                "searched": {
                    "metrics": trial["metrics"],
                    "censoring": trial.get("censoring"),
                    "gain": trial.get("gain"),
                    "seed": trial["trial_config"]["seed"],
                    "seeds": trial["trial_config"]["seeds"],
                    "episodes": trial["trial_config"]["budget"]["episodes"],
                },
                "trial_config": trial["trial_config"],
            }
        )
    baselines = {}
    if spec.baseline:
        for scenario in sorted({c["scenario"] for c in candidates}):
            sigma = spec.scenarios[scenario]
            config = spec.scenario_trial(sigma).with_overrides({**overrides, "arm": "baseline"})
            baselines[str(scenario)] = {
                "run": f"baseline-{scenario}",
                "key": baseline_key(config),
                "obs_noise_std": sigma,
            }
            runs[f"baseline-{scenario}"] = config.to_dict()
    return {
        "asked": {"top": top, "seeds": seeds, "episodes": episodes},
        "seed": seed,
        "seeds": seeds,
        "episodes": episodes,
        "top": len(candidates),
        "candidates": candidates,
        "baselines": baselines,
        "runs": runs,
    }


def load_plan(exp_dir: AnyPath) -> dict[str, Any] | None:
    path = exp_dir / CONFIRM_DIR / PLAN_FILE
    return json.loads(path.read_text()) if path.exists() else None


def load_confirmation(exp_dir: AnyPath) -> dict[str, Any] | None:
    path = exp_dir / CONFIRM_FILE
    return json.loads(path.read_text()) if path.exists() else None


def run_results(exp_dir: AnyPath) -> dict[str, dict[str, Any]]:
    """Finished runs of the confirmation: run name -> its full result (result.json)."""
    out: dict[str, dict[str, Any]] = {}
    folder = exp_dir / CONFIRM_DIR
    if not folder.exists():
        return out
    for trial_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        params_file = trial_dir / "params.json"
        if not params_file.exists():
            continue
        name = json.loads(params_file.read_text()).get("run")
        finals: list[AnyPath] = sorted(trial_dir.glob("checkpoint_*/result.json"), key=str)
        if name and finals:
            out[name] = json.loads(finals[-1].read_text())
    return out


def summarize_confirmation(
    spec: SweepSpec, plan: dict[str, Any], results: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """Searched and confirmed figures side by side, candidates ranked on the fresh seeds."""
    from aesweep.pipeline import compare  # torch: only when a confirmation is summarised

    objective = spec.objectives[0]
    rows = []
    for candidate in plan["candidates"]:
        result = results.get(candidate["run"])
        row = {k: v for k, v in candidate.items() if k != "run"}
        row["finished"] = result is not None
        if result is not None:
            confirmed: dict[str, Any] = {
                "metrics": {k: v["iqm"] for k, v in result["aggregate"].items()},
                "censoring": result.get("censoring"),
                "aggregate": result["aggregate"],
                "agent_seeds": result["seeds"],
            }
            base_ref = plan["baselines"].get(str(candidate["scenario"]))
            baseline = results.get(base_ref["run"]) if base_ref else None
            if baseline is not None:
                confirmed["gain"] = compare(result, baseline, plan["seed"])
            row["confirmed"] = confirmed
        rows.append(row)

    def score(row: dict[str, Any]) -> tuple[int, float]:
        if not row["finished"]:
            return (1, 0.0)
        value = _objective(row["confirmed"], objective.metric)
        if value is None:
            return (1, 0.0)
        return (0, value if objective.mode == "min" else -value)

    ranked = sorted(rows, key=score)
    for rank, row in enumerate(ranked):
        row["rank_confirmed"] = rank + 1 if row["finished"] else None
    best = next((r for r in ranked if r["finished"]), None)
    return {
        "seed": plan["seed"],
        "seeds": plan["seeds"],
        "episodes": plan["episodes"],
        "top": plan["top"],
        "objective": {"metric": objective.metric, "mode": objective.mode},
        "finished": all(r["finished"] for r in rows),
        "candidates": ranked,
        "best": best,
        "baselines": {
            s: {**b, "aggregate": (results.get(b["run"]) or {}).get("aggregate")}
            for s, b in plan["baselines"].items()
        },
    }


def _objective(confirmed: dict[str, Any], metric: str) -> float | None:
    gain = confirmed.get("gain") or {}
    if metric == "gain":
        value = ((gain.get("aggregate") or {}).get("gain") or {}).get("geometric_mean")
    elif metric == "probability_of_improvement":
        value = (gain.get("probability_of_improvement") or {}).get("episodes_to_threshold")
    else:
        value = confirmed["metrics"].get(metric)
    return None if value is None else float(value)


def objective_text(row: dict[str, Any], metric: str, which: str) -> str:
    """The objective of a candidate, ``searched`` or ``confirmed``, as a table shows it:
    ``> N`` / ``> C`` where censored, the gain with its bound mark, ``-`` when missing."""
    from aesweep.metrics import format_gain, format_number, format_stat

    part = row.get(which)
    if not part:
        return "-"
    censor = part.get("censoring") or {}
    above = {
        "episodes_to_threshold": censor.get("episodes"),
        "steps_to_threshold": censor.get("step_ceiling"),
    }.get(metric)
    if metric in ("gain", "probability_of_improvement"):
        gain = part.get("gain") or {}
        if which == "confirmed":
            if metric == "gain":
                return format_gain((gain.get("aggregate") or {}).get("gain"))
            value = (gain.get("probability_of_improvement") or {}).get("episodes_to_threshold")
        else:
            if metric == "gain":
                return format_gain(gain)
            value = gain.get("probability_of_improvement")
        return format_number(value, 2)
    if which == "confirmed":
        return format_stat(part["aggregate"].get(metric), 1, above)
    return format_number(part["metrics"].get(metric), 1, above)
