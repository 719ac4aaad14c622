"""The racing search without Ray: the plan, the sampler's proposals, the policy's steps
and the decisions, round by round on known per-seed Δ (aesweep.confirm, aesweep.search).
The same on Ray, killed and resumed: tests/test_sweep.py."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from aesweep import confirm, search
from aesweep.config import ConfigError, TrialConfig
from aesweep.fingerprint import code_fingerprint
from aesweep.results import SweepError
from aesweep.space import SweepSpec, load_sweep_spec
from tests.test_confirm import fake_run

SPEC = """\
name: racing-search
seeds: 2
ae: {max_steps: 50, dataset_size: 500, validation_size: 100}
budget: {episodes: 10}
metrics: {window: 2, eval_episodes: 1}
space:
  ae.latent_dim: {type: int, low: 1, high: 8}
search:
  sampler: random
  num_samples: 6
  seed: 3
  race: {round_seeds: 4, max_seeds: 16, alpha: 0.3, delta: 20}
"""


def make_spec(tmp_path: Path, text: str = SPEC) -> SweepSpec:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return load_sweep_spec(path)


def auc_by_latent(config: TrialConfig) -> list[float]:
    """Per-seed AUC: the baseline 0; latent ≥ 6 far ahead (+100), ≤ 2 far behind, else
    a small, noisy gain that stays undecided but above δ/2."""
    k = config.seeds
    if config.arm == "baseline":
        return [0.0] * k
    latent = config.ae.latent_dim
    if latent >= 6:
        return [100.0 + (5.0 if i % 2 else -5.0) for i in range(k)]
    if latent <= 2:
        return [-100.0 + (5.0 if i % 2 else -5.0) for i in range(k)]
    return [15.0 + (30.0 if i % 2 else -30.0) for i in range(k)]


def drive(
    spec: SweepSpec,
    auc: Callable[[TrialConfig], list[float]] = auc_by_latent,
    plan: dict[str, Any] | None = None,
    rounds: list[dict[str, Any]] | None = None,
    stop_after: int | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any]]:
    """The racing search's loop as aesweep.sweep.run_racing_search runs it, each run's
    result made up from ``auc`` instead of trained."""
    plan = plan or confirm.make_search_plan(spec, code_fingerprint())
    rounds = list(rounds or [])
    while True:
        state = confirm.race_state(spec, plan, rounds)
        if state["finished"] or len(rounds) == stop_after:
            return plan, rounds, state
        index = len(rounds)
        plan, live = confirm.plan_round(spec, plan, state, index, search.propose)
        runs = {}
        for name in confirm.round_runs(plan, live) if live else []:
            config = confirm.run_config(plan, name, index)
            runs[name] = fake_run(config, auc=auc(config))
        rounds.append({"round": index, "seed": plan["rounds"][index]["seed"], "runs": runs})


def test_a_clear_config_is_found_the_unpromising_dropped_on_fresh_shared_seeds(
    tmp_path: Path,
) -> None:
    spec = make_spec(tmp_path)
    plan, rounds, state = drive(spec)
    assert plan["alpha_each"] == pytest.approx(0.3 / 6)  # α over every config it may try
    assert state["finished"] and state["best_decided"]
    best = state["best"]
    assert best["verdict"] == "better" and best["params"]["ae.latent_dim"] >= 6
    assert best["seeds"] == 8  # decided at its second look
    rows = {r["trial_id"]: r for r in state["candidates"]}
    for row in rows.values():
        latent = row["params"]["ae.latent_dim"]
        if latent <= 2:  # far behind: dropped after its first round, undecided
            assert row["dropped"] == "mean Δ below 10" and row["seeds"] == 4
            assert row["verdict"] == "undecided"
            assert "dropped after 4 seeds (mean Δ below 10)" in confirm.verdict_text(row, 20)
        if row["seeds"]:
            assert not row["live"]
    cut = [r for r in rows.values() if r["dropped"] and r["dropped"].startswith("the search")]
    for row in cut:  # undecided when the find ended the search: named by the find's name
        assert row["dropped"] == f"the search ended at {best['trial_id']}"
    # The search stopped at its find: the configs tried are fewer than it might try.
    assert state["search"]["tried"]["0"] <= 6 and not any(state["search"]["to_ask"].values())
    # Within a round every run shares the round's seeds; across rounds they are fresh.
    seen: set[int] = set()
    for record in rounds:
        seeds = {tuple(run["seeds"]) for run in record["runs"].values()}
        assert len(seeds) == 1 and "baseline-0" in record["runs"]
        assert not seen & set(next(iter(seeds)))
        seen |= set(next(iter(seeds)))
    choice = confirm.best_choice(spec, state, None)
    assert choice is not None and choice.trial_id == best["trial_id"]
    assert "proposed" in choice.header


def test_a_resumed_search_takes_the_calm_searchs_steps(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    calm_plan, calm_rounds, calm_state = drive(spec)
    # Killed after round 1, and again after the plan of round 2 was written but before
    # that round ran: the steps come from the plan and the rounds alone.
    plan, rounds, _ = drive(spec, stop_after=1)
    state = confirm.race_state(spec, plan, rounds)
    plan, live = confirm.plan_round(spec, plan, state, 1, search.propose)
    # The resumed driver's state, from the plan as written: the new configs run in it.
    state = confirm.race_state(spec, plan, rounds)
    again, live_again = confirm.plan_round(spec, plan, state, 1, search.propose)
    assert again is plan  # the proposals written before the crash are not asked again
    assert live_again == live and len(set(live)) == len(live)
    plan, rounds, state = drive(spec, plan=plan, rounds=rounds)
    assert plan == calm_plan and rounds == calm_rounds
    assert [r["verdict"] for r in state["candidates"]] == [
        r["verdict"] for r in calm_state["candidates"]
    ]


def test_proposals_follow_the_search_seed(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    first = search.propose(spec, 0, [], 4)
    assert len({p["ae.latent_dim"] for p in first}) == 4  # no repeat while others are left
    assert search.propose(spec, 0, [], 4) == first  # the same plan, the same proposals
    other = make_spec(tmp_path, SPEC.replace("seed: 3", "seed: 4"))
    assert search.propose(other, 0, [], 4) != first
    assert search.propose(spec, 1, [], 4) != first  # each scenario its own stream


def test_a_repeated_proposal_is_recorded_not_run(tmp_path: Path) -> None:
    text = SPEC.replace(
        "ae.latent_dim: {type: int, low: 1, high: 8}", "ae.latent_dim: {type: choice, values: [7]}"
    )
    spec = make_spec(tmp_path, text)
    plan, rounds, state = drive(spec, stop_after=1)
    first, twin = plan["candidates"]  # a pool of 2 from a space of one config
    assert twin["duplicate_of"] == first["trial_id"]
    assert twin["run"] not in rounds[0]["runs"] and first["run"] in rounds[0]["runs"]
    row = next(r for r in state["candidates"] if r["run"] == twin["run"])
    assert "not run" in confirm.verdict_text(row, 20.0)


def test_two_scenarios_share_alpha_and_each_has_its_baseline(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, SPEC + "scenarios: [0.01, 0.05]\n")
    plan, rounds, _ = drive(spec, stop_after=1)
    assert plan["alpha_each"] == pytest.approx(0.3 / 12)
    assert {"baseline-0", "baseline-1"} <= set(rounds[0]["runs"])
    names = [c["trial_id"] for c in plan["candidates"]]
    assert names == ["config-0-s0", "config-1-s0", "config-0-s1", "config-1-s1"]


@pytest.mark.parametrize(
    ("extra", "where"),
    [
        ("objective: {metric: auc, mode: max}\n", "objective"),
        ("confirm: {top: 2}\n", "confirm"),
        ("scheduler: {type: asha, grace_period: 2}\n", "scheduler"),
        ("baseline: false\n", "search.race"),
    ],
)
def test_what_a_racing_search_cannot_be_combined_with_is_refused(
    tmp_path: Path, extra: str, where: str
) -> None:
    with pytest.raises(ConfigError) as err:
        make_spec(tmp_path, SPEC + extra)
    assert err.value.path == where


def test_a_search_that_could_never_decide_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"search.race.max_seeds: 4 seeds can never decide"):
        make_spec(tmp_path, SPEC.replace("max_seeds: 16", "max_seeds: 4"))


def test_a_grid_is_proposed_point_by_point_each_once(tmp_path: Path) -> None:
    text = SPEC.replace(
        "ae.latent_dim: {type: int, low: 1, high: 8}",
        "ae.latent_dim: {type: grid, values: [1, 2, 3, 4, 5, 6]}",
    ).replace("sampler: random", "sampler: grid")
    spec = make_spec(tmp_path, text)
    assert spec.num_samples == 6
    points = [p["ae.latent_dim"] for p in search.propose(spec, 0, [], 6)]
    assert sorted(points) == [1, 2, 3, 4, 5, 6]
    later = search.propose(spec, 0, [{"params": {}, "value": None}] * 4, 2)
    assert [p["ae.latent_dim"] for p in later] == points[4:]


@pytest.mark.parametrize("kind", ["qmc", "cmaes", "nsga2"])
def test_samplers_that_keep_state_in_the_study_are_refused(tmp_path: Path, kind: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_spec(tmp_path, SPEC.replace("sampler: random", f"sampler: {kind}"))
    assert err.value.path == "search.sampler"


def test_a_round_the_policy_would_not_have_run_is_refused(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    plan, rounds, _ = drive(spec, stop_after=2)
    # Round 2 as another policy would have run it: one of its configs left out.
    tampered = [rounds[0], {**rounds[1], "runs": dict(list(rounds[1]["runs"].items())[1:])}]
    with pytest.raises(SweepError, match="ran under another policy"):
        confirm.race_state(spec, plan, tampered)


def test_a_search_continued_under_another_optuna_is_refused(tmp_path: Path) -> None:
    spec = make_spec(tmp_path)
    plan = confirm.make_search_plan(spec, code_fingerprint())
    confirm.check_search_continue(tmp_path, plan)  # the same: no complaint
    other = {**plan, "search": {**plan["search"], "optuna": "0.0.1"}}
    with pytest.raises(SweepError, match=r"with optuna 0\.0\.1, this install has"):
        confirm.check_search_continue(tmp_path, other)


def test_confirm_on_a_racing_search_is_refused_before_ray_starts(tmp_path: Path) -> None:
    exp = tmp_path / "res" / "racing-search"
    exp.mkdir(parents=True)
    (exp / "spec.yaml").write_text(SPEC)
    cmd = [sys.executable, "-m", "aesweep.cli", "confirm", str(exp)]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.endswith(
        f"is a racing search: its search is the race; `aesweep resume {exp}` continues it"
    )
    assert "Ray" not in proc.stdout and not (exp / "confirm").exists()
