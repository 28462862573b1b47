"""The decision-time search's forward pass of :class:`~planner.pomo.net.PomoNet` (inference
only): the matrix products in torch (MKL), everything between them in compiled kernels.

At the search's sizes (8 to 64 small maps of 5 x 5 to 12 x 12 cells, 32 channels) the torch
forward of :func:`planner.pomo.net.logits_sym` spends most of its time in the set-up of about
sixty small operations per slot, not in arithmetic. Here the network's state is a cells-major
table ``(N * n_cells, F)`` (row ``i * n + j``: cell j of env i's transformed map), and a slot's
forward is about fifteen calls:

* the stem as one product with its im2col, which one kernel builds straight from the planes
  with each env's symmetry applied (:func:`planner.pomo.kernels.stem_cols_kernel`);
* each trunk layer as one product of the previous layer's im2col (a 3 x 3 dilated conv; the
  centre tap alone when the dilation passes the grid, as in :meth:`PomoNet.trunk`), then one
  kernel for the global pooling, its linear layer, the residual, the ReLU and the next layer's
  im2col (:func:`planner.pomo.kernels.pool_residual_kernel`);
* the readout: one kernel looks up the read cells through the inverse symmetry, two products
  and two kernels give the logits (:func:`planner.pomo.kernels.head_first_kernel`).

Where the table has more than :data:`GEMM_MAX_ROWS` rows (the large grids) the im2col outgrows
the cache, and :func:`planner.pomo.net.logits_sym` runs instead (torch's convolutions).

The network, the features and the order of the terms are those of :mod:`planner.pomo.net`;
the float32 sums inside a product or a pooling are formed in another order, so the logits agree
to float rounding (tested), not bit for bit. Training (:func:`planner.pomo.net.fly` with
``record=True``, :func:`planner.pomo.net.log_probs`) never uses this path.
"""

from __future__ import annotations

from typing import cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from planner.pomo.kernels import (
    head_first_kernel,
    head_last_kernel,
    pool_residual_kernel,
    readout_rows_kernel,
    relu_cols_kernel,
    stem_cols_kernel,
)
from planner.pomo.net import UAV_FEATS, PomoNet, _perms, logits_sym

__all__ = ["FusedForward", "GEMM_MAX_ROWS", "tap_table"]

#: the largest table (envs x cells) this forward pass runs; beyond, the im2col matrix outgrows
#: the cache and :func:`planner.pomo.net.logits_sym` runs (the same numbers as without this
#: module). Measured per 32-channel conv, im2col product vs torch's conv: 400 rows 0.16 vs
#: 0.16 ms, 1024 rows 0.45 vs 0.38 ms, 6912 rows 10.7 vs 2.0 ms
GEMM_MAX_ROWS = 800

_NO_TAPS = np.zeros((0, 9), dtype=np.int64)
_NO_COLS = np.zeros((0, 0), dtype=np.float32)


def _np32(t: torch.Tensor) -> NDArray[np.float32]:
    """A weight as a contiguous float32 numpy array (a copy)."""
    return np.array(t.detach().numpy(), dtype=np.float32, order="C")


