"""``SwarmBatch.step`` (one compiled call for the slot) against its definition: the UAVs'
``move_uav`` in index order, then the end-of-slot rules written out in numpy."""

from __future__ import annotations

import numpy as np

from sim.config import Scenario, parse_scenario
from sim.core import SwarmBatch
from sim.model import SystemModel


def _busy_scenario(battery: float) -> Scenario:
    """Scheduled and random joins and leaves, a small battery (``battery`` of the paper's: 0.05
    empties the swarm early, 0.3 lets most frames run to the end with demand unmet) and a tight
    T_max (UAVs that can no longer move): every branch of the end of a slot."""
    d = Scenario().model_dump()
    d["swarm"]["join_prob"] = 0.15
    d["swarm"]["leave_prob"] = 0.15
    d["swarm"]["schedule"] = [
        {"slot": 3, "join": 1, "leave": 0},
        {"slot": 6, "join": 0, "leave": 2},
    ]
    d["uav"]["battery_j"] = d["uav"]["battery_j"] * battery
    d["mission"]["t_max_s"] = 150.0
    return parse_scenario(d)


def _reference_end_slot(c: SwarmBatch) -> np.ndarray:
    """The end of a slot as the module docstring of sim.core states it, in whole-array numpy;
    returns the terminal reward ``(B, U)``."""
    live = ~c.done
    c.slot += live
    sc = c.model.scenario
    low = c.active & live[:, None] & (c.battery_j < sc.uav.low_battery_fraction * sc.uav.battery_j)
    if low.any():
        c._deactivate(low)
    ids = np.flatnonzero(live)
    if len(ids):
        c._apply_events(ids, c.slot[ids])
    trunc = live & (c.slot >= c.M)
    n_act = c.active.sum(axis=1)
    complete = (c.remaining_total == 0) & c.covered.all(axis=1)
    can_act = (c.active & (c.time_used_s + np.min(c._move_s[:, 1:]) <= c.t_max_s)).any(axis=1)
    term = live & (complete | (n_act == 0) | ~can_act) & ~trunc
    ending = term | trunc
    pen = np.where(ending, c.w.unmet_demand * c.remaining_total / np.maximum(n_act, 1), 0.0)
    hover_r = c.w.valid - c.w.energy * c._hover_e / c.model.energy_ref_j
    bonus = np.where(term, np.maximum(c.M - c.slot, 0) * hover_r, 0.0)
    c.done |= ending
    return (bonus - pen)[:, None] * c.active


def test_step_is_the_moves_in_index_order_then_the_end_of_slot():
    seen = {"terminated": 0, "truncated": 0, "terminal_rewards": 0, "blocked": 0, "left": 0}
    for battery in (0.05, 0.3):
        model = SystemModel.from_scenario(_busy_scenario(battery))
        a, b = SwarmBatch(model, 16), SwarmBatch(model, 16)
        for c in (a, b):
            c.reset(list(range(16)), n_active=np.arange(16) % 4 + 2)
        rng = np.random.default_rng(7)
        for _ in range(model.scenario.mission.slots + 1):
            acts = rng.integers(0, 5, size=(a.B, a.U))
            got, res = a.step(acts)
            want = np.zeros((b.B, b.U))
            for u in range(b.U):
                want[:, u] = b.move_uav(u, acts[:, u])
            want += _reference_end_slot(b)
            np.testing.assert_array_equal(got, want)
            for name in a.state_fields:
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            seen["terminated"] += int(res.terminated.sum())
            seen["truncated"] += int(res.truncated.sum())
            seen["terminal_rewards"] += int((res.terminal_reward != 0).any(axis=1).sum())
            seen["left"] += int(res.left.sum())
        assert a.done.all()
        seen["blocked"] += int(a.blocked_count.sum())
    # every branch was taken: early ends, truncations, end-of-frame rewards, blocks, leaves
    assert min(seen.values()) > 0, seen
    assert seen["terminated"] + seen["truncated"] == 32  # each env ended exactly once
