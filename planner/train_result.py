"""What every trainer returns: :class:`TrainResult` (``meta``/``shared``, the SB3 baselines and
``pomo`` alike; :func:`planner.training.train_any` is the one entry point)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim.errors import SwarmplanError

__all__ = ["TrainResult"]


@dataclass
class TrainResult:
    """One training run.

    :param run: the run directory's name (the algo's name for an SB3 run with ``out=None``).
    :param path: the run directory (``None`` when the run wrote no files: SB3 with ``out=None``).
    :param history: one metrics row per logged iteration or episode, oldest first.
    :param samples: environment steps (agent decisions) consumed, over the whole run.
    :param wall_s: training wall time in seconds, a resumed run's earlier parts included.
    :param model: the trained learner object where the caller may reuse it (SB3's
        ``BaseAlgorithm``), else ``None``; not part of equality or ``repr``.
    """

    run: str
    path: Path | None
    history: list[dict[str, float]]
    samples: int
    wall_s: float
    model: Any = field(default=None, repr=False, compare=False)

    @property
    def policy_file(self) -> Path:
        """The run's ``policy.pt``; raises when the run wrote no files."""
        if self.path is None:
            raise SwarmplanError(
                f"training run {self.run!r} wrote no files; pass out=DIR to keep its policy"
            )
        return self.path / "policy.pt"
