"""Confirmation as a race on fresh seeds: plan, rounds, decisions (no Ray here).

The best of many noisy trials is biased upward, so ``aesweep confirm`` races a sweep's
top configs of each scenario against that scenario's baseline on seeds no searched trial
used. Rounds of ``round_seeds`` fresh seeds are added, every live candidate and its
baseline running on each, until each candidate is decided by :func:`aesweep.race.decide`
or ``max_seeds`` is reached. The folder::

    DIR/NAME/confirm/plan.json          settings, candidates, every round's trial seed,
                                        the code fingerprint the race runs under
    DIR/NAME/confirm/round-<r>/         Ray Tune's experiment for round r (checkpoints)
    DIR/NAME/confirm/rounds/round-<r>.json  round r's small outputs: per-seed returns and
                                        metrics of every run; enough to continue the race
    DIR/NAME/confirm/rounds/round-<r>/      round r's runs kept as each finished, before
                                        the round did: a continue elsewhere skips them
    DIR/NAME/confirm.json               the race so far: decisions, bounds, seeds, cost

A race continues from ``plan.json`` and ``rounds/`` alone: copy those to another machine
and only the runs in flight are run again. The sweep module runs the rounds on Ray.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aesweep import blas_core, failpoints, racing
from aesweep.config import MAX_SEED, ConfigError, TrialConfig
from aesweep.fingerprint import code_differences, same_code
from aesweep.jsonio import json_safe, read_json_settled, write_json_atomic
from aesweep.metrics import METRIC_NAMES, compare_results
from aesweep.race import (
    DEFAULT_DELTA,
    DEFAULT_SPENDING,
    MARGINAL_BELOW,
    OBRIEN_FLEMING,
    RULE_BATTERY,
    STABILITY_SETS,
    alpha_each,
    check_spending,
    decide_with_sequence,
    rule_fingerprint,
    verdict_stability,
)
from aesweep.registry import is_lower_better
from aesweep.results import SweepError, baseline_key, ranked_trials, ranking
from aesweep.space import (
    Candidate,
    ConfirmConfig,
    SweepSpec,
    build_confirm,
    check_decidable,
    parse_candidate_entries,
)
from aesweep.store import AnyPath
from aesweep.yamlio import load_yaml_mapping

CONFIRM_DIR = "confirm"
PLAN_FILE = "plan.json"
ROUNDS_DIR = "rounds"
CONFIRM_FILE = "confirm.json"
FAILED_FILE = "failed.json"  # a run that failed for good (diverged): its reason
PLAN_FORMAT = "race-1"
# Race seeds: from the search's trial seed plus this on, skipping every seed in use. Agent
# seeds come from SeedSequence([seed, k]), so another trial seed gives other agents.
FRESH_SEED_OFFSET = 2_000_003  # (1_000_003 was the fixed-seed confirmation's, before the race)
RETURN_DIGITS = 2  # per-episode returns in a round file (the metrics are kept exact)
# The verdicts, in the order confirm.json counts them (the ranking groups them: _RANK_GROUP).
_VERDICT_ORDER = {"better": 0, "equivalent": 1, "undecided": 2, "worse": 3, "failed": 4}
# How verdicts rank: better first, worse and failed last. Equivalent and undecided rank
# together, by the metric's mean Δ: "equivalent" excludes a gain of δ, which makes it no
# better a pick than an undecided candidate with the larger mean.
_RANK_GROUP = {"better": 0, "equivalent": 1, "undecided": 1, "worse": 2, "failed": 3}


@dataclass(frozen=True)
class RaceSettings:
    """A race's resolved settings (flags over the spec's ``confirm`` over defaults)."""

    top: int
    round_seeds: int
    max_seeds: int
    alpha: float
    delta: float
    metric: str
    episodes: int
    spending: str = DEFAULT_SPENDING
    ceiling_seeds: int = 0  # the seeds α is spent over; 0: max_seeds (resolve sets it)

    @property
    def rounds(self) -> int:
        """Rounds to draw seeds for: up to the ceiling, so an extension's are fresh too."""
        return (self.ceiling_seeds or self.max_seeds) // self.round_seeds

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


FLAGS = {
    "top": "--top",
    "round_seeds": "--round-seeds",
    "max_seeds": "--max-seeds",
    "seeds": "--seeds",
    "alpha": "--alpha",
    "delta": "--delta",
    "metric": "--metric",
    "episodes": "--episodes",
    "spending": "--spending",
    "ceiling_seeds": "--ceiling-seeds",
}


def settings(
    spec: SweepSpec, overrides: dict[str, Any], candidates: int | None = None, check: bool = True
) -> RaceSettings:
    """The race's settings: ``overrides`` (flags, None: not given) over the spec's
    ``confirm`` over the defaults, validated as a spec's ``confirm`` is (errors name the
    flag). ``seeds`` sets a fixed design: one round of that many seeds. ``candidates``:
    how many the race shares α over, when a list names them (else the spec's).
    ``check``: refuse a design that could never decide (for a race about to be planned;
    a race already planned keeps its own design and rule)."""
    given = {k: v for k, v in overrides.items() if v is not None}
    base = {k: v for k, v in (spec.confirm or ConfirmConfig()).__dict__.items() if v is not None}
    # A fixed design (``seeds``) and rounds exclude each other: a flag for one drops the
    # spec's other; the spec's own fixed design stands for both of its round fields.
    if "seeds" in given or "seeds" in base:
        base.pop("round_seeds", None)
        base.pop("max_seeds", None)
    if given.keys() & {"round_seeds", "max_seeds"}:
        base.pop("seeds", None)
    try:
        resolved = build_confirm({**base, **given}, spec.trial, "confirm")
        if check:
            raced = candidates if candidates is not None else planned_candidates(spec, resolved)
            check_decidable(resolved, raced, "confirm")
    except ConfigError as err:
        key = err.path.removeprefix("confirm.")
        if key in given:
            raise ConfigError("", f"{FLAGS[key]}: {err.message}") from None
        raise
    return resolve(resolved, spec)


def planned_candidates(spec: SweepSpec, config: ConfirmConfig) -> int:
    """How many candidates the race will share α over (at most: fewer finished trials
    than ``top`` give fewer, each with a larger share)."""
    return (len(spec.candidates) if spec.is_race else config.top) * len(spec.scenarios)


def resolve(config: ConfirmConfig, spec: SweepSpec) -> RaceSettings:
    round_seeds = config.seeds or config.round_seeds
    max_seeds = config.seeds or config.max_seeds
    return RaceSettings(
        top=config.top,
        round_seeds=round_seeds,
        max_seeds=max_seeds,
        alpha=config.alpha,
        delta=config.delta if config.delta is not None else DEFAULT_DELTA,
        metric=config.metric,
        episodes=config.episodes or spec.trial.budget.episodes,
        spending=check_spending(config.spending or DEFAULT_SPENDING),  # one spelling
        ceiling_seeds=config.ceiling_seeds or max_seeds,
    )


def describe(plan: dict[str, Any]) -> str:
    s = plan["settings"]
    if is_search_plan(plan):
        f = plan["search"]
        return (
            f"a racing search of up to {f['num_samples']} config(s) per scenario, "
            f"{len(plan['candidates'])} so far, at most {f['pool']} a round: rounds of "
            f"{s['round_seeds']} fresh seeds up to {s['max_seeds']} x {s['episodes']} episodes; "
            f"{s['metric']} Δ, α {s['alpha']:g} over {f['family']} configs, δ {s['delta']:g}, "
            f"{plan_spending(plan)} spending"
        )
    return (
        f"{len(plan['candidates'])} candidate(s), rounds of {s['round_seeds']} fresh seeds up "
        f"to {s['max_seeds']} x {s['episodes']} episodes; {s['metric']} Δ, α {s['alpha']:g} "
        f"in all, δ {s['delta']:g}, {plan_spending(plan)} spending"
    )


def plan_ceiling(plan: dict[str, Any]) -> int:
    """The seeds the plan spends α over: its ``ceiling_seeds``, or (a plan from before
    ceilings, or none declared) its ``max_seeds``."""
    s = plan["settings"]
    return int(s.get("ceiling_seeds") or s["max_seeds"])


