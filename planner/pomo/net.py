"""The ``pomo`` policy: a fully convolutional trunk over the grid's cells and a per-UAV readout
at the UAV's own cell and its four neighbours, so one set of weights serves every grid size and
every swarm size; and the batched, masked, in-order rollout that both training and the
planner's decision-time search fly on :class:`~sim.core.SwarmBatch`.

**Input planes** ``(N, 9, rows, cols)``, one set per env (shared by its UAVs), see
:data:`PLANES`: on-grid (1 everywhere: with the convs' zero padding it marks the border),
occupied by a UAV, remaining demand (``min(remaining, 5) / 5``), open demand (remaining > 0),
covered, forbidden (eq. 6 or 7 fails), frame left ``1 - slot / M``, energy of entering the cell
``E / e_ref - 1`` (eq. 12, mean of a north-south and an east-west move), and the moves left of
the UAV in that cell (``min(M - slot, T_left / mean move time) / (rows + cols)``, 0 where none).

**Trunk**: a 3x3 stem, then ``layers`` residual 3x3 convs with dilations 1, 2, 4, 8, 1, ...
(receptive field 33 cells at 4 layers, the whole of a 16x16 grid); after each, the mean and the
max over the cells go through a linear layer and are added back at every cell, so every cell
sees the whole map. Output ``h (N, F, rows, cols)``.

**Readout**: for UAV u in cell p and action a with target cell t (t = p for hover), one shared
MLP scores ``[h[p], h[t], uav features (3), action features (5)]`` (:data:`UAV_FEATS`,
:data:`ACT_FEATS`). The head never sees *which* direction a is, only the cells, so running the
trunk on a rotated or mirrored map and rotating ``h`` back is exactly the policy applied to the
transformed observation with its action mapped back (POMO's 8-fold augmentation,
:func:`trunk_sym`).

**Mask**: UAVs decide in index order, as the core resolves them; UAV u's move is legal when its
target is on the grid, allowed by eqs. 6-7, within T_max, and free *after* the UAVs before it
have moved this slot (:func:`decide_in_order`), so no plan ever contains a blocked move.

Over ~500 lines, one job: the network and the rollout it flies share the plane and feature
layout above (and the compiled kernels of :mod:`planner.pomo.kernels` and the search's forward
pass of :mod:`planner.pomo.fused` mirror it); apart, every
change to a plane would have to be made in two files that must agree bit for bit.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from planner.pomo.kernels import decide_kernel, features_kernel
from sim.core import SwarmBatch
from sim.grid import N_ACTIONS, hop_distances
from sim.model import SystemModel

__all__ = [
    "PLANES",
    "UAV_FEATS",
    "ACT_FEATS",
    "PomoNet",
    "CellTables",
    "transforms_for",
    "trunk_sym",
    "logits_sym",
    "views_of",
    "decide_in_order",
    "decide_in_order_numpy",
    "Rollouts",
    "fly",
    "log_probs",
    "return_bound",
]

PLANES = (
    "on_grid",
    "occupied",
    "remaining_demand",
    "open_demand",
    "covered",
    "forbidden",
    "frame_left",
    "move_energy",
    "uav_moves_left",
)
UAV_FEATS = ("moves_left_per_side", "moves_left_per_frame", "own_open_demand")
ACT_FEATS = ("is_hover", "energy", "target_open_demand", "target_uncovered", "time_left_after")
N_PLANES = len(PLANES)
#: an inference forward pass for :func:`fly`: ``(x, pos, tgt, uav_f, act_f, views) -> logits``,
#: numpy arrays in and out (:meth:`planner.pomo.fused.FusedForward.logits`)
Forward = Callable[..., NDArray[np.float32]]
#: a logit bias for :func:`fly`: ``(core, targets (N, U, 5)) -> (N, U, 5)``
Bias = Callable[[SwarmBatch, NDArray[np.int64]], NDArray[np.float32]]


class PomoNet(nn.Module):
    """Conv trunk + shared per-action readout (module docstring).

    :param channels: feature maps F of every trunk layer.
    :param layers: dilated residual conv layers.
    :param head_hidden: width of the readout MLP.
    """

    stem: nn.Conv2d
    convs: nn.ModuleList  # of nn.Conv2d
    glob: nn.ModuleList  # of nn.Linear
    head: nn.Sequential  # Linear, ReLU, Linear, ReLU, Linear

    def __init__(self, channels: int = 32, layers: int = 4, head_hidden: int = 32) -> None:
        super().__init__()
        self.channels, self.layers, self.head_hidden = channels, layers, head_hidden
        #: run the trunk in the channels-last layout (:meth:`inference_layout`)
        self.channels_last = False
        self.stem = nn.Conv2d(N_PLANES, channels, 3, padding=1)
        dil = [(1, 2, 4, 8)[i % 4] for i in range(layers)]
        self.convs = nn.ModuleList(
            nn.Conv2d(channels, channels, 3, padding=d, dilation=d) for d in dil
        )
        self.glob = nn.ModuleList(nn.Linear(2 * channels, channels) for _ in dil)
        n_in = 2 * channels + len(UAV_FEATS) + len(ACT_FEATS)
        self.head = nn.Sequential(
            nn.Linear(n_in, head_hidden),
            nn.ReLU(),
            nn.Linear(head_hidden, head_hidden),
            nn.ReLU(),
            nn.Linear(head_hidden, 1),
        )

    def inference_layout(self) -> PomoNet:
        """Put the conv weights and the trunk's activations in the channels-last layout: the
        same numbers (to float rounding), about 30 % less trunk time on one CPU thread for the
        small grids (measured A/B on the 5 x 5 grid, batch 16). Returns ``self``."""
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's stubs omit Module.to(memory_format=), which it accepts
        self.channels_last = True
        return self

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 9, rows, cols) -> (N, F, rows, cols)``.

        A layer whose dilation reaches past the grid on both axes sees only its centre tap (the
        others fall in the zero padding), so it is computed as the 1 x 1 product it equals
        (:func:`_centre_tap`): the same numbers, about a sixth less time on the 5 x 5 grid.
        """
        rows, cols = x.shape[-2:]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        # without autograd the sums are formed in place (y + h == h + y exactly: same numbers)
        in_place = not torch.is_grad_enabled()
        h = torch.relu(self.stem(x))
        for conv, g in zip(cast(Iterable[nn.Conv2d], self.convs), self.glob, strict=True):
            d = conv.dilation[0]
            y = _centre_tap(conv, h) if d >= rows and d >= cols else conv(h)
            pooled = torch.cat([y.mean((2, 3)), y.amax((2, 3))], 1)
            if in_place:
                h = y.add_(h).add_(g(pooled)[:, :, None, None]).relu_()
            else:
                h = torch.relu(h + y + g(pooled)[:, :, None, None])
        return h

    def readout(
        self,
        h: torch.Tensor,
        pos: torch.Tensor,
        tgt: torch.Tensor,
        uav_f: torch.Tensor,
        act_f: torch.Tensor,
    ) -> torch.Tensor:
        """Logits ``(N, U, 5)`` from ``h (N, F, rows, cols)``, own cells ``pos (N, U)``, target
        cells ``tgt (N, U, 5)`` (flat indices, >= 0), ``uav_f (N, U, 3)``, ``act_f (N, U, 5, 5)``."""
        N, F = h.shape[:2]
        return self.readout_cells(h.reshape(N, F, -1).transpose(1, 2), pos, tgt, uav_f, act_f)

    def readout_cells(
        self,
        flat: torch.Tensor,
        pos: torch.Tensor,
        tgt: torch.Tensor,
        uav_f: torch.Tensor,
        act_f: torch.Tensor,
    ) -> torch.Tensor:
        """:meth:`readout` from the cells' features ``flat (N, n_cells, F)`` (any strides)."""
        N, n, F = flat.shape
        off = (torch.arange(N) * n)[:, None]
        return self.readout_rows(
            flat.reshape(N * n, F), pos + off, tgt + off[:, :, None], uav_f, act_f
        )

    def readout_rows(
        self,
        cells: torch.Tensor,
        own_row: torch.Tensor,
        tgt_row: torch.Tensor,
        uav_f: torch.Tensor,
        act_f: torch.Tensor,
    ) -> torch.Tensor:
        """:meth:`readout` from one table of features ``cells (M, F)``: UAV u of env i reads
        row ``own_row[i, u]`` for its own cell and rows ``tgt_row[i, u]`` for its targets."""
        N, U = own_row.shape
        F = cells.shape[1]
        own = cells.index_select(0, own_row.reshape(-1)).reshape(N, U, F)  # (N, U, F)
        t = cells.index_select(0, tgt_row.reshape(-1)).reshape(N, U * N_ACTIONS, F)
        # the first layer on [h_own, h_tgt, uav_f, act_f], split by input block so that the
        # own-cell and per-UAV parts are computed once per UAV rather than once per action
        first = cast(nn.Linear, self.head[0])
        w = first.weight
        n_u = uav_f.shape[-1]
        w_own, w_tgt, w_u, w_a = (
            w[:, :F],
            w[:, F : 2 * F],
            w[:, 2 * F : 2 * F + n_u],
            w[:, 2 * F + n_u :],
        )
        per_uav = own @ w_own.T + uav_f @ w_u.T + first.bias  # (N, U, H)
        if torch.is_grad_enabled():
            per_act = (t @ w_tgt.T).reshape(N, U, N_ACTIONS, -1) + act_f @ w_a.T
            z = self.head[1](per_uav.unsqueeze(2) + per_act)
        else:  # the same sums in place (a + b == b + a exactly)
            per_act = (t @ w_tgt.T).reshape(N, U, N_ACTIONS, -1).add_(act_f @ w_a.T)
            z = per_act.add_(per_uav.unsqueeze(2)).relu_()
        for layer in cast(nn.Sequential, self.head[2:]):
            z = layer(z)
        return z.squeeze(-1)


