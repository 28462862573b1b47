"""Data functions: read and write missions, plans and events. They know nothing of HTTP;
every argument is keyword-only."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlmodel import Session, col, func, select

from api.models import EventRecord, IdempotencyRecord, Mission, MissionState, PlanRecord, utcnow
from api.schemas import EventPublic, LatLon, MissionPublic, UavProgress

__all__ = [
    "request_hash",
    "find_idempotent",
    "save_new_mission",
    "get_mission",
    "list_missions",
    "count_missions",
    "active_missions",
    "update_mission",
    "add_event",
    "add_plan",
    "latest_plan",
    "plan_version",
    "list_events",
    "mission_public",
]


def request_hash(body: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def find_idempotent(*, session: Session, key: str) -> IdempotencyRecord | None:
    return session.get(IdempotencyRecord, key)


def save_new_mission(
    *,
    session: Session,
    mission: Mission,
    plan: dict[str, Any],
    roster: dict[int, int],
    idempotency_key: str | None,
    reason: str,
) -> Mission:
    """Store a new mission, its first plan and its ``planned`` event in one transaction."""
    session.add(mission)
    session.flush()
    session.add(
        PlanRecord(
            mission_id=mission.id,
            version=1,
            reason=reason,
            plan=plan,
            roster={str(k): v for k, v in roster.items()},
        )
    )
    session.add(
        EventRecord(
            mission_id=mission.id,
            kind="planned",
            reason=reason,
            data={
                "planner": mission.planner,
                "n_uav": len(roster),
                "predicted": plan.get("predicted", {}),
            },
        )
    )
    if idempotency_key:
        session.add(
            IdempotencyRecord(
                key=idempotency_key,
                request_hash=mission.request.get("_hash", ""),
                mission_id=mission.id,
            )
        )
    session.commit()
    session.refresh(mission)
    return mission


def get_mission(*, session: Session, mission_id: str) -> Mission | None:
    return session.get(Mission, mission_id)


def list_missions(
    *, session: Session, offset: int = 0, limit: int = 100, state: str | None = None
) -> list[Mission]:
    q = select(Mission)
    if state:
        q = q.where(Mission.state == state)
    q = q.order_by(col(Mission.created_at).desc()).offset(offset).limit(limit)
    return list(session.exec(q).all())


def count_missions(*, session: Session, state: str | None = None) -> int:
    q = select(func.count()).select_from(Mission)
    if state:
        q = q.where(Mission.state == state)
    return int(session.exec(q).one())


def active_missions(*, session: Session) -> list[Mission]:
    q = select(Mission).where(
        col(Mission.state).in_([MissionState.UPLOADING.value, MissionState.FLYING.value])
    )
    return list(session.exec(q).all())


def update_mission(*, session: Session, mission_id: str, **fields: Any) -> Mission | None:
    m = session.get(Mission, mission_id)
    if m is None:
        return None
    for k, v in fields.items():
        setattr(m, k, v)
    m.updated_at = utcnow()
    session.add(m)
    session.commit()
    session.refresh(m)
    return m


def add_event(
    *,
    session: Session,
    kind: str,
    reason: str = "",
    mission_id: str | None = None,
    sysid: int | None = None,
    data: dict[str, Any] | None = None,
) -> EventRecord:
    ev = EventRecord(mission_id=mission_id, kind=kind, reason=reason, sysid=sysid, data=data or {})
    session.add(ev)
    session.commit()
    session.refresh(ev)
    return ev


def add_plan(
    *,
    session: Session,
    mission_id: str,
    version: int,
    reason: str,
    plan: dict[str, Any],
    roster: dict[int, int],
    base_slot: int,
) -> PlanRecord:
    rec = PlanRecord(
        mission_id=mission_id,
        version=version,
        reason=reason,
        plan=plan,
        roster={str(k): v for k, v in roster.items()},
        base_slot=base_slot,
    )
    session.add(rec)
    session.commit()
    session.refresh(rec)
    return rec


def latest_plan(*, session: Session, mission_id: str) -> PlanRecord | None:
    q = (
        select(PlanRecord)
        .where(PlanRecord.mission_id == mission_id)
        .order_by(col(PlanRecord.version).desc())
        .limit(1)
    )
    return session.exec(q).first()


def plan_version(
    *, session: Session, mission_id: str, version: int | None = None
) -> PlanRecord | None:
    """Plan ``version`` of a mission, or its latest with ``version=None``."""
    if version is None:
        return latest_plan(session=session, mission_id=mission_id)
    q = select(PlanRecord).where(PlanRecord.mission_id == mission_id, PlanRecord.version == version)
    return session.exec(q).first()


def list_events(
    *, session: Session, mission_id: str | None = None, limit: int = 500
) -> list[EventRecord]:
    q = select(EventRecord)
    if mission_id is not None:
        q = q.where(EventRecord.mission_id == mission_id)
    q = q.order_by(col(EventRecord.id).asc()).limit(limit)
    return list(session.exec(q).all())


def event_public(ev: EventRecord) -> EventPublic:
    return EventPublic(
        id=ev.id or 0,
        mission_id=ev.mission_id,
        at=ev.at,
        kind=ev.kind,
        sysid=ev.sysid,
        reason=ev.reason,
        data=ev.data,
    )


def mission_public(mission: Mission, *, events: list[EventRecord] | None = None) -> MissionPublic:
    """The public view of a mission from its row (progress is kept up to date by the loop)."""
    p = mission.progress or {}
    sc = mission.scenario
    rows, cols = sc["grid"]["rows"], sc["grid"]["cols"]
    visits = p.get("visits") or [0] * (rows * cols)
    remaining = p.get("remaining") or [0] * (rows * cols)
    uavs = [
        UavProgress(
            sysid=int(s),
            slot=u["slot"],
            state=u["state"],
            cell=tuple(u["cell"]) if u.get("cell") else None,
            plan_index=u.get("plan_index", 0),
            plan_len=len(u.get("plan_cells", [])),
            visits=len(u.get("track", [])),
            energy_j=u.get("energy_j", 0.0),
            track=[tuple(c) for c in u.get("track", [])],
        )
        for s, u in sorted((p.get("uavs") or {}).items(), key=lambda kv: int(kv[0]))
    ]
    polygon = sc["area"].get("polygon")
    in_area = [[True] * cols for _ in range(rows)]
    if polygon is not None:
        from sim.config import parse_scenario
        from sim.geo import cells_in_area

        mask = cells_in_area(parse_scenario(sc)).tolist()
        in_area = [mask[r * cols : (r + 1) * cols] for r in range(rows)]
        polygon = [[float(lon), float(lat)] for lon, lat in polygon]
    return MissionPublic(
        id=mission.id,
        name=mission.name,
        state=mission.state,
        reason=mission.reason,
        planner=mission.planner,
        created_at=mission.created_at,
        updated_at=mission.updated_at,
        started_at=mission.started_at,
        finished_at=mission.finished_at,
        origin=LatLon(lat=mission.origin_lat, lon=mission.origin_lon),
        width_m=sc["area"]["width_m"],
        height_m=sc["area"]["height_m"],
        grid=(rows, cols),
        area_polygon=polygon,
        in_area=in_area,
        strategic=[
            {
                "cell": list(s["cell"]),
                "demand": s["demand"],
                "remaining": remaining[s["cell"][0] * cols + s["cell"][1]],
            }
            for s in sc["strategic"]
        ],
        t_max_s=sc["mission"]["t_max_s"],
        plan_version=p.get("plan_version", 1),
        uavs=uavs,
        visits=[visits[r * cols : (r + 1) * cols] for r in range(rows)],
        remaining_demand=[
            {"cell": list(s["cell"]), "remaining": remaining[s["cell"][0] * cols + s["cell"][1]]}
            for s in sc["strategic"]
        ],
        demand_satisfaction=p.get("demand_satisfaction", 0.0),
        coverage=p.get("coverage", 0.0),
        energy_j=p.get("energy_j", 0.0),
        energy_strategic_j=p.get("energy_strategic_j", 0.0),
        energy_non_strategic_j=p.get("energy_non_strategic_j", 0.0),
        replans=mission.replans,
        uploads=mission.uploads,
        events=[event_public(e) for e in (events or [])],
    )
