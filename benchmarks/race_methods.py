"""Four ways to decide a race, on the same simulated races: false decisions and power.

    .venv/bin/python benchmarks/race_methods.py [--races 2000] [--seed N] [--json PATH]

A race (``aesweep/race.py``) looks at the per-seed paired differences Δ (candidate −
baseline, > 0 better) after every round of ``round`` seeds up to 64 and decides
``better``, ``worse``, ``equivalent`` (inside (−δ, δ), δ = 20) or ``undecided``. Methods:

1. ``naive t``: a two-sided one-sample t-test at level α after every round, deciding at
   the first look it rejects (better if the mean is > 0, else worse); else equivalence
   by TOST at level α (both one-sided t-tests against ±δ reject) at the same look.
2. ``OBF t``: Lan–DeMets O'Brien–Fleming-type spending, Gaussian group-sequential z
   boundaries (recursive numerical integration of Brownian motion, checked by a seeded
   Monte Carlo of Brownian paths), each turned into a Student-t critical value with
   n − 1 df at the same two-sided level; repeated CI mean ± t·sd/√n, its running
   intersection, verdicts as in ``race.py``.
3. ``betting (WSR)``: Waudby-Smith & Ramdas (JRSS-B 2024) hedged capital process with
   predictable plug-in bets (c = 1/2, θ = 1/2), on Δ clipped to [−B, B] and mapped to
   [0, 1] (B = 300 and 150), on a grid of 1000 candidate means; the sequence at a look is
   the grid points whose capital has not reached 1/α at any time so far.
4. ``sign-flip OBF``: aesweep's own, ``aesweep.race.simulate``.

Races: null Δ symmetric about 0 (the real Δ of ``docs/results/optuna/confirm_runs.jsonl``
with random signs; bimodal ±(60 + 15·N(0, 1)); 30·t(2); two-point ±50), a skewed Δ with
mean 0 (Exp(50) − 50), and power (the real Δ centred, resampled, + 20). α = 0.05 and
0.05/7; rounds of 4 (not for power), 8 and 16. Every method sees the same races.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from collections import defaultdict
from pathlib import Path

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import numpy as np
from scipy import optimize, special, stats

from aesweep import race

ROOT = Path(__file__).resolve().parents[1]
CONFIRM_RUNS = ROOT / "docs/results/optuna/confirm_runs.jsonl"
MAX_SEEDS = 64
DELTA = race.DEFAULT_DELTA  # 20 AUC points
ALPHAS = {"0.05": 0.05, "0.05/7": 0.05 / 7}
NULL_ROUNDS = (4, 8, 16)
POWER_ROUNDS = (8, 16)
EFFECT = 20.0
BETTING_BOUNDS = (300.0, 150.0)
GRID = 1000  # candidate means of the betting sequence
BET_CAP = 0.5  # c
MC_PATHS = 2_000_000  # Brownian paths checking the Gaussian boundaries
BETTER, WORSE, EQUIVALENT, UNDECIDED = (race.VERDICTS.index(v) for v in race.VERDICTS)
METHODS = ("naive t", "OBF t", "betting (WSR) B=300", "betting (WSR) B=150", "sign-flip OBF")


def real_deltas() -> np.ndarray:
    """The committed confirmation's per-seed AUC Δ: 3 ae runs × 8 seeds − the baseline."""
    runs = [json.loads(line) for line in CONFIRM_RUNS.read_text().splitlines() if line]
    (base,) = [r for r in runs if r["arm"] == "baseline"]
    out = []
    for run in (r for r in runs if r["arm"] == "ae"):
        if run["per_seed"]["seeds"] != base["per_seed"]["seeds"]:
            raise SystemExit("an ae run's seeds differ from the baseline's: not paired")
        out.append(np.array(run["per_seed"]["auc"]) - np.array(base["per_seed"]["auc"]))
    return np.concatenate(out)