def _centre_tap(conv: nn.Conv2d, h: torch.Tensor) -> torch.Tensor:
    """A 3 x 3 conv whose off-centre taps all fall in the padding: ``W[:, :, 1, 1] h + b``."""
    N, C, rows, cols = h.shape
    flat = h.permute(0, 2, 3, 1).reshape(-1, C)
    assert conv.bias is not None
    y = torch.addmm(conv.bias, flat, conv.weight[:, :, 1, 1].T)
    return y.reshape(N, rows, cols, -1).permute(0, 3, 1, 2)


# ---------------------------------------------------------------------------- symmetries
def transforms_for(rows: int, cols: int) -> list[int]:
    """The grid's symmetries as ids ``k``: mirror left-right when ``k >= 4``, then rotate by
    ``k % 4`` quarter turns. Square grids have all 8; rectangular ones the 4 that keep the shape."""
    return list(range(8)) if rows == cols else [0, 2, 4, 6]


def _apply(x: torch.Tensor, k: int) -> torch.Tensor:
    if k >= 4:
        x = x.flip(-1)
    return torch.rot90(x, k % 4, dims=(-2, -1)) if k % 4 else x


def _invert(x: torch.Tensor, k: int) -> torch.Tensor:
    if k % 4:
        x = torch.rot90(x, -(k % 4), dims=(-2, -1))
    return x.flip(-1) if k >= 4 else x


