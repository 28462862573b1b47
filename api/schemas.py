"""Request and response bodies, one family per resource (``MissionCreate``, ``MissionPublic``,
``MissionsPublic``, ``VehiclePublic`` ...). Validation lives here so that a bad body is a 422
that names its field, before anything is stored."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationInfo,
    field_validator,
    model_validator,
)

__all__ = [
    "LatLon",
    "GeoJSONPolygon",
    "AreaIn",
    "GridIn",
    "StrategicIn",
    "MissionCreate",
    "EventPublic",
    "UavProgress",
    "MissionPublic",
    "MissionsPublic",
    "VehiclePublic",
    "VehiclesPublic",
    "HealthPublic",
    "METERS_PER_DEG_LAT",
]

#: mean length of one degree of latitude (m); kept for callers, the geometry is sim.geo's
METERS_PER_DEG_LAT = 111_320.0


def _not_text(v: Any) -> Any:
    """A number in a body is a JSON number: ``"5"`` is refused, not read as 5 (pydantic's lax
    mode would), so that what the OpenAPI document calls a number is all that is taken."""
    if isinstance(v, str | bytes):
        raise ValueError("give a JSON number, not a string")
    return v


#: a JSON number that is an integer / a float (never a string holding one)
Int = Annotated[int, BeforeValidator(_not_text)]
Num = Annotated[float, BeforeValidator(_not_text)]
#: a MAVLink system id
SysId = Annotated[Int, Field(ge=1, le=255)]
#: a row or column index of the largest grid (64 x 64)
CellIndex = Annotated[Int, Field(ge=0, le=63)]
#: printable text: no C0/C1 control characters (the JSON Schema pattern of ``name``)
_PRINTABLE = r"^[^\u0000-\u001f\u007f-\u009f]*$"


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LatLon(_In):
    lat: Num = Field(ge=-90, le=90, description="latitude (degrees, WGS84)")
    lon: Num = Field(ge=-180, le=180, description="longitude (degrees, WGS84)")


class GeoJSONPolygon(_In):
    """A GeoJSON ``Polygon``: positions are ``[lon, lat]``; the outer ring is closed."""

    type: Literal["Polygon"]
    coordinates: list[list[tuple[Num, Num]]] = Field(min_length=1)

    @field_validator("coordinates")
    @classmethod
    def _ring(cls, v: list[list[tuple[float, float]]]) -> list[list[tuple[float, float]]]:
        if len(v) > 1:
            raise ValueError(
                "holes are not supported: give only the outer ring (cells outside it are no-fly)"
            )
        ring = v[0]
        if len(ring) < 4:
            raise ValueError("the outer ring needs at least 4 positions (a closed triangle)")
        if ring[0] != ring[-1]:
            raise ValueError(
                "the outer ring must be closed: its first and last positions must be equal"
            )
        for k, (lon, lat) in enumerate(ring):
            if not (-180 <= lon <= 180 and -90 <= lat <= 90):
                raise ValueError(
                    f"position {k} [{lon}, {lat}] is not [lon, lat] with lon in -180..180 and lat in -90..90"
                )
        area = 0.0
        for (x0, y0), (x1, y1) in zip(ring, ring[1:], strict=False):
            area += x0 * y1 - x1 * y0
        if abs(area) < 1e-14:
            raise ValueError("the polygon encloses no area; give at least three distinct positions")
        return v

    def bbox(self) -> tuple[float, float, float, float]:
        """(min_lon, min_lat, max_lon, max_lat) of the outer ring."""
        lons = [p[0] for p in self.coordinates[0]]
        lats = [p[1] for p in self.coordinates[0]]
        return min(lons), min(lats), max(lons), max(lats)


#: the longest side of an area (m), for origin + size and for a polygon's bounding box alike
_MAX_SIDE_M = 100_000.0


class AreaIn(_In):
    """The area to cover: an origin (its south-west corner) and a size, or a GeoJSON polygon.

    A polygon's bounding box (in the local frame of :mod:`sim.geo`) becomes the gridded area and
    the polygon is kept in the scenario: cells whose centre lies outside it are no-fly for every
    planner."""

    origin: LatLon | None = Field(
        None, description="south-west corner of the area (default: the service's home position)"
    )
    width_m: Num | None = Field(None, ge=1, le=100_000, description="east-west size (m)")
    height_m: Num | None = Field(None, ge=1, le=100_000, description="north-south size (m)")
    polygon: GeoJSONPolygon | None = Field(
        None, description="GeoJSON Polygon ([lon, lat] positions)"
    )
    heading_deg: Num = Field(
        0.0,
        ge=-360,
        le=360,
        description="grid turn clockwise from true north about the SW corner (degrees)",
    )

    @model_validator(mode="after")
    def _one_form(self) -> AreaIn:
        if self.polygon is not None:
            if self.origin is not None:
                raise ValueError("give either origin with width_m/height_m or polygon, not both")
            from sim.errors import SwarmplanError

            try:
                _, _, width, height = self.resolved()
            except (SwarmplanError, ValueError, ArithmeticError) as err:
                raise ValueError(f"the polygon cannot be gridded: {err}") from None
            if not (1 <= width <= _MAX_SIDE_M and 1 <= height <= _MAX_SIDE_M):
                raise ValueError(
                    f"the polygon's bounding box is {width / 1000:.3g} km x {height / 1000:.3g} km; "
                    f"each side must be 1 m..{_MAX_SIDE_M / 1000:g} km"
                )
            return self
        return self

    def resolved(
        self, home: tuple[float, float] | None = None
    ) -> tuple[float, float, float, float]:
        """(origin_lat, origin_lon, width_m, height_m); a polygon's is its bounding box's south-west
        corner and size in the local frame (:func:`sim.geo.area_from_polygon`); without an
        origin, the area's south-west corner is ``home`` (the service's home position)."""
        if self.polygon is not None:
            from sim.geo import area_from_polygon

            o, width, height = area_from_polygon(
                self.polygon.coordinates[0], heading_deg=self.heading_deg
            )
            return o.lat_deg, o.lon_deg, width, height
        if self.origin is not None:
            lat, lon = self.origin.lat, self.origin.lon
        elif home is not None:
            lat, lon = home
        else:
            raise ValueError("the area has no origin: give area.origin {lat, lon}")
        return lat, lon, self.width_m or 440.0, self.height_m or 440.0

    def ring(self) -> list[list[float]] | None:
        """The polygon's outer ring ``[[lon, lat], ...]`` (closed), ``None`` without a polygon."""
        if self.polygon is None:
            return None
        return [[float(lon), float(lat)] for lon, lat in self.polygon.coordinates[0]]