def planned_rounds(plan: dict[str, Any]) -> int:
    """The rounds the race runs unless decided first (to ``max_seeds``, not the ceiling);
    a racing search: the most it could run (every config alone, to ``max_seeds``)."""
    if is_search_plan(plan):
        return len(plan["rounds"])
    s = plan["settings"]
    return int(s["max_seeds"]) // int(s["round_seeds"])


def plan_spending(plan: dict[str, Any]) -> str:
    """The plan's spending function: a plan from before they could be chosen names none,
    and raced under O'Brien–Fleming."""
    return str(plan["settings"].get("spending", OBRIEN_FLEMING))


def require_baseline(spec: SweepSpec) -> None:
    """A race pairs every candidate with its scenario's baseline on the same seeds."""
    if not spec.baseline:
        raise ConfigError(
            "baseline",
            "is false: confirm races candidates against the paired baseline on the same "
            "seeds; set `baseline: true`",
        )


def fresh_seeds(used: set[int], start: int, count: int) -> list[int]:
    """``count`` trial seeds from ``start`` on that no searched trial used."""
    out: list[int] = []
    seed = start % MAX_SEED
    while len(out) < count:
        if seed not in used:
            out.append(seed)
            used.add(seed)
        seed = (seed + 1) % MAX_SEED
    return out


def make_plan(
    spec: SweepSpec,
    summary: dict[str, Any],
    race: RaceSettings,
    code: dict[str, Any],
    earlier: list[dict[str, Any]] | None = None,
    chosen: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The race's plan: the top ``race.top`` finished trials *of each scenario* (a race
    spec: its candidates in every scenario), each against its own scenario's baseline;
    every round's fresh trial seed; the code.

    ``earlier``: the races already run under the same folder (:func:`earlier_races`):
    their seeds are skipped too, so a race started again, or another race on the same
    configs, never re-tests data already raced. ``chosen``: the candidates a file lists
    (:func:`listed_in_file`) instead of the search's top or the race spec's."""
    require_baseline(spec)
    if chosen is None:
        chosen = listed_candidates(spec) if spec.is_race else top_trials(spec, summary, race.top)
    if not chosen:
        raise SweepError("no finished trial to confirm yet")
    round_seeds = _fresh_round_seeds(
        spec, summary["trials"], earlier, race.rounds, race.round_seeds
    )
    candidates = []
    for rank, trial in enumerate(chosen):
        candidates.append(
            {
                "run": f"candidate-{rank}",
                "rank_searched": rank + 1,
                "trial_id": trial["trial_id"],
                "scenario": trial["scenario"],
                "obs_noise_std": trial["obs_noise_std"],
                "params": trial["params"],
                "source": trial.get("source") or ("spec" if spec.is_race else "search"),
                "searched": None
                if spec.is_race or "metrics" not in trial
                else {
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
    scenarios = sorted({c["scenario"] for c in candidates})
    return _plan(spec, race, code, round_seeds, candidates, scenarios, len(candidates))


def _fresh_round_seeds(
    spec: SweepSpec,
    trials: list[dict[str, Any]],
    earlier: list[dict[str, Any]] | None,
    rounds: int,
    round_seeds: int,
) -> list[int]:
    """``rounds`` trial seeds that no searched trial, earlier race or other round used,
    whose agents overlap none of theirs."""
    used = {int(t["trial_config"]["seed"]) for t in trials}
    taken_agents = {s for t in trials for s in TrialConfig.from_dict(t["trial_config"]).seed_list}
    for record in earlier or []:
        used |= {int(seed) for seed in record["seeds"]}
        taken_agents |= {
            a for seed in record["seeds"] for a in _agents(int(seed), int(record["round_seeds"]))
        }
    seeds = fresh_seeds(used, spec.trial.seed + FRESH_SEED_OFFSET, rounds)
    race_agents: set[int] = set()
    for seed in seeds:
        agents = _agents(seed, round_seeds)
        if agents & (taken_agents | race_agents):  # cannot happen; guards the promise
            raise SweepError(
                "race seeds overlap the search's, an earlier race's or an earlier round's seeds"
            )
        race_agents |= agents
    return seeds


def _plan(
    spec: SweepSpec,
    race: RaceSettings,
    code: dict[str, Any],
    round_seeds: list[int],
    candidates: list[dict[str, Any]],
    scenarios: list[int],
    family: int,
) -> dict[str, Any]:
    """A plan's common part: settings, α each over ``family``, the rule, the rounds'
    seeds, the candidates and the baselines of ``scenarios``."""
    baselines: dict[str, dict[str, Any]] = {
        str(s): {"run": f"baseline-{s}", "obs_noise_std": spec.scenarios[s]} for s in scenarios
    }
    configs = {c["run"]: c["trial_config"] for c in candidates}
    for ref in baselines.values():
        configs[ref["run"]] = (
            spec.scenario_trial(ref["obs_noise_std"]).with_overrides({"arm": "baseline"}).to_dict()
        )
    each = alpha_each(race.alpha, family)
    return {
        "format": PLAN_FORMAT,
        "settings": race.to_dict(),
        "alpha_each": each,
        "code": code,
        "rule_battery": RULE_BATTERY,
        "rule_sha256": rule_fingerprint(
            alpha=each,
            delta=race.delta,
            round_seeds=race.round_seeds,
            max_seeds=race.ceiling_seeds or race.max_seeds,
            spending=race.spending,
            battery=RULE_BATTERY,
        ),
        "rounds": [{"round": r, "seed": seed} for r, seed in enumerate(round_seeds)],
        "candidates": candidates,
        "baselines": baselines,
        "configs": configs,
    }


# ---------------------------------------------------------------------------
# The racing search: a race whose candidates the sampler proposes round by round


def is_search_plan(plan: dict[str, Any]) -> bool:
    return "search" in plan


def search_settings(spec: SweepSpec) -> RaceSettings:
    """A racing search's race settings (``search.race``, validated at the edge)."""
    config = spec.race_search
    if config is None:
        raise SweepError(f"sweep {spec.name!r} is not a racing search")
    resolved = resolve(config.as_confirm(), spec)
    return RaceSettings(**{**resolved.to_dict(), "top": 0})


def search_policy(plan: dict[str, Any]) -> racing.RacingPolicy:
    """The plan's racing policy (:mod:`aesweep.racing`), as recorded when it started."""
    s, f = plan["settings"], plan["search"]
    return racing.RacingPolicy(
        num_samples=f["num_samples"],
        round_seeds=s["round_seeds"],
        max_seeds=s["max_seeds"],
        alpha=s["alpha"],
        delta=s["delta"],
        pool=f["pool"],
        spending=plan_spending(plan),
        futility=f["futility"],
        stop_at_better=f["stop_at_better"],
        family=f["family"],
        keep=f.get("keep", 1.0),
    )


