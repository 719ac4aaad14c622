"""Micro-benchmark: one DQN learn step at the real shapes, in GMAC/s, beside a large GEMM.

Issue #29 item 1: is the learner near what the core does for its shapes? On one core
(the process pins itself), torch with one thread, it times:

- ``QLearner.step`` at K agents, batch 64, a 64-64 hidden net on ``in_dim`` inputs and 4
  actions (the AE arm with latent 12: 20 inputs; the baseline: 8), and counts its
  multiply-adds: the target's forward, the online forward, the weight gradients of
  every layer and the input gradients of all but the first. Twice, interleaved: as
  shipped (the narrow output layer turned, ``aesweep.nets.TURN_BELOW``) and plain;
- one 512³ matmul (the core's large-GEMM rate, the same run);
- the shipped step over a full replay (100,000 rows an agent, fresh rows each step, as
  in a long trial), with 4 KiB pages and with huge pages advised (``train_dqn``'s way);
- each matmul of the step alone at its shape, as the step calls it, and the same
  product in the other orientation (``(Wᵀ xᵀ)ᵀ``: torch picks another kernel by shape).

Run on an idle machine (beside a job every figure is flattered or hurt unevenly):

    .venv/bin/python benchmarks/learn_step.py --json docs/results/learn_step.json
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aesweep  # noqa: F401  (first: it pins NumPy's BLAS core, aesweep/blas_core.py)

# isort: split
import torch

from aesweep.dqn import advise_huge_pages
from aesweep.jsonio import write_json_atomic
from aesweep.learner import QLearner
from aesweep.nets import StackedAdam, StackedMLP

BATCH, HIDDEN, ACTIONS = 64, 64, 4


def best_of(fn: Callable[[], Any], repeats: int, number: int) -> float:
    """The fastest of ``repeats`` timings of ``number`` calls, per call, in seconds."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def learn_step_macs(k: int, sizes: tuple[int, ...], batch: int) -> int:
    """Multiply-adds of one learn step: 2 forwards, weight grads, input grads but the first."""
    layer = [a * b for a, b in itertools.pairwise(sizes)]
    forward = sum(layer)
    return k * batch * (2 * forward + forward + sum(layer[1:]))


def learner(
    k: int,
    in_dim: int,
    seed: int = 0,
    turned: list[bool] | None = None,
    capacity: int = 4096,
    huge_pages: bool = False,
) -> tuple[QLearner, torch.Tensor]:
    gens = [torch.Generator().manual_seed(seed + i) for i in range(k)]
    net = StackedMLP((in_dim, HIDDEN, HIDDEN, ACTIONS))
    online = net.init(gens, requires_grad=False)
    target = [t.clone() for t in online]
    width = 2 * in_dim + 3
    g = torch.Generator().manual_seed(seed + 1000)
    replay = torch.empty(k * capacity, width)
    if huge_pages:  # before the memory is first touched, as train_dqn does
        advise_huge_pages(replay)
    replay.normal_(generator=g)
    replay[:, in_dim] = torch.randint(0, ACTIONS, (k * capacity,), generator=g).float()
    replay[:, in_dim + 2] = (torch.rand(k * capacity, generator=g) < 0.02).float()
    adam = StackedAdam(online, 6.3e-4)
    q = QLearner(online, target, adam, replay, in_dim, BATCH, 0.99, 0.005, turned)
    rows = torch.randint(0, capacity, (k, BATCH), generator=g) + torch.arange(k)[:, None] * capacity
    return q, rows


def _cases(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, d: torch.Tensor) -> dict[str, Any]:
    """One layer's matmuls as the step calls them, and two in the other orientation."""
    k, batch, fan_in = x.shape
    fan_out = w.shape[2]
    y, yt = torch.empty(k, batch, fan_out), torch.empty(k, fan_out, batch)
    wt, xt, dt = (t.transpose(1, 2).contiguous() for t in (w, x, d))
    gw, gwt = torch.empty(k, fan_in, fan_out), torch.empty(k, fan_out, fan_in)
    gx = torch.empty(k, batch, fan_in)
    return {
        "forward x@W (baddbmm)": lambda: torch.baddbmm(b, x, w, out=y),
        "forward (Wt@xt) other way": lambda: torch.bmm(wt, xt, out=yt),
        "weight grad xT@d": lambda: torch.bmm(x.transpose(1, 2), d, out=gw),
        "weight grad (dT@x) other way": lambda: torch.bmm(dt, x, out=gwt),
        "input grad d@WT": lambda: torch.bmm(d, w.transpose(1, 2), out=gx),
    }


