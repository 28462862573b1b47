"""``experiment heldout --policies``: the policy files of a learned planner, one per training
seed, each flown as its own variant ``ALGO#<seed>`` (:mod:`planner.experiments.heldout.run`, **Training
seeds**).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sim.errors import SwarmplanError

__all__ = ["Variant", "policy_variants"]


@dataclass(frozen=True)
class Variant:
    """One policy file of a learned planner (one training seed): flown as ``name``."""

    algo: str
    name: str
    path: Path
    file_hash: str


def policy_variants(policies: dict[str, list[str]]) -> list[Variant]:
    """The :class:`Variant` of each policy file (module docstring, **Training seeds**).

    :raises SwarmplanError: an unknown algo or a missing file, naming ``--policies``.
    """
    import hashlib

    from planner.base import planner_names

    known = planner_names()
    out: list[Variant] = []
    for algo, paths in policies.items():
        if algo not in known:
            raise SwarmplanError(
                f"--policies: {algo!r} is not a planner; write ALGO=FILE[,FILE...] with ALGO one "
                f"of {','.join(known)}"
            )
        if not paths:
            raise SwarmplanError(f"--policies: {algo}= names no policy file")
        names: set[str] = set()
        for k, p in enumerate(paths):
            path = Path(p)
            if not path.is_file():
                raise SwarmplanError(
                    f"--policies: {path} is not a file; give the policy.pt of a training run"
                )
            seed = _saved_seed(path)
            name = f"{algo}#{seed if seed is not None else k}"
            if name in names:  # the same seed twice: told apart by position
                name = f"{name}.{k}"
            names.add(name)
            digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
            out.append(Variant(algo, name, path.resolve(), digest))
    return out


def _saved_seed(path: Path) -> int | None:
    """The ``seed`` of the training config saved in a policy file, if it has one."""
    import torch

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # not a torch file this way (an SB3 zip...): the list position names it
        return None
    cfg = blob.get("config") if isinstance(blob, dict) else None
    seed = cfg.get("seed") if isinstance(cfg, dict) else None
    return int(seed) if isinstance(seed, int) else None
