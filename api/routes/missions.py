"""``/missions``: create (plan and fly), list, read, start, abort, and export the plan (one
UAV's file, or the whole mission as GeoJSON, KML or a zip bundle)."""

from __future__ import annotations

import json
from enum import StrEnum
from typing import Annotated, Any

from fastapi import APIRouter, Body, Header, Path, Query, Request, Response, status
from fastapi.responses import JSONResponse, PlainTextResponse
from sqlalchemy.exc import IntegrityError

from api.deps import (
    ApiKeyDep,
    ControlDep,
    ReadKeyDep,
    SessionDep,
    SettingsDep,
    read_cache_of,
    read_session,
)
from api.export import MEDIA_TYPES, ExportFormat, mission_bundle, plan_geojson, plan_kml
from api.limits import check_plan_size, is_planning_error, planned_uavs, planning_problem
from api.problems import PROBLEM_RESPONSES, Problem, problem_doc
from api.schemas import AbortOutcome, AbortPublic, MissionCreate, MissionPublic, MissionsPublic
from api.store import crud
from api.store.models import MissionState
from api.store.read_cache import MISSIONS, mission_dep
from sim.errors import SwarmplanError

router = APIRouter(prefix="/missions", tags=["missions"], responses=PROBLEM_RESPONSES)


class PlanFormat(StrEnum):
    JSON = "json"  #: the planner's plan (every UAV's cells) with its version and roster
    PLAN = "plan"  #: QGroundControl .plan of one UAV
    WAYPOINTS = "waypoints"  #: Mission Planner .waypoints of one UAV


#: the upper bound of integer query parameters: past it a 422, never an overflow in the database
MAX_OFFSET = 1_000_000_000
MAX_VERSION = 1_000_000

MissionId = Annotated[
    str,
    Path(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$", description="the mission's id"),
]

#: OpenAPI links of a created mission (schemathesis' stateful phase follows them)
_MISSION_LINKS = {
    name: {"operationId": op, "parameters": {"mission_id": "$response.body#/id"}}
    for name, op in (
        ("ReadMission", "read_mission"),
        ("StartMission", "start_mission"),
        ("AbortMission", "abort_mission"),
        ("MissionPlan", "mission_plan"),
        ("MissionExport", "mission_export"),
    )
}
_CREATED = {
    "description": "the mission, planned (and flying unless start is false)",
    "links": _MISSION_LINKS,
}


def _replay(session: Any, key: str, body: MissionCreate) -> Any:
    """The mission stored under ``key`` by a concurrent request that won the race, or a 409."""
    session.expire_all()
    rec = crud.find_idempotent(session=session, key=key)
    if rec is not None:
        if rec.request_hash != crud.request_hash(body.model_dump(mode="json")):
            raise Problem(
                422,
                "this Idempotency-Key was used with a different body; use a new key",
                slug="idempotency-key-reused",
            )
        m = crud.get_mission(session=session, mission_id=rec.mission_id)
        if m is not None:
            return m
    raise Problem(
        409,
        "another request with this Idempotency-Key is being handled; retry it",
        slug="idempotency-key-in-use",
        headers={"Retry-After": "1"},
    )


@router.post(
    "",
    response_model=MissionPublic,
    status_code=status.HTTP_201_CREATED,
    operation_id="create_mission",
    responses={
        201: _CREATED,
        200: {
            "description": "a replay: this Idempotency-Key with this body made the mission before",
            "model": MissionPublic,
        },
        429: problem_doc(429, "the planner is busy; retry"),
    },
)
async def create_mission(
    request: Request,
    _key: ApiKeyDep,
    body: Annotated[
        MissionCreate | None,
        Body(description="the mission; none (or `{}`): the paper's mission at the service's home"),
    ] = None,
    idempotency_key: Annotated[
        str | None,
        Header(
            min_length=1,
            max_length=200,
            pattern=r"^[!-~]+$",
            description="makes retries safe: printable ASCII, no spaces (a UUID, say)",
        ),
    ] = None,
) -> Response:
    """Plan a mission and, unless ``start`` is false, upload it and fly it. A mission larger
    than ``SWARMPLAN_MAX_PLAN_SIZE`` cells x slots x UAVs is a 422 before any planning.

    The control center and settings come off ``request.app.state``, not as dependencies:
    FastAPI's cost is per dependency, and this is the busiest write."""
    control, settings = request.app.state.control, request.app.state.settings
    body = body if body is not None else MissionCreate()
    on_link = sum(1 for v in control.fleet.vehicles().values() if v.healthy)
    check_plan_size(body, uavs=planned_uavs(body, on_link=on_link), settings=settings)
    try:
        mission, created = await control.create_mission(body, idempotency_key=idempotency_key)
    except IntegrityError:
        # two requests with one Idempotency-Key raced and the other stored first: its mission
        # is this request's answer (the loser's transaction was rolled back whole)
        if not idempotency_key:
            raise
        with read_session(request) as session:
            mission, created = _replay(session, idempotency_key, body), False
    except SwarmplanError as err:
        if not is_planning_error(err):
            raise
        raise planning_problem(err, planner=body.planner) from None
    headers = {"Location": f"/missions/{mission.id}"}
    if not created:
        headers["Idempotent-Replayed"] = "true"
    return Response(  # the view's JSON, as the response model gives it (cached for the lists)
        crud.mission_public_json(mission),
        status_code=status.HTTP_201_CREATED if created else status.HTTP_200_OK,
        media_type="application/json",
        headers=headers,
    )


def _json(body: bytes) -> Response:
    """A view of :mod:`api.store.read_cache` (the JSON its response model gives) as the answer."""
    return Response(body, media_type="application/json")


@router.get("", response_model=MissionsPublic, operation_id="list_missions")
async def list_missions(
    request: Request,
    _key: ReadKeyDep,
    state: Annotated[MissionState | None, Query(description="only missions in this state")] = None,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET, description="missions to skip")] = 0,
    limit: Annotated[int, Query(ge=1, le=500, description="missions per page (newest first)")] = 50,
) -> Response:
    """The stored missions, newest first, one page at a time (``count`` is all of them)."""
    st = state.value if state is not None else None
    key = ("missions", st, offset, limit)
    cache = read_cache_of(request)
    body = cache.get(key)
    if body is None:
        token = cache.token()  # before the reads: a write committed after it is never hidden
        with read_session(request) as session:
            # == MissionsPublic(data=list_missions(...), count=count_missions(...)) as JSON
            body = crud.missions_page(session, offset=offset, limit=limit, state=st)
        cache.put(key, (MISSIONS,), token, body)
    return _json(body)


