"""The actor-critic network shared by ``meta`` and ``shared``, and the batched rollout.

The network reads one UAV's observation (the 7 channels of :data:`sim.core.OBS_CHANNELS`,
flattened) and gives 5 action logits and a state value. Illegal moves
(:meth:`SwarmBatch.action_mask`) get a logit of ``-1e9``, so a rollout never plans an
off-grid or constraint-violating move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.func import functional_call

from sim.core import N_OBS_CHANNELS, SwarmBatch
from sim.grid import N_ACTIONS

__all__ = ["ActorCritic", "Rollout", "rollout", "ac_loss", "value_loss", "choose_in_order", "NEG"]

NEG = -1e9


def _ego_table(rows: int, cols: int) -> torch.Tensor:
    """``(n_cells, (2 rows - 1) (2 cols - 1))``: grid cell seen at each offset of the egocentric
    window of a UAV in each cell, -1 off the grid."""
    h, w = 2 * rows - 1, 2 * cols - 1
    t = torch.full((rows * cols, h * w), -1, dtype=torch.long)
    for p in range(rows * cols):
        r0, c0 = divmod(p, cols)
        for i in range(h):
            for j in range(w):
                r, c = r0 + i - (rows - 1), c0 + j - (cols - 1)
                if 0 <= r < rows and 0 <= c < cols:
                    t[p, i * w + j] = r * cols + c
    return t


class ActorCritic(nn.Module):
    """MLP actor-critic over an egocentric view: ``obs (N, 7*rows*cols) -> (logits (N, 5),
    value (N,))``.

    The observation is re-centred on the UAV's own cell (channel 0) into a
    ``(2 rows - 1) x (2 cols - 1)`` window with an extra on-grid channel, so a pattern learned in
    one part of the grid applies everywhere; it is the same information as the flat view.

    :param rows: grid rows; :param cols: grid columns.
    :param hidden: width of the two hidden layers.
    """

    ego_idx: torch.Tensor  # buffers (register_buffer), typed for the checker
    ego_on: torch.Tensor

    def __init__(self, rows: int, cols: int, hidden: int = 64) -> None:
        super().__init__()
        self.rows, self.cols = rows, cols
        self.n_cells = rows * cols
        self.hidden = hidden
        table = _ego_table(rows, cols)
        self.register_buffer("ego_idx", table.clamp_min(0), persistent=False)
        self.register_buffer("ego_on", (table >= 0).float(), persistent=False)
        n_in = (N_OBS_CHANNELS + 1) * table.shape[1]
        self.body = nn.Sequential(
            nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh()
        )
        self.pi = nn.Linear(hidden, N_ACTIONS)
        self.v = nn.Linear(hidden, 1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = obs.reshape(*obs.shape[:-1], N_OBS_CHANNELS, self.n_cells)
        own = x[..., 0, :].argmax(-1)  # (...,)
        idx = self.ego_idx[own]  # (..., W)
        on = self.ego_on[own]
        ego = torch.gather(
            x, -1, idx.unsqueeze(-2).expand(*idx.shape[:-1], N_OBS_CHANNELS, idx.shape[-1])
        ) * on.unsqueeze(-2)
        feats = torch.cat([ego, on.unsqueeze(-2)], -2).flatten(-2)
        h = self.body(feats)
        return self.pi(h), self.v(h).squeeze(-1)


def choose_in_order(
    core: SwarmBatch,
    scores: torch.Tensor,
    *,
    generator: torch.Generator | None = None,
    greedy: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Pick every UAV's move from its scores ``(B, U, 5)`` in the core's order of resolution.

    UAV u may only take a move that is legal once the UAVs before it have moved (the cell it
    enters is free at its turn), so no move is ever blocked. ``greedy`` takes the best legal
    move, otherwise one is sampled from the masked softmax. Returns the actions ``(B, U)`` and
    the masks used ``(B, U, 5)``.
    """
    B, U = core.B, core.U
    base = core.action_mask()
    occ = core.occupancy.copy()
    pos = core.pos
    ar = np.arange(B)
    actions = np.zeros((B, U), dtype=np.int64)
    masks = np.zeros((B, U, N_ACTIONS), dtype=bool)
    tgt_all = core.model.move_target[np.maximum(pos, 0)]  # (B, U, 5)
    for u in range(U):
        tgt = tgt_all[:, u]
        free = occ[ar[:, None], np.maximum(tgt, 0)] == 0
        m = base[:, u] & free
        m[:, 0] = True
        masks[:, u] = m
        s = scores[:, u].masked_fill(~torch.from_numpy(m), NEG)
        if greedy:
            a = s.argmax(-1).numpy()
        else:
            a = torch.multinomial(torch.softmax(s, -1), 1, generator=generator).squeeze(-1).numpy()
        act = core.active[:, u] & ~core.done
        a = np.where(act, a, 0)
        actions[:, u] = a
        mv = act & (a != 0)
        p = np.maximum(pos[:, u], 0)
        t = np.maximum(tgt[ar, a], 0)
        np.subtract.at(occ, (ar[mv], p[mv]), 1)
        np.add.at(occ, (ar[mv], t[mv]), 1)
    return actions, masks


