from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch

from aesweep.nets import StackedAdam, StackedMLP, flush_denormals, numpy_views, soft_update

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def gens(k: int) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(100 + i) for i in range(k)]


def test_forward_matches_per_agent_linear_layers() -> None:
    mlp = StackedMLP((5, 7, 3))
    layers = mlp.init(gens(3))
    x = torch.randn(3, 4, 5)
    out = mlp.forward(layers, x)
    for k in range(3):
        lin1 = torch.nn.Linear(5, 7)
        lin2 = torch.nn.Linear(7, 3)
        with torch.no_grad():
            lin1.weight.copy_(layers[0][k].T)
            lin1.bias.copy_(layers[1][k, 0])
            lin2.weight.copy_(layers[2][k].T)
            lin2.bias.copy_(layers[3][k, 0])
        ref = lin2(torch.relu(lin1(x[k])))
        torch.testing.assert_close(out[k], ref)


def test_numpy_row_forward_matches_forward_and_follows_updates() -> None:
    mlp = StackedMLP((6, 9, 9, 4))
    layers = mlp.init(gens(3), requires_grad=True)
    rows = numpy_views(layers)
    x = torch.randn(3, 6)
    out = mlp.forward(layers, x.unsqueeze(1)).squeeze(1).detach().numpy()
    np.testing.assert_allclose(StackedMLP.forward_rows(rows, x.numpy()), out, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        layers[-1].add_(1.0)  # in place, as the optimiser updates
    np.testing.assert_allclose(StackedMLP.forward_rows(rows, x.numpy()), out + 1.0, rtol=1e-5)


def test_init_is_per_agent_and_reproducible() -> None:
    mlp = StackedMLP((8, 64, 4))
    a, b = mlp.init(gens(2)), mlp.init(gens(2))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not torch.equal(a[0][0], a[0][1])
    bound = 1 / 8**0.5
    assert a[0].abs().max() <= bound and a[0].abs().max() > 0.9 * bound


def test_stacked_adam_equals_torch_adam_per_agent_with_mask() -> None:
    mlp = StackedMLP((3, 5, 2))
    layers = mlp.init(gens(3), requires_grad=True)
    refs = [[t[k].detach().clone().requires_grad_(True) for t in layers] for k in range(3)]
    ref_opts = [torch.optim.Adam(r, lr=0.01) for r in refs]
    adam = StackedAdam(layers, 0.01)
    x = torch.randn(3, 7, 3)
    for it in range(6):
        active = torch.tensor([True, it < 3, True])  # agent 1 stops after 3 steps
        loss = mlp.forward(layers, x).pow(2).mean((1, 2))
        adam.step((loss * active).sum(), active)
        for k in range(3):
            if active[k]:
                out = mlp.forward([t.unsqueeze(0) for t in refs[k]], x[k : k + 1]).pow(2).mean()
                ref_opts[k].zero_grad()
                out.backward()
                ref_opts[k].step()
    for k in range(3):
        for i in range(4):
            torch.testing.assert_close(layers[i][k], refs[k][i], atol=1e-6, rtol=1e-5)


def test_soft_update() -> None:
    target = [torch.zeros(2, 3)]
    online = [torch.ones(2, 3)]
    soft_update(target, online, 0.25)
    torch.testing.assert_close(target[0], torch.full((2, 3), 0.25))


def test_flushing_subnormals_changes_no_parameter_and_is_undone() -> None:
    """A weight whose gradient went to zero: Adam's first moment decays into subnormals.

    Flushed, those moments are zero; the parameters are the same bit for bit, because
    an update that small is below the weights' last bit.
    """

    def train(flush: bool) -> tuple[list[torch.Tensor], StackedAdam]:
        gen = torch.Generator().manual_seed(0)
        layers = [torch.randn(2, 4, 3, generator=gen), torch.randn(2, 1, 3, generator=gen)]
        adam = StackedAdam(layers, 1e-3)
        grads = [torch.randn(2, 4, 3, generator=gen), torch.randn(2, 1, 3, generator=gen)]
        dead = [torch.zeros_like(g) for g in grads]
        with flush_denormals() if flush else contextlib.nullcontext():
            adam.apply(grads)
            for _ in range(900):  # 0.9**900 · |g| < 1.2e-38: the moments reach subnormals
                adam.apply(dead)
        return layers, adam

    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush subnormals (torch.set_flush_denormal)")
    plain, plain_adam = train(flush=False)
    flushed, flushed_adam = train(flush=True)
    tiny = torch.finfo(torch.float32).tiny
    moments = torch.cat([m.flatten() for m in plain_adam.exp_avg])
    assert ((moments != 0) & (moments.abs() < tiny)).any()  # the case is exercised
    assert all(bool((m == 0).all()) for m in flushed_adam.exp_avg)
    for a, b in zip(plain, flushed, strict=True):
        assert torch.equal(a, b)
    # Undone on leaving, also when the block raises: subnormals are back.
    assert float(torch.tensor(tiny) / 4) != 0.0
    with pytest.raises(RuntimeError), flush_denormals():
        assert float(torch.tensor(tiny) / 4) == 0.0
        raise RuntimeError
    assert float(torch.tensor(tiny) / 4) != 0.0


def test_stacked_adam_reads_a_gradient_laid_out_otherwise_by_its_values() -> None:
    """The fused kernel walks raw storage: a transposed gradient (autograd's, of a
    transposed view of the weight) must update each weight by its own gradient."""
    gen = torch.Generator().manual_seed(0)
    grad = torch.randn(3, 4, 64, generator=gen).mT  # (3, 64, 4), laid out (3, 4, 64)
    a, b = torch.zeros(3, 64, 4), torch.zeros(3, 64, 4)
    StackedAdam([a], 1e-2).apply([grad])
    StackedAdam([b], 1e-2).apply([grad.contiguous()])
    assert torch.equal(a, b)
    torch.testing.assert_close(a, -1e-2 * torch.sign(grad), atol=1e-6, rtol=0)
