"""Each learner trains on a tiny budget, its loss falls, and a seed fixes everything."""

import numpy as np
import pytest
import torch

from planner.configs import MetaConfig, SB3Config
from planner.learned import MetaPlanner, SharedPlanner
from planner.meta import train_batched
from planner.sb3 import train_sb3
from sim.config import Scenario

TINY = {
    "tasks_per_batch": 4,
    "envs_per_task": 2,
    "checkpoint_every": 10**6,
    "gae_lambda": 1.0,
    "outer_lr": 3e-3,
}


def _falls(values: list[float]) -> bool:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    k = max(1, len(v) // 4)
    return v[-k:].mean() < v[:k].mean()


@pytest.mark.parametrize(
    "algo,cfg",
    [
        ("meta", MetaConfig(episodes=25, **TINY)),
        ("meta", MetaConfig(episodes=25, first_order=True, adapt_steps=2, **TINY)),
        ("shared", MetaConfig(episodes=25, **TINY)),
    ],
)
def test_batched_learner_loss_falls(algo, cfg, tmp_path):
    r = train_batched(Scenario(), cfg, algo=algo, out=tmp_path)
    assert len(r.history) == cfg.episodes
    assert _falls([h["losses/value_loss"] for h in r.history])
    assert (r.path / "policy.pt").exists() and (r.path / "metrics.csv").exists()
    assert r.path.name.startswith(f"paper__{algo}__0__")


# PPO/A2C fit the critic to returns that grow as the policy improves, so their raw value loss
# need not fall on a tiny budget; A2C's normalised critic loss 1 - explained variance does.
# MaskablePPO (no blocked moves, so returns barely move at first) starts near zero explained
# variance; its raw value loss falls over 80 frames.
@pytest.mark.parametrize(
    "algo,key,episodes",
    [
        ("ppo", "losses/value_loss", 80),
        ("a2c", "losses/explained_variance", 40),
        ("dqn", "losses/loss", 30),
    ],
)
def test_sb3_learner_loss_falls(algo, key, episodes, tmp_path):
    lr = {"a2c": 3e-3}.get(algo, 7e-4)
    cfg = SB3Config(episodes=episodes, min_uavs=4, max_uavs=4, learning_rate=lr)
    r = train_sb3(Scenario(), cfg, algo=algo, out=tmp_path)
    assert len(r["history"]) >= episodes
    logged = [(1.0 - h[key]) if "explained" in key else h[key] for h in r["history"] if key in h]
    losses = [v for i, v in enumerate(logged) if i == 0 or v != logged[i - 1]]  # one per update
    assert len(losses) >= 2
    assert _falls(losses)


def test_meta_same_seed_same_actions(tmp_path):
    cfg = MetaConfig(episodes=3, **TINY)
    a = train_batched(Scenario(), cfg, algo="meta", out=tmp_path / "a")
    b = train_batched(Scenario(), cfg, algo="meta", out=tmp_path / "b")
    pa = torch.load(a.path / "policy.pt", weights_only=True)["state_dict"]
    pb = torch.load(b.path / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    plans = [MetaPlanner(Scenario(), policy_path=r.path / "policy.pt").plan() for r in (a, b)]
    assert plans[0].uavs == plans[1].uavs


def test_sb3_same_seed_same_actions(tmp_path):
    from planner.learned import PPOPlanner

    runs = [
        train_sb3(Scenario(), SB3Config(episodes=6, seed=3), algo="ppo", out=tmp_path / k)
        for k in "ab"
    ]
    plans = [PPOPlanner(Scenario(), policy_path=r["path"] / "policy.pt").plan() for r in runs]
    assert plans[0].uavs == plans[1].uavs


def test_resume_continues_the_run(tmp_path):
    cfg = MetaConfig(episodes=3, **TINY)
    first = train_batched(Scenario(), cfg, algo="shared", out=tmp_path)
    more = MetaConfig(episodes=5, **TINY)
    again = train_batched(Scenario(), more, algo="shared", out=tmp_path, resume=True)
    assert again.path == first.path
    assert len(again.history) == 2
    assert SharedPlanner(Scenario(), policy_path=again.path / "policy.pt").plan().n_uav == 4


@pytest.mark.parametrize("algo", ["ppo", "a2c", "dqn"])
def test_sb3_learners_train_without_blocked_moves(algo, tmp_path):
    """Fair baselines: PPO is MaskablePPO, A2C/DQN fly an illegal move as a hover, so no training
    episode contains a blocked move; the sample budget stops training where it says."""
    from sb3_contrib import MaskablePPO

    from planner.sb3 import LegalMoveWrapper

    cfg = SB3Config(episodes=10**6, samples=1200, seed=1)
    r = train_sb3(Scenario(), cfg, algo=algo, out=tmp_path)
    model = r["model"]
    assert isinstance(model, MaskablePPO) == (algo == "ppo")
    assert isinstance(model.get_env().envs[0].env, LegalMoveWrapper) == (algo != "ppo")
    assert 1200 <= r["samples"] < 1200 + 2048 + 24 * 8
    assert r["history"] and all(h["blocked_moves"] == 0 for h in r["history"])


def test_sb3_resume_continues_the_run(tmp_path):
    first = train_sb3(Scenario(), SB3Config(episodes=4, seed=2), algo="a2c", out=tmp_path)
    again = train_sb3(
        Scenario(), SB3Config(episodes=8, seed=2), algo="a2c", out=tmp_path, resume=True
    )
    assert again["path"] == first["path"]
    assert again["samples"] > first["samples"]
