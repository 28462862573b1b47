"""Data functions: read and write missions, plans and events. They know nothing of HTTP;
every argument is keyword-only (but the session of :func:`list_missions`, which may also come
first).

Every query here is served by an index of :mod:`api.store.models`: lists newest first (all, or of one
state), a mission's plans by version, its events in order, idempotency keys by key."""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import threading
from collections import OrderedDict
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import inspect
from sqlalchemy import select as sa_select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import defer, undefer
from sqlalchemy.orm.attributes import set_committed_value
from sqlmodel import Session, col, func, select

from api.schemas import EventPublic, LatLon, MissionPublic, UavProgress
from api.store.models import (
    EventRecord,
    IdempotencyRecord,
    Mission,
    MissionState,
    PlanRecord,
    utcnow,
)
from sim.errors import SwarmplanError

log = logging.getLogger(__name__)

__all__ = [
    "IdempotencyKeyReused",
    "request_hash",
    "find_idempotent",
    "save_new_mission",
    "create_mission_once",
    "get_mission",
    "list_missions",
    "list_missions_query",
    "count_missions",
    "active_missions",
    "update_mission",
    "add_event",
    "add_plan",
    "latest_plan",
    "plan_version",
    "list_events",
    "mission_public",
    "mission_public_json",
    "missions_page_json",
    "missions_page",
]


class IdempotencyKeyReused(SwarmplanError):
    """An ``Idempotency-Key`` already names a mission made from a different request body.

    :param key: the key; :param mission_id: the mission it names."""

    def __init__(self, key: str, mission_id: str) -> None:
        self.key = key
        self.mission_id = mission_id
        super().__init__(
            f"Idempotency-Key {key!r} was used with a different body (mission {mission_id}); "
            "use a new key"
        )


def _storable(value: str | None) -> bool:
    """PostgreSQL text cannot hold NUL: no stored key, id or state contains one."""
    return value is None or "\x00" not in value


def request_hash(body: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def _settle(session: Session, obj: Any) -> None:
    """After its commit, ``obj`` as the database now holds it, as ``session.refresh(obj)`` reads
    it back, without reading it when nothing was expired (``expire_on_commit=False``, as on the
    writer thread): its times as aware UTC datetimes, as both databases return them (the
    service writes UTC only); its JSON columns, written from these very values, come back
    equal. ``tests/api/store/test_read_cache.py`` holds it to a fresh read on SQLite and PostgreSQL."""
    if inspect(obj).expired_attributes:
        session.refresh(obj)
        return
    for name, value in list(vars(obj).items()):
        if not isinstance(value, datetime) or value.tzinfo is UTC:
            continue
        utc = value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)
        set_committed_value(obj, name, utc)


def find_idempotent(*, session: Session, key: str) -> IdempotencyRecord | None:
    if not _storable(key):
        return None
    return session.get(IdempotencyRecord, key)


def save_new_mission(
    *,
    session: Session,
    mission: Mission,
    plan: dict[str, Any],
    roster: dict[int, int],
    idempotency_key: str | None,
    reason: str,
    events_out: list[EventRecord] | None = None,
) -> Mission:
    """Store a new mission, its first plan and its ``planned`` event in one transaction (the
    stored event is appended to ``events_out`` when given: the caller publishes it without
    reading it back).

    With an ``idempotency_key`` that a concurrent request stored first, nothing is stored (the
    whole transaction is rolled back: no orphan mission, plan or event) and the
    ``IntegrityError`` propagates; :func:`create_mission_once` returns that request's mission
    instead."""
    try:
        return _insert_new_mission(
            session=session,
            mission=mission,
            plan=plan,
            roster=roster,
            idempotency_key=idempotency_key,
            reason=reason,
            events_out=events_out,
        )
    except IntegrityError:
        session.rollback()
        raise


