"""Each learner trains on a tiny budget, its loss falls, and a seed fixes everything."""

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

from planner.baselines.learned import MetaPlanner, SharedPlanner
from planner.baselines.meta import train_batched
from planner.baselines.sb3 import train_sb3
from planner.configs import MetaConfig, SB3Config
from sim.config import Scenario

TINY = MetaConfig(
    tasks_per_batch=4, envs_per_task=2, checkpoint_every=10**6, gae_lambda=1.0, outer_lr=3e-3
)


def _tiny(**kw: Any) -> MetaConfig:
    return dataclasses.replace(TINY, **kw)


def _falls(values: list[float]) -> bool:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    k = max(1, len(v) // 4)
    return v[-k:].mean() < v[:k].mean()


@pytest.mark.parametrize(
    "algo,cfg",
    [
        ("meta", _tiny(episodes=25)),
        ("meta", _tiny(episodes=25, first_order=True, adapt_steps=2)),
        ("shared", _tiny(episodes=25)),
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
    assert len(r.history) >= episodes
    logged = [(1.0 - h[key]) if "explained" in key else h[key] for h in r.history if key in h]
    losses = [v for i, v in enumerate(logged) if i == 0 or v != logged[i - 1]]  # one per update
    assert len(losses) >= 2
    assert _falls(losses)


def test_meta_same_seed_same_actions(tmp_path):
    cfg = _tiny(episodes=3)
    a = train_batched(Scenario(), cfg, algo="meta", out=tmp_path / "a")
    b = train_batched(Scenario(), cfg, algo="meta", out=tmp_path / "b")
    pa = torch.load(a.path / "policy.pt", weights_only=True)["state_dict"]
    pb = torch.load(b.path / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    plans = [MetaPlanner(Scenario(), policy_path=r.path / "policy.pt").plan() for r in (a, b)]
    assert plans[0].uavs == plans[1].uavs


def test_sb3_same_seed_same_actions(tmp_path):
    from planner.baselines.learned import PPOPlanner

    runs = [
        train_sb3(Scenario(), SB3Config(episodes=6, seed=3), algo="ppo", out=tmp_path / k)
        for k in "ab"
    ]
    plans = [PPOPlanner(Scenario(), policy_path=r.policy_file).plan() for r in runs]
    assert plans[0].uavs == plans[1].uavs


def test_resume_continues_the_run(tmp_path):
    cfg = _tiny(episodes=3)
    first = train_batched(Scenario(), cfg, algo="shared", out=tmp_path)
    more = _tiny(episodes=5)
    again = train_batched(Scenario(), more, algo="shared", out=tmp_path, resume=True)
    assert again.path == first.path
    assert len(again.history) == 2
    assert SharedPlanner(Scenario(), policy_path=again.path / "policy.pt").plan().n_uav == 4


@pytest.mark.parametrize("algo", ["ppo", "a2c", "dqn"])
def test_sb3_learners_train_without_blocked_moves(algo, tmp_path):
    """Fair baselines: PPO is MaskablePPO, A2C/DQN fly an illegal move as a hover, so no training
    episode contains a blocked move; the sample budget stops training where it says."""
    from sb3_contrib import MaskablePPO

    from planner.baselines.sb3 import LegalMoveWrapper

    cfg = SB3Config(episodes=10**6, samples=1200, seed=1)
    r = train_sb3(Scenario(), cfg, algo=algo, out=tmp_path)
    model = r.model
    assert isinstance(model, MaskablePPO) == (algo == "ppo")
    assert isinstance(model.get_env().envs[0].env, LegalMoveWrapper) == (algo != "ppo")
    assert 1200 <= r.samples < 1200 + 2048 + 24 * 8
    assert r.history and all(h["blocked_moves"] == 0 for h in r.history)


def test_sb3_resume_continues_the_run(tmp_path):
    first = train_sb3(Scenario(), SB3Config(episodes=4, seed=2), algo="a2c", out=tmp_path)
    again = train_sb3(
        Scenario(), SB3Config(episodes=8, seed=2), algo="a2c", out=tmp_path, resume=True
    )
    assert again.path == first.path
    assert again.samples > first.samples


def test_every_trainer_returns_one_result_type(tmp_path):
    """train_any returns a TrainResult for the batched and the SB3 learners alike (the SB3
    learner object dropped), and refuses a config of another learner's type."""
    from planner.train_result import TrainResult
    from planner.training import train_any
    from sim.errors import SwarmplanError

    runs = {
        "shared": train_any("shared", Scenario(), out=tmp_path, cfg=_tiny(episodes=1)),
        "a2c": train_any("a2c", Scenario(), out=tmp_path, cfg=SB3Config(episodes=1, seed=4)),
    }
    for algo, r in runs.items():
        assert type(r) is TrainResult, algo
        assert r.model is None and r.samples > 0 and r.wall_s > 0
        assert r.policy_file.exists() and r.run.startswith(f"paper__{algo}__")
    with pytest.raises(TypeError, match="cfg: ppo trains with a SB3Config, got MetaConfig"):
        train_any("ppo", Scenario(), out=tmp_path, cfg=_tiny(episodes=1))
    with pytest.raises(SwarmplanError, match="wrote no files"):
        _ = TrainResult(run="a2c", path=None, history=[], samples=0, wall_s=0.0).policy_file


def test_train_shipped_side_by_side_gives_the_same_files_as_one_after_the_other(
    tmp_path, monkeypatch
):
    """train-shipped with 2 worker processes writes each learner's policy as a run in this
    process does (the configs travel with the jobs)."""
    import planner.training as training
    from planner.configs import PomoConfig

    tiny = {
        "shared": _tiny(episodes=2, seed=3),
        "pomo": PomoConfig(seed=1, episodes=2, instances=2, rollouts=4, channels=8, layers=2),
    }
    monkeypatch.setattr(training, "SHIPPED", tiny)
    seq = training.train_shipped(out=tmp_path / "seq", workers=1)
    par = training.train_shipped(out=tmp_path / "par", workers=2)
    assert list(seq) == list(par) == ["shared", "pomo"]
    for algo in tiny:
        a = torch.load(seq[algo], map_location="cpu", weights_only=False)
        b = torch.load(par[algo], map_location="cpu", weights_only=False)
        sa, sb = a["state_dict"], b["state_dict"]
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa), algo
    with pytest.raises(ValueError, match="workers"):
        training.train_shipped(out=tmp_path / "x", workers=0)
