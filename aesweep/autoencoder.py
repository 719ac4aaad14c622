"""The denoising-contractive autoencoder: dataset, loss, and K encoders pretrained at once.

Loss per sample (DESIGN.md): ``||x - D(E(x̃))||² + λ·||∂E(x)/∂x||²_F`` — the *clean*
state x reconstructed from its *noisy* copy x̃, plus the squared Frobenius norm of the
encoder's Jacobian at the clean x. Both terms are summed over dimensions and averaged
over the batch.

Bounds for the uniformly sampled states (``ae.bounds``):

- ``env``: the environment's observation-space bounds (LunarLander-v3: x, y ±2.5,
  velocities ±10, angle ±2π, angular velocity ±10); leg flags are fair coin flips.
- ``paper``: the paper's Table 1 — speeds ±5, angle ±3.14, angular velocity ±5 — except
  x, y, which the table gives as ±90. LunarLander's x and y are normalised to about
  ±1 (the observation space says ±2.5), so ±90 reads as a typo; we use ±2.5.
- ``rollouts``: states visited by a uniformly random policy, without observation noise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from aesweep import failpoints
from aesweep.config import JACOBIAN_CHUNK, AEConfig
from aesweep.nets import (
    Layers,
    StackedAdam,
    StackedMLP,
    backward_into,
    copy_agents,
    detached,
    flush_denormals,
    forward_into,
)
from aesweep.registry import LUNAR_IDS, env_facts
from aesweep.seeding import BlockStream, stream, torch_generator

_LUNAR_FLAG_DIMS = (6, 7)
_PAPER_LOW = np.array([-2.5, -2.5, -5.0, -5.0, -3.14, -5.0, 0.0, 0.0])
_PAPER_HIGH = -_PAPER_LOW + np.array([0, 0, 0, 0, 0, 0, 1.0, 1.0])


def sample_states(bounds: str, n: int, env_id: str, rng: np.random.Generator) -> np.ndarray:
    """n states, shape (n, obs_dim), float32, sampled as ``bounds`` says (module docstring)."""
    # The config refused 'paper' off LunarLander and 'env' on unbounded observations.
    is_lunar = env_id in LUNAR_IDS
    if bounds == "rollouts":
        return _rollout_states(env_id, n, rng)
    if bounds == "paper":
        low, high = _PAPER_LOW, _PAPER_HIGH
    else:
        facts = env_facts(env_id)
        low, high = np.array(facts.obs_low), np.array(facts.obs_high)
    states = rng.uniform(low, high, size=(n, len(low)))
    if is_lunar:
        flags = list(_LUNAR_FLAG_DIMS)
        states[:, flags] = rng.integers(0, 2, size=(n, len(flags)))
    return states.astype(np.float32)


def _rollout_states(env_id: str, n: int, rng: np.random.Generator) -> np.ndarray:
    env = gym.make(env_id, disable_env_checker=True)
    env.action_space.seed(int(rng.integers(2**31 - 1)))
    obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
    states: list[np.ndarray] = []
    while len(states) < n:
        states.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.asarray(states, dtype=np.float32)


@dataclass(frozen=True)
class AEDataset:
    """Clean and noisy states for K agents: tensors of shape (K, N, obs_dim)."""

    train_clean: torch.Tensor
    train_noisy: torch.Tensor
    val_clean: torch.Tensor
    val_noisy: torch.Tensor


def make_dataset(config: AEConfig, env_id: str, seeds: list[int]) -> AEDataset:
    """Each agent's dataset from its own ``ae_data`` stream; no training-env interaction."""
    parts: list[list[np.ndarray]] = [[], [], [], []]
    for seed in seeds:
        rng = stream(seed, "ae_data")
        for i, size in ((0, config.dataset_size), (2, config.validation_size)):
            clean = sample_states(config.bounds, size, env_id, rng)
            noisy = clean + rng.normal(0.0, config.noise_std, clean.shape).astype(np.float32)
            parts[i].append(clean)
            parts[i + 1].append(noisy)
    tensors = [torch.from_numpy(np.stack(p)) for p in parts]
    return AEDataset(*tensors)


