"""Database tables (SQLModel): missions, their plans, their events, idempotency keys.

Missions keep their request, scenario, roster (MAVLink sysid -> planner slot) and live
progress as JSON columns, so that a restarted service can rebuild the whole closed-loop state
from one row. Times are UTC.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import JSON, Column, Index
from sqlmodel import Field, SQLModel

__all__ = [
    "MissionState",
    "Mission",
    "PlanRecord",
    "EventRecord",
    "IdempotencyRecord",
    "ServiceLock",
    "utcnow",
    "ACTIVE_STATES",
]


def utcnow() -> datetime:
    return datetime.now(UTC)


class MissionState(StrEnum):
    """planned -> uploading -> flying -> completed | incomplete | aborted | failed | interrupted
    (``completed`` only with every strategic demand met; ``incomplete`` ended with demand unmet;
    ``interrupted``: a restart cut into it with demand left, its figures are what was observed)."""

    PLANNED = "planned"
    UPLOADING = "uploading"
    FLYING = "flying"
    COMPLETED = "completed"  #: every strategic demand met, every vehicle down
    INCOMPLETE = "incomplete"  #: ended with demand unmet: the reason names the cells and why
    ABORTED = "aborted"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


ACTIVE_STATES = (MissionState.UPLOADING, MissionState.FLYING)


class Mission(SQLModel, table=True):
    #: lists go newest first, all or of one state (``api.store.crud.list_missions``): both orders come
    #: straight from an index, ``id`` breaking ties so that pages never overlap
    __table_args__ = (
        Index("ix_mission_created_at_id", "created_at", "id"),
        Index("ix_mission_state_created_at_id", "state", "created_at", "id"),
    )

    id: str = Field(default_factory=lambda: uuid.uuid4().hex[:12], primary_key=True)
    name: str = Field(default="", max_length=120)
    state: str = Field(default=MissionState.PLANNED.value, index=True)
    reason: str = Field(default="", description="why the mission is in its state")
    planner: str
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None
    request: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    scenario: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    origin_lat: float
    origin_lon: float
    #: live state of the closed loop (see :class:`api.mission.control.MissionProgress`)
    progress: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    replans: int = 0
    uploads: int = 0


class PlanRecord(SQLModel, table=True):
    #: a mission's plan by version, or its latest (``api.store.crud.plan_version``)
    __table_args__ = (Index("ix_planrecord_mission_id_version", "mission_id", "version"),)

    id: int | None = Field(default=None, primary_key=True)
    mission_id: str = Field(foreign_key="mission.id", index=True)
    version: int
    reason: str
    created_at: datetime = Field(default_factory=utcnow)
    base_slot: int = 0
    #: sysid (as str) -> planner slot of every vehicle in this plan
    roster: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))
    #: ``planner.base.Plan.to_json()``
    plan: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))


class EventRecord(SQLModel, table=True):
    #: a mission's events in order (``api.store.crud.list_events``)
    __table_args__ = (Index("ix_eventrecord_mission_id_id", "mission_id", "id"),)

    id: int | None = Field(default=None, primary_key=True)
    mission_id: str | None = Field(default=None, index=True)
    at: datetime = Field(default_factory=utcnow)
    kind: str = Field(index=True)
    sysid: int | None = None
    reason: str = ""
    data: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))


class IdempotencyRecord(SQLModel, table=True):
    key: str = Field(primary_key=True, max_length=200)
    request_hash: str
    mission_id: str
    created_at: datetime = Field(default_factory=utcnow)


class ServiceLock(SQLModel, table=True):
    """Who holds the database: one row per lock name, written by the service that holds it
    (``api.store.db.acquire_service_lock``), read to name the owner when a second one is refused.
    The lock itself is a PostgreSQL advisory lock or, on SQLite, a lock on a file beside the
    database; this row only describes it."""

    name: str = Field(primary_key=True, max_length=64)
    pid: int
    host: str = Field(max_length=255)
    started_at: datetime = Field(default_factory=utcnow)
