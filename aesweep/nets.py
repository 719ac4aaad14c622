"""K small MLPs with stacked parameters, and an Adam that updates them together.

On a CPU, small-network RL is bound by per-operation overhead, not by FLOPs. Stacking
the K agents' parameters layer by layer — ``W: (K, in, out)``, ``b: (K, 1, out)`` — makes
a forward pass a handful of batched matmuls and the optimiser step one fused call,
whatever K is. A network is a plain list ``[W1, b1, W2, b2, ...]``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

Layers = list[torch.Tensor]


@contextmanager
def flush_denormals() -> Iterator[None]:
    """Treat subnormal floats as zero on this thread while inside, then restore the default.

    Adam's first moment of a weight whose gradient has gone to zero (a dead ReLU unit)
    decays by β₁ each step into the subnormal range, where x86 arithmetic is about 100
    times slower: in AE pretraining Adam took 0.76 ms a step instead of 0.23. Values that
    small move no parameter (an update of lr·1e-38/ε is below any weight's last bit), so
    results stay the same bit for bit: ``tests/test_nets.py`` checks Adam's update, and
    whole trials of both arms and backends were compared by hand (docs/benchmarks.md).

    Only for pure tensor work: the env's physics must not run inside. The flag is the
    calling thread's (with more torch threads the others do not flush: slower, not
    different). Not re-entrant: leaving turns flushing off, torch's default, since torch
    has no way to read the flag back.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


@dataclass(frozen=True)
class StackedMLP:
    """Layer sizes ``(in, h1, ..., out)`` with ReLU between layers, for K agents."""

    sizes: tuple[int, ...]

    def init(self, generators: list[torch.Generator], requires_grad: bool = False) -> Layers:
        """Fresh layers, torch.nn.Linear's default init, one generator per agent."""
        layers: Layers = []
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            w, b = [], []
            for gen in generators:  # once per trial, not per step
                w.append(torch.rand(fan_in, fan_out, generator=gen) * 2 * bound - bound)
                b.append(torch.rand(1, fan_out, generator=gen) * 2 * bound - bound)
            layers += [torch.stack(w), torch.stack(b)]
        return [t.requires_grad_(requires_grad) for t in layers]

    @staticmethod
    def forward(layers: Layers, x: torch.Tensor, turned: list[bool] | None = None) -> torch.Tensor:
        """x: (K, B, in) -> (K, B, out); ``turned[i]``: layer i computed as (Wᵀxᵀ)ᵀ."""
        n = len(layers) // 2
        for i in range(n):
            b, w = layers[2 * i + 1], layers[2 * i]
            if turned and turned[i]:
                x = torch.baddbmm(b.mT, w.mT, x.mT).mT
            else:
                x = torch.baddbmm(b, x, w)
            if i < n - 1:
                x = torch.relu(x)
        return x

    @staticmethod
    def forward_rows(layers: list[np.ndarray], x: np.ndarray) -> np.ndarray:
        """One input row per agent, in NumPy: x (K, in) -> (K, out).

        For acting, one step at a time: at this size a NumPy matmul costs a third of a
        torch op's dispatch, and ``t.detach().numpy()`` views follow in-place updates.
        """
        n = len(layers) // 2
        h = x[:, None, :]
        for i in range(n):
            h = np.matmul(h, layers[2 * i]) + layers[2 * i + 1]
            if i < n - 1:
                np.maximum(h, 0.0, out=h)
        return h[:, 0, :]

    @staticmethod
    def forward_with_masks(layers: Layers, x: torch.Tensor) -> tuple[torch.Tensor, Layers]:
        """Like forward, also returning each hidden layer's ReLU mask (for Jacobians)."""
        n = len(layers) // 2
        masks = []
        for i in range(n):
            x = torch.baddbmm(layers[2 * i + 1], x, layers[2 * i])
            if i < n - 1:
                mask = (x > 0).to(x.dtype)
                masks.append(mask)
                x = x * mask
        return x, masks


_threshold_backward = torch.ops.aten.threshold_backward.grad_input

