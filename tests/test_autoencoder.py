from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch.func import jacrev

from aesweep.autoencoder import (
    Autoencoder,
    LossAndGrad,
    ValidationLoss,
    jacobian_sq_norm,
    make_dataset,
    pretrain,
    sample_states,
)
from aesweep.config import AEConfig
from aesweep.nets import StackedMLP

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


@pytest.mark.parametrize("sizes", [(8, 64, 64, 2), (8, 64, 64, 4), (8, 64, 64, 12), (8, 16, 3)])
def test_contractive_penalty_is_the_exact_squared_frobenius_norm(sizes: tuple[int, ...]) -> None:
    mlp = StackedMLP(sizes)
    layers = mlp.init([torch.Generator().manual_seed(i) for i in range(3)])
    x = torch.randn(3, 6, sizes[0], generator=torch.Generator().manual_seed(9))
    ours = jacobian_sq_norm(layers, StackedMLP.forward_with_masks(layers, x)[1])
    for k in range(3):
        agent = [t[k : k + 1] for t in layers]
        for b in range(6):
            jac = jacrev(lambda v, a=agent: StackedMLP.forward(a, v.view(1, 1, -1)).view(-1))(
                x[k, b]
            )
            expected = jac.pow(2).sum()
            torch.testing.assert_close(ours[k, b], expected, rtol=1e-5, atol=1e-7)
            # The tempting shortcut grad(z, x, ones) gives ||1ᵀJ||², which differs.
            assert not torch.isclose(jac.sum(0).pow(2).sum(), expected, rtol=1e-3)


def test_bounds_kinds() -> None:
    rng = np.random.default_rng(0)
    env = sample_states("env", 5000, "LunarLander-v3", rng)
    assert env.shape == (5000, 8) and env.dtype == np.float32
    assert np.abs(env[:, 0]).max() <= 2.5 and np.abs(env[:, 0]).max() > 2.4
    assert set(np.unique(env[:, 6:])) == {0.0, 1.0}  # leg flags are coin flips
    assert 0.45 < env[:, 6].mean() < 0.55
    paper = sample_states("paper", 5000, "LunarLander-v3", rng)
    assert np.abs(paper[:, 2:4]).max() <= 5.0 and np.abs(paper[:, 4]).max() <= 3.14
    rollouts = sample_states("rollouts", 500, "LunarLander-v3", rng)
    assert rollouts.shape == (500, 8) and np.abs(rollouts[:, 0]).max() < 1.5


def test_dataset_noise_and_per_seed_streams() -> None:
    config = AEConfig(noise_std=0.05, dataset_size=4000, validation_size=100)
    data = make_dataset(config, "LunarLander-v3", [0, 1])
    noise = (data.train_noisy - data.train_clean).numpy()
    assert abs(noise.std() - 0.05) < 0.003
    assert not torch.equal(data.train_clean[0], data.train_clean[1])
    again = make_dataset(config, "LunarLander-v3", [1])
    assert torch.equal(again.train_clean[0], data.train_clean[1])


def test_pretraining_beats_an_untrained_autoencoder_and_keeps_best_weights() -> None:
    config = AEConfig(
        latent_dim=8, max_steps=1500, eval_every=50, dataset_size=4000, validation_size=500
    )
    result = pretrain(config, "LunarLander-v3", 8, [0, 1])
    for k in range(2):
        untrained, best = result.val_loss[k][0], min(result.val_loss[k])
        assert best < 0.05 * untrained
        assert result.val_loss[k][result.eval_steps[k].index(result.best_step[k])] == best
    # The returned weights are the best ones: recomputing the validation loss gives the best.
    data = make_dataset(config, "LunarLander-v3", [0, 1])
    with torch.no_grad():
        val = Autoencoder(8, 64, 8).loss(result.layers, data.val_clean, data.val_noisy, 1e-4)
    for k in range(2):
        assert float(val[k]) == pytest.approx(min(result.val_loss[k]), rel=1e-5)


def test_early_stopping_stops_each_agent() -> None:
    config = AEConfig(
        latent_dim=2,
        lr=3e-2,  # a large step makes the validation loss stall quickly
        patience=100,
        eval_every=10,
        max_steps=20_000,
        dataset_size=1000,
        validation_size=200,
    )
    result = pretrain(config, "LunarLander-v3", 8, [0, 1, 2])
    for k in range(3):
        assert result.steps[k] < config.max_steps
        assert result.steps[k] - result.best_step[k] >= config.patience
        assert result.steps[k] - result.best_step[k] < config.patience + config.eval_every


