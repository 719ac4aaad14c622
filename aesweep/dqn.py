"""DQN for K agents in lockstep: stacked Q-networks, K environments, one replay array.

Read top to bottom, :func:`train_dqn` is the usual DQN loop (seed, envs, networks, loop),
with every array carrying a leading K axis. Agent k has its own networks, environment,
replay rows, ε and random streams (from its agent seed); nothing is shared between
agents except the arithmetic. An agent that has used its budget stops stepping and
learning while the others go on.

Augmented arm: the state fed to Q is ``[s̃, E(s̃)]`` with the agent's frozen pretrained
encoder E. The latent is computed once, when the observation arrives, and stored in the
replay row, so learning never runs the encoder.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from aesweep import failpoints
from aesweep.config import TrialConfig
from aesweep.env import make_envs
from aesweep.fingerprint import cpu_capability, numerics, same_kernels
from aesweep.learner import QLearner
from aesweep.nets import Layers, StackedAdam, StackedMLP, detached, numpy_views
from aesweep.registry import env_facts
from aesweep.seeding import BlockStream, stream, torch_generator


def bound_heap_growth() -> None:
    """Fix glibc's mmap threshold at its default (128 KiB), process-wide, on Linux.

    glibc raises the threshold each time a large block is freed; then the learning
    step's batch-sized blocks come from the heap, which fragments and grows without
    bound: a K = 16 trial measured 1.7 GB after 12,000 lockstep steps and 21 GB after
    3.2 M agent-steps, against 0.4 GB with the threshold fixed. That cost 12 % while the
    learning step allocated batch-sized blocks (each one an mmap); the hand-written
    steps (aesweep.learner, autoencoder.LossAndGrad) allocate nothing in their loops.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc (musl, ...)
        return
    m_mmap_threshold = -3
    libc.mallopt(m_mmap_threshold, 128 * 1024)


HUGE_PAGE = 2 * 1024 * 1024  # x86-64's and most arm64 kernels' transparent huge page