_PERMS: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}


def _perms(rows: int, cols: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell permutations ``(8, n_cells)`` of the 8 symmetries and their inverses:
    ``x_k.flat[j] = x.flat[perm[k, j]]`` (a rectangular grid uses only the shape-keeping ones)."""
    if (rows, cols) not in _PERMS:
        idx = torch.arange(rows * cols).reshape(1, 1, rows, cols)
        ks = transforms_for(rows, cols)
        fwd = torch.zeros(8, rows * cols, dtype=torch.long)
        for k in ks:
            fwd[k] = _apply(idx, k).reshape(-1)
        inv = torch.argsort(fwd, dim=1)
        if len(_PERMS) > 64:
            _PERMS.clear()
        _PERMS[(rows, cols)] = (fwd, inv)
    return _PERMS[(rows, cols)]


def trunk_sym(net: PomoNet, x: torch.Tensor, views: torch.Tensor) -> torch.Tensor:
    """The trunk on each env's transformed planes, mapped back to the grid's orientation.

    :param x: planes ``(N, 9, rows, cols)``.
    :param views: ``(N,)`` symmetry id of each env (:func:`transforms_for`).
    """
    if not bool(views.any()):
        return net.trunk(x)
    N, C, rows, cols = x.shape
    fwd, inv = _perms(rows, cols)
    xt = torch.gather(x.reshape(N, C, -1), 2, fwd[views].unsqueeze(1).expand(N, C, -1))
    ht = net.trunk(xt.reshape(N, C, rows, cols))
    F = ht.shape[1]
    h = torch.gather(ht.reshape(N, F, -1), 2, inv[views].unsqueeze(1).expand(N, F, -1))
    return h.reshape(N, F, rows, cols)


def logits_sym(
    net: PomoNet,
    x: torch.Tensor,
    pos: torch.Tensor,
    tgt: torch.Tensor,
    uav_f: torch.Tensor,
    act_f: torch.Tensor,
    views: torch.Tensor,
) -> torch.Tensor:
    """``net.readout(trunk_sym(net, x, views), pos, tgt, uav_f, act_f)``, the same numbers
    with less copying (the inference path of :func:`fly`): the transformed planes are gathered
    straight into the channels-last layout the trunk runs in, and instead of mapping the whole
    feature map back to the grid's orientation, only the cells the readout reads are looked up
    in the transformed map (their indices go through the inverse permutation)."""
    N, C, rows, cols = x.shape
    n = rows * cols
    fwd, inv = _perms(rows, cols)
    off = (torch.arange(N) * n)[:, None]
    cells = x.reshape(N, C, n).transpose(1, 2).reshape(N * n, C)  # one row per env and cell
    xt = cells.index_select(0, (fwd[views] + off).reshape(-1))
    xt = xt.reshape(N, rows, cols, C).permute(0, 3, 1, 2)
    if not net.channels_last:
        xt = xt.contiguous()
    ht = net.trunk(xt)
    F = ht.shape[1]
    flat = ht.permute(0, 2, 3, 1).reshape(N * n, F)  # a view when ht is channels-last
    rows_of = (inv[views] + off).reshape(-1)  # row of flat that holds env i's cell j
    own_row = rows_of[pos + off]
    tgt_row = rows_of[tgt + off[:, :, None]]
    return net.readout_rows(flat, own_row, tgt_row, uav_f, act_f)


def views_of(groups: list[tuple[int, int, int]]) -> torch.Tensor:
    """``(N,)`` view ids from blocks ``(start, stop, k)`` covering ``0..N`` in order."""
    return torch.cat([torch.full((b - a,), k, dtype=torch.long) for a, b, k in groups])


# ---------------------------------------------------------------------------- features
class CellTables:
    """Per-scenario tables the features and the mask read, indexed by the *source* cell.

    ``target (n_cells, 5)`` target cell of each action (own cell for hover and off-grid),
    ``energy (n_cells, 5)`` eq. 12 of the move / e_ref, ``seconds (n_cells, 5)`` its D_tot,
    ``legal (n_cells, 5)`` on the grid and allowed by eqs. 6-7 (hover always).
    """

    def __init__(self, model: SystemModel) -> None:
        sc = model.scenario
        n = model.n_cells
        self.rows, self.cols, self.n_cells = model.rows, model.cols, n
        mt = model.move_target
        acts = np.broadcast_to(np.arange(N_ACTIONS), (n, N_ACTIONS))
        own = np.broadcast_to(np.arange(n)[:, None], (n, N_ACTIONS))
        self.target = np.where(mt >= 0, mt, own).astype(np.int64)
        self.target[:, 0] = np.arange(n)
        self.energy = model.move_energy_j(acts, np.maximum(mt, 0)) / model.energy_ref_j
        self.seconds = model.action_travel_s[acts] + model.cell_data_s[self.target]
        self.seconds[:, 0] = sc.uav.hover_s
        ok = model.cell_rate_ok & model.altitude_ok
        self.legal = (mt >= 0) & ok[np.maximum(mt, 0)]
        self.legal[:, 0] = True
        self.t_max_s = sc.mission.t_max_s
        self.n_slots = sc.mission.slots
        self.mean_move_s = float(np.mean(model.action_travel_s[1:]) + model.cell_data_s.mean())
        into = 0.5 * (
            model.move_energy_j(np.ones(n, np.int64), np.arange(n))
            + model.move_energy_j(np.full(n, 3, np.int64), np.arange(n))
        )
        self.energy_plane = (into / model.energy_ref_j - 1.0).astype(np.float32)
        self.forbidden = (~ok).astype(np.float32)

    @functools.cached_property
    def hops(self) -> NDArray[np.int16]:
        """``(n_cells, n_cells)`` the fewest legal moves from cell to cell (``n_cells`` where
        none leads there; :func:`sim.grid.hop_distances` over the cells the mask lets a UAV
        enter)."""
        n = self.n_cells
        moves = np.where(self.legal, self.target, -1)  # a move the mask refuses leads nowhere
        far = hop_distances(moves, np.ones(n, dtype=bool), [[c] for c in range(n)])
        return np.where(far < 0, n, far).astype(np.int16)

    def moves_left(self, core: SwarmBatch) -> NDArray[np.float64]:
        """Moves each UAV can still fly this frame ``(B, U)`` (slots and T_max)."""
        by_time = np.maximum(self.t_max_s - core.time_used_s, 0.0) / self.mean_move_s
        return np.minimum((self.n_slots - core.slot)[:, None], by_time) * core.active

    def features(
        self, core: SwarmBatch
    ) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
        """Planes ``(B, 9, rows, cols)``, own cells ``(B, U)`` (0 where inactive), UAV features
        ``(B, U, 3)`` and action features ``(B, U, 5, 5)``: the numbers of
        :meth:`features_numpy`, computed by the compiled :func:`planner.pomo.kernels.features_kernel`."""
        B, U, n = core.B, core.U, self.n_cells
        x = np.empty((B, N_PLANES, n), dtype=np.float32)
        uav_f = np.empty((B, U, len(UAV_FEATS)), dtype=np.float32)
        act_f = np.empty((B, U, N_ACTIONS, len(ACT_FEATS)), dtype=np.float32)
        pos = np.maximum(core.pos, 0)
        features_kernel(
            core.occupancy,
            core.remaining,
            core.covered,
            core.slot,
            pos,
            core.active,
            core.time_used_s,
            self.forbidden,
            self.energy_plane,
            self.target,
            self.energy,
            self.seconds,
            int(self.n_slots),
            float(self.t_max_s),
            float(self.mean_move_s),
            int(self.rows + self.cols),
            x,
            uav_f,
            act_f,
        )
        return x.reshape(B, N_PLANES, self.rows, self.cols), pos, uav_f, act_f

    def features_numpy(
        self, core: SwarmBatch
    ) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
        """:meth:`features` in whole-array numpy (the reference of the compiled kernel)."""
        B, U, n = core.B, core.U, self.n_cells
        x = np.zeros((B, N_PLANES, n), dtype=np.float32)
        x[:, 0] = 1.0
        x[:, 1] = core.occupancy > 0
        x[:, 2] = np.minimum(core.remaining, 5) / 5.0
        open_d = core.remaining > 0
        x[:, 3] = open_d
        x[:, 4] = core.covered
        x[:, 5] = self.forbidden
        x[:, 6] = (1.0 - core.slot / self.n_slots)[:, None]
        x[:, 7] = self.energy_plane
        ml = self.moves_left(core)
        pos = np.maximum(core.pos, 0)
        b, u = np.nonzero(core.active)
        x[b, 8, pos[b, u]] = ml[b, u] / (self.rows + self.cols)
        ar = np.arange(B)[:, None]
        uav_f = np.stack(
            [ml / (self.rows + self.cols), ml / self.n_slots, open_d[ar, pos]], -1
        ).astype(np.float32)
        tgt = self.target[pos]  # (B, U, 5)
        act_f = np.empty((B, U, N_ACTIONS, len(ACT_FEATS)), dtype=np.float32)
        act_f[..., 0] = 0.0
        act_f[:, :, 0, 0] = 1.0
        act_f[..., 1] = self.energy[pos]
        act_f[..., 2] = open_d[ar[:, :, None], tgt]
        act_f[..., 3] = ~core.covered[ar[:, :, None], tgt]
        act_f[..., 4] = (
            self.t_max_s - core.time_used_s[:, :, None] - self.seconds[pos]
        ) / self.t_max_s
        return x.reshape(B, N_PLANES, self.rows, self.cols), pos, uav_f, act_f

    def static_legal(self, core: SwarmBatch) -> NDArray[np.bool_]:
        """Moves legal whatever the other UAVs do ``(B, U, 5)``: on the grid, eqs. 6-7, T_max
        (the core's own checks, :func:`sim._kernels.move_uav_kernel`)."""
        pos = np.maximum(core.pos, 0)
        ok = self.legal[pos] & (
            core.time_used_s[:, :, None] + self.seconds[pos] <= self.t_max_s + 1e-9
        )
        ok[..., 0] = True
        return ok


def decide_in_order(
    core: SwarmBatch,
    tables: CellTables,
    logits: NDArray[np.float32],
    noise: NDArray[np.float64] | None,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Every UAV's move in index order: the best legal move by ``logits (B, U, 5)`` (plus Gumbel
    ``noise`` of the same shape, which samples from the masked softmax). A target is legal when
    :meth:`CellTables.static_legal` holds and no UAV is in it after the UAVs before this one
    moved. Returns actions ``(B, U)`` (0 where inactive) and the masks used ``(B, U, 5)``."""
    B, U = core.B, core.U
    actions = np.empty((B, U), dtype=np.int64)
    masks = np.empty((B, U, N_ACTIONS), dtype=bool)
    decide_kernel(
        np.ascontiguousarray(logits, dtype=np.float32),
        _NO_NOISE if noise is None else np.ascontiguousarray(noise, dtype=np.float64),
        np.maximum(core.pos, 0),
        core.active,
        core.done,
        core.occupancy.copy(),
        tables.target,
        tables.legal,
        tables.seconds,
        core.time_used_s,
        float(tables.t_max_s),
        actions,
        masks,
    )
    return actions, masks


_NO_NOISE = np.zeros((0, 0, 0))


def decide_in_order_numpy(
    core: SwarmBatch,
    tables: CellTables,
    logits: NDArray[np.float32],
    noise: NDArray[np.float64] | None,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """:func:`decide_in_order` in whole-array numpy (the reference the compiled kernel
    :func:`planner.pomo.kernels.decide_kernel` is tested against)."""
    B, U = core.B, core.U
    static = tables.static_legal(core)
    occ = core.occupancy.copy()
    pos = np.maximum(core.pos, 0)
    tgt = tables.target[pos]  # (B, U, 5)
    ar = np.arange(B)
    live = core.active & ~core.done[:, None]
    actions = np.zeros((B, U), dtype=np.int64)
    masks = np.zeros((B, U, N_ACTIONS), dtype=bool)
    s = logits if noise is None else logits + noise
    for u in range(U):
        if not live[:, u].any():
            continue
        m = static[:, u] & (occ[ar[:, None], tgt[:, u]] == 0)
        m[:, 0] = True
        m &= live[:, u, None]
        m[:, 0] |= ~live[:, u]
        masks[:, u] = m
        a = np.where(m, s[:, u], -np.inf).argmax(-1)
        a = np.where(live[:, u], a, 0)
        actions[:, u] = a
        mv = np.flatnonzero(a != 0)
        if len(mv):
            occ[mv, pos[mv, u]] -= 1
            occ[mv, tgt[mv, u, a[mv]]] += 1
    return actions, masks & live[:, :, None]


@dataclass
class Rollouts:
    """What :func:`fly` returns. ``T`` slots flown, ``N`` envs, ``U`` agent slots."""

    returns: NDArray[np.float64]  # (N,) J of each env from its start state
    actions: NDArray[np.int64]  # (T, N, U)
    metrics: dict[str, NDArray[np.float64]]  # SwarmBatch.metrics() at the end, each (N,)
    slot_rewards: NDArray[np.float64]  # (T, N) the swarm's reward of each slot (terminal included)
    record: list[tuple] = field(
        default_factory=list
    )  # per slot (x, pos, tgt, uav_f, act_f, mask, a)


def fly(
    net: PomoNet,
    core: SwarmBatch,
    tables: CellTables,
    *,
    views: torch.Tensor,
    rng: np.random.Generator | None,
    greedy: NDArray[np.bool_] | None = None,
    record: bool = False,
    prune: bool = False,
    floor: float = -np.inf,
    bias: Bias | None = None,
    forward: Forward | None = None,
) -> Rollouts:
    """Fly every env of ``core`` to the end of its frame with the policy.

    :param views: ``(N,)`` symmetry of each env (:func:`trunk_sym`, :func:`views_of`).
    :param rng: source of the Gumbel noise (sampling); ``None`` decodes every env greedily.
    :param greedy: ``(N,)`` envs that take the argmax move even when ``rng`` is given.
    :param record: keep each slot's inputs, masks and actions (for the policy gradient).
    :param prune: stop an env once even :func:`return_bound` cannot lift it above the best
        finished env (its return is then ``-inf``): the best env and its return are unchanged.
    :param floor: with ``prune``, also stop an env that cannot beat this return (the best of an
        earlier search round): the best env is unchanged whenever it beats ``floor``.
    :param bias: added to the logits before the noise: ``bias(core, targets)`` of the target
        cells ``(N, U, 5)`` gives ``(N, U, 5)`` (the search's repair rounds,
        :func:`planner.pomo.planner.demand_bias`).
    :param forward: the logits of the live envs from numpy arrays ``(x, pos, tgt, uav_f, act_f,
        views)`` instead of :func:`logits_sym` (the search's
        :meth:`planner.pomo.fused.FusedForward.logits`, the same logits to float rounding);
        not with ``record``, whose inputs feed the policy gradient.
    """
    if forward is not None and record:
        raise ValueError("fly: forward= is an inference path; record=True needs logits_sym")
    N = core.B
    ret = np.zeros(N)
    pruned = np.zeros(N, dtype=bool)
    acts: list[NDArray[np.int64]] = []
    rews: list[NDArray[np.float64]] = []
    rec: list[tuple] = []
    views_np = views.numpy()
    # inference tensors cannot be saved for backward: the recorded inputs need no_grad
    with torch.no_grad() if record else torch.inference_mode():
        while not core.done.all():
            x, pos, uav_f, act_f = tables.features(core)
            tgt = tables.target[pos]
            live = np.flatnonzero(~core.done)
            if forward is not None:
                if len(live) == N:
                    logits = forward(x, pos, tgt, uav_f, act_f, views_np)
                else:  # envs whose frame is over take no decision
                    logits = np.zeros((N, core.U, N_ACTIONS), dtype=np.float32)
                    logits[live] = forward(
                        x[live], pos[live], tgt[live], uav_f[live], act_f[live], views_np[live]
                    )
            else:
                xt, pt, tt = torch.from_numpy(x), torch.from_numpy(pos), torch.from_numpy(tgt)
                uf, af = torch.from_numpy(uav_f), torch.from_numpy(act_f)
                logits = np.zeros((N, core.U, N_ACTIONS), dtype=np.float32)
                if len(live) == N:
                    logits[:] = logits_sym(net, xt, pt, tt, uf, af, views).numpy()
                else:  # envs whose frame is over take no decision: leave them out of the forward
                    li = torch.from_numpy(live)
                    logits[live] = logits_sym(
                        net, xt[li], pt[li], tt[li], uf[li], af[li], views[li]
                    ).numpy()
            if bias is not None:
                logits = logits + bias(core, tgt)
            noise = None
            if rng is not None:
                noise = rng.gumbel(size=logits.shape)
                if greedy is not None:
                    noise[greedy] = 0.0
            a, m = decide_in_order(core, tables, logits, noise)
            if record:
                rec.append((xt, pt, tt, uf, af, torch.from_numpy(m), torch.from_numpy(a)))
            r, _ = core.step(a)
            ret += r.sum(axis=1)
            acts.append(a)
            rews.append(r.sum(axis=1))
            if prune:
                finished = core.done & ~pruned
                live = ~core.done
                if (finished.any() or floor > -np.inf) and live.any():
                    best = max(ret[finished].max() if finished.any() else -np.inf, floor)
                    cut = live & (ret + return_bound(core) < best - 1e-9)
                    pruned |= cut
                    core.done |= cut  # the core leaves a done env untouched
    ret = np.where(pruned, -np.inf, ret)
    T = len(acts)
    stacked = np.stack(acts) if T else np.zeros((0, N, core.U), dtype=np.int64)
    rew = np.stack(rews) if T else np.zeros((0, N))
    return Rollouts(
        returns=ret, actions=stacked, metrics=core.metrics(), slot_rewards=rew, record=rec
    )


def return_bound(core: SwarmBatch) -> NDArray[np.float64]:
    """An upper bound ``(B,)`` of the return still to come in each env (docs/objective.md):
    every UAV that flies a slot (the active ones and the scheduled joins) earns at most
    ``w_valid`` in it, each uncovered non-strategic cell ``w_coverage`` once, and the unmet
    demand R at most ``w_strategic H(R)``; energy, blocked moves and unmet demand only cost."""
    w = core.w
    sc = core.model.scenario
    left = np.maximum(core.M - core.slot, 0)
    if sc.swarm.join_prob > 0:
        uavs = np.full(core.B, core.U)
    else:
        uavs = np.minimum(core.active.sum(1) + _joins_after(sc.swarm.schedule, core.slot), core.U)
    uncovered = (~core.covered & ~core.strategic).sum(1)
    r = core.remaining_total
    harmonic = np.cumsum(np.concatenate([[0.0], 1.0 / np.arange(1, max(int(r.max()), 0) + 1)]))
    return uavs * left * w.valid + w.coverage * uncovered + w.strategic * harmonic[r]


def _joins_after(schedule, slots: NDArray[np.int64]) -> NDArray[np.int64]:
    """``(B,)`` the scheduled joins after each env's slot (events with ``slot > s``)."""
    if not schedule:
        return np.zeros(len(slots), dtype=np.int64)
    at = np.array([e.slot for e in schedule], dtype=np.int64)
    joins = np.array([e.join for e in schedule], dtype=np.int64)
    return (joins[None, :] * (at[None, :] > slots[:, None])).sum(1)


def log_probs(
    net: PomoNet, record: list[tuple], views: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """From a :func:`fly` record, with gradients: per slot and env ``(T, N)``, the sum of
    log pi(a) over the UAVs' decisions, their summed entropy and the number of real decisions
    (those with more than one legal move; forced hovers and finished envs carry no gradient).
    All slots go through the trunk as one batch."""
    T = len(record)
    xs, ps, ts, ufs, afs, ms, acts = (torch.cat(z, 0) for z in zip(*record, strict=True))
    N = record[0][0].shape[0]
    rows = torch.nonzero((ms.sum(-1) > 1).any(-1)).squeeze(-1)  # (slot, env) with a choice
    lp_a = torch.zeros(T * N)
    ent = torch.zeros(T * N)
    cnt = torch.zeros(T * N)
    if len(rows):
        m = ms[rows]
        h = trunk_sym(net, xs[rows], views.repeat(T)[rows])
        logits = net.readout(h, ps[rows], ts[rows], ufs[rows], afs[rows]).masked_fill(~m, -1e9)
        lp = torch.log_softmax(logits, -1)
        real = (m.sum(-1) > 1).float()  # (rows, U)
        lp_a = lp_a.index_put(
            (rows,), (lp.gather(-1, acts[rows].unsqueeze(-1)).squeeze(-1) * real).sum(-1)
        )
        ent = ent.index_put((rows,), (-(lp.exp() * lp.masked_fill(~m, 0.0)).sum(-1) * real).sum(-1))
        cnt = cnt.index_put((rows,), real.sum(-1))
    return lp_a.reshape(T, N), ent.reshape(T, N), cnt.reshape(T, N)
