"""The DQN learning step for K stacked Q-networks, written out by hand.

One step: gather a minibatch per agent from the replay, the target network's bootstrap
``y = r + γ(1 − terminated)·max_a Q_target(s', a)``, the online Q of the taken actions,
the per-agent mean squared TD error, its gradient, Adam, and the soft target update.

The forward and backward passes are spelt out instead of left to autograd, and every
intermediate lives in a buffer allocated once. For networks this small the arithmetic is
not the cost: autograd's graph, the per-op allocations (large enough to go to mmap, see
``dqn.bound_heap_growth``) and the dispatch are. Each backward formula is the one
autograd uses (the same ops in the same order), so the step is the autograd step bit
for bit; ``tests/test_learner.py`` checks that against autograd itself.
"""

from __future__ import annotations

import torch

from aesweep.nets import (
    Layers,
    StackedAdam,
    backward_into,
    flush_denormals,
    forward_into,
    layer_buffers,
    q_turned,
)


class QLearner:
    """Learning steps for K agents' online Q-networks ``online`` (a list [W1, b1, ...])."""

    def __init__(
        self,
        online: Layers,
        target: Layers,
        adam: StackedAdam,
        replay_flat: torch.Tensor,
        in_dim: int,
        batch_size: int,
        gamma: float,
        tau: float,
        turned: list[bool] | None = None,
    ) -> None:
        """``turned``: which layers run turned (:func:`aesweep.nets.q_turned`'s rule by
        default; the benchmarks pass all False to time the plain products beside it)."""
        self.online, self.target, self.adam = online, target, adam
        self.replay_flat = replay_flat  # (K · capacity, width): agent k's rows come k-th
        self.in_dim, self.gamma, self.tau = in_dim, gamma, tau
        k, b, width = online[0].shape[0], batch_size, replay_flat.shape[1]
        widths = [w.shape[2] for w in online[0::2]]
        self.k, self.b = k, b
        self.relu = [True] * (len(widths) - 1) + [False]

        self.batch = torch.empty(k * b, width)
        view = self.batch.view(k, b, width)
        # Views into the batch, in the replay row layout [s, a, r, terminated, s'].
        self.states = view[..., :in_dim]
        self.action_col = view[..., in_dim : in_dim + 1]
        self.rewards = view[..., in_dim + 1]
        self.terminated = view[..., in_dim + 2]
        self.next_states = view[..., in_dim + 3 :]

        self.actions = torch.empty(k, b, 1, dtype=torch.long)
        # The narrow output layer as (Wᵀxᵀ)ᵀ: MKL's fast path (aesweep.nets.TURN_BELOW).
        self.turned = q_turned(online) if turned is None else turned
        self.target_acts = layer_buffers(k, b, widths, self.turned)
        self.acts = layer_buffers(k, b, widths, self.turned)  # online, after each ReLU
        self.q_next = torch.empty(k, b)
        self.y = torch.empty(k, b)
        self.q = torch.empty(k, b, 1)
        self.diff = torch.empty(k, b)
        self.sq = torch.empty(k, b)
        self.td = torch.empty(k)
        self.d_diff = torch.empty(k, b)
        self.d_scale = torch.empty(k, 1)
        self.d_acts = layer_buffers(k, b, widths, self.turned)  # laid out as self.acts,
        self.d_acts[-1] = torch.empty(k, b, widths[-1])  # but d_q as gather's backward
        self.grads = [torch.empty_like(t) for t in online]

    def step(self, rows: torch.Tensor, active: torch.Tensor | None = None) -> torch.Tensor:
        """Learn from replay rows ``rows`` (K, B) of ``replay_flat``; return the TD loss (K,).

        ``active``: bool (K,); agents outside it get no gradient and keep their
        parameters (None: all agents learn). The returned buffer is reused next step.
        Subnormals are flushed inside (Adam's moments of dead units: a step took 1.72 ms
        instead of 1.35 at K = 16), and only inside: the env runs between steps.
        """
        with flush_denormals():
            return self._step(rows, active)

    @torch.no_grad()
    def _step(self, rows: torch.Tensor, active: torch.Tensor | None) -> torch.Tensor:
        torch.index_select(self.replay_flat, 0, rows.view(-1), out=self.batch)
        self.actions.copy_(self.action_col)  # float → long truncates, as .long() does

        # The bootstrap target, from the target network.
        x = forward_into(self.target, self.next_states, self.target_acts, self.relu, self.turned)
        torch.amax(x, -1, out=self.q_next)
        # Bootstrap unless the episode *terminated*; a time-limit truncation bootstraps.
        self.y.copy_(self.terminated).neg_().add_(1.0)  # 1 − t, exactly
        self.y.mul_(self.gamma).mul_(self.q_next).add_(self.rewards)

        # Online forward, keeping each layer's output for the backward pass.
        q_all = forward_into(self.online, self.states, self.acts, self.relu, self.turned)
        torch.gather(q_all, -1, self.actions, out=self.q)
        torch.sub(self.q.squeeze(-1), self.y, out=self.diff)
        torch.pow(self.diff, 2, out=self.sq)
        torch.mean(self.sq, -1, out=self.td)

        # Backward of loss = Σ_k active_k · td_k, as autograd computes it.
        # mean: ∂/∂sq = active_k / B; pow: · 2·diff; gather: scattered to the actions.
        if active is None:
            self.d_scale.fill_(1.0 / self.b)
        else:
            torch.div(active.to(self.d_scale.dtype).unsqueeze(-1), self.b, out=self.d_scale)
        torch.mul(self.diff, 2.0, out=self.d_diff).mul_(self.d_scale)
        d_q = self.d_acts[-1]
        d_q.zero_().scatter_(-1, self.actions, self.d_diff.unsqueeze(-1))
        backward_into(
            self.online,
            self.states,
            self.acts,
            self.relu,
            d_q,
            self.grads,
            self.d_acts,
            self.turned,
        )

        self.adam.apply(self.grads, active)
        torch._foreach_lerp_(self.target, self.online, self.tau)
        return self.td