def _get(session: Any, mission_id: str) -> Any:
    m = crud.get_mission(session=session, mission_id=mission_id)
    if m is None:
        raise Problem(404, f"no mission {mission_id}", slug="not-found")
    return m


@router.get("/{mission_id}", response_model=MissionPublic, operation_id="read_mission")
async def read_mission(request: Request, mission_id: MissionId, _key: ReadKeyDep) -> Response:
    """State, per-UAV progress, visits, demand satisfaction, coverage, energy and the event log."""
    key = ("mission", mission_id)
    cache = read_cache_of(request)
    body = cache.get(key)
    if body is None:
        token = cache.token()  # before the reads: a write committed after it is never hidden
        with read_session(request) as session:
            m = _get(session, mission_id)
            view = crud.mission_public(
                m, events=crud.list_events(session=session, mission_id=mission_id)
            )
        body = view.model_dump_json().encode()
        cache.put(key, (mission_dep(mission_id),), token, body)
    return _json(body)


@router.post("/{mission_id}/start", response_model=MissionPublic, operation_id="start_mission")
async def start_mission(
    session: SessionDep, control: ControlDep, mission_id: MissionId, _key: ApiKeyDep
) -> MissionPublic:
    """Upload and fly a mission created with ``start: false``."""
    await control.start_mission(mission_id)
    session.expire_all()
    return crud.mission_public(_get(session, mission_id))


@router.post("/{mission_id}/abort", response_model=AbortPublic, operation_id="abort_mission")
async def abort_mission(control: ControlDep, mission_id: MissionId, _key: ApiKeyDep) -> AbortPublic:
    """Every vehicle of the mission returns to launch; the answer says what each vehicle
    acknowledged (``vehicles``) and which did not confirm (``unconfirmed``)."""
    m, outcomes = await control.abort_reporting(mission_id)
    vehicles = [AbortOutcome(**o) for o in outcomes]
    return AbortPublic(
        **crud.mission_public(m).model_dump(),
        vehicles=vehicles,
        unconfirmed=[v.sysid for v in vehicles if not v.confirmed],
    )