# MKL's batched GEMM takes a slow path when a layer's output is narrow: at K 16, batch
# 64, (K,64,64)@(K,64,4) ran at 2.4 GMAC/s, the same product as (Wᵀxᵀ)ᵀ at 12.5, and the
# weight gradient alike (benchmarks/learn_step.py; docs/benchmarks.md). So the Q-network's
# layers narrower than this are computed turned (:func:`q_turned`). The rule is fixed here,
# not measured per host: every host runs the same kernels on the same layouts, and the
# numerics fingerprint says whether their bits agree.
TURN_BELOW = 16


def q_turned(layers: Layers) -> list[bool]:
    """Which of a Q-network's layers are computed turned: those narrower than TURN_BELOW."""
    return [w.shape[2] < TURN_BELOW for w in layers[0::2]]


def layer_buffers(k: int, b: int, widths: list[int], turned: list[bool]) -> Layers:
    """(K, B, width) buffers, one per layer; a turned layer's is a view of (K, width, B)
    storage, so that the turned product writes it in place."""
    return [
        torch.empty(k, w, b).mT if t else torch.empty(k, b, w)
        for w, t in zip(widths, turned, strict=True)
    ]


def forward_into(
    layers: Layers,
    x: torch.Tensor,
    outs: Layers,
    relu: list[bool],
    turned: list[bool] | None = None,
) -> torch.Tensor:
    """StackedMLP.forward into preallocated ``outs`` (one per layer), keeping every output.

    ``relu[i]``: whether layer i's output goes through a ReLU (in place). Chained
    networks (an encoder then a decoder) are one list with ``relu`` False at the seam.
    ``turned[i]``: layer i computed as (Wᵀxᵀ)ᵀ, into an ``outs[i]`` from
    :func:`layer_buffers`.
    """
    for i, out in enumerate(outs):
        b, w = layers[2 * i + 1], layers[2 * i]
        if turned and turned[i]:
            torch.baddbmm(b.mT, w.mT, x.mT, out=out.mT)
        else:
            torch.baddbmm(b, x, w, out=out)
        if relu[i]:
            out.relu_()
        x = out
    return x


def backward_into(
    layers: Layers,
    x: torch.Tensor,
    outs: Layers,
    relu: list[bool],
    d_last: torch.Tensor,
    grads: Layers,
    d_outs: Layers,
    turned: list[bool] | None = None,
) -> None:
    """The backward pass of :func:`forward_into`, as autograd computes it, into buffers.

    ``d_last``: the loss's gradient at the last layer's output (before any ReLU there).
    Writes each parameter's gradient into ``grads`` and uses ``d_outs`` (one per hidden
    layer, laid out as ``outs[i]``: :func:`layer_buffers`) as scratch; the gradient at
    ``x`` is not computed. A turned layer's weight gradient is autograd's product for
    (Wᵀxᵀ)ᵀ (a BLAS picks its kernel by layout), copied into ``grads`` laid out as the
    weight. Its input gradient is the plain product, which gives autograd's bits for it
    here (``tests/test_learner.py`` checks, bit for bit); the turned order's result,
    transposed, would cost a ReLU backward across layouts (229 µs instead of 25).
    """
    d_out = d_last
    for i in reversed(range(len(outs))):
        inputs = x if i == 0 else outs[i - 1]
        if turned and turned[i]:
            # Autograd's product for (Wᵀxᵀ)ᵀ lands as (K, out, in); the gradient buffer
            # stays laid out as W, because the fused Adam walks raw storage and would
            # pair a transposed gradient's elements with the wrong weights.
            grads[2 * i].copy_(torch.bmm(d_out.mT, inputs).mT)
            torch.sum(d_out.mT, 2, keepdim=True, out=grads[2 * i + 1].mT)
        else:
            torch.bmm(inputs.transpose(1, 2), d_out, out=grads[2 * i])
            torch.sum(d_out, 1, keepdim=True, out=grads[2 * i + 1])
        if i == 0:
            break
        d_in = d_outs[i - 1]
        torch.bmm(d_out, layers[2 * i].transpose(1, 2), out=d_in)
        if relu[i - 1]:
            # ReLU's backward passes the gradient where its output was positive: the op
            # autograd calls (masked_fill_ does the same 30 times slower).
            _threshold_backward(d_in, outs[i - 1], 0.0, grad_input=d_in)
        d_out = d_in