def huge_page_span(address: int, nbytes: int, page: int = HUGE_PAGE) -> tuple[int, int]:
    """(start, end) of the whole ``page``-aligned pages inside [address, address + nbytes);
    start == end when none fits."""
    start = -(-address // page) * page
    return start, max(start, (address + nbytes) // page * page)


def advise_huge_pages(tensor: torch.Tensor) -> bool:
    """Ask Linux to back ``tensor``'s memory with huge pages; call before it is first touched.

    The learning step gathers its minibatch from random rows of a replay of up to
    hundreds of MB, and with 4 KiB pages nearly every row costs a TLB miss: over a full
    K = 16 replay (100,000 rows an agent) a learn step's median fell by 7–9 % in the AE
    arm and 1–4 % in the baseline with 2 MiB pages (``benchmarks/learn_step.py``, two runs
    on a drifting host: a modest gain). Where transparent huge pages are set to
    ``madvise`` (a common default) they must be asked for; where
    ``always``, this changes nothing. Only where the memory lies changes, never a value.
    Returns whether the call succeeded: False off Linux, without the call, or with no
    whole huge page inside; True wherever the kernel has transparent huge pages, even set
    to ``never`` (it records the advice). Whether huge pages then back the memory is the
    kernel's choice (free contiguous memory, its settings).
    """
    import ctypes
    import mmap
    import sys

    advice = getattr(mmap, "MADV_HUGEPAGE", None)
    if not sys.platform.startswith("linux") or advice is None:
        return False
    start, end = huge_page_span(tensor.data_ptr(), tensor.numel() * tensor.element_size())
    if end == start:
        return False
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:  # not glibc (musl, ...)
        return False
    return libc.madvise(ctypes.c_void_p(start), ctypes.c_size_t(end - start), advice) == 0


class DivergenceError(RuntimeError):
    """Training produced a non-finite loss, Q-value or return."""


@dataclass
class Progress:
    """A snapshot handed to the progress callback after every finished episode."""

    episodes: list[int]  # per agent, episodes finished
    env_steps: int  # summed over agents
    returns: list[list[float]]  # per agent, all episode returns so far (live lists; do not mutate)
    elapsed_s: float
    budget_episodes: int
    episode_steps: list[list[int]]  # per agent, env steps of each finished episode (live)


@dataclass(frozen=True)
class DQNRun:
    """What training returns, as data. Lists are per agent."""

    returns: list[list[float]]
    episode_steps: list[list[int]]
    losses: list[list[float]]  # mean TD loss over each episode's learning steps (nan: none)
    eval_returns: list[list[float]]
    env_steps: list[int]  # training env steps per agent, dropped partial episodes included
    resumes: list[dict[str, Any]]  # one entry per resume from a checkpoint
    wall_s: float  # training loop only
    eval_wall_s: float
    q_layers: Layers  # final online Q-networks, (K, ...) each


class _Augment:
    """Maps noisy observations (n, obs_dim) of given agents to Q inputs (n, in_dim), in NumPy."""

    def __init__(self, encoder: Layers | None) -> None:
        self.encoder = None if encoder is None else numpy_views(encoder)
        self.latent_dim = 0 if encoder is None else encoder[-1].shape[-1]

    def __call__(self, obs: np.ndarray, agents: list[int] | None = None) -> np.ndarray:
        if self.encoder is None:
            return obs
        layers = self.encoder if agents is None else [a[agents] for a in self.encoder]
        return np.concatenate([obs, StackedMLP.forward_rows(layers, obs)], axis=1)


def train_dqn(
    config: TrialConfig,
    encoder: Layers | None = None,
    progress: Callable[[Progress], None] | None = None,
    checkpoint_every: int | None = None,
    on_checkpoint: Callable[[dict[str, Any], Progress], None] | None = None,
    resume: dict[str, Any] | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> DQNRun:
    """Train K agents (``config.seeds``) of one arm; ``encoder`` set means the AE arm.

    ``encoder``: the frozen encoders' layers, (K, ...) each.
    ``on_checkpoint(state, progress)`` is called each time every agent has finished
    another ``checkpoint_every`` episodes; ``resume=state`` continues from such a state.
    ``on_phase("evaluation")`` is called when training ends and the evaluation begins.
    A state holds networks, optimiser, replay, ε, the episode log, counters, random
    streams and what rebuilds the environments mid-episode, as tensors and plain data
    (``torch.load(..., weights_only=True)`` reads it).

    A resume is exact where the backend can rebuild its environments (gymnasium: each
    episode's reset is replayed with its actions): the run goes on as if never stopped,
    bit for bit. Where it cannot (EnvPool), each agent's unfinished episode is dropped
    and a new one starts from a reset seeded by (seed, episodes done), so the episode
    log goes on with no gap and no duplicate, but with other numbers. Each resume is on
    record in ``DQNRun.resumes``, with ``exact`` saying which.
    """
    bound_heap_growth()
    dqn, budget = config.dqn, config.budget
    seeds = config.seed_list
    k_agents = len(seeds)
    facts = env_facts(config.scenario.env_id)
    obs_dim, n_actions = facts.obs_dim, facts.actions
    augment = _Augment(encoder)
    in_dim = obs_dim + augment.latent_dim

    # Environments: each with its own noise stream and reset seed.
    envs = make_envs(config.scenario, seeds, noise="obs_noise", reset="env_reset")
    current = augment(envs.reset_all())

    # Networks: online and target Q, one Adam over the stacked parameters.
    qnet = StackedMLP((in_dim, *dqn.hidden_sizes, n_actions))
    online = qnet.init([torch_generator(s, "q_init") for s in seeds])
    target = detached(online)
    adam = StackedAdam(online, dqn.lr)
    online_rows = numpy_views(online)  # for acting, one row per agent

    # Replay: one row per transition, [s, a, r, terminated, s'], for every agent at once.
    # Each active agent adds one row per step (but on EnvPool's reset steps), at its `pos`.
    width = 2 * in_dim + 3
    # Touched up front (fill_), so a trial that fits in memory at its start fits to its end;
    # huge pages asked for before that, so that the touch lays them out.
    replay = torch.empty(k_agents, dqn.buffer_size, width)
    advise_huge_pages(replay)
    replay.fill_(0.0)
    replay_flat = replay.view(-1, width)  # gathers use index_select on this
    replay_rows = replay.numpy()  # the same memory; one row per agent is written per step
    agent_offsets = (torch.arange(k_agents) * dqn.buffer_size).unsqueeze(1)
    size = np.zeros(k_agents, dtype=np.int64)
    every_agent = np.arange(k_agents)
    pos = np.zeros(k_agents, dtype=np.int64)
    explore = BlockStream([stream(s, "exploration") for s in seeds], per_draw=2)
    replay_draws = BlockStream([stream(s, "replay") for s in seeds], dqn.batch_size, block=256)
    learner = QLearner(
        online, target, adam, replay_flat, in_dim, dqn.batch_size, dqn.gamma, dqn.tau
    )

    eps = np.full(k_agents, dqn.eps_start)
    active = list(range(k_agents))
    active_mask = torch.ones(k_agents, dtype=torch.bool)
    ep_return = np.zeros(k_agents)
    ep_steps = np.zeros(k_agents, dtype=np.int64)
    returns: list[list[float]] = [[] for _ in seeds]
    episode_steps: list[list[int]] = [[] for _ in seeds]
    losses: list[list[float]] = [[] for _ in seeds]
    env_steps = [0] * k_agents
    loss_sum = torch.zeros(k_agents)
    loss_sums = loss_sum.numpy()  # the same memory: one agent read 17×, written 38× faster
    loss_count = np.zeros(k_agents, dtype=np.int64)
    step = 0
    next_checkpoint = checkpoint_every or 0
    resumes: list[dict[str, Any]] = []

    def snapshot() -> dict[str, Any]:
        return {
            # 3: the environments and the unfinished episodes, for an exact resume;
            # 2: size and pos per agent (lists); 1 (ints) is read too
            "format": 3,
            "online": detached(online),
            "target": detached(target),
            "adam": adam.state_dict(),
            "replay": replay[:, : int(size.max())].clone(),
            "size": size.tolist(),
            "pos": pos.tolist(),
            "step": step,
            "eps": eps.tolist(),
            "active": list(active),
            "returns": [list(r) for r in returns],
            "episode_steps": [list(s) for s in episode_steps],
            "losses": [list(x) for x in losses],
            "env_steps": list(env_steps),
            # Steps of each agent's unfinished episode: in the replay (and learnt from),
            # so a resume that drops the episode still counts them.
            "partial_steps": ep_steps.tolist(),
            "resumes": [dict(r) for r in resumes],
            "explore": explore.state_dict(),
            "replay_draws": replay_draws.state_dict(),
            # The unfinished episodes, to go on with them (an exact resume).
            "envs": envs.state_dict(),
            "current": torch.from_numpy(current.copy()),
            "ep_return": ep_return.tolist(),
            "loss_sum": loss_sum.clone(),
            "loss_count": loss_count.tolist(),
            "next_checkpoint": next_checkpoint,
            # A resume on kernels that compute otherwise goes on, but cannot give the
            # uninterrupted run's numbers (aesweep.numerics).
            "cpu_capability": cpu_capability(),
            "numerics": numerics(),
        }

    if resume is not None:
        with torch.no_grad():
            for dst, src in zip(online + target, resume["online"] + resume["target"], strict=True):
                dst.copy_(src)
        adam.load_state_dict(resume["adam"])
        # (An int: a checkpoint from before sizes were per agent.)
        size = np.broadcast_to(np.asarray(resume["size"], dtype=np.int64), k_agents).copy()
        pos = np.broadcast_to(np.asarray(resume["pos"], dtype=np.int64), k_agents).copy()
        step = int(resume["step"])
        replay[:, : resume["replay"].shape[1]] = resume["replay"]
        eps = np.asarray(resume["eps"], dtype=np.float64)
        active = [int(k) for k in resume["active"]]
        active_mask[:] = False
        active_mask[active] = True
        returns = [list(r) for r in resume["returns"]]
        episode_steps = [list(x) for x in resume["episode_steps"]]
        losses = [list(x) for x in resume["losses"]]
        env_steps = [int(x) for x in resume["env_steps"]]
        explore.load_state_dict(resume["explore"])
        replay_draws.load_state_dict(resume["replay_draws"])
        saved_envs = resume.get("envs")
        exact = saved_envs is not None and envs.load_state_dict(saved_envs, active)
        rebuilt = exact
        if rebuilt:  # the unfinished episodes go on where they stood
            current = resume["current"].numpy().copy()
            ep_return[:] = resume["ep_return"]
            ep_steps[:] = resume["partial_steps"]
            loss_sum.copy_(resume["loss_sum"])
            loss_count[:] = resume["loss_count"]
            dropped = [0] * k_agents
            next_checkpoint = int(resume["next_checkpoint"])
        else:  # dropped: their steps are in the replay, so they count as env steps
            dropped = [int(x) for x in resume.get("partial_steps", [0] * k_agents)]
            env_steps = [n + d for n, d in zip(env_steps, dropped, strict=True)]
            if active:
                restart = envs.restart(active, [len(returns[k]) for k in active])
                current[active] = augment(restart, active)
            next_checkpoint = min(len(r) for r in returns) + (checkpoint_every or 0)
        here = {"cpu_capability": cpu_capability(), "numerics": numerics()}
        exact = rebuilt and same_kernels(resume, here)
        resumes = [dict(r) for r in resume.get("resumes", [])]
        resumes.append(
            {
                "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "episodes": [len(r) for r in returns],
                "step": step,
                "dropped_steps": dropped,
                "exact": exact,
            }
        )
    start = time.perf_counter()
    checkpoint_due = False
    checkpoints = 0  # made by this run (a failpoint's context)
    resumed = int(resume is not None)

    def learn() -> None:
        # A minibatch per agent from its own rows; then the TD step (aesweep.learner):
        # per-agent mean squared TD error, Adam, soft target update.
        draws = replay_draws.next() * size[:, None]
        rows = torch.from_numpy(draws.astype(np.int64)) + agent_offsets
        td = learner.step(rows, None if len(active) == k_agents else active_mask)
        loss_sum.add_(td)
        loss_count[active] += 1

    while active:
        # Act: ε-greedy per agent; the Q forward is skipped when every agent explores.
        draw = explore.next()
        explore_now = draw[:, 0] < eps
        actions = (draw[:, 1] * n_actions).astype(np.int64)
        if not explore_now.all():
            greedy = StackedMLP.forward_rows(online_rows, current).argmax(-1)
            actions = np.where(explore_now, actions, greedy)

        # Step every active agent's environment.
        next_obs = np.zeros((k_agents, obs_dim), dtype=np.float32)
        scalars = np.zeros((k_agents, 3), dtype=np.float32)  # action, reward, terminated
        scalars[:, 0] = actions
        ended, fresh = envs.step(actions, active, next_obs, scalars[:, 1], scalars[:, 2])
        following = augment(next_obs)
        row = np.concatenate([current, scalars, following], axis=1)
        if not fresh and len(active) == k_agents:
            # Every agent stepped (the usual case): whole-array updates, the same values
            # as the indexed ones below without building index arrays every step.
            replay_rows[every_agent, pos] = row
            pos += 1
            pos %= dqn.buffer_size
            np.minimum(size + 1, dqn.buffer_size, out=size)
            ep_return += scalars[:, 1]
            ep_steps += 1
        else:
            # Agents whose row is a reset observation (EnvPool) store no transition.
            stepped = [k for k in active if k not in fresh] if fresh else active
            replay_rows[stepped, pos[stepped]] = row[stepped]
            pos[stepped] = (pos[stepped] + 1) % dqn.buffer_size
            size[stepped] = np.minimum(size[stepped] + 1, dqn.buffer_size)
            ep_return[stepped] += scalars[stepped, 1]
            ep_steps[stepped] += 1
        step += 1
        current = following

        # Episode ends: log, decay ε, reset (or retire the agent when its budget is used).
        if ended:
            resets = []
            for k in ended:
                returns[k].append(float(ep_return[k]))
                episode_steps[k].append(int(ep_steps[k]))
                env_steps[k] += int(ep_steps[k])
                n = int(loss_count[k])
                losses[k].append(float(loss_sums[k]) / n if n else math.nan)
                if n and not math.isfinite(losses[k][-1]):
                    raise DivergenceError(
                        f"agent {k}: non-finite TD loss in episode {len(returns[k])}"
                    )
                if not math.isfinite(returns[k][-1]):
                    raise DivergenceError(
                        f"agent {k}: non-finite return in episode {len(returns[k])}"
                    )
                loss_sums[k] = 0.0
                loss_count[k] = 0
                ep_return[k] = 0.0
                ep_steps[k] = 0
                eps[k] = max(dqn.eps_end, eps[k] * dqn.eps_decay)
                if len(returns[k]) >= budget.episodes:
                    active.remove(k)
                    active_mask[k] = False
                else:
                    resets.append(k)
            restarted = envs.reset(resets) if resets else None
            if restarted is not None:  # else the next step resets them (EnvPool)
                current[resets] = augment(restarted, resets)
            snapshot_progress = Progress(
                [len(r) for r in returns],
                sum(env_steps) + int(ep_steps.sum()),
                returns,
                time.perf_counter() - start,
                budget.episodes,
                episode_steps,
            )
            if progress is not None:
                progress(snapshot_progress)
            done = min(snapshot_progress.episodes)
            if on_checkpoint is not None and checkpoint_every and done >= next_checkpoint:
                checkpoint_due = bool(active)
                next_checkpoint = done - done % checkpoint_every + checkpoint_every
            elif active:  # between two checkpoints, the agents still running mid-episode
                failpoints.hit(
                    "mid-episode", episodes=done, checkpoints=checkpoints, resumed=resumed
                )

        # An env-step cap ends every active agent at once (they are in lockstep); the
        # unfinished episodes are dropped, so every logged episode is complete.
        if budget.max_env_steps is not None and step >= budget.max_env_steps:
            for k in active:
                env_steps[k] += int(ep_steps[k])
            active = []
            break

        if step % dqn.learn_every == 0 and active and size[active].min() >= dqn.batch_size:
            learn()
        # After this step's learning update, so a resume from it loses no update.
        if checkpoint_due:
            assert on_checkpoint is not None
            on_checkpoint(snapshot(), snapshot_progress)
            checkpoint_due = False
            checkpoints += 1
    wall_s = time.perf_counter() - start

    if on_phase is not None:
        on_phase("evaluation")
    eval_start = time.perf_counter()
    eval_returns = evaluate_greedy(config, online, augment)
    envs.close()
    return DQNRun(
        returns=returns,
        episode_steps=episode_steps,
        losses=losses,
        eval_returns=eval_returns,
        env_steps=env_steps,
        resumes=resumes,
        wall_s=wall_s,
        eval_wall_s=time.perf_counter() - eval_start,
        q_layers=detached(online),
    )


@torch.no_grad()
def evaluate_greedy(config: TrialConfig, q_layers: Layers, augment: _Augment) -> list[list[float]]:
    """``metrics.eval_episodes`` greedy episodes per agent on held-out env seeds, same σ_env."""
    n_episodes = config.metrics.eval_episodes
    seeds = config.seed_list
    if n_episodes == 0:
        return [[] for _ in seeds]
    envs = make_envs(config.scenario, seeds, noise="eval_noise", reset="eval_env")
    obs = envs.reset_all()
    q_rows = numpy_views(q_layers)
    returns: list[list[float]] = [[] for _ in seeds]
    ep_return = np.zeros(len(seeds))
    rewards = np.zeros(len(seeds))  # float64: returns sum the env's own rewards
    terminated = np.zeros(len(seeds), dtype=np.float32)
    active = list(range(len(seeds)))
    while active:
        actions = StackedMLP.forward_rows(q_rows, augment(obs)).argmax(-1)
        ended, fresh = envs.step(actions, active, obs, rewards, terminated)
        for k in active:
            if k not in fresh:
                ep_return[k] += float(rewards[k])
        resets = []
        for k in ended:
            returns[k].append(float(ep_return[k]))
            ep_return[k] = 0.0
            if len(returns[k]) >= n_episodes:
                active.remove(k)
            else:
                resets.append(k)
        if ended:
            failpoints.hit("evaluation", episodes=min(len(r) for r in returns))
        restarted = envs.reset(resets) if resets else None
        if restarted is not None:
            obs[resets] = restarted
    envs.close()
    return returns