def make_search_plan(
    spec: SweepSpec, code: dict[str, Any], earlier: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """A racing search's plan: no candidates yet (the sampler proposes them as rounds
    go), seeds for the most rounds it could run, α over ``num_samples`` × scenarios."""
    require_baseline(spec)
    race = search_settings(spec)
    config = spec.race_search
    assert config is not None
    num_samples = spec.num_samples
    family = num_samples * len(spec.scenarios)
    # The most rounds: every config alone, each to max_seeds, scenario after scenario.
    rounds = family * (race.max_seeds // race.round_seeds)
    seeds = _fresh_round_seeds(spec, [], earlier, rounds, race.round_seeds)
    plan = _plan(spec, race, code, seeds, [], list(range(len(spec.scenarios))), family)
    plan["search"] = {
        "num_samples": num_samples,
        "family": family,
        "pool": config.pool,
        "futility": config.futility if config.futility is not None else race.delta / 2,
        "stop_at_better": config.stop_at_better,
        "keep": 1.0,
        "sampler": "grid" if spec.is_grid else spec.search.sampler,
        "seed": spec.search.seed,
        # Proposals to come depend on the sampler's code: a continue under another
        # Optuna would propose what a calm run would not (check_search_continue).
        "optuna": optuna_version(),
        "numpy": importlib.metadata.version("numpy"),  # the proposals' seeded draws
    }
    search_policy(plan)  # a plan that makes no valid policy is never written
    return plan


def optuna_version() -> str:
    """The installed Optuna's version (read from package metadata: nothing imported)."""
    return importlib.metadata.version("optuna")


def check_search_continue(exp_dir: AnyPath, plan: dict[str, Any]) -> None:
    """Refuse, in one line, to continue a racing search under another Optuna: its
    proposals to come would not be the ones a calm run makes."""
    for name, recorded in (
        ("optuna", plan["search"].get("optuna")),
        ("numpy", plan["search"].get("numpy")),
    ):
        now = importlib.metadata.version(name)
        if recorded is not None and recorded != now:
            raise SweepError(
                f"{exp_dir}: the racing search proposes its configs with {name} {recorded}, "
                f"this install has {now}: resume it with {name}=={recorded}"
            )


def config_name(spec: SweepSpec, scenario: int, number: int) -> str:
    """A racing search's n-th config of a scenario: ``config-3``, ``config-3-s1``."""
    suffix = f"-s{scenario}" if len(spec.scenarios) > 1 else ""
    return f"config-{number}{suffix}"


def with_proposals(
    plan: dict[str, Any],
    spec: SweepSpec,
    scenario: int,
    proposals: list[dict[str, Any]],
    round_index: int,
    failed: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """The plan with ``proposals`` (the sampler's params, in order) as new configs of
    ``scenario`` that join at round ``round_index``. A proposal equal to a config already
    tried in the scenario is recorded as its duplicate, and not run; one equal to a config
    in ``failed`` (lost with its round's baseline, say) runs again."""
    candidates = list(plan["candidates"])
    configs = dict(plan["configs"])
    sigma = spec.scenarios[scenario]
    for params in proposals:
        mine = [c for c in candidates if c["scenario"] == scenario]
        twin = next((c for c in mine if c["params"] == params and c["run"] not in failed), None)
        number = len(mine)
        run = f"candidate-{len(candidates)}"
        trial_config = spec.scenario_trial(sigma).with_overrides(params).to_dict()
        candidates.append(
            {
                "run": run,
                "rank_searched": len(candidates) + 1,
                "trial_id": config_name(spec, scenario, number),
                "scenario": scenario,
                "obs_noise_std": sigma,
                "params": params,
                "source": "racing search",
                "searched": None,
                "joined": round_index,
                "number": number,
                "duplicate_of": twin["trial_id"] if twin else None,
                "trial_config": trial_config,
            }
        )
        configs[run] = trial_config
    return {**plan, "candidates": candidates, "configs": configs}


Proposer = Callable[[SweepSpec, int, list[dict[str, Any]], int], list[dict[str, Any]]]


def plan_round(
    spec: SweepSpec,
    plan: dict[str, Any],
    state: dict[str, Any],
    index: int,
    propose: Proposer,
) -> tuple[dict[str, Any], list[str]]:
    """Round ``index`` of a racing search: the plan with the new configs the state asks
    for (``propose``: :func:`aesweep.search.propose`), unless the plan holds them already
    (written before a crash), and the runs of the round's configs (a proposal that
    repeats a tried config is recorded, not run). The same plan object back: nothing new."""
    if not any(c["joined"] == index for c in plan["candidates"]):
        for scenario, count in sorted(state["search"]["to_ask"].items()):
            if not count:
                continue
            rows = sorted(state["candidates"], key=lambda r: r["rank_searched"])
            known = [
                {"params": row["params"], "value": None if row["live"] else learnt_value(row)}
                for row in rows
                if row["scenario"] == int(scenario)
            ]
            proposals = propose(spec, int(scenario), known, count)
            failed = frozenset(r["run"] for r in rows if r["verdict"] == "failed")
            plan = with_proposals(plan, spec, int(scenario), proposals, index, failed)
    new = [c["run"] for c in plan["candidates"] if c["joined"] == index and not c["duplicate_of"]]
    return plan, [*(n for n in state["live"] if n not in new), *new]


def learnt_value(row: dict[str, Any]) -> float | None:
    """What the sampler learns of a stopped config: its mean Δ over all its seeds (a
    config that never ran, a duplicate: nothing)."""
    return float(row["decision"]["mean"]) if row["seeds"] else None


def _search_progress(
    plan: dict[str, Any], rows: list[dict[str, Any]], rounds: list[dict[str, Any]]
) -> tuple[list[str], dict[int, int], dict[str, str]]:
    """After the finished ``rounds``: the configs that go on, how many new ones each
    scenario asks the sampler for (0 for a scenario whose search is over), and why each
    config that stopped undecided was dropped.

    The policy's steps (:func:`aesweep.racing.next_round`) replayed round by round from
    the rounds alone (a config's standing after round r: its mean Δ over its seeds up to
    r; its verdict, the one it stopped with if r was its last round, else undecided), so
    a resumed search takes the steps a calm one took. Each round must hold the configs
    the step before it chose, else SweepError: the policy that ran it was another."""
    policy = search_policy(plan)
    by_run = {row["run"]: row for row in rows}
    per_round = plan["settings"]["round_seeds"]
    last_ran: dict[str, int] = {}
    for record in rounds:
        for name in [*record["runs"], *record.get("failed", {})]:
            last_ran[name] = record["round"]
    steps: dict[int, racing.Step] = {}
    why: dict[str, str] = {}
    for scenario in sorted({int(k) for k in plan["baselines"]}):
        step = racing.Step(new=min(policy.pool, policy.num_samples))
        mine = [c for c in plan["candidates"] if c["scenario"] == scenario]
        for record in rounds:
            if step.finished:
                break
            r = record["round"]
            ran = [
                c["run"]
                for c in mine
                if c["run"] in record["runs"] or c["run"] in record.get("failed", {})
            ]
            chosen = step.go_on + [
                c["run"] for c in mine if c["joined"] == r and not c["duplicate_of"]
            ]
            if sorted(ran) != sorted(chosen):
                raise SweepError(
                    f"round {r + 1} ran {', '.join(sorted(ran)) or 'none'} of scenario "
                    f"{scenario}, but this install's racing policy chooses "
                    f"{', '.join(sorted(chosen)) or 'none'}: the search ran under another "
                    "policy; continue it from the commit it started on"
                )
            standings = []
            for name in ran:
                row = by_run[name]
                seeds = per_round * sum(run <= r for run in row["rounds"])
                mean = float(np.mean(row["deltas"][:seeds])) if seeds else -np.inf
                stopped = last_ran[name] == r
                verdict = row["verdict"] if stopped else "undecided"
                marginal = bool(stopped and row["marginal"])
                standings.append(racing.Standing(name, verdict, mean, seeds, marginal))
            tried = sum(c["joined"] <= r for c in mine)
            step = racing.next_round(policy, standings, tried)
            for s in standings:
                if s.name in step.dropped:
                    why[s.name] = _drop_reason(policy, step, s, by_run)
        steps[scenario] = step
    go_on = [name for step in steps.values() for name in step.go_on]
    return go_on, {scenario: step.new for scenario, step in steps.items()}, why


def _drop_reason(
    policy: racing.RacingPolicy,
    step: racing.Step,
    s: racing.Standing,
    by_run: dict[str, dict[str, Any]],
) -> str:
    """Why the policy stopped an undecided config (as status and report say it)."""
    if step.found:
        return f"the search ended at {', '.join(by_run[n]['trial_id'] for n in step.found)}"
    if s.seeds >= policy.max_seeds:
        return f"at max_seeds ({policy.max_seeds})"
    if s.mean < policy.drop_below:
        return f"mean Δ below {policy.drop_below:g}"
    return f"not among the {policy.pool} most promising"  # (with keep < 1)


def _agents(seed: int, seeds: int) -> set[int]:
    """The agent seeds of a run of ``seeds`` seeds from trial seed ``seed``."""
    return set(TrialConfig().with_overrides({"seed": seed, "seeds": seeds}).seed_list)


RACES_DIR = "races"  # DIR/races/: every race's seeds, kept beside DIR/baselines/
RACE_RECORD = ".race.json"


def earlier_races(exp_dir: AnyPath) -> list[dict[str, Any]]:
    """Every race recorded under ``exp_dir``'s folder (:func:`record_race`), this
    sweep's own earlier ones too (a race folder moved away and started again), and the
    plans of races there from before the records (``*/confirm/plan.json``)."""
    out: list[dict[str, Any]] = []
    folder = exp_dir.parent / RACES_DIR
    if folder.exists():
        paths: list[AnyPath] = sorted(folder.glob(f"*{RACE_RECORD}"), key=str)
        out += [json.loads(path.read_text()) for path in paths]
    plans: list[AnyPath] = sorted(exp_dir.parent.glob(f"*/{CONFIRM_DIR}/{PLAN_FILE}"), key=str)
    for path in plans:
        plan = json.loads(path.read_text())
        if plan.get("format") == PLAN_FORMAT:  # a fixed-seed confirmation has no rounds
            seeds = [r["seed"] for r in plan["rounds"]]
            out.append(
                {
                    "sweep": path.parent.parent.name,
                    "seeds": seeds,
                    "round_seeds": plan["settings"]["round_seeds"],
                }
            )
    return out


@contextlib.contextmanager
def _races_locked(exp_dir: AnyPath) -> Iterator[None]:
    """Hold the folder's ``races/`` while a new race reads the races before it and records
    its own seeds: two races started under one folder at the same instant would
    otherwise read the same earlier races and draw the same seeds. A local folder is
    locked (``flock``); an object store has no lock, and there two races must not be
    started at the same instant (docs/race.md)."""
    if not isinstance(exp_dir, Path):
        yield
        return
    folder = exp_dir.parent / RACES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / ".lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        yield


def new_plan(
    exp_dir: AnyPath, make: Callable[[list[dict[str, Any]]], dict[str, Any]]
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A new race's plan, ``make(earlier races)`` (:func:`earlier_races`), written and
    its seeds recorded (:func:`record_race`) while no other race under the folder picks
    its own. Returns the plan and the earlier races. A plan another driver wrote in the
    meantime (two started on one sweep at once) is returned as it is, with no earlier
    races: a plan, once written, is never replaced."""
    with _races_locked(exp_dir):
        existing = load_plan(exp_dir)
        if existing is not None:
            return existing, []
        earlier = earlier_races(exp_dir)
        plan = make(earlier)
        write_json_atomic(exp_dir / CONFIRM_DIR / PLAN_FILE, plan)
        record_race(exp_dir, plan)
    return plan, earlier


def record_race(exp_dir: AnyPath, plan: dict[str, Any]) -> None:
    """Keep the race's seeds under the folder, so that no later race takes them again.
    Idempotent: a continue writes it again if a crash came between plan and record."""
    seeds = [r["seed"] for r in plan["rounds"]]
    digest = hashlib.sha256(json.dumps(seeds).encode()).hexdigest()[:12]
    path = exp_dir.parent / RACES_DIR / f"{exp_dir.name}-{digest}{RACE_RECORD}"
    if not path.exists():
        record = {
            "sweep": exp_dir.name,
            "seeds": seeds,
            "round_seeds": plan["settings"]["round_seeds"],
        }
        write_json_atomic(path, record)


def top_trials(spec: SweepSpec, summary: dict[str, Any], top: int) -> list[dict[str, Any]]:
    """The ``top`` finished trials of each scenario, in the sweep's ranking: each ran its
    whole budget (an ASHA-stopped trial's figures cover fewer episodes)."""
    # A duplicate repeats another trial's config: confirming it twice wastes a slot.
    unique = [
        t for t in summary["trials"] if not t.get("duplicate_of") and t.get("finished_budget", True)
    ]
    chosen: list[dict[str, Any]] = []
    for index in range(len(spec.scenarios)):
        chosen += ranked_trials(spec, [t for t in unique if t["scenario"] == index])[:top]
    return chosen


def listed_in_file(path: str, spec: SweepSpec, summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The candidates a file lists (``aesweep confirm DIR --candidates FILE``), as
    :func:`top_trials` gives trials: under ``candidates:``, a trial id of the sweep (its
    config, in its scenario) or a mapping of trial-config paths to values, as in a race
    spec (raced in every scenario). ConfigError, naming the file and entry, else."""
    data = load_yaml_mapping(path, error=ConfigError)
    unknown = sorted(set(data) - {"candidates"})
    if unknown:
        raise ConfigError(
            "",
            f"{path}: unknown key {unknown[0]!r}; a candidates file holds "
            "`candidates:`, a list of trial ids and configs",
        )
    raw = data.get("candidates")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(
            "", f"{path}: candidates must be a non-empty list of trial ids and configs"
        )
    where = f"{path}: "
    mappings = [(i, e) for i, e in enumerate(raw) if isinstance(e, dict)]
    parsed = iter(parse_candidate_entries(mappings, spec.trial, prefix=where))
    trials = {str(t["trial_id"]): t for t in summary["trials"]}
    chosen: list[dict[str, Any]] = []
    for i, entry in enumerate(raw):
        if isinstance(entry, dict):
            candidate = next(parsed)
            for index in range(len(spec.scenarios)):
                chosen.append({**_candidate_row(spec, candidate, index), "source": "file"})
            continue
        if not isinstance(entry, str | int) or isinstance(entry, bool):
            raise ConfigError(
                "", f"{where}candidates[{i}]: a trial id or a mapping of paths, got {entry!r}"
            )
        trial = trials.get(str(entry))
        if trial is None or trial["status"] != "TERMINATED":
            state = "no such trial" if trial is None else f"its status is {trial['status']}"
            raise ConfigError(
                "",
                f"{where}candidates[{i}]: {entry!r} is not a finished trial of this sweep "
                f"({state})",
            )
        chosen.append({**trial, "source": "file"})
    ids = [c["trial_id"] for c in chosen]
    again = sorted({t for t in ids if ids.count(t) > 1})
    if again:
        raise ConfigError("", f"{where}candidates: {again[0]!r} is listed twice")
    return chosen


def listed_candidates(spec: SweepSpec) -> list[dict[str, Any]]:
    """A race spec's candidates in every scenario, as :func:`top_trials` gives trials.
    With several scenarios a candidate's name gets the scenario's index (``-s1``)."""
    return [
        _candidate_row(spec, candidate, index)
        for index in range(len(spec.scenarios))
        for candidate in spec.candidates
    ]


def _candidate_row(spec: SweepSpec, candidate: Candidate, index: int) -> dict[str, Any]:
    """A listed candidate in scenario ``index``, as :func:`top_trials` gives a trial."""
    sigma = spec.scenarios[index]
    params = dict(candidate.params)
    suffix = f"-s{index}" if len(spec.scenarios) > 1 else ""
    return {
        "trial_id": candidate.name + suffix,
        "scenario": index,
        "obs_noise_std": sigma,
        "params": params,
        "trial_config": spec.scenario_trial(sigma).with_overrides(params).to_dict(),
    }


def check_continue(
    exp_dir: AnyPath,
    spec: SweepSpec,
    plan: dict[str, Any],
    overrides: dict[str, Any],
    code: dict[str, Any],
    adopting: bool = False,
) -> None:
    """Refuse, in one line, to continue a race with other settings or under other code.

    A race pools every round's seeds, so every round must come from the code (and the
    CPU capability) the plan recorded: a continue after an edit would pool two codes'
    numbers, or cache a baseline under a key for code that did not compute it.
    """
    folder = exp_dir / CONFIRM_DIR
    if plan.get("format") != PLAN_FORMAT:
        raise SweepError(
            f"{folder} holds a confirmation from before the race; move that folder and "
            f"{exp_dir / CONFIRM_FILE} away to race anew"
        )
    given = {k: v for k, v in overrides.items() if v is not None}
    if "seeds" not in given and int(given.get("max_seeds", 0)) > plan["settings"]["max_seeds"]:
        # More seeds for a race spent over a ceiling above them: an extension, valid
        # up to the ceiling (docs/race.md); beyond it, α would be spent a second time.
        wanted, ceiling = int(given.pop("max_seeds")), plan_ceiling(plan)
        if wanted > ceiling:
            raise SweepError(
                f"--max-seeds {wanted}: {folder}'s race spends its α over {ceiling} seeds "
                f"(its ceiling_seeds), so it cannot go past {ceiling}: more looks would "
                "spend α again. Declare confirm.ceiling_seeds when a race starts to be able "
                "to extend it; a new race takes fresh seeds"
            )
    asked = settings(spec, given, check=False).to_dict() if given else {}
    # Only what the flags set: a restated flag is no change. ``seeds`` sets both ends.
    named = {"round_seeds", "max_seeds"} if "seeds" in given else set()
    named |= set(given) - {"seeds"}
    recorded = {
        **plan["settings"],
        "spending": plan_spending(plan),
        "ceiling_seeds": plan_ceiling(plan),
    }
    differ = [f"{k} {asked[k]}" for k in sorted(named) if asked[k] != recorded[k]]
    if differ:
        raise SweepError(
            f"{folder} already holds a race ({describe(plan)}), not {', '.join(differ)}: "
            f"`aesweep confirm {exp_dir}` continues it; move that folder away to start another"
        )
    rule = plan_rule(plan)
    if "rule_sha256" in plan and plan["rule_sha256"] != rule:
        raise SweepError(
            f"{folder}: this install's race rule (aesweep/race.py) decides otherwise than "
            f"the one the race started with (rule {plan['rule_sha256'][:12]} -> {rule[:12]}); "
            "its looks must share one rule: continue it from the commit it started on, or "
            f"move {folder} away to race anew"
        )
    change = code_change(plan["code"], code, "this install")
    if change and not adopting and is_search_plan(plan):
        raise SweepError(
            f"{change}: a racing search pools every round's seeds, so it runs under one code "
            f"and CPU capability; resume it from the commit it started on"
            f"{kernels_hint(plan['code'], code)}, or move {folder} away to search anew"
        )
    if change and not adopting:
        raise SweepError(
            f"{change}: a race pools every round's seeds, so it runs under one code and CPU "
            f"capability; continue it from the commit it started on"
            f"{kernels_hint(plan['code'], code)}, or with --adopt-code, which first runs a kept "
            f"run again and goes on only if this code gives its numbers, or move {folder} "
            "away to race anew"
        )


def with_numerics(plan: dict[str, Any], code: dict[str, Any]) -> dict[str, Any] | None:
    """A plan from before the kernels' numerics were recorded, continued (so under the
    same code and CPU capability, :func:`check_continue`), with this host's numerics
    from now on: its later runs must compute as this host does, not only share its
    capability's name. None for a plan that records them."""
    if "numerics" in plan["code"] or "numerics" not in code:
        return None
    upgraded = {k: code[k] for k in ("numerics", "numerics_kernels") if k in code}
    return {**plan, "code": {**plan["code"], **upgraded}}


def extended_plan(plan: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any] | None:
    """The plan run to ``--max-seeds`` when that asks for more seeds than it has (and
    :func:`check_continue` allowed it: at most its ceiling), else None. The extension's
    rounds are the plan's own, drawn up to the ceiling when it began."""
    wanted = overrides.get("max_seeds")
    if wanted is None or overrides.get("seeds") is not None:
        return None
    s = plan["settings"]
    if int(wanted) <= s["max_seeds"] or int(wanted) > plan_ceiling(plan):
        return None
    history = [*plan.get("extensions", []), {"from": s["max_seeds"], "to": int(wanted)}]
    settings_ = {**s, "max_seeds": int(wanted), "ceiling_seeds": plan_ceiling(plan)}
    return {**plan, "settings": settings_, "extensions": history}


def plan_rule(plan: dict[str, Any]) -> str:
    """This install's :func:`aesweep.race.rule_fingerprint` at the plan's settings."""
    s = plan["settings"]
    return rule_fingerprint(
        alpha=plan["alpha_each"],
        delta=s["delta"],
        round_seeds=s["round_seeds"],
        max_seeds=plan_ceiling(plan),
        spending=plan_spending(plan),
        battery=int(plan.get("rule_battery", 1)),  # a plan from before battery 2: 1
    )


def run_config(plan: dict[str, Any], name: str, round_index: int) -> TrialConfig:
    """Run ``name``'s trial config in round ``round_index``: its config on that round's
    fresh seeds and the race's episode budget."""
    s = plan["settings"]
    return TrialConfig.from_dict(plan["configs"][name]).with_overrides(
        {
            "seed": plan["rounds"][round_index]["seed"],
            "seeds": s["round_seeds"],
            "budget.episodes": s["episodes"],
        }
    )


def round_baseline_key(
    plan: dict[str, Any], name: str, round_index: int, code: dict[str, Any] | None = None
) -> str:
    """The cache key of a baseline run of a round, for ``code`` (by default the code the
    race runs under)."""
    config = run_config(plan, name, round_index)
    return baseline_key(config, baseline_code(code or plan["code"]))


def baseline_code(code: dict[str, Any]) -> dict[str, object]:
    """The part of a code fingerprint a baseline's cache key holds (as
    :func:`aesweep.fingerprint.baseline_fingerprint` makes it; a plan from before the
    numerics were recorded: the CPU capability's name in their place)."""
    kernels = "numerics" if "numerics" in code else "cpu_capability"
    return {
        "source_sha256": code["baseline_source_sha256"],
        "libraries": code["libraries"],
        kernels: code[kernels],
    }


def pooled_code_change(
    plan: dict[str, Any], code: dict[str, Any] | None, where: str, baseline: bool = False
) -> str | None:
    """One line when a kept run's ``code`` is neither the race's code nor one it adopted
    from (:func:`adopt_code`), else None.

    A ``baseline`` run's numbers come from the plain DQN's modules alone, the part of
    the code its cache key holds (:func:`baseline_code`), so only that part must agree:
    a baseline cached by a race under another autoencoder source is this race's too."""
    codes = [plan["code"], *(old["code"] for old in plan.get("code_history", []))]
    if baseline:
        known = code is not None and all(k in code for k in _BASELINE_CODE_KEYS)
        if known and any(same_code(_baseline_part(code), _baseline_part(c)) for c in codes):  # type: ignore[arg-type]
            return None
        change = code_change(plan["code"], code, where)
        return f"{change} in the baseline's own code" if change else None
    if code is not None and any(same_code(code, c) for c in codes[1:]):
        return None
    return code_change(plan["code"], code, where)


_BASELINE_CODE_KEYS = ("baseline_source_sha256", "libraries", "cpu_capability")


def _baseline_part(code: dict[str, Any]) -> dict[str, Any]:
    """What a baseline's numbers depend on, with both ways of naming the kernels."""
    keys = ("baseline_source_sha256", "libraries", "cpu_capability", "numerics")
    return {k: code[k] for k in keys if k in code}


def adoption_checks(
    exp_dir: AnyPath, plan: dict[str, Any]
) -> list[tuple[int, str, dict[str, Any]]]:
    """The kept runs a new code must give again before the race adopts it, as (round
    index, run name, its small result): a candidate (the autoencoder's code path) and a
    baseline (the plain DQN's), each of the latest round that kept one of its kind, the
    one of fewest env steps there (the cheapest)."""
    candidates = {c["run"] for c in plan["candidates"]}
    checks = []
    for is_candidate in (True, False):
        for r in reversed(range(len(plan["rounds"]))):
            path = round_file(exp_dir, r)
            record = json.loads(path.read_text()) if path.exists() else None
            runs = record["runs"] if record else saved_runs(exp_dir, plan, r)[0]
            kept = sorted(n for n in runs if (n in candidates) == is_candidate)
            if kept:
                name = min(kept, key=lambda n: (runs[n]["timing"]["env_steps"], n))
                checks.append((r, name, runs[name]))
                break
    if len(checks) < 2:
        raise SweepError(
            f"{exp_dir / CONFIRM_DIR}: no kept candidate and baseline run to check new code with"
        )
    return checks


# What says when and how a run was computed, not what it computed.
_RUN_CIRCUMSTANCES = ("timing", "resumes", "code", "cached")


def numbers_differ(kept: dict[str, Any], again: dict[str, Any]) -> str | None:
    """The first field in which two small results' numbers differ (as stored), else None.

    Every field is compared whole but the aggregate, where each metric's statistics are
    compared on those both state: a newer code may annotate them (``few_seeds``, say),
    and a figure both state must agree.
    """
    kept, again = (json.loads(json.dumps(json_safe(r))) for r in (kept, again))
    for key in sorted(set(kept) | set(again)):
        if key in _RUN_CIRCUMSTANCES:
            continue
        if (
            key == "aggregate"
            and isinstance(kept.get(key), dict)
            and isinstance(again.get(key), dict)
        ):
            old, new = kept[key], again[key]
            for metric in sorted(set(old) | set(new)):
                a, b = old.get(metric), new.get(metric)
                if not (isinstance(a, dict) and isinstance(b, dict)):
                    if a != b:
                        return f"aggregate.{metric}"
                    continue
                if any(a[stat] != b[stat] for stat in set(a) & set(b)):
                    return f"aggregate.{metric}"
        elif kept.get(key) != again.get(key):
            return key
    if kept["timing"]["env_steps"] != again["timing"]["env_steps"]:
        return "timing.env_steps"
    return None


def adopt_code(
    plan: dict[str, Any], code: dict[str, Any], checked_by: list[tuple[int, str]], at: str
) -> dict[str, Any]:
    """The plan under ``code``, which gave the kept runs ``checked_by`` (round index, run
    name) again as stored; the code it replaces stays poolable (``code_history``)."""
    history = [
        *plan.get("code_history", []),
        {
            "code": plan["code"],
            "replaced_at": at,
            "checked_by": [{"round": r, "run": name} for r, name in checked_by],
        },
    ]
    return {**plan, "code": code, "code_history": history}


def kernels_hint(plan_code: dict[str, Any], code: dict[str, Any]) -> str:
    """ ", or where ..." naming the settings under which this host's kernels may compute
    as the race's, for the kernels that differ ("" when none does): torch's capability as
    torch spells it (it ignores "AVX2"), NumPy's BLAS core (:mod:`aesweep.blas_core`)."""
    ours, theirs = code.get("numerics_kernels") or {}, plan_code.get("numerics_kernels") or {}
    differ = {k for k in theirs if ours.get(k) != theirs[k]}
    if not theirs and plan_code.get("cpu_capability") != code.get("cpu_capability"):
        differ = {"torch"}  # a plan from before the numerics: only the name tells
    settings = []
    if differ - {"act"}:
        capability = str(plan_code.get("cpu_capability") or "").lower() or "its capability"
        settings.append(f"ATEN_CPU_CAPABILITY={capability} for torch's")
    if "act" in differ:
        settings.append(
            f"{blas_core.CORE_VAR} for NumPy's BLAS, as the race's host ran it ({blas_core.CORE} "
            f"where aesweep pinned it, the CPU's own with {blas_core.NATIVE_VAR}=1)"
        )
    return (
        f", or where the kernels compute as the race's ({'; '.join(settings)})" if settings else ""
    )


def code_change(plan_code: dict[str, Any], code: dict[str, Any] | None, where: str) -> str | None:
    """One line when ``code`` is not the code the race runs under, else None (kernels
    compare by their numerics: :func:`aesweep.fingerprint.same_kernels`)."""
    if code is None:
        return f"{where} records no code fingerprint"
    diffs = code_differences(plan_code, code)
    if not diffs:
        return None
    detail = ", ".join(
        d if ":" in d else f"{d} {_short(plan_code.get(d))} -> {_short(code.get(d))}" for d in diffs
    )
    return f"{where} ran under other code than the race ({detail})"


def _short(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return text[:12] if isinstance(value, str) and len(text) == 64 else text[:60]


def small_result(result: dict[str, Any]) -> dict[str, Any]:
    """What a round keeps of a run: per-seed returns (rounded) and metrics, its aggregate,
    timing and code; no losses, no autoencoder curves, no checkpoints."""
    per_seed = result["per_seed"]
    kept = {
        "returns": [[round(float(v), RETURN_DIGITS) for v in r] for r in per_seed["returns"]],
        "episode_steps": per_seed["episode_steps"],
        "eval_returns": per_seed["eval_returns"],
        **{name: per_seed[name] for name in METRIC_NAMES},
    }
    return {
        "arm": result["arm"],
        "seeds": result["seeds"],
        "config": result["config"],
        "censoring": result.get("censoring"),
        "per_seed": kept,
        "aggregate": result["aggregate"],
        "timing": result["timing"],
        "resumes": result.get("resumes", []),
        "code": result.get("code"),
    }


def load_plan(exp_dir: AnyPath) -> dict[str, Any] | None:
    path = exp_dir / CONFIRM_DIR / PLAN_FILE
    return json.loads(path.read_text()) if path.exists() else None


def round_file(exp_dir: AnyPath, round_index: int) -> AnyPath:
    return exp_dir / CONFIRM_DIR / ROUNDS_DIR / f"round-{round_index}.json"


def run_folder(exp_dir: AnyPath, round_index: int) -> AnyPath:
    """Round r's runs as each finishes: ``<run>.json`` (its small result) or
    ``<run>.failed.json`` (its reason). A round continued on another machine, from the
    small outputs alone, runs only those not there."""
    return exp_dir / CONFIRM_DIR / ROUNDS_DIR / f"round-{round_index}"


def save_finished_runs(
    exp_dir: AnyPath,
    round_index: int,
    results: dict[str, dict[str, Any]],
    failed: dict[str, str],
) -> None:
    """Keep each finished run's small result (or failure) of round r, once."""
    folder = run_folder(exp_dir, round_index)
    for name, result in results.items():
        if not (folder / f"{name}.json").exists():
            write_json_atomic(folder / f"{name}.json", small_result(result))
            _kept(exp_dir, round_index)
    for name, reason in failed.items():
        if not (folder / f"{name}.failed.json").exists():
            write_json_atomic(folder / f"{name}.failed.json", {"reason": reason})
            _kept(exp_dir, round_index)


def _kept(exp_dir: AnyPath, round_index: int) -> None:
    if failpoints.armed("race-run-kept"):  # (its context lists the folder)
        kept = sum(len(names) for names in saved_runs_names(exp_dir, round_index))
        failpoints.hit("race-run-kept", round=round_index + 1, kept=kept)


def saved_runs_names(exp_dir: AnyPath, round_index: int) -> tuple[set[str], set[str]]:
    """The runs of round r kept so far: (finished, failed), by name, without reading them."""
    folder = run_folder(exp_dir, round_index)
    names = [p.name for p in folder.glob("*.json")] if folder.exists() else []
    failed = {n.removesuffix(".failed.json") for n in names if n.endswith(".failed.json")}
    return {n.removesuffix(".json") for n in names if not n.endswith(".failed.json")}, failed


def saved_runs(
    exp_dir: AnyPath, plan: dict[str, Any], round_index: int
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """Round r's runs kept so far (small results, failures), each from the race's code."""
    folder = run_folder(exp_dir, round_index)
    results: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    if not folder.exists():
        return results, failed
    paths: list[AnyPath] = sorted(folder.glob("*.json"), key=str)
    for path in paths:
        if path.name.endswith(".failed.json"):
            failed[path.name.removesuffix(".failed.json")] = json.loads(path.read_text())["reason"]
            continue
        run = json.loads(path.read_text())
        is_baseline = run.get("arm") == "baseline"
        change = pooled_code_change(plan, run.get("code"), f"{path}", baseline=is_baseline)
        if change:
            raise SweepError(f"{change}; it cannot be pooled with the race's")
        results[path.stem] = run
    return results, failed


def load_rounds(exp_dir: AnyPath, plan: dict[str, Any]) -> list[dict[str, Any]]:
    """The finished rounds, in order (a round's file is written once it finished)."""
    out = []
    for r in range(len(plan["rounds"])):
        path = round_file(exp_dir, r)
        if not path.exists():
            break
        record = json.loads(path.read_text())
        if record.get("round") != r or record.get("seed") != plan["rounds"][r]["seed"]:
            raise SweepError(f"{path}: not this race's round {r} (its seed is not the plan's)")
        for name, run in record["runs"].items():
            is_baseline = run.get("arm") == "baseline"
            change = pooled_code_change(
                plan, run.get("code"), f"{path}'s {name}", baseline=is_baseline
            )
            if change:
                raise SweepError(f"{change}; it cannot be pooled with the race's")
        out.append(record)
    return out


def round_results(
    round_dir: AnyPath, skip: set[str] | None = None
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """A round's finished runs, from its Tune folder: run name -> full result (the
    result.json of its final checkpoint), and run name -> reason for those that failed;
    runs named in ``skip`` are not read."""
    results: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    if not round_dir.exists():
        return results, failed
    for trial_dir in sorted((p for p in round_dir.iterdir() if p.is_dir()), key=str):
        params = read_json_settled(trial_dir / "params.json")  # Tune rewrites it in place
        if params is None:
            continue
        name = params.get("run")
        if skip and name in skip:
            continue
        finals: list[AnyPath] = sorted(trial_dir.glob("checkpoint_*/result.json"), key=str)
        failures: list[AnyPath] = sorted(trial_dir.glob(f"checkpoint_*/{FAILED_FILE}"), key=str)
        final = read_json_settled(finals[-1]) if finals else None  # (None: its copy cut)
        if name and final is not None:
            results[name] = final
        elif name and failures:
            failed[name] = str(json.loads(failures[-1].read_text())["reason"])
    return results, failed


def load_confirmation(exp_dir: AnyPath) -> dict[str, Any] | None:
    """The race so far (``confirm.json``), or None; an older, fixed-seed confirmation
    (before the race) comes back with ``format`` missing."""
    path = exp_dir / CONFIRM_FILE
    return json.loads(path.read_text()) if path.exists() else None


def is_race(confirmation: dict[str, Any] | None) -> bool:
    return bool(confirmation) and confirmation.get("format") == PLAN_FORMAT  # type: ignore[union-attr]


def round_runs(plan: dict[str, Any], live: list[str]) -> list[str]:
    """The runs of a round for the live candidates: each, and their scenarios' baselines."""
    by_run = {c["run"]: c for c in plan["candidates"]}
    scenarios = sorted({by_run[name]["scenario"] for name in live})
    return [*live, *(plan["baselines"][str(s)]["run"] for s in scenarios)]


def _signed(metric: str) -> float:
    """Δ's sign: positive is better whatever the metric's direction."""
    return -1.0 if is_lower_better(metric) else 1.0


def pooled(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One arm's rounds as one result: per-seed lists concatenated in seed order."""
    first = runs[0]
    per_seed = {key: [v for run in runs for v in run["per_seed"][key]] for key in first["per_seed"]}
    return {
        "arm": first["arm"],
        "seeds": [s for run in runs for s in run["seeds"]],
        "config": first["config"],
        "censoring": first.get("censoring"),
        "per_seed": per_seed,
    }


def race_state(
    spec: SweepSpec, plan: dict[str, Any], rounds: list[dict[str, Any]]
) -> dict[str, Any]:
    """The race after the finished ``rounds``: every candidate's Δ so far, its sequence
    and decision, which candidates are still live, the ranking, the best, the cost."""
    s = plan["settings"]
    metric, sign = s["metric"], _signed(s["metric"])
    secondary = [(m, _signed(m)) for m, _ in ranking(spec) if m != metric and m in METRIC_NAMES]
    rows = []
    for candidate in plan["candidates"]:
        name = candidate["run"]
        base_name = plan["baselines"][str(candidate["scenario"])]["run"]
        arm_runs, base_runs, rounds_run, failure = [], [], [], None
        for record in rounds:
            failed = record.get("failed", {})
            if name not in record["runs"] and name not in failed:
                continue  # decided (or failed) before this round: not run in it
            if name in failed:
                failure = failed[name]
                break
            if base_name in failed:  # this round's Δ cannot be formed
                failure = f"its baseline failed: {failed[base_name]}"
                break
            arm_runs.append(record["runs"][name])
            base_runs.append(record["runs"][base_name])
            rounds_run.append(record["round"])
        deltas = [
            sign * (a - b)
            for arm, base in zip(arm_runs, base_runs, strict=True)
            for a, b in zip(arm["per_seed"][metric], base["per_seed"][metric], strict=True)
        ]
        settings_ = {
            "alpha": plan["alpha_each"],
            "round_seeds": s["round_seeds"],
            "max_seeds": plan_ceiling(plan),  # α is spent over the ceiling
            "spending": plan_spending(plan),
        }
        decision, sequence = decide_with_sequence(deltas, delta=s["delta"], **settings_)
        verdict = "failed" if failure else decision.verdict
        # A decided verdict that other, equally valid reference sets do not give owes
        # itself to the one that ships: marked marginal wherever it is shown.
        stability = (
            verdict_stability(deltas, delta=s["delta"], **settings_)
            if verdict in ("better", "worse", "equivalent")
            else None
        )
        row = {k: v for k, v in candidate.items() if k != "run"}
        row |= {
            "run": name,
            "verdict": verdict,
            "failure": failure,
            "decision": decision.to_dict(),
            "stability": stability,
            "marginal": stability is not None and stability < MARGINAL_BELOW,
            "seeds": len(deltas),
            "rounds": rounds_run,
            "deltas": deltas,
            "sequence": [look.__dict__ for look in sequence],
            "live": failure is None
            and decision.verdict == "undecided"
            and len(deltas) < s["max_seeds"],
            "tie_breaks": {},
        }
        if arm_runs:
            arm, base = pooled(arm_runs), pooled(base_runs)
            row["comparison"] = compare_results(arm, base, plan["rounds"][0]["seed"]).to_dict()
            row["aggregate"] = {
                m: {"mean": float(np.mean(arm["per_seed"][m]))} for m in METRIC_NAMES
            }
            row["tie_breaks"] = {
                m: float(np.mean(np.subtract(arm["per_seed"][m], base["per_seed"][m])) * sg)
                for m, sg in secondary
            }
        rows.append(row)
    search = None
    if is_search_plan(plan):  # who goes on is the racing policy's, not every undecided
        go_on, to_ask, why = _search_progress(plan, rows, rounds)
        # The next round's new configs, once the plan holds them, run in it too.
        joining = {
            c["run"]
            for c in plan["candidates"]
            if c["joined"] == len(rounds) and not c["duplicate_of"]
        }
        for row in rows:
            row["live"] = row["run"] in go_on or row["run"] in joining
            row["dropped"] = why.get(row["run"]) if row["verdict"] == "undecided" else None
        search = {
            **plan["search"],
            "tried": {
                str(k): sum(c["scenario"] == int(k) for c in plan["candidates"])
                for k in plan["baselines"]
            },
            "to_ask": {str(k): v for k, v in to_ask.items()},
        }

    def order(row: dict[str, Any]) -> tuple[Any, ...]:
        # Decided better first (a marginal better after the others: best.yaml takes a
        # verdict other flip sets agree with); then the race metric's mean Δ; ties (every
        # seed censored, say) by the stated second metric's Δ, never by searched order.
        mean = row["decision"]["mean"]
        ties = [-row["tie_breaks"].get(m, -np.inf) for m, _ in secondary]
        return (
            _RANK_GROUP[row["verdict"]],
            row["verdict"] == "better" and row["marginal"],
            -(mean if mean is not None else -np.inf),
            *ties,
            row["rank_searched"],
        )

    ranked = sorted(rows, key=order)
    for rank, row in enumerate(ranked):
        row["rank_confirmed"] = rank + 1
    better = [r for r in ranked if r["verdict"] == "better"]
    # Only a candidate decided better is a best: with none, the largest mean Δ would be
    # the winner's-curse pick the race exists to avoid (best.yaml is then the baseline).
    best = better[0] if better else None
    live = [r["run"] for r in ranked if r["live"]]
    more = bool(search and any(search["to_ask"].values()))
    finished = (not live and not more) or len(rounds) >= planned_rounds(plan)
    return {
        "format": PLAN_FORMAT,
        "settings": s,
        "alpha_each": plan["alpha_each"],
        "rounds_done": len(rounds),
        "rounds_planned": None if search else planned_rounds(plan),
        "round_seeds": [r["seed"] for r in plan["rounds"][: len(rounds)]],
        "finished": finished,
        "live": [] if finished else live,
        "candidates": ranked,
        "best": best,
        "best_decided": bool(better),
        "verdict_counts": {v: sum(r["verdict"] == v for r in ranked) for v in _VERDICT_ORDER},
        "ranking": [
            "verdict (better; equivalent or undecided; worse; failed)",
            f"{metric} Δ mean desc",
        ]
        + [f"{m} Δ mean desc" for m, _ in secondary]
        + ["searched rank asc"],
        "baselines": {
            key: {
                **ref,
                "seeds": sum(
                    len(r["runs"][ref["run"]]["seeds"]) for r in rounds if ref["run"] in r["runs"]
                ),
            }
            for key, ref in plan["baselines"].items()
        },
        "cost": cost(plan, rounds, fixed=search is None),
        **({"search": search} if search else {}),
        "code": plan["code"],
        "code_history": plan.get("code_history", []),
    }


def cost(plan: dict[str, Any], rounds: list[dict[str, Any]], fixed: bool = True) -> dict[str, Any]:
    """Seeds and core-hours the race used, against a fixed design of every candidate and
    baseline on ``max_seeds`` seeds (its core time estimated per seed from the runs);
    ``fixed`` False (a racing search, whose candidates grow as it goes): no such figure."""
    s = plan["settings"]
    arms = [c["run"] for c in plan["candidates"]] + [b["run"] for b in plan["baselines"].values()]
    used_seeds = 0
    core_s = 0.0
    per_seed_s: dict[str, list[float]] = {}
    cached_seeds = 0
    for record in rounds:
        cpus = float(record.get("cpus_per_trial", 1.0))
        for name, run in record["runs"].items():
            wall = float(run["timing"]["wall_s"]) * cpus
            if run.get("cached"):  # computed earlier, by another sweep: not run here
                cached_seeds += len(run["seeds"])
            else:
                used_seeds += len(run["seeds"])
                core_s += wall
            per_seed_s.setdefault(name, []).append(wall / len(run["seeds"]))
    # A fixed design runs every arm on max_seeds seeds; an arm's core time per seed is
    # its mean over the rounds it ran (an arm that never ran: the others' mean).
    per_arm = {name: float(np.mean(v)) for name, v in per_seed_s.items()}
    fixed_s = None
    if per_arm:
        typical = float(np.mean(list(per_arm.values())))
        fixed_s = sum(per_arm.get(a, typical) for a in arms) * s["max_seeds"]
    if not fixed:
        fixed_s = None
    return {
        "seeds": used_seeds,
        "cached_seeds": cached_seeds,
        "fixed_design_seeds": len(arms) * s["max_seeds"] if fixed else None,
        "core_hours": core_s / 3600,
        "fixed_design_core_hours": None if fixed_s is None else fixed_s / 3600,
    }


def verdict_text(row: dict[str, Any], delta: float) -> str:
    """A candidate's decision in words, as status and report show it."""
    if row["verdict"] == "failed":
        return f"failed: {row['failure']}"
    if row["verdict"] == "undecided" and row["live"]:
        return "racing"
    if row.get("duplicate_of"):
        return f"not run: the sampler proposed {row['duplicate_of']}'s config again"
    if row.get("dropped"):
        return f"undecided, dropped after {row['seeds']} seeds ({row['dropped']})"
    text = row["verdict"]
    if row["verdict"] == "equivalent":
        text = f"equivalent (no effect larger than ±{delta:g})"
    if row.get("marginal"):
        text += (
            f", marginal: only {100 * row['stability']:.0f} % of {STABILITY_SETS} other sign-flip "
            "sets give it"
        )
    return text


def level_text(confirmation: dict[str, Any]) -> str:
    """The level of the sequences shown: each candidate's is 1 − α/m; only all m together
    are a 1 − α family (Bonferroni), so "a 95 % sequence" would overstate each one's width."""
    each, alpha = confirmation["alpha_each"], confirmation["settings"]["alpha"]
    m = family_size(confirmation)
    if m <= 1:
        return f"{_percent(1 - each)} sequence"
    return f"{_percent(1 - each)} sequence each ({_percent(1 - alpha)} for all {m} at once)"


def family_size(confirmation: dict[str, Any]) -> int:
    """How many configs the race's α is shared over: its candidates, or, in a racing
    search, every config it may try (``num_samples`` × scenarios)."""
    search = confirmation.get("search")
    return int(search["family"]) if search else len(confirmation["candidates"])


def _percent(level: float) -> str:
    """95 %, 99.3 %: whole when it is, else to one decimal."""
    percent = 100 * level
    return f"{percent:.0f} %" if abs(percent - round(percent)) < 1e-9 else f"{percent:.1f} %"


def bounds_text(decision: dict[str, Any], delta: float | None = None, digits: int = 1) -> str:
    """``+12.3 [−4.0, 28.1]``: the mean Δ and the sequence's bounds (∞ before any).

    A bound that would round onto a decision's edge (0, or ±``delta``) gets the digits
    that show which side it lies on: −26.97, not −27.0, against δ 27."""
    mean = decision.get("mean")
    if mean is None:
        return "-"
    if decision.get("empty"):  # not certainty: no centre fits every look (race.Look)
        return f"{mean:+.{digits}f} [empty: no one shift fits every round's Δ]"
    edges = (0.0,) if delta is None else (0.0, -delta, delta)

    def num(v: float | None, sign: str) -> str:
        if v is None or not np.isfinite(v):
            return f"{sign}∞"
        shown = digits
        while shown < 6 and any(round(v, shown) == e != v for e in edges):
            shown += 1
        return f"{v:+.{shown}f}"

    return (
        f"{mean:+.{digits}f} [{num(decision.get('lower'), '−')}, {num(decision.get('upper'), '+')}]"
    )


@dataclass(frozen=True)
class BestChoice:
    """What best.yaml holds: a trial config, the header that says why, and whose it is."""

    config: dict[str, Any]
    header: str
    trial_id: str  # "baseline" when no candidate was decided better


def best_choice(
    spec: SweepSpec, confirmation: dict[str, Any] | None, searched_best: dict[str, Any] | None
) -> BestChoice | None:
    """best.yaml's config: a raced candidate decided better; else, in a race, the
    baseline's config, its header listing every candidate's decision and bounds; with no
    race, the search's best trial. None: nothing to write (no trial finished, or a
    confirmation from before the race, which chose best.yaml itself)."""
    if confirmation is not None and is_race(confirmation):
        s = confirmation["settings"]
        if confirmation["best"] is not None:
            best = confirmation["best"]
            figure = (
                f"{s['metric']} Δ {bounds_text(best['decision'], s['delta'])} on {best['seeds']} "
                f"fresh seeds ({level_text(confirmation)})"
            )
            where = {"spec": "listed", "file": "listed", "racing search": "proposed"}.get(
                best.get("source"), "searched rank"
            )
            marginal = f" ({verdict_text(best, s['delta'])})" if best.get("marginal") else ""
            header = (
                f"# decided better than the baseline in the race of sweep {spec.name!r}{marginal}: "
                f"trial {best['trial_id']} ({where} {best['rank_searched']}), σ_env "
                f"{best['obs_noise_std']:g}, {figure}\n"
            )
            return BestChoice(best["trial_config"], header, str(best["trial_id"]))
        state = "in the race" if confirmation["finished"] else "so far"
        sigma = spec.scenarios[0]
        config = spec.scenario_trial(sigma).with_overrides({"arm": "baseline"}).to_dict()
        others = len(spec.scenarios) > 1
        which = f", scenario 0 of {len(spec.scenarios)}" if others else ""
        lines = [
            f"# the baseline (σ_env {sigma:g}{which}): "
            f"no candidate decided better than its scenario's baseline {state} (sweep "
            f"{spec.name!r}; {s['metric']} Δ [bounds], {level_text(confirmation)}, "
            f"δ {s['delta']:g}):"
        ]
        for row in confirmation["candidates"]:
            against = f" (σ_env {row['obs_noise_std']:g})" if others else ""
            lines.append(
                f"#   {row['trial_id']}{against}: {verdict_text(row, s['delta'])}, "
                f"{bounds_text(row['decision'], s['delta'])}, {row['seeds']} seeds"
            )
        return BestChoice(config, "\n".join(lines) + "\n", "baseline")
    if confirmation is not None:
        return None  # a confirmation from before the race chose best.yaml: keep its choice
    if searched_best is None:
        return None
    header = f"# best trial of sweep {spec.name!r}: {searched_best['trial_id']}\n"
    return BestChoice(searched_best["trial_config"], header, str(searched_best["trial_id"]))
