from __future__ import annotations

import pytest
import torch

from aesweep.learner import QLearner
from aesweep.nets import StackedAdam, StackedMLP, detached, q_turned, soft_update

# Starts no Ray and uses one core: `make test` runs these files two at a time.
pytestmark = pytest.mark.ray_free


def autograd_step(
    online: list[torch.Tensor],
    target: list[torch.Tensor],
    adam: StackedAdam,
    replay_flat: torch.Tensor,
    rows: torch.Tensor,
    in_dim: int,
    gamma: float,
    tau: float,
    active: torch.Tensor | None,
) -> torch.Tensor:
    """The learning step as autograd computes it (what dqn.py did before QLearner)."""
    k, b = rows.shape
    batch = replay_flat.index_select(0, rows.view(-1)).view(k, b, -1)
    a_col, r_col, term_col, next_col = in_dim, in_dim + 1, in_dim + 2, in_dim + 3
    with torch.no_grad():
        q_next = StackedMLP.forward(target, batch[..., next_col:], q_turned(target)).amax(-1)
        y = batch[..., r_col] + gamma * (1.0 - batch[..., term_col]) * q_next
    q_all = StackedMLP.forward(online, batch[..., :in_dim], q_turned(online))
    q = q_all.gather(-1, batch[..., a_col : a_col + 1].long()).squeeze(-1)
    td = (q - y).pow(2).mean(-1)
    loss = td.sum() if active is None else (td * active).sum()
    adam.step(loss, active)
    soft_update(target, online, tau)
    return td.detach()


