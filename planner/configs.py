"""The learners' Config dataclasses, and Config dataclasses as CLI flags: each field's docstring
(the string literal after it, as in CleanRL/tyro) is its ``--help`` text.

The Configs live here rather than at the top of their training files (CleanRL's habit) so that
``swarmplan --help`` can list every flag without importing torch.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

_T = TypeVar("_T", bound="DataclassInstance")

__all__ = [
    "MetaConfig",
    "SB3Config",
    "PomoConfig",
    "field_docs",
    "add_config_args",
    "config_from_args",
]


@dataclass
class MetaConfig:
    seed: int = 0
    """seed of every generator of the run"""
    episodes: int = 300
    """outer iterations (Algorithm 1's episodes); each flies tasks_per_batch * envs_per_task frames per rollout"""
    samples: int = 0
    """sample budget in UAV decisions; when > 0 training stops after the iteration that reaches it (equal budgets across learners)"""
    tasks_per_batch: int = 16
    """tasks drawn per outer iteration"""
    envs_per_task: int = 16
    """frames flown in parallel per task and rollout"""
    adapt_steps: int = 1
    """K: inner actor-critic updates per task (meta only)"""
    inner_lr: float = 0.1
    """step size of the inner (adaptation) SGD update"""
    outer_lr: float = 1e-3
    """Adam learning rate of theta"""
    first_order: bool = False
    """first-order MAML: do not differentiate through the inner updates"""
    value_coef: float = 0.5
    """weight of the critic's squared error"""
    entropy_coef: float = 0.01
    """weight of the policy entropy bonus"""
    hidden: int = 64
    """width of the two hidden layers"""
    min_uavs: int = 3
    """smallest swarm of the task distribution"""
    max_uavs: int = 7
    """largest swarm of the task distribution"""
    paper_layout_prob: float = 0.25
    """share of tasks that use the scenario's own strategic cells and demands"""
    max_demand: int = 3
    """largest demand of a random strategic cell"""
    checkpoint_every: int = 50
    """outer iterations between checkpoints"""
    gamma: float = 0.99
    """discount factor (Table I's 0.85 weights the end-of-frame unmet penalty, 24 slots away, by 0.02: the learners then learn to hover)"""
    gae_lambda: float = 1.0
    """lambda of the critic's lambda-return targets (1: Monte-Carlo)"""
    threads: int = 1
    """torch CPU threads"""


@dataclass
class SB3Config:
    seed: int = 0
    """seed of the env, the swarm-size draws and the learner"""
    episodes: int = 300
    """training episodes (frames of the Gymnasium env)"""
    samples: int = 0
    """sample budget in UAV-steps (env steps); when > 0 training stops there instead of at episodes (equal budgets across learners)"""
    min_uavs: int = 3
    """smallest swarm drawn per episode"""
    max_uavs: int = 7
    """largest swarm drawn per episode"""
    gamma: float = 0.99
    """discount factor (the batched learners use the same)"""
    learning_rate: float = 7e-4
    """learning rate of the SB3 optimiser"""
    hidden: int = 64
    """width of the two hidden layers (net_arch [hidden, hidden])"""
    checkpoint_every: int = 100
    """episodes between checkpoints"""
    threads: int = 1
    """torch CPU threads"""


@dataclass
class PomoConfig:
    seed: int = 0
    """seed of every generator of the run (network init, instance seeds, sampling)"""
    episodes: int = 400
    """policy-gradient updates; each flies rollouts frames on each of instances instances"""
    samples: int = 0
    """sample budget in UAV decisions; when > 0 training stops after the update that reaches it (equal budgets across learners; the curriculum and the learning-rate decay still follow episodes)"""
    instances: int = 8
    """generated instances per update (generator seeds drawn from the training range only)"""
    rollouts: int = 16
    """sampled frames per instance in one SwarmBatch; their mean J is the shared baseline"""
    lr: float = 1e-3
    """Adam learning rate of the first update"""
    final_lr_frac: float = 0.1
    """learning rate of the last update as a share of lr (linear decay in between)"""
    entropy_coef: float = 0.01
    """weight of the mean policy entropy bonus per decision"""
    grad_clip: float = 1.0
    """largest global gradient norm"""
    channels: int = 32
    """feature maps of every conv layer of the trunk"""
    layers: int = 4
    """dilated 3x3 conv layers of the trunk (dilations 1, 2, 4, 8, 1, 2, ...)"""
    head_hidden: int = 64
    """width of the per-action readout MLP"""
    min_side: int = 4
    """smallest grid side (rows and cols) of the generated instances"""
    max_side: int = 12
    """largest grid side of the generated instances at the end of the curriculum"""
    curriculum_frac: float = 0.5
    """share of the updates over which the largest side grows from min_side + 2 to max_side"""
    paper_prob: float = 0.15
    """share of instances that are the given scenario (default the paper's) with U drawn in 3..7"""
    first_instance_seed: int = 0
    """generator seed of the run's first instance; instance i uses first_instance_seed + i (all must be training seeds, below sim.generator.EVAL_SEED_BASE)"""
    time_budget_s: float = 0.0
    """stop after this much wall time (0: run all episodes); the shipped recipe uses episodes"""
    checkpoint_every: int = 50
    """updates between checkpoints"""
    threads: int = 1
    """torch CPU threads"""


def field_docs(cls: type) -> dict[str, str]:
    """``{field: docstring}`` read from the class source."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for a, b in zip(body, body[1:], strict=False):
            if (
                isinstance(a, ast.AnnAssign)
                and isinstance(a.target, ast.Name)
                and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant)
                and isinstance(b.value.value, str)
            ):
                out[a.target.id] = " ".join(b.value.value.split())
    return out


def add_config_args(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """One ``--flag`` per field of the dataclass ``cls`` (defaults from the class)."""
    docs = field_docs(cls)
    group = parser.add_argument_group(f"{cls.__name__} (advanced)")
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        help_ = f"{docs.get(f.name, '')} (default: {default})"
        if isinstance(default, bool):
            group.add_argument(
                flag, dest=f.name, default=None, action=argparse.BooleanOptionalAction, help=help_
            )
        else:
            typ = type(default) if default is not None else str
            group.add_argument(flag, dest=f.name, type=typ, default=None, help=help_)


def config_from_args(cls: type[_T], args: argparse.Namespace, **overrides: Any) -> _T:
    """The dataclass with every flag the user gave, then ``overrides``."""
    kw = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(cls)
        if getattr(args, f.name, None) is not None
    }
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return cls(**kw)
