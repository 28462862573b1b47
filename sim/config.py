"""The typed scenario: every value the system model needs, loadable from YAML or JSON.

The defaults are the paper's scenario (440 m x 440 m, 5 x 5 = 25 cells, three strategic cells,
urban channel, Table I). Where the paper leaves a value out, the default is chosen here and
documented (``docs/model.md`` lists each choice):

========================  ==============  ===================================================
value                     default         why
========================  ==============  ===================================================
carrier frequency f_c     2 GHz           a common sub-6 GHz IoT/UAV band (Mozaffari 2017)
noise -170 dBm            per Hz          -170 dBm/Hz x 1 MHz = -110 dBm total; taken as a
                                          *total* -170 dBm it would be 60 dB below thermal
minimum SNR Gamma         10 dB           gives the minimum rate B log2(1 + Gamma)
altitude                  100 m           below the 120 m ceiling of most aviation rules
T_max                     200 s           about 21 cell moves at 10 m/s: binding, not tight
time slots M              24              one time frame T = M slots
device transmit power     0.1 W           20 dBm, a LoRa/NB-IoT class device
devices                   4 per cell      placed uniformly in each cell from ``seed``
battery                   360 kJ          100 Wh, a 20-minute quadrotor at 300 W
========================  ==============  ===================================================

Every invalid value raises :class:`sim.errors.ScenarioError`, whose lines name the field and
the allowed range.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError, model_validator

from sim.config_checks import AllTrue, cross_problems
from sim.config_sections import (
    ENVIRONMENT_PRESETS,
    AreaConfig,
    ChannelConfig,
    DeviceConfig,
    GridConfig,
    KinematicsConfig,
    LearningConfig,
    MissionConfig,
    OriginConfig,
    RewardWeights,
    ScheduledChange,
    StrategicCell,
    SwarmDynamics,
    UavConfig,
    _Strict,
)
from sim.errors import ScenarioError

__all__ = [
    "OriginConfig",
    "AreaConfig",
    "GridConfig",
    "StrategicCell",
    "DeviceConfig",
    "KinematicsConfig",
    "UavConfig",
    "ChannelConfig",
    "MissionConfig",
    "RewardWeights",
    "ScheduledChange",
    "SwarmDynamics",
    "LearningConfig",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_problems",
    "ENVIRONMENT_PRESETS",
]


class Scenario(_Strict):
    """A whole scenario; ``Scenario()`` is the paper's."""

    name: str = Field("paper", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    seed: int = Field(0, ge=0, description="seed of the device placement")
    area: AreaConfig = AreaConfig()
    grid: GridConfig = GridConfig()
    strategic: list[StrategicCell] = Field(
        default_factory=lambda: [
            StrategicCell(cell=(1, 3), demand=3),
            StrategicCell(cell=(2, 0), demand=2),
            StrategicCell(cell=(4, 3), demand=2),
        ]
    )
    devices: DeviceConfig = DeviceConfig()
    uav: UavConfig = UavConfig()
    channel: ChannelConfig = ChannelConfig()
    mission: MissionConfig = MissionConfig()
    reward: RewardWeights = RewardWeights()
    swarm: SwarmDynamics = SwarmDynamics()
    learning: LearningConfig = LearningConfig()

    @model_validator(mode="after")
    def _cross_field(self) -> Scenario:
        problems = cross_problems(self)
        if problems:
            raise ValueError(" | ".join(problems))
        return self

    # -- derived values -------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        return self.grid.rows * self.grid.cols

    @property
    def cell_size_m(self) -> tuple[float, float]:
        """(height_m, width_m) of one cell."""
        return self.area.height_m / self.grid.rows, self.area.width_m / self.grid.cols

    def start_cells(self) -> list[tuple[int, int]]:
        """Launch cell of every UAV slot (``max_count`` of them)."""
        if self.uav.start_cells is not None:
            given = [(int(c[0]), int(c[1])) for c in self.uav.start_cells]
        else:
            given = []
        cells = list(given)
        flyable = self._flyable()
        r, c = self.grid.rows - 1, 0
        while len(cells) < self.uav.max_count and r >= 0:
            if (r, c) not in cells and flyable[r * self.grid.cols + c]:
                cells.append((r, c))
            c += 1
            if c == self.grid.cols:
                c, r = 0, r - 1
        return cells[: self.uav.max_count]

    def _flyable(self) -> Any:
        """Cells inside ``area.polygon`` (all without one), ``(n_cells,)`` bool; sim.geo."""
        if self.area.polygon is None:
            return AllTrue()
        from sim.geo import cells_in_area

        return cells_in_area(self)

    def with_uavs(self, count: int) -> Scenario:
        """A copy with ``count`` UAVs at the start (``max_count`` grown if needed)."""
        data = self.model_dump()
        data["uav"]["count"] = count
        data["uav"]["max_count"] = max(count, self.uav.max_count)
        return parse_scenario(data)


def _format_validation(err: ValidationError) -> list[str]:
    lines: list[str] = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        if msg.startswith("Value error, "):
            # cross-field problems already carry their field names
            lines.extend(part.strip() for part in msg[len("Value error, ") :].split(" | "))
            continue
        got = e.get("input")
        shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
        lines.append(f"{loc or 'scenario'}: {msg}{shown}")
    return lines


def parse_scenario(data: dict[str, Any] | None, source: str | None = None) -> Scenario:
    """Validate a mapping into a :class:`Scenario`; raises :class:`ScenarioError`."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(
            [f"scenario: the top level must be a mapping, got {type(data).__name__}"], source
        )
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        problems = _format_validation(err)
        problems += [p for p in _problems_beyond(data, err) if p not in problems]
        raise ScenarioError(problems, source) from None


def _problems_beyond(data: dict[str, Any], err: ValidationError) -> list[str]:
    """Cross-field problems hidden behind field errors: drop each bad field (its default then
    applies) and validate again, so that one run reports every problem of a file."""
    import copy

    trimmed = copy.deepcopy(data)
    for _ in range(5):
        for e in err.errors():
            node: Any = trimmed
            loc = e["loc"]
            for key in loc[:-1]:
                try:
                    node = node[key]
                except (KeyError, IndexError, TypeError):
                    node = None
                    break
            if isinstance(node, dict) and loc and loc[-1] in node:
                del node[loc[-1]]
            elif (
                isinstance(node, list) and loc and isinstance(loc[-1], int) and loc[-1] < len(node)
            ):
                node[loc[-1]] = None
        try:
            Scenario.model_validate(trimmed)
            return []
        except ValidationError as again:
            if not any(e["msg"].startswith("Value error, ") for e in again.errors()):
                err = again
                continue
            return [p for p in _format_validation(again)]
    return []


def _read(path: Path) -> Any:
    if not path.exists():
        raise ScenarioError(
            [f"scenario: file {path} does not exist; give the path of a .yaml or .json file"]
        )
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".json":
            return json.loads(text)
        return yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as err:
        raise ScenarioError(
            [f"scenario: {path} is not valid {path.suffix.lstrip('.') or 'YAML'}: {err}"]
        ) from None


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario from YAML or JSON; ``None`` gives the paper's default scenario."""
    if path is None:
        return Scenario()
    p = Path(path)
    return parse_scenario(_read(p), source=str(p))


def scenario_problems(path: str | Path) -> list[str]:
    """Every problem in a scenario file (empty when it is valid)."""
    try:
        load_scenario(path)
    except ScenarioError as err:
        return err.problems
    return []