@router.get(
    "/{mission_id}/plan",
    operation_id="mission_plan",
    responses={
        200: {"content": {"application/json": {}, "text/plain": {}}, "description": "the plan"}
    },
)
async def mission_plan(
    session: SessionDep,
    settings: SettingsDep,
    mission_id: MissionId,
    _key: ReadKeyDep,
    format: Annotated[
        PlanFormat, Query(description="json, plan (QGroundControl) or waypoints (Mission Planner)")
    ] = PlanFormat.JSON,
    uav: Annotated[
        int | None, Query(ge=1, le=255, description="sysid for plan/waypoints (default: the first)")
    ] = None,
    version: Annotated[
        int | None, Query(ge=1, le=MAX_VERSION, description="plan version (default: the latest)")
    ] = None,
) -> Response:
    """The current plan: the planner's JSON, or one UAV's mission as a file QGroundControl or
    Mission Planner opens."""
    from api.fleet.bridge import export_mission
    from sim.config import parse_scenario

    m = _get(session, mission_id)
    rec = crud.plan_version(session=session, mission_id=mission_id, version=version)
    if rec is None:
        raise Problem(404, f"mission {mission_id} has no plan version {version}", slug="not-found")
    roster = {int(k): v for k, v in rec.roster.items()}
    if format is PlanFormat.JSON:
        return JSONResponse(
            {
                "mission_id": mission_id,
                "version": rec.version,
                "reason": rec.reason,
                "base_slot": rec.base_slot,
                "roster": {str(k): v for k, v in roster.items()},
                "plan": rec.plan,
            }
        )
    sysid = uav if uav is not None else min(roster)
    if sysid not in roster:
        raise Problem(
            404,
            f"uav: vehicle {sysid} is not in plan v{rec.version} (vehicles: {sorted(roster)})",
            slug="not-found",
        )
    text = export_mission(
        plan_json=rec.plan,
        uav_id=roster[sysid],
        origin=(m.origin_lat, m.origin_lon),
        scenario=parse_scenario(m.scenario),
        firmware=settings.firmware.value,
        fmt=format.value,
    )
    fname = f"mission-{mission_id}-uav-{sysid}.{format.value}"
    media = "application/json" if format is PlanFormat.PLAN else "text/plain"
    return PlainTextResponse(
        text, media_type=media, headers={"Content-Disposition": f'attachment; filename="{fname}"'}
    )


@router.get(
    "/{mission_id}/export",
    operation_id="mission_export",
    responses={
        200: {
            "content": {media: {} for media, _ in MEDIA_TYPES.values()},
            "description": "the mission as GeoJSON, KML or a zip bundle",
        }
    },
)
async def mission_export(
    session: SessionDep,
    settings: SettingsDep,
    mission_id: MissionId,
    _key: ReadKeyDep,
    format: Annotated[
        ExportFormat,
        Query(
            description="geojson, kml, or bundle (zip: a .plan and a .waypoints per UAV, GeoJSON, KML)"
        ),
    ] = ExportFormat.BUNDLE,
    version: Annotated[
        int | None, Query(ge=1, le=MAX_VERSION, description="plan version (default: the latest)")
    ] = None,
) -> Response:
    """The whole mission for a map or a ground station: the cells (``in_area``, strategic,
    demand), the area polygon, the strategic cells and each UAV's route; ``bundle`` adds a
    QGroundControl ``.plan`` (its ``geoFence`` is the area) and a Mission Planner
    ``.waypoints`` per UAV."""
    from mavlink_bridge.errors import BridgeError
    from sim.config import parse_scenario

    m = _get(session, mission_id)
    rec = crud.plan_version(session=session, mission_id=mission_id, version=version)
    if rec is None and version is not None:
        raise Problem(404, f"mission {mission_id} has no plan version {version}", slug="not-found")
    scenario = parse_scenario(m.scenario)
    plan = rec.plan if rec is not None else {"uavs": []}
    roster = {int(k): int(v) for k, v in rec.roster.items()} if rec is not None else {}
    origin = (m.origin_lat, m.origin_lon)
    name = m.name or f"mission {mission_id}"
    try:
        if format is ExportFormat.GEOJSON:
            body: bytes | str = json.dumps(
                plan_geojson(scenario, origin=origin, plan=plan, roster=roster, name=name)
            )
        elif format is ExportFormat.KML:
            body = plan_kml(scenario, origin=origin, plan=plan, roster=roster, name=name)
        else:
            body = mission_bundle(
                scenario,
                origin=origin,
                plan=plan,
                roster=roster,
                firmware=settings.firmware.value,
                name=name,
            )
    except BridgeError as err:
        raise Problem(
            409, f"mission {mission_id}: its plan cannot be exported ({err})", slug="conflict"
        ) from None
    media, suffix = MEDIA_TYPES[format]
    fname = f"mission-{mission_id}.{suffix}"
    return Response(
        body, media_type=media, headers={"Content-Disposition": f'attachment; filename="{fname}"'}
    )
