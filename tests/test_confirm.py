"""The race's plan and state (no Ray): candidates per scenario, fresh seeds, ties, failures,
the code it runs under. Round records here are tiny fakes with known per-seed figures;
tests/test_sweep.py runs real races on a real Ray cluster."""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aesweep import confirm, race
from aesweep.config import ConfigError, TrialConfig
from aesweep.fingerprint import code_fingerprint
from aesweep.metrics import METRIC_NAMES
from aesweep.results import SweepError, baseline_key, load_experiment_spec
from aesweep.space import SweepSpec, load_sweep_spec
from aesweep.store import location
from tests.cli_in_process import run_main

SPEC = """\
name: racing
seeds: 2
ae: {max_steps: 50, dataset_size: 500, validation_size: 100}
budget: {episodes: 10}
metrics: {window: 2, eval_episodes: 1}
space:
  ae.latent_dim: {type: int, low: 1, high: 8}
scenarios: [0.01, 0.05]
confirm: {top: 2, round_seeds: 2, max_seeds: 8}
"""


ONE_SCENARIO = SPEC.replace("scenarios: [0.01, 0.05]", "scenarios: [0.01]")
# Rounds of 8 up to 24: enough seeds for a clear Δ to be decided at the second look.
DECIDABLE = ONE_SCENARIO.replace("round_seeds: 2, max_seeds: 8", "round_seeds: 8, max_seeds: 24")


def make_spec(tmp_path: Path, text: str = SPEC) -> SweepSpec:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return load_sweep_spec(path)


def trial(spec: SweepSpec, trial_id: str, scenario: int, auc: float, seed: int) -> dict[str, Any]:
    sigma = spec.scenarios[scenario]
    config = spec.scenario_trial(sigma).with_overrides({"seed": seed, "ae.latent_dim": 2})
    return {
        "trial_id": trial_id,
        "scenario": scenario,
        "obs_noise_std": sigma,
        "params": {"ae.latent_dim": 2},
        "trial_config": config.to_dict(),
        "status": "TERMINATED",
        "metrics": {"auc": auc, "episodes_to_threshold": 11, "final_return": auc},
        "censoring": {"episodes": 10, "step_ceiling": 10_000},
        "gain": None,
        "duplicate_of": None,
    }


def summary(spec: SweepSpec) -> dict[str, Any]:
    # Scenario 1 (σ 0.05) is the easier task here: every trial of it scores higher.
    rows = [("a", 0, -100.0), ("b", 0, -50.0), ("c", 0, -80.0), ("d", 1, -10.0), ("e", 1, -5.0)]
    rows = [r for r in rows if r[1] < len(spec.scenarios)]
    return {"trials": [trial(spec, t, s, auc, seed) for seed, (t, s, auc) in enumerate(rows)]}


def plan_for(spec: SweepSpec, code: dict[str, Any] | None = None) -> dict[str, Any]:
    race = confirm.settings(spec, {})
    return confirm.make_plan(spec, summary(spec), race, code or code_fingerprint())


def fake_run(config: TrialConfig, **per_seed: list[float]) -> dict[str, Any]:
    """A round's small result with the given per-seed metrics (others filled in)."""
    k = config.seeds
    episodes = config.budget.episodes
    values: dict[str, Any] = {
        "returns": [[0.0] * episodes] * k,
        "episode_steps": [[100] * episodes] * k,
        "eval_returns": [[0.0]] * k,
    }
    for name in METRIC_NAMES:
        values[name] = per_seed.get(name, [episodes + 1 if "threshold" in name else 0.0] * k)
    values["reached"] = [False] * k
    return {
        "arm": config.arm,
        "seeds": config.seed_list,
        "config": config.to_dict(),
        "censoring": {"episodes": episodes, "step_ceiling": 10_000},
        "per_seed": values,
        "aggregate": {},
        "timing": {"wall_s": 10.0},
        "code": None,
    }


