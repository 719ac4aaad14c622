"""The racing search's path, cost and baseline, from its committed files (issue 28, item 7).

Reads only this folder's ``race/`` (the plan, every finished round, ``confirm.json``) and
the committed race's rounds (``docs/results/study/race``), and prints:

- each config's mean AUC Δ after each of its looks, its bounds where drawn, and why it
  stopped (the race's own decision; the racing search's futility drop when its mean Δ
  fell below the threshold);
- the cost in seeds and seed-episodes (every run, the baseline's included), beside the
  committed study's search (its trials.jsonl) and race;
- whether this search's baseline (fresh seeds, another commit, two hosts) agrees with the
  committed race's baseline: Welch's t and Mann-Whitney U from scipy.stats.

    python docs/results/study_racing/summarize.py > docs/results/study_racing/summary.txt
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "study"))
from check_baseline import race_baseline  # the committed race's per-seed baseline AUC

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]


def rounds(folder: Path) -> list[dict]:
    files = sorted(
        (folder / "confirm" / "rounds").glob("round-*.json"),
        key=lambda p: int(p.stem.split("-")[1].split(".")[0]),
    )
    return [json.loads(p.read_text()) for p in files if not p.name.endswith(".runs.json")]


def seed_episodes(done: list[dict]) -> tuple[int, int]:
    """Seeds and seed-episodes over every run of the finished rounds."""
    seeds = episodes = 0
    for block in done:
        for run in block["runs"].values():
            seeds += len(run["seeds"])
            episodes += sum(len(r) for r in run["per_seed"]["returns"])
    return seeds, episodes


def study_search_episodes() -> int:
    """The committed study's search: the episodes its trials ran (ASHA stopped some)."""
    path = ROOT / "docs/results/optuna/trials.jsonl"
    header, *trials = [json.loads(line) for line in path.open()]
    baselines = sum(len(r) for run in header["baselines"].values() for r in run["returns"])
    seeds = len(header["baselines"]["0"]["seeds"])  # every trial ran the baseline's seeds
    return baselines + seeds * sum(t["episodes"] for t in trials)


def fmt(x: float | None) -> str:
    return "−∞" if x is None else f"{x:+.1f}".replace("-", "−")


def main() -> None:
    race = json.loads((HERE / "race" / "confirm.json").read_text())
    done = rounds(HERE / "race")
    futility = race["search"]["futility"]
    print(
        f"{len(done)} rounds of {race['settings']['round_seeds']} seeds; "
        f"{sum(race['search']['tried'].values())} configs tried; finished: {race['finished']}; "
        f"verdicts {race['verdict_counts']}"
    )
    print()
    print(
        "config  latent  λ         σ_AE     states    seeds  mean Δ after each look  "
        "bounds at the last"
    )
    for c in sorted(race["candidates"], key=lambda c: c["number"]):
        p, d = c["params"], c["decision"]
        path = ", ".join(fmt(look["mean"]) for look in c["sequence"])
        bounds = "" if d["lower"] is None else f"[{fmt(d['lower'])}, {fmt(d['upper'])}]"
        if d["verdict"] != "undecided":
            why = d["verdict"]
        elif c["seeds"] == 0:
            why = "not run"
        elif d["mean"] < futility:
            why = f"dropped (mean below {futility:g})"
        else:
            why = "undecided, not dropped"
        print(
            f"{c['number']:6d}  {p['ae.latent_dim']:6d}  {p['ae.contractive_lambda']:.2e}  "
            f"{p['ae.noise_std']:.4f}  {p['ae.bounds']:8s}  {c['seeds']:5d}  {path:22s}  "
            f"{bounds}  {why}"
        )
    went_on = [c for c in race["candidates"] if c["seeds"] > race["settings"]["round_seeds"]]
    r = race["settings"]["round_seeds"]
    first = [c["sequence"][0]["mean"] for c in went_on]
    # A config's second round is fresh, and every config that passed its first round ran
    # it, so its mean is unbiased for the configs the search chose, unlike the first round
    # that chose them. (Later rounds are not: a config stops right after a low round, and
    # a mean at a data-dependent stop leans low.) Configs in a round share the baseline's
    # seed, so each seed is one cluster: the mean over the configs that ran on it, then a
    # t interval over seeds.
    per_seed: dict[tuple[int, int], list[float]] = {}
    for c in went_on:
        for k, delta in enumerate(c["deltas"][r : 2 * r]):
            per_seed.setdefault((c["rounds"][1], k), []).append(delta)
    second = np.array([np.mean(v) for v in per_seed.values()])
    interval = stats.ttest_1samp(second, 0.0).confidence_interval(0.95)
    print()
    print(
        f"the {len(went_on)} configs that went on past their first round: mean Δ over their "
        f"first {r} seeds {np.mean(first):+.1f}; over their second round's "
        f"{sum(map(len, per_seed.values()))} ({second.size} distinct seeds) "
        f"{second.mean():+.1f} [{interval.low:+.1f}, {interval.high:+.1f}] "
        "(95 % t interval over seeds, descriptive)"
    )
    passed = sum(c["sequence"][0]["mean"] >= race["search"]["futility"] for c in race["candidates"])
    print(
        f"configs whose first {r} seeds passed the threshold: {passed} of {len(race['candidates'])}"
    )
    seeds, episodes = seed_episodes(done)
    study = rounds(ROOT / "docs/results/study/race")
    study_seeds, study_episodes = seed_episodes(study)
    search = study_search_episodes()
    print()
    print(
        f"cost: {seeds} seeds, {episodes / 1000:.0f}k seed-episodes, "
        f"{race['cost']['core_hours']:.2f} core-hours by the race's count"
    )
    print(
        f"the committed study: search {search / 1000:.0f}k seed-episodes (1.6 core-hours), "
        f"race {study_seeds} seeds, {study_episodes / 1000:.0f}k (14.3 core-hours); "
        f"together {(search + study_episodes) / 1000:.0f}k"
    )
    base = np.array([a for b in done for a in b["runs"]["baseline-0"]["per_seed"]["auc"]])
    other = np.array(race_baseline())
    welch = stats.ttest_ind(base, other, equal_var=False)
    mwu = stats.mannwhitneyu(base, other, alternative="two-sided")
    print()
    print(
        f"baseline: {base.size} seeds, mean AUC {base.mean():.1f} (sd {base.std(ddof=1):.1f}); "
        f"the committed race's: {other.size} seeds, {other.mean():.1f} "
        f"(sd {other.std(ddof=1):.1f}); Welch t = {welch.statistic:.2f}, p = {welch.pvalue:.3f}; "
        f"Mann-Whitney U = {mwu.statistic:.0f}, p = {mwu.pvalue:.3f}"
    )


if __name__ == "__main__":
    main()