def create_mission_once(
    *,
    session: Session,
    mission: Mission,
    plan: dict[str, Any],
    roster: dict[int, int],
    idempotency_key: str | None,
    reason: str,
) -> tuple[Mission, bool]:
    """Store a new mission, its first plan and its ``planned`` event in one transaction, unless
    ``idempotency_key`` already names a mission: get-or-create, safe under concurrent requests
    with one key on SQLite and PostgreSQL alike (the key's primary key decides; the loser's
    transaction is rolled back whole, so it leaves no orphan mission, plan or event).

    Returns ``(mission, created)``: the new mission and True, or the one the key names and
    False. Raises :class:`IdempotencyKeyReused` when the key names a mission made from another
    body (``mission.request["_hash"]`` differs from the stored one)."""
    if idempotency_key:
        if not _storable(idempotency_key):
            raise ValueError("idempotency_key: NUL characters cannot be stored")
        existing = _replay(session=session, key=idempotency_key, mission=mission)
        if existing is not None:
            return existing, False
    try:
        return _insert_new_mission(
            session=session,
            mission=mission,
            plan=plan,
            roster=roster,
            idempotency_key=idempotency_key,
            reason=reason,
        ), True
    except IntegrityError:
        session.rollback()
        if not idempotency_key:
            raise
        existing = _replay(session=session, key=idempotency_key, mission=mission)
        if existing is None:  # not the key's uniqueness that failed
            raise
        return existing, False


def _replay(*, session: Session, key: str, mission: Mission) -> Mission | None:
    """The mission ``key`` names (None: the key is unused), if made from the same body."""
    rec = session.get(IdempotencyRecord, key, populate_existing=True)
    if rec is None:
        return None
    if rec.request_hash != mission.request.get("_hash", ""):
        raise IdempotencyKeyReused(key, rec.mission_id)
    stored = session.get(Mission, rec.mission_id, populate_existing=True)
    return stored


def _insert_row(session: Session, obj: Any) -> None:
    """``obj``'s row as one Core ``INSERT`` on the session's transaction, without the unit of
    work (a third of a new mission's cost was its flushes); an autoincrement key comes back
    into ``obj``. ``obj`` stays transient: nothing reads it back."""
    table = type(obj).__table__
    values = {c.name: getattr(obj, c.name) for c in table.columns}
    auto = [c.name for c in table.primary_key.columns if values.get(c.name) is None]
    for name in auto:
        del values[name]
    result = session.connection().execute(table.insert(), values)
    if auto:
        for name, value in zip(auto, result.inserted_primary_key or (), strict=False):
            setattr(obj, name, value)


def _insert_new_mission(
    *,
    session: Session,
    mission: Mission,
    plan: dict[str, Any],
    roster: dict[int, int],
    idempotency_key: str | None,
    reason: str,
    events_out: list[EventRecord] | None = None,
) -> Mission:
    """The rows of a new mission in one transaction, in foreign-key order: its idempotency key
    first (a concurrent twin fails there, before anything else is written), the mission, its
    first plan, its ``planned`` event. Written with Core (:func:`_insert_row`), so the read
    cache is told what changed (:func:`api.store.read_cache.note_changed`)."""
    from api.store.read_cache import MISSIONS, mission_dep, note_changed

    if idempotency_key:
        _insert_row(
            session,
            IdempotencyRecord(
                key=idempotency_key,
                request_hash=mission.request.get("_hash", ""),
                mission_id=mission.id,
            ),
        )
    _insert_row(session, mission)
    _insert_row(
        session,
        PlanRecord(
            mission_id=mission.id,
            version=1,
            reason=reason,
            plan=plan,
            roster={str(k): v for k, v in roster.items()},
        ),
    )
    event = EventRecord(
        mission_id=mission.id,
        kind="planned",
        reason=reason,
        data={
            "planner": mission.planner,
            "n_uav": len(roster),
            "predicted": plan.get("predicted", {}),
        },
    )
    _insert_row(session, event)
    note_changed(session, (MISSIONS, mission_dep(mission.id)))
    session.commit()
    _settle(session, mission)
    # its public view now, on the writer: a list read right after the commit finds it cached
    # instead of reading the row's large JSON columns back (best effort: the row is stored; a
    # view that cannot be built now is built, or fails, on the read)
    try:
        mission_public_json(mission)
    except Exception:  # noqa: BLE001
        log.debug("no public view of new mission %s", mission.id, exc_info=True)
    if events_out is not None:
        _settle(session, event)
        events_out.append(event)
    return mission


