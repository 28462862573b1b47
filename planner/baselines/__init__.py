"""The planners ``pomo`` and ``exact`` are measured against: the paper's meta-RL and the rest.

``meta`` (MAML with an actor-critic inner loop, and ``shared``, the zero-shot actor-critic),
``nets`` (their network and batched rollout), ``sb3`` (PPO, A2C, DQN on Stable-Baselines3),
``learned`` (the planners that serve those policies) and ``classical`` (greedy, lawnmower).
"""

from planner.baselines.classical import GreedyPlanner, LawnmowerPlanner
from planner.baselines.learned import (
    MetaPlanner,
    PolicyError,
    SB3Planner,
    SharedPlanner,
    shipped_policy_path,
)
from planner.baselines.meta import adapt, load_policy, save_policy, train_batched
from planner.baselines.nets import ActorCritic, choose_in_order
from planner.baselines.sb3 import SB3_ALGOS, load_sb3_policy, save_sb3_policy, train_sb3

__all__ = [
    "SB3_ALGOS",
    "ActorCritic",
    "GreedyPlanner",
    "LawnmowerPlanner",
    "MetaPlanner",
    "PolicyError",
    "SB3Planner",
    "SharedPlanner",
    "adapt",
    "choose_in_order",
    "load_policy",
    "load_sb3_policy",
    "save_policy",
    "save_sb3_policy",
    "shipped_policy_path",
    "train_batched",
    "train_sb3",
]