def tap_table(rows: int, cols: int, dilation: int) -> NDArray[np.int64]:
    """``(n_cells, 9)``: the cell each 3x3 tap (row-major over ``(dy, dx)``) of a conv with
    ``dilation`` reads for each output cell, ``-1`` where the tap falls in the zero padding."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    out = np.full((rows * cols, 9), -1, dtype=np.int64)
    for t in range(9):
        dy, dx = (t // 3 - 1) * dilation, (t % 3 - 1) * dilation
        rr, cc = r + dy, c + dx
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        out[ok, t] = (rr * cols + cc)[ok]
    return out


class FusedForward:
    """:func:`planner.pomo.net.logits_sym` of ``net`` on a ``rows x cols`` grid (module
    docstring). The weights are copied once: a later change of ``net`` is not seen."""

    def __init__(self, net: PomoNet, rows: int, cols: int) -> None:
        self.net = net
        self.rows, self.cols, self.n = rows, cols, rows * cols
        with torch.no_grad():
            stem = net.stem
            assert stem.bias is not None
            self.c_in = int(stem.weight.shape[1])
            # im2col column t * C + c (tap t = 3 ky + kx) holds weight W[f, c, ky, kx]
            self.w_stem = stem.weight.permute(2, 3, 1, 0).reshape(9 * self.c_in, -1).contiguous()
            self.b_stem = stem.bias.detach().clone()
            #: per trunk layer: (im2col weight or centre tap, bias, taps or None)
            self.layers: list[tuple[torch.Tensor, torch.Tensor, NDArray | None]] = []
            for conv in cast(list[nn.Conv2d], list(net.convs)):
                d = conv.dilation[0]
                assert conv.bias is not None
                if d >= rows and d >= cols:  # only the centre tap is on the grid
                    w, taps = conv.weight[:, :, 1, 1].T, None
                else:
                    w = conv.weight.permute(2, 3, 1, 0).reshape(-1, conv.weight.shape[0])
                    taps = tap_table(rows, cols, d)
                self.layers.append((w.contiguous(), conv.bias.detach().clone(), taps))
            self.glob = [
                (_np32(g.weight.T), _np32(g.bias)) for g in cast(list[nn.Linear], list(net.glob))
            ]
            first, second, last = (cast(nn.Linear, net.head[i]) for i in (0, 2, 4))
            F, n_u = net.channels, len(UAV_FEATS)
            w = first.weight
            self.w_own = w[:, :F].T.contiguous()
            self.w_tgt = w[:, F : 2 * F].T.contiguous()
            self.w_u = _np32(w[:, 2 * F : 2 * F + n_u].T)
            self.w_a = _np32(w[:, 2 * F + n_u :].T)
            self.b1 = _np32(first.bias)
            self.w2, self.b2 = second.weight.T.contiguous(), second.bias.detach().clone()
            self.w3, self.b3 = _np32(last.weight[0]), float(last.bias[0])
        fwd, inv = _perms(rows, cols)
        self.fwd, self.inv = fwd.numpy().copy(), inv.numpy().copy()
        self.stem_taps = tap_table(rows, cols, 1)

    def trunk_cells(self, x: NDArray[np.float32], views: NDArray[np.int64]) -> torch.Tensor:
        """The trunk on each env's transformed planes ``x (N, 9, n)`` (or ``(N, 9, rows,
        cols)``), as the table ``(N * n, F)``: row ``i * n + j`` is cell j of env i's map
        transformed by ``views[i]``."""
        N, n = x.shape[0], self.n
        M = N * n
        cols = np.empty((M, 9 * self.c_in), dtype=np.float32)
        stem_cols_kernel(
            np.ascontiguousarray(x, dtype=np.float32).reshape(N, self.c_in, n),
            np.ascontiguousarray(views, dtype=np.int64),
            self.fwd,
            self.stem_taps,
            cols,
        )
        F = self.w_stem.shape[1]
        body = torch.addmm(self.b_stem, torch.from_numpy(cols), self.w_stem)
        taps = self.layers[0][2] if self.layers else None
        cols = _NO_COLS if taps is None else np.empty((M, 9 * F), dtype=np.float32)
        relu_cols_kernel(body.numpy(), n, _NO_TAPS if taps is None else taps, cols)
        for k, (w, b, taps) in enumerate(self.layers):
            y = torch.addmm(b, body if taps is None else torch.from_numpy(cols), w)
            nxt = self.layers[k + 1][2] if k + 1 < len(self.layers) else None
            cols = _NO_COLS if nxt is None else np.empty((M, 9 * F), dtype=np.float32)
            wg, bg = self.glob[k]
            pool_residual_kernel(
                y.numpy(), body.numpy(), wg, bg, n, _NO_TAPS if nxt is None else nxt, cols
            )
            body = y
        return body

    def logits(
        self,
        x: NDArray[np.float32],
        pos: NDArray[np.int64],
        tgt: NDArray[np.int64],
        uav_f: NDArray[np.float32],
        act_f: NDArray[np.float32],
        views: NDArray[np.int64],
    ) -> NDArray[np.float32]:
        """Logits ``(N, U, 5)`` from the planes ``x (N, 9, ...)``, own cells ``pos (N, U)``,
        target cells ``tgt (N, U, 5)``, ``uav_f (N, U, 3)``, ``act_f (N, U, 5, 5)`` and the
        symmetry ids ``views (N,)`` (numpy arrays, as :meth:`CellTables.features` gives them)."""
        N, U = pos.shape
        A = tgt.shape[-1]
        R = N * U
        views = np.ascontiguousarray(views, dtype=np.int64)
        # the kernels index without bounds checks: the shapes and indices are checked here
        if not (
            x.shape[0] == N == views.shape[0]
            and x.size == N * self.c_in * self.n
            and tgt.shape[:2] == (N, U)
            and uav_f.shape[:2] == (N, U)
            and act_f.shape[:3] == (N, U, A)
        ):
            raise ValueError(f"FusedForward.logits: inconsistent shapes for {N} envs, {U} UAVs")
        if N and (
            views.min() < 0
            or views.max() > 7
            or min(pos.min(), tgt.min()) < 0
            or max(pos.max(), tgt.max()) >= self.n
        ):
            raise ValueError("FusedForward.logits: a view id or a cell index is out of range")
        if N * self.n > GEMM_MAX_ROWS:  # torch's convolutions are faster there
            with torch.inference_mode():
                return logits_sym(
                    self.net,
                    torch.from_numpy(np.ascontiguousarray(x)).reshape(N, -1, self.rows, self.cols),
                    torch.from_numpy(np.ascontiguousarray(pos)),
                    torch.from_numpy(np.ascontiguousarray(tgt)),
                    torch.from_numpy(np.ascontiguousarray(uav_f)),
                    torch.from_numpy(np.ascontiguousarray(act_f)),
                    torch.from_numpy(views),
                ).numpy()
        flat = self.trunk_cells(x, views)
        F = flat.shape[1]
        own = np.empty((R, F), dtype=np.float32)
        tcell = np.empty((R * A, F), dtype=np.float32)
        readout_rows_kernel(
            flat.numpy(),
            self.inv,
            views,
            np.ascontiguousarray(pos, dtype=np.int64),
            np.ascontiguousarray(tgt, dtype=np.int64),
            own,
            tcell,
        )
        p_own = torch.mm(torch.from_numpy(own), self.w_own)
        p_tgt = torch.mm(torch.from_numpy(tcell), self.w_tgt)
        H = self.w2.shape[0]
        z = np.empty((R * A, H), dtype=np.float32)
        head_first_kernel(
            p_own.numpy(),
            p_tgt.numpy(),
            np.ascontiguousarray(uav_f, dtype=np.float32).reshape(R, -1),
            np.ascontiguousarray(act_f, dtype=np.float32).reshape(R * A, -1),
            self.w_u,
            self.w_a,
            self.b1,
            z,
        )
        z2 = torch.addmm(self.b2, torch.from_numpy(z), self.w2)
        out = np.empty(R * A, dtype=np.float32)
        head_last_kernel(z2.numpy(), self.w3, self.b3, out)
        return out.reshape(N, U, A)