def make_replay(k: int, capacity: int, in_dim: int, n_actions: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    replay = torch.randn(k, capacity, 2 * in_dim + 3, generator=gen)
    replay[..., in_dim] = torch.randint(0, n_actions, (k, capacity), generator=gen).float()
    replay[..., in_dim + 2] = (torch.rand(k, capacity, generator=gen) < 0.2).float()
    return replay.view(k * capacity, -1)


@pytest.mark.parametrize(
    ("hidden", "batch_size", "in_dim"),
    [((64, 64), 64, 8), ((64, 64), 64, 20), ((32,), 48, 8), ((16, 24, 8), 37, 5)],
)
def test_the_hand_written_step_is_autograds_bit_for_bit(
    hidden: tuple[int, ...], batch_size: int, in_dim: int
) -> None:
    k, capacity, n_actions, gamma, tau = 5, 300, 4, 0.99, 1e-3
    net = StackedMLP((in_dim, *hidden, n_actions))
    gens = [torch.Generator().manual_seed(s) for s in range(k)]
    ours = net.init(gens)
    theirs = [t.clone().requires_grad_(True) for t in ours]
    ours_target, theirs_target = detached(ours), detached(ours)
    # Different target weights, so a mix-up of the two networks would show.
    with torch.no_grad():
        for a, b in zip(ours_target, theirs_target, strict=True):
            a.mul_(0.9)
            b.mul_(0.9)
    ours_adam, theirs_adam = StackedAdam(ours, 5e-3), StackedAdam(theirs, 5e-3)
    replay = make_replay(k, capacity, in_dim, n_actions, seed=1)
    learner = QLearner(ours, ours_target, ours_adam, replay, in_dim, batch_size, gamma, tau)
    gen = torch.Generator().manual_seed(2)
    offsets = (torch.arange(k) * capacity).unsqueeze(1)
    partly = torch.tensor([True, False, True, True, False])
    for step in range(30):
        rows = torch.randint(0, capacity, (k, batch_size), generator=gen) + offsets
        active = None if step < 20 else partly  # later, two agents have finished
        td = learner.step(rows, active).clone()
        expected = autograd_step(
            theirs, theirs_target, theirs_adam, replay, rows, in_dim, gamma, tau, active
        )
        assert torch.equal(td, expected), step
        for a, b in zip(ours + ours_target, theirs + theirs_target, strict=True):
            assert torch.equal(a, b.detach()), step
    # The finished agents kept their parameters; the others moved.
    before = [t[~partly].clone() for t in ours]
    rows = torch.randint(0, capacity, (k, batch_size), generator=gen) + offsets
    moved = [t[partly].clone() for t in ours]
    learner.step(rows, partly)
    assert all(torch.equal(t[~partly], b) for t, b in zip(ours, before, strict=True))
    assert not all(torch.equal(t[partly], m) for t, m in zip(ours, moved, strict=True))


def test_the_step_learns_a_known_target() -> None:
    # One state, one action, reward 1, always terminal: Q(s, a) must go to 1 for each agent.
    k, in_dim, capacity = 3, 4, 10
    replay = torch.zeros(k, capacity, 2 * in_dim + 3)
    replay[..., :in_dim] = 0.5
    replay[..., in_dim] = 2.0  # action 2
    replay[..., in_dim + 1] = 1.0
    replay[..., in_dim + 2] = 1.0
    net = StackedMLP((in_dim, 16, 3))
    online = net.init([torch.Generator().manual_seed(s) for s in range(k)])
    learner = QLearner(
        online, detached(online), StackedAdam(online, 1e-2), replay.view(k * capacity, -1),
        in_dim, 8, 0.99, 0.01,
    )  # fmt: skip
    rows = (torch.arange(k) * capacity).unsqueeze(1).expand(k, 8).contiguous()
    for _ in range(300):
        td = learner.step(rows)
    q = StackedMLP.forward(online, replay[:, :1, :in_dim])[..., 2]
    torch.testing.assert_close(q, torch.ones(k, 1), atol=1e-3, rtol=0)
    assert float(td.max()) < 1e-5


@pytest.mark.parametrize("in_dim", [8, 20])
def test_the_turned_step_is_the_plain_dqn_update_with_torch_adam(in_dim: int) -> None:
    """The bit-for-bit test above compares with autograd of the *turned* forward, through
    the same StackedAdam: a fault they share would pass it (one did: the turned weight's
    gradient reached the fused Adam transposed, and it updated the wrong elements). So
    here the reference is the plain forward, autograd and torch.optim.Adam, at the
    production shapes; the turned products differ only in the last bits."""
    k, capacity, n_actions, batch_size, gamma, tau, lr = 4, 300, 4, 64, 0.99, 1e-3, 5e-4
    net = StackedMLP((in_dim, 64, 64, n_actions))
    ours = net.init([torch.Generator().manual_seed(s) for s in range(k)])
    assert any(q_turned(ours))  # the output layer is turned
    theirs = [t.clone().requires_grad_(True) for t in ours]
    ours_target, theirs_target = detached(ours), detached(ours)
    replay = make_replay(k, capacity, in_dim, n_actions, seed=3)
    learner = QLearner(
        ours, ours_target, StackedAdam(ours, lr), replay, in_dim, batch_size, gamma, tau
    )
    adam = torch.optim.Adam(theirs, lr=lr, foreach=False)
    gen = torch.Generator().manual_seed(4)
    offsets = (torch.arange(k) * capacity).unsqueeze(1)
    for _ in range(3):
        rows = torch.randint(0, capacity, (k, batch_size), generator=gen) + offsets
        learner.step(rows)
        batch = replay.index_select(0, rows.view(-1)).view(k, batch_size, -1)
        with torch.no_grad():
            q_next = StackedMLP.forward(theirs_target, batch[..., in_dim + 3 :]).amax(-1)
            y = batch[..., in_dim + 1] + gamma * (1.0 - batch[..., in_dim + 2]) * q_next
        q_all = StackedMLP.forward(theirs, batch[..., :in_dim])
        q = q_all.gather(-1, batch[..., in_dim : in_dim + 1].long()).squeeze(-1)
        adam.zero_grad()
        (q - y).pow(2).mean(-1).sum().backward()
        adam.step()
        soft_update(theirs_target, theirs, tau)
        for a, b in zip(ours, theirs, strict=True):
            torch.testing.assert_close(a, b.detach(), atol=1e-5, rtol=0)  # (a mix-up: ~1e-3)