def test_candidates_are_the_top_of_each_scenario_on_fresh_disjoint_seeds(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    plan = plan_for(spec)
    # The top 2 of each scenario, each against its own baseline: ranking across scenarios
    # would pick only σ 0.05's trials (the easier task).
    by_scenario = {c["trial_id"]: c["scenario"] for c in plan["candidates"]}
    assert by_scenario == {"b": 0, "c": 0, "e": 1, "d": 1}
    assert set(plan["baselines"]) == {"0", "1"}
    assert plan["alpha_each"] == pytest.approx(0.05 / 4)
    # Three rounds, each a fresh trial seed, none of the search's, no agent shared.
    seeds = [r["seed"] for r in plan["rounds"]]
    assert len(seeds) == 4 and len(set(seeds)) == 4 and not set(seeds) & set(range(5))
    agents = [set(confirm.run_config(plan, "candidate-0", r).seed_list) for r in range(4)]
    searched = {
        s
        for t in summary(spec)["trials"]
        for s in TrialConfig.from_dict(t["trial_config"]).seed_list
    }
    assert all(not a & searched for a in agents)
    assert not (agents[0] & agents[1] or agents[1] & agents[2] or agents[0] & agents[2])
    config = confirm.run_config(plan, "baseline-1", 2)
    assert config.arm == "baseline" and config.scenario.obs_noise_std == 0.05
    assert (config.seed, config.seeds, config.budget.episodes) == (seeds[2], 2, 10)


def test_a_race_needs_a_baseline(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, SPEC + "baseline: false\n")
    with pytest.raises(ConfigError, match="baseline: is false"):
        plan_for(spec)


def race_rounds(
    spec: SweepSpec, plan: dict[str, Any], metrics: dict[str, dict[str, list[float]]], count: int
) -> list[dict[str, Any]]:
    """``count`` rounds in which run NAME has per-seed ``metrics[NAME]`` every round."""
    out = []
    for r in range(count):
        runs = {
            name: fake_run(confirm.run_config(plan, name, r), **values)
            for name, values in metrics.items()
        }
        out.append({"round": r, "seed": plan["rounds"][r]["seed"], "runs": runs, "failed": {}})
    return out


def test_ties_are_broken_by_the_stated_second_metric(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, ONE_SCENARIO)
    plan = plan_for(spec)
    assert [c["trial_id"] for c in plan["candidates"]] == ["b", "c"]
    # The same AUC on every seed for both candidates: a tie on the race metric. Only the
    # searched second (candidate-1, "c") reaches the threshold: it must rank first.
    rounds = race_rounds(
        spec,
        plan,
        {
            "candidate-0": {"auc": [5.0, 5.0]},
            "candidate-1": {"auc": [5.0, 5.0], "episodes_to_threshold": [4, 6]},
            "baseline-0": {"auc": [5.0, 5.0]},
        },
        count=3,
    )
    state = confirm.race_state(spec, plan, rounds)
    assert state["ranking"][2] == "episodes_to_threshold Δ mean desc"
    assert [row["trial_id"] for row in state["candidates"]] == ["c", "b"]
    # Ranked first is not a best: only a candidate decided better is one (issue 28, 5c).
    assert state["best"] is None and not state["best_decided"]


def test_a_failed_candidate_is_decided_failed_and_the_race_goes_on(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, ONE_SCENARIO)
    plan = plan_for(spec)
    metrics = {"candidate-0": {"auc": [3.0, 4.0]}, "baseline-0": {"auc": [1.0, 2.0]}}
    rounds = race_rounds(spec, plan, metrics, count=1)
    rounds[0]["failed"] = {"candidate-1": "DivergenceError: non-finite TD loss"}
    state = confirm.race_state(spec, plan, rounds)
    row = {r["run"]: r for r in state["candidates"]}
    assert row["candidate-1"]["verdict"] == "failed" and not row["candidate-1"]["live"]
    assert "DivergenceError" in row["candidate-1"]["failure"]
    assert state["live"] == ["candidate-0"] and not state["finished"]
    assert confirm.round_runs(plan, state["live"]) == ["candidate-0", "baseline-0"]
    # Three more rounds of candidate-0 alone end the race; the failure stays.
    rounds += race_rounds(spec, plan, metrics, count=4)[1:]
    for record in rounds[1:]:
        record["runs"].pop("candidate-1", None)
    state = confirm.race_state(spec, plan, rounds)
    assert state["finished"] and state["live"] == []
    assert {r["run"]: r["verdict"] for r in state["candidates"]} == {
        # 8 seeds, each +2: only the 2 of 2^8 sign patterns alike tie with them, so
        # better at α 0.025 at the last look (at 6 seeds, 2 of 2^6 are too many)
        "candidate-0": "better",
        "candidate-1": "failed",
    }
    assert state["candidates"][0]["seeds"] == 8 and state["candidates"][0]["deltas"] == [2.0] * 8
    cost = state["cost"]
    assert cost["seeds"] == 4 * 4 and cost["fixed_design_seeds"] == 3 * 8


def test_a_min_metric_is_signed_so_that_positive_is_better(tmp_path: Path) -> None:
    text = ONE_SCENARIO.replace(
        "max_seeds: 8}", "max_seeds: 8, metric: episodes_to_threshold, delta: 50}"
    )
    spec = make_spec(tmp_path, text)
    plan = plan_for(spec)
    metrics = {
        "candidate-0": {"episodes_to_threshold": [4, 6]},
        "candidate-1": {"episodes_to_threshold": [9, 9]},
        "baseline-0": {"episodes_to_threshold": [8, 8]},
    }
    state = confirm.race_state(spec, plan, race_rounds(spec, plan, metrics, count=1))
    deltas = {r["run"]: r["deltas"] for r in state["candidates"]}
    assert deltas == {"candidate-0": [4.0, 2.0], "candidate-1": [-1.0, -1.0]}


def test_a_round_baseline_is_keyed_by_the_plans_code_not_todays(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    old = {**code_fingerprint(), "baseline_source_sha256": "0" * 64}
    plan = plan_for(spec, code=old)
    config = confirm.run_config(plan, "baseline-0", 0)
    key = confirm.round_baseline_key(plan, "baseline-0", 0)
    assert key != baseline_key(config)  # today's code: another key
    assert key == baseline_key(config, confirm.baseline_code(old))


def write_sweep(tmp_path: Path, plan: dict[str, Any]) -> Path:
    exp = tmp_path / "res" / "racing"
    (exp / "confirm").mkdir(parents=True)
    (exp / "spec.yaml").write_text(SPEC)
    (exp / "confirm" / "plan.json").write_text(json.dumps(plan))
    return exp


def aesweep(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return run_main(*args, cwd=cwd)  # (each call here is refused, or reads, before Ray)


def test_a_race_under_other_code_is_refused_before_ray_starts(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    other = {**code_fingerprint(), "source_sha256": "f" * 64}
    exp = write_sweep(tmp_path, plan_for(spec, code=other))
    proc = aesweep("confirm", str(exp), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "ran under other code than the race" in line and "source_sha256 ffffffffffff" in line
    assert "Ray" not in proc.stdout and not (exp / "confirm.json").exists()
    assert "ATEN_CPU_CAPABILITY" not in line  # the kernels compute alike: no such hint


def test_a_refusal_for_other_kernels_names_the_settings_that_differ() -> None:
    """The hint names what torch takes (lower case: it ignores "AVX2"), and NumPy's BLAS
    core only where the act step (NumPy's) is what differs."""
    code = code_fingerprint()
    kernels = code["numerics_kernels"]
    assert isinstance(kernels, dict)
    act = {**code, "numerics_kernels": {**kernels, "act": "0" * 16}}
    torch_only = {**code, "cpu_capability": "AVX2", "numerics_kernels": {**kernels, "learn": "x"}}
    assert confirm.kernels_hint(code, code) == ""
    hint = confirm.kernels_hint(act, code)
    assert "OPENBLAS_CORETYPE" in hint and "ATEN_CPU_CAPABILITY" not in hint
    hint = confirm.kernels_hint(torch_only, code)
    assert "ATEN_CPU_CAPABILITY=avx2 " in hint and "OPENBLAS_CORETYPE" not in hint
    old_plan = {k: v for k, v in torch_only.items() if not k.startswith("numerics")}
    assert "ATEN_CPU_CAPABILITY=avx2 " in confirm.kernels_hint(
        old_plan, {**code, "cpu_capability": "DEFAULT"}
    )


def test_adopted_code_pools_the_old_runs_only_after_a_check_of_the_cheapest(
    tmp_path: Path,
) -> None:
    """--adopt-code's pieces: the check run is the kept candidate of fewest env steps in the
    latest round that kept one; only numbers count in the comparison; an adopted plan pools
    the old code's runs and still refuses a third code's."""
    spec = make_spec(tmp_path, ONE_SCENARIO)
    old = {**code_fingerprint(), "source_sha256": "a" * 64}
    plan = plan_for(spec, code=old)
    exp = write_sweep(tmp_path, plan)
    metrics = {"candidate-0": {}, "candidate-1": {}, "baseline-0": {}}
    (record,) = race_rounds(spec, plan, metrics, count=1)
    for name, run in record["runs"].items():
        run["code"] = old
        run["timing"]["env_steps"] = {"candidate-0": 900, "candidate-1": 500, "baseline-0": 1}[name]
    (exp / "confirm" / "rounds").mkdir()
    (exp / "confirm" / "rounds" / "round-0.json").write_text(json.dumps(record))
    # Round 1 in flight kept nothing yet: round 0's cheaper candidate, and its baseline.
    checks = confirm.adoption_checks(exp, plan)
    assert [(r, name) for r, name, _ in checks] == [(0, "candidate-1"), (0, "baseline-0")]
    kept = checks[0][2]
    assert kept == record["runs"]["candidate-1"]
    # A run round 1 kept as it finished is later: its candidate is the one to check.
    (exp / "confirm" / "rounds" / "round-1").mkdir()
    late = {**record["runs"]["candidate-0"], "code": old}
    (exp / "confirm" / "rounds" / "round-1" / "candidate-0.json").write_text(json.dumps(late))
    assert [(r, n) for r, n, _ in confirm.adoption_checks(exp, plan)] == [
        (1, "candidate-0"),
        (0, "baseline-0"),
    ]

    again = json.loads(json.dumps(kept))
    again["timing"]["wall_s"] = 99.0  # how long it took, where and when: not numbers
    again["code"] = code_fingerprint()
    again["resumes"] = [{"exact": True}]
    assert confirm.numbers_differ(kept, again) is None
    # A newer code's annotation of the aggregate is no number; a figure both state is.
    kept["aggregate"] = {"auc": {"mean": 1.5, "iqm": 1.0}}
    again["aggregate"] = {"auc": {"mean": 1.5, "iqm": 1.0, "few_seeds": False}}
    assert confirm.numbers_differ(kept, again) is None
    again["aggregate"]["auc"]["iqm"] = 1.25
    assert confirm.numbers_differ(kept, again) == "aggregate.auc"
    again["aggregate"] = {"auc": {"mean": 1.5, "iqm": 1.0}, "final_return": {"mean": 0.0}}
    assert confirm.numbers_differ(kept, again) == "aggregate.final_return"
    again["aggregate"] = kept["aggregate"]
    again["per_seed"]["auc"][1] += 1e-12  # one seed's AUC, off in the last bits
    assert confirm.numbers_differ(kept, again) == "per_seed"
    again = {**json.loads(json.dumps(kept)), "timing": {"wall_s": 1.0, "env_steps": 501}}
    assert confirm.numbers_differ(kept, again) == "timing.env_steps"

    new = code_fingerprint()
    with pytest.raises(SweepError, match="cannot be pooled"):
        confirm.load_rounds(exp, {**plan, "code": new})  # not adopted: refused
    checked_by = [(0, "candidate-1"), (0, "baseline-0")]
    adopted = confirm.adopt_code(plan, new, checked_by, "2026-12-17T21:00:00Z")
    assert adopted["code"] == new and plan["code"] == old  # a new plan; the old one unchanged
    (entry,) = adopted["code_history"]
    assert entry["code"] == old and entry["checked_by"] == [
        {"round": 0, "run": "candidate-1"},
        {"round": 0, "run": "baseline-0"},
    ]
    assert confirm.load_rounds(exp, adopted) == [record]  # the old code's round is pooled
    confirm.check_continue(exp, spec, adopted, {}, new)  # and the new code continues it
    third = {**new, "source_sha256": "c" * 64}
    assert confirm.pooled_code_change(adopted, third, "x") is not None
    with pytest.raises(SweepError, match="--adopt-code"):
        confirm.check_continue(exp, spec, adopted, {}, third)
    confirm.check_continue(exp, spec, adopted, {}, third, adopting=True)


def test_a_continue_under_another_decision_rule_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The plan records what the race rule decides on a fixed battery; a rule that
    decides otherwise is refused, an older plan without the record is not."""
    spec = make_spec(tmp_path, DECIDABLE)  # a race that can decide: its rule matters
    plan = plan_for(spec)
    exp = write_sweep(tmp_path, plan)
    code = plan["code"]
    assert plan["rule_sha256"] == confirm.plan_rule(plan)  # pure: the same again
    confirm.check_continue(exp, spec, plan, {}, code)
    older = {k: v for k, v in plan.items() if k != "rule_sha256"}
    confirm.check_continue(exp, spec, older, {}, code)
    # A rule that spends all of α at the first look decides otherwise.
    spend_all = lambda t, alpha, kind: np.full_like(np.asarray(t, dtype=float), alpha)  # noqa: E731
    monkeypatch.setattr(race, "spending", spend_all)
    race.rule_fingerprint.cache_clear()
    race.spent_rows.cache_clear()
    try:
        assert confirm.plan_rule(plan) != plan["rule_sha256"]
        with pytest.raises(SweepError, match="decides otherwise than the one the race started"):
            confirm.check_continue(exp, spec, plan, {}, code)
    finally:
        monkeypatch.undo()
        race.rule_fingerprint.cache_clear()
        race.spent_rows.cache_clear()


def test_other_settings_for_a_started_race_are_refused(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    exp = write_sweep(tmp_path, plan_for(spec))
    proc = aesweep("confirm", str(exp), "--round-seeds", "4", cwd=tmp_path)
    assert proc.returncode == 2 and "already holds a race" in proc.stderr, proc.stderr
    more = aesweep("confirm", str(exp), "--max-seeds", "10", cwd=tmp_path)  # no ceiling
    assert more.returncode == 2 and "cannot go past 8" in more.stderr, more.stderr
    bad = aesweep("confirm", str(exp), "--round-seeds", "3", "--max-seeds", "8", cwd=tmp_path)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.strip() == (
        "aesweep: error: --max-seeds: must be a multiple of round_seeds (3), got 8"
    )


def test_flags_resolve_over_the_spec(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    race = confirm.settings(spec, {"alpha": 0.1, "seeds": 8})
    assert (race.round_seeds, race.max_seeds, race.rounds, race.alpha) == (8, 8, 1, 0.1)
    assert confirm.settings(spec, {}).to_dict() == {
        "top": 2,
        "round_seeds": 2,
        "max_seeds": 8,
        "alpha": 0.05,
        "delta": 20.0,
        "metric": "auc",
        "episodes": 10,
        "spending": confirm.DEFAULT_SPENDING,
        "ceiling_seeds": 8,
    }


def test_a_decided_candidate_keeps_its_verdict_when_its_baseline_fails_later(
    tmp_path: Path,
) -> None:
    spec = make_spec(tmp_path, DECIDABLE)
    plan = plan_for(spec)
    # candidate-0 is far ahead on every seed: decided better after 16 seeds (all 16 Δ
    # positive: a sign-flip level of 2/65536); candidate-1 is not.
    metrics = {
        "candidate-0": {"auc": [100.0 + k for k in range(8)]},
        "candidate-1": {"auc": [(-1.0) ** k * 60 + k for k in range(8)]},
        "baseline-0": {"auc": [0.0] * 8},
    }
    rounds = race_rounds(spec, plan, metrics, count=2)
    state = confirm.race_state(spec, plan, rounds)
    row = {r["run"]: r for r in state["candidates"]}
    assert row["candidate-0"]["verdict"] == "better" and row["candidate-0"]["seeds"] == 16
    assert state["live"] == ["candidate-1"] and state["best"]["run"] == "candidate-0"
    # Round 3 runs candidate-1 alone, and the baseline diverges there.
    third = race_rounds(spec, plan, metrics, count=3)[2]
    third["runs"] = {"candidate-1": third["runs"]["candidate-1"]}
    third["failed"] = {"baseline-0": "DivergenceError: non-finite TD loss"}
    state = confirm.race_state(spec, plan, [*rounds, third])
    row = {r["run"]: r for r in state["candidates"]}
    assert row["candidate-0"]["verdict"] == "better"  # decided before the failure
    assert row["candidate-1"]["verdict"] == "failed"
    assert "its baseline failed" in row["candidate-1"]["failure"]
    assert state["finished"] and state["best_decided"]
    assert state["best"]["run"] == "candidate-0"


def test_with_every_candidate_worse_there_is_no_best(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, DECIDABLE)
    plan = plan_for(spec)
    metrics = {
        "candidate-0": {"auc": [-100.0 - k for k in range(8)]},
        "candidate-1": {"auc": [-50.0 - k for k in range(8)]},
        "baseline-0": {"auc": [0.0] * 8},
    }
    state = confirm.race_state(spec, plan, race_rounds(spec, plan, metrics, count=2))
    assert [r["verdict"] for r in state["candidates"]] == ["worse", "worse"]
    assert state["finished"] and state["best"] is None and not state["best_decided"]
    assert state["verdict_counts"]["worse"] == 2


def test_restated_flags_continue_and_a_foreign_round_file_is_refused(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    plan = plan_for(spec)
    exp = write_sweep(tmp_path, plan)
    code = plan["code"]
    confirm.check_continue(exp, spec, plan, {"max_seeds": 8, "top": 2}, code)  # no change
    with pytest.raises(SweepError, match="already holds a race"):
        confirm.check_continue(exp, spec, plan, {"round_seeds": 4}, code)
    record = race_rounds(spec, plan, {"candidate-0": {}, "baseline-0": {}}, count=1)[0]
    record["seed"] += 1  # another race's round 0
    (exp / "confirm" / "rounds").mkdir()
    (exp / "confirm" / "rounds" / "round-0.json").write_text(json.dumps(record))
    with pytest.raises(SweepError, match="not this race's round 0"):
        confirm.load_rounds(exp, plan)


RACE_SPEC = """\
name: listed
seeds: 2
ae: {max_steps: 50, dataset_size: 500, validation_size: 100}
budget: {episodes: 10}
metrics: {window: 2, eval_episodes: 1}
candidates:
  - {name: small, ae.latent_dim: 2}
  - {name: big, ae.latent_dim: 8, ae.noise_std: 0.1}
scenarios: [0.01, 0.05]
confirm: {round_seeds: 8, max_seeds: 24}
"""


def test_a_race_spec_races_each_candidate_in_every_scenario(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, RACE_SPEC)
    plan = confirm.make_plan(spec, {"trials": []}, confirm.settings(spec, {}), code_fingerprint())
    rows = {c["trial_id"]: c for c in plan["candidates"]}
    assert list(rows) == ["small-s0", "big-s0", "small-s1", "big-s1"]
    assert plan["alpha_each"] == pytest.approx(0.05 / 4)
    assert all(c["source"] == "spec" and c["searched"] is None for c in rows.values())
    big = confirm.run_config(plan, rows["big-s1"]["run"], 2)
    assert (big.ae.latent_dim, big.ae.noise_std, big.scenario.obs_noise_std) == (8, 0.1, 0.05)
    assert (big.seed, big.seeds, big.arm) == (plan["rounds"][2]["seed"], 8, "ae")
    assert confirm.run_config(plan, "baseline-1", 0).arm == "baseline"
    # A clear +30 for one candidate, nothing for the others: decided, and named as listed.
    metrics = {c["run"]: {"auc": [0.0] * 8} for c in rows.values()}
    metrics[rows["big-s0"]["run"]] = {"auc": [30.0 + i for i in range(8)]}
    metrics |= {"baseline-0": {"auc": [0.0] * 8}, "baseline-1": {"auc": [0.0] * 8}}
    state = confirm.race_state(spec, plan, race_rounds(spec, plan, metrics, 3))
    assert state["best"]["trial_id"] == "big-s0" and state["best_decided"]
    choice = confirm.best_choice(spec, state, None)
    assert choice is not None and choice.trial_id == "big-s0"
    assert "trial big-s0 (listed 2)" in choice.header and choice.header.startswith(
        "# decided better"
    )


def test_a_bad_flag_is_refused_before_ray_starts(tmp_path: Path) -> None:
    # The spec's window is 2 episodes; a race of 1 episode has no moving average.
    exp = tmp_path / "res" / "racing"
    exp.mkdir(parents=True)
    (exp / "spec.yaml").write_text(SPEC.replace("window: 2", "window: 5"))
    proc = aesweep("confirm", str(exp), "--episodes", "3", cwd=tmp_path)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line == "aesweep: error: --episodes: must be >= metrics.window (5), got 3"
    assert "Ray" not in proc.stdout and not (exp / "confirm").exists()


def test_a_bound_next_to_a_decision_edge_shows_which_side_it_is_on() -> None:
    # The study's paper latent 2 was decided equivalent with its lower bound at −26.97 of
    # δ 27: "-27.0" read as touching the edge.
    decision = {"mean": -2.406, "lower": -26.968665, "upper": 21.3405}
    assert confirm.bounds_text(decision, 27.0) == "-2.4 [-26.97, +21.3]"
    assert confirm.bounds_text({"mean": 3.0, "lower": 0.04, "upper": 27.0004}, 27.0) == (
        "+3.0 [+0.04, +27.0004]"
    )
    # Away from the edges, and exactly on them, one digit as before; ∞ before any bound.
    assert confirm.bounds_text({"mean": 1.0, "lower": -14.54, "upper": 27.0}, 27.0) == (
        "+1.0 [-14.5, +27.0]"
    )
    assert confirm.bounds_text({"mean": 1.0, "lower": None, "upper": None}, 27.0) == (
        "+1.0 [−∞, +∞]"
    )


def test_the_committed_study_race_reproduces_from_its_rounds() -> None:
    # docs/results/study/race: the finished race of issue 20. Its decisions and bounds come
    # back from its rounds under this code, and the ranking puts the undecided candidate
    # with the largest mean Δ above the equivalent ones (equivalence excludes a gain).
    exp = location(str(Path(__file__).parent.parent / "docs/results/study/race"), "DIR")
    plan = json.loads((exp / "confirm" / "plan.json").read_text())
    state = confirm.race_state(load_experiment_spec(exp), plan, confirm.load_rounds(exp, plan))
    stored = json.loads((exp / "confirm.json").read_text())
    decided = {r["trial_id"]: r["decision"] for r in state["candidates"]}
    for row in stored["candidates"]:
        got = decided[row["trial_id"]]
        assert got["verdict"] == row["decision"]["verdict"] and got["seeds"] == row["seeds"]
        for edge in ("lower", "upper"):
            assert got[edge] == pytest.approx(row["decision"][edge], abs=1e-9)
    order = [r["trial_id"] for r in state["candidates"]]
    assert order[0] == "paper-latent-4" and state["best"] is None  # none decided better
    assert order[-1] == "paper-latent-12"  # worse: last


# ---------------------------------------------------------------------------
# Defects found by a review and a new user (issue 28, item 6), and best.yaml (5c)


def test_a_baseline_cached_under_another_autoencoder_source_pools(tmp_path: Path) -> None:
    """A baseline's numbers come from the plain DQN's modules alone (its cache key holds
    only their code): one cached by a race under another autoencoder source is pooled;
    one under other baseline code is refused, by the same check a fresh result gets."""
    spec = make_spec(tmp_path, ONE_SCENARIO)
    plan = plan_for(spec)
    exp = write_sweep(tmp_path, plan)
    metrics = {"candidate-0": {}, "candidate-1": {}, "baseline-0": {}}
    (record,) = race_rounds(spec, plan, metrics, count=1)
    for run in record["runs"].values():
        run["code"] = plan["code"]
    other_ae = {**plan["code"], "source_sha256": "e" * 64}  # another race's AE code
    record["runs"]["baseline-0"] = {**record["runs"]["baseline-0"], "code": other_ae}
    (exp / "confirm" / "rounds").mkdir()
    (exp / "confirm" / "rounds" / "round-0.json").write_text(json.dumps(record))
    assert len(confirm.load_rounds(exp, plan)) == 1
    # The candidate's own code must be the race's: its AE source is in its numbers.
    record["runs"]["candidate-0"]["code"] = other_ae
    (exp / "confirm" / "rounds" / "round-0.json").write_text(json.dumps(record))
    with pytest.raises(SweepError, match="ran under other code"):
        confirm.load_rounds(exp, plan)
    record["runs"]["candidate-0"]["code"] = plan["code"]
    other_dqn = {**plan["code"], "baseline_source_sha256": "d" * 64}
    record["runs"]["baseline-0"]["code"] = other_dqn
    (exp / "confirm" / "rounds" / "round-0.json").write_text(json.dumps(record))
    with pytest.raises(SweepError, match="in the baseline's own code"):
        confirm.load_rounds(exp, plan)


def race_spec_state(tmp_path: Path, candidate_auc: float) -> tuple[SweepSpec, dict[str, Any]]:
    """A finished race of RACE_SPEC's four candidates, each at ``candidate_auc`` against
    a baseline at 0 on every seed."""
    spec = make_spec(tmp_path, RACE_SPEC)
    plan = confirm.make_plan(spec, {"trials": []}, confirm.settings(spec, {}), code_fingerprint())
    metrics = {c["run"]: {"auc": [candidate_auc + i for i in range(8)]} for c in plan["candidates"]}
    metrics |= {"baseline-0": {"auc": [0.0] * 8}, "baseline-1": {"auc": [0.0] * 8}}
    return spec, confirm.race_state(spec, plan, race_rounds(spec, plan, metrics, 3))


def test_best_yaml_is_the_baseline_when_nothing_is_decided_better(tmp_path: Path) -> None:
    spec, state = race_spec_state(tmp_path, -60.0)
    assert state["finished"] and {r["verdict"] for r in state["candidates"]} == {"worse"}
    choice = confirm.best_choice(spec, state, None)
    assert choice is not None and choice.trial_id == "baseline"
    assert choice.config["arm"] == "baseline" and choice.config["scenario"]["obs_noise_std"] == 0.01
    header = choice.header.splitlines()
    assert header[0].startswith("# the baseline (σ_env 0.01, scenario 0 of 2): no candidate")
    # Every candidate's decision and bounds, one line each.
    # Each against its own scenario's baseline, and said so.
    assert sorted(line.split(":")[0] for line in header[1:]) == [
        "#   big-s0 (σ_env 0.01)",
        "#   big-s1 (σ_env 0.05)",
        "#   small-s0 (σ_env 0.01)",
        "#   small-s1 (σ_env 0.05)",
    ]
    assert all(": worse, " in line and line.endswith(" 24 seeds") for line in header[1:])


def test_an_earlier_rounds_best_yaml_does_not_outlive_a_race_where_all_end_worse(
    tmp_path: Path,
) -> None:
    """A race spec whose every candidate ends worse used to leave an earlier best.yaml in
    place (there was no searched best to write instead)."""
    from aesweep.sweep import write_outputs

    _, state = race_spec_state(tmp_path, -60.0)
    exp = tmp_path / "res" / "listed"
    exp.mkdir(parents=True)
    (exp / "spec.yaml").write_text(RACE_SPEC)
    (exp / "best.yaml").write_text("# an earlier round's pick\narm: ae\n")
    (exp / "confirm.json").write_text(json.dumps(state))
    write_outputs(exp)
    text = (exp / "best.yaml").read_text()
    assert text.startswith("# the baseline") and "arm: baseline" in text


def test_a_new_race_in_the_same_folder_takes_fresh_seeds(tmp_path: Path) -> None:
    """The same race spec raced again (a new name, or its confirm folder moved away) got
    the same seeds, and so re-tested the same baselines; a race spec's plan checked
    nothing, having no searched trials. Every race's seeds are now kept under DIR/races/
    and skipped by the next."""
    spec = make_spec(tmp_path, RACE_SPEC)
    first_dir = tmp_path / "res" / "listed"
    first_dir.mkdir(parents=True)
    settings = confirm.settings(spec, {})
    first = confirm.make_plan(spec, {"trials": []}, settings, code_fingerprint())
    confirm.record_race(first_dir, first)
    confirm.record_race(first_dir, first)  # idempotent: one record
    earlier = confirm.earlier_races(tmp_path / "res" / "again")
    assert [e["sweep"] for e in earlier] == ["listed"]
    second = confirm.make_plan(spec, {"trials": []}, settings, code_fingerprint(), earlier)
    old = {r["seed"] for r in first["rounds"]}
    new = {r["seed"] for r in second["rounds"]}
    assert len(new) == len(old) == 3 and not old & new
    agents = [
        set(confirm.run_config(plan, "baseline-0", r).seed_list)
        for plan in (first, second)
        for r in range(3)
    ]
    assert not set().union(*agents[:3]) & set().union(*agents[3:])
    # Another folder knows nothing of it: the same spec there gets the first race's seeds.
    assert confirm.earlier_races(tmp_path / "elsewhere" / "listed") == []


def test_two_races_started_at_once_under_one_folder_take_different_seeds(
    tmp_path: Path,
) -> None:
    """Each race read the races before it, then recorded its own seeds: a second race
    started in between read the same earlier races and drew the same seeds. A new race
    now picks and records its seeds holding the folder's races/ lock."""
    spec = make_spec(tmp_path, RACE_SPEC)
    settings = confirm.settings(spec, {})
    plans: dict[str, dict[str, Any]] = {}

    def make(earlier: list[dict[str, Any]]) -> dict[str, Any]:
        return confirm.make_plan(spec, {"trials": []}, settings, code_fingerprint(), earlier)

    def second() -> None:
        plans["second"], _ = confirm.new_plan(tmp_path / "res" / "second", make)

    def first(earlier: list[dict[str, Any]]) -> dict[str, Any]:
        # The second race starts while the first has read the races but not yet
        # recorded its own (tried without the lock: both drew the same seeds).
        thread.start()
        return make(earlier)

    thread = threading.Thread(target=second)
    plans["first"], _ = confirm.new_plan(tmp_path / "res" / "first", first)
    thread.join()
    seeds = {name: {r["seed"] for r in plan["rounds"]} for name, plan in plans.items()}
    assert len(seeds["first"]) == len(seeds["second"]) == 3
    assert not seeds["first"] & seeds["second"]
    assert (tmp_path / "res" / "first" / "confirm" / "plan.json").exists()
    records = sorted(p.name for p in (tmp_path / "res" / "races").glob("*.race.json"))
    assert [name.split("-")[0] for name in records] == ["first", "second"]


def test_a_plan_once_written_is_never_replaced_by_a_second_start(tmp_path: Path) -> None:
    """Two `confirm`s of one sweep at once both found no plan; the second overwrote the
    first's. The plan is now looked for again under the lock."""
    spec = make_spec(tmp_path, RACE_SPEC)
    settings = confirm.settings(spec, {})
    exp = tmp_path / "res" / "listed"

    def make(earlier: list[dict[str, Any]]) -> dict[str, Any]:
        return confirm.make_plan(spec, {"trials": []}, settings, code_fingerprint(), earlier)

    first, _ = confirm.new_plan(exp, make)
    again, earlier = confirm.new_plan(exp, lambda e: pytest.fail("a second plan was made"))
    assert again == first and earlier == []


def test_a_plan_from_before_the_numerics_records_this_hosts_from_now_on() -> None:
    code = code_fingerprint()
    old_code = {k: v for k, v in code.items() if k not in ("numerics", "numerics_kernels")}
    old = {"code": old_code, "rounds": []}
    upgraded = confirm.with_numerics(old, code)
    assert upgraded is not None and upgraded["code"] == code
    assert confirm.with_numerics(upgraded, code) is None  # recorded: nothing to do
    # From now on a run must compute as this host does, not only share its name.
    other = {**code, "numerics": "0" * 16}
    assert confirm.code_change(upgraded["code"], other, "a run") is not None
    assert confirm.code_change(old_code, other, "a run") is None  # the name alone


def test_the_race_takes_only_trials_that_ran_their_whole_budget(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, ONE_SCENARIO)
    trials = summary(spec)["trials"]
    for t in trials:
        t["finished_budget"] = t["trial_id"] != "b"  # b: stopped early by ASHA
    chosen = [t["trial_id"] for t in confirm.top_trials(spec, {"trials": trials}, 2)]
    assert chosen == ["c", "a"]


def test_the_docs_state_each_sequences_own_level() -> None:
    """Each candidate's sequence is a 1 − α/m one; only all m together hold at 1 − α.
    docs/results.md headed the study's bounds "[95 % sequence]", the family's level."""
    root = Path(__file__).parent.parent
    stored = json.loads((root / "docs/results/study/race/confirm.json").read_text())
    level = confirm.level_text(stored)
    assert level == "99.3 % sequence each (95 % for all 7 at once)"
    results = (root / "docs/results.md").read_text()
    (heading,) = [line for line in results.splitlines() if line.startswith("| candidate |")][:1]
    assert "99.3 % sequence" in heading and "[95 % sequence]" not in results


def test_a_verdict_that_owes_itself_to_the_flip_set_is_marked_marginal_by_the_race() -> None:
    """The study's paper latent 2 was called equivalent under the shipped reference set
    and undecided under most others (a hand-written caveat in docs/results.md). The race
    now says so itself: its state marks it marginal, and the text status shows says why."""
    exp = location(str(Path(__file__).parent.parent / "docs/results/study/race"), "DIR")
    plan = json.loads((exp / "confirm" / "plan.json").read_text())
    state = confirm.race_state(load_experiment_spec(exp), plan, confirm.load_rounds(exp, plan))
    rows = {r["trial_id"]: r for r in state["candidates"]}
    assert {name for name, row in rows.items() if row["marginal"]} == {"paper-latent-2"}
    latent_2 = rows["paper-latent-2"]
    assert 0.25 < latent_2["stability"] < 0.55  # 39.5 % of 1,000 sets in the study's check
    assert (
        rows["paper-latent-12"]["stability"] == 1.0 and rows["paper-latent-4"]["stability"] is None
    )
    text = confirm.verdict_text(latent_2, 27.0)
    assert text.startswith("equivalent (no effect larger than ±27), marginal: only")
    assert "of 200 other sign-flip sets give it" in text


def test_a_race_begun_under_a_ceiling_can_be_extended_up_to_it(tmp_path: Path) -> None:
    """α spent over ``ceiling_seeds`` (16): the race stops at ``max_seeds`` (8), its
    seeds drawn up to the ceiling, and `--max-seeds 16` goes on with the same looks'
    spending; past the ceiling, or on a race without one, it is refused, saying why."""
    spec = make_spec(
        tmp_path,
        ONE_SCENARIO.replace("max_seeds: 8}", "max_seeds: 8, ceiling_seeds: 16, alpha: 0.4}"),
    )
    plan = plan_for(spec)
    assert plan["settings"]["ceiling_seeds"] == 16 and len(plan["rounds"]) == 8
    exp = write_sweep(tmp_path, plan)
    code = plan["code"]
    small = {"auc": [50.0, -50.0]}  # never decided: the sequence stays at ±50
    metrics = {"candidate-0": small, "candidate-1": small, "baseline-0": {"auc": [0.0, 0.0]}}
    rounds = race_rounds(spec, plan, metrics, count=4)
    state = confirm.race_state(spec, plan, rounds)
    assert state["finished"] and state["rounds_planned"] == 4
    confirm.check_continue(exp, spec, plan, {"max_seeds": 16}, code)
    longer = confirm.extended_plan(plan, {"max_seeds": 16})
    assert longer is not None and longer["settings"]["max_seeds"] == 16
    assert longer["extensions"] == [{"from": 8, "to": 16}]
    assert confirm.plan_rule(longer) == plan["rule_sha256"]  # the same rule: same spending
    state = confirm.race_state(spec, longer, rounds)
    assert not state["finished"] and state["rounds_planned"] == 8 and len(state["live"]) == 2
    with pytest.raises(SweepError, match="cannot go past 16: more looks would spend α again"):
        confirm.check_continue(exp, spec, plan, {"max_seeds": 32}, code)
    plain = plan_for(make_spec(tmp_path, ONE_SCENARIO))
    # (A ceiling the stop cannot decide under is refused at the start, naming the fewest.)
    with pytest.raises(ConfigError, match=r"8 seeds \(α spent over 16\) can never.*could is 10"):
        make_spec(
            tmp_path, ONE_SCENARIO.replace("max_seeds: 8}", "max_seeds: 8, ceiling_seeds: 16}")
        )
    with pytest.raises(SweepError, match="spends its α over 8 seeds"):
        confirm.check_continue(exp, spec, plain, {"max_seeds": 16}, code)


def test_a_file_of_candidates_is_raced_against_the_sweeps_baseline(tmp_path: Path) -> None:
    """`confirm --candidates FILE`: trial ids of the sweep (in their own scenario) and
    configs (in every scenario), instead of the search's top; α over those listed."""
    spec = make_spec(tmp_path)
    listed = tmp_path / "listed.yaml"
    listed.write_text("candidates:\n  - a\n  - {name: wide, ae.latent_dim: 6}\n")
    chosen = confirm.listed_in_file(str(listed), spec, summary(spec))
    assert [(c["trial_id"], c["scenario"]) for c in chosen] == [
        ("a", 0),
        ("wide-s0", 0),
        ("wide-s1", 1),
    ]
    race = confirm.settings(spec, {}, candidates=len(chosen))
    plan = confirm.make_plan(spec, summary(spec), race, code_fingerprint(), None, chosen)
    assert plan["alpha_each"] == pytest.approx(0.05 / 3)
    assert {c["source"] for c in plan["candidates"]} == {"file"}
    rows = {c["trial_id"]: c for c in plan["candidates"]}
    assert rows["a"]["searched"]["metrics"]["auc"] == -100.0 and rows["wide-s1"]["searched"] is None
    assert confirm.run_config(plan, rows["wide-s1"]["run"], 0).ae.latent_dim == 6
    assert set(plan["baselines"]) == {"0", "1"}
    for text, message in (
        ("candidates: [zz]\n", r"candidates\[0\]: 'zz' is not a finished trial of this sweep"),
        ("candidates: [a, a]\n", r"'a' is listed twice"),
        ("candidates: [a, {ae.latnt_dim: 3}]\n", r"candidates\[1\]\.ae\.latnt_dim: not a field"),
        ("candidate: [a]\n", r"unknown key 'candidate'"),
        ("candidates: []\n", r"candidates must be a non-empty list"),
    ):
        listed.write_text(text)
        with pytest.raises(ConfigError, match=message):
            confirm.listed_in_file(str(listed), spec, summary(spec))


def test_a_bad_candidates_file_is_refused_before_ray_starts(tmp_path: Path) -> None:
    exp = tmp_path / "res" / "racing"
    exp.mkdir(parents=True)
    (exp / "spec.yaml").write_text(SPEC)
    listed = tmp_path / "listed.yaml"
    listed.write_text("candidates: [nosuchtrial]\n")
    proc = aesweep("confirm", str(exp), "--candidates", str(listed), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "listed.yaml: candidates[0]: 'nosuchtrial' is not a finished trial" in line
    assert "Ray" not in proc.stdout and not (exp / "confirm").exists()
    # A race already there is continued, never replaced by a list.
    spec = make_spec(tmp_path)
    write_sweep(tmp_path, plan_for(spec))
    again = aesweep("confirm", str(exp), "--candidates", str(listed), cwd=tmp_path)
    assert again.returncode == 2 and "already holds a race" in again.stderr, again.stderr


def test_a_sweep_folder_with_a_design_now_refused_still_opens(tmp_path: Path) -> None:
    """A design that can never decide is refused for a new race, not for a sweep folder
    already there (its race keeps its own design and rule): status, report and a
    continue must still read its spec. A fixed-seed confirmation from before the race
    is refused in its own words, not by a missing key."""
    exp = tmp_path / "res" / "racing"
    exp.mkdir(parents=True)
    old = SPEC.replace("max_seeds: 8}", "max_seeds: 6}")  # the old smoke race's design
    (exp / "spec.yaml").write_text(old)
    spec = load_experiment_spec(exp)
    assert spec.confirm is not None and spec.confirm.max_seeds == 6
    with pytest.raises(ConfigError, match="6 seeds can never decide"):
        make_spec(tmp_path, old)
    status = aesweep("status", str(exp), cwd=tmp_path)
    assert status.returncode == 0, status.stderr
    (exp / "confirm").mkdir()
    (exp / "confirm" / "plan.json").write_text(json.dumps({"candidates": [], "seeds": [1]}))
    proc = aesweep("confirm", str(exp), cwd=tmp_path)
    assert proc.returncode == 2 and "from before the race" in proc.stderr, proc.stderr


def test_a_planned_races_flags_are_checked_against_its_plan_not_the_spec(tmp_path: Path) -> None:
    """A race planned with --round-seeds 4 (the spec says 8): --max-seeds 12 was refused
    as "not a multiple of round_seeds (8)", the spec's, instead of saying why it cannot
    go on (its α is spent over 8 seeds)."""
    spec = make_spec(tmp_path, DECIDABLE)
    race = confirm.settings(spec, {"round_seeds": 4, "max_seeds": 8, "alpha": 0.45})
    plan = confirm.make_plan(spec, summary(spec), race, code_fingerprint())
    exp = write_sweep(tmp_path, plan)
    (exp / "spec.yaml").write_text(DECIDABLE)
    proc = aesweep("confirm", str(exp), "--max-seeds", "12", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "cannot go past 8: more looks would spend α again" in proc.stderr