def draws(real: np.ndarray, races: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Every case's (races, 64) Δ, drawn once: all methods see the same races."""
    shape = (races, MAX_SEEDS)

    def signs() -> np.ndarray:
        return rng.choice(np.array([-1.0, 1.0]), size=shape)

    return {
        "real Δ, random signs": rng.choice(real, size=shape) * signs(),
        "bimodal ±(60 + 15·N)": signs() * (60 + 15 * rng.standard_normal(shape)),
        "heavy-tailed 30·t(2)": 30 * rng.standard_t(2, size=shape),
        "two-point ±50": 50 * signs(),
        "skewed Exp(50) − 50 (mean 0)": rng.exponential(50, size=shape) - 50,
        "power: real Δ centred + 20": rng.choice(real - real.mean(), size=shape) + EFFECT,
    }


# --- verdicts from per-look decisions ---------------------------------------------------


def first_verdict(
    better: np.ndarray, worse: np.ndarray, equivalent: np.ndarray, round_seeds: int
) -> dict[str, np.ndarray]:
    """(races, looks) booleans -> the first look's verdict (better or worse first, as
    aesweep.race.verdicts)."""
    code = np.full(better.shape, UNDECIDED)
    code = np.where(equivalent, EQUIVALENT, code)
    code = np.where(worse, WORSE, code)
    code = np.where(better, BETTER, code)
    decided = code != UNDECIDED
    any_look = decided.any(axis=1)
    first = decided.argmax(axis=1)
    verdict = np.where(any_look, code[np.arange(len(code)), first], UNDECIDED)
    seeds = np.where(any_look, (first + 1) * round_seeds, MAX_SEEDS)
    return {"verdict": verdict, "seeds": seeds}


def interval_verdict(
    lower: np.ndarray, upper: np.ndarray, round_seeds: int, delta: float
) -> dict[str, np.ndarray]:
    """Verdicts from each look's sequence bounds, in aesweep.race.verdicts' order."""
    with np.errstate(invalid="ignore"):
        return first_verdict(lower > 0, upper < 0, (-delta < lower) & (upper < delta), round_seeds)


def look_sizes(round_seeds: int) -> np.ndarray:
    return np.arange(round_seeds, MAX_SEEDS + 1, round_seeds)


def running_moments(data: np.ndarray, sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sd (ddof 1) of the first n seeds, n in ``sizes``: (races, looks) each."""
    means = np.stack([data[:, :n].mean(axis=1) for n in sizes], axis=1)
    sds = np.stack([data[:, :n].std(axis=1, ddof=1) for n in sizes], axis=1)
    return means, sds


# --- 1. naive t ---------------------------------------------------------------------------


def naive_t(data: np.ndarray, *, alpha: float, round_seeds: int, delta: float) -> dict:
    sizes = look_sizes(round_seeds)
    shape = (len(data), len(sizes))
    reject, positive, tost = np.zeros(shape, bool), np.zeros(shape, bool), np.zeros(shape, bool)
    with warnings.catch_warnings():
        # An all-equal head (two-point Δ, few seeds) has sd 0: t = ±inf, p = 0, as a
        # t-test on such data says; scipy warns about the precision of its moments.
        warnings.simplefilter("ignore", RuntimeWarning)
        for j, n in enumerate(sizes):
            head = data[:, :n]
            test = stats.ttest_1samp(head, 0.0, axis=1)
            reject[:, j] = test.pvalue < alpha
            positive[:, j] = head.mean(axis=1) > 0
            above = stats.ttest_1samp(head, -delta, axis=1, alternative="greater").pvalue
            below = stats.ttest_1samp(head, delta, axis=1, alternative="less").pvalue
            tost[:, j] = (above < alpha) & (below < alpha)
    return first_verdict(reject & positive, reject & ~positive, tost, round_seeds)


# --- 2. OBF t: Gaussian group-sequential boundaries -> Student t ----------------------------


def spent(t: np.ndarray, alpha: float) -> np.ndarray:
    """race.spending's α(t) = 2 − 2Φ(z/√t), as 2·Φ̄(z/√t): exact for the tiny early α."""
    return 2 * stats.norm.sf(stats.norm.isf(alpha / 2) / np.sqrt(t))


def simpson(lo: float, hi: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """An odd grid on [lo, hi] of spacing ≤ step and its Simpson weights."""
    points = 2 * math.ceil((hi - lo) / (2 * step)) + 1
    grid = np.linspace(lo, hi, points)
    weights = np.ones(points)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    return grid, weights * (grid[1] - grid[0]) / 3


def gaussian_boundaries(looks: int, alpha: float, step: float = 0.002) -> dict:
    """Two-sided z boundaries c_k at t_k = k/looks spending race's α(t) exactly.

    Recursive numerical integration (Armitage, McPherson & Rowe 1969) of the score
    S(t) = B(t): the sub-density of S at look k on paths not yet stopped, on a Simpson
    grid inside ±c_k√t_k; look k+1's boundary solves P(first crossing at k+1) = α_{k+1} −
    α_k (in logs, so the early 1e-15-sized increments are solved as accurately).
    """
    t = np.arange(1, looks + 1) / looks
    cumulative = spent(t, alpha)
    increments = np.diff(cumulative, prepend=0.0)
    c = np.empty(looks)
    c[0] = stats.norm.isf(increments[0] / 2)
    bound = c[0] * math.sqrt(t[0])
    grid, weights = simpson(-bound, bound, step)
    density = stats.norm.pdf(grid, scale=math.sqrt(t[0]))
    crossed = [float(increments[0])]
    for k in range(1, looks):
        sd = math.sqrt(t[k] - t[k - 1])
        log_mass = np.log(weights * density)

        def log_cross(b: float, log_mass=log_mass, grid=grid, sd=sd) -> float:
            tails = np.concatenate(
                [stats.norm.logsf((b - grid) / sd), stats.norm.logsf((b + grid) / sd)]
            )
            return float(special.logsumexp(np.tile(log_mass, 2) + tails))

        target = math.log(increments[k])
        b = optimize.brentq(
            lambda b, target=target, log_cross=log_cross: log_cross(b) - target,
            1e-6,
            bound + 40 * sd,
            xtol=1e-12,
            rtol=1e-12,
        )
        crossed.append(math.exp(log_cross(b)))
        c[k] = b / math.sqrt(t[k])
        new_grid, new_weights = simpson(-b, b, step)
        kernel = stats.norm.pdf((new_grid[None, :] - grid[:, None]) / sd) / sd
        density = (weights * density) @ kernel
        grid, weights, bound = new_grid, new_weights, b
    survived = float(np.sum(weights * density))
    return {
        "looks": looks,
        "alpha": alpha,
        "z": c.tolist(),
        "nominal_two_sided": (2 * stats.norm.sf(c)).tolist(),
        "spent": cumulative.tolist(),
        "integration_total": float(np.sum(crossed)),
        "integration_mass_error": float(abs(1 - survived - np.sum(crossed))),
    }


def monte_carlo_level(z: np.ndarray, paths: int, rng: np.random.Generator) -> float:
    """Share of Brownian paths with |Z_k| ≥ c_k at some look k (equally spaced looks)."""
    looks = len(z)
    hits, chunk = 0, 250_000
    for start in range(0, paths, chunk):
        size = min(chunk, paths - start)
        steps = rng.standard_normal((size, looks))  # increments of √looks · B(k / looks)
        zk = np.cumsum(steps, axis=1) / np.sqrt(np.arange(1, looks + 1))
        hits += int(np.any(np.abs(zk) >= z, axis=1).sum())
    return hits / paths


def obf_t(data: np.ndarray, *, boundaries: dict, round_seeds: int, delta: float) -> dict:
    sizes = look_sizes(round_seeds)
    means, sds = running_moments(data, sizes)
    nominal = np.array(boundaries["nominal_two_sided"])
    t_crit = stats.t.isf(nominal / 2, sizes - 1)
    half = t_crit * sds / np.sqrt(sizes)
    # A sequence only shrinks (race.looks): the running intersection of the repeated CIs.
    lower = np.maximum.accumulate(means - half, axis=1)
    upper = np.minimum.accumulate(means + half, axis=1)
    return interval_verdict(lower, upper, round_seeds, delta)


# --- 3. betting confidence sequence (Waudby-Smith & Ramdas) ---------------------------------


def betting_bounds(
    data: np.ndarray, *, alpha: float, bound: float, chunk: int = 500
) -> tuple[np.ndarray, np.ndarray, int]:
    """The hedged betting CS after every seed, in Δ units: (races, 64) lower, upper,
    and how many races' sequences became empty (then: no bounds, undecided).

    x = (clip(Δ, −B, B) + B) / 2B in [0, 1]. μ̂_t = (1/2 + Σ_{i≤t} x_i)/(t + 1),
    σ̂²_t = (1/4 + Σ_{i≤t} (x_i − μ̂_i)²)/(t + 1); bet λ_t = √(2 log(2/α) /
    (σ̂²_{t−1} t log(t + 1))), capped at c/m (K⁺) or c/(1 − m) (K⁻); capital
    max(θK⁺, (1 − θ)K⁻), θ = 1/2; m leaves the sequence for good once it reaches 1/α.
    The bounds are the outermost surviving grid points widened by one grid step.
    """
    x = (np.clip(data, -bound, bound) + bound) / (2 * bound)
    races, n = x.shape
    i = np.arange(1, n + 1)
    mu_hat = (0.5 + np.cumsum(x, axis=1)) / (i + 1)
    var_hat = (0.25 + np.cumsum((x - mu_hat) ** 2, axis=1)) / (i + 1)
    var_prev = np.concatenate([np.full((races, 1), 0.25), var_hat[:, :-1]], axis=1)
    bets = np.sqrt(2 * math.log(2 / alpha) / (var_prev * i * np.log(i + 1)))
    m = (np.arange(GRID) + 0.5) / GRID
    cap_up, cap_down = BET_CAP / m, BET_CAP / (1 - m)
    threshold = math.log(1 / alpha) - math.log(0.5)  # log θK ≥ log(1/α)
    lower = np.empty((races, n))
    upper = np.empty((races, n))
    empty = 0
    for start in range(0, races, chunk):
        part = slice(start, min(start + chunk, races))
        rows = part.stop - part.start
        log_up = np.zeros((rows, GRID))
        log_down = np.zeros((rows, GRID))
        alive = np.ones((rows, GRID), dtype=bool)
        for s in range(n):
            gap = x[part, s, None] - m
            bet = bets[part, s, None]
            log_up += np.log1p(np.minimum(bet, cap_up) * gap)
            log_down += np.log1p(-np.minimum(bet, cap_down) * gap)
            alive &= np.maximum(log_up, log_down) < threshold
            some = alive.any(axis=1)
            first = alive.argmax(axis=1)
            last = GRID - 1 - alive[:, ::-1].argmax(axis=1)
            lo = np.where(some, np.maximum(m[first] - 1 / GRID, 0.0), 0.0)
            hi = np.where(some, np.minimum(m[last] + 1 / GRID, 1.0), 1.0)
            lower[part, s] = (2 * lo - 1) * bound
            upper[part, s] = (2 * hi - 1) * bound
        empty += int((~alive.any(axis=1)).sum())
    return lower, upper, empty


def betting_verdict(
    lower: np.ndarray, upper: np.ndarray, *, round_seeds: int, delta: float
) -> dict[str, np.ndarray]:
    at = look_sizes(round_seeds) - 1
    return interval_verdict(lower[:, at], upper[:, at], round_seeds, delta)


# --- summaries ------------------------------------------------------------------------------


def run_method(
    method: str,
    data: np.ndarray,
    *,
    alpha: float,
    round_seeds: int,
    boundaries: dict,
    wsr: dict[float, tuple[np.ndarray, np.ndarray, int]],
) -> dict[str, np.ndarray]:
    """One method's verdicts and seeds on ``data`` (the betting bounds come precomputed)."""
    settings = {"round_seeds": round_seeds, "delta": DELTA}
    if method == "naive t":
        return naive_t(data, alpha=alpha, **settings)
    if method == "OBF t":
        return obf_t(data, boundaries=boundaries, **settings)
    if method == "sign-flip OBF":
        return race.simulate(
            data, alpha=alpha, delta=DELTA, round_seeds=round_seeds, max_seeds=MAX_SEEDS
        )
    lower, upper, _ = wsr[float(method.split("=")[1])]
    return betting_verdict(lower, upper, **settings)


def summarise(out: dict[str, np.ndarray]) -> dict:
    verdict, seeds = out["verdict"], out["seeds"]
    races = len(verdict)
    counts = {v: int((verdict == k).sum()) for k, v in enumerate(race.VERDICTS)}
    decided = counts["better"] + counts["worse"]
    better = counts["better"]

    def ci(k: int) -> list[float]:
        interval = stats.binomtest(k, races).proportion_ci(confidence_level=0.95)
        return [float(interval.low), float(interval.high)]

    return {
        "races": races,
        "counts": counts,
        "better_or_worse_rate": decided / races,
        "better_or_worse_ci": ci(decided),
        "better_rate": better / races,
        "better_ci": ci(better),
        "equivalent_rate": counts["equivalent"] / races,
        "equivalent_ci": ci(counts["equivalent"]),
        "median_seeds_better": float(np.median(seeds[verdict == BETTER])) if better else None,
    }


def pct(rate: float, interval: list[float] | None = None) -> str:
    text = f"{100 * rate:.1f}"
    if interval is not None:
        text += f" [{100 * interval[0]:.1f}, {100 * interval[1]:.1f}]"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--races", type=int, default=2000, help="races per case")
    parser.add_argument("--seed", type=int, default=20240607, help="the races' entropy")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    real = real_deltas()
    cases = draws(real, args.races, rng)
    clock: dict[str, float] = defaultdict(float)

    # The Gaussian boundaries for 16, 8 and 4 looks, checked by Monte Carlo.
    boundaries, checks = {}, []
    mc_rng = np.random.default_rng([args.seed, 1])
    for label, alpha in ALPHAS.items():
        for round_seeds in NULL_ROUNDS:
            looks = MAX_SEEDS // round_seeds
            start = time.perf_counter()
            found = gaussian_boundaries(looks, alpha)
            clock["OBF t"] += time.perf_counter() - start
            found["monte_carlo"] = monte_carlo_level(np.array(found["z"]), MC_PATHS, mc_rng)
            for total in (found["integration_total"], found["monte_carlo"]):
                if abs(total - alpha) > 0.001:
                    raise SystemExit(f"boundaries for {looks} looks total {total}, not {alpha}")
            boundaries[(label, round_seeds)] = found
            checks.append(
                f"| {label} | {looks} | {' '.join(f'{z:.2f}' for z in found['z'])} | "
                f"{found['integration_total']:.6f} | {found['monte_carlo']:.6f} |"
            )

    results = []
    for case, data in cases.items():
        power = case.startswith("power")
        rounds = POWER_ROUNDS if power else NULL_ROUNDS
        for label, alpha in ALPHAS.items():
            wsr = {}
            for bound in BETTING_BOUNDS:
                start = time.perf_counter()
                wsr[bound] = betting_bounds(data, alpha=alpha, bound=bound)
                clock[f"betting (WSR) B={bound:.0f}"] += time.perf_counter() - start
            for round_seeds in rounds:
                for method in METHODS:
                    start = time.perf_counter()
                    out = run_method(
                        method,
                        data,
                        alpha=alpha,
                        round_seeds=round_seeds,
                        boundaries=boundaries[(label, round_seeds)],
                        wsr=wsr,
                    )
                    clock[method] += time.perf_counter() - start
                    row = summarise(out)
                    row.update(case=case, alpha=label, round_seeds=round_seeds, method=method)
                    if method.startswith("betting"):
                        row["empty_sequences"] = wsr[float(method.split("=")[1])][2]
                    results.append(row)
            print(f"# done: {case}, α = {label}", flush=True)

    def cell(case: str, label: str, r: int, method: str) -> dict:
        (row,) = [
            x
            for x in results
            if (x["case"], x["alpha"], x["round_seeds"], x["method"]) == (case, label, r, method)
        ]
        return row

    head = "| Δ | α | round | " + " | ".join(METHODS) + " |"
    rule = "|---|---|---:|" + "---:|" * len(METHODS)
    print(f"\n{args.races} races per case, 64 seeds at most, δ = {DELTA:g}; seed {args.seed}.")
    print(f"Real Δ: n = {len(real)}, mean {real.mean():.1f}, sd {real.std(ddof=1):.1f}.\n")
    print("False `better` or `worse` decisions, % [binomial 95 % CI] (true mean Δ = 0):\n")
    print(head + "\n" + rule)
    nulls = [c for c in cases if not c.startswith("power")]
    for case in nulls:
        for label in ALPHAS:
            for r in NULL_ROUNDS:
                cells = [cell(case, label, r, m) for m in METHODS]
                text = " | ".join(
                    pct(c["better_or_worse_rate"], c["better_or_worse_ci"]) for c in cells
                )
                print(f"| {case} | {label} | {r} | {text} |")

    print("\n`equivalent` (a correct verdict here: true Δ = 0, δ = 20), % of the same races:\n")
    print(head + "\n" + rule)
    for case in nulls:
        for label in ALPHAS:
            for r in NULL_ROUNDS:
                cells = [cell(case, label, r, m) for m in METHODS]
                text = " | ".join(pct(c["equivalent_rate"]) for c in cells)
                print(f"| {case} | {label} | {r} | {text} |")

    (power_case,) = [c for c in cases if c.startswith("power")]
    print(f"\nPower, {power_case} (true Δ = +20, sd ≈ {real.std(ddof=1):.0f}):\n")
    print(
        "| α | round | method | `better` by 64 seeds, % [95 % CI] | median seeds to `better` "
        "| `equivalent` (false), % [95 % CI] | `worse`, % |"
    )
    print("|---|---:|---|---:|---:|---:|---:|")
    for label in ALPHAS:
        for r in POWER_ROUNDS:
            for method in METHODS:
                c = cell(power_case, label, r, method)
                median = c["median_seeds_better"]
                print(
                    f"| {label} | {r} | {method} | {pct(c['better_rate'], c['better_ci'])} | "
                    f"{'—' if median is None else f'{median:g}'} | "
                    f"{pct(c['equivalent_rate'], c['equivalent_ci'])} | "
                    f"{pct(c['counts']['worse'] / c['races'])} |"
                )

    print("\nGaussian OBF-type boundaries (z per look), total α by integration and Monte Carlo")
    print(f"({MC_PATHS:,} Brownian paths):\n")
    print("| α | looks | z boundaries | integration | Monte Carlo |\n|---|---:|---|---:|---:|")
    print("\n".join(checks))

    print("\nWall time per method (all cases, α and rounds; the betting sequence is computed")
    print("once per case and α for all round sizes; OBF t includes solving its boundaries):\n")
    print("| method | seconds |\n|---|---:|")
    for method in METHODS:
        print(f"| {method} | {clock[method]:.1f} |")
    empties = sum(r.get("empty_sequences", 0) for r in results if r["round_seeds"] == 8)
    print(f"\nEmpty betting sequences (all cases, both α and B): {empties}.")

    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "races": args.races,
            "seed": args.seed,
            "max_seeds": MAX_SEEDS,
            "delta": DELTA,
            "real_deltas": {
                "n": len(real),
                "mean": float(real.mean()),
                "sd": float(real.std(ddof=1)),
            },
            "betting": {"bounds": list(BETTING_BOUNDS), "grid": GRID, "c": BET_CAP},
            "boundaries": [
                {"alpha_label": label, "round_seeds": r, **b}
                for (label, r), b in boundaries.items()
            ],
            "wall_s": dict(clock),
            "results": results,
        }
        path.write_text(json.dumps(payload, indent=1, ensure_ascii=False) + "\n")
        print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
