"""Named random streams: one seed splits into independent generators, one per purpose.

Nothing in aesweep touches a global RNG. Agent k of a trial with seed s draws from
:func:`agent_seed` ``(s, k)``: entropy from ``SeedSequence([s, k])``, never ``s + k``, so
trials with seeds 0 and 1 share no agent. Every purpose (AE init, noise, Q init,
exploration, replay sampling, env resets, ...) gets its own stream from
``(agent seed, name)``, so changing how one stream is consumed never shifts another,
and agent k's streams do not depend on how many agents run beside it.
"""

from __future__ import annotations

import zlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

STREAMS = (
    "ae_init",  # autoencoder weight init
    "ae_data",  # autoencoder dataset: states and their noisy copies
    "ae_batches",  # autoencoder minibatch sampling
    "q_init",  # Q-network weight init
    "obs_noise",  # σ_env observation noise during training
    "env_reset",  # training environment reset seed
    "exploration",  # ε-greedy draws
    "replay",  # replay minibatch sampling
    "eval_env",  # held-out evaluation environment seeds
    "eval_noise",  # σ_env observation noise during evaluation
    "bootstrap",  # bootstrap confidence intervals
)


def agent_seed(seed: int, agent: int) -> int:
    """Agent ``agent``'s seed in a trial with seed ``seed``: 63 bits of independent entropy."""
    words = np.random.SeedSequence([seed, agent]).generate_state(2, np.uint32)
    return (int(words[0]) << 31) ^ int(words[1])


def _name_key(name: str) -> int:
    if name not in STREAMS:
        raise KeyError(f"unknown random stream {name!r}; known: {', '.join(STREAMS)}")
    # crc32 is stable across processes (Python's hash() of str is not).
    return zlib.crc32(name.encode())


def stream(seed: int, name: str) -> np.random.Generator:
    """The numpy generator for purpose ``name`` of agent seed ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([seed, _name_key(name)]))


def torch_generator(seed: int, name: str) -> torch.Generator:
    """A CPU torch generator for purpose ``name`` of agent seed ``seed``."""
    import torch

    gen = torch.Generator()
    gen.manual_seed(int(stream(seed, name).integers(2**63 - 1)))
    return gen


def int_seed(seed: int, name: str) -> int:
    """A plain integer seed (for APIs such as ``env.reset(seed=...)``)."""
    return int(stream(seed, name).integers(2**31 - 1))


class BlockStream:
    """Pre-drawn uniform numbers, one row per agent, refilled a block at a time.

    The hot loop needs a few random numbers per agent per step; drawing them from K
    generators one call at a time costs more than the maths they feed. Each agent's
    numbers still come from its own generator, in order, so results do not depend on
    the block size.
    """

    def __init__(self, generators: list[np.random.Generator], per_draw: int, block: int = 1024):
        self._generators = generators
        self._per_draw = per_draw
        self._block = block
        self._cursor = block
        self._values = np.empty((len(generators), block, per_draw))

    def next(self) -> np.ndarray:
        """The next draw for every agent: shape (K, per_draw), uniform in [0, 1)."""
        if self._cursor == self._block:
            for k, gen in enumerate(self._generators):
                self._values[k] = gen.random((self._block, self._per_draw))
            self._cursor = 0
        row = self._values[:, self._cursor]
        self._cursor += 1
        return row

    def state_dict(self) -> dict[str, object]:
        """Everything needed to continue the same sequence (torch.load weights_only-safe)."""
        import torch

        return {
            "generators": [g.bit_generator.state for g in self._generators],
            "values": torch.from_numpy(self._values.copy()),
            "cursor": self._cursor,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        for gen, gen_state in zip(self._generators, state["generators"], strict=True):  # type: ignore[call-overload]
            gen.bit_generator.state = gen_state
        self._values = state["values"].numpy().copy()  # type: ignore[attr-defined]
        self._cursor = int(state["cursor"])  # type: ignore[call-overload]


def resume_reset_seed(seed: int, episodes_done: int) -> int:
    """The env reset seed of an agent's first episode after a resume from a checkpoint."""
    return int(stream(seed, "env_reset").integers(2**31 - 1, size=episodes_done + 1)[-1])