@dataclass(frozen=True)
class Autoencoder:
    """The architecture of K stacked autoencoders; parameters live in a (K, P) tensor."""

    obs_dim: int
    hidden_dim: int
    latent_dim: int

    @property
    def encoder(self) -> StackedMLP:
        return StackedMLP((self.obs_dim, self.hidden_dim, self.hidden_dim, self.latent_dim))

    @property
    def decoder(self) -> StackedMLP:
        return StackedMLP((self.latent_dim, self.hidden_dim, self.hidden_dim, self.obs_dim))

    def loss(
        self, layers: Layers, clean: torch.Tensor, noisy: torch.Tensor, lam: float
    ) -> torch.Tensor:
        """Per-agent loss (K,) on a batch: reconstruction of clean from noisy + λ·‖J‖²_F.

        ``layers``: encoder layers followed by decoder layers.
        """
        if lam == 0.0:
            return self.reconstruction(layers, clean, noisy)
        recon, contractive = self.loss_terms(layers, clean, noisy)
        return recon + lam * contractive

    def reconstruction(
        self, layers: Layers, clean: torch.Tensor, noisy: torch.Tensor
    ) -> torch.Tensor:
        """Per-agent mean ‖decode(encode(noisy)) − clean‖², shape (K,)."""
        n = len(self.encoder.sizes) * 2 - 2
        enc, dec = layers[:n], layers[n:]
        recon = StackedMLP.forward(dec, StackedMLP.forward(enc, noisy))
        return (recon - clean).pow(2).sum(-1).mean(-1)

    def loss_terms(
        self, layers: Layers, clean: torch.Tensor, noisy: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The two terms apart, (K,) each: reconstruction error and mean ‖J‖²_F (unweighted).

        The Jacobian chain is (K, samples × min(in, latent), hidden): over a large
        validation set it is built JACOBIAN_CHUNK samples at a time.
        """
        enc = layers[: len(self.encoder.sizes) * 2 - 2]
        per_sample = []
        for start in range(0, clean.shape[1], JACOBIAN_CHUNK):
            part = clean[:, start : start + JACOBIAN_CHUNK]
            with torch.no_grad():  # the masks carry no gradient
                _, masks = StackedMLP.forward_with_masks(enc, part)
            per_sample.append(jacobian_sq_norm(enc, masks))
        contractive = (per_sample[0] if len(per_sample) == 1 else torch.cat(per_sample, 1)).mean(-1)
        return self.reconstruction(layers, clean, noisy), contractive


def jacobian_sq_norm(layers: Layers, masks: Layers) -> torch.Tensor:
    """Exact ``||∂f(x)/∂x||²_F`` per sample, shape (K, B), for a ReLU MLP f.

    With z = relu(relu(x W1 + b1) W2 + b2) W3 + b3, the Jacobian at x is
    ``W1 · diag(m1) · W2 · diag(m2) · W3`` (m: the ReLU masks at x). We multiply the chain
    from the narrow end, as batched matmuls over all B samples at once. (``grad(z, x,
    ones)`` would give ‖1ᵀJ‖², the norm of the column sum, which is not this.)

    ``masks``: the hidden layers' ReLU masks at x, (K, B, H) each, from
    ``StackedMLP.forward_with_masks``.
    """
    weights = layers[0::2]  # (K, in, out) each
    k, b = masks[0].shape[0], masks[0].shape[1]
    if weights[0].shape[1] > weights[-1].shape[2]:
        # Transpose the chain so it starts at the narrow output end: Jᵀ = W3ᵀ D2 W2ᵀ D1 W1ᵀ.
        weights = [w.transpose(1, 2) for w in reversed(weights)]
        masks = list(reversed(masks))
    width = weights[0].shape[2]
    chain = weights[0].unsqueeze(1) * masks[0].unsqueeze(2)  # (K, B, n0, H1)
    n0 = chain.shape[2]
    chain = chain.reshape(k, b * n0, width)
    for w, mask in zip(weights[1:-1], masks[1:], strict=True):
        chain = torch.bmm(chain, w).view(k, b, n0, -1) * mask.unsqueeze(2)
        chain = chain.reshape(k, b * n0, -1)
    jac = torch.bmm(chain, weights[-1])  # (K, B * n0, n_last)
    return jac.view(k, b, -1).pow(2).sum(-1)


class LossAndGrad:
    """The pretraining loss (K,) and its gradient, written out by hand, into buffers made once.

    The same arithmetic as ``Autoencoder.loss`` under autograd, op for op (so the same
    numbers; ``tests/test_autoencoder.py`` checks), without autograd's graph and its
    per-op allocations, which cost more than the matmuls at these sizes. The contractive
    term's backward runs the Jacobian chain of :func:`jacobian_sq_norm` in reverse: each
    ``chain @ W`` gives ``chainᵀ·d`` to W and ``d·Wᵀ`` to the chain, each mask multiplies
    ``d`` again, and the first factor ``W ⊙ mask`` sums ``d ⊙ mask`` over the batch.
    """

    def __init__(
        self,
        model: Autoencoder,
        layers: Layers,
        batch_size: int,
        lam: float,
        jacobian: bool = False,
    ) -> None:
        """``jacobian``: make the Jacobian's buffers even when λ = 0 (for :meth:`terms`)."""
        k, b = layers[0].shape[0], batch_size
        self.model, self.layers, self.k, self.b, self.lam = model, layers, k, b, lam
        self.n_enc = len(model.encoder.sizes) - 1  # encoder layers
        widths = [w.shape[2] for w in layers[0::2]]
        n_dec = len(widths) - self.n_enc
        self.relu = [True] * (self.n_enc - 1) + [False] + [True] * (n_dec - 1) + [False]
        self.outs = [torch.empty(k, b, w) for w in widths]
        self.d_outs = [torch.empty(k, b, w) for w in widths]
        self.grads = [torch.empty_like(t) for t in layers]
        obs = widths[-1]
        self.diff, self.sq = torch.empty(k, b, obs), torch.empty(k, b, obs)
        self.row_err, self.recon = torch.empty(k, b), torch.empty(k)
        self.d_recon_scale = torch.full((k, 1, 1), 1.0) / b  # autograd's mean backward
        self.loss = torch.empty(k)
        if lam == 0.0 and not jacobian:
            return
        # The encoder's hidden layers at the clean input: pre-activations and masks.
        hidden = widths[: self.n_enc - 1]
        self.pre = [torch.empty(k, b, h) for h in hidden]
        self.masks = [torch.empty(k, b, h) for h in hidden]
        self.hidden = [torch.empty(k, b, h) for h in hidden]
        # The chain runs from the encoder's narrow end, as in jacobian_sq_norm.
        enc_in, latent = model.obs_dim, model.latent_dim
        self.transposed = enc_in > latent
        self.n0 = min(enc_in, latent)
        chain_widths = list(reversed(hidden)) if self.transposed else hidden
        self.chain = [torch.empty(k, b * self.n0, w) for w in chain_widths]
        self.d_chain = [torch.empty(k, b * self.n0, w) for w in chain_widths]
        last = enc_in if self.transposed else latent
        self.jac, self.d_jac = torch.empty(k, b * self.n0, last), torch.empty(k, b * self.n0, last)
        self.jac_sq = torch.empty(k, b * self.n0, last)
        self.per_sample, self.contractive = torch.empty(k, b), torch.empty(k)
        self.d_jac_scale = torch.full((k, 1, 1), lam) / b  # λ, then the mean's 1/B
        weights = layers[0 : 2 * self.n_enc : 2]
        # Gradients of the chain's factors (W, or Wᵀ when the chain is transposed).
        self.factor_grads = [
            torch.empty(k, w.shape[2], w.shape[1]) if self.transposed else torch.empty_like(w)
            for w in (reversed(weights) if self.transposed else weights)
        ]

    @torch.no_grad()
    def __call__(self, clean: torch.Tensor, noisy: torch.Tensor) -> tuple[torch.Tensor, Layers]:
        """Loss (K,) and gradients (one per layer) on a batch; both buffers are reused."""
        # Reconstruction: mean over the batch of ‖decode(encode(noisy)) − clean‖².
        recon = forward_into(self.layers, noisy, self.outs, self.relu)
        torch.sub(recon, clean, out=self.diff)
        torch.pow(self.diff, 2, out=self.sq)
        torch.sum(self.sq, -1, out=self.row_err)
        torch.mean(self.row_err, -1, out=self.recon)
        d_last = self.d_outs[-1]
        torch.mul(self.diff, 2.0, out=d_last).mul_(self.d_recon_scale)
        backward_into(self.layers, noisy, self.outs, self.relu, d_last, self.grads, self.d_outs)
        if self.lam == 0.0:
            self.loss.copy_(self.recon)
            return self.loss, self.grads
        self._contractive(clean)
        torch.mul(self.contractive, self.lam, out=self.loss).add_(self.recon)
        return self.loss, self.grads

    @torch.no_grad()
    def terms(self, clean: torch.Tensor, noisy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per sample, no gradient: ‖decode(encode(noisy)) − clean‖² and ‖J‖²_F at clean.

        Both (K, B), in reused buffers; the same values as ``Autoencoder.loss_terms``
        computes before its means (what the validation loss is made of).
        """
        recon = forward_into(self.layers, noisy, self.outs, self.relu)
        torch.sub(recon, clean, out=self.diff)
        torch.pow(self.diff, 2, out=self.sq)
        torch.sum(self.sq, -1, out=self.row_err)
        self._jacobian(clean)
        return self.row_err, self.per_sample

    def _jacobian(self, clean: torch.Tensor) -> list[torch.Tensor]:
        """‖J‖²_F per sample at the clean inputs into ``self.per_sample``; the factors used."""
        k, b, n0 = self.k, self.b, self.n0
        weights = self.layers[0 : 2 * self.n_enc : 2]
        x = clean
        for i in range(self.n_enc - 1):  # masks carry no gradient
            torch.baddbmm(self.layers[2 * i + 1], x, weights[i], out=self.pre[i])
            torch.gt(self.pre[i], 0.0, out=self.masks[i])  # 1.0 / 0.0, as (x > 0).to(float)
            x = torch.mul(self.pre[i], self.masks[i], out=self.hidden[i])
        factors = [w.transpose(1, 2) for w in reversed(weights)] if self.transposed else weights
        masks = list(reversed(self.masks)) if self.transposed else self.masks

        # Forward: chain₀ = F₀ ⊙ mask₀ per sample, chainⱼ = (chainⱼ₋₁ · Fⱼ) ⊙ maskⱼ,
        # J = chain · F_last.
        c = self.chain[0].view(k, b, n0, -1)
        torch.mul(factors[0].unsqueeze(1), masks[0].unsqueeze(2), out=c)
        for j in range(1, len(factors) - 1):
            torch.bmm(self.chain[j - 1], factors[j], out=self.chain[j])
            self.chain[j].view(k, b, n0, -1).mul_(masks[j].unsqueeze(2))
        torch.bmm(self.chain[-1], factors[-1], out=self.jac)
        torch.pow(self.jac, 2, out=self.jac_sq)
        torch.sum(self.jac_sq.view(k, b, -1), -1, out=self.per_sample)
        return factors

    def _contractive(self, clean: torch.Tensor) -> None:
        """Mean ‖J‖²_F at the clean inputs into ``self.contractive``; its gradient added."""
        k, b, n0 = self.k, self.b, self.n0
        factors = self._jacobian(clean)
        masks = list(reversed(self.masks)) if self.transposed else self.masks
        torch.mean(self.per_sample, -1, out=self.contractive)

        # Backward, factor by factor from the far end.
        torch.mul(self.jac, 2.0, out=self.d_jac)
        self.d_jac.view(k, b, -1).mul_(self.d_jac_scale)
        last = len(factors) - 1
        torch.bmm(self.chain[-1].transpose(1, 2), self.d_jac, out=self.factor_grads[last])
        d = self.d_chain[-1]
        torch.bmm(self.d_jac, factors[last].transpose(1, 2), out=d)
        for j in range(last - 1, 0, -1):
            d.view(k, b, n0, -1).mul_(masks[j].unsqueeze(2))
            torch.bmm(self.chain[j - 1].transpose(1, 2), d, out=self.factor_grads[j])
            torch.bmm(d, factors[j].transpose(1, 2), out=self.d_chain[j - 1])
            d = self.d_chain[j - 1]
        d4 = d.view(k, b, n0, -1).mul_(masks[0].unsqueeze(2))
        torch.sum(d4, 1, out=self.factor_grads[0])
        grads = reversed(self.factor_grads) if self.transposed else self.factor_grads
        for i, g in enumerate(grads):
            self.grads[2 * i].add_(g.transpose(1, 2) if self.transposed else g)


class ValidationLoss:
    """The validation loss's two terms, (K,) each, as ``Autoencoder.loss_terms`` gives them.

    JACOBIAN_CHUNK samples at a time, into buffers made once: per-call buffers of this
    size are fresh memory each time, and their page faults made a validation pass twice
    as slow. The per-sample values are the same, and so are the means over them.
    """

    def __init__(
        self, model: Autoencoder, layers: Layers, clean: torch.Tensor, noisy: torch.Tensor
    ) -> None:
        k, n = clean.shape[0], clean.shape[1]
        by_size: dict[int, LossAndGrad] = {}
        self.parts = []
        for start in range(0, n, JACOBIAN_CHUNK):
            stop = min(start + JACOBIAN_CHUNK, n)
            if stop - start not in by_size:
                by_size[stop - start] = LossAndGrad(model, layers, stop - start, 0.0, True)
            chunk = (clean[:, start:stop].contiguous(), noisy[:, start:stop].contiguous())
            self.parts.append((start, stop, by_size[stop - start], *chunk))
        self.reconstruction, self.jacobian = torch.empty(k, n), torch.empty(k, n)

    def __call__(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(reconstruction error, mean ‖J‖²_F), each (K,), at the layers' current weights."""
        for start, stop, part, clean, noisy in self.parts:
            reconstruction, jacobian = part.terms(clean, noisy)
            self.reconstruction[:, start:stop] = reconstruction
            self.jacobian[:, start:stop] = jacobian
        return self.reconstruction.mean(-1), self.jacobian.mean(-1)


@dataclass(frozen=True)
class PretrainResult:
    """K pretrained encoders (best validation weights) and their loss curves."""

    model: Autoencoder
    layers: Layers  # best weights, encoder layers then decoder layers, (K, ...) each
    eval_steps: list[list[int]]  # per agent: the steps at which losses were recorded
    train_loss: list[list[float]]  # per agent: mean training loss since the previous record
    # (at step 0: the loss of the first batch, before any update)
    val_loss: list[list[float]]  # per agent: validation loss at each record (step 0 = untrained)
    # The validation loss's two terms at each record, apart: the reconstruction error and
    # the mean ‖J‖²_F before λ weights it (val_loss = reconstruction + λ·contractive).
    val_reconstruction: list[list[float]]
    val_contractive: list[list[float]]
    best_step: list[int]
    steps: list[int]  # per agent: steps trained before early stopping
    wall_s: float

    @property
    def encoder(self) -> Layers:
        """The encoder part of the best weights."""
        return self.layers[: len(self.model.encoder.sizes) * 2 - 2]


def pretrain(config: AEConfig, env_id: str, obs_dim: int, seeds: list[int]) -> PretrainResult:
    """Train one autoencoder per seed, all K at once, with per-agent early stopping."""
    start = time.perf_counter()
    data = make_dataset(config, env_id, seeds)
    model = Autoencoder(obs_dim, config.hidden_dim, config.latent_dim)
    k = len(seeds)
    gens = [torch_generator(s, "ae_init") for s in seeds]
    layers = model.encoder.init(gens) + model.decoder.init(gens)
    adam = StackedAdam(layers, config.lr)
    batches = BlockStream([stream(s, "ae_batches") for s in seeds], config.batch_size, 256)
    n_train = data.train_clean.shape[1]
    # A batch is gathered from the flattened (K·N, obs) sets: agent k's rows start at k·N.
    offsets = torch.arange(k).unsqueeze(1) * n_train
    flat_clean = data.train_clean.reshape(k * n_train, obs_dim)
    flat_noisy = data.train_noisy.reshape(k * n_train, obs_dim)
    batch_clean = torch.empty(k, config.batch_size, obs_dim)
    batch_noisy = torch.empty(k, config.batch_size, obs_dim)
    lam = config.contractive_lambda

    val_terms = ValidationLoss(model, layers, data.val_clean, data.val_noisy)
    recon, contractive = val_terms()
    best_val = recon + lam * contractive if lam else recon
    best_layers = detached(layers)
    best_step = torch.zeros(k, dtype=torch.long)
    active = torch.ones(k, dtype=torch.bool)
    eval_steps: list[list[int]] = [[0] for _ in seeds]
    train_curve: list[list[float]] = [[] for _ in seeds]  # step 0: the first batch's loss
    val_curve = [[float(v)] for v in best_val]
    recon_curve = [[float(v)] for v in recon]
    contractive_curve = [[float(v)] for v in contractive]
    steps = [0] * k
    running = torch.zeros(k)
    loss_and_grad = LossAndGrad(model, layers, config.batch_size, lam)
    halfway = max(1, config.max_steps // 2)
    with flush_denormals():
        for step in range(1, config.max_steps + 1):
            idx = torch.from_numpy((batches.next() * n_train).astype(np.int64)).add_(offsets)
            torch.index_select(flat_clean, 0, idx.view(-1), out=batch_clean.view(-1, obs_dim))
            torch.index_select(flat_noisy, 0, idx.view(-1), out=batch_noisy.view(-1, obs_dim))
            loss, grads = loss_and_grad(batch_clean, batch_noisy)
            adam.apply(grads, None if bool(active.all()) else active)
            running += loss
            if step == halfway:
                failpoints.hit("autoencoder", step=step)
            if step == 1:
                for i, value in enumerate(loss.tolist()):
                    train_curve[i].append(value)
            if step % config.eval_every != 0 and step != config.max_steps:
                continue
            since = step - max(e[-1] for e in eval_steps)
            recon, contractive = val_terms()
            current = recon + lam * contractive if lam else recon
            improved = (current < best_val) & active
            best_val = torch.where(improved, current, best_val)
            copy_agents(best_layers, layers, improved)
            best_step[improved] = step
            for i in torch.nonzero(active).flatten().tolist():
                eval_steps[i].append(step)
                train_curve[i].append(float(running[i]) / since)
                val_curve[i].append(float(current[i]))
                recon_curve[i].append(float(recon[i]))
                contractive_curve[i].append(float(contractive[i]))
                steps[i] = step
            running.zero_()
            active &= (step - best_step) < config.patience
            if not active.any():
                break
    return PretrainResult(
        model=model,
        layers=best_layers,
        eval_steps=eval_steps,
        train_loss=train_curve,
        val_loss=val_curve,
        val_reconstruction=recon_curve,
        val_contractive=contractive_curve,
        best_step=best_step.tolist(),
        steps=steps,
        wall_s=time.perf_counter() - start,
    )
