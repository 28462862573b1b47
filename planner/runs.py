"""Run directories, metrics logs and checkpoints shared by every trainer.

A run lives in ``OUT/{scenario}__{algo}__{seed}__{time}/`` with ``metrics.csv`` (one row per
logged step; columns grouped ``charts/``, ``losses/``), ``checkpoint.pt`` (everything needed
to resume) and ``policy.pt`` (the weights a planner loads). TensorBoard event files are written
too when ``tensorboard`` is installed.
"""

from __future__ import annotations

import csv
import logging
import time
from pathlib import Path
from typing import Any

__all__ = ["RunDir", "find_latest_run"]

log = logging.getLogger(__name__)


def find_latest_run(out: Path, scenario: str, algo: str, seed: int) -> Path | None:
    runs = sorted(out.glob(f"{scenario}__{algo}__{seed}__*"))
    runs = [r for r in runs if (r / "checkpoint.pt").exists() or (r / "checkpoint.zip").exists()]
    return runs[-1] if runs else None


class RunDir:
    """One training run's directory and metrics log.

    :param out: parent folder.
    :param scenario: scenario name; :param algo: learner; :param seed: seed.
    :param resume: continue the latest run with the same scenario, algo and seed.
    """

    def __init__(
        self, out: str | Path, *, scenario: str, algo: str, seed: int, resume: bool = False
    ) -> None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        prev = find_latest_run(out, scenario, algo, seed) if resume else None
        if prev is not None:
            self.path = prev
            log.info("resuming %s", prev)
        else:
            self.path = out / f"{scenario}__{algo}__{seed}__{time.strftime('%Y%m%d-%H%M%S')}"
            self.path.mkdir(parents=True, exist_ok=True)
        self.resumed = prev is not None
        self.name = self.path.name
        self._csv_path = self.path / "metrics.csv"
        self._fields: list[str] | None = None
        if self.resumed and self._csv_path.exists():
            with self._csv_path.open() as fh:
                self._fields = next(csv.reader(fh), None)
        self._tb = None
        try:  # optional
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.path))
        except Exception:  # noqa: BLE001 - tensorboard missing or broken: CSV only
            self._tb = None

    @property
    def checkpoint(self) -> Path:
        return self.path / "checkpoint.pt"

    @property
    def policy(self) -> Path:
        return self.path / "policy.pt"

    def log(self, step: int, values: dict[str, float]) -> None:
        row = {"step": step, **values}
        if self._fields is None:
            self._fields = list(row)
            with self._csv_path.open("w", newline="") as fh:
                csv.writer(fh).writerow(self._fields)
        with self._csv_path.open("a", newline="") as fh:
            csv.writer(fh).writerow([row.get(k, "") for k in self._fields])
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(k, v, step)

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self._csv_path.exists():
            return []
        with self._csv_path.open() as fh:
            return [dict(r) for r in csv.DictReader(fh)]

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