def get_mission(*, session: Session, mission_id: str) -> Mission | None:
    if not _storable(mission_id):
        return None
    return session.get(Mission, mission_id)


#: the largest page :func:`list_missions` returns
MAX_LIST_LIMIT = 500


def list_missions(
    session: Session, *, limit: int = 100, offset: int = 0, state: str | None = None
) -> list[Mission]:
    """One page of missions, newest first (ties by id, so pages never overlap or skip), all or
    those in ``state``: ``limit`` rows (at most :data:`MAX_LIST_LIMIT`) after skipping
    ``offset``. ``session`` may be given by position or by keyword.

    Only the columns the page needs are read: the page comes off the index on
    ``(created_at, id)`` (or ``(state, created_at, id)``) with the small columns; the large JSON
    ``scenario`` and ``progress`` are read in one more query for the rows whose public view
    :func:`mission_public` has not cached at their current ``updated_at`` (a finished mission's
    never changes), and the stored request body not at all."""
    if not _storable(state):
        return []
    rows = list(session.exec(list_missions_query(limit=limit, offset=offset, state=state)).all())
    missing = [m.id for m in rows if _cached_public(m) is None]
    if missing:
        full = (
            select(Mission)
            .where(col(Mission.id).in_(missing))
            .options(
                defer(Mission.request),  # type: ignore[arg-type]  # a column
                undefer(Mission.scenario),  # type: ignore[arg-type]
                undefer(Mission.progress),  # type: ignore[arg-type]
            )
            .execution_options(populate_existing=True)
        )
        session.exec(full).all()  # fills the rows above (one identity map)
    return rows


def list_missions_query(*, limit: int, offset: int, state: str | None = None) -> Any:
    """The SELECT of :func:`list_missions`' page: its small columns, off the index."""
    limit = max(0, min(int(limit), MAX_LIST_LIMIT))
    q = select(Mission).options(
        defer(Mission.request),  # type: ignore[arg-type]  # a column
        defer(Mission.scenario),  # type: ignore[arg-type]
        defer(Mission.progress),  # type: ignore[arg-type]
    )
    return _newest_first(q, limit=limit, offset=offset, state=state)


def _newest_first(q: Any, *, limit: int, offset: int, state: str | None) -> Any:
    """``q`` (a SELECT of missions) for one page, newest first, all or those in ``state``: off
    the index on ``(created_at, id)`` or ``(state, created_at, id)``."""
    if state:
        q = q.where(col(Mission.state) == state)
    return (
        q.order_by(col(Mission.created_at).desc(), col(Mission.id).desc())
        .offset(max(0, int(offset)))
        .limit(limit)
    )


def count_missions(*, session: Session, state: str | None = None) -> int:
    """How many missions (in ``state``) are stored: counted on the index, not the rows."""
    if not _storable(state):
        return 0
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
    m = get_mission(session=session, mission_id=mission_id)
    if m is None:
        return None
    for k, v in fields.items():
        setattr(m, k, v)
    m.updated_at = utcnow()
    session.add(m)
    session.commit()
    _settle(session, m)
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
    _settle(session, ev)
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
    _settle(session, rec)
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
    if not _storable(mission_id):
        return None
    if version is None:
        return latest_plan(session=session, mission_id=mission_id)
    q = select(PlanRecord).where(PlanRecord.mission_id == mission_id, PlanRecord.version == version)
    return session.exec(q).first()


def list_events(
    *, session: Session, mission_id: str | None = None, limit: int = 500
) -> list[EventRecord]:
    if not _storable(mission_id):
        return []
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


@functools.lru_cache(maxsize=256)
def _in_area_mask(scenario_json: str) -> tuple[bool, ...]:
    """Which cells of a stored scenario fly (its polygon is fixed once stored): computed once
    per scenario, not once per list row."""
    from sim.config import parse_scenario
    from sim.geo import cells_in_area

    return tuple(bool(x) for x in cells_in_area(parse_scenario(json.loads(scenario_json))))


#: public views without events (and their JSON) by row version:
#: (id, updated_at, state, replans, uploads)
_PUBLIC_CACHE_SIZE = 2048