@pytest.mark.parametrize("lam", [0.0, 0.3])
def test_the_loss_terms_are_recorded_apart(lam: float) -> None:
    config = AEConfig(
        latent_dim=3,
        contractive_lambda=lam,
        max_steps=200,
        eval_every=50,
        dataset_size=1000,
        validation_size=200,
    )
    result = pretrain(config, "LunarLander-v3", 8, [0, 1])
    for k in range(2):
        recon = np.asarray(result.val_reconstruction[k])
        contractive = np.asarray(result.val_contractive[k])
        assert len(recon) == len(contractive) == len(result.eval_steps[k])
        # The total is the reconstruction plus λ times the unweighted ‖J‖²_F ...
        np.testing.assert_allclose(result.val_loss[k], recon + lam * contractive, rtol=1e-6)
        # ... which is measured even when λ = 0 gives it no weight, and moves with training.
        assert (contractive > 0).all() and contractive[0] != contractive[-1]
        assert recon[-1] < recon[0]
    # A strong λ contracts the encoder more than none does, on the same seeds and data.
    if lam:
        free = pretrain(replace(config, contractive_lambda=0.0), "LunarLander-v3", 8, [0, 1])
        for k in range(2):
            assert result.val_contractive[k][-1] < free.val_contractive[k][-1]


@pytest.mark.parametrize(
    ("latent", "hidden", "batch_size", "lam"),
    [(12, 64, 64, 1e-4), (3, 64, 64, 0.1), (8, 32, 50, 1e-2), (16, 64, 64, 0.0), (1, 16, 7, 1.0)],
)
def test_the_hand_written_gradient_is_autograds(
    latent: int, hidden: int, batch_size: int, lam: float
) -> None:
    """Loss and gradient equal autograd's on Autoencoder.loss, bit for bit.

    Latent 3 and 1 (< 8 inputs) take the transposed Jacobian chain, 8 and above the direct one.
    """
    model = Autoencoder(8, hidden, latent)
    gens = [torch.Generator().manual_seed(s) for s in range(3)]
    layers = model.encoder.init(gens) + model.decoder.init(gens)
    gen = torch.Generator().manual_seed(7)
    step = LossAndGrad(model, layers, batch_size, lam)
    for _ in range(3):  # buffers are reused: a second call must not see the first's values
        clean = torch.randn(3, batch_size, 8, generator=gen)
        noisy = clean + 0.1 * torch.randn(3, batch_size, 8, generator=gen)
        loss, grads = step(clean, noisy)
        leaves = [t.clone().requires_grad_(True) for t in layers]
        expected = model.loss(leaves, clean, noisy, lam)
        expected_grads = torch.autograd.grad(expected.sum(), leaves)
        assert torch.equal(loss, expected.detach())
        for ours, theirs in zip(grads, expected_grads, strict=True):
            torch.testing.assert_close(ours, theirs, rtol=0, atol=0)


def test_a_large_validation_set_gets_its_jacobian_in_chunks() -> None:
    from aesweep.config import JACOBIAN_CHUNK

    model = Autoencoder(8, 16, 3)
    layers = model.encoder.init([torch.Generator().manual_seed(s) for s in range(2)])
    layers += model.decoder.init([torch.Generator().manual_seed(s + 9) for s in range(2)])
    n = 2 * JACOBIAN_CHUNK + 37  # three chunks, the last one short
    clean = torch.randn(2, n, 8, generator=torch.Generator().manual_seed(3))
    recon, contractive = model.loss_terms(layers, clean, clean)
    enc = layers[:6]
    whole = jacobian_sq_norm(enc, StackedMLP.forward_with_masks(enc, clean)[1]).mean(-1)
    torch.testing.assert_close(contractive, whole, rtol=1e-6, atol=0)
    torch.testing.assert_close(recon, model.reconstruction(layers, clean, clean))


@pytest.mark.parametrize("latent", [3, 12])
def test_the_validation_loss_in_reused_buffers_is_loss_terms(latent: int) -> None:
    """ValidationLoss (chunks into buffers made once) gives loss_terms' values bit for bit,
    also after the weights change (the buffers see the layers, not a copy)."""
    from aesweep.config import JACOBIAN_CHUNK

    model = Autoencoder(8, 32, latent)
    layers = model.encoder.init([torch.Generator().manual_seed(s) for s in range(2)])
    layers += model.decoder.init([torch.Generator().manual_seed(s + 9) for s in range(2)])
    gen = torch.Generator().manual_seed(3)
    clean = torch.randn(2, 2 * JACOBIAN_CHUNK + 37, 8, generator=gen)  # the last chunk short
    noisy = clean + 0.1 * torch.randn(clean.shape, generator=gen)
    validation = ValidationLoss(model, layers, clean, noisy)
    for _ in range(2):
        ours = validation()
        with torch.no_grad():
            theirs = model.loss_terms(layers, clean, noisy)
        for a, b in zip(ours, theirs, strict=True):
            assert torch.equal(a, b)
        with torch.no_grad():
            for t in layers:
                t.mul_(1.1)
