"""``pomo``: a fully convolutional policy (:mod:`planner.pomo.net`) trained with POMO's
shared-baseline REINFORCE (:mod:`planner.pomo.train`) and searched at decision time.

Kwon et al., "POMO: Policy Optimization with Multiple Optima for Reinforcement Learning",
NeurIPS 2020: many rollouts of one instance share their mean return as the baseline, and at
inference the instance's symmetries (here the grid's 8, or 4 for a rectangular grid) give as
many views of it; the best rollout is kept.

**Decision-time search** (:func:`search`): from the current state (the start of the
frame, or a mid-frame state after a join or a leave), one :class:`~sim.core.SwarmBatch` of
``G * (S + 1)`` copies is flown to the end of the frame: for each of the G symmetries one greedy
(argmax) decode and S sampled rollouts. The plan is the rollout with the highest J
(docs/objective.md) from that state; ties go to the lowest env index (the identity's greedy
decode first). A rollout that even an upper bound of the return still to come cannot lift
above the best finished one is stopped early (:func:`planner.pomo.net.return_bound`): the
chosen plan is the same. The policy runs through :class:`planner.pomo.fused.FusedForward`
(compiled kernels around torch's matrix products: the logits of the torch forward to float
rounding, about half its time on the paper's grid). S is fixed by the problem size (:func:`samples_per_view`), never by a
clock, so the same seed, policy and state give the same plan. No heuristic plan is a candidate.

**Repair rounds**: while the best rollout leaves strategic demand unmet, up to
:data:`REPAIR_ROUNDS` more batches of as many rollouts are flown, every one sampled, half of them
with a small logit bonus for moves towards the demand left (:func:`demand_bias`); each round
prunes against the best J so far, and the plan is still the rollout with the highest J. A plan
that serves all demand in the first round is the plan of the plain search.

**Size bound**: grids up to :data:`MAX_SIDE` x :data:`MAX_SIDE` and :data:`MAX_UAV_SLOTS`
agent slots; beyond, :class:`PlanSizeError` names the field. The work per plan is bounded by the
cost model of :func:`samples_per_view` (16 to 128 rollouts of the frame's slots left), times
``1 + REPAIR_ROUNDS`` when demand stays unmet.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from planner.base import FramePlanner, Plan, SwarmState, register_planner
from planner.pomo.fused import FusedForward
from planner.pomo.net import Bias, CellTables, PomoNet, fly, transforms_for, views_of
from sim.core import SwarmBatch
from sim.errors import SwarmplanError

__all__ = [
    "MAX_SIDE",
    "MAX_UAV_SLOTS",
    "BUDGET_PER_CELL_SLOT",
    "REPAIR_ROUNDS",
    "REPAIR_BIAS",
    "demand_bias",
    "PlanSizeError",
    "PomoPlanner",
    "samples_per_view",
    "save_pomo",
    "load_pomo",
    "search",
    "replicate",
]

log = logging.getLogger(__name__)

#: largest grid side the planner accepts (cells)
MAX_SIDE = 16
#: most agent slots (UAVs, joins included) the planner accepts
MAX_UAV_SLOTS = 32
#: the cost model of one plan, in cost units of about 1 ms of one core of the (loaded)
#: development machine: each slot flown costs ``F0 + F1 U`` (the per-slot work in Python) and
#: each rollout in it ``G0 n_cells + G1 U`` (trunk and readout); fitted to measured plans before
#: the exact speed-ups of planner.pomo.kernels and logits_sym (same plans, about 0.7-0.8x the
#: time), and deliberately not refitted: a refit would change S and so the plans
COST_F0, COST_F1, COST_G0, COST_G1 = 1.2, 0.03, 1.3e-3, 1.07e-3
#: the budget of one plan, cost units per cell and slot left: 48 for 7 UAVs on the paper's 5x5
#: grid (24 slots), 438 for 12 UAVs on 12x12 (38 slots), the ratio of issue 10's two targets
BUDGET_PER_CELL_SLOT = 0.08
#: sampled rollouts per view at most, and rollouts per plan at least (16: with fewer, the
#: small grids lose demand units that one sample per view recovers)
MAX_SAMPLES, MIN_ROLLOUTS = 15, 16
#: extra rounds of the search while its best rollout leaves strategic demand unmet, each as
#: many rollouts as the first, all sampled (a plan costs at most 1 + REPAIR_ROUNDS times its
#: budget; a plan that serves all demand in the first round costs what it did before)
REPAIR_ROUNDS = 5
#: logit bonus per move that brings a UAV one hop nearer to unmet demand, in every other rollout
#: of a repair round (the others sample the policy as it is)
REPAIR_BIAS = 0.5
FORMAT = "swarmplan-pomo-1"


class PlanSizeError(SwarmplanError, ValueError):
    """The scenario is larger than the planner's size bound (the message names the field)."""


