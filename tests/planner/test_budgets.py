"""Equal sample budgets: meta, shared and pomo stop at a budget of UAV decisions as the SB3
learners do, and ``experiment paper --scale equal`` gives every learner the same one."""

from __future__ import annotations

import dataclasses

import pytest

from planner.configs import MetaConfig, PomoConfig
from planner.experiments.paper.jobs import EQUAL_SAMPLES, LEARNERS, SCALES
from planner.training import train_any
from sim.config import Scenario


@pytest.mark.parametrize("algo", ["meta", "shared"])
def test_batched_learners_stop_at_their_sample_budget(tmp_path, algo):
    cfg = MetaConfig(episodes=50, tasks_per_batch=2, envs_per_task=2, samples=1)
    r = train_any(algo, Scenario(), out=tmp_path, cfg=cfg)
    assert len(r.history) == 1 and r.samples >= 1  # the first iteration reaches the budget
    full = train_any(
        algo, Scenario(), out=tmp_path / "b", cfg=dataclasses.replace(cfg, episodes=3, samples=0)
    )
    assert len(full.history) == 3


def test_pomo_stops_at_its_sample_budget(tmp_path):
    cfg = PomoConfig(episodes=50, instances=2, rollouts=4, max_side=6, samples=1)
    r = train_any("pomo", Scenario(), out=tmp_path, cfg=cfg)
    assert len(r.history) == 1 and r.samples >= 1
    assert r.policy_file.is_file()


def test_the_equal_scale_gives_every_learner_the_same_budget():
    S = SCALES["equal"]
    budgets = {a: S["sb3" if a in ("ppo", "a2c", "dqn") else a].samples for a in LEARNERS}
    assert set(budgets.values()) == {EQUAL_SAMPLES}
    # the budget, not the episode count, ends each run (pomo: its schedule ends near it)
    assert S["meta"].episodes * 64 > EQUAL_SAMPLES and S["sb3"].episodes * 24 > EQUAL_SAMPLES
    p = S["pomo"]
    assert p.episodes * p.instances * p.rollouts * 3 * 24 > EQUAL_SAMPLES  # U >= 3, 24+ slots