@dataclass
class Rollout:
    """One frame of every env, flattened per task: leading dims ``(n_tasks, N)`` with
    ``N = slots * envs_per_task * U``."""

    obs: torch.Tensor  # (n_tasks, N, F)
    mask: torch.Tensor  # (n_tasks, N, 5) legal moves
    actions: torch.Tensor  # (n_tasks, N)
    returns: torch.Tensor  # (n_tasks, N) discounted return-to-go of that UAV
    alive: torch.Tensor  # (n_tasks, N) 1 where the UAV acted
    episode_return: np.ndarray  # (B,) sum of all UAVs' rewards over the frame
    metrics: dict[str, np.ndarray]  # SwarmBatch.metrics() at the end of the frame
    n_samples: int  # UAV decisions taken


def _forward(model: ActorCritic, params, obs: torch.Tensor, mask: torch.Tensor, batched: bool):
    """Logits and values for ``obs (n_tasks, M, F)`` with shared or per-task ``params``."""
    if batched:
        logits, v = torch.func.vmap(lambda p, o: functional_call(model, p, (o,)))(params, obs)
    else:
        logits, v = functional_call(model, params, (obs,))
    return logits.masked_fill(~mask, NEG), v


@torch.no_grad()
def rollout(
    core: SwarmBatch,
    model: ActorCritic,
    params: dict[str, torch.Tensor],
    *,
    n_tasks: int,
    gamma: float,
    batched: bool,
    generator: torch.Generator,
    greedy: bool = False,
    gae_lambda: float = 1.0,
) -> Rollout:
    """Run one frame in every env of ``core`` (already reset) with the policy ``params``.

    Env ``b`` belongs to task ``b // (B // n_tasks)``; with ``batched`` each task has its own
    parameters (leading dim ``n_tasks``). All UAVs decide from the slot's first observation
    and the core resolves them in index order. The critic's targets are lambda-returns
    (``gae_lambda`` = 1: Monte-Carlo returns of the frame).
    """
    B, U = core.B, core.U
    E = B // n_tasks
    F = N_OBS_CHANNELS * core.n_cells
    obs_l, mask_l, act_l, rew_l, alive_l, val_l = [], [], [], [], [], []
    ep_ret = np.zeros(B)
    buf = np.empty((B, U, N_OBS_CHANNELS, core.n_cells), dtype=np.float32)
    while not core.done.all():
        alive = core.active & ~core.done[:, None]
        obs = torch.from_numpy(core.observe(buf).reshape(n_tasks, E * U, F).copy())
        ones = torch.ones(n_tasks, E * U, N_ACTIONS, dtype=torch.bool)
        logits, val = _forward(model, params, obs, ones, batched)
        a_np, m_np = choose_in_order(
            core, logits.reshape(B, U, N_ACTIONS), generator=generator, greedy=greedy
        )
        a = torch.from_numpy(a_np).reshape(n_tasks, E * U)
        mask = torch.from_numpy(m_np).reshape(n_tasks, E * U, N_ACTIONS)
        r, res = core.step(a_np)
        ep_ret += r.sum(axis=1)
        obs_l.append(obs)
        mask_l.append(mask)
        act_l.append(a)
        rew_l.append(r)
        alive_l.append(alive)
        val_l.append(val.reshape(B, U).numpy().astype(np.float64))
    T = len(rew_l)
    rew = np.stack(rew_l)  # (T, B, U)
    alive_a = np.stack(alive_l)
    vals = np.stack(val_l) * alive_a
    ret = np.zeros_like(rew)
    g = np.zeros((B, U))
    for t in range(T - 1, -1, -1):
        v_next = vals[t + 1] if t + 1 < T else np.zeros((B, U))
        g = rew[t] + gamma * (
            (1.0 - gae_lambda) * v_next + gae_lambda * g * (alive_a[t + 1] if t + 1 < T else 0.0)
        )
        ret[t] = g

    def per_task(x: np.ndarray) -> torch.Tensor:  # (T, B, U, ...) -> (n_tasks, T*E*U, ...)
        x = x.reshape(T, n_tasks, E * U, *x.shape[3:])
        return torch.from_numpy(np.ascontiguousarray(np.swapaxes(x, 0, 1))).reshape(
            n_tasks, T * E * U, *x.shape[3:]
        )

    def stack_t(
        xs: list[torch.Tensor],
    ) -> torch.Tensor:  # (n_tasks, E*U, ...) x T -> (n_tasks, T*E*U, ...)
        return torch.stack(xs, 1).reshape(n_tasks, T * E * U, *xs[0].shape[2:])

    return Rollout(
        obs=stack_t(obs_l),
        mask=stack_t(mask_l),
        actions=stack_t(act_l),
        returns=per_task(ret.astype(np.float32)),
        alive=per_task(alive_a.astype(np.float32)),
        episode_return=ep_ret,
        metrics=core.metrics(),
        n_samples=int(alive_a.sum()),
    )