def samples_per_view(n_views: int, n_cells: int, n_uav_slots: int, slots_left: int) -> int:
    """S, the sampled rollouts per symmetry, from the problem size alone (no clock): the most
    rollouts ``G (S + 1)`` whose modelled cost ``slots (F0 + F1 U) + G (S + 1) slots (G0 cells +
    G1 U)`` fits ``BUDGET_PER_CELL_SLOT * cells * slots``, at least ``MIN_ROLLOUTS`` rollouts in
    all and at most 15 samples per view."""
    slots = max(int(slots_left), 1)
    g = max(n_views, 1)
    budget = BUDGET_PER_CELL_SLOT * n_cells * slots
    fixed = slots * (COST_F0 + COST_F1 * n_uav_slots)
    per_rollout = slots * (COST_G0 * n_cells + COST_G1 * n_uav_slots)
    s = int(np.floor((budget - fixed) / per_rollout / g)) - 1
    return int(np.clip(s, -(-MIN_ROLLOUTS // g) - 1, MAX_SAMPLES))


def save_pomo(path: str | Path, net: PomoNet, *, config: dict[str, Any]) -> None:
    """Write a policy file (weights as float16: the shipped file stays small)."""
    torch.save(
        {
            "algo": "pomo",
            "format": FORMAT,
            "channels": net.channels,
            "layers": net.layers,
            "head_hidden": net.head_hidden,
            "state_dict": {k: v.detach().to(torch.float16) for k, v in net.state_dict().items()},
            "config": config,
        },
        path,
    )


def load_pomo(path: str | Path) -> tuple[PomoNet, dict[str, Any]]:
    """The network of a policy file and its blob."""
    from planner.baselines.learned import PolicyError

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as err:
        raise PolicyError(
            f"policy file {path} for planner 'pomo' does not exist; run "
            "`swarmplan train-shipped --only pomo` or give policy_path= of a run's policy.pt"
        ) from err
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise PolicyError(f"{path} is not a pomo policy file (format {FORMAT!r})")
    net = PomoNet(blob["channels"], blob["layers"], blob["head_hidden"])
    net.load_state_dict({k: v.float() for k, v in blob["state_dict"].items()})
    net.eval()
    return net.inference_layout(), blob


def replicate(core: SwarmBatch, b: int, n: int) -> SwarmBatch:
    """A batch of ``n`` copies of env ``b`` of ``core`` (state arrays and random generator):
    :meth:`SwarmBatch.clone` with the generators copied by state instead of deep copies."""
    new = SwarmBatch(core.model, n, n_slots=core.U)
    for name in core.state_fields:
        src = getattr(core, name)
        setattr(new, name, np.repeat(src[b : b + 1], n, axis=0))
    src_bits = core.rngs[b].bit_generator
    kind, state = type(src_bits), src_bits.state
    seeded = np.random.SeedSequence(0)  # a fixed seed, overwritten: no draw from the OS
    rngs = []
    for _ in range(n):
        bits = kind(seeded)
        bits.state = state
        rngs.append(np.random.Generator(bits))
    new.rngs = rngs
    return new


def search(
    net: PomoNet,
    core: SwarmBatch,
    tables: CellTables,
    *,
    b: int = 0,
    samples: int | None,
    seed: int,
    forward: FusedForward | None = None,
    repair: bool = True,
) -> tuple[NDArray[np.int64], float, int, int]:
    """The best rollout from env ``b``'s state: its joint moves ``(T, U)``, its J, the number
    of rollouts flown and of rounds (module docstring). ``repair``: while the best rollout leaves
    demand unmet, fly up to :data:`REPAIR_ROUNDS` more rounds of as many sampled rollouts, half
    of them nudged towards the demand left (:func:`demand_bias`); never with ``samples=0``.
    ``forward``: the compiled forward pass of ``net`` on this grid
    (:class:`planner.pomo.fused.FusedForward`); ``None``: torch's (the same logits to float
    rounding)."""
    views = transforms_for(tables.rows, tables.cols)
    G = len(views)
    slots_left = int(tables.n_slots - core.slot[b])
    S = samples
    if S is None:
        S = samples_per_view(G, tables.n_cells, core.U, slots_left)
    per = S + 1
    groups = [(i * per, (i + 1) * per, k) for i, k in enumerate(views)]
    greedy = np.zeros(G * per, dtype=bool)
    greedy[::per] = True
    view_ids = views_of(groups)
    nudge = demand_bias(tables, REPAIR_BIAS)
    best_a: NDArray[np.int64] | None = None
    best_j, flown, rounds, unmet = -np.inf, 0, 0, 0
    for k in range(1 + (REPAIR_ROUNDS if repair and S > 0 else 0)):
        batch = replicate(core, b, G * per)
        # round 0 keeps the stream of the plain search; a repair round draws its own, and
        # samples every rollout (the greedy decodes would repeat round 0's)
        key = [int(seed), int(core.slot[b])] + ([k] if k else [])
        r = fly(
            net,
            batch,
            tables,
            views=view_ids,
            rng=np.random.default_rng(key),
            greedy=greedy if k == 0 else None,
            prune=True,
            floor=best_j,
            bias=None if k == 0 else nudge,
            forward=forward.logits if forward is not None else None,
        )
        flown += G * per
        rounds += 1
        i = int(np.argmax(r.returns))
        if r.returns[i] > best_j:
            best_a, best_j = r.actions[:, i].copy(), float(r.returns[i])
            unmet = int(batch.remaining_total[i])
        if unmet == 0:
            break
    assert best_a is not None  # round 0 has no floor: its best rollout is finite
    return best_a, best_j, flown, rounds


def demand_bias(tables: CellTables, weight: float) -> Bias:
    """The repair rounds' nudge: in the even envs, ``weight`` times the hops a move gains
    towards the nearest cell with demand left (:attr:`CellTables.hops`); the odd envs, and an
    env whose demand is all served, get none. The policy still decides every move."""

    def bias(core: SwarmBatch, targets: NDArray[np.int64]) -> NDArray[np.float32]:
        open_ = core.remaining > 0  # (N, n_cells)
        N, U, A = targets.shape
        d = tables.hops[targets.reshape(N, U * A)]  # (N, U * A, n_cells)
        d = np.where(open_[:, None, :], d, tables.n_cells).min(-1).reshape(N, U, A)
        w = np.where(np.arange(N) % 2 == 0, weight, 0.0) * open_.any(1)
        return (-w[:, None, None] * (d - d[:, :, :1])).astype(np.float32)

    return bias


@register_planner("pomo")
class PomoPlanner(FramePlanner):
    """POMO-trained conv policy with symmetry-augmented sampling search (module docstring).

    :param scenario: the scenario to plan (any grid up to 16 x 16).
    :param policy_path: a ``policy.pt`` of a pomo run (default: the shipped one).
    :param samples: sampled rollouts per symmetry (default: :func:`samples_per_view`; 0: only
        the G greedy decodes).
    :param seed: seed of the sampling (same seed and state, same plan).

    Other keywords are accepted and ignored (``time_limit_s``: the search is sized by the
    problem, not by a clock), except ``checkpoint``, an alias of ``policy_path``.
    """

    deterministic = True

    def __init__(
        self,
        scenario,
        policy_path: str | Path | None = None,
        samples: int | None = None,
        seed: int = 0,
        **kwargs: Any,
    ) -> None:
        rows, cols = scenario.grid.rows, scenario.grid.cols
        if rows > MAX_SIDE or cols > MAX_SIDE:
            raise PlanSizeError(
                f"grid: {rows}x{cols} is larger than the pomo planner's bound "
                f"{MAX_SIDE}x{MAX_SIDE}; use a coarser grid (grid.rows, grid.cols <= {MAX_SIDE})"
            )
        if scenario.uav.max_count > MAX_UAV_SLOTS:
            raise PlanSizeError(
                f"uav.max_count: {scenario.uav.max_count} exceeds the pomo planner's bound "
                f"{MAX_UAV_SLOTS}; plan at most {MAX_UAV_SLOTS} UAVs"
            )
        if samples is not None and not 0 <= int(samples) <= 256:
            raise PlanSizeError(
                f"samples: {samples} must be within 0..256 (0: the greedy decodes only)"
            )
        super().__init__(scenario)
        from planner.baselines.learned import shipped_policy_path

        torch.set_num_threads(1)
        if policy_path is None and kwargs.get("checkpoint") is not None:
            policy_path = kwargs["checkpoint"]  # the service's --policy-checkpoint
        path = Path(policy_path) if policy_path is not None else shipped_policy_path("pomo")
        self.net, self.blob = load_pomo(path)
        self.tables = CellTables(self.model)
        #: the search's forward pass (None: torch's logits_sym, the same plans to float rounding)
        self.forward: FusedForward | None = FusedForward(self.net, self.model.rows, self.model.cols)
        self.samples = None if samples is None else int(samples)
        self.seed = int(seed)
        self.value: list[float] = []
        self.n_rollouts = 0
        #: search rounds of the last plan (1 + the repair rounds it needed)
        self.n_rounds = 0

    def begin_frame(self, core: SwarmBatch) -> None:
        self._seq: list[NDArray[np.int64]] = []
        self._start_slot = core.slot.copy()
        self.value = []
        for b in range(core.B):
            seq, j, n, k = search(
                self.net,
                core,
                self.tables,
                b=b,
                samples=self.samples,
                seed=self.seed,
                forward=self.forward,
            )
            self._seq.append(seq)
            self.value.append(j)
            self.n_rollouts, self.n_rounds = n, k

    def plan(self, state: SwarmState | None = None) -> Plan:
        plan = super().plan(state)
        plan.extra["solve_ms"] = self.solve_ms
        plan.extra["rollouts"] = self.n_rollouts
        plan.extra["search_rounds"] = self.n_rounds
        plan.extra["predicted_return"] = self.value[0] if self.value else float("nan")
        return plan