class GridIn(_In):
    rows: Int = Field(5, ge=1, le=64, description="cells north-south (row 0 is the north edge)")
    cols: Int = Field(5, ge=1, le=64, description="cells east-west (col 0 is the west edge)")


class StrategicIn(_In):
    cell: tuple[CellIndex, CellIndex] = Field(description="[row, col] of the strategic cell")
    demand: Int = Field(ge=1, le=1000, description="visits needed in the time frame")


def _paper_strategic() -> list[StrategicIn]:
    return [
        StrategicIn(cell=(1, 3), demand=3),
        StrategicIn(cell=(2, 0), demand=2),
        StrategicIn(cell=(4, 3), demand=2),
    ]


class MissionCreate(_In):
    """A data-collection mission; the defaults are the paper's (5 x 5 cells over 440 m x 440 m,
    three strategic cells, T_max = 200 s)."""

    name: str = Field(
        "",
        max_length=120,
        description="a name for people (no control characters)",
        json_schema_extra={"pattern": _PRINTABLE},
    )
    area: AreaIn | None = Field(
        None, description="default: 440 m x 440 m at the service's home position"
    )
    grid: GridIn = GridIn()
    strategic: list[StrategicIn] = Field(default_factory=_paper_strategic, max_length=256)
    vehicles: list[SysId] | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="MAVLink sysids to fly (default: every vehicle on the link)",
    )
    n_vehicles: Int | None = Field(
        None, ge=1, le=64, description="fly the first N vehicles on the link"
    )
    planner: str | None = Field(
        None, description="planner name (default: the service's; see GET /health)"
    )
    t_max_s: Num = Field(
        200.0, gt=0, le=1e6, description="completion-time budget T_max per UAV (s)"
    )
    slots: Int = Field(24, ge=1, le=10_000, description="time slots M of the frame")
    start: StrictBool = Field(True, description="upload and fly at once (false: only plan)")

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        bad = next((c for c in v if ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0), None)
        if bad is not None:
            raise ValueError(f"control character {ord(bad):#04x} in the name; give printable text")
        if any(0xD800 <= ord(c) <= 0xDFFF for c in v):
            raise ValueError("the name holds a lone UTF-16 surrogate; give valid Unicode text")
        return v

    @field_validator("vehicles")
    @classmethod
    def _sysids(cls, v: list[int] | None) -> list[int] | None:
        if v is None:
            return v
        for s in v:
            if not 1 <= s <= 255:
                raise ValueError(f"sysid {s} is outside 1..255")
        if len(set(v)) != len(v):
            raise ValueError("a sysid is listed twice")
        return v

    @field_validator("strategic")
    @classmethod
    def _inside(cls, v: list[StrategicIn], info: ValidationInfo) -> list[StrategicIn]:
        grid = info.data.get("grid")
        if grid is None:
            return v
        seen: set[tuple[int, int]] = set()
        for k, s in enumerate(v):
            r, c = s.cell
            if not (0 <= r < grid.rows and 0 <= c < grid.cols):
                raise ValueError(
                    f"strategic[{k}].cell [{r}, {c}] is outside the {grid.rows}x{grid.cols} grid; "
                    f"rows 0..{grid.rows - 1}, cols 0..{grid.cols - 1}"
                )
            if (r, c) in seen:
                raise ValueError(f"strategic[{k}].cell [{r}, {c}] is listed twice")
            seen.add((r, c))
        return v

    @field_validator("planner")
    @classmethod
    def _known(cls, v: str | None) -> str | None:
        if v is None:
            return v
        from planner.base import planner_names

        names = planner_names()
        if v not in names:
            raise ValueError(f"unknown planner {v!r}; choose one of {', '.join(names)}")
        return v


