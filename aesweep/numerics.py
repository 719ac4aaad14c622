"""What this host's kernels compute: the pipeline's own kernels run on fixed inputs, hashed.

Results are pooled (a race's rounds, a cached baseline, a resumed run) only when they were
computed alike. The name of the instruction set torch dispatches for
(``ATEN_CPU_CAPABILITY``) does not say that: whole runs on an AVX-512 host, natively and
under ``avx2``, gave an AVX2 host's numbers bit for bit, while ``default`` gives others;
and the act step's matmuls are NumPy's (its own BLAS, dispatched by the CPU it finds),
which no torch setting names. So each process runs this battery once, at shapes trials
use, and the digests of its outputs
say what the kernels compute (:func:`aesweep.fingerprint.code_fingerprint` records them).

The battery: the DQN's learn step (a minibatch gather, the target's and the online
network's forward, the backward, Adam, the soft target update), its act step (NumPy),
Adam alone, the autoencoder's forward, and its contractive loss and gradient; batch 64,
hidden width 64, at three shapes (:data:`SHAPES`): K 16 agents on LunarLander's 8 inputs
with a latent of 12 (the benchmarks'), K 4 on the baseline's 8 inputs, and K 8 with a
latent of 4. Its inputs come from a fixed seed, so two hosts whose digests agree
computed every one of these kernels at these shapes to the same bits. (A BLAS may pick
its kernel by shape, so other shapes are not proven alike by it; these cover the
baseline, the default latent and the studies' largest.)
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable, Sequence

import numpy as np
import torch

from aesweep.autoencoder import Autoencoder, LossAndGrad
from aesweep.learner import QLearner
from aesweep.nets import (
    StackedAdam,
    StackedMLP,
    detached,
    flush_denormals,
    forward_into,
    numpy_views,
)

BATCH, OBS, HIDDEN, ACTIONS = 64, 8, 64, 4
SHAPES = ((16, 12), (4, 0), (8, 4))  # (K agents, latent; 0: the baseline, no latent)
SEED = 20261221
KERNELS = ("learn", "act", "adam", "ae_forward", "contractive")


def _digest(arrays: Sequence[torch.Tensor | np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        data = a.detach().numpy() if isinstance(a, torch.Tensor) else a
        h.update(np.ascontiguousarray(data).tobytes())
    return h.hexdigest()[:16]


def _generator(offset: int) -> torch.Generator:
    return torch.Generator().manual_seed(SEED + offset)


def _q_layers(k: int, latent: int) -> list[torch.Tensor]:
    qnet = StackedMLP((OBS + latent, HIDDEN, HIDDEN, ACTIONS))
    return qnet.init([_generator(100 + i) for i in range(k)])


def _learn(k: int, latent: int) -> list[torch.Tensor]:
    in_dim, capacity = OBS + latent, 256
    gen = _generator(1)
    online = _q_layers(k, latent)
    target = [t + 0.01 * torch.randn(t.shape, generator=gen) for t in detached(online)]
    adam = StackedAdam(online, 5e-4)
    replay = torch.randn(k * capacity, 2 * in_dim + 3, generator=gen)
    replay[:, in_dim] = torch.randint(0, ACTIONS, (k * capacity,), generator=gen).float()
    replay[:, in_dim + 2] = (torch.rand(k * capacity, generator=gen) < 0.1).float()
    learner = QLearner(online, target, adam, replay, in_dim, BATCH, 0.99, 1e-3)
    offsets = torch.arange(k).unsqueeze(1) * capacity
    losses = []
    for _ in range(3):  # Adam's moments and the target move between steps
        rows = torch.randint(0, capacity, (k, BATCH), generator=gen) + offsets
        losses.append(learner.step(rows).clone())
    return [*losses, *online, *target]


def _act(k: int, latent: int) -> list[np.ndarray]:
    gen = np.random.default_rng(SEED)
    layers = numpy_views(_q_layers(k, latent))
    rows = gen.standard_normal((k, OBS + latent)).astype(np.float32)
    return [StackedMLP.forward_rows(layers, rows)]


def _adam(k: int, latent: int) -> list[torch.Tensor]:
    gen = _generator(2)
    layers = _q_layers(k, latent)
    adam = StackedAdam(layers, 1e-3)
    with flush_denormals():
        for _ in range(3):
            adam.apply([torch.randn(t.shape, generator=gen) for t in layers])
    return [*layers, *adam.exp_avg, *adam.exp_avg_sq]


def _autoencoder(
    k: int, latent: int
) -> tuple[Autoencoder, list[torch.Tensor], torch.Tensor, torch.Tensor]:
    model = Autoencoder(OBS, HIDDEN, latent)
    gens = [_generator(200 + i) for i in range(k)]
    layers = model.encoder.init(gens) + model.decoder.init(gens)
    gen = _generator(3)
    clean = torch.randn(k, BATCH, OBS, generator=gen)
    noisy = clean + 0.01 * torch.randn(k, BATCH, OBS, generator=gen)
    return model, layers, clean, noisy


def _ae_forward(k: int, latent: int) -> list[torch.Tensor]:
    if not latent:
        return []  # the baseline has no autoencoder
    _, layers, _, noisy = _autoencoder(k, latent)
    outs = [torch.empty(k, BATCH, w.shape[2]) for w in layers[0::2]]
    relu = [True, True, False, True, True, False]  # encoder, then decoder
    with torch.no_grad():
        forward_into(layers, noisy, outs, relu)
    return outs


def _contractive(k: int, latent: int) -> list[torch.Tensor]:
    if not latent:
        return []
    model, layers, clean, noisy = _autoencoder(k, latent)
    with flush_denormals():
        loss, grads = LossAndGrad(model, layers, BATCH, lam=1e-4)(clean, noisy)
    return [loss, *grads]


BATTERY: dict[str, Callable[[int, int], list[torch.Tensor] | list[np.ndarray]]] = {
    "learn": _learn,
    "act": _act,
    "adam": _adam,
    "ae_forward": _ae_forward,
    "contractive": _contractive,
}


@functools.cache
def kernel_digests() -> dict[str, str]:
    """Each kernel's digest on this host, over :data:`SHAPES` (computed once per
    process, on one thread, as a trial of one CPU runs; about 0.1–0.4 s). Two threads
    gave the same digests here (the matmuls at these sizes run on one thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return {
            name: _digest([out for k, latent in SHAPES for out in BATTERY[name](k, latent)])
            for name in KERNELS
        }
    finally:
        torch.set_num_threads(threads)


def numerics_digest(kernels: dict[str, str]) -> str:
    """One digest over every kernel's."""
    text = ",".join(f"{name}={kernels[name]}" for name in sorted(kernels))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