class _RowVersionCache:
    """A small thread-safe LRU keyed by a mission row's version (:func:`_public_key`)."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._items: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple[Any, ...]) -> Any:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: tuple[Any, ...], value: Any) -> None:
        with self._lock:
            self._items[key] = value
            while len(self._items) > self._size:
                self._items.popitem(last=False)


_public_cache = _RowVersionCache(_PUBLIC_CACHE_SIZE)  # MissionPublic
_public_json_cache = _RowVersionCache(_PUBLIC_CACHE_SIZE)  # its JSON bytes (lists join them)


def _public_key(mission: Mission) -> tuple[Any, ...]:
    """Every write of a mission goes through :func:`update_mission`, which moves ``updated_at``:
    the key changes whenever the row does."""
    return (mission.id, mission.updated_at, mission.state, mission.replans, mission.uploads)


def _cached_public(mission: Mission) -> MissionPublic | None:
    view: MissionPublic | None = _public_cache.get(_public_key(mission))
    return view


def mission_public_json(mission: Mission) -> bytes:
    """``mission_public(mission).model_dump_json()`` as bytes (no events), cached by row
    version like the view itself: a list page is these joined (:func:`missions_page_json`)."""
    key = _public_key(mission)
    body: bytes | None = _public_json_cache.get(key)
    if body is None:
        body = mission_public(mission).model_dump_json().encode()
        _public_json_cache.put(key, body)
    return body


def missions_page(
    session: Session, *, limit: int = 100, offset: int = 0, state: str | None = None
) -> bytes:
    """``GET /missions``' answer as JSON bytes: :func:`missions_page_json` of
    :func:`list_missions`' page and :func:`count_missions`, read with less: the page's row
    versions (the five columns of :func:`_public_key`) off the index in one query, each row's
    cached JSON by its version, and only the rows without one read whole (all in the session's
    one read transaction: one snapshot)."""
    if not _storable(state):
        return missions_page_json([], count=0)
    limit = max(0, min(int(limit), MAX_LIST_LIMIT))
    q = sa_select(
        col(Mission.id),
        col(Mission.updated_at),
        col(Mission.state),
        col(Mission.replans),
        col(Mission.uploads),
    )
    q = _newest_first(q, limit=limit, offset=offset, state=state)
    versions: list[tuple[Any, ...]] = [tuple(r) for r in session.connection().execute(q).all()]
    bodies: dict[str, bytes | None] = {str(v[0]): _public_json_cache.get(v) for v in versions}
    missing = [mid for mid, body in bodies.items() if body is None]
    if missing:
        full = (
            select(Mission).where(col(Mission.id).in_(missing)).options(defer(Mission.request))  # type: ignore[arg-type]  # a column
        )
        for m in session.exec(full).all():
            bodies[m.id] = mission_public_json(m)
    count = count_missions(session=session, state=state)
    data = b",".join(body for body in bodies.values() if body is not None)
    return b'{"data":[' + data + b'],"count":' + str(int(count)).encode() + b"}"


def missions_page_json(rows: list[Mission], *, count: int) -> bytes:
    """``MissionsPublic(data=[mission_public(m) for m in rows], count=count)`` as JSON bytes,
    joined from each row's cached JSON instead of built and serialized again."""
    data = b",".join(mission_public_json(m) for m in rows)
    return b'{"data":[' + data + b'],"count":' + str(int(count)).encode() + b"}"


def mission_public(mission: Mission, *, events: list[EventRecord] | None = None) -> MissionPublic:
    """The public view of a mission from its row (progress is kept up to date by the loop).
    Without ``events`` the view is cached by row version (lists build it from few columns)."""
    if events:
        return _mission_public(mission, events=events)
    view = _cached_public(mission)
    if view is None:
        view = _mission_public(mission, events=None)
        _public_cache.put(_public_key(mission), view)
    return view.model_copy()


def _mission_public(mission: Mission, *, events: list[EventRecord] | None) -> MissionPublic:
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
        mask = _in_area_mask(json.dumps(sc, sort_keys=True))
        in_area = [list(mask[r * cols : (r + 1) * cols]) for r in range(rows)]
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