class EventPublic(BaseModel):
    id: int
    mission_id: str | None
    at: datetime
    kind: str
    sysid: int | None
    reason: str
    data: dict[str, Any]


class UavProgress(BaseModel):
    sysid: int
    slot: int = Field(description="the planner's agent slot")
    state: str = Field(description="flying, finished, left, waiting")
    cell: tuple[int, int] | None
    plan_index: int = Field(description="last planned cell reached (index into the current plan)")
    plan_len: int
    visits: int
    energy_j: float
    track: list[tuple[int, int]] = Field(description="cells visited, in order")


class MissionPublic(BaseModel):
    id: str
    name: str
    state: str
    reason: str
    planner: str
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    origin: LatLon
    width_m: float
    height_m: float
    grid: tuple[int, int]
    area_polygon: list[list[float]] | None = Field(
        None,
        description="outer ring [[lon, lat], ...] of the area polygon; null: the grid's rectangle",
    )
    in_area: list[list[bool]] | None = Field(
        None, description="rows x cols: the cell's centre lies in the area polygon (false: no-fly)"
    )
    strategic: list[dict[str, Any]]
    t_max_s: float
    plan_version: int
    uavs: list[UavProgress]
    visits: list[list[int]] = Field(description="visits per cell (rows x cols), the heatmap")
    remaining_demand: list[dict[str, Any]]
    demand_satisfaction: float
    coverage: float
    energy_j: float
    energy_strategic_j: float
    energy_non_strategic_j: float
    replans: int
    uploads: int
    events: list[EventPublic] = Field(default_factory=list)


class AbortOutcome(BaseModel):
    """What one vehicle answered to the abort's return-to-launch."""

    sysid: int
    outcome: str = Field(description="accepted, denied, no_ack or not_on_link")
    confirmed: bool = Field(description="the vehicle acknowledged RTL as accepted")
    detail: str = ""


class AbortPublic(MissionPublic):
    """The aborted mission and each vehicle's acknowledged outcome."""

    vehicles: list[AbortOutcome] = Field(
        default_factory=list, description="one entry per vehicle of the mission"
    )
    unconfirmed: list[int] = Field(
        default_factory=list, description="sysids that did not confirm RTL: check them"
    )


class MissionsPublic(BaseModel):
    data: list[MissionPublic]
    count: int


class VehiclePublic(BaseModel):
    sysid: int
    heading_deg: float | None = Field(
        None, description="0..360 clockwise from true north; null: not reported"
    )
    lat: float | None
    lon: float | None
    relative_altitude_m: float | None
    cell: tuple[int, int] | None
    battery_fraction: float | None
    mode: str
    armed: bool
    link_healthy: bool
    last_heartbeat_s: float | None = Field(description="seconds since the last heartbeat")
    mission_id: str | None
    msgs_received: int = Field(0, description="messages received from the vehicle")
    msgs_lost: int = Field(
        0, description="messages lost on the link (gaps in its sequence numbers)"
    )
    ready: bool = Field(True, description="ready to arm, from the vehicle's own reports")
    not_ready_reason: str | None = Field(
        None, description="why not (pre-arm checks, GPS fix, position estimate)"
    )
    position_estimated: bool = Field(
        True,
        description="lat/lon are the vehicle's position estimate; false: it has none yet (lat/lon null)",
    )


class VehiclesPublic(BaseModel):
    data: list[VehiclePublic]
    count: int


class HealthPublic(BaseModel):
    """Is the service up. Without a key (when reads need one) only ``status``, ``version``,
    ``database`` and ``vehicles`` are filled in; the rest is null."""

    status: Literal["ok", "degraded"]
    version: str
    database: bool
    vehicles: int = Field(description="vehicles on the link with a healthy heartbeat")
    planner: str | None = None
    planners: list[str] | None = None
    link: str | None = None
    emulator: int | None = None
    active_mission: str | None = None
    home: LatLon | None = Field(None, description="the default area origin (south-west corner)")
    link_counters: dict[str, Any] | None = Field(
        None,
        description="the MAVLink link's counters, whole link and per vehicle (datagrams, parse "
        "errors, bad signatures, drops): what /metrics gives in Prometheus form",
    )