def full_replay_steps(k: int, in_dim: int, rounds: int = 4) -> list[dict[str, Any]]:
    """The shipped step over a full replay (100,000 rows an agent, as a long trial has it),
    fresh random rows each step, with 4 KiB pages and with huge pages asked for.

    Interleaved, one replay alive at a time; rows drawn anew each step, as in training,
    so the gather misses the caches as it does there (the rows above repeat).
    """
    capacity = 100_000
    g = torch.Generator().manual_seed(11)
    offsets = torch.arange(k)[:, None] * capacity
    draws = [torch.randint(0, capacity, (k, BATCH), generator=g) + offsets for _ in range(400)]
    times: dict[bool, list[float]] = {False: [], True: []}
    huge_kib: list[int] = []
    for i in range(rounds):
        # Either order in turn, so neither page size always runs first.
        for huge in (False, True) if i % 2 == 0 else (True, False):
            q, _ = learner(k, in_dim, capacity=capacity, huge_pages=huge)
            if huge:
                huge_kib.append(anon_huge_kib())
            for rows in draws[:50]:
                q.step(rows)
            start = time.perf_counter()
            for rows in draws:
                q.step(rows)
            times[huge].append((time.perf_counter() - start) / len(draws))
            del q
    return [
        {
            "pages": "huge (advised)" if huge else "4 KiB",
            "us_min": round(min(spent) * 1e6, 1),
            "us_median": round(statistics.median(spent) * 1e6, 1),
            "us_rounds": [round(s * 1e6, 1) for s in spent],
            # What the kernel gave: this process's huge-page memory with the replay alive.
            **({"anon_huge_kib_rounds": huge_kib} if huge else {}),
        }
        for huge, spent in times.items()
    ]


def anon_huge_kib() -> int:
    """This process's memory in transparent huge pages, KiB (Linux; -1 elsewhere)."""
    try:
        text = Path("/proc/self/smaps_rollup").read_text()
    except OSError:
        return -1
    return int(text.split("AnonHugePages:")[1].split()[0])


def thp_setting() -> str | None:
    """The kernel's transparent-huge-page mode ('[madvise]' etc.), or None."""
    try:
        return Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text().strip()
    except OSError:
        return None


def matmul_shapes(k: int, in_dim: int) -> list[dict[str, Any]]:
    """Each matmul of the step alone, as called and in the other orientation."""
    out = []
    g = torch.Generator().manual_seed(7)
    for fan_in, fan_out in itertools.pairwise((in_dim, HIDDEN, HIDDEN, ACTIONS)):
        x = torch.randn(k, BATCH, fan_in, generator=g)
        w = torch.randn(k, fan_in, fan_out, generator=g)
        b = torch.randn(k, 1, fan_out, generator=g)
        d = torch.randn(k, BATCH, fan_out, generator=g)
        macs = k * BATCH * fan_in * fan_out
        for name, fn in _cases(x, w, b, d).items():
            s = best_of(fn, repeats=7, number=400)
            out.append(
                {
                    "layer": f"{fan_in}->{fan_out}",
                    "op": name,
                    "us": round(s * 1e6, 2),
                    "gmac_s": round(macs / s / 1e9, 2),
                }
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--json", default=None, help="write the figures here too")
    args = parser.parse_args()
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    torch.set_num_threads(1)

    a, bm = torch.randn(512, 512), torch.randn(512, 512)
    c = torch.empty(512, 512)
    gemm_s = best_of(lambda: torch.mm(a, bm, out=c), repeats=7, number=20)
    gemm = 512**3 / gemm_s / 1e9
    report: dict[str, Any] = {
        "host": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "capability": torch.backends.cpu.get_cpu_capability(),
        "gemm_512_gmac_s": round(gemm, 1),
        "transparent_hugepage": thp_setting(),
        "steps": [],
        "matmuls": {},
    }
    print(f"512^3 matmul: {gemm:.1f} GMAC/s ({gemm_s * 1e3:.2f} ms)")
    for arm, in_dim in (("ae latent 12", 20), ("baseline", 8)):
        macs = learn_step_macs(args.k, (in_dim, HIDDEN, HIDDEN, ACTIONS), BATCH)
        plain = learner(args.k, in_dim, turned=[False, False, False])
        shipped = learner(args.k, in_dim)
        # Interleaved in one process: a host's drift between two runs is often larger
        # than the difference.
        times: dict[str, list[float]] = {"plain": [], "shipped": []}
        for _ in range(15):
            for name, (q, rows) in (("plain", plain), ("shipped", shipped)):
                times[name].append(best_of(lambda q=q, rows=rows: q.step(rows), 1, 100))
        for name, spent in times.items():
            s, median = min(spent), statistics.median(spent)
            rate = macs / s / 1e9
            report["steps"].append(
                {
                    "arm": arm,
                    "layout": name,
                    "k": args.k,
                    "us_min": round(s * 1e6, 1),
                    "us_median": round(median * 1e6, 1),
                    "macs": macs,
                    "gmac_s": round(rate, 2),
                    "share_of_gemm": round(rate / gemm, 3),
                }
            )
            print(
                f"learn step, K {args.k}, {arm}, {name}: {s * 1e6:.0f} µs "
                f"(median {median * 1e6:.0f}), {macs / 1e6:.1f} M MAC, "
                f"{rate:.1f} GMAC/s ({rate / gemm:.0%} of the 512³ GEMM)"
            )
        report.setdefault("full_replay", {})[arm] = full = full_replay_steps(args.k, in_dim)
        for row in full:
            print(
                f"learn step over a full replay, {row['pages']} pages: {row['us_min']:.0f} µs "
                f"(median {row['us_median']:.0f}; rounds {row['us_rounds']}"
                + (
                    f"; huge-page KiB {row['anon_huge_kib_rounds']}"
                    if "anon_huge_kib_rounds" in row
                    else ""
                )
                + ")"
            )
        report["matmuls"][arm] = matmul_shapes(args.k, in_dim)
        for row in report["matmuls"][arm]:
            print(f"  {row['layer']:>7}  {row['op']:<30} {row['us']:8.1f} µs {row['gmac_s']:6.1f}")
    if args.json:
        write_json_atomic(Path(args.json), report)


if __name__ == "__main__":
    main()