def ac_loss(
    model: ActorCritic,
    params: dict[str, torch.Tensor],
    obs: torch.Tensor,
    mask: torch.Tensor,
    actions: torch.Tensor,
    returns: torch.Tensor,
    alive: torch.Tensor,
    *,
    value_coef: float,
    entropy_coef: float,
) -> torch.Tensor:
    """Algorithm 1, lines 22-23, for one task: ``-log pi(a|s) (R - V(s))`` with the advantage
    held fixed and normalised over the task's decisions, plus ``value_coef (R - V(s))^2``, minus ``entropy_coef`` times the entropy;
    averaged over the decisions where the UAV acted. Shapes ``(N, ...)``."""
    logits, v = functional_call(model, params, (obs,))
    logits = logits.masked_fill(~mask, NEG)
    logp = torch.log_softmax(logits, -1)
    lp_a = logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    n = alive.sum().clamp_min(1.0)
    adv = (returns - v).detach()
    mu = (adv * alive).sum() / n
    sd = (((adv - mu) ** 2 * alive).sum() / n).sqrt()
    adv = (adv - mu) / (sd + 1e-6)
    ent = -(logp.exp() * logp.masked_fill(~mask, 0.0)).sum(-1)
    pg = -(lp_a * adv * alive).sum() / n
    vf = ((returns - v) ** 2 * alive).sum() / n
    return pg + value_coef * vf - entropy_coef * (ent * alive).sum() / n


def value_loss(
    model: ActorCritic, params: dict[str, torch.Tensor], obs, returns, alive
) -> torch.Tensor:
    """The critic's mean squared error ``(R - V(s))^2`` over the decisions taken (for logs)."""
    _, v = functional_call(model, params, (obs,))
    return ((returns - v) ** 2 * alive).sum() / alive.sum().clamp_min(1.0)