def numpy_views(layers: Layers) -> list[np.ndarray]:
    """NumPy arrays sharing memory with the layers: they see every in-place update."""
    return [t.detach().numpy() for t in layers]


def detached(layers: Layers) -> Layers:
    """A frozen copy."""
    return [t.detach().clone() for t in layers]


@torch.no_grad()
def soft_update(target: Layers, online: Layers, tau: float) -> None:
    """target ← (1 − τ)·target + τ·online, all layers in one call."""
    torch._foreach_lerp_(target, [t.detach() for t in online], tau)


@torch.no_grad()
def copy_agents(dst: Layers, src: Layers, agents: torch.Tensor) -> None:
    """dst[k] ← src[k] for the agents where the bool mask ``agents`` (K,) is True."""
    for d, s in zip(dst, src, strict=True):
        d[agents] = s.detach()[agents]


class StackedAdam:
    """Adam, exactly as torch.optim.Adam (no weight decay), over stacked layers.

    It calls the fused kernel that torch.optim.Adam(fused=True) uses, without the
    optimiser's per-call Python bookkeeping, which costs more than the kernel itself for
    networks this small. Agents outside the ``active`` mask keep their parameters;
    that is how an agent that finished its budget (or stopped early) stops learning
    while the others go on in the same batch. All agents still learning have taken
    the same number of steps, so one step count is right for each of them.
    """

    def __init__(
        self,
        layers: Layers,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.layers = layers
        self.lr = lr
        self.betas = betas
        self.eps = eps
        self.exp_avg = [torch.zeros_like(t) for t in layers]
        self.exp_avg_sq = [torch.zeros_like(t) for t in layers]
        self.step_count = torch.zeros(())  # float32 scalar, as torch.optim keeps it

    def step(self, loss: torch.Tensor, active: torch.Tensor | None = None) -> None:
        """Backpropagate ``loss`` and update; ``active``: bool (K,), None means all."""
        self.apply(list(torch.autograd.grad(loss, self.layers)), active)

    def apply(self, grads: Layers, active: torch.Tensor | None = None) -> None:
        """Update with given gradients (one per layer); ``active`` as in :meth:`step`."""
        kept = None
        if active is not None:
            frozen = ~active
            kept = [t.detach()[frozen].clone() for t in self.layers]
        # The fused kernel walks raw storage: a gradient laid out otherwise than its
        # parameter (autograd's of a transposed view) would update the wrong elements.
        grads = [
            g if g.stride() == t.stride() else g.contiguous()
            for g, t in zip(grads, self.layers, strict=True)
        ]
        with torch.no_grad():
            self.step_count += 1
            torch._fused_adam_(
                [t.detach() for t in self.layers],
                grads,
                self.exp_avg,
                self.exp_avg_sq,
                [],
                [self.step_count] * len(self.layers),
                lr=self.lr,
                beta1=self.betas[0],
                beta2=self.betas[1],
                weight_decay=0.0,
                eps=self.eps,
                amsgrad=False,
                maximize=False,
            )
            if kept is not None:
                for t, keep in zip(self.layers, kept, strict=True):
                    t[frozen] = keep

    def state_dict(self) -> dict[str, object]:
        return {
            "exp_avg": [t.clone() for t in self.exp_avg],
            "exp_avg_sq": [t.clone() for t in self.exp_avg_sq],
            "step": self.step_count.clone(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        with torch.no_grad():
            for dst, src in zip(self.exp_avg, state["exp_avg"], strict=True):  # type: ignore[call-overload]
                dst.copy_(src)
            for dst, src in zip(self.exp_avg_sq, state["exp_avg_sq"], strict=True):  # type: ignore[call-overload]
                dst.copy_(src)
            self.step_count.copy_(state["step"])  # type: ignore[arg-type]
