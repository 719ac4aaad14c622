"""Reading a sweep folder without Ray: ranking, censoring and bounds in summary, status,
the best line and report.md, and plots that are honest and warning-free.

The folder is made by hand (Tune's layout, hand-made returns), so every figure is known.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pytest

from aesweep import cli, lease, report, results
from aesweep.config import TrialConfig
from aesweep.jsonio import json_safe
from aesweep.pipeline import compare, score_arm
from aesweep.space import sweep_spec_from_dict

# N = 8 episodes of 100 steps; W = 2, T = 10. LunarLander's 1000-step limit: C = 8000.
SPEC = {
    "name": "fake",
    "seeds": 2,
    "budget": {"episodes": 8},
    "metrics": {"window": 2, "threshold": 10.0, "eval_episodes": 1},
    "space": {"ae.latent_dim": {"type": "int", "low": 2, "high": 8}},
    "search": {"num_samples": 4},
    "objective": {"metric": "auc"},
}
# Baseline: seed 0 never reaches T (e2t 9), seed 1 at episode 8; auc 0 and 2.5.
BASE_RETURNS = [[0.0] * 8, [0.0] * 6 + [10.0] * 2]
# Both finished trials have auc IQM 7.5; b2 reaches sooner (e2t IQM 3 against 4), so it
# ranks first although "a1" sorts before "b2".
TRIALS = {
    "a1": {"latent": 2, "returns": [[10.0] * 8, [0.0] * 4 + [10.0] * 4]},  # e2t 2, 6
    "b2": {"latent": 4, "returns": [[10.0] * 6 + [0.0] * 2, [0.0] * 2 + [10.0] * 6]},  # 2, 4
}
# TD losses: no learning step in episode 1, then 1 and 100: an arithmetic band goes < 0.
LOSSES = [[math.nan] + [1.0] * 7, [math.nan] + [100.0] * 7]


def _result(config: TrialConfig, returns: list[list[float]]) -> dict[str, Any]:
    scored = score_arm(
        config, returns, [[100] * len(r) for r in returns], [[0.0] for _ in returns], LOSSES
    )
    ae = None
    if config.arm == "ae":
        curve = [[1.0, 0.5, 0.25], [1.0, 0.5, 0.25]]
        ae = {
            "eval_steps": [[0, 10, 20]] * 2,
            "train_loss": curve,
            "val_loss": curve,
            "best_step": [20, 20],
            "steps": [20, 20],
        }
    timing = {"wall_s": 1.0, "ae_wall_s": 0.5, "env_steps": 1600, "agent_steps_per_s": 1600.0}
    result = {"config": config.to_dict(), "arm": config.arm, "seeds": config.seed_list}
    return {**result, **scored, "ae": ae, "timing": timing}


def _report(trial_id: str, result: dict[str, Any]) -> dict[str, Any]:
    """The flat dict a finished trial reports to Tune (as trainable.final_metrics)."""
    out: dict[str, Any] = {"trial_id": trial_id, "episodes": 8, "finished_budget": True}
    out.update({name: stats["iqm"] for name, stats in result["aggregate"].items()})
    out["per_seed_episodes"] = [len(r) for r in result["per_seed"]["returns"]]
    out["per_seed_episodes_to_threshold"] = result["per_seed"]["episodes_to_threshold"]
    out["per_seed_auc"] = result["per_seed"]["auc"]
    return out


def _trial_dir(exp: Path, trial_id: str, index: int, latent: int) -> Path:
    folder = exp / "scenario-0" / f"train_trial_{trial_id}_{index:05d}_latent={latent}_2025"
    folder.mkdir(parents=True)
    (folder / "params.json").write_text(json.dumps({"ae": {"latent_dim": latent}}))
    return folder


def _write_reports(folder: Path, reports: list[dict[str, Any]]) -> None:
    (folder / "result.json").write_text("".join(json.dumps(r) + "\n" for r in reports))


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    """A sweep folder: two finished trials, one running, the baseline, an Optuna journal."""
    exp = tmp_path / "res" / "fake"
    exp.mkdir(parents=True)
    (exp / results.SPEC_FILE).write_text(json.dumps(SPEC))  # JSON is YAML
    spec = results.load_experiment_spec(exp)
    base_config = spec.scenario_trial(spec.scenarios[0])
    baseline = _result(replace(base_config, arm="baseline"), BASE_RETURNS)
    cache = results.BaselineCache(tmp_path / "res" / "baselines")
    cache.put(results.baseline_key(base_config), json_safe(baseline))

    states = []
    for i, (trial_id, trial) in enumerate(TRIALS.items()):
        config = base_config.with_overrides({"ae.latent_dim": trial["latent"]})
        result = _result(config, trial["returns"])
        folder = _trial_dir(exp, trial_id, i, trial["latent"])
        (folder / "checkpoint_000000").mkdir()
        (folder / "checkpoint_000000" / results.RESULT_FILE).write_text(
            json.dumps(json_safe(result))
        )
        _write_reports(folder, [_report(trial_id, result)])
        states.append({"trial_id": trial_id, "status": "TERMINATED"})
    # Running, 4 episodes in: no seed reached T yet, so e2t is censored at N + 1 = 9.
    running = {
        "trial_id": "c3",
        "episodes": 4,
        "auc": 1.0,
        "episodes_to_threshold": 9.0,
        "per_seed_episodes_to_threshold": [9, 9],
        "per_seed_auc": [1.0, 1.0],
        "finished_budget": False,
    }
    _write_reports(_trial_dir(exp, "c3", 2, 6), [running])
    states.append({"trial_id": "c3", "status": "RUNNING"})
    entries = [[json.dumps(s), json.dumps({})] for s in states]
    state_file = exp / "scenario-0" / "experiment_state-2025-01-01_00-00-00.json"
    state_file.write_text(json.dumps({"trial_data": entries}))

    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(exp / results.JOURNAL_FILE))
    )
    study = optuna.create_study(study_name="fake.scenario-0", storage=storage, direction="maximize")
    dist = {"ae.latent_dim": optuna.distributions.IntDistribution(2, 8)}
    for trial in TRIALS.values():
        study.add_trial(
            optuna.trial.create_trial(
                params={"ae.latent_dim": trial["latent"]}, distributions=dist, value=7.5
            )
        )
    # Its driver lives (this process holds the lease): c3 is running, not interrupted.
    pid = os.getpid()
    driver = lease.Driver(socket.gethostname(), pid, lease.process_start(pid), "run", 0.0)
    (exp / lease.LEASE_FILE).write_text(json.dumps(driver.__dict__))
    return exp


# ---------------------------------------------------------------------------
# Ranking


def _trial(trial_id: str, **metrics: float) -> dict[str, Any]:
    return {"trial_id": trial_id, "status": "TERMINATED", "metrics": metrics}


def _spec(objective: str) -> Any:
    return sweep_spec_from_dict({**SPEC, "objective": {"metric": objective}}, "fake")


def test_auc_ties_are_broken_by_episodes_to_threshold_then_final_return() -> None:
    trials = [
        _trial("a", auc=10.0, episodes_to_threshold=500.0, final_return=90.0),
        _trial("b", auc=10.0, episodes_to_threshold=400.0, final_return=40.0),
        _trial("c", auc=12.0, episodes_to_threshold=900.0, final_return=0.0),
        _trial("d", auc=10.0, episodes_to_threshold=400.0, final_return=50.0),
        _trial("e", auc=10.0, episodes_to_threshold=400.0, final_return=50.0),
        _trial("f", auc=10.0),  # no tie-break value: after those that have one
        {**_trial("g", auc=99.0), "status": "RUNNING"},  # not finished: not ranked
    ]
    ranked = results.ranked_trials(_spec("auc"), trials)
    assert [t["trial_id"] for t in ranked] == ["c", "d", "e", "b", "a", "f"]


def test_censored_e2t_ties_are_broken_by_auc() -> None:
    # Three trials that never reached T: e2t N + 1 = 9 for all; auc decides, not the id.
    trials = [
        _trial("a", episodes_to_threshold=9.0, auc=-50.0, final_return=0.0),
        _trial("b", episodes_to_threshold=9.0, auc=-20.0, final_return=0.0),
        _trial("c", episodes_to_threshold=7.0, auc=-90.0, final_return=0.0),
    ]
    ranked = results.ranked_trials(_spec("episodes_to_threshold"), trials)
    assert [t["trial_id"] for t in ranked] == ["c", "b", "a"]


def test_the_ranking_rule_is_stated() -> None:
    assert results.ranking_text(_spec("auc")) == [
        "auc desc",
        "episodes_to_threshold asc",
        "final_return desc",
        "trial_id asc",
    ]
    assert results.ranking_text(_spec("episodes_to_threshold"))[:2] == [
        "episodes_to_threshold asc",
        "auc desc",
    ]
    assert results.ranking_text(_spec("final_return")) == [
        "final_return desc",
        "auc desc",
        "trial_id asc",
    ]


# ---------------------------------------------------------------------------
# The summary


def test_summary_censoring_gain_bounds_and_ranking(sweep: Path) -> None:
    summary = results.summarize(sweep)
    assert summary["planned_trials"] == 4
    assert summary["ranking"][:2] == ["auc desc", "episodes_to_threshold asc"]
    assert summary["best"]["trial_id"] == "b2"
    by_id = {t["trial_id"]: t for t in summary["trials"]}
    assert by_id["a1"]["censoring"] == {"episodes": 8, "step_ceiling": 8000}

    # a1: ratios 9/2 (the baseline's seed 0 never reached: a lower bound) and 8/6.
    gain = by_id["a1"]["gain"]
    assert gain["per_seed"] == pytest.approx([4.5, 8 / 6])
    assert gain["ratio_bound"] == ["lower", "exact"]
    assert gain["geometric_mean"] == pytest.approx(math.sqrt(6.0))
    assert gain["bound"] == "lower" and gain["is_lower_bound"]
    assert "ci95" in gain
    # auc: a1 10, 5 against the baseline's 0, 2.5.
    assert gain["auc_delta"]["per_seed"] == [10.0, 2.5]
    # P(e2t sooner): 2 and 6 against 9 and 8 -> every pair wins.
    assert gain["probability_of_improvement"] == 1.0

    # The running trial: both seeds censored at 9, against the baseline's 9 and 8. After
    # 4 of its 8 episodes either seed may still reach the threshold: no bound either way.
    running = by_id["c3"]["gain"]
    assert running["ratio_bound"] == ["unknown", "unknown"]
    assert running["bound"] == "unknown" and not running["is_lower_bound"]
    # Its auc (first 4 episodes) against the baseline's first 4 episodes (0 and 0).
    assert running["auc_delta"]["per_seed"] == [1.0, 1.0]


# ---------------------------------------------------------------------------
# The CLI views


def test_status_shows_planned_censoring_running_and_bounds(
    sweep: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["status", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert "3 trials (1 running, 2 terminated); 2 of 4 planned done" in out
    rows = {line.split()[0]: line for line in out.splitlines() if line[:2] in ("a1", "b2", "c3")}
    # The objective is auc: its paired figure, AUC Δ, not the gain in episodes to threshold.
    assert "AUC Δ  params" in out.splitlines()[0] and "gain" not in out.splitlines()[0]
    assert rows["a1"].split()[-2] == "6.2"  # AUC Δ per seed 10 and 2.5
    assert "1.0 (running)" in rows["c3"].split("RUNNING")[1]  # its auc, and its AUC Δ
    assert rows["c3"].count("1.0 (running)") == 2
    assert " 4/8 " in rows["c3"] and " 8/8 " in rows["a1"]  # episodes done of the budget
    assert "(running)" not in rows["a1"]
    # No driver: the same trial was interrupted, and status says how to continue.
    (sweep / lease.LEASE_FILE).unlink()
    assert cli.main(["status", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert "3 trials (1 interrupted, 2 terminated)" in out and "aesweep resume" in out
    assert "1.0 (interrupted)" in next(line for line in out.splitlines() if line[:2] == "c3")


def test_status_shows_censored_e2t_as_more_than_n(
    sweep: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = json.loads((sweep / results.SPEC_FILE).read_text())
    spec["objective"] = {"metric": "episodes_to_threshold"}
    (sweep / results.SPEC_FILE).write_text(json.dumps(spec))
    assert cli.main(["status", str(sweep)]) == 0
    out = capsys.readouterr().out
    running = next(line for line in out.splitlines() if line.startswith("c3"))
    assert "> 8 (running)" in running and "9" not in running.split("RUNNING")[1].split("(")[0]
    # A threshold objective: the gain in episodes to threshold, with its bounds.
    rows = {line.split()[0]: line for line in out.splitlines() if line[:2] in ("a1", "b2", "c3")}
    assert "gain (e2t)" in out.splitlines()[0]
    assert "≥ 2.45" in rows["a1"] and "≥ 3.00" in rows["b2"] and "? 0.94 (running)" in running
    assert "≥: a lower bound" in out and "?: undetermined" in out


def test_best_line_marks_the_bound_and_the_ranking(
    sweep: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cli._print_best(results.summarize(sweep), sweep)
    out = capsys.readouterr().out
    assert "best trial b2" in out
    assert "auc (IQM over seeds) = 7.5\n" in out
    # The objective's own paired figure first, every figure labelled with its metric.
    paired = next(line for line in out.splitlines() if "against the baseline" in line)
    assert paired.index("AUC Δ ") < paired.index("gain in episodes to threshold ≥ 3.00 [")
    assert "P(improvement in episodes to threshold) 1.00" in paired
    assert "ranked by auc desc, then episodes_to_threshold asc" in out


def test_trial_summary_table_marks_censoring_and_bounds() -> None:
    config = TrialConfig.from_dict({k: SPEC[k] for k in ("seeds", "budget", "metrics")})
    result = _result(config, TRIALS["a1"]["returns"])
    result["baseline"] = _result(replace(config, arm="baseline"), BASE_RETURNS)
    result["gain"] = compare(result, result["baseline"], seed=0)
    table = cli.summary_table(result)
    e2t = next(line for line in table.splitlines() if line.startswith("episodes_to_threshold"))
    assert "> 8" in e2t  # the baseline's IQM of 9 and 8 is above N
    steps = next(line for line in table.splitlines() if line.startswith("steps_to_threshold"))
    assert "> 8000" in steps  # the baseline's seed 0: C + 1
    assert "gain (geometric mean of baseline e2t / ae e2t): ≥ 2.45" in table
    assert "≥: a lower bound" in table
    # A long censored cell (a new user's 150,000-step budget) ran into the next column.
    long = {"iqm": 150001, "ci95": [150001, 150001], "few_seeds": True}
    for run in (result, result["baseline"]):
        run["aggregate"]["steps_to_threshold"] = long
    result["censoring"] = {**(result.get("censoring") or {}), "step_ceiling": 150000}
    rows = cli.summary_table(result).splitlines()[:8]
    steps = next(line for line in rows if line.startswith("steps_to_threshold"))
    assert re.split(r"\s{2,}", steps)[-2:] == ["> 150000 [> 150000, > 150000]†"] * 2
    assert len({len(line) for line in rows}) == 1  # the columns line up


# ---------------------------------------------------------------------------
# report.md and the plots


def test_report_table_and_plots_without_warnings(sweep: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("error", UserWarning)
        names = report.build_report(sweep, out)
    assert "report.md" in names and "trials.jsonl" in names
    markdown = (out / "report.md").read_text()
    lines = markdown.splitlines()
    header = next(line for line in lines if line.startswith("| rank"))
    cells = [c.strip() for c in header.split("|")]
    assert cells[4] == "episodes" and cells[8] == "early Δ return" and "AUC (objective)" in cells
    rows = [line.split("|") for line in lines if line.startswith(("| 1 ", "| 2 ", "| base "))]
    assert [r[3].strip() for r in rows] == ["latent_dim=4", "latent_dim=2", "baseline DQN"]
    # What each row's figures cover: the whole budget of 8 here.
    assert [r[4].strip() for r in rows] == ["8 of 8", "8 of 8", "8"]
    assert rows[0][6].strip().startswith("≥ 3.00") and rows[1][6].strip().startswith("≥ 2.45")
    assert rows[2][5].strip().startswith("> 8")  # the baseline's e2t: censored
    assert rows[2][cells.index("reached")].strip() == "1/2"
    assert "1 not terminated are left out" in markdown and "2 of 4 planned done" in markdown
    assert "≥: a lower bound" in markdown
    names = {p.name for p in out.glob("*.png")}
    assert {"returns_scenario0.png", "losses_scenario0.png", "autoencoder_loss.png"} <= names
    assert "slices_scenario0.png" in names
    # The data behind it: per-seed returns of every finished trial and of the baseline.
    head, *rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    by_id = {t["trial_id"]: t for t in rows}
    assert by_id["a1"]["per_seed"]["returns"] == TRIALS["a1"]["returns"]
    assert by_id["a1"]["params"] == {"ae.latent_dim": 2}
    assert by_id["a1"]["per_seed"]["ae"]["val_loss"] == [0.25, 0.25]  # at the best step
    assert "per_seed" not in by_id["c3"] and by_id["c3"]["status"] == "RUNNING"
    assert head["baselines"]["0"]["returns"] == BASE_RETURNS and len(rows) == 3
    # Two trials with the same objective value: importances would be equal, so none.
    assert "optuna_history_scenario0.png" in names
    assert "optuna_importance_scenario0.png" not in names


def test_report_marks_a_gain_as_an_upper_bound_when_only_the_augmented_arm_missed(
    tmp_path: Path,
) -> None:
    """Every seed of both arms ran all N = 8 episodes; the baseline reached T on both
    seeds (e2t 2 and 8), the augmented agent on seed 1 only (e2t 2; seed 0: > 8). The
    truth is at most the figure: "≤", never "?"."""
    exp = tmp_path / "res" / "fake"
    exp.mkdir(parents=True)
    (exp / results.SPEC_FILE).write_text(json.dumps(SPEC))
    spec = results.load_experiment_spec(exp)
    base_config = spec.scenario_trial(spec.scenarios[0])
    baseline_returns = [[10.0] * 8, [0.0] * 6 + [10.0] * 2]
    baseline = _result(replace(base_config, arm="baseline"), baseline_returns)
    assert baseline["per_seed"]["episodes_to_threshold"] == [2, 8]
    cache = results.BaselineCache(tmp_path / "res" / "baselines")
    cache.put(results.baseline_key(base_config), json_safe(baseline))
    result = _result(base_config.with_overrides({"ae.latent_dim": 2}), [[0.0] * 8, [10.0] * 8])
    assert result["per_seed"]["episodes_to_threshold"] == [9, 2]
    folder = _trial_dir(exp, "d4", 0, 2)
    (folder / "checkpoint_000000").mkdir()
    (folder / "checkpoint_000000" / results.RESULT_FILE).write_text(json.dumps(json_safe(result)))
    _write_reports(folder, [_report("d4", result)])
    state = [json.dumps({"trial_id": "d4", "status": "TERMINATED"}), json.dumps({})]
    state_file = exp / "scenario-0" / "experiment_state-2025-01-01_00-00-00.json"
    state_file.write_text(json.dumps({"trial_data": [state]}))

    out = tmp_path / "report"
    report.build_report(exp, out)
    markdown = (out / "report.md").read_text()
    lines = markdown.splitlines()
    header = [c.strip() for c in next(x for x in lines if x.startswith("| rank")).split("|")]
    row = [c.strip() for c in next(x for x in lines if x.startswith("| 1 ")).split("|")]
    # Ratios 2/9 (an upper bound: seed 0 would need more than 8) and 8/2 (exact):
    # the geometric mean sqrt(8/9) = 0.943.
    assert row[header.index("gain")].startswith("≤ 0.94")
    assert "≤: an upper bound" in markdown and "?: undetermined" not in markdown
    # The summary pairs the trial's last report the same way.
    (trial,) = results.summarize(exp)["trials"]
    assert trial["gain"]["ratio_bound"] == ["upper", "exact"]
    assert trial["gain"]["bound"] == "upper"


def test_log_band_is_positive_where_the_normal_band_is_not() -> None:
    curves = [np.array([1.0, math.nan]), np.array([100.0, math.nan])]
    mean, low, _ = report._band(curves)
    assert mean[0] == 50.5 and low[0] < 0  # 50.5 ± 1.96 · 70.0 / √2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gmean, glow, ghigh = report._log_band(curves)
    # log 1 = 0, log 100 = 4.605: mean 2.303, standard error 4.605 / 2 = 2.303.
    assert gmean[0] == pytest.approx(10.0)
    assert glow[0] == pytest.approx(math.exp(math.log(10) * (1 - 1.96)))
    assert ghigh[0] == pytest.approx(math.exp(math.log(10) * (1 + 1.96)))
    assert np.isnan(gmean[1]) and np.isnan(mean[1])  # no data: no point, no warning


def test_band_of_a_single_seed_is_its_curve() -> None:
    mean, low, high = report._log_band([np.array([0.0, 4.0])])
    assert np.isnan(mean[0]) and mean[1] == pytest.approx(4.0) == low[1] == high[1]


def test_autoencoder_legend_has_one_entry_per_config(
    sweep: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    figures: list[Any] = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    summary = results.summarize(sweep)
    ranked = results.ranked_trials(results.load_experiment_spec(sweep), summary["trials"])
    with_ae = [(t, results.final_result(sweep, t)) for t in ranked]
    report._ae_plot(with_ae, sweep / "ae.png")  # type: ignore[arg-type]
    (fig,) = figures
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert texts == ["latent_dim=4", "latent_dim=2", "validation (solid)", "training (dotted)"]
    assert len(fig.axes[0].get_lines()) == 4  # two lines per config


def test_baseline_levels_are_at_each_trials_budget() -> None:
    baseline = {"per_seed": {"returns": BASE_RETURNS}}
    # AUC over the first n episodes per seed, then the IQM (of two seeds: their mean).
    # n = 4: seeds 0 and 0; n = 8: 0 and 2.5.
    assert report._baseline_levels("auc", baseline, [4, 8]) == {4: 0.0, 8: 1.25}
    assert report._baseline_levels("gain", baseline, [8]) == {0: 1.0}
    assert report._baseline_levels("auc_delta", None, [8]) == {0: 0.0}
    assert report._baseline_levels("final_return", baseline, [8]) == {}


def test_slice_plot_shows_finished_trials_against_the_baseline(
    sweep: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    figures: list[Any] = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    spec = results.load_experiment_spec(sweep)
    trials = results.summarize(sweep)["trials"]
    baseline = {"per_seed": {"returns": BASE_RETURNS}}
    assert report._slice_plot(spec, trials, baseline, 0.01, sweep / "slices.png")
    (fig,) = figures
    ax = fig.axes[0]  # one searched parameter: one panel
    assert ax.get_xlabel() == "ae.latent_dim"
    (dots,) = ax.collections
    # The two finished trials (latent 2 and 4, AUC 7.5 each), not the running one.
    assert sorted(map(tuple, dots.get_offsets().tolist())) == [(2.0, 7.5), (4.0, 7.5)]
    (line,) = ax.get_lines()
    assert list(line.get_ydata()) == [1.25, 1.25]  # the baseline's AUC over 8 episodes
    assert not report._slice_plot(spec, [], baseline, 0.01, sweep / "none.png")


def test_importances_only_when_they_say_something() -> None:
    def study(values: list[float]) -> optuna.Study:
        s = optuna.create_study()
        dist = {
            "x": optuna.distributions.IntDistribution(1, 12),
            "y": optuna.distributions.FloatDistribution(0.0, 1.0),
        }
        for i, v in enumerate(values):
            params = {"x": i + 1, "y": (0.37 * i) % 1.0}
            s.add_trial(optuna.trial.create_trial(params=params, distributions=dist, value=v))
        return s

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PED-ANOVA's "low target" note is expected: silenced
        assert report._importances(study([1.0]), 1.0) == {}
        assert report._importances(study([3.0, 3.0, 3.0]), 1.0) == {}  # equal: says nothing
        importances = report._importances(study([float(i) for i in range(12)]), -1.0)
    assert set(importances) == {"x", "y"} and sum(importances.values()) == pytest.approx(1.0)


def test_the_progress_line_before_any_searched_trial_reported() -> None:
    # Only the baseline under way: "0 trials reported so far", not "0 trials ()".
    summary = {"num_trials": 0, "status_counts": {}, "planned_trials": 3}
    assert results.progress_line(summary) == "0 trials reported so far; 0 of 3 planned done"
    summary = {"num_trials": 2, "status_counts": {"TERMINATED": 1, "RUNNING": 1}}
    assert results.progress_line(summary) == "2 trials (1 running, 1 terminated)"
